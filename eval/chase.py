"""The paper's chase protocol: evasive trajectories × forests × seeds, CNN-only against fused.

    python eval/chase.py --out out/chase                      # shipped detector, full protocol
    python eval/chase.py --out out/chase --oracle             # ground-truth stand-in CNN
    python eval/chase.py --seconds 3 --seeds 0 --worlds sparse-forest --trajectories zigzag
    python eval/chase.py --out out/chase_pseudo --fusion consistent_output=anchor \
        anchor_follows_snn=false                              # the paper's pseudo-code fusion

Every run is a closed-loop chase (:func:`spikefuse.sim.chase.run_chase`). Rows go to
``results.csv`` as they finish (a rerun skips the runs already there); then ``summary.md``
(per world and mode: time in view, time in the field of view, escapes, accuracy, tracking
accuracy, throughput, latency; with both modes, fused against CNN-only run by run: longer /
shorter / equal, sign test),
``paths_<world>.png`` (Fig. 6-like: top-view paths per mode and the distance against time, one
trajectory and seed) and ``accuracy_latency.png`` (Fig. 7-like, every run) are written.
``--jobs`` runs chases in parallel processes (each with one torch thread). The CNN is the
shipped detector alone (``--verifier none``, the default here): with its verifier, trained on
real videos, the CNN-only chases kept the prey in view less in the dense forest (README).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spikefuse.sim.chase_report import (  # noqa: E402
    PAIRED_COLUMNS,
    ROW_COLUMNS,
    format_rows,
    paired_in_view,
)

TRAJECTORIES = ("straight", "sinusoid", "zigzag", "escape")
WORLDS = ("sparse-forest", "dense-forest")


def parse_fusion_overrides(items: list[str]) -> dict:
    """``FIELD=VALUE`` strings to :class:`~spikefuse.fusion.FusionConfig` keyword arguments.

    Args:
        items: e.g. ``["anchor_follows_snn=false", "consistent_output=anchor"]``; a value is
            read as JSON (``true``, ``false``, ``null``, numbers), else kept as text.

    Returns:
        The overrides, checked by applying them to the chase's default fusion
        (:func:`effective_fusion`, as the chases do).

    Raises:
        ValueError: for an item without ``=``, an unknown field, a field the chase sets
            itself (``miss_resets_suspicion``: use its flag) or a value FusionConfig rejects.
    """
    from spikefuse.fusion.tracker import FusionConfig

    names = {f.name for f in dataclasses.fields(FusionConfig)}
    out: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--fusion takes FIELD=VALUE; got {item!r}")
        if key not in names:
            raise ValueError(f"--fusion: {key!r} is not a FusionConfig field "
                             f"({', '.join(sorted(names))})")
        if key == "miss_resets_suspicion":
            raise ValueError("--fusion: use --miss-resets-suspicion for miss_resets_suspicion")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    effective_fusion(out, miss_resets_suspicion=False)
    return out


def _one(job: dict) -> tuple[dict, dict]:
    """Runs one chase in a worker; returns its row and plot data."""
    import torch

    from spikefuse.sim.chase import ChaseConfig, oracle_detector, run_chase
    from spikefuse.sim.chase_report import chase_row, latency_accuracy_points
    from spikefuse.sim.simulate import SimConfig
    from spikefuse.sim.trajectories import TrajectoryConfig
    from spikefuse.snn.config import FilterConfig

    torch.set_num_threads(1)
    if job["oracle"]:
        detect, oracle = oracle_detector(seed=job["seed"]), True
    else:
        from spikefuse.detect.infer import FrameDetector

        detect, oracle = FrameDetector.from_checkpoint(
            job["detector"], score_threshold=job["score_threshold"],
            verifier=job["verifier"]), False
    sim = SimConfig(world=job["world"], seconds=job["seconds"], width=job["size"][0],
                    height=job["size"][1], seed=job["seed"],
                    trajectory=TrajectoryConfig(kind=job["trajectory"],
                                                speed_m_s=job["prey_speed"],
                                                start_distance_m=job["prey_distance"]))
    fcfg = FilterConfig(width=sim.width, height=sim.height, epoch_us=sim.epoch_us,
                        hist_bin=job["hist_bin"])
    t0 = time.perf_counter()
    fusion = dataclasses.replace(ChaseConfig().fusion,
                                 miss_resets_suspicion=job["miss_resets_suspicion"],
                                 **job["fusion"])
    res, _, rec = run_chase(sim, ChaseConfig(mode=job["mode"], cnn_latency_ms=job["latency_ms"],
                                             seed=job["seed"], fusion=fusion,
                                             follow_rotation=job["follow_rotation"]),
                            detect, oracle=oracle, filter_config=fcfg)
    row = chase_row(res, world=job["world"], trajectory=job["trajectory"], seed=job["seed"])
    row["wall_s"] = time.perf_counter() - t0
    plot = {"points": latency_accuracy_points(res), "predator_xy": res.predator_xy,
            "prey_xy": res.prey_xy, "distance_t_s": res.distance_t_s,
            "distance_m": res.distance_m, "in_view": res.in_view_fraction,
            "escapes": res.escapes}
    return row, plot


class _InProcess:
    """A stand-in for the process pool with ``--jobs 1``: runs each job when its result is
    asked for, in this process."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def submit(self, fn, job):
        class _Lazy:
            def result(self_inner):
                return fn(job)

        return _Lazy()


