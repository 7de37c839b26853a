"""``spikefuse track INPUT``: SNN-only, CNN-only and fused localization on one clock.

Reads a recording or a video (events emulated from the video's frames, the camera taken as
static: zero self-velocity), runs the ego-motion filter per epoch, the detector on the frames
the CNN engine picks (with ``--cnn-latency-ms``, or the detector's latency measured on this
host), and Algorithm 2 (:func:`spikefuse.fusion.track.track_recording`). Its defaults are the
settings of the real-video figures in docs/results.md: the filter's ``rules`` preset, SNN and
anchor radii of 40 px, and a CNN run that finds no drone resetting the suspicion
(``--anchor-radius-px 122 --snn-radius-px 122 --no-miss-resets-suspicion`` is Algorithm 2 as
published). Prints a table of the three streams' metrics when there is ground truth (a
recording's, or a video's labels: ``--labels`` or the drone-videos layout), writes a CSV of
every output — ``stream, t_us, found, x, y, latency_us, source, suspicion, snn_trusted`` (µs,
px; the last three for the fused stream) — and an annotated video in real time (``--slow``: one
epoch per frame) with three panels and a legend (:func:`spikefuse.fusion.overlay.compose_panels`):
the frame with the CNN's box; the frame period's events with layer 3's survivors and the SNN's
point; the fused point, the truth and the suspicion trace. Existing outputs are refused unless
``--overwrite``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from spikefuse.cli.filter_cmd import (
    add_filter_config_arguments,
    add_hfov_argument,
    apply_hfov,
    build_preset,
)
from spikefuse.cli.inputs import add_reader_arguments, finite_float
from spikefuse.cli.outputs import check_output, mp4_writer, staged_outputs

if TYPE_CHECKING:
    from spikefuse.fusion import FusionConfig

HELP = "localize with SNN, CNN and their fusion on one latency-true clock; table, CSV, video"

TRACK_ANCHOR_RADIUS_PX = 40.0
"""``track``'s SNN–CNN consistency radius (px): the setting of docs/results.md's real-video
figures (``FusionConfig``'s own default is 122 px, the paper's)."""

TRACK_SNN_RADIUS_PX = 40.0
"""``track``'s SNN–SNN consistency radius (px), likewise."""

CSV_COLUMNS = ("stream", "t_us", "found", "x", "y", "latency_us", "source", "suspicion",
               "snn_trusted")


