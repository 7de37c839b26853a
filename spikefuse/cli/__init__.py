"""The ``spikefuse`` command line.

Each command is a module of this package exposing ``HELP`` (one line), ``add_arguments(parser)``
and ``run(args) -> int``. Commands are imported only when invoked, so ``spikefuse inspect`` does
not pay for importing torch.

Long operations show tqdm bars and notes on stderr (:mod:`spikefuse.cli.progress`); the global
``--quiet`` (before or after the command) turns them off. Every expected failure is one line on
stderr and exit status 1, Ctrl-C is ``interrupted`` and status 130 (:func:`script_main`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("inspect", "spikefuse.cli.inspect_cmd", "show duration, events, rate, sensor size, streams"),
    ("convert", "spikefuse.cli.convert_cmd", "convert any supported input to the HDF5 format"),
    ("filter", "spikefuse.cli.filter_cmd", "run the ego-motion filter, write per-epoch outputs"),
    ("simulate", "spikefuse.cli.simulate_cmd", "simulate a predator–prey run to an HDF5 recording"),
    ("dataset", "spikefuse.cli.dataset_cmd", "simulate many runs with frame labels for training"),
    ("detect", "spikefuse.cli.detect_cmd", "run a frame detector over a video, write drone boxes"),
    ("track", "spikefuse.cli.track_cmd",
     "SNN, CNN and fused localization on one latency-true clock: table, CSV, video"),
    ("demo", "spikefuse.cli.demo_cmd", "the built-in end-to-end demo"),
    ("run", "spikefuse.cli.run_cmd",
     "the live runtime: camera, network stream or real-time replay in; fused positions out"),
)


def add_quiet_argument(parser: argparse.ArgumentParser, default=False) -> None:
    """``--quiet``: no progress bars or compile notes on stderr (results and errors stay)."""
    parser.add_argument("--quiet", "-q", action="store_true", default=default,
                        help="no progress bars or notes on stderr")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="spikefuse",
        description="Event + frame target localization with an ego-motion-cancelling SNN.",
    )
    add_quiet_argument(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        # also accepted after the command; SUPPRESS keeps a global --quiet from being reset
        add_quiet_argument(p, default=argparse.SUPPRESS)
        try:
            importlib.import_module(module).add_arguments(p)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            p.set_defaults(_missing=True)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``spikefuse`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "_missing", False):
        print(f"spikefuse {args.command}: not available in this build", file=sys.stderr)
        return 2
    prog = f"spikefuse {args.command}"
    return script_main(lambda _: importlib.import_module(args._module).run(args), prog)


EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT, as shells report it)."""


def script_main(main_fn, prog: str, argv: list[str] | None = None) -> int:
    """Runs a script's ``main(argv)`` (``export/``, ``eval/``, ``train/``) as the console
    commands run: every expected failure is one line on stderr, never a traceback.

    Bad input (``ValueError``, a malformed YAML file), a path the system refuses (``OSError``)
    or running out of memory (``MemoryError``) give exit status 1; Ctrl-C
    (``KeyboardInterrupt``) gives ``interrupted`` and status 130. Outputs are staged, so none
    is left half-written under its final name.

    Args:
        main_fn: the script's ``main``, called with ``argv``.
        prog: the name that starts each message (e.g. ``"spikefuse convert"``).
        argv: the arguments for ``main_fn``.

    Returns:
        The exit status.
    """
    try:
        return int(main_fn(argv) or 0)
    except KeyboardInterrupt:
        _flush_quietly()
        print(f"\n{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError as exc:
        detail = f" ({exc})" if str(exc) else ""
        print(f"{prog}: error: out of memory{detail}; ask for less (shorter, smaller) or free "
              "memory", file=sys.stderr)
        return 1
    except (ValueError, OSError) as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except Exception as exc:
        if not _is_yaml_error(exc):
            raise
        print(f"{prog}: error: malformed YAML: {_one_line(exc)}", file=sys.stderr)
        return 1


def _is_yaml_error(exc: BaseException) -> bool:
    yaml = sys.modules.get("yaml")
    return yaml is not None and isinstance(exc, yaml.YAMLError)


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (parsers and libhdf5 write several)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _flush_quietly() -> None:
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