def _key(row: dict) -> tuple:
    return (row["world"], row["trajectory"], str(row["seed"]), row["mode"])


def _summary(rows: list[dict]) -> list[dict]:
    out = []
    for world in sorted({r["world"] for r in rows}):
        for mode in ("cnn", "fused"):
            sel = [r for r in rows if r["world"] == world and r["mode"] == mode]
            if not sel:
                continue

            def med(col: str, sel=sel) -> float:
                v = np.array([float(r[col]) for r in sel], dtype=float)
                v = v[np.isfinite(v)]
                return float(np.median(v)) if v.size else float("nan")

            fov = [float(r["in_fov"]) for r in sel if r.get("in_fov") not in (None, "")]
            out.append({"world": world, "mode": mode, "runs": len(sel),
                        "in_view": float(np.mean([float(r["in_view"]) for r in sel])),
                        "in_fov": float(np.mean(fov)) if len(fov) == len(sel) else float("nan"),
                        "runs_in_view_90": sum(float(r["in_view"]) >= 0.9 for r in sel),
                        "escapes": sum(int(float(r["escapes"])) for r in sel),
                        "accuracy": med("accuracy"), "tracking_accuracy":
                        med("tracking_accuracy"), "throughput_hz": med("throughput_hz"),
                        "median_latency_ms": med("median_latency_ms"),
                        "fused_latency_ms": med("fused_latency_ms"),
                        "min_distance_m": med("min_distance_m")})
    return out


def effective_fusion(overrides: dict, miss_resets_suspicion: bool, base=None) -> dict:
    """The fusion settings a chase runs with (``base``: ``ChaseConfig``'s default), as a dict
    for ``settings.json``: a folder's chases keep their meaning when the default changes."""
    from spikefuse.sim.chase import ChaseConfig

    base = ChaseConfig().fusion if base is None else base
    return dataclasses.asdict(dataclasses.replace(
        base, miss_resets_suspicion=miss_resets_suspicion, **overrides))


def check_settings(args: argparse.Namespace, size: tuple[int, int], fusion: dict) -> None:
    """Builds every setting of the protocol once, so a bad one fails before the output
    folder (and its ``settings.json``) is written.

    Raises:
        ValueError: naming the bad setting (world, trajectory, speed, distance, latency …).
    """
    from spikefuse.detect.infer import DEFAULT_SCORE_THRESHOLD, check_score_threshold
    from spikefuse.sim.chase import ChaseConfig
    from spikefuse.sim.simulate import SimConfig
    from spikefuse.sim.trajectories import TrajectoryConfig
    from spikefuse.sim.world import load_world
    from spikefuse.snn.config import FilterConfig

    if args.cnn_latency_ms is not None and not args.cnn_latency_ms > 0:
        raise ValueError(f"--cnn-latency-ms must be > 0; got {args.cnn_latency_ms}")
    check_score_threshold(args.score_threshold, "--score-threshold")
    if args.oracle and args.score_threshold != DEFAULT_SCORE_THRESHOLD:
        raise ValueError("--score-threshold is the detector's; the oracle has none")
    for world in args.worlds:
        load_world(world)
    for traj in args.trajectories:
        SimConfig(world=args.worlds[0], seconds=args.seconds, width=size[0], height=size[1],
                  trajectory=TrajectoryConfig(kind=traj, speed_m_s=args.prey_speed,
                                              start_distance_m=args.prey_distance))
    FilterConfig(width=size[0], height=size[1], hist_bin=args.hist_bin)
    ChaseConfig(fusion=dataclasses.replace(ChaseConfig().fusion, **fusion))