def turning_note(rec, min_rate_rad_s: float = 0.2) -> str | None:
    """A hint to use ``--follow-rotation`` when the recording's gyro shows the camera turning.

    Args:
        rec: the open recording.
        min_rate_rad_s: the peak angular rate (rad/s, any axis) from which the hint is given.

    Returns:
        The note, or ``None`` (no gyro or intrinsics, or a camera that barely turns).
    """
    from spikefuse.fusion.track import missing_rotation_inputs

    if missing_rotation_inputs(rec) is not None:
        return None
    peak = float(np.abs(np.asarray(rec.imu.gyro, dtype=np.float64)).max())
    if not peak >= min_rate_rad_s:
        return None
    return (f"the camera turns (gyro up to {peak:.2f} rad/s): --follow-rotation moves the "
            "CNN's positions with it in the fused system")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="recording (.h5, .aedat4, …) or video (.mp4, .avi, …)")
    parser.add_argument("--labels", default=None,
                        help="ground truth: a CSV of t_us, x, y[, w, h] (the target's centre "
                             "and box size, px, on the input's clock) for any input, or for a "
                             "video a drone-videos frame-label CSV (default: the layout's "
                             "labels/<name>.csv when present)")
    parser.add_argument("--detector", default=None,
                        help="detector checkpoint (default: the shipped one)")
    parser.add_argument("--verifier", default="auto",
                        help="the detector's second stage: auto (the shipped verifier with the "
                             "shipped detector), none, or a verifier file")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads of the detector (and of its measured latency); "
                             "default torch's")
    parser.add_argument("--score-threshold", type=finite_float, default=0.5,
                        help="a drone box counts at or above this score (0.5)")
    parser.add_argument("--cnn-latency-ms", type=finite_float, default=None,
                        help="CNN latency per inference (default: measured on this host)")
    parser.add_argument("--snn-latency-ms", type=finite_float, default=None,
                        help="SNN latency per epoch (default: measured on this host)")
    parser.add_argument("--schedule", choices=("adaptive", "fixed", "max_rate", "on_demand"),
                        default="adaptive", help="the fused system's CNN schedule (adaptive)")
    parser.add_argument("--cnn-period-ms", type=finite_float, default=None,
                        help="fixed period / adaptive close-prey period (default 50 epochs)")
    parser.add_argument("--anchor-radius-px", type=finite_float,
                        default=TRACK_ANCHOR_RADIUS_PX,
                        help=f"SNN–CNN consistency radius ({TRACK_ANCHOR_RADIUS_PX:g})")
    parser.add_argument("--snn-radius-px", type=finite_float, default=TRACK_SNN_RADIUS_PX,
                        help=f"SNN–SNN consistency radius ({TRACK_SNN_RADIUS_PX:g})")
    parser.add_argument("--miss-resets-suspicion", action=argparse.BooleanOptionalAction,
                        default=True,
                        help="a CNN run that finds no drone sets the suspicion to 0 "
                             "(FusionConfig.miss_resets_suspicion, the paper's Fig. 4D; on "
                             "by default)")
    parser.add_argument("--snn-trust", type=int, nargs=2, default=None,
                        metavar=("CHECKS", "AGREEING"),
                        help="the SNN-trust check: the SNN is the fused output only while at "
                             "least AGREEING of the last CHECKS CNN detections agreed with it "
                             "(FusionConfig.trust_window / trust_min_agreements; off by "
                             "default)")
    parser.add_argument("--snn-trust-unchecked", choices=("agree", "disagree"), default="agree",
                        help="with --snn-trust: checks not yet made count as agreeing (the "
                             "SNN is trusted until the CNN refutes it; default) or disagreeing")
    parser.add_argument("--follow-rotation", action="store_true",
                        help="the fused system moves the CNN's positions with the camera's "
                             "rotation since their frame, from the recording's gyro (a moving "
                             "camera; needs a gyro and intrinsics or --hfov)")
    parser.add_argument("--radius-px", type=finite_float, default=50.0, help="accuracy radius (50)")
    parser.add_argument("--event-mode", choices=("dvs", "diff"), default=None,
                        help="video input: DVS emulation or frame differencing (default dvs)")
    parser.add_argument("--max-frames", type=int, default=None, help="video input: frames read")
    add_filter_config_arguments(parser, "--filter-config")
    add_hfov_argument(parser)
    add_reader_arguments(parser)
    parser.add_argument("--out", default=None,
                        help="output CSV (default: <input name>.track.csv here)")
    parser.add_argument("--video", default=None,
                        help="annotated video (default: <input name>.track.mp4 here)")
    parser.add_argument("--no-video", action="store_true", help="skip the annotated video")
    parser.add_argument("--slow", action="store_true",
                        help="video: one SNN epoch per frame (slow motion) instead of real time")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def fusion_config(args: argparse.Namespace) -> FusionConfig:
    """Algorithm 2's settings from the command line (FusionConfig defaults where not given)."""
    from spikefuse.fusion import FusionConfig

    kwargs = {k: getattr(args, k) for k in ("anchor_radius_px", "snn_radius_px")
              if getattr(args, k) is not None}
    if args.snn_trust is not None:
        checks, agreeing = args.snn_trust
        if not 1 <= checks <= 32:
            raise ValueError(f"--snn-trust CHECKS must be in 1..32; got {checks}")
        if not 0 <= agreeing <= checks:
            raise ValueError(f"--snn-trust AGREEING must be in 0..CHECKS ({checks}); got "
                             f"{agreeing}")
        kwargs.update(trust_window=checks, trust_min_agreements=agreeing,
                      trust_unchecked=args.snn_trust_unchecked == "agree")
    return FusionConfig(**kwargs, miss_resets_suspicion=bool(args.miss_resets_suspicion))


