"""``spikefuse demo``: the built-in closed-loop chase protocol, steering modes side by side.

1. Loads the shipped default detector (:func:`spikefuse.detect.infer.default_checkpoint`). Its
   latency is the protocol's, 118 ms given
   (:data:`spikefuse.sim.chase_protocol.PROTOCOL_CNN_LATENCY_MS`, which says where it comes
   from), so the CNN's timing is the same on every machine (the SNN's per-epoch processing
   time, ~0.08 ms against a 3.78 ms epoch, is still measured); ``--cnn-latency-ms measured``
   times the detector on this host instead (one thread, as in the chases),
   ``--cnn-latency-ms L`` gives another.
2. Flies a part of the protocol's chases, each from the same start once per steering mode —
   by default both forests × the two trajectories with abrupt manoeuvres (``zigzag``,
   ``escape``: velocity steps; ``escape`` the most evasive) × the protocol's first seed × three
   modes, 12 chases (:data:`DEMO_TRAJECTORIES`, :data:`DEMO_SEEDS`, :data:`DEMO_MODES`):
   ``cnn`` (the paper's CNN-only: the CNN alone, the last detection held), ``alg2``
   (Algorithm 2: the SNN every epoch and the CNN on the adaptive schedule with the on-demand
   trigger) and ``fused`` (the system's steering: the target tracker on the CNN, with the local
   event readout where it is offered). ``--full`` flies the whole protocol, 120 chases: seeds 0,
   1 and 2 × the four trajectories (adding ``straight`` and ``sinusoid``) × its five modes
   (adding ``cnn-track``: the tracker on CNN results alone, the strong baseline; ``falanga``:
   the tracker with Falanga et al.'s readout after CNN misses); ``--seeds``, ``--modes``,
   ``--trajectories`` and ``--worlds`` choose another part (with or without ``--full``). At
   the tracker's default settings the event readout is never offered (``events_when="never"``),
   so a ``fused`` chase is the ``cnn-track`` chase
   (:func:`~spikefuse.sim.chase.fused_steers_as_cnn_track`); the printout says so, and with
   both flown counts the chases whose rows agree. The chases run in ``--jobs`` processes. The
   simulator renders the frames and emulates the events and IMU as the predator moves. A single
   chase cannot show what the comparison is about (in most chases the modes keep the prey in
   view all the time), so the demo runs every cell of its part rather than a chosen chase; the
   line after the detector's names the part (chases, worlds, trajectories, seeds, modes), and
   so does the table's header.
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

HELP = ("the built-in closed-loop chase protocol: CNN-only, Algorithm 2 and fused side by side "
        "(--full: the whole protocol, five modes, three seeds)")

WORLDS = ("sparse-forest", "dense-forest")
TRAJECTORIES = ("straight", "sinusoid", "zigzag", "escape")
SEEDS = (0, 1, 2)
CNN_LATENCY_MS = 118.0
MODES = ("cnn", "cnn-track", "alg2", "fused", "falanga")
CHOICES_MODES = ("fused", "cnn-track", "falanga", "alg2", "cnn", "snn")
"""The protocol's forests, trajectories, seeds, CNN latency (ms) and modes —
``spikefuse.sim.chase_protocol``'s, spelled here so the parser does not import the simulator;
a test checks they agree."""

DEMO_TRAJECTORIES = ("zigzag", "escape")
"""The trajectories the demo flies by default: the two with abrupt manoeuvres (velocity
steps; ``escape`` the most evasive, the video's); ``--full`` flies :data:`TRAJECTORIES`."""

DEMO_SEEDS = (0,)
"""The seeds the demo flies by default: the protocol's first; ``--full`` flies
:data:`SEEDS`."""

DEMO_MODES = ("cnn", "alg2", "fused")
"""The modes the demo flies by default: the paper's CNN-only, its Algorithm 2 (the SNN every
epoch) and the system's steering, ``fused`` (at the tracker's default settings it flies the
``cnn-track`` chases); ``--full`` flies :data:`MODES`."""

DEMO_CHASES = len(WORLDS) * len(DEMO_TRAJECTORIES) * len(DEMO_SEEDS) * len(DEMO_MODES)
"""The chases the demo flies by default: 12."""

FULL_CHASES = len(WORLDS) * len(TRAJECTORIES) * len(SEEDS) * len(MODES)
"""The chases of the whole protocol (``--full``): 120."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    parser.add_argument("--worlds", "--world", nargs="+", default=list(WORLDS),
                        help="worlds (the protocol's: sparse-forest dense-forest)")
    parser.add_argument("--trajectories", "--trajectory", nargs="+", default=None,
                        choices=TRAJECTORIES,
                        help="prey trajectories (default " + " ".join(DEMO_TRAJECTORIES)
                        + "; with --full the protocol's four: " + " ".join(TRAJECTORIES) + ")")
    parser.add_argument("--seeds", "--seed", type=int, nargs="+", default=None,
                        help="the protocol seeds to run (default 0, the protocol's first; "
                        "with --full 0 1 2)")
    parser.add_argument("--modes", nargs="+", default=None, choices=CHOICES_MODES,
                        help="steering modes (default " + " ".join(DEMO_MODES) + ": "
                        "CNN-only, Algorithm 2 and the system's steering; with --full the "
                        "protocol's: " + " ".join(MODES) + ")")
    parser.add_argument("--slow", action="store_true",
                        help="chase_fused.mp4 shows one SNN epoch per frame (slow motion) "
                             "instead of real time")
    parser.add_argument("--full", action="store_true",
                        help=f"fly the whole protocol, {FULL_CHASES} chases: both forests × "
                        f"the trajectories {' '.join(TRAJECTORIES)} × seeds "
                        f"{' '.join(map(str, SEEDS))} × the modes {' '.join(MODES)} (by "
                        f"default the demo flies {DEMO_CHASES}: "
                        f"{' '.join(DEMO_TRAJECTORIES)} × seed "
                        f"{' '.join(map(str, DEMO_SEEDS))} × {' '.join(DEMO_MODES)}); "
                        "--trajectories, --seeds and --modes still choose")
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


def demo_part(args: argparse.Namespace) -> tuple[list[str], list[str], list[int], list[str]]:
    """The part of the protocol a demo flies: the flags given, else the defaults (the whole
    protocol's with ``--full``), each without repeats.

    Args:
        args: the parsed flags.

    Returns:
        ``(worlds, trajectories, seeds, modes)``.

    Raises:
        ValueError: for a seed < 0.
    """
    trajectories = args.trajectories if args.trajectories is not None else \
        list(TRAJECTORIES if args.full else DEMO_TRAJECTORIES)
    seeds = args.seeds if args.seeds is not None else list(SEEDS if args.full else DEMO_SEEDS)
    modes = args.modes if args.modes is not None else list(MODES if args.full else DEMO_MODES)
    seeds = list(dict.fromkeys(int(s) for s in seeds))
    if min(seeds) < 0:
        raise ValueError(f"--seeds must be ≥ 0; got {args.seeds}")
    return (list(dict.fromkeys(args.worlds)), list(dict.fromkeys(trajectories)), seeds,
            list(dict.fromkeys(modes)))


def describe_part(worlds: list[str], trajectories: list[str], seeds: list[int],
                  modes: list[str], fused_is_cnn_track: bool) -> str:
    """The printout's line naming the part of the protocol flown.

    Args:
        worlds, trajectories, seeds, modes: the part (:func:`demo_part`).
        fused_is_cnn_track: ``fused`` flies the ``cnn-track`` chases at these settings
            (:func:`~spikefuse.sim.chase.fused_steers_as_cnn_track`).

    Returns:
        E.g. ``"12 chases, the demo's default part of the protocol (--full: the whole, 120
        chases): 2 worlds (sparse-forest, dense-forest) × 2 trajectories (zigzag, escape) ×
        seed 0 × 3 modes (cnn, alg2, fused)"``, with a note on ``fused`` and ``cnn-track``.
    """
    n = len(worlds) * len(trajectories) * len(seeds) * len(modes)
    part = (worlds, trajectories, seeds, modes)
    if part == (list(WORLDS), list(DEMO_TRAJECTORIES), list(DEMO_SEEDS), list(DEMO_MODES)):
        which = f"the demo's default part of the protocol (--full: the whole, {FULL_CHASES} " \
                "chases)"
    elif part == (list(WORLDS), list(TRAJECTORIES), list(SEEDS), list(MODES)):
        which = "the whole protocol"
    else:
        which = f"a part of the protocol chosen by the flags (the whole: --full, {FULL_CHASES} " \
                "chases)"

    def named(items: list, one: str, many: str) -> str:
        return f"{one} {items[0]}" if len(items) == 1 else \
            f"{len(items)} {many} ({', '.join(map(str, items))})"

    text = (f"{n} chase{'s' if n != 1 else ''}, {which}: {named(worlds, 'world', 'worlds')} × "
            f"{named(trajectories, 'trajectory', 'trajectories')} × "
            f"{named(seeds, 'seed', 'seeds')} × {named(modes, 'mode', 'modes')}")
    if fused_is_cnn_track and "fused" in modes:
        text += ("; at these tracker settings the event readout is never offered, so fused "
                 "flies the cnn-track chases" + (" (both flown, compared below)"
                                                 if "cnn-track" in modes else
                                                 " (cnn-track not flown)"))
    return text


HOST_TIMED_COLUMNS = ("wall_s", "cpu_s", "median_latency_ms", "fused_latency_ms")
"""The results columns with this host's timings in them (the chase's wall and CPU time, the
SNN's measured latency)."""


def same_rows(rows: list[dict], mode: str, other: str) -> tuple[int, int]:
    """How many chases of two modes have the same row, the mode and
    :data:`HOST_TIMED_COLUMNS` left out (NaN equal to NaN).

    Args:
        rows: results rows.
        mode, other: the two modes.

    Returns:
        ``(alike, pairs)``: chases alike, chases flown in both modes.
    """
    def values(row: dict) -> dict:
        return {k: ("nan" if isinstance(v, float) and v != v else v) for k, v in row.items()
                if k not in ("mode", *HOST_TIMED_COLUMNS)}

    by_cell = {(r["world"], r["trajectory"], str(r["seed"])): r for r in rows
               if r["mode"] == other}
    pairs = [(r, by_cell[(r["world"], r["trajectory"], str(r["seed"]))]) for r in rows
             if r["mode"] == mode and (r["world"], r["trajectory"], str(r["seed"])) in by_cell]
    return sum(values(a) == values(b) for a, b in pairs), len(pairs)


def _outputs(worlds: list[str]) -> list[str]:
    """The demo's output files for these worlds (a world given as a YAML path by its stem)."""
    return ["results.csv", *(f"paths_{Path(w).stem}.png" for w in worlds),
            "accuracy_latency.png", "chase_fused.mp4"]


def run(args: argparse.Namespace) -> int:
    from spikefuse.cli.outputs import staged_outputs
    from spikefuse.sim.chase import ChaseConfig, fused_steers_as_cnn_track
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
    worlds, trajectories, seeds, modes = demo_part(args)
    if args.jobs < 1:
        raise ValueError(f"--jobs must be ≥ 1; got {args.jobs}")
    video_mode = "fused" if "fused" in modes else modes[-1]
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
    part = describe_part(worlds, trajectories, seeds, modes,
                         fused_steers_as_cnn_track(ChaseConfig()))
    print(f"[2/3] {part}", flush=True)
    with staged_outputs(*(out / n for n in names)) as temps:
        tmp = dict(zip(names, temps, strict=True))
        jobs = [ChaseJob(world=world, trajectory=traj, seed=seed, mode=mode,
                         latency_ms=latency_ms, seconds=float(args.seconds),
                         size=(width, height), prey_speed_m_s=float(args.prey_speed),
                         prey_distance_m=float(args.prey_distance), oracle=args.oracle,
                         detector=detector, verifier=args.verifier,
                         score_threshold=threshold, hist_bin=int(args.hist_bin),
                         video_path=str(tmp["chase_fused.mp4"])
                         if (world, traj, seed) == video_cell and mode == video_mode else None,
                         video_slow=bool(args.slow))
                for world in worlds for traj in trajectories for seed in seeds
                for mode in modes]
        rows, traces = [], {}
        # started last world first (by default the dense forest, whose chases take longest),
        # so the processes' last chases are short ones and they finish close together; the
        # rows are put back in the table's order below
        for k, (job, row, trace) in enumerate(run_chase_jobs(jobs[::-1], args.jobs), 1):
            rows.append(row)
            traces[job.key] = trace
            print(f"[2/3] chase {k}/{len(jobs)}: {job.world}, {job.trajectory}, seed {job.seed}, "
                  f"steering on "
                  f"{job.mode}: in view {row['in_view']:.0%} ({args.seconds:g} s simulated in "
                  f"{row['wall_s']:.1f} s, {row['cpu_s']:.1f} s CPU)", flush=True)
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

    print(f"[3/3] closed-loop chases: {part}\n(measured in this run; in_view, in_fov: means "
          f"over the chases, escapes: total, others: medians; errors in px):")
    print(format_rows(summarize_chases(rows), SUMMARY_COLUMNS))
    for base, other in PAIRED_MODES:
        if base in modes and other in modes:
            print(f"{other} against {base}, chase by chase (same prey path): time in view")
            print(format_rows(paired_in_view([r for r in rows if r["mode"] == base],
                                             [r for r in rows if r["mode"] == other]),
                              PAIRED_COLUMNS))
    if "fused" in modes and "cnn-track" in modes:
        alike, pairs = same_rows(rows, "fused", "cnn-track")
        print(f"fused and cnn-track: {alike} of {pairs} chases alike row for row (the columns "
              f"timed on this host, {', '.join(HOST_TIMED_COLUMNS)}, left out)")
    print(f"streams of the {video_mode} chase in the video ({video_cell[0]}, {video_cell[1]}, "
          f"seed {video_cell[2]}):")
    print(format_rows(traces[(video_cell[0], video_cell[1], str(video_cell[2]),
                              video_mode)].streams,
                      ("stream", "outputs", "accuracy", "tracking_accuracy", "recall",
                       "throughput_hz", "median_latency_ms")))
    cpu_s = sum(float(r["cpu_s"]) for r in rows)
    print(f"wrote {', '.join(names)} to {out}/ in {time.perf_counter() - clock:.1f} s "
          f"({len(rows)} chases, {cpu_s:.0f} s CPU: {cpu_s / len(rows):.1f} s a chase)")
    return 0
