"""``spikefuse dataset``: many simulated sequences with frame labels, in the drone-videos layout.

Example::

    spikefuse dataset --worlds sparse-forest dense-forest --trajectories straight zigzag \\
        --seeds 0-4 --seconds 3 --out data/sim

writes, for every (world, trajectory, seed) — the layout of ``data/drone-videos`` (its README),
so :mod:`spikefuse.events.labels` and a detector's data module read it as they read the real
videos::

    OUT/
        index.csv              video, class, distance_bin, drone_type, labelled_frames,
                               video_frames, label_rows, width, height, fps
                               + world, trajectory, seed, prey_speed_m_s, predator,
                                 visible_frames, recording
        videos/<name>.mp4      the RGB frames (mp4v)
        labels/<name>.csv      frame, present, x, y, w, h  (box px, top-left, 1 decimal;
                               empty cells when absent) — one row per frame
        recordings/<name>.h5   with --recordings: the whole recording (events, IMU, depth …)
        dataset.json           the settings of the run

``<name>`` is ``S_<world>_<trajectory>_<seed:03d>``. ``class`` is ``drone``; ``distance_bin``
is ``close`` (median distance while visible < 10 m), ``medium`` (< 25 m) or ``distant``;
``drone_type`` names the synthetic quadrotor and its span. Labels are the simulator's exact
amodal boxes clipped to the frame, ``present`` = the prey is in the frame and not wholly
occluded.

Without ``--recordings`` the sequences are rendered at the frame rate only (no events, no
depth), which is what a detector needs and several times faster.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spikefuse.cli.inputs import finite_float
from spikefuse.cli.outputs import check_output_folder
from spikefuse.cli.simulate_cmd import Mp4Writer, add_sim_arguments, config_from_args
from spikefuse.parallel import add_engine_arguments

HELP = "write many simulated sequences (videos + frame labels + index.csv, optional recordings)"

INDEX_EXTRA_COLUMNS = ("world", "trajectory", "seed", "prey_speed_m_s", "predator",
                       "visible_frames", "recording")
"""Columns of the dataset's ``index.csv`` beyond the drone-videos ones."""


def parse_seeds(text: str) -> list[int]:
    """``"0-4"``, ``"1,3,7"`` or ``"0-2,9"`` → a sorted list of distinct seeds."""
    seeds: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part[1:]:
                i = part.index("-", 1)
                lo, hi = int(part[:i]), int(part[i + 1:])
                if hi < lo:
                    raise ValueError
                seeds.update(range(lo, hi + 1))
            else:
                seeds.add(int(part))
        except ValueError:
            raise ValueError(f"--seeds must look like 0-4 or 1,3,7; got {text!r}") from None
    if not seeds:
        raise ValueError("--seeds names no seed")
    if min(seeds) < 0:
        raise ValueError(f"--seeds must be ≥ 0; got {text!r}")
    return sorted(seeds)


def sequence_name(world: str, trajectory: str, seed: int) -> str:
    """The file stem of one sequence, e.g. ``S_sparse-forest_zigzag_003``."""
    stem = Path(world).stem
    return f"S_{stem}_{trajectory}_{seed:03d}"


def distance_bin(median_distance_m: float) -> str:
    """``close`` (< 10 m), ``medium`` (< 25 m) or ``distant`` (otherwise, or never seen)."""
    if median_distance_m < 10:
        return "close"
    if median_distance_m < 25:
        return "medium"
    return "distant"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--worlds", nargs="+", default=["sparse-forest"],
                        help="world names (configs/worlds) or YAML paths")
    parser.add_argument("--trajectories", nargs="+", default=["zigzag"],
                        help="prey trajectories: straight, sinusoid, zigzag, escape")
    parser.add_argument("--seeds", default="0-4", help="seeds, e.g. 0-4 or 1,3,7")
    parser.add_argument("--seconds", type=finite_float, default=3.0, help="seconds per sequence")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--recordings", action="store_true",
                        help="also write each sequence's full HDF5 recording")
    parser.add_argument("--overwrite", action="store_true",
                        help="write into a folder that already holds a dataset")
    add_engine_arguments(parser, "sequences")
    parser.add_argument("--start-spread", type=finite_float, default=15.0, metavar="DEG",
                        help="seeded spread of the prey's start bearing (±DEG) and elevation "
                             "(±DEG/2), for variety (default 15; 0 = straight ahead)")
    add_sim_arguments(parser)


def _fmt(v: float) -> str:
    return f"{v:.1f}"