def _open_input(args: argparse.Namespace):
    from spikefuse.cli.inputs import reader_options, video_reader_options
    from spikefuse.events import open_recording
    from spikefuse.events.video import VIDEO_SUFFIXES

    src = Path(args.input)
    is_video = src.suffix.lower() in VIDEO_SUFFIXES
    timed = args.labels is not None and _is_timed_labels(Path(args.labels))
    if args.labels is not None and not is_video and not timed:
        raise ValueError(f"--labels {args.labels}: a recording's labels are a CSV of "
                         "t_us, x, y[, w, h] (the drone-videos frame labels are for videos)")
    kwargs = video_reader_options(src, max_frames=("--max-frames", args.max_frames),
                                  mode=("--event-mode", args.event_mode))
    if is_video:
        kwargs["labels"] = None if timed else "auto" if args.labels is None else args.labels
    kwargs.update(reader_options(src, args))
    truth = None
    if timed:
        from spikefuse.events.labels import read_track_labels

        truth = read_track_labels(args.labels)
    rec = open_recording(src, **kwargs)
    if truth is not None:
        rec.ground_truth = truth
    return rec


def _is_timed_labels(path: Path) -> bool:
    """Whether a label CSV is ``t_us, x, y[, w, h]`` (else the drone-videos frame format)."""
    if not path.is_file():
        raise ValueError(f"--labels {path} does not exist")
    with path.open(newline="") as fh:
        head = fh.readline()
    return head.split(",")[0].strip() == "t_us"


def format_table(reports: dict) -> str:
    """The three streams' metrics as an aligned text table."""
    cols = ("stream", "outputs", "accuracy", "tracking_accuracy", "recall", "false_alarm_rate",
            "median_error_px", "throughput_hz", "median_latency_ms")
    rows = [r.row() for r in reports.values()]

    def cell(v) -> str:
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
        return str(v)

    table = [list(cols)] + [[cell(r[c]) for c in cols] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(cols))]
    return "\n".join("  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True))
                     for row in table)


