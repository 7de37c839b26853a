"""Shared command-line plumbing of ``export/to_onnx.py``, ``export/to_hls.py`` and
``export/to_nir.py``: which filter to export (settings, optional learned weights)."""

from __future__ import annotations

import argparse
from pathlib import Path

from spikefuse.cli.filter_cmd import add_filter_config_arguments, build_config

STATE_KEYS = ("span_h_raw", "span_v_raw", "velocity_table_raw", "depth_table_raw",
              "threshold_raw", "velocity_table_first", "depth_table_first")


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` → ``(640, 480)`` (W, H)."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, e.g. 640x480; got {text!r}") from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"sensor size must be positive; got {text!r}")
    return w, h


def add_filter_arguments(parser: argparse.ArgumentParser) -> None:
    """``--size``, ``--state`` and the ``spikefuse filter`` settings (``--config`` JSON …)."""
    parser.add_argument("--size", type=parse_size, default=None, metavar="WxH",
                        help="sensor size (default: the --config's or --state checkpoint's, "
                             "else 640x480)")
    parser.add_argument("--state", default=None, metavar="PT",
                        help="learned weights: a torch file holding an EgoMotionFilter "
                             "state_dict, or a training checkpoint ('state_dict', keys possibly "
                             "prefixed, e.g. 'filter.span_h_raw'; a FilterModule checkpoint's "
                             "filter settings are used too)")
    add_filter_config_arguments(parser)


# FilterModule's init arguments that are FilterConfig fields (build_filter_config's **fields)
_CHECKPOINT_FIELDS = ("span", "threshold", "epoch_us", "velocity_step_px", "velocity_table",
                      "depth_step_m", "depth_table", "hist_bin", "min_activity", "binarize")


def load_state(path: str | Path) -> tuple[dict, dict | None]:
    """The filter's weights from a torch file (see ``--state``), safely (weights only).

    Returns:
        ``(state_dict, fields)``: ``fields`` are the :class:`FilterConfig` fields a
        :class:`~spikefuse.lit.FilterModule` checkpoint was trained with (``None`` for a bare
        state_dict or another checkpoint).

    Raises:
        ValueError: naming the file when it is missing, unreadable or not a filter's weights.
    """
    from spikefuse.detect.zoo import load_weights_only
    from spikefuse.lit.filter import build_filter_config

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--state {path} does not exist")
    obj = load_weights_only(path)
    fields = None
    if isinstance(obj, dict) and isinstance(obj.get("hyper_parameters"), dict):
        hp = obj["hyper_parameters"]
        if "height" in hp and "width" in hp:
            cfg = build_filter_config(hp["height"], hp["width"], hp.get("init_config"),
                                      **{k: hp.get(k) for k in _CHECKPOINT_FIELDS})
            fields = cfg.to_dict()
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: not a state_dict")
    keys = [k for k in obj if isinstance(k, str) and k.endswith("span_h_raw")]
    if len(keys) != 1:
        raise ValueError(f"{path}: expected one '*span_h_raw' entry, found {len(keys)}")
    prefix = keys[0][: -len("span_h_raw")]
    state = {k[len(prefix):]: v for k, v in obj.items() if k.startswith(prefix)
             and k[len(prefix):] in STATE_KEYS}
    missing = set(STATE_KEYS) - set(state)
    if missing:
        raise ValueError(f"{path}: state lacks {sorted(missing)}")
    return state, fields


def filter_from_args(args: argparse.Namespace):
    """The filter the options describe: settings from ``--config`` (a config or a learned
    filter file), else from a ``--state`` training checkpoint, else the defaults; the other
    options on top.

    Returns:
        ``(cfg, module)``: the :class:`FilterConfig` and a float64 ``EgoMotionFilter``, learnable
        with the learned weights when ``--state`` or a learned ``--config`` file is given, else
        hard-coded.
    """
    from spikefuse.cli.filter_cmd import read_filter_json
    from spikefuse.snn.module import EgoMotionFilter

    state, stored = load_state(args.state) if args.state is not None else (None, None)
    fields, kernels = read_filter_json(args.config) if args.config is not None else (stored,
                                                                                       None)
    size = args.size
    if size is None:
        size = (fields["width"], fields["height"]) if fields and "width" in fields else (640, 480)
    cfg = build_config(args, tuple(size), base_fields=stored, kernels_ok=True)
    if state is not None:
        module = EgoMotionFilter(cfg, learnable=True)
        try:
            module.load_state_dict(state)
        except RuntimeError as exc:
            raise ValueError(f"--state {args.state} does not fit a filter with these settings "
                             f"(span {cfg.span}, {len(cfg.velocity_table)}- and "
                             f"{len(cfg.depth_table)}-entry tables; --preset "
                             f"{args.preset}): {str(exc).splitlines()[-1].strip()}") from None
    elif kernels is not None:
        module = EgoMotionFilter(cfg, learnable=True, span_weights=kernels)
    else:
        module = EgoMotionFilter(cfg)
    return cfg, module
