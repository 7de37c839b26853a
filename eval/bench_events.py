"""Event-core throughput: epoch slicing + count frames, HDF5 writing and streaming reading.

Prints a table of events/s (median of ``--repeats`` runs), both per wall-clock second and per
second of this process's CPU time (the second is steadier on a shared machine; the load average
is printed with the table).

(a) ``iter_epochs`` + per-epoch ``count_frame(..., out=buffer)`` on ``--events`` uniform-random
    events at 640×480, τ = 3780 µs, at two event rates (1.28 M ev/s — the paper's FPGA layer-1
    rate — and 10 M ev/s, i.e. different durations and events per epoch); with a breakdown
    (slicing alone, zeroing the frame alone) and the O(events)-clearing ``CountFrameBuffer``.
(b) HDF5: ``write_hdf5`` of the 1.28 M ev/s stream, then streaming ``iter_epochs`` over the
    whole file counting events per epoch, plus per-epoch ``read_time`` (random-access pattern).

Usage::

    python eval/bench_events.py                 # 10 M events, 3 repeats
    python eval/bench_events.py --events 2000000 --repeats 5 --compression lzf
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from spikefuse.events import Recording, count_frame, iter_epochs, make_events
from spikefuse.events.hdf5 import read_hdf5
from spikefuse.events.hdf5_writer import write_hdf5

try:  # the O(events)-clearing buffer, when this checkout has it
    from spikefuse.events.epochs import CountFrameBuffer
except ImportError:  # pragma: no cover - older cores
    CountFrameBuffer = None

TARGET_SLICE_COUNT = 50e6
TARGET_HDF5_READ = 20e6


def uniform_events(n: int, rate_ev_s: float, sensor: tuple[int, int], seed: int) -> np.ndarray:
    """``n`` events, uniform over the sensor and over ``n / rate`` seconds, sorted in time.

    Args:
        n: number of events.
        rate_ev_s: event rate in events/s (sets the duration).
        sensor: ``(W, H)`` in px.
        seed: random seed.

    Returns:
        An ``EVENT_DTYPE`` array of ``n`` events.
    """
    rng = np.random.default_rng(seed)
    duration_us = max(1, int(round(n / rate_ev_s * 1e6)))
    t = np.sort(rng.integers(0, duration_us, n))
    return make_events(t, rng.integers(0, sensor[0], n), rng.integers(0, sensor[1], n),
                       rng.integers(0, 2, n))


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    """Runs ``fn`` ``repeats`` times; returns the median wall and CPU seconds and its result."""
    walls, cpus, result = [], [], None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), result


def slice_and_count(events: np.ndarray, sensor, epoch_us: int, out: np.ndarray) -> int:
    n_epochs = 0
    for ep in iter_epochs(events, epoch_us):
        count_frame(ep.events, sensor, out=out)
        n_epochs += 1
    return n_epochs


def slice_only(events: np.ndarray, epoch_us: int) -> int:
    n_epochs = 0
    for _ in iter_epochs(events, epoch_us):
        n_epochs += 1
    return n_epochs


def zero_only(out: np.ndarray, n_epochs: int) -> int:
    for _ in range(n_epochs):
        out.fill(0)
    return n_epochs


def slice_and_buffer(events: np.ndarray, sensor, epoch_us: int) -> int:
    buf = CountFrameBuffer(sensor)
    n_epochs = 0
    for ep in iter_epochs(events, epoch_us):
        buf.update(ep.events)
        n_epochs += 1
    return n_epochs


def stream_file(path: Path, epoch_us: int) -> tuple[int, int]:
    n = n_epochs = 0
    with read_hdf5(path) as rec:
        for ep in rec.events.iter_epochs(epoch_us):
            n += ep.events.size
            n_epochs += 1
    return n, n_epochs


def read_time_epochs(path: Path, epoch_us: int, max_epochs: int) -> tuple[int, int]:
    n = k = 0
    with read_hdf5(path) as rec:
        src = rec.events
        t0 = src.t_first_us
        while k < max_epochs and t0 + k * epoch_us <= src.t_last_us:
            n += src.read_time(t0 + k * epoch_us, t0 + (k + 1) * epoch_us).size
            k += 1
    return n, k


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=10_000_000, help="events per stream")
    parser.add_argument("--repeats", type=int, default=3, help="runs per row (median); ≥ 3")
    parser.add_argument("--epoch-us", type=int, default=3780, help="epoch τ in µs")
    parser.add_argument("--rates", type=float, nargs="+", default=[1.28e6, 10e6],
                        help="event rates in events/s for (a)")
    parser.add_argument("--compression", default="blosc-lz4",
                        choices=("blosc-lz4", "gzip", "lzf", "none"),
                        help="HDF5 compression for (b)")
    parser.add_argument("--read-time-epochs", type=int, default=500,
                        help="epochs read with read_time in (b)")
    parser.add_argument("--skip-hdf5", action="store_true", help="only run (a)")
    parser.add_argument("--skip-slicing", action="store_true", help="only run (b)")
    args = parser.parse_args(argv)
    if args.repeats < 3:
        parser.error("--repeats must be ≥ 3 (the table reports medians)")
    sensor = (640, 480)
    n = args.events
    rows: list[tuple[str, int, int, float, float, float | None]] = []

    def add(name, n_ev, n_ep, wall, cpu, target=None):
        rows.append((name, n_ev, n_ep, wall, cpu, target))

    out = np.zeros((sensor[1], sensor[0]), dtype=np.int32)
    streams = {}
    for rate in args.rates if not args.skip_slicing else args.rates[:1]:
        ev = uniform_events(n, rate, sensor, seed=int(rate))
        streams[rate] = ev
        if args.skip_slicing:
            continue
        count_frame(ev[:10], sensor, out=out)  # compile the numba kernels outside the timing
        label = f"{rate / 1e6:g} M ev/s"
        wall, cpu, n_ep = timed(lambda ev=ev: slice_and_count(ev, sensor, args.epoch_us, out),
                                args.repeats)
        add(f"(a) slice + count_frame(out=), {label}", n, n_ep, wall, cpu, TARGET_SLICE_COUNT)
        wall, cpu, _ = timed(lambda ev=ev: slice_only(ev, args.epoch_us), args.repeats)
        add(f"    of which: slicing alone, {label}", n, n_ep, wall, cpu)
        wall, cpu, _ = timed(lambda n_ep=n_ep: zero_only(out, n_ep), args.repeats)
        add(f"    of which: out.fill(0) alone, {label}", n, n_ep, wall, cpu)
        if CountFrameBuffer is not None:
            slice_and_buffer(ev[:10], sensor, args.epoch_us)
            wall, cpu, _ = timed(lambda ev=ev: slice_and_buffer(ev, sensor, args.epoch_us),
                                 args.repeats)
            add(f"(a') slice + CountFrameBuffer, {label}", n, n_ep, wall, cpu,
                TARGET_SLICE_COUNT)

    sizes = {}
    if not args.skip_hdf5:
        rate = args.rates[0]
        ev = streams[rate]
        rec = Recording(ev, sensor)
        compression = None if args.compression == "none" else args.compression
        with tempfile.TemporaryDirectory(prefix="bench_events_") as tmp:
            path = Path(tmp) / "bench.h5"
            wall, cpu, _ = timed(
                lambda: write_hdf5(rec, path, overwrite=True, compression=compression),
                args.repeats,
            )
            sizes["bytes_per_event"] = path.stat().st_size / n
            add(f"(b) write_hdf5 ({args.compression})", n, 0, wall, cpu)
            wall, cpu, (n_read, n_ep) = timed(lambda: stream_file(path, args.epoch_us),
                                              args.repeats)
            assert n_read == n, (n_read, n)
            add(f"(b) streaming iter_epochs ({args.compression})", n, n_ep, wall, cpu,
                TARGET_HDF5_READ)
            wall, cpu, (n_rt, k) = timed(
                lambda: read_time_epochs(path, args.epoch_us, args.read_time_epochs),
                args.repeats,
            )
            add(f"(b) read_time per epoch, first {k} epochs", n_rt, k, wall, cpu)

    load = os.getloadavg()
    print(f"events per stream: {n:,}; sensor {sensor[0]}×{sensor[1]}; τ = {args.epoch_us} µs; "
          f"median of {args.repeats}; {os.cpu_count()} CPUs, load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if sizes:
        print(f"HDF5 file: {sizes['bytes_per_event']:.2f} bytes/event ({args.compression})")
    header = (f"{'benchmark':<48} {'events':>11} {'epochs':>7} {'wall s':>8} "
              f"{'M ev/s wall':>12} {'M ev/s CPU':>11} {'target':>8}")
    print(header)
    print("-" * len(header))
    for name, n_ev, n_ep, wall, cpu, target in rows:
        tgt = "" if target is None else f"≥{target / 1e6:g}"
        mark = "" if target is None else (" ok" if n_ev / wall >= target else " MISS")
        print(f"{name:<48} {n_ev:>11,} {n_ep:>7,} {wall:>8.3f} {n_ev / wall / 1e6:>12.1f} "
              f"{n_ev / cpu / 1e6:>11.1f} {tgt:>8}{mark}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "bench_events.py"))
