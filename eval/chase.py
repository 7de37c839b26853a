"""The paper's chase protocol: evasive trajectories × forests × seeds, CNN-only against fused.

    python eval/chase.py --out out/chase                      # shipped detector, full protocol
    python eval/chase.py --out out/chase --cnn-latency-ms measured  # the latency timed here
    python eval/chase.py --out out/chase --oracle             # ground-truth stand-in CNN
    python eval/chase.py --seconds 3 --seeds 0 --worlds sparse-forest --trajectories zigzag
    python eval/chase.py --out out/chase_pseudo --fusion consistent_output=anchor \
        anchor_follows_snn=false                              # the paper's pseudo-code fusion

Every run is a closed-loop chase (:func:`spikefuse.sim.chase.run_chase`). Rows go to
``results.csv`` in the order of the runs (a rerun skips the runs already there); then ``summary.md``
(per world and mode: time in view, time in the field of view, escapes, accuracy, tracking
accuracy, throughput, latency; with both modes, fused against CNN-only run by run: longer /
shorter / equal, sign test),
``paths_<world>.png`` (Fig. 6-like: top-view paths per mode and the distance against time, one
trajectory and seed) and ``accuracy_latency.png`` (Fig. 7-like, every run) are written.
``--jobs`` runs chases in parallel processes (each with one torch thread, loading the detector
and building each world once; on 2 CPUs with 2 processes each render uses one thread);
``--ray [ADDRESS]`` flies them as Ray tasks instead (a local instance, or a cluster: see
docs/design.md, "Sweeps on a cluster"), with the same rows in the same order. A chase that fails
every attempt (``--retries``) is named and left out of the table, and the script exits 1. The CNN
is the shipped detector alone (``--verifier none``, the default here): with its verifier,
trained on real videos, the CNN-only chases kept the prey in view less in the dense forest
(docs/results.md); it finds a drone at a top score ≥ 0.4 (``--score-threshold``;
:data:`~spikefuse.sim.chase_protocol.CHASE_SCORE_THRESHOLD`, chosen on other seeds' frames).
The CNN's latency is the protocol's, 118 ms given
(:data:`~spikefuse.sim.chase_protocol.PROTOCOL_CNN_LATENCY_MS`), unless ``--cnn-latency-ms``
gives another or says ``measured`` (timed once on this host, one thread, and kept in the
folder's ``settings.json`` for a resumed run). Chases run through
:func:`spikefuse.sim.chase_protocol.run_chase_jobs`, as the demo's.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spikefuse.parallel import add_engine_arguments  # noqa: E402
from spikefuse.sim.chase import CHASE_MODES, ChaseConfig  # noqa: E402
from spikefuse.sim.chase_protocol import (  # noqa: E402
    CHASE_SCORE_THRESHOLD,
    PAIRED_MODES,
    PRE_RECORD_SCORE_THRESHOLD,
    PROTOCOL_CNN_LATENCY_MS,
    PROTOCOL_MODES,
    PROTOCOL_SECONDS,
    PROTOCOL_SEEDS,
    PROTOCOL_TRAJECTORIES,
    PROTOCOL_WORLDS,
    SUMMARY_COLUMNS,
    ChaseJob,
    chase_cnn_latency_ms,
    chase_fusion,
    check_chase_settings,
    row_key,
    run_chase_jobs,
    summarize_chases,
)
from spikefuse.sim.chase_report import (  # noqa: E402
    PAIRED_COLUMNS,
    ROW_COLUMNS,
    format_rows,
    paired_in_view,
)

MODE_NAMES = "tracker"
"""What the mode names of a folder mean (``settings.json``): ``fused`` is the target tracker
with events; folders written before it (``fused`` was Algorithm 2) are refused on resume."""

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

    for item in items:
        if item.partition("=")[0].strip() == "miss_resets_suspicion":
            raise ValueError("--fusion: use --miss-resets-suspicion for miss_resets_suspicion")
    out = parse_overrides(items, FusionConfig, "--fusion", ChaseConfig().fusion)
    effective_fusion(out, miss_resets_suspicion=False)
    return out


def parse_overrides(items: list[str], cls: type, flag: str, base=None) -> dict:
    """``FIELD=VALUE`` strings to keyword arguments of the dataclass ``cls``, checked by
    applying them to ``base`` (an instance; default ``cls()``; values are JSON, else text).

    Raises:
        ValueError: for an item without ``=``, an unknown field or a value ``cls`` rejects.
    """
    names = {f.name for f in dataclasses.fields(cls)}
    out: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{flag} takes FIELD=VALUE; got {item!r}")
        if key not in names:
            raise ValueError(f"{flag}: {key!r} is not a {cls.__name__} field "
                             f"({', '.join(sorted(names))})")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    try:
        dataclasses.replace(cls() if base is None else base, **out)
    except TypeError as exc:
        raise ValueError(f"{flag}: {exc}") from None
    return out


def effective_fusion(overrides: dict, miss_resets_suspicion: bool, base=None) -> dict:
    """The fusion settings a chase runs with (``base``: ``ChaseConfig``'s default), as a dict
    for ``settings.json``: a folder's chases keep their meaning when the default changes."""
    return dataclasses.asdict(chase_fusion(overrides, miss_resets_suspicion, base))


def main(argv: list[str] | None = None) -> int:
    from spikefuse.cli.inputs import MEASURED, finite_float, latency_ms_or_measured

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="out/chase", help="output folder (out/chase)")
    p.add_argument("--worlds", nargs="+", default=list(PROTOCOL_WORLDS))
    p.add_argument("--trajectories", nargs="+", default=list(PROTOCOL_TRAJECTORIES))
    p.add_argument("--seeds", type=int, nargs="+", default=list(PROTOCOL_SEEDS))
    p.add_argument("--modes", nargs="+", default=list(PROTOCOL_MODES), choices=CHASE_MODES,
                   help="steering modes (default: " + " ".join(PROTOCOL_MODES) + "; "
                        "spikefuse.sim.chase.CHASE_MODES)")
    p.add_argument("--seconds", type=finite_float, default=PROTOCOL_SECONDS,
                   help=f"chase length ({PROTOCOL_SECONDS:g} s, the protocol's)")
    p.add_argument("--size", default="320x240", help="camera WxH (320x240)")
    p.add_argument("--prey-speed", type=finite_float, default=3.0, help="m/s (3)")
    p.add_argument("--prey-distance", type=finite_float, default=6.0, help="start distance, m (6)")
    p.add_argument("--detector", default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--oracle", action="store_true", help="ground truth as the CNN")
    p.add_argument("--verifier", default="none",
                   help="the detector's second stage: none (the default here: the "
                   "verifier, trained on real videos, rejects many simulated "
                   "dense-forest drones), auto, or a verifier file")
    p.add_argument("--score-threshold", type=finite_float, default=None,
                   help="the detector finds a drone when its top score is at least this "
                        f"(default {CHASE_SCORE_THRESHOLD}, the chase's: "
                        "spikefuse.sim.chase_protocol.CHASE_SCORE_THRESHOLD)")
    p.add_argument("--cnn-latency-ms", type=latency_ms_or_measured,
                   default=PROTOCOL_CNN_LATENCY_MS,
                   help=f"CNN latency per inference, ms (default {PROTOCOL_CNN_LATENCY_MS:g}, "
                        f"the protocol's, given), or {MEASURED!r}: the detector's, timed once "
                        "here")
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
    p.add_argument("--tracker", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="TrackerConfig settings over the chase's (the tracker modes), e.g. "
                        "event_noise_box_frac=1.0; values are JSON")
    p.add_argument("--readout", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="ReadoutConfig settings over the chase's (fused, falanga), e.g. "
                        "max_half_size_px=24")
    p.add_argument("--no-follow-rotation", dest="follow_rotation", action="store_false",
                   help="the fusion uses the CNN's positions as the detector gave them, not "
                        "moved with the predator's rotation since their frame (the gyro; "
                        "ChaseConfig.follow_rotation, on by default; the CNN-only chases are "
                        "the same either way)")
    add_engine_arguments(p, "chases")
    args = p.parse_args(argv)
    for name in ("worlds", "trajectories", "seeds", "modes"):  # each chase once
        setattr(args, name, list(dict.fromkeys(getattr(args, name))))
    fusion_overrides = parse_fusion_overrides(args.fusion)
    from spikefuse.fusion.kalman import TrackerConfig
    from spikefuse.fusion.readout import ReadoutConfig

    tracker_overrides = parse_overrides(args.tracker, TrackerConfig, "--tracker")
    readout_overrides = parse_overrides(args.readout, ReadoutConfig, "--readout")
    w, h = (int(v) for v in args.size.lower().split("x"))
    if args.jobs < 1 or not args.seconds > 0:
        raise ValueError("--jobs must be ≥ 1 and --seconds > 0")
    check_chase_settings(args.worlds, args.trajectories, seconds=args.seconds, size=(w, h),
                         prey_speed_m_s=args.prey_speed, prey_distance_m=args.prey_distance,
                         hist_bin=args.hist_bin, cnn_latency_ms=args.cnn_latency_ms,
                         oracle=args.oracle, detector=args.detector,
                         score_threshold=args.score_threshold, fusion=fusion_overrides)
    threshold = CHASE_SCORE_THRESHOLD if args.score_threshold is None else args.score_threshold
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    settings = {"seconds": args.seconds, "size": [w, h], "prey_speed": args.prey_speed,
                "prey_distance": args.prey_distance, "detector": args.detector,
                "verifier": args.verifier,
                "score_threshold": None if args.oracle else threshold,  # the oracle has none
                "oracle": args.oracle, "cnn_latency_ms": args.cnn_latency_ms,
                "hist_bin": args.hist_bin, "miss_resets_suspicion": args.miss_resets_suspicion,
                "fusion": fusion_overrides, "follow_rotation": args.follow_rotation,
                "fusion_config": effective_fusion(fusion_overrides, args.miss_resets_suspicion),
                "mode_names": MODE_NAMES,
                "tracker_config": dataclasses.asdict(dataclasses.replace(
                    ChaseConfig().tracker, **tracker_overrides)),
                "readout_config": dataclasses.asdict(dataclasses.replace(
                    ChaseConfig().readout, **readout_overrides))}
    csv_path = out / "results.csv"
    done: dict[tuple, dict] = {}
    fields = [*ROW_COLUMNS, "wall_s", "cpu_s"]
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
                done[row_key(row)] = row
        fields = old_fields
    settings_path = out / "settings.json"
    measured = None
    if settings_path.exists():  # a resumed protocol: the same settings, the same latency
        old = json.loads(settings_path.read_text())
        measured = old.pop("measured_latency_ms", None)
        old.setdefault("miss_resets_suspicion", False)  # folders written before the options
        old.setdefault("fusion", {})
        old.setdefault("follow_rotation", False)
        old.setdefault("mode_names", "fused was Algorithm 2")  # folders before the tracker
        old.setdefault("tracker_config", None)
        old.setdefault("readout_config", None)
        # the oracle has no threshold; detector folders from before it was recorded ran at 0.5
        old["score_threshold"] = None if old.get("oracle") else old.get(
            "score_threshold", PRE_RECORD_SCORE_THRESHOLD)
        from spikefuse.fusion.tracker import FusionConfig

        old.setdefault("fusion_config", effective_fusion(  # before the SNN-trust check
            old["fusion"], old["miss_resets_suspicion"],
            FusionConfig(snn_radius_px=40.0, anchor_radius_px=40.0)))
        # the overrides are compared through the settings they give (fusion_config)
        diff = sorted(k for k in settings if k != "fusion" and old.get(k) != settings[k])
        if diff:
            hint = ("; cnn_latency_ms None is a latency measured here: --cnn-latency-ms measured"
                    if "cnn_latency_ms" in diff and old.get("cnn_latency_ms") is None else "")
            raise ValueError(f"{out} holds chases run with other settings ({', '.join(diff)}: "
                             f"{ {k: old.get(k) for k in diff} }); use another --out, or run with "
                             f"the settings it holds{hint}")
    if args.cnn_latency_ms is None and measured is not None:
        latency_ms, how = float(measured), f"measured here when {settings_path.name} was written"
    else:
        latency_ms, how = chase_cnn_latency_ms(args.cnn_latency_ms, args.detector, args.verifier,
                                               (w, h))
        if args.cnn_latency_ms is None:
            measured = latency_ms
    settings_path.write_text(json.dumps({**settings, "measured_latency_ms": measured}, indent=1))
    print(f"CNN latency {latency_ms:.1f} ms ({how}); detector: "
          f"{'oracle' if args.oracle else args.detector or 'shipped default'}")

    jobs = [ChaseJob(world=world, trajectory=traj, seed=seed, mode=mode,
                     latency_ms=latency_ms, seconds=args.seconds, size=(w, h),
                     prey_speed_m_s=args.prey_speed, prey_distance_m=args.prey_distance,
                     oracle=args.oracle, detector=args.detector, verifier=args.verifier,
                     score_threshold=threshold,
                     hist_bin=args.hist_bin,
                     miss_resets_suspicion=args.miss_resets_suspicion, fusion=fusion_overrides,
                     follow_rotation=args.follow_rotation, tracker=tracker_overrides,
                     readout=readout_overrides)
            for world in args.worlds for traj in args.trajectories for seed in args.seeds
            for mode in args.modes if (world, traj, str(seed), mode) not in done]
    print(f"{len(jobs)} chases to run ({len(done)} already in {csv_path})")
    traces: dict[tuple, object] = {}
    new_file = not csv_path.exists()
    with csv_path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        if new_file:
            writer.writeheader()
        failed = []
        for k, (job, row, trace) in enumerate(run_chase_jobs(
                jobs, args.jobs, ray=args.ray, retries=args.retries, failures="yield"), 1):
            if trace is None:
                failed.append((job, row))
                print(f"[{k}/{len(jobs)}] {job.world} {job.trajectory} seed {job.seed} "
                      f"{job.mode}: FAILED after {row.attempts} attempts: {row.error}",
                      flush=True)
                continue
            writer.writerow(row)
            fh.flush()
            done[job.key] = row
            traces[job.key] = trace
            print(f"[{k}/{len(jobs)}] {row['world']} {row['trajectory']} seed {row['seed']}"
                  f" {row['mode']}: in view {row['in_view']:.0%}, escapes "
                  f"{row['escapes']}, tracking {row['tracking_accuracy']:.3f} "
                  f"({row['wall_s']:.0f} s, {row['cpu_s']:.0f} s CPU)", flush=True)

    rows = list(done.values())
    table = format_rows(summarize_chases(rows), SUMMARY_COLUMNS)
    print(table)
    paired = ""
    for base, other in PAIRED_MODES:
        pairs = paired_in_view([r for r in rows if r["mode"] == base],
                               [r for r in rows if r["mode"] == other])
        if not pairs:
            continue
        paired_table = format_rows(pairs, PAIRED_COLUMNS)
        print(f"{other} against {base}, run by run (same prey path):\n{paired_table}")
        paired += (
            f"\n\nTime in view, {other} against {base} run by run (same world, trajectory "
            f"and seed): runs {other} kept the prey in view longer / shorter / as long, the "
            "mean difference (share of a run) and the two-sided sign test's p on longer "
            f"against shorter.\n\n```\n{paired_table}\n```")
    _figures(out, traces)
    (out / "summary.md").write_text(
        f"# Chase protocol\n\n{len(rows)} chases, {args.seconds:g} s each, {w}×{h}, CNN "
        f"latency {latency_ms:.1f} ms ({how}), detector "
        f"{'oracle (ground truth)' if args.oracle else args.detector or 'shipped default'}.\n"
        f"Medians over runs except in_view and in_fov (means; in_fov: the prey inside the "
        f"field of view, hidden by trees or not — nan for rows written before the column), "
        f"runs_in_view_90 and escapes (counts).\n\n"
        f"```\n{table}\n```{paired}\n")
    print(f"wrote {csv_path}, {out / 'summary.md'} and figures")
    if failed:
        print(f"{len(failed)} of {len(jobs)} chases failed and are missing from the table "
              "(run again to retry them): " + "; ".join(
                  f"{j.world} {j.trajectory} seed {j.seed} {j.mode}: {f.error}"
                  for j, f in failed), file=sys.stderr)
        return 1
    return 0


def _figures(out: Path, traces: dict[tuple, object]) -> None:
    """Fig. 6/7-like figures from the chases of this invocation (none when all were cached):
    per world the paths and distances of its first trajectory and seed (sorted), and every
    chase's accuracy against latency."""
    from spikefuse.sim.chase_report import plot_accuracy_latency, plot_chase_cell, protocol_points

    if not traces:
        return
    for world in sorted({k[0] for k in traces}):
        keys = sorted(k for k in traces if k[0] == world)
        first = keys[0][1:3]
        plot_chase_cell({k[3]: traces[k] for k in keys if k[1:3] == first},
                        out / f"paths_{Path(world).stem}.png",
                        f"{world}, {first[0]}, seed {first[1]}")
    plot_accuracy_latency(protocol_points(list(traces.values())), out / "accuracy_latency.png",
                          "chase protocol: accuracy vs latency")


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "chase.py"))
