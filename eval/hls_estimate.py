"""Cycle ESTIMATE of the HLS kernel (hls/src/spikefuse_filter.cpp) beside the paper's figures.

These are estimates, not synthesis results: the initiation intervals are those the kernel's
``#pragma HLS PIPELINE`` lines request, the trip counts follow from the sensor and the kernel
geometry, and the pipeline depths, fusion latency and call overhead are assumptions (printed).
Run ``vitis_hls -f hls/run_hls.tcl`` and read the csynth report for real numbers.

Usage::

    python eval/hls_estimate.py                       # 640x480, 8 lanes (and 1/4/16 to compare)
    python eval/hls_estimate.py --size 1280x720 --lanes 8 16 --events 20000
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from spikefuse.cli.outputs import check_output
from spikefuse.export.estimate import (
    KERNEL_SOURCE,
    PAPER_CLOCK_NS,
    PAPER_CYCLES_PER_EVENT,
    PAPER_EPOCH_CYCLES,
    PAPER_EPOCH_MS,
    Assumptions,
    estimate_cycles,
    memory_estimate,
    pipeline_iis,
)
from spikefuse.export.fixed_point import choose_frac_bits, quantize_filter
from spikefuse.export.hls import geometry
from spikefuse.snn.config import FilterConfig


def parse_size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="640x480", help="sensor WxH (default 640x480)")
    ap.add_argument("--span", type=int, default=10, help="span s (default 10)")
    ap.add_argument("--lanes", type=int, nargs="+", default=[8, 1, 4, 16],
                    help="pixels per scan cycle; the first is the shipped default (8)")
    ap.add_argument("--frac-bits", type=int, default=None,
                    help="fixed-point F (default: exact for the hard-coded filter, 0)")
    ap.add_argument("--events", type=int, default=None,
                    help="events per epoch for the total (default: the paper's 1.28 M ev/s x "
                         "3.78 ms)")
    ap.add_argument("--json", default=None, help="also write the figures as JSON here")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --json")
    args = ap.parse_args(argv)
    if args.json:
        check_output(Path(args.json), args.overwrite, (".json",))
    if args.events is not None and args.events < 0:
        raise ValueError(f"--events must be ≥ 0; got {args.events}")

    w, h = parse_size(args.size)
    cfg = FilterConfig(height=h, width=w, span=args.span, hist_bin=10)
    f = choose_frac_bits(cfg) if args.frac_bits is None else args.frac_bits
    qf, _ = quantize_filter(cfg, f)
    iis = pipeline_iis()
    a = Assumptions()
    n_events = args.events if args.events is not None else round(
        1e6 / (PAPER_CYCLES_PER_EVENT * PAPER_CLOCK_NS) * PAPER_EPOCH_MS)

    print("ESTIMATE — not synthesized. From the loop bounds and the IIs requested in")
    print(f"  {KERNEL_SOURCE}: " + ", ".join(f"{k} II={v}" for k, v in sorted(iis.items())))
    print(f"  assumed: event-loop depth {a.depth_events}, scan depth {a.depth_scan}, column "
          f"depth {a.depth_cols}, fusion {a.fusion_cycles}, call overhead "
          f"{a.overhead_cycles} cycles")
    print(f"  filter: {w}x{h}, span {cfg.span}, F = {qf.frac_bits}, clock {PAPER_CLOCK_NS} ns; "
          f"'epoch' = layers 2-4 + fusion (what the paper's {PAPER_EPOCH_MS} ms covers)")
    print()
    hdr = (f"{'design':<18}{'cyc/event':>10}{'Mev/s':>9}{'scan':>9}{'cols':>7}"
           f"{'epoch cyc':>11}{'epoch ms':>10}{'outputs/s':>11}{'vs paper':>10}")
    print(hdr)
    print("-" * len(hdr))
    paper_mev = 1e3 / (PAPER_CYCLES_PER_EVENT * PAPER_CLOCK_NS)
    print(f"{'paper (synth.)':<18}{PAPER_CYCLES_PER_EVENT:>10}{paper_mev:>9.2f}{'-':>9}{'-':>7}"
          f"{PAPER_EPOCH_CYCLES:>11,}{PAPER_EPOCH_MS:>10.3f}{1e3 / PAPER_EPOCH_MS:>11.1f}"
          f"{1.0:>9.2f}x")
    rows = []
    for lanes in args.lanes:
        g = geometry(qf, lanes)
        e = estimate_cycles(g, iis, a)
        ms = e.epoch_cycles * PAPER_CLOCK_NS * 1e-6
        mev = 1e3 / (e.cycles_per_event * PAPER_CLOCK_NS)
        ratio = PAPER_EPOCH_CYCLES / e.epoch_cycles
        name = f"{lanes} lane{'s' if lanes > 1 else ''}" + (" (default)" if lanes == 8 else "")
        print(f"{name:<18}{e.cycles_per_event:>10}{mev:>9.2f}{e.scan_cycles:>9,}"
              f"{e.cols_cycles:>7,}{e.epoch_cycles:>11,}{ms:>10.3f}{1e3 / ms:>11.1f}"
              f"{ratio:>9.2f}x")
        mem = memory_estimate(g)
        rows.append({"lanes": lanes, "cycles_per_event": e.cycles_per_event,
                     "events_per_s": mev * 1e6, "scan_cycles": e.scan_cycles,
                     "cols_cycles": e.cols_cycles, "epoch_cycles": e.epoch_cycles,
                     "epoch_ms": ms, "ratio_vs_paper": ratio,
                     "total_cycles": e.total_cycles(n_events),
                     "memory": mem, "geometry": g.__dict__})
    print()
    l1 = estimate_cycles(geometry(qf, args.lanes[0]), iis, a).layer1_cycles(n_events)
    whence = ("the paper's 1.28 M ev/s over 3.78 ms" if args.events is None
              else "given by --events")
    print(f"Layer 1 for {n_events:,} events ({whence}): paper "
          f"{n_events * PAPER_CYCLES_PER_EVENT:,} cycles, this kernel {l1:,} cycles "
          f"({l1 * PAPER_CLOCK_NS * 1e-3:.1f} us).")
    print("  Whole epoch, layer 1 then layers 2-4 + fusion (no overlap assumed): " + "; ".join(
        f"{r['lanes']} lane(s) {r['total_cycles']:,} cycles "
        f"({r['total_cycles'] * PAPER_CLOCK_NS * 1e-6:.3f} ms)" for r in rows))
    print()
    print("On-chip state (exact bits; BRAM18 blocks approximate, best aspect ratio per bank):")
    for r in rows:
        mem = r["memory"]
        parts = [f"{k.split(' ')[0]} {v['banks']}x{v['depth']}x{v['width']}b"
                 for k, v in mem.items() if k != "total"]
        print(f"  {r['lanes']:>2} lane(s): {mem['total']['bits'] / 1e6:.2f} Mbit, "
              f"~{mem['total']['bram18']} BRAM18 ({', '.join(parts)}); paper: 375 BRAM36 "
              "(= 750 BRAM18)")
    print()
    print("These figures are ESTIMATES until the kernel is synthesized (hls/run_hls.tcl).")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"estimate": True, "size": [w, h], "span": cfg.span,
                       "frac_bits": qf.frac_bits, "iis": iis, "assumptions": a.__dict__,
                       "events_per_epoch": n_events,
                       "paper": {"cycles_per_event": PAPER_CYCLES_PER_EVENT,
                                 "epoch_cycles": PAPER_EPOCH_CYCLES, "epoch_ms": PAPER_EPOCH_MS},
                       "designs": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "hls_estimate.py"))