def write_label_csv(path: Path, present, boxes) -> None:
    """Writes one label CSV (``frame, present, x, y, w, h``; empty box cells when absent)."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "present", "x", "y", "w", "h"])
        for i, (p, b) in enumerate(zip(present, boxes, strict=True)):
            if p:
                w.writerow([i, 1, *(_fmt(float(v)) for v in b)])
            else:
                w.writerow([i, 0, "", "", "", ""])


@dataclass(frozen=True)
class SequenceTask:
    """One sequence of a dataset: what :func:`simulate_sequence` makes.

    Attributes:
        out: the dataset folder (``videos/``, ``labels/``, ``recordings/`` exist).
        world: the world's name or YAML path.
        trajectory: the prey trajectory's kind.
        seed: the seed.
        config: the simulation settings (:class:`~spikefuse.sim.simulate.SimConfig`).
        recordings: also write the whole recording.
    """

    out: str
    world: str
    trajectory: str
    seed: int
    config: Any
    recordings: bool


def simulate_sequence(task: SequenceTask) -> dict[str, Any]:
    """Simulates one sequence and writes its video, labels (and recording); returns its
    ``index.csv`` row."""
    import numpy as np

    from spikefuse.events.hdf5 import read_hdf5
    from spikefuse.sim.simulate import frame_labels, simulate

    out, cfg = Path(task.out), task.config
    name = sequence_name(task.world, task.trajectory, task.seed)
    video_path = out / "videos" / f"{name}.mp4"
    rec_path = out / "recordings" / f"{name}.h5" if task.recordings else None
    video = Mp4Writer(video_path, cfg.fps, overwrite=True)
    try:
        rec = simulate(cfg, rec_path, progress=False, overwrite=True, on_frame=video)
    except BaseException:
        video.abort()
        raise
    video.close()
    with rec:
        _, present, boxes = frame_labels(rec)
        gt = rec.ground_truth
        frame_idx = np.searchsorted(gt.t_us, rec.frames.t_us)
        dist = gt.distance_m[frame_idx][present]
    if rec_path is not None:  # frames are embedded; check the file opens
        read_hdf5(rec_path).close()
    write_label_csv(out / "labels" / f"{name}.csv", present, boxes)
    n = int(present.size)
    return {
        "video": name, "class": "drone",
        "distance_bin": distance_bin(float(np.median(dist)) if dist.size else np.inf),
        "drone_type": f"synthetic quadrotor (span {cfg.prey_span_m:.2f} m)",
        "labelled_frames": n, "video_frames": n, "label_rows": n,
        "width": cfg.width, "height": cfg.height, "fps": f"{cfg.fps:.2f}",
        "world": Path(task.world).stem, "trajectory": task.trajectory, "seed": task.seed,
        "prey_speed_m_s": cfg.trajectory.speed_m_s, "predator": cfg.predator.kind,
        "visible_frames": int(present.sum()),
        "recording": "" if rec_path is None else f"recordings/{name}.h5",
    }


def sequence_runner():
    """:func:`spikefuse.parallel.run_tasks`' factory for :func:`simulate_sequence`."""
    return simulate_sequence


def run(args: argparse.Namespace) -> int:
    from spikefuse.parallel import TaskFailure, run_tasks
    from spikefuse.sim.world import load_world

    out = check_output_folder(Path(args.out), "the dataset is a folder")
    seeds = parse_seeds(args.seeds)
    if args.seconds <= 0:
        raise ValueError("--seconds must be > 0")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be ≥ 1; got {args.jobs}")
    if (out / "index.csv").exists() and not args.overwrite:
        raise ValueError(f"{out} already holds a dataset (index.csv); pass --overwrite")
    jobs = [(w, tr, s) for w in args.worlds for tr in args.trajectories for s in seeds]
    extra = {"seconds": args.seconds}
    if not args.recordings:
        extra["events"] = False
        extra["depth"] = {"fps": 0.0}
    # validate every combination before writing anything
    configs = [config_from_args(args, world=w, seed=s, trajectory={
        "kind": tr, "start_spread_deg": args.start_spread}, **extra) for w, tr, s in jobs]
    for cfg in configs:
        load_world(cfg.world, **dict(cfg.world_overrides))
    for sub in ("videos", "labels") + (("recordings",) if args.recordings else ()):
        (out / sub).mkdir(parents=True, exist_ok=True)
    tasks = [SequenceTask(str(out), w, tr, s, cfg, bool(args.recordings))
             for (w, tr, s), cfg in zip(jobs, configs, strict=True)]
    start = time.perf_counter()
    rows, failures = [], []
    for _, row in run_tasks(tasks, sequence_runner, jobs=args.jobs, ray=args.ray,
                            retries=args.retries, desc="dataset",
                            quiet=args.no_progress or getattr(args, "quiet", False)):
        (failures if isinstance(row, TaskFailure) else rows).append(row)
    if failures:
        names = ", ".join(sequence_name(tasks[f.index].world, tasks[f.index].trajectory,
                                        tasks[f.index].seed) + f" ({f.error})"
                          for f in failures)
        raise ValueError(f"{len(failures)} of {len(tasks)} sequences failed after "
                         f"{args.retries + 1} attempts, no index.csv written: {names}")
    from spikefuse.events.labels import INDEX_COLUMNS

    with (out / "index.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(INDEX_COLUMNS) + list(INDEX_EXTRA_COLUMNS))
        w.writeheader()
        w.writerows(rows)
    with (out / "dataset.json").open("w") as fh:
        json.dump({"generator": "spikefuse dataset", "worlds": args.worlds,
                   "trajectories": args.trajectories, "seeds": seeds,
                   "seconds": args.seconds, "recordings": bool(args.recordings),
                   "configs": {r["video"]: c.to_dict() for r, c in
                               zip(rows, configs, strict=True)}}, fh, indent=1)
    elapsed = time.perf_counter() - start
    print(f"wrote {len(rows)} sequences to {out} in {elapsed:.1f} s "
          f"({sum(r['visible_frames'] for r in rows)} labelled drone frames)")
    return 0


__all__ = ["HELP", "INDEX_EXTRA_COLUMNS", "SequenceTask", "add_arguments", "distance_bin",
           "parse_seeds", "run", "sequence_name", "sequence_runner", "simulate_sequence",
           "write_label_csv"]