def main(argv: list[str] | None = None) -> int:
    from spikefuse.cli.inputs import finite_float
    from spikefuse.detect.infer import DEFAULT_SCORE_THRESHOLD

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="out/chase", help="output folder (out/chase)")
    p.add_argument("--worlds", nargs="+", default=list(WORLDS))
    p.add_argument("--trajectories", nargs="+", default=list(TRAJECTORIES))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--modes", nargs="+", default=["cnn", "fused"], choices=("cnn", "fused",
                                                                             "snn"))
    p.add_argument("--seconds", type=finite_float, default=6.0, help="chase length (6 s)")
    p.add_argument("--size", default="320x240", help="camera WxH (320x240)")
    p.add_argument("--prey-speed", type=finite_float, default=3.0, help="m/s (3)")
    p.add_argument("--prey-distance", type=finite_float, default=6.0, help="start distance, m (6)")
    p.add_argument("--detector", default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--oracle", action="store_true", help="ground truth as the CNN")
    p.add_argument("--verifier", default="none",
                   help="the detector's second stage: none (the default here: the "
                   "verifier, trained on real videos, rejects many simulated "
                   "dense-forest drones), auto, or a verifier file")
    p.add_argument("--score-threshold", type=finite_float, default=DEFAULT_SCORE_THRESHOLD,
                   help="the detector finds a drone when its top score is at least this "
                        f"({DEFAULT_SCORE_THRESHOLD}, the detector's default)")
    p.add_argument("--cnn-latency-ms", type=finite_float, default=None,
                   help="CNN latency (default: the detector's, measured once here)")
    p.add_argument("--hist-bin", type=int, default=10,
                   help="the filter's layer-4 bin width, px (10; 1 is FilterConfig's default)")
    p.add_argument("--miss-resets-suspicion", action="store_true",
                   help="a CNN run that finds no drone zeroes the suspicion (the paper's Fig. "
                        "4D; FusionConfig.miss_resets_suspicion), as eval/dse.py's "
                        "fusion_videos sweep")
    p.add_argument("--fusion", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="other FusionConfig settings over the chase's (40 px radii), e.g. "
                        "anchor_follows_snn=false consistent_output=anchor (the paper's "
                        "pseudo-code); values are JSON (true, false, null, numbers) or text")
    p.add_argument("--no-follow-rotation", dest="follow_rotation", action="store_false",
                   help="the fusion uses the CNN's positions as the detector gave them, not "
                        "moved with the predator's rotation since their frame (the gyro; "
                        "ChaseConfig.follow_rotation, on by default; the CNN-only chases are "
                        "the same either way)")
    p.add_argument("--jobs", type=int, default=1, help="parallel processes (1)")
    args = p.parse_args(argv)
    fusion_overrides = parse_fusion_overrides(args.fusion)
    w, h = (int(v) for v in args.size.lower().split("x"))
    if args.jobs < 1 or not args.seconds > 0:
        raise ValueError("--jobs must be ≥ 1 and --seconds > 0")
    check_settings(args, (w, h), fusion_overrides)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    settings = {"seconds": args.seconds, "size": [w, h], "prey_speed": args.prey_speed,
                "prey_distance": args.prey_distance, "detector": args.detector,
                "verifier": args.verifier, "score_threshold": args.score_threshold,
                "oracle": args.oracle, "cnn_latency_ms": args.cnn_latency_ms,
                "hist_bin": args.hist_bin, "miss_resets_suspicion": args.miss_resets_suspicion,
                "fusion": fusion_overrides, "follow_rotation": args.follow_rotation,
                "fusion_config": effective_fusion(fusion_overrides, args.miss_resets_suspicion)}
    csv_path = out / "results.csv"
    done: dict[tuple, dict] = {}
    fields = [*ROW_COLUMNS, "wall_s"]
    if csv_path.exists():
        with csv_path.open() as fh:
            reader = csv.DictReader(fh)
            # a folder from before a column was added goes on with its own header (new rows
            # leave that column out), so its rows keep their columns
            old_fields = list(reader.fieldnames or [])
            if not old_fields or set(old_fields) - set(fields) or \
                    not {"world", "trajectory", "seed", "mode", "in_view"} <= set(old_fields):
                raise ValueError(f"{csv_path} is not a results file of this script (columns "
                                 f"{old_fields}); use another --out")
            for row in reader:
                done[_key(row)] = row
        fields = old_fields
    settings_path = out / "settings.json"
    measured = None
    if settings_path.exists():  # a resumed protocol: the same settings, the same latency
        old = json.loads(settings_path.read_text())
        measured = old.pop("measured_latency_ms", None)
        old.setdefault("miss_resets_suspicion", False)  # folders written before the options
        old.setdefault("fusion", {})
        old.setdefault("follow_rotation", False)
        old.setdefault("score_threshold", DEFAULT_SCORE_THRESHOLD)
        from spikefuse.fusion.tracker import FusionConfig

        old.setdefault("fusion_config", effective_fusion(  # before the SNN-trust check
            old["fusion"], old["miss_resets_suspicion"],
            FusionConfig(snn_radius_px=40.0, anchor_radius_px=40.0)))
        # the overrides are compared through the settings they give (fusion_config)
        diff = sorted(k for k in settings if k != "fusion" and old.get(k) != settings[k])
        if diff:
            raise ValueError(f"{out} holds chases run with other settings ({', '.join(diff)}: "
                             f"{ {k: old.get(k) for k in diff} }); use another --out")
    if args.cnn_latency_ms is not None:
        latency_ms, how = float(args.cnn_latency_ms), "given"
    elif args.oracle:
        raise ValueError("--oracle needs --cnn-latency-ms (the oracle has no latency of its own)")
    elif measured is not None:
        latency_ms, how = float(measured), f"measured here when {settings_path.name} was written"
    else:
        from spikefuse.detect.infer import FrameDetector

        latency_ms = FrameDetector.from_checkpoint(args.detector, threads=1,
                                                   verifier=args.verifier) \
            .measure_latency_ms((w, h))
        how = "measured here, 1 thread"
        measured = latency_ms
    settings_path.write_text(json.dumps({**settings, "measured_latency_ms": measured}, indent=1))
    print(f"CNN latency {latency_ms:.1f} ms ({how}); detector: "
          f"{'oracle' if args.oracle else args.detector or 'shipped default'}")

    jobs = []
    for world in args.worlds:
        for traj in args.trajectories:
            for seed in args.seeds:
                for mode in args.modes:
                    if (world, traj, str(seed), mode) in done:
                        continue
                    jobs.append({"world": world, "trajectory": traj, "seed": seed,
                                 "mode": mode, "seconds": args.seconds, "size": (w, h),
                                 "prey_speed": args.prey_speed,
                                 "prey_distance": args.prey_distance, "oracle": args.oracle,
                                 "detector": args.detector, "verifier": args.verifier,
                                 "score_threshold": args.score_threshold,
                                 "latency_ms": latency_ms,
                                 "hist_bin": args.hist_bin,
                                 "miss_resets_suspicion": args.miss_resets_suspicion,
                                 "fusion": fusion_overrides,
                                 "follow_rotation": args.follow_rotation})
    print(f"{len(jobs)} chases to run ({len(done)} already in {csv_path})")
    plots: dict[tuple, dict] = {}
    new_file = not csv_path.exists()
    with csv_path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        if new_file:
            writer.writeheader()
        with ProcessPoolExecutor(max_workers=args.jobs) if args.jobs > 1 else _InProcess() \
                as pool:
            futures = [pool.submit(_one, j) for j in jobs]
            for k, fut in enumerate(as_completed(futures) if args.jobs > 1 else futures, 1):
                row, plot = fut.result()
                writer.writerow(row)
                fh.flush()
                done[_key(row)] = row
                plots[_key(row)] = plot
                print(f"[{k}/{len(jobs)}] {row['world']} {row['trajectory']} seed {row['seed']}"
                      f" {row['mode']}: in view {row['in_view']:.0%}, escapes "
                      f"{row['escapes']}, tracking {row['tracking_accuracy']:.3f} "
                      f"({row['wall_s']:.0f} s)", flush=True)

    rows = list(done.values())
    summary = _summary(rows)
    cols = ("world", "mode", "runs", "in_view", "in_fov", "runs_in_view_90", "escapes", "accuracy",
            "tracking_accuracy", "throughput_hz", "median_latency_ms", "fused_latency_ms",
            "min_distance_m")
    table = format_rows(summary, cols)
    pairs = paired_in_view([r for r in rows if r["mode"] == "cnn"],
                           [r for r in rows if r["mode"] == "fused"])
    print(table)
    paired = ""
    if pairs:
        paired_table = format_rows(pairs, PAIRED_COLUMNS)
        print(f"fused against CNN-only, run by run (same prey path):\n{paired_table}")
        paired = (
            "\n\nTime in view, fused against CNN-only run by run (same world, trajectory and "
            "seed): runs fused kept the prey in view longer / shorter / as long, the mean "
            "difference (share of a run) and the two-sided sign test's p on longer against "
            f"shorter.\n\n```\n{paired_table}\n```")
    _figures(out, plots)
    (out / "summary.md").write_text(
        f"# Chase protocol\n\n{len(rows)} chases, {args.seconds:g} s each, {w}×{h}, CNN "
        f"latency {latency_ms:.1f} ms ({how}), detector "
        f"{'oracle (ground truth)' if args.oracle else args.detector or 'shipped default'}.\n"
        f"Medians over runs except in_view and in_fov (means; in_fov: the prey inside the "
        f"field of view, hidden by trees or not — nan for rows written before the column), "
        f"runs_in_view_90 and escapes (counts).\n\n"
        f"```\n{table}\n```{paired}\n")
    print(f"wrote {csv_path}, {out / 'summary.md'} and figures")
    return 0


def _figures(out: Path, plots: dict[tuple, dict]) -> None:
    """Fig. 6/7-like figures from the runs of this invocation (none when all were cached)."""
    if not plots:
        return
    import matplotlib

    from spikefuse.sim.chase_report import plot_accuracy_latency

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for world in sorted({k[0] for k in plots}):
        keys = sorted(k for k in plots if k[0] == world)
        first = (keys[0][1], keys[0][2])
        sel = {k[3]: plots[k] for k in keys if (k[1], k[2]) == first}
        fig, axes = plt.subplots(1, len(sel) + 1, figsize=(4.3 * (len(sel) + 1), 4))
        for ax, (mode, d) in zip(axes[:-1], sel.items(), strict=False):
            ax.plot(d["prey_xy"][:, 0], d["prey_xy"][:, 1], color="tab:red", label="prey")
            ax.plot(d["predator_xy"][:, 0], d["predator_xy"][:, 1], color="tab:blue",
                    label="predator")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"{mode}: in view {d['in_view']:.0%}, escapes {d['escapes']}")
            ax.set_xlabel("east (m)")
            ax.set_ylabel("north (m)")
            ax.legend(fontsize=8)
        for mode, d in sel.items():
            axes[-1].plot(d["distance_t_s"], d["distance_m"], label=mode)
        axes[-1].set_xlabel("time (s)")
        axes[-1].set_ylabel("distance (m)")
        axes[-1].legend()
        fig.suptitle(f"{world}, {first[0]}, seed {first[1]}")
        fig.tight_layout()
        fig.savefig(out / f"paths_{world}.png", dpi=110)
        plt.close(fig)
    points: dict[str, list] = {"snn": [], "cnn": [], "fused": []}
    for (_, _, _, mode), d in plots.items():
        pts = d["points"]
        points["snn"].append(pts["snn"])
        if mode == "cnn":
            points["cnn"].append(pts["cnn"])
        if mode == "fused":
            points["fused"].append(pts["fused"])
    points = {k: [p for p in v if all(map(math.isfinite, p))] for k, v in points.items()}
    plot_accuracy_latency(points, out / "accuracy_latency.png",
                          "chase protocol: accuracy vs latency")


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "chase.py"))
