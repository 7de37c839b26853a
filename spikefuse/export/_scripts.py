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
    parser.add_argument("--size", type=parse_size, default=(640, 480), metavar="WxH",
                        help="sensor size (default 640x480)")
    parser.add_argument("--state", default=None, metavar="PT",
                        help="learned weights: a torch file holding an EgoMotionFilter "
                             "state_dict (or a checkpoint dict with 'state_dict', keys possibly "
                             "prefixed, e.g. 'filter.span_h_raw')")
    add_filter_config_arguments(parser)


def load_state(path: str | Path) -> dict:
    """The filter's state_dict from a torch file (see ``--state``)."""
    import torch

    obj = torch.load(str(path), map_location="cpu", weights_only=True)
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: not a state_dict")
    keys = [k for k in obj if k.endswith("span_h_raw")]
    if len(keys) != 1:
        raise ValueError(f"{path}: expected one '*span_h_raw' entry, found {len(keys)}")
    prefix = keys[0][: -len("span_h_raw")]
    state = {k[len(prefix):]: v for k, v in obj.items() if k.startswith(prefix)
             and k[len(prefix):] in STATE_KEYS}
    missing = set(STATE_KEYS) - set(state)
    if missing:
        raise ValueError(f"{path}: state lacks {sorted(missing)}")
    return state


def filter_from_args(args: argparse.Namespace):
    """The filter the options describe.

    Returns:
        ``(cfg, module)``: the :class:`FilterConfig` and a float64 ``EgoMotionFilter`` (learnable
        with the loaded weights when ``--state`` is given, else hard-coded).
    """
    from spikefuse.snn.module import EgoMotionFilter

    cfg = build_config(args, tuple(args.size))
    if args.state is None:
        return cfg, EgoMotionFilter(cfg)
    module = EgoMotionFilter(cfg, learnable=True)
    module.load_state_dict(load_state(args.state))
    return cfg, module
