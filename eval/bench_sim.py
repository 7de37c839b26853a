"""Benchmark of the simulator: wall-clock seconds per simulated second, events included.

For each world (sparse and dense forest) and size (320×240, 640×480) it simulates a prey
zigzagging at 3 m/s while the predator yaws sinusoidally (peak 0.5 rad/s — a moderate ego-
motion), streaming the recording (events, frames, depth, IMU, ground truth) into an HDF5 file
in a temporary folder, ``--repeats`` times, and prints the median (and range) of wall seconds
per simulated second with the share of the renderer, the DVS emulator, the ground truth and
the writer. Then it profiles one run with cProfile and prints where the time goes.

The renderer splits each image's rows between ``--threads`` threads (default: the CPUs the
process may run on — ``taskset -c 1 python eval/bench_sim.py`` pins it to one); give several
values to compare them in one run (the recordings are the same bit for bit). The machine may
be shared: the load average (``os.getloadavg``) is printed before and after, read the figures
with it.

Targets (issue 4): ≤ 3 s per simulated s at 320×240, ≤ 10 s at 640×480.

Usage::

    python eval/bench_sim.py                       # the table + a profile
    python eval/bench_sim.py --seconds 0.5 --repeats 5 --no-profile
    python eval/bench_sim.py --threads 1 2 --worlds sparse-forest --no-profile
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

from spikefuse.sim.predator import MotionProgram
from spikefuse.sim.render import default_render_threads
from spikefuse.sim.simulate import SimConfig, simulate
from spikefuse.sim.trajectories import TrajectoryConfig

TARGETS = {(320, 240): 3.0, (640, 480): 10.0}


def bench_config(world: str, width: int, height: int, seconds: float, seed: int = 0):
    """The benchmark's simulation settings for one world and size."""
    return SimConfig(
        world=world, width=width, height=height, seconds=seconds, seed=seed,
        trajectory=TrajectoryConfig(kind="zigzag", speed_m_s=3.0, start_distance_m=6.0),
        predator=MotionProgram(kind="sinusoidal-yaw", yaw_rate_rad_s=0.5, period_s=2.0),
    )


def run_once(cfg: SimConfig, folder: Path, compression: str | None = "blosc-lz4",
             threads: int | None = None) -> dict:
    """One timed run streamed into ``folder`` (``threads``: the renderer's, ``None`` = the
    default); returns the simulator's stats."""
    stats: dict = {}
    t0 = time.perf_counter()
    rec = simulate(cfg, folder / "bench.h5", progress=False, overwrite=True, stats=stats,
                   compression=compression, render_threads=threads)
    rec.close()
    stats["wall_s"] = time.perf_counter() - t0
    stats["h5_mb"] = (folder / "bench.h5").stat().st_size / 1e6
    return stats


def _row(world: str, w: int, h: int, threads: int, runs: list[dict], seconds: float) -> dict:
    """One table row: the median (and range) of wall s per simulated s, the median run's
    shares."""
    # the world build (set-up) is paid once per run, not per simulated second
    per_s = [(r["wall_s"] - r["setup_s"]) / seconds for r in runs]
    r0 = sorted(runs, key=lambda r: r["wall_s"])[len(runs) // 2]
    loop = r0["wall_s"] - r0["setup_s"]
    return {
        "world": world, "size": f"{w}x{h}", "threads": threads,
        "rps": r0["renders"] / seconds, "eps": r0["events"] / seconds,
        "med": statistics.median(per_s), "lo": min(per_s), "hi": max(per_s),
        "shares": {k: r0[k] / loop for k in ("render_s", "dvs_s", "gt_s", "write_s")},
        "ms": 1e3 * r0["render_s"] / max(r0["renders"], 1),
        "target": TARGETS.get((w, h)), "setup": r0["setup_s"],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=0.3, help="simulated seconds per run")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per setting")
    p.add_argument("--worlds", nargs="+", default=["sparse-forest", "dense-forest"])
    p.add_argument("--sizes", nargs="+", default=["320x240", "640x480"])
    p.add_argument("--threads", nargs="+", type=int, default=[None],
                   help="renderer threads to compare (default: the CPUs the process may use)")
    p.add_argument("--no-profile", action="store_true", help="skip the cProfile run")
    p.add_argument("--compression", default="blosc-lz4",
                   choices=("blosc-lz4", "gzip", "lzf", "none"),
                   help="HDF5 compression of the written recording")
    args = p.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes]
    comp = None if args.compression == "none" else args.compression
    threads = [default_render_threads() if n is None else n for n in args.threads]
    rows = []
    load0 = os.getloadavg()
    print(f"load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} (1, 5, 15 min) on "
          f"{os.cpu_count()} CPUs; this process may use {len(os.sched_getaffinity(0))}",
          flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        # warm-up: numba compiles (or loads from cache) the renderer and the DVS kernels
        run_once(bench_config(args.worlds[0], 64, 48, 0.05), folder)
        for world in args.worlds:
            for w, h in sizes:
                cfg = bench_config(world, w, h, args.seconds)
                # repeats interleaved across thread counts, so a change of load hits all alike
                runs = {n: [] for n in threads}
                for _ in range(args.repeats):
                    for n in threads:
                        runs[n].append(run_once(cfg, folder, comp, n))
                for n in threads:
                    rows.append(_row(world, w, h, n, runs[n], args.seconds))
                    print(f"  {world} {w}x{h} {n} thread(s): {rows[-1]['med']:.2f} s per "
                          "simulated s", flush=True)
        load1 = os.getloadavg()
        print()
        print(f"wall-clock seconds per simulated second (median of {args.repeats} runs of "
              f"{args.seconds:g} s; events, frames, depth, IMU, GT, HDF5 writing ({comp}) "
              "included; the one-off world build ('setup', s) excluded); load average "
              f"{load0[0]:.2f} before, {load1[0]:.2f} after")
        head = (f"{'world':<14} {'size':>8} {'thr':>3} {'renders/s':>9} {'Mev/s':>6} "
                f"{'s per s':>8} {'range':>13} {'ms/render':>9} {'render':>6} {'dvs':>5} "
                f"{'gt':>5} {'write':>5} {'setup':>5} {'target':>6}")
        print(head)
        print("-" * len(head))
        for r in rows:
            sh = r["shares"]
            target = r["target"]
            spread = f"{r['lo']:.2f}–{r['hi']:.2f}"
            print(f"{r['world']:<14} {r['size']:>8} {r['threads']:>3} {r['rps']:>9.0f} "
                  f"{r['eps'] / 1e6:>6.2f} {r['med']:>8.2f} "
                  f"{spread:>13} "
                  f"{r['ms']:>9.1f} {sh['render_s']:>6.0%} {sh['dvs_s']:>5.0%} "
                  f"{sh['gt_s']:>5.0%} {sh['write_s']:>5.0%} {r['setup']:>5.1f} "
                  f"{'' if target is None else f'≤ {target:g}':>6}")
        if not args.no_profile:
            w, h = sizes[0]
            cfg = bench_config(args.worlds[0], w, h, min(args.seconds, 0.2))
            prof = cProfile.Profile()
            prof.enable()
            run_once(cfg, folder, comp, threads[0])
            prof.disable()
            out = io.StringIO()
            pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(14)
            print()
            print(f"cProfile of one {args.worlds[0]} {w}x{h} run (by own time):")
            lines = out.getvalue().splitlines()
            start = next(i for i, line in enumerate(lines) if "ncalls" in line)
            print("\n".join(lines[start - 2:]))
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "bench_sim.py"))
