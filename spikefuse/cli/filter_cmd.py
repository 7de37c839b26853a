"""``spikefuse filter INPUT``: run the ego-motion filter, write per-epoch outputs.

Reads any input :func:`~spikefuse.events.open_recording` supports, runs
:class:`~spikefuse.snn.streaming.StreamingFilter` epoch by epoch (self-velocity from the
recording's ``self_velocity``, else its IMU with intrinsics, else zero; depth when present) and
writes a CSV with one row per epoch — ``t_end_us, x, y, found, n_s3, v_h, v_v`` (µs, px, 0/1,
spike count, px/s) — and, with ``--video``, an mp4 of the layers (paper Figs 3 and 9). Existing
outputs are refused unless ``--overwrite``; outputs are written to a temporary file and renamed
when complete.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

from spikefuse.cli.inputs import add_reader_arguments, finite_float, reader_options
from spikefuse.cli.outputs import check_output, mp4_writer, staged_outputs
from spikefuse.snn.defaults import DEFAULT_FILTER_PRESET, FILTER_PRESETS

HELP = "run the ego-motion filter, write per-epoch outputs (CSV, optional layer video)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="recording: .h5, .aedat4, .npy/.npz, RPG folder or video")
    parser.add_argument("--out", default=None,
                        help="output CSV (default: <input name>.filter.csv in the current folder)")
    parser.add_argument("--video", default=None, help="also write the layers as an .mp4 video")
    add_filter_config_arguments(parser)
    parser.add_argument("--path", choices=("auto", "sparse", "bitset", "dense"), default="auto",
                        help="evaluation path of the streaming filter (all give equal outputs)")
    parser.add_argument("--sensor-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                        help=".npy/.npz inputs: sensor size (default: from the file or the events)")
    parser.add_argument("--max-epochs", type=int, default=None, help="stop after this many")
    parser.add_argument("--video-fps", type=finite_float, default=30.0,
                        help="video frame rate (30); each frame shows the epochs of 1/fps s, "
                             "so the video plays in real time")
    parser.add_argument("--slow", action="store_true",
                        help="video: one epoch per frame (slow motion)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_hfov_argument(parser)
    add_reader_arguments(parser)


def add_filter_config_arguments(parser: argparse.ArgumentParser, config_flag: str = "--config"
                                ) -> None:
    """The options :func:`build_config` reads (shared by ``filter`` and ``track``)."""
    parser.add_argument("--preset", choices=FILTER_PRESETS, default=DEFAULT_FILTER_PRESET,
                        help="filter settings to start from: 'rules' (run-length velocity "
                             "table over 0.25-px bins, no depth inhibition, 'found' needs 4 "
                             "layer-3 spikes concentrated in one spot; the default) or 'paper' "
                             "(the paper's tables, 'found' on any layer-3 spike)")
    parser.add_argument(config_flag, dest="config", default=None,
                        help="JSON file of FilterConfig fields (e.g. calibrated tables) to use "
                             "instead of the preset's; the options below override it")
    parser.add_argument("--epoch-ms", type=finite_float, default=None, help="epoch in ms (3.78)")
    parser.add_argument("--span", type=int, default=None, help="span neurons per DVS neuron (10)")
    parser.add_argument("--threshold", type=finite_float, default=None,
                        help="layer-2 threshold θ (0)")
    parser.add_argument("--hist-bin", type=int, default=None, help="histogram bin in px (10)")
    parser.add_argument("--min-activity", type=int, default=None,
                        help="layer-3 spikes needed for 'found' (rules: 4, paper: 1)")
    parser.add_argument("--polarity", choices=("both", "on", "off"), default=None,
                        help="events layer 1 counts (both)")
    parser.add_argument("--no-binarize", action="store_true",
                        help="count every event, not only the first per pixel and epoch")


def add_hfov_argument(parser: argparse.ArgumentParser) -> None:
    """``--hfov`` (read by :func:`apply_hfov`; the commands that open a recording)."""
    parser.add_argument("--hfov", type=finite_float, default=None, metavar="DEG",
                        help="the event camera's horizontal field of view, for a recording with "
                             "a gyro but no intrinsics (e.g. AEDAT4): its self-velocity is then "
                             "f·|ω| with f from this (square pixels, centred)")


def apply_hfov(args: argparse.Namespace, rec) -> str | None:
    """Gives ``rec`` pinhole intrinsics from ``--hfov`` when it has a gyro but none.

    Args:
        args: parsed options (``hfov``).
        rec: the open :class:`~spikefuse.events.Recording` (changed in place).

    Returns:
        A note for the user when the recording's gyro cannot be used (no ``--hfov``), else
        ``None``.

    Raises:
        ValueError: when ``--hfov`` is given for a recording that has intrinsics or no gyro, or
            is out of (0, 180).
    """
    from spikefuse.events.recording import CameraIntrinsics

    has_gyro = rec.imu is not None and rec.self_velocity is None
    if args.hfov is None:
        if has_gyro and rec.intrinsics is None:
            return (f"the recording's gyro ({len(rec.imu.t_us)} samples) is not used: it has "
                    "no camera intrinsics; pass --hfov DEG")
        return None
    if not has_gyro or rec.intrinsics is not None:
        raise ValueError("--hfov is for a recording with a gyro and no intrinsics; this one "
                         + ("has intrinsics" if rec.intrinsics is not None else
                            "has no gyro" if rec.imu is None else "has its self-velocity"))
    rec.intrinsics = CameraIntrinsics.from_fov(*rec.sensor_size, args.hfov)
    return None


def read_filter_json(path: str | Path) -> tuple[dict, tuple[list, list] | None]:
    """A ``--config`` file: :meth:`FilterConfig.to_dict` fields (e.g. calibrated tables), or a
    learned filter (``learned_filter.json`` of :class:`~spikefuse.lit.FilterModule`: its
    ``config`` plus the span kernels ``span_h``/``span_v``).

    Returns:
        ``(fields, kernels)``: the config fields and ``(w_h, w_v)``, or ``None`` for a plain
        config file.

    Raises:
        ValueError: naming the file when it is unreadable or not of either kind.
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read --config {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--config {path} must hold a JSON object of FilterConfig fields")
    if "span_h" in data or "config" in data:
        if not (isinstance(data.get("config"), dict) and isinstance(data.get("span_h"), list)
                and isinstance(data.get("span_v"), list)):
            raise ValueError(f"--config {path}: a learned filter file needs 'config', 'span_h' "
                             "and 'span_v'")
        return dict(data["config"]), (list(data["span_h"]), list(data["span_v"]))
    return data, None


def build_preset(args: argparse.Namespace, sensor_size: tuple[int, int],
                 base_fields: dict | None = None, kernels_ok: bool = False):
    """The filter settings and ``found`` rule from ``--preset``, ``--config`` and the options.

    The starting fields are ``--config``'s, else ``base_fields``, else the preset's (with
    ``--span`` and ``--threshold`` given to it, so its velocity table follows them); the other
    options override them. ``--preset rules`` decides ``found`` by
    :class:`~spikefuse.snn.defaults.FoundRule` (with the settings' ``min_activity``) whatever
    the tables, ``--preset paper`` by the filter's own ``found``.

    Args:
        args: parsed options (:func:`add_filter_config_arguments`).
        sensor_size: the input's ``(W, H)`` px.
        base_fields: config fields to start from when there is no ``--config`` (e.g. those a
            training checkpoint carries).
        kernels_ok: accept a learned filter file whose span kernels are not all ones (the
            exports carry kernels; the streaming filter has unit kernels).

    Returns:
        The :class:`~spikefuse.snn.defaults.FilterPreset`.

    Raises:
        ValueError: naming the option, on a setting out of range or a file that does not fit.
    """
    from spikefuse.snn.config import FilterConfig
    from spikefuse.snn.defaults import FilterPreset, FoundRule, filter_preset

    w, h = sensor_size
    fields: dict = dict(base_fields or {})
    if args.config is not None:
        fields, kernels = read_filter_json(args.config)
        if kernels is not None and not kernels_ok and any(
                float(k) != 1.0 for k in kernels[0] + kernels[1]):
            raise ValueError(
                f"--config {args.config} is a learned filter with span kernels that are not all "
                "ones; this command runs unit kernels (FilterConfig) — export it with "
                "export/to_onnx.py, to_hls.py or to_nir.py --config, or learn tables only "
                "(configs/filter/tables-only.yaml)")
    from_preset = args.config is None and not fields
    file_has_table = args.config is not None and "velocity_table" in fields
    if from_preset:
        own = {k: v for k, v in (("span", args.span), ("threshold", args.threshold))
               if v is not None}
        if own.get("threshold", 0) < 0 and args.preset == "rules":
            raise ValueError(f"--threshold must be ≥ 0 with --preset rules (its velocity table "
                             f"is built for θ); got {args.threshold}")
        fields = filter_preset(args.preset, w, h, **own).config.to_dict()
    if fields.get("width", w) != w or fields.get("height", h) != h:
        raise ValueError(f"--config is for a {fields.get('width')}×{fields.get('height')} "
                         f"sensor; the input is {w}×{h}")
    fields.update(width=w, height=h)
    if args.epoch_ms is not None:
        epoch_us = round(args.epoch_ms * 1000)
        if epoch_us < 1 or abs(epoch_us - args.epoch_ms * 1000) > 1e-6 * max(1, epoch_us):
            raise ValueError(f"--epoch-ms must be a positive whole number of µs; got "
                             f"{args.epoch_ms}")
        fields["epoch_us"] = epoch_us
    for opt, name in (("span", "span"), ("threshold", "threshold"), ("hist_bin", "hist_bin"),
                      ("min_activity", "min_activity"), ("polarity", "polarity")):
        value = getattr(args, opt)
        if value is not None:
            fields[name] = value
    if args.span is not None and not from_preset and not file_has_table:
        fields["velocity_table"] = None  # FilterConfig's default table follows the span
    if args.no_binarize:
        fields["binarize"] = False
    cfg = FilterConfig.from_dict(fields)
    rule = FoundRule(min_activity=cfg.min_activity) if args.preset == "rules" else None
    return FilterPreset(args.preset, cfg, rule)


def build_config(args: argparse.Namespace, sensor_size: tuple[int, int],
                 base_fields: dict | None = None, kernels_ok: bool = False):
    """The :class:`~spikefuse.snn.config.FilterConfig` of :func:`build_preset`."""
    return build_preset(args, sensor_size, base_fields, kernels_ok).config


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from spikefuse.events import EVENT_DTYPE, open_recording
    from spikefuse.snn.streaming import StreamingFilter, epoch_inputs, velocity_source

    src = Path(args.input)
    out_path = Path(args.out) if args.out else Path.cwd() / f"{src.stem}.filter.csv"
    check_output(out_path, args.overwrite, (".csv",))
    video_path = None
    if args.video is not None:
        video_path = check_output(Path(args.video), args.overwrite, (".mp4",))
        if video_path.resolve() == out_path.resolve():
            raise ValueError("--out and --video must be different files")
    if args.max_epochs is not None and args.max_epochs < 1:
        raise ValueError("--max-epochs must be ≥ 1")
    if not args.video_fps > 0:
        raise ValueError("--video-fps must be > 0")

    from spikefuse.cli.progress import announce_compile, progress_bar
    from spikefuse.snn import kernels

    quiet = getattr(args, "quiet", False)
    kwargs = {} if args.sensor_size is None else {"sensor_size": tuple(args.sensor_size)}
    kwargs.update(reader_options(src, args))
    with open_recording(src, **kwargs) as rec:
        preset = build_preset(args, rec.sensor_size)
        cfg = preset.config
        filt = StreamingFilter(cfg, path=args.path, return_maps=video_path is not None)
        announce_compile("the filter's", kernels, quiet=quiet)
        filt.warm_up()  # compile the kernels before timing (numba caches them on disk)
        note = apply_hfov(args, rec)
        if note is not None:
            print(f"note: {note}")
        _, v_source = velocity_source(rec)
        n = n_found = 0
        busy = 0.0
        start = time.perf_counter()
        t_first, t_last = rec.events.t_first_us, rec.events.t_last_us
        total = None if t_first is None else (t_last - t_first) // cfg.epoch_us + 1
        if total is not None and args.max_epochs is not None:
            total = min(total, args.max_epochs)
        bar = progress_bar(total=total, desc="filter", unit="epoch", quiet=quiet)
        with staged_outputs(out_path, video_path, overwrite=args.overwrite) as (tmp_csv,
                                                                                tmp_video):
            writer = None
            if tmp_video is not None:
                from spikefuse.snn.viz import layers_panel, merge_outputs

                probe = layers_panel(np.zeros(0, dtype=EVENT_DTYPE), filt.end_epoch(), cfg)
                writer = mp4_writer(tmp_video, args.video_fps, (probe.shape[1], probe.shape[0]),
                                    video_path)
                # real time: each video frame shows the epochs of 1/fps s
                frame_us = max(cfg.epoch_us, round(1e6 / args.video_fps))
                frame_end = (rec.events.t_first_us or 0) + frame_us
                pending: list = []

                def write_frame(t_end_us: int) -> None:
                    evs, outs, flags = zip(*pending, strict=True)
                    merged = merge_outputs(list(outs), list(flags))
                    frame = layers_panel(np.concatenate(evs), merged, cfg, t_end_us)
                    writer.write(frame[:, :, ::-1].copy())
                    pending.clear()
            try:
                with tmp_csv.open("w", newline="") as fh:
                    table = csv.writer(fh)
                    table.writerow(["t_end_us", "x", "y", "found", "n_s3", "v_h", "v_v"])
                    for ep, v_h, v_v, depth in epoch_inputs(rec, cfg.epoch_us):
                        t0 = time.perf_counter()
                        filt.push(ep.events)
                        res = filt.end_epoch(v_h, v_v, depth)
                        busy += time.perf_counter() - t0
                        n += 1
                        bar.update(1)
                        found = preset.found(res)
                        n_found += found
                        table.writerow([ep.t_end_us, repr(float(res.position[0])),
                                        repr(float(res.position[1])), int(found),
                                        int(res.row_hist.sum()), repr(v_h), repr(v_v)])
                        if writer is not None:
                            pending.append((ep.events, res, found))
                            if args.slow or ep.t_end_us >= frame_end:
                                write_frame(ep.t_end_us)
                                while frame_end <= ep.t_end_us:
                                    frame_end += frame_us
                        if args.max_epochs is not None and n >= args.max_epochs:
                            break
                    if writer is not None and pending:
                        write_frame(ep.t_end_us)
            finally:
                bar.close()
                if writer is not None:
                    writer.release()
        wall = time.perf_counter() - start
    rate = n / busy if busy > 0 else float("nan")
    found = f"found in {n_found / n:.1%}" if n else "no epoch (the input holds no events)"
    print(f"{src.name}: {n} epochs of {cfg.epoch_us} µs, {found}, "
          f"self-velocity from {v_source}")
    speed = f"{rate:,.0f} outputs/s (filter only)" if n else "no outputs"
    print(f"filter: {speed}, {wall:.2f} s in all")
    print(f"wrote {out_path}" + (f" and {video_path}" if video_path is not None else ""))
    return 0
