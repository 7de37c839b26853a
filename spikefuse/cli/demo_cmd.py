"""``spikefuse demo``: the built-in closed-loop chase, CNN-only against fused.

1. Loads the shipped default detector (:func:`spikefuse.detect.infer.default_checkpoint`) and
   measures its latency on this host at the sim's frame size (or takes ``--cnn-latency-ms``).
2. Flies the same chase twice in a default world (sparse forest, a zigzagging prey): once
   steering on the CNN alone (run at its maximum rate), once on the fusion (the SNN every
   epoch, the CNN on the adaptive schedule with the on-demand trigger) — the simulator renders
   the frames and emulates the events and IMU as the predator moves.
3. Prints the comparison table (time with the prey in view and in the field of view, escapes,
   distances, accuracy and tracking accuracy of the steering stream, throughput, latency) and
   writes to the output folder: ``results.csv``, ``paths.png`` and ``distance.png`` (like the
   paper's Fig. 6), ``accuracy_latency.png`` (like Fig. 7) and ``chase_fused.mp4`` (the fused
   run's frames with events, SNN point, CNN box, fused point and suspicion).

Every figure it prints is measured in the run. ``--oracle`` replaces the detector by the ground
truth (a stand-in for trying the loop without a checkpoint; its CNN figures are not a
detector's).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from spikefuse.cli.inputs import finite_float
from spikefuse.cli.outputs import check_output_folder

HELP = "the built-in closed-loop chase: CNN-only against fused, table, plots and video"

_OUTPUTS = ("results.csv", "paths.png", "distance.png", "accuracy_latency.png",
            "chase_fused.mp4")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    parser.add_argument("--world", default="sparse-forest", help="world (sparse-forest)")
    parser.add_argument("--trajectory", default="zigzag",
                        choices=("straight", "sinusoid", "zigzag", "escape"),
                        help="prey trajectory (zigzag)")
    parser.add_argument("--seconds", type=finite_float, default=4.0, help="chase length (4.0 s)")
    parser.add_argument("--size", default="320x240", help="camera WxH in px (320x240)")
    parser.add_argument("--prey-speed", type=finite_float, default=3.0, help="prey speed (3 m/s)")
    parser.add_argument("--prey-distance", type=finite_float, default=6.0,
                        help="prey start distance (6 m)")
    parser.add_argument("--detector", default=None, help="detector checkpoint (the shipped one)")
    parser.add_argument("--oracle", action="store_true",
                        help="use the ground truth as the CNN (no checkpoint needed)")
    parser.add_argument("--verifier", default="none",
                        help="the detector's second stage: none (the default here: the "
                        "verifier, trained on real videos, rejects many simulated "
                        "dense-forest drones), auto, or a verifier file")
    parser.add_argument("--score-threshold", type=finite_float, default=None,
                        help="the detector finds a drone when its top score is at least this "
                        "(default: FrameDetector's, "
                        "spikefuse.detect.infer.DEFAULT_SCORE_THRESHOLD)")
    parser.add_argument("--cnn-latency-ms", type=finite_float, default=None,
                        help="CNN latency (default: the detector's, measured on this host)")
    parser.add_argument("--hist-bin", type=int, default=10,
                        help="the filter's layer-4 bin width in px (10)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the outputs of an earlier run in --out")


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must look like 320x240; got {text!r}") from None
    if not (32 <= w <= 1280 and 32 <= h <= 1024):
        raise ValueError(f"--size must be between 32x32 and 1280x1024; got {text!r}")
    return w, h


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from spikefuse.cli.outputs import mp4_writer
    from spikefuse.sim.chase import ChaseConfig, oracle_detector, run_chase
    from spikefuse.sim.chase_report import (
        chase_row,
        format_rows,
        latency_accuracy_points,
        plot_accuracy_latency,
        plot_distance,
        plot_paths,
    )
    from spikefuse.sim.simulate import SimConfig
    from spikefuse.sim.trajectories import TrajectoryConfig
    from spikefuse.snn.config import FilterConfig

    width, height = _parse_size(args.size)
    if not 0.5 <= args.seconds <= 60:
        raise ValueError(f"--seconds must be in [0.5, 60]; got {args.seconds}")
    if args.cnn_latency_ms is not None and not args.cnn_latency_ms > 0:
        raise ValueError("--cnn-latency-ms must be > 0")
    if args.oracle and args.detector is not None:
        raise ValueError("--oracle and --detector exclude each other")
    if args.score_threshold is not None:
        from spikefuse.detect.infer import check_score_threshold

        check_score_threshold(args.score_threshold, "--score-threshold")
        if args.oracle:
            raise ValueError("--score-threshold is the detector's; the oracle has none")
    sim = SimConfig(world=args.world, seconds=float(args.seconds), width=width, height=height,
                    trajectory=TrajectoryConfig(kind=args.trajectory,
                                                speed_m_s=float(args.prey_speed),
                                                start_distance_m=float(args.prey_distance)),
                    seed=int(args.seed))
    fcfg = FilterConfig(width=width, height=height, epoch_us=sim.epoch_us,
                        hist_bin=int(args.hist_bin))
    out = check_output_folder(Path(args.out), "the demo writes a folder")
    out.mkdir(parents=True, exist_ok=True)
    existing = [name for name in _OUTPUTS if (out / name).exists()]
    if existing and not args.overwrite:
        raise ValueError(f"{out} already holds {', '.join(existing)}; pass --overwrite to "
                         "replace them")
    clock = time.perf_counter()

    if args.oracle:
        detect, oracle, what = oracle_detector(), True, "ground truth (oracle stand-in)"
        latency_ms = 63.0 if args.cnn_latency_ms is None else float(args.cnn_latency_ms)
        how = "given" if args.cnn_latency_ms is not None else "assumed (oracle)"
    else:
        from spikefuse.detect.infer import (
            DEFAULT_SCORE_THRESHOLD,
            FrameDetector,
            default_checkpoint,
        )

        ckpt = Path(args.detector) if args.detector else default_checkpoint()
        detect = FrameDetector.from_checkpoint(
            ckpt, verifier=args.verifier, score_threshold=DEFAULT_SCORE_THRESHOLD
            if args.score_threshold is None else args.score_threshold)
        oracle, what = False, f"{ckpt.name}"
        if args.cnn_latency_ms is None:
            latency_ms = detect.measure_latency_ms((width, height))
            how = "measured on this host"
        else:
            latency_ms, how = float(args.cnn_latency_ms), "given"
    print(f"[1/3] detector: {what}; latency {latency_ms:.1f} ms ({how})")

    results, rows, frames = {}, [], []
    for mode in ("cnn", "fused"):
        t0 = time.perf_counter()
        on_frame = (lambda t, rgb: frames.append((t, rgb.copy()))) if mode == "fused" else None
        res, ctl, rec = run_chase(sim, ChaseConfig(mode=mode, cnn_latency_ms=latency_ms,
                                                   seed=args.seed),
                                  detect, oracle=oracle, on_frame=on_frame, filter_config=fcfg)
        results[mode] = res
        rows.append(chase_row(res, world=args.world, trajectory=args.trajectory,
                              seed=args.seed))
        if mode == "fused":
            fused_ctl, fused_rec = ctl, rec
        print(f"[2/3] {mode:>5} chase: {args.seconds:g} s simulated in "
              f"{time.perf_counter() - t0:.1f} s")

    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    title = f"{args.world}, {args.trajectory} prey, seed {args.seed}"
    plot_paths(results, out / "paths.png", title)
    plot_distance(results, out / "distance.png", title)
    points = {k: [latency_accuracy_points(r)[k] for r in results.values()]
              for k in ("snn", "cnn", "fused")}
    points["cnn"] = [latency_accuracy_points(results["cnn"])["cnn"]]
    points["fused"] = [latency_accuracy_points(results["fused"])["fused"]]
    plot_accuracy_latency(points, out / "accuracy_latency.png", title)
    _write_video(out / "chase_fused.mp4", frames, fused_ctl, fused_rec, mp4_writer, np)

    print("[3/3] closed-loop chase, steering on CNN-only vs fused (measured in this run):")
    print(format_rows(rows, ("mode", "in_view", "in_fov", "escapes", "min_distance_m",
                             "final_distance_m", "accuracy", "tracking_accuracy",
                             "throughput_hz", "median_latency_ms", "fused_latency_ms")))
    print("streams of the fused run:")
    print(format_rows([r.row() for r in results["fused"].reports.values()],
                      ("stream", "outputs", "accuracy", "tracking_accuracy", "recall",
                       "throughput_hz", "median_latency_ms")))
    print(f"wrote {', '.join(_OUTPUTS)} to {out}/ in {time.perf_counter() - clock:.1f} s")
    return 0


def _write_video(path: Path, frames, controller, recording, mp4_writer, np) -> None:
    """The fused run's frames with its events and outputs drawn (see the module notes)."""
    import cv2

    if not frames:
        return
    tl = controller.timeline
    snn, fused = tl.streams["snn"], tl.streams["fused"].arrays()
    h, w = frames[0][1].shape[:2]
    period = int(frames[1][0] - frames[0][0]) if len(frames) > 1 else 33_333
    writer = mp4_writer(path, 1e6 / period, (w, h), path)
    events = recording.events
    try:
        for t, rgb in frames:
            img = (cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) * 0.5).astype(np.uint8)
            ev = events.slice_time(t - period, t) if hasattr(events, "slice_time") else None
            if ev is not None and ev.size:
                img[ev["y"], ev["x"]] = (255, 255, 255)
            j = snn.latest_at(t)
            if j >= 0 and snn.found[j]:
                cv2.circle(img, (int(snn.position[j][0]), int(snn.position[j][1])), 6,
                           (0, 255, 255), 1)
            done = [r for r in tl.cnn_runs if r.available_t_us <= t]
            if done and done[-1].found and done[-1].box is not None:
                x0, y0, x1, y1 = (int(round(v)) for v in done[-1].box)
                cv2.rectangle(img, (x0, y0), (x1, y1), (0, 255, 0), 2)
            f = int(np.searchsorted(fused["t_us"], t, side="right") - 1)
            if f >= 0 and fused["found"][f]:
                x, y = fused["position"][f]
                cv2.drawMarker(img, (int(x), int(y)), (0, 0, 255), cv2.MARKER_CROSS, 14, 2)
            if f >= 0:
                cv2.putText(img, f"{t / 1e6:5.2f} s  suspicion {int(fused['suspicion'][f])}",
                            (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                            cv2.LINE_AA)
            writer.write(img)
    finally:
        writer.release()
