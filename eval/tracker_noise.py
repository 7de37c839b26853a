"""The target tracker's measurement noise, estimated from chases: CNN detections and event
readouts against the ground truth.

    python eval/tracker_noise.py                       # seeds 10 11, both forests, 4 trajectories
    python eval/tracker_noise.py --seeds 10 --jobs 2

Each chase steers on the tracker with CNN results alone (the event readouts are computed in
the gate at every epoch and recorded, not applied: ``ChaseConfig.readout_applies=False``), with
the shipped detector at the protocol's CNN latency. For each source the noise model of
:class:`~spikefuse.fusion.kalman.TrackerConfig` is fitted: ``σ = max(floor, k·box)`` with
``box = √(w·h)`` of the last CNN box (px). ``k`` is the robust standard deviation per axis
(1.4826 × the median absolute error) of the errors divided by the box size, the floor the
robust standard deviation of the errors of boxes under 10 px. Only samples with the prey
visible count; detections farther than 3 box sizes from the truth (false detections) are left
out of the CNN's fit and counted. The tracker's event noise is 4 × the readout's fitted ``k``
(its 4-epoch buffer correlates successive readouts: see ``TrackerConfig``).
"""

from __future__ import annotations

import argparse
import sys
from bisect import bisect_right
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spikefuse.sim.chase_protocol import (  # noqa: E402
    PROTOCOL_CNN_LATENCY_MS,
    PROTOCOL_TRAJECTORIES,
    PROTOCOL_WORLDS,
    ChaseJob,
    chase_setup,
)


def chase_errors(job: ChaseJob) -> tuple[np.ndarray, np.ndarray]:
    """Flies one chase; returns ``(cnn, event)`` arrays of rows ``(e_x, e_y, box_px)``."""
    import dataclasses

    import torch

    from spikefuse.detect.infer import FrameDetector
    from spikefuse.sim.chase import run_chase

    torch.set_num_threads(1)
    sim, fcfg, chase = chase_setup(job)
    chase = dataclasses.replace(chase, readout_applies=False,  # every epoch's readout logged
                                tracker=dataclasses.replace(chase.tracker, events_when="always"))
    det = FrameDetector.from_checkpoint(job.detector, score_threshold=job.score_threshold)
    _, ctl, rec = run_chase(sim, chase, det, filter_config=fcfg)
    gt = rec.ground_truth
    t = np.asarray(gt.t_us)
    cnn, ev = [], []
    for r in ctl.timeline.cnn_runs:
        i = bisect_right(t, r.frame_t_us) - 1
        if r.found and r.box is not None and i >= 0 and gt.visible[i]:
            box = float(np.sqrt(max(r.box[2] - r.box[0], 1) * max(r.box[3] - r.box[1], 1)))
            c = np.asarray(gt.center[i], dtype=float)
            cnn.append((r.position[0] - c[0], r.position[1] - c[1], box))
    for e, pos, _, _, _, box in ctl.timeline.readout_log:
        i = bisect_right(t, e) - 1
        if i >= 0 and gt.visible[i]:
            c = np.asarray(gt.center[i], dtype=float)
            ev.append((pos[0] - c[0], pos[1] - c[1], float(box)))
    return np.asarray(cnn, dtype=float).reshape(-1, 3), np.asarray(ev, dtype=float).reshape(-1, 3)


def fit_noise(err: np.ndarray) -> tuple[float, float]:
    """``(floor_px, k)`` of ``σ = max(floor, k·box)`` from rows ``(e_x, e_y, box_px)``
    (module notes)."""
    if err.size == 0:
        raise ValueError("no samples to fit the noise on")
    e = np.concatenate([err[:, 0], err[:, 1]])
    box = np.concatenate([err[:, 2], err[:, 2]])
    k = 1.4826 * float(np.median(np.abs(e) / box))
    small = box < 10
    floor = 1.4826 * float(np.median(np.abs(e[small]))) if small.sum() >= 10 else 1.0
    return max(floor, 0.5), k


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", nargs="+", default=list(PROTOCOL_WORLDS))
    p.add_argument("--trajectories", nargs="+", default=list(PROTOCOL_TRAJECTORIES))
    p.add_argument("--seeds", type=int, nargs="+", default=[10, 11])
    p.add_argument("--seconds", type=float, default=3.0, help="chase length, s (3)")
    p.add_argument("--cnn-latency-ms", type=float, default=PROTOCOL_CNN_LATENCY_MS)
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args(argv)
    if args.jobs < 1 or not args.seconds > 0:
        raise ValueError("--jobs must be ≥ 1 and --seconds > 0")
    from concurrent.futures import ProcessPoolExecutor

    jobs = [ChaseJob(world=w, trajectory=tr, seed=s, mode="fused",
                     latency_ms=args.cnn_latency_ms, seconds=args.seconds)
            for w in args.worlds for tr in args.trajectories for s in args.seeds]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(chase_errors, jobs))
    cnn = np.concatenate([r[0] for r in results])
    ev = np.concatenate([r[1] for r in results])
    false = np.hypot(cnn[:, 0], cnn[:, 1]) > 3 * cnn[:, 2]
    floor_c, k_c = fit_noise(cnn[~false])
    floor_e, k_e = fit_noise(ev)
    print(f"{len(jobs)} chases ({', '.join(args.worlds)}; seeds {args.seeds}; "
          f"{args.seconds:g} s; CNN latency {args.cnn_latency_ms:g} ms)")
    print(f"CNN detections: {len(cnn)} ({int(false.sum())} farther than 3 boxes left out); "
          f"median error {np.median(np.hypot(cnn[~false, 0], cnn[~false, 1])):.1f} px; "
          f"cnn_noise_floor_px={floor_c:.2f} cnn_noise_box_frac={k_c:.3f}")
    print(f"event readouts: {len(ev)}; median error {np.median(np.hypot(ev[:, 0], ev[:, 1])):.1f}"
          f" px; event_noise_floor_px={floor_e:.2f} event_noise_box_frac={k_e:.3f}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "tracker_noise.py"))
