"""Write the HLS kernel's weight header and golden vectors for a filter (hard-coded or learned).

Examples::

    python export/to_hls.py --out /tmp/gen640                        # 640x480 hard-coded
    python export/to_hls.py --out /tmp/gen --size 64x48 --vectors random synthetic sim
    python export/to_hls.py --out /tmp/tuned --size 346x260 --state tuned.pt --frac-bits 8
    make -C hls csim GEN=/tmp/gen                                      # then C-simulate

Prints the quantization error (learned → fixed point) and what the vectors hold.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    from spikefuse.cli.outputs import check_output_folder
    from spikefuse.export._scripts import add_filter_arguments, filter_from_args
    from spikefuse.export.hls import DEFAULT_LANES, LANE_CHOICES, VECTOR_SOURCES, to_hls

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_filter_arguments(ap)
    ap.add_argument("--out", required=True, help="generation folder (sf_params.h, golden_*.txt)")
    ap.add_argument("--frac-bits", type=int, default=None,
                    help="fixed-point fractional bits (default: exact for integer weights, "
                         "else 8)")
    ap.add_argument("--lanes", type=int, choices=LANE_CHOICES, default=DEFAULT_LANES,
                    help=f"pixels per scan cycle (default {DEFAULT_LANES})")
    ap.add_argument("--vectors", nargs="*", choices=VECTOR_SOURCES,
                    default=["random", "synthetic"], help="epoch sources of golden vectors")
    ap.add_argument("--epochs", type=int, default=8, help="epochs per source (8)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-fusion", action="store_true", help="no fusion vectors")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace a generation already in --out")
    args = ap.parse_args(argv)
    out = check_output_folder(Path(args.out), "a generation is a folder")
    generated = sorted(p.name for p in out.glob("*") if p.name in ("sf_params.h", "manifest.json")
                       or (p.name.startswith("golden_") and p.suffix == ".txt"))
    if generated and not args.overwrite:
        raise ValueError(f"{out} already holds a generation ({', '.join(generated)}); pass "
                         "--overwrite to replace it")

    _, module = filter_from_args(args)
    source = module if module.learnable else module.cfg
    ex = to_hls(source, args.out, frac_bits=args.frac_bits, lanes=args.lanes,
                vectors=tuple(args.vectors), n_epochs=args.epochs, seed=args.seed,
                fusion=not args.no_fusion)
    q = ex.quantized
    print(f"wrote {ex.header} ({q.cfg.width}x{q.cfg.height}, span {q.cfg.span}, F = "
          f"{q.frac_bits}, {ex.geometry.lanes} lanes, {ex.geometry.pot_bits}-bit potentials)")
    print("quantization error (events): " + ", ".join(
        f"{k} {v:.3g}" for k, v in q.errors.items()) + f"; max {ex.max_abs_error:.3g}")
    for path in ex.vectors:
        print(f"wrote {path}: {ex.summaries[path.name]}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "to_hls.py"))
