"""Benchmark of the ray caster: renders per second per world, size and output set.

For each world and image size it renders a DVS-like sub-frame sequence — the camera 2 m up,
yawing at 1 rad/s and pitched a little, the prey 6 m ahead — in two modes:

- ``intensity``: ``need_rgb=False, need_depth=False, need_mask=False`` (the DVS sub-frames);
- ``full``: intensity + RGB + depth + prey mask (frames).

Each repeat renders ``--renders`` consecutive sub-frames into preallocated buffers; the table
gives the median (and min) milliseconds per render over ``--repeats`` repeats and the median
renders per second, for each ``--threads`` value (the renderer shares a render's bands of
rows out between that many threads; default 1 and the CPUs the process may use). The machine
may be shared, so look at the median and the min together, and at the load average printed
before and after.

Targets (issue 4): a 640×480 render in ≤ ~10 ms and a 320×240 one in ≤ ~3 ms.

Usage::

    python eval/bench_render.py
    python eval/bench_render.py --worlds dense-forest --sizes 640x480 --repeats 9
    python eval/bench_render.py --supersample 2
    taskset -c 1 python eval/bench_render.py --threads 1
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from spikefuse.events.recording import CameraIntrinsics
from spikefuse.sim import Pose, PreyState, Renderer, World, available_worlds
from spikefuse.sim.render import default_render_threads


def sequence(n: int, t0: float = 0.0, yaw_rate: float = 1.0, dt: float = 0.5e-3):
    """``n`` consecutive (time, camera pose, prey) of the benchmark's motion."""
    out = []
    for k in range(n):
        t = t0 + k * dt
        yaw = 0.3 + yaw_rate * t
        pose = Pose.from_euler([0.0, 0.0, 2.0], yaw, 0.08)
        fwd = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        prey = PreyState(pose.position + 6.0 * fwd + [0.0, 0.0, 0.6], yaw + 0.5)
        out.append((t, pose, prey))
    return out


def bench(renderer: Renderer, mode: str, renders: int, repeats: int) -> list[float]:
    """Milliseconds per render, one value per repeat."""
    need = mode == "full"
    buf = renderer.new_buffers()
    seq = sequence(renders)
    t, pose, prey = seq[0]
    renderer.render(pose, prey, t, buf, need_rgb=need, need_depth=need, need_mask=need)  # JIT
    per = []
    for rep in range(repeats):
        seq = sequence(renders, t0=0.2 * rep)
        t_start = time.perf_counter()
        for t, pose, prey in seq:
            renderer.render(pose, prey, t, buf, need_rgb=need, need_depth=need, need_mask=need)
        per.append((time.perf_counter() - t_start) * 1e3 / renders)
    return per


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", nargs="*", default=None, help="default: every shipped world")
    p.add_argument("--sizes", nargs="*", default=["320x240", "640x480"])
    p.add_argument("--modes", nargs="*", default=["intensity", "full"])
    p.add_argument("--renders", type=int, default=40, help="renders per repeat")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--supersample", type=int, default=1)
    p.add_argument("--threads", nargs="*", type=int, default=None,
                   help="renderer threads to compare (default: 1 and the CPUs available)")
    p.add_argument("--hfov", type=float, default=70.0)
    args = p.parse_args(argv)
    worlds = args.worlds or available_worlds()
    threads = args.threads or sorted({1, default_render_threads()})
    load = os.getloadavg()
    print(f"ray caster, supersample {args.supersample}, {args.renders} renders × "
          f"{args.repeats} repeats; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    header = (f"{'world':14s} {'size':>8s} {'mode':>10s} {'objects':>7s} {'thr':>3s} "
              f"{'median ms':>9s} {'min ms':>7s} {'renders/s':>9s}")
    print(header)
    print("-" * len(header))
    for name in worlds:
        world = World.build(name)
        for size in args.sizes:
            w, h = (int(v) for v in size.lower().split("x"))
            intr = CameraIntrinsics.from_fov(w, h, args.hfov)
            for n in threads:
                r = Renderer(world, intr, supersample=args.supersample, num_threads=n)
                for mode in args.modes:
                    per = bench(r, mode, args.renders, args.repeats)
                    med = statistics.median(per)
                    print(f"{name:14s} {size:>8s} {mode:>10s} {world.num_objects:7d} {n:3d} "
                          f"{med:9.2f} {min(per):7.2f} {1e3 / med:9.0f}", flush=True)
                r.close()
    load = os.getloadavg()
    print(f"load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
