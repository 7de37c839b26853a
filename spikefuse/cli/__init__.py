"""The ``spikefuse`` command line.

Each command is a module of this package exposing ``HELP`` (one line), ``add_arguments(parser)``
and ``run(args) -> int``. Commands are imported only when invoked, so ``spikefuse inspect`` does
not pay for importing torch.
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
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="spikefuse",
        description="Event + frame target localization with an ego-motion-cancelling SNN.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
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
    module = importlib.import_module(args._module)
    return script_main(lambda _: module.run(args), f"spikefuse {args.command}")


def script_main(main_fn, prog: str, argv: list[str] | None = None) -> int:
    """Runs a script's ``main(argv)`` (``export/``, ``eval/``, ``train/``) as the console
    commands run: bad input (``ValueError``) or a path the system refuses (``OSError``) is one
    line on stderr and exit status 1, not a traceback."""
    try:
        return int(main_fn(argv) or 0)
    except (ValueError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