def run(args: argparse.Namespace) -> int:
    from spikefuse.detect.infer import FrameDetector
    from spikefuse.fusion import CnnSchedule
    from spikefuse.fusion.track import missing_rotation_inputs, track_recording

    src = Path(args.input)
    out_path = Path(args.out) if args.out else Path.cwd() / f"{src.stem}.track.csv"
    check_output(out_path, args.overwrite, (".csv",))
    video_path = None
    if not args.no_video:
        video_path = Path(args.video) if args.video else Path.cwd() / f"{src.stem}.track.mp4"
        check_output(video_path, args.overwrite, (".mp4",))
        if video_path.resolve() == out_path.resolve():
            raise ValueError("--out and --video must be different files")
    elif args.video is not None:
        raise ValueError("--video and --no-video exclude each other")
    for name in ("cnn_latency_ms", "snn_latency_ms", "cnn_period_ms"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > (0 if name != "snn_latency_ms"
                                                             else -1e-12)):
            raise ValueError(f"--{name.replace('_', '-')} must be a positive number; got {v}")
    if not args.radius_px > 0:
        raise ValueError("--radius-px must be > 0")
    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError("--max-frames must be ≥ 1")

    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be ≥ 1; got {args.threads}")
    from spikefuse.events.video import VIDEO_SUFFIXES

    if args.follow_rotation and src.suffix.lower() in VIDEO_SUFFIXES:
        raise ValueError(f"{src}: --follow-rotation needs a gyro and camera intrinsics; a "
                         "video has neither")
    fusion = fusion_config(args)
    detector = FrameDetector.from_checkpoint(args.detector, args.score_threshold,
                                             threads=args.threads, verifier=args.verifier)
    start = time.perf_counter()
    with _open_input(args) as rec:
        if rec.frames is None:
            raise ValueError(f"{src}: has no RGB frames for the CNN")
        preset = build_preset(args, rec.sensor_size)
        cfg = preset.config
        note = apply_hfov(args, rec)
        if note is not None:
            print(f"note: {note}")
        missing = missing_rotation_inputs(rec) if args.follow_rotation else None
        if missing is not None:
            hint = " (pass --hfov DEG)" if missing == "no intrinsics" and \
                rec.self_velocity is None else ""
            raise ValueError(f"{src}: --follow-rotation needs a gyro and camera intrinsics; it "
                             f"has {missing}{hint}")
        turn = turning_note(rec) if not args.follow_rotation else None
        if turn is not None:
            print(f"note: {turn}")
        sched_kwargs = {"mode": args.schedule}
        if args.cnn_period_ms is not None:
            sched_kwargs["period_us"] = int(round(args.cnn_period_ms * 1000))
        schedule = CnnSchedule(**sched_kwargs)
        if args.cnn_latency_ms is None:
            from spikefuse.cli.progress import note

            note("measuring the detector's latency on this host…",
                 getattr(args, "quiet", False))
            latency_ms = detector.measure_latency_ms(rec.sensor_size)
            how = "measured on this host"
        else:
            latency_ms, how = float(args.cnn_latency_ms), "given"
        snn_lat = None if args.snn_latency_ms is None else int(round(args.snn_latency_ms * 1e3))
        from spikefuse.cli.progress import announce_compile, progress_bar
        from spikefuse.snn import kernels

        quiet = getattr(args, "quiet", False)
        announce_compile("the filter's", kernels, quiet=quiet)
        result = track_recording(rec, preset, detector, int(round(latency_ms * 1000)), fusion,
                                 schedule, snn_lat, args.radius_px,
                                 follow_rotation=args.follow_rotation, progress=not quiet)
        with staged_outputs(out_path, video_path, overwrite=args.overwrite) as (tmp_csv,
                                                                                tmp_video):
            with tmp_csv.open("w", newline="") as fh:
                table = csv.writer(fh)
                table.writerow(CSV_COLUMNS)
                for name, stream in result.streams().items():
                    a = stream.arrays()
                    fused = name == "fused"
                    for k in range(len(stream)):
                        x, y = a["position"][k]
                        table.writerow([name, int(a["t_us"][k]), int(a["found"][k]),
                                        f"{x:.2f}", f"{y:.2f}", int(a["latency_us"][k]),
                                        int(a["source"][k]) if fused else "",
                                        int(a["suspicion"][k]) if fused else "",
                                        int(a["snn_trusted"][k]) if fused else ""])
            if tmp_video is not None:
                from spikefuse.fusion.overlay import recording_panels

                fps = float((rec.provenance or {}).get("fps", 30.0) or 30.0)
                panels = recording_panels(rec, result, preset, fps, slow=args.slow,
                                          suspicion_threshold=fusion.suspicion_threshold,
                                          title=src.name)
                first = next(panels)
                writer = mp4_writer(tmp_video, fps, (first.shape[1], first.shape[0]),
                                    video_path)
                n_epochs = result.snn.epoch_end_us.size
                n_video = n_epochs if args.slow else math.ceil(
                    n_epochs * cfg.epoch_us * fps / 1e6)
                try:
                    for img in progress_bar(itertools.chain([first], panels), total=n_video,
                                            desc="video", unit="frame", quiet=quiet):
                        writer.write(img)
                finally:
                    writer.release()
    wall = time.perf_counter() - start
    n_ep = result.snn.epoch_end_us.size
    print(f"{src.name}: {n_ep} epochs of {cfg.epoch_us} µs; CNN latency {latency_ms:.1f} ms "
          f"({how}), SNN latency {result.snn_latency_us / 1000:.3f} ms; fused schedule "
          f"{schedule.mode}: {len(result.fused_timeline.cnn_runs)} CNN runs, CNN-only: "
          f"{len(result.cnn_timeline.cnn_runs)}")
    if result.reports is None:
        print("no ground truth: no scores (pass --labels for a video)")
    else:
        print(format_table(result.reports))
    print(f"{wall:.1f} s in all; wrote {out_path}"
          + (f" and {video_path}" if video_path is not None else ""))
    return 0
