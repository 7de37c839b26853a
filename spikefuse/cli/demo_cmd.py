"""``spikefuse demo``: the built-in closed-loop chase protocol, every steering mode side by side.

1. Loads the shipped default detector (:func:`spikefuse.detect.infer.default_checkpoint`). Its
   latency is the protocol's, 118 ms given
   (:data:`spikefuse.sim.chase_protocol.PROTOCOL_CNN_LATENCY_MS`, which says where it comes
   from), so the CNN's timing is the same on every machine (the SNN's per-epoch processing
   time, ~0.08 ms against a 3.78 ms epoch, is still measured); ``--cnn-latency-ms measured``
   times the detector on this host instead (one thread, as in the chases),
   ``--cnn-latency-ms L`` gives another.
2. Flies the protocol's chases (``--seeds``, default 0, the protocol's first seed; ``--seeds
   0 1 2`` is the whole protocol): both forests × the four evasive trajectories, each from the
   same start once per steering mode (``--modes``, default ``cnn``: the CNN alone, the last
   detection held; ``cnn-track``: the CNN with the latency-aware target tracker, the strong
   baseline; ``alg2``: Algorithm 2, the SNN every epoch and the CNN on the adaptive schedule
   with the on-demand trigger; ``fused``: the tracker with the local event readout where it
   helps; ``falanga``: the tracker with Falanga et al.'s readout after CNN misses) — in
   ``--jobs`` processes. The simulator renders the frames and emulates the events and IMU as
   the predator moves. A single chase cannot show what the comparison is about (in most chases
   both modes keep the prey in view all the time), so the demo runs every cell rather than a
   chosen chase.
3. Prints the protocol's table per forest and mode (time with the prey in view and in the field
   of view, escapes, accuracy and tracking accuracy of the steering stream at 50 and 20 px, its
   tracking error's median and 90th percentile, after the prey's manoeuvres and in the close
   phase, throughput, latency), the modes against each other run by run, and the streams of the
   video's chase, and writes to the output
   folder: ``results.csv`` (one row per chase), ``paths_<world>.png`` (like the paper's Fig. 6:
   top-view paths and distance against time, the video's trajectory), ``accuracy_latency.png``
   (like Fig. 7) and ``chase_fused.mp4`` (the fused chase of the last world and trajectory at
   the first seed — by default the dense forest's escape, the most cluttered world and the
   most evasive prey — with events, SNN point, CNN box, fused point and suspicion).

Every figure it prints comes from this run's chases (the CNN's latency is given unless
``measured``). ``--oracle`` replaces the detector by the ground
truth (a stand-in for trying the loop without a checkpoint; its CNN figures are not a
detector's).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from spikefuse.cli.inputs import MEASURED, finite_float, latency_ms_or_measured
from spikefuse.cli.outputs import check_output_folder

HELP = "the built-in closed-loop chase protocol: CNN-only, CNN + tracker, Algorithm 2, fused"

WORLDS = ("sparse-forest", "dense-forest")
TRAJECTORIES = ("straight", "sinusoid", "zigzag", "escape")
SEEDS = (0, 1, 2)
CNN_LATENCY_MS = 118.0
MODES = ("cnn", "cnn-track", "alg2", "fused", "falanga")
CHOICES_MODES = ("fused", "cnn-track", "falanga", "alg2", "cnn", "snn")
"""The protocol's forests, trajectories, seeds, CNN latency (ms) and modes —
``spikefuse.sim.chase_protocol``'s, spelled here so the parser does not import the simulator;
a test checks they agree."""

DEMO_SEEDS = (0,)
"""The seeds the demo flies by default: the protocol's first (its four modes × both forests ×
four trajectories, 40 chases); ``--seeds 0 1 2`` is the whole protocol, as ``eval/chase.py``
runs it."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    parser.add_argument("--worlds", "--world", nargs="+", default=list(WORLDS),
                        help="worlds (the protocol's: sparse-forest dense-forest)")
    parser.add_argument("--trajectories", "--trajectory", nargs="+", default=list(TRAJECTORIES),
                        choices=TRAJECTORIES,
                        help="prey trajectories (the protocol's four)")
    parser.add_argument("--seeds", "--seed", type=int, nargs="+", default=list(DEMO_SEEDS),
                        help="the protocol seeds to run (0, the protocol's first; 0 1 2 is "
                        "the whole protocol, three times as long)")
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=CHOICES_MODES,
                        help="steering modes (the protocol's: " + " ".join(MODES) + ")")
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
                        "(default: the chase's, 0.4, "
                        "spikefuse.sim.chase_protocol.CHASE_SCORE_THRESHOLD)")
    parser.add_argument("--cnn-latency-ms", type=latency_ms_or_measured, default=CNN_LATENCY_MS,
                        help=f"CNN latency per inference in ms of simulated time (default "
                        f"{CNN_LATENCY_MS:g}, the protocol's, given), or {MEASURED!r}: the "
                        "detector's, timed on this host")
    parser.add_argument("--hist-bin", type=int, default=10,
                        help="the filter's layer-4 bin width in px (10)")
    parser.add_argument("--jobs", type=int, default=2,
                        help="parallel chase processes, one torch thread each (2)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the outputs of an earlier run in --out (the files this "
                        "run writes; others, e.g. another world's paths_*.png, stay)")


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must look like 320x240; got {text!r}") from None
    if not (32 <= w <= 1280 and 32 <= h <= 1024):
        raise ValueError(f"--size must be between 32x32 and 1280x1024; got {text!r}")
    return w, h


