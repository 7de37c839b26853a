"""Learned → fixed-point quantization error of the ego-motion filter, per fractional-bit count.

For a learned filter (``--state``, or by default a seeded stand-in: kernels ``1 ± 0.2``, tables
raised by up to 0.5 event, ``θ = 0.3137``) and each ``F`` it prints the maximum absolute error of
the kernels, tables and threshold (events), the propagated bound on a layer-2 membrane
(:func:`spikefuse.export.fixed_point.membrane_error_bound`), and — on seeded random epochs — how
many layer-2 / layer-3 spikes of the quantized filter differ from the learned float64 filter's,
and whether every position agrees.

Usage::

    python eval/quantization_error.py                          # 64x48 stand-in, F = 2 … 16
    python eval/quantization_error.py --size 346x260 --state tuned.pt --frac-bits 6 8 10
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from spikefuse.export._scripts import load_state, parse_size
from spikefuse.export.fixed_point import membrane_error_bound, quantize_filter
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.module import EgoMotionFilter


def stand_in(cfg: FilterConfig, seed: int) -> EgoMotionFilter:
    """A learnable filter with seeded non-integer weights, as after fine-tuning."""
    m = EgoMotionFilter(cfg, learnable=True)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in (m.span_h_raw, m.span_v_raw):
            p.add_(0.4 * torch.rand(p.shape, generator=g, dtype=torch.float64) - 0.2)
        for p in (m.velocity_table_raw, m.depth_table_raw):
            p.add_(0.5 * torch.rand(p.shape, generator=g, dtype=torch.float64))
        m.threshold_raw.fill_(0.3137)
    return m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=parse_size, default=(64, 48), metavar="WxH")
    ap.add_argument("--state", default=None, help="learned EgoMotionFilter state (torch file)")
    ap.add_argument("--frac-bits", type=int, nargs="+", default=[2, 4, 6, 8, 12, 16])
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    if args.epochs < 1:
        ap.error("--epochs must be ≥ 1")
    w, h = args.size
    cfg = FilterConfig(height=h, width=w, hist_bin=10)
    if args.state:
        state, fields = load_state(args.state)
        if fields is not None:
            cfg = FilterConfig.from_dict({**fields, "width": w, "height": h})
        module = EgoMotionFilter(cfg, learnable=True)
        module.load_state_dict(state)
    else:
        module = stand_in(cfg, args.seed)
    rng = np.random.default_rng(args.seed + 1)
    shape = (args.epochs, 1, h, w)
    counts = torch.from_numpy(rng.integers(0, 4, shape) * (rng.random(shape) < 0.45))
    vel = torch.from_numpy(rng.uniform(0, 4e6 / cfg.epoch_us, (args.epochs, 2)))
    depth = torch.from_numpy(rng.uniform(0, 4, shape))
    with torch.no_grad():
        ref = module(counts, vel, depth)
    n = ref.s_h.numel()
    print(f"filter {w}x{h}, {'--state ' + args.state if args.state else 'seeded stand-in'}; "
          f"{args.epochs} random epochs, {n:,} layer-2 neurons per orientation")
    hdr = (f"{'F':>3}{'max |err|':>11}{'kernels':>10}{'V':>10}{'D':>10}{'theta':>10}"
           f"{'U bound':>10}{'S_h flips':>11}{'S3 flips':>10}{'positions':>11}")
    print(hdr)
    print("-" * len(hdr))
    for f in args.frac_bits:
        qf, err = quantize_filter(module, f)
        with torch.no_grad():
            out = qf.module()(counts, vel, depth)
        e = qf.errors
        print(f"{f:>3}{err:>11.2e}{e['span']:>10.2e}{e['velocity_table']:>10.2e}"
              f"{e['depth_table']:>10.2e}{e['threshold']:>10.2e}{membrane_error_bound(qf):>10.2e}"
              f"{int((out.s_h != ref.s_h).sum()):>11}{int((out.s3 != ref.s3).sum()):>10}"
              f"{'equal' if torch.equal(out.position, ref.position) else 'differ':>11}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "quantization_error.py"))
