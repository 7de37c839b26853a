"""onnxruntime latency of the exported ego-motion filter per epoch, beside torch's.

For each variant (float64 / float32, ``shift`` / ``conv`` span convolutions) the hard-coded
filter is exported with :func:`spikefuse.export.to_onnx` (maps on, depth input) and timed on the
same epoch — the paper's 1.28 M events/s over 3.78 ms (≈ 4,846 seeded uniform-random events) and
a random depth map — in torch (``no_grad``) and in an onnxruntime CPU session, one sample
(``B = 1``). Each figure is the median wall-clock time of ``--repeats`` calls after
``--warmup`` calls; both runtimes get the same thread count. The outputs of the two are compared
(``identical`` = every output bit-equal). The machine's load average is printed: other
processes share the CPU.

Usage::

    python eval/bench_onnx.py                      # 640x480, 1 thread, 20 repeats
    python eval/bench_onnx.py --threads 2 --repeats 50 --size 346x260
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from spikefuse.export.onnx import run_filter_session, session, to_onnx
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.module import EgoMotionFilter

VARIANTS = (("float64", "shift"), ("float32", "shift"), ("float32", "conv"))


def median_ms(fn, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="640x480", help="sensor WxH")
    ap.add_argument("--span", type=int, default=10)
    ap.add_argument("--hist-bin", type=int, default=10)
    ap.add_argument("--events", type=int, default=4846, help="events in the epoch")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be ≥ 1; got {args.repeats}")

    w, h = (int(v) for v in args.size.lower().split("x"))
    cfg = FilterConfig(height=h, width=w, span=args.span, hist_bin=args.hist_bin)
    rng = np.random.default_rng(args.seed)
    counts = np.zeros((1, 1, h, w), np.int32)
    np.add.at(counts, (0, 0, rng.integers(0, h, args.events), rng.integers(0, w, args.events)),
              1)
    velocity = np.array([[800.0, 300.0]])
    depth = rng.uniform(0.5, 20.0, (1, 1, h, w))
    torch.set_num_threads(args.threads)
    c_t, v_t, d_t = (torch.from_numpy(a) for a in (counts, velocity, depth))

    print(f"filter {w}x{h}, span {cfg.span}, hist_bin {cfg.hist_bin}, {args.events} events, "
          f"B = 1, {args.threads} thread(s), median of {args.repeats}; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    hdr = f"{'dtype':<9}{'excitation':<12}{'torch ms':>10}{'onnxruntime ms':>16}{'outputs':>12}"
    print(hdr)
    print("-" * len(hdr))
    with tempfile.TemporaryDirectory() as tmp:
        for dtype_name, excitation in VARIANTS:
            dtype = getattr(torch, dtype_name)
            if dtype == torch.float64 and excitation == "conv":
                continue
            module = EgoMotionFilter(cfg, dtype=dtype, excitation=excitation).eval()
            path = to_onnx(module, Path(tmp) / f"filter_{dtype_name}_{excitation}.onnx")
            sess = session(path, threads=args.threads)

            def run_torch(module=module):
                with torch.no_grad():
                    return module(c_t, v_t, d_t)

            def run_ort(sess=sess):
                return run_filter_session(sess, counts, velocity, depth)

            t_ms = median_ms(run_torch, args.repeats, args.warmup)
            o_ms = median_ms(run_ort, args.repeats, args.warmup)
            a, b = run_torch(), run_ort()
            same = all(np.array_equal(getattr(a, n).numpy(), getattr(b, n)) for n in a._fields)
            print(f"{dtype_name:<9}{excitation:<12}{t_ms:>10.2f}{o_ms:>16.2f}"
                  f"{'identical' if same else 'DIFFER':>12}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "bench_onnx.py"))