def _outputs(worlds: list[str]) -> list[str]:
    """The demo's output files for these worlds (a world given as a YAML path by its stem)."""
    return ["results.csv", *(f"paths_{Path(w).stem}.png" for w in worlds),
            "accuracy_latency.png", "chase_fused.mp4"]


def run(args: argparse.Namespace) -> int:
    from spikefuse.cli.outputs import staged_outputs
    from spikefuse.sim.chase_protocol import (
        CHASE_SCORE_THRESHOLD,
        PAIRED_MODES,
        SUMMARY_COLUMNS,
        ChaseJob,
        chase_cnn_latency_ms,
        check_chase_settings,
        row_key,
        run_chase_jobs,
        summarize_chases,
    )
    from spikefuse.sim.chase_report import (
        PAIRED_COLUMNS,
        format_rows,
        paired_in_view,
        plot_accuracy_latency,
        plot_chase_cell,
        protocol_points,
    )

    width, height = _parse_size(args.size)
    if not 0.5 <= args.seconds <= 60:
        raise ValueError(f"--seconds must be in [0.5, 60]; got {args.seconds}")
    seeds = list(dict.fromkeys(args.seeds))
    if min(seeds) < 0:
        raise ValueError(f"--seeds must be ≥ 0; got {args.seeds}")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be ≥ 1; got {args.jobs}")
    worlds = list(dict.fromkeys(args.worlds))
    modes = list(dict.fromkeys(args.modes))
    video_mode = "fused" if "fused" in modes else modes[-1]
    trajectories = list(dict.fromkeys(args.trajectories))
    check_chase_settings(worlds, trajectories, seconds=float(args.seconds),
                         size=(width, height), prey_speed_m_s=float(args.prey_speed),
                         prey_distance_m=float(args.prey_distance),
                         hist_bin=int(args.hist_bin), cnn_latency_ms=args.cnn_latency_ms,
                         oracle=args.oracle, detector=args.detector,
                         score_threshold=args.score_threshold)
    out = check_output_folder(Path(args.out), "the demo writes a folder")
    names = _outputs(worlds)
    existing = [name for name in names if (out / name).exists()]
    if existing and not args.overwrite:
        raise ValueError(f"{out} already holds {', '.join(existing)}; pass --overwrite to "
                         "replace them")
    out.mkdir(parents=True, exist_ok=True)
    clock = time.perf_counter()

    threshold = CHASE_SCORE_THRESHOLD if args.score_threshold is None else args.score_threshold
    detector = None
    if args.oracle:
        what = "ground truth (oracle stand-in)"
    else:
        from spikefuse.detect.infer import default_checkpoint

        ckpt = Path(args.detector) if args.detector else default_checkpoint()
        detector, what = str(ckpt), f"{ckpt.name}, score threshold {threshold:g}"
    # (measuring the oracle's latency was refused by check_chase_settings)
    latency_ms, how = chase_cnn_latency_ms(args.cnn_latency_ms, detector, args.verifier,
                                           (width, height))
    print(f"[1/3] detector: {what}; latency {latency_ms:.1f} ms ({how})")

    video_cell = (worlds[-1], trajectories[-1], seeds[0])
    seeds_text = f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"
    with staged_outputs(*(out / n for n in names)) as temps:
        tmp = dict(zip(names, temps, strict=True))
        jobs = [ChaseJob(world=world, trajectory=traj, seed=seed, mode=mode,
                         latency_ms=latency_ms, seconds=float(args.seconds),
                         size=(width, height), prey_speed_m_s=float(args.prey_speed),
                         prey_distance_m=float(args.prey_distance), oracle=args.oracle,
                         detector=detector, verifier=args.verifier,
                         score_threshold=threshold, hist_bin=int(args.hist_bin),
                         video_path=str(tmp["chase_fused.mp4"])
                         if (world, traj, seed) == video_cell and mode == video_mode else None)
                for world in worlds for traj in trajectories for seed in seeds
                for mode in modes]
        rows, traces = [], {}
        for k, (job, row, trace) in enumerate(run_chase_jobs(jobs, args.jobs), 1):
            rows.append(row)
            traces[job.key] = trace
            print(f"[2/3] chase {k}/{len(jobs)}: {job.world}, {job.trajectory}, seed {job.seed}, "
                  f"steering on "
                  f"{job.mode}: in view {row['in_view']:.0%} ({args.seconds:g} s simulated in "
                  f"{row['wall_s']:.1f} s)", flush=True)
        order = {job.key: i for i, job in enumerate(jobs)}
        rows.sort(key=lambda r: order[row_key(r)])
        with tmp["results.csv"].open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        for world in worlds:
            cell = (world, video_cell[1], str(seeds[0]))
            plot_chase_cell({m: traces[(*cell, m)] for m in modes},
                            tmp[f"paths_{Path(world).stem}.png"],
                            f"{world}, {video_cell[1]} prey, seed {seeds[0]}")
        plot_accuracy_latency(protocol_points(list(traces.values())),
                              tmp["accuracy_latency.png"],
                              f"chase protocol, {seeds_text}: accuracy vs latency")

    print(f"[3/3] closed-loop chases, steering on {', '.join(modes)}, {seeds_text} "
          f"(measured in this run; in_view, in_fov: means over the chases, escapes: total, "
          f"others: medians; errors in px):")
    print(format_rows(summarize_chases(rows), SUMMARY_COLUMNS))
    for base, other in PAIRED_MODES:
        if base in modes and other in modes:
            print(f"{other} against {base}, chase by chase (same prey path): time in view")
            print(format_rows(paired_in_view([r for r in rows if r["mode"] == base],
                                             [r for r in rows if r["mode"] == other]),
                              PAIRED_COLUMNS))
    print(f"streams of the {video_mode} chase in the video ({video_cell[0]}, {video_cell[1]}, "
          f"seed {video_cell[2]}):")
    print(format_rows(traces[(video_cell[0], video_cell[1], str(video_cell[2]),
                              video_mode)].streams,
                      ("stream", "outputs", "accuracy", "tracking_accuracy", "recall",
                       "throughput_hz", "median_latency_ms")))
    print(f"wrote {', '.join(names)} to {out}/ in {time.perf_counter() - clock:.1f} s")
    return 0
