"""The detector's score threshold for the chase, chosen on frames the protocol never scores.

    python eval/score_threshold.py --out out/score_threshold --jobs 2

Flies CNN-only chases (default: both forests × the four trajectories × seeds 10 and 11, none
of them a protocol seed; the protocol's camera, 320×240, and prey, 6 m ahead at 3 m/s)
steering on the shipped detector at its own threshold (``--steer-threshold``,
:data:`~spikefuse.detect.infer.DEFAULT_SCORE_THRESHOLD`, so the frames do not depend on the
candidates), records for every frame the CNN ran on the prey's visibility, the detector's top
drone score and its box centre's distance to the true centre, and sweeps the threshold
(:func:`spikefuse.metrics.threshold_sweep`: a hit is the prey visible, top score ≥ t and the
box centre within ``--radius-px``). Prints the sweep and the threshold with the highest F1
(:func:`spikefuse.metrics.best_threshold`) and writes ``frames.csv`` and ``sweep.csv``.
This is how :data:`spikefuse.sim.chase_protocol.CHASE_SCORE_THRESHOLD` was chosen. (Its
real-video counterpart, per threshold on the held-out drone videos, is
``eval/detector_thresholds.py``.)
"""

from __future__ import annotations

import argparse
import csv
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spikefuse.sim.chase_protocol import (  # noqa: E402
    PROTOCOL_CNN_LATENCY_MS,
    PROTOCOL_TRAJECTORIES,
    PROTOCOL_WORLDS,
    chase_cnn_latency_ms,
)

FRAME_COLUMNS = ("world", "trajectory", "seed", "visible", "top_score", "centre_error_px")


def frame_scores(job: dict) -> list[dict]:
    """One CNN-only chase; per frame the CNN ran on: the prey visible, the top score and the
    top box centre's error (px, NaN without a box or a visible prey)."""
    import torch

    from spikefuse.detect.infer import FrameDetector
    from spikefuse.sim.chase import run_chase
    from spikefuse.sim.chase_protocol import ChaseJob, chase_setup

    torch.set_num_threads(1)
    detector = FrameDetector.from_checkpoint(job["detector"], verifier=job["verifier"],
                                             score_threshold=job["steer_threshold"])
    frames: list[dict] = []

    def detect(payload):  # the chase's oracle payload: (rgb, the frame's ground truth)
        rgb, truth = payload
        d = detector(rgb)
        visible = truth is not None and bool(truth.visible)
        err = float("nan")
        if visible and d.box is not None:
            err = float(np.hypot((d.box[0] + d.box[2]) / 2 - truth.center[0],
                                 (d.box[1] + d.box[3]) / 2 - truth.center[1]))
        frames.append({"world": job["world"], "trajectory": job["trajectory"],
                       "seed": job["seed"], "visible": int(visible), "top_score": d.score,
                       "centre_error_px": err})
        return d

    sim, fcfg, chase = chase_setup(ChaseJob(world=job["world"], trajectory=job["trajectory"],
                                            seed=job["seed"], mode="cnn",
                                            latency_ms=job["latency_ms"],
                                            seconds=job["seconds"]))
    run_chase(sim, chase, detect, oracle=True, filter_config=fcfg)
    return frames


