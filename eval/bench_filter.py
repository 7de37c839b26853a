"""Ego-motion filter throughput: outputs/s of the whole per-epoch path, layer-1 events/s.

For each sensor (346×260, 640×480, 1280×720) and event rate (0.3, 1.28, 5, 20 M ev/s) at
τ = 3.78 ms (``rate·τ`` events per epoch), on the same seeded uniform-random events (the worst case
for memory locality; real scenes cluster their events), it measures:

- ``auto`` / ``sparse`` / ``bitset`` / ``dense``: :class:`~spikefuse.snn.streaming.StreamingFilter`
  on that path, ``process_epoch(events, v_h, v_v)`` (= ``push`` + ``end_epoch``) → position
  (outputs/s, maps off);
- ``L1 scatter`` / ``L1 bits``: layer 1 alone (``push`` only, the epoch's evaluation untimed), in
  events/s, on the sparse path (each event adds its span weights to 2s potentials) and on the
  bitset path (one bit per pixel);
- ``numpy``: the dense NumPy reference (``counts_from_events`` + ``algorithm1``), outputs/s;
- ``dv BA``: dv-processing's ``noise.BackgroundActivityNoiseFilter`` (2 ms window) on the same
  epochs as ``dv.EventStore`` packets: ``accept`` + ``generateEvents`` (outputs/s and events/s;
  building the stores is not timed).

Every figure is the median over ``--repeats`` runs of ``--epochs`` epochs, wall-clock; the machine's
load average is printed, because other processes share the CPU.

Usage::

    python eval/bench_filter.py                     # full table
    python eval/bench_filter.py --sizes 640x480 --rates 1.28 --repeats 9
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import time

import numpy as np

from spikefuse.events import make_events
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.reference import algorithm1, counts_from_events
from spikefuse.snn.streaming import StreamingFilter

EPOCH_US = 3780
V_H, V_V = 800.0, 300.0  # px/s: bins 3 and 1 with the default tables


def make_epochs(width: int, height: int, rate: float, n_epochs: int, seed: int):
    """``n_epochs`` epochs of ``rate·τ`` uniform-random events (time-sorted)."""
    rng = np.random.default_rng(seed)
    m = int(round(rate * EPOCH_US * 1e-6))
    out = []
    for k in range(n_epochs):
        t = np.sort(rng.integers(k * EPOCH_US, (k + 1) * EPOCH_US, m))
        out.append(make_events(t, rng.integers(0, width, m), rng.integers(0, height, m),
                               rng.integers(0, 2, m)))
    return out


def median_rate(fn, count: int, repeats: int) -> float:
    """Median of ``count / seconds`` over ``repeats`` calls of ``fn`` (which returns seconds or
    ``None`` to be timed whole)."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        busy = fn()
        dt = busy if busy is not None else time.perf_counter() - t0
        rates.append(count / dt)
    return statistics.median(rates)


def bench_path(cfg, epochs, path, repeats):
    f = StreamingFilter(cfg, path=path)
    f.process_epoch(epochs[0], V_H, V_V)  # compile / warm

    def run():
        for ev in epochs:
            f.process_epoch(ev, V_H, V_V)

    return median_rate(run, len(epochs), repeats)


def bench_layer1(cfg, epochs, path, repeats):
    f = StreamingFilter(cfg, path=path)
    f.process_epoch(epochs[0], V_H, V_V)

    def run():
        busy = 0.0
        for ev in epochs:
            t0 = time.perf_counter()
            f.push(ev)
            busy += time.perf_counter() - t0
            f.end_epoch(V_H, V_V)
        return busy

    return median_rate(run, sum(e.size for e in epochs), repeats)


def bench_numpy(cfg, epochs, repeats):
    def run():
        for ev in epochs:
            algorithm1(counts_from_events(ev, cfg), V_H, V_V, None, cfg)

    return median_rate(run, len(epochs), repeats)


def dv_stores(epochs):
    import dv_processing as dv

    stores = []
    for ev in epochs:
        store = dv.EventStore()
        for t, x, y, p in zip(ev["t"].tolist(), ev["x"].tolist(), ev["y"].tolist(),
                              ev["p"].tolist(), strict=True):
            store.push_back(t, x, y, bool(p))
        stores.append(store)
    return stores


def bench_dv(width, height, stores, repeats):
    import dv_processing as dv

    def run():
        ba = dv.noise.BackgroundActivityNoiseFilter(
            (width, height), backgroundActivityDuration=datetime.timedelta(milliseconds=2))
        for store in stores:
            ba.accept(store)
            ba.generateEvents()

    n_out = median_rate(run, len(stores), repeats)
    return n_out, n_out * (sum(s.size() for s in stores) / len(stores))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="346x260,640x480,1280x720")
    parser.add_argument("--rates", default="0.3,1.28,5,20", help="M events/s")
    parser.add_argument("--epochs", type=int, default=40, help="epochs per run")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--numpy-epochs", type=int, default=6)
    parser.add_argument("--no-dv", action="store_true", help="skip dv-processing")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.epochs < 1 or args.repeats < 1:
        parser.error(f"--epochs and --repeats must be ≥ 1; got {args.epochs}, {args.repeats}")
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    rates = [float(r) * 1e6 for r in args.rates.split(",")]
    try:
        import dv_processing  # noqa: F401
        have_dv = not args.no_dv
    except ImportError:
        have_dv = False

    print(f"τ = {EPOCH_US} µs, span 10, default tables, v = ({V_H:g}, {V_V:g}) px/s, uniform "
          f"random events; median of {args.repeats} runs × {args.epochs} epochs; "
          f"load average before: {os.getloadavg()[0]:.2f}")
    head = (f"{'sensor':>9} {'Mev/s':>6} {'ev/ep':>6} | {'auto':>7} {'sparse':>7} {'bitset':>7} "
            f"{'dense':>7} {'numpy':>6} {'dv BA':>7} | {'L1 scat':>8} {'L1 bits':>8} "
            f"{'dv BA':>8}")
    print(f"{'':24}| {'outputs/s (whole per-epoch path)':^54}| {'M events/s':^26}")
    print(head)
    print("-" * len(head))
    for w, h in sizes:
        cfg = FilterConfig(h, w, epoch_us=EPOCH_US)
        for rate in rates:
            epochs = make_epochs(w, h, rate, args.epochs, args.seed)
            res = {p: bench_path(cfg, epochs, p, args.repeats)
                   for p in ("auto", "sparse", "bitset", "dense")}
            l1s = bench_layer1(cfg, epochs, "sparse", args.repeats)
            l1b = bench_layer1(cfg, epochs, "bitset", args.repeats)
            npy = bench_numpy(cfg, epochs[: args.numpy_epochs], max(1, args.repeats // 2))
            if have_dv:
                dv_out, dv_ev = bench_dv(w, h, dv_stores(epochs), args.repeats)
                dv_cols = f"{dv_out:7.0f}", f"{dv_ev / 1e6:8.1f}"
            else:
                dv_cols = f"{'-':>7}", f"{'-':>8}"
            print(f"{f'{w}x{h}':>9} {rate / 1e6:6.2f} {epochs[0].size:6d} | {res['auto']:7.0f} "
                  f"{res['sparse']:7.0f} {res['bitset']:7.0f} {res['dense']:7.0f} {npy:6.0f} "
                  f"{dv_cols[0]} | {l1s / 1e6:8.1f} {l1b / 1e6:8.1f} {dv_cols[1]}", flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "bench_filter.py"))
