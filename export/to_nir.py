"""Export the ego-motion filter graph to NIR and check the round trip.

Examples::

    python export/to_nir.py --out runs/export/filter.nir --size 64x48
    python export/to_nir.py --out tuned.nir --size 346x260 --config calib.json --state tuned.pt

The file is read back, evaluated with the numpy interpreter of :mod:`spikefuse.export.nir` on
seeded random epochs and compared with the reference (hard-coded filter) or the torch module
(learned weights). Needs ``pip install nir``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    import torch

    from spikefuse.cli.outputs import check_output
    from spikefuse.export._scripts import add_filter_arguments, filter_from_args
    from spikefuse.export.nir import UNMAPPED, read_nir, run_nir, to_nir
    from spikefuse.snn.reference import algorithm1

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_filter_arguments(ap)
    ap.add_argument("--out", required=True)
    ap.add_argument("--no-depth", action="store_true")
    ap.add_argument("--check-epochs", type=int, default=3,
                    help="random epochs the written graph is checked on (≥ 1)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = ap.parse_args(argv)
    if args.check_epochs < 1:
        raise ValueError(f"--check-epochs must be ≥ 1; got {args.check_epochs}")
    check_output(Path(args.out), args.overwrite, ())

    cfg, module = filter_from_args(args)
    source = module if module.learnable else cfg
    to_nir(source, args.out, depth=not args.no_depth)
    graph = read_nir(args.out)
    rng = np.random.default_rng(0)
    agree = 0
    for _ in range(args.check_epochs):
        c = rng.integers(0, 3, (cfg.height, cfg.width)) * (rng.random((cfg.height, cfg.width))
                                                           < 0.3)
        v = rng.uniform(0, 2000, 2)
        d = None if args.no_depth else rng.uniform(0, 8, (cfg.height, cfg.width))
        got = run_nir(graph, c, v[0], v[1], d, cfg)
        if module.learnable:
            with torch.no_grad():
                r = module(torch.from_numpy(c)[None, None], torch.from_numpy(v)[None],
                           None if d is None else torch.from_numpy(d)[None, None])
            ref = [r.position[0].numpy(), bool(r.found[0]), r.row_hist[0].numpy(),
                   r.col_hist[0].numpy(), r.s_h[0, 0].numpy() > 0, r.s_v[0, 0].numpy() > 0,
                   r.s3[0, 0].numpy() > 0]
        else:
            ref = list(algorithm1(c, v[0], v[1], d, cfg))
        agree += all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(got, ref,
                                                                                   strict=True))
    print(f"wrote {args.out}: {len(graph.nodes)} nodes, {len(graph.edges)} edges; round trip on "
          f"{args.check_epochs} random epochs: {agree} identical")
    print("not mapped to NIR: " + "; ".join(UNMAPPED))
    return 0 if agree == args.check_epochs else 1


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "to_nir.py"))