def main(argv: list[str] | None = None) -> int:
    from spikefuse.cli.inputs import MEASURED, finite_float, latency_ms_or_measured
    from spikefuse.cli.outputs import check_output_folder, staged_outputs
    from spikefuse.detect.infer import DEFAULT_SCORE_THRESHOLD, check_score_threshold
    from spikefuse.metrics import best_threshold, threshold_sweep
    from spikefuse.sim.chase_report import format_rows
    from spikefuse.sim.world import load_world

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="out/score_threshold", help="output folder")
    p.add_argument("--worlds", nargs="+", default=list(PROTOCOL_WORLDS))
    p.add_argument("--trajectories", nargs="+", default=list(PROTOCOL_TRAJECTORIES),
                   choices=PROTOCOL_TRAJECTORIES)
    p.add_argument("--seeds", type=int, nargs="+", default=[10, 11])
    p.add_argument("--seconds", type=finite_float, default=4.0, help="chase length (4 s)")
    p.add_argument("--detector", default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--verifier", default="none", help="the detector's second stage (none)")
    p.add_argument("--steer-threshold", type=finite_float, default=DEFAULT_SCORE_THRESHOLD,
                   help="the threshold the chases steer on (the detector's own, "
                        f"{DEFAULT_SCORE_THRESHOLD})")
    p.add_argument("--cnn-latency-ms", type=latency_ms_or_measured,
                   default=PROTOCOL_CNN_LATENCY_MS,
                   help=f"CNN latency, ms (default {PROTOCOL_CNN_LATENCY_MS:g}, the protocol's), "
                        f"or {MEASURED!r}: the detector's, timed here, 1 thread")
    p.add_argument("--radius-px", type=finite_float, default=50.0, help="hit radius (50 px)")
    p.add_argument("--step", type=finite_float, default=0.05,
                   help="threshold step of the sweep over (0, 1) (0.05)")
    p.add_argument("--jobs", type=int, default=1, help="parallel processes (1)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run's files")
    args = p.parse_args(argv)
    check_score_threshold(args.steer_threshold, "--steer-threshold")
    if not 0 < args.step < 1 or not args.radius_px > 0 or args.jobs < 1 or args.seconds <= 0:
        raise ValueError("--step must be in (0, 1), --radius-px > 0, --jobs ≥ 1, --seconds > 0")
    if any(s < 0 for s in args.seeds):
        raise ValueError(f"--seeds must be ≥ 0; got {args.seeds}")
    for world in args.worlds:
        load_world(world)
    out = check_output_folder(Path(args.out), "the sweep writes a folder")
    names = [out / "frames.csv", out / "sweep.csv"]
    if any(n.exists() for n in names) and not args.overwrite:
        raise ValueError(f"{out} holds an earlier sweep; pass --overwrite to replace it")
    latency_ms, how = chase_cnn_latency_ms(args.cnn_latency_ms, args.detector, args.verifier,
                                           (320, 240))
    print(f"CNN latency {latency_ms:.1f} ms ({how}); steering at {args.steer_threshold:g}")
    jobs = [{"world": w, "trajectory": t, "seed": s, "seconds": args.seconds,
             "detector": args.detector, "verifier": args.verifier,
             "steer_threshold": args.steer_threshold, "latency_ms": latency_ms}
            for w in args.worlds for t in args.trajectories for s in args.seeds]
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            per_chase = list(pool.map(frame_scores, jobs))
    else:
        per_chase = [frame_scores(j) for j in jobs]
    frames = [f for chase in per_chase for f in chase]
    thresholds = np.round(np.arange(args.step, 1.0 - 1e-9, args.step), 6)
    sweep = threshold_sweep(np.array([f["visible"] for f in frames], dtype=bool),
                            np.array([f["top_score"] for f in frames], dtype=float),
                            np.array([f["centre_error_px"] for f in frames], dtype=float),
                            thresholds, args.radius_px)
    best = best_threshold(sweep)
    out.mkdir(parents=True, exist_ok=True)
    with staged_outputs(*names) as temps:
        for path, rows, cols in ((temps[0], frames, FRAME_COLUMNS),
                                 (temps[1], sweep, list(sweep[0]))):
            with path.open("w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(cols))
                w.writeheader()
                w.writerows(rows)
    print(f"{len(jobs)} CNN-only chases, {len(frames)} frames the CNN ran on, "
          f"{sum(f['visible'] for f in frames)} with the prey visible")
    print(format_rows(sweep, ("threshold", "hits", "wrong_claims", "misses", "recall", "f1")))
    print(f"highest F1: {best['f1']:.3f} at threshold {best['threshold']:.2f} "
          f"(recall {best['recall']:.3f}, {best['wrong_claims']} wrong claims)")
    print(f"wrote {names[0]} and {names[1]}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "score_threshold.py"))
