"""Export the ego-motion filter or a zoo detector to ONNX, and check it with onnxruntime.

Examples::

    python export/to_onnx.py filter --out runs/export/filter.onnx              # 640x480, float64
    python export/to_onnx.py filter --size 346x260 --config calib.json --state tuned.pt \\
        --dtype float32 --out filter32.onnx
    python export/to_onnx.py detector --name fcos_tiny --checkpoint det.pt --image-size 640x512 \\
        --out detector.onnx

Each export is followed by a check on one seeded random input: the onnxruntime session's
outputs against torch's (max abs difference printed; exit status 1 when the filter's outputs are
not identical for integer weights, or when detector boxes differ by more than the stated
tolerance). The model is written under a temporary name beside ``--out`` and moved onto it only
when the check passes, so a failed export leaves no ``.onnx`` behind.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    from spikefuse.cli.outputs import check_output, staged_outputs
    from spikefuse.export._scripts import add_filter_arguments, parse_size

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    f = sub.add_parser("filter", help="the ego-motion filter (one epoch)")
    add_filter_arguments(f)
    f.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    f.add_argument("--excitation", choices=("shift", "conv"), default="shift")
    f.add_argument("--no-depth", action="store_true", help="no depth input")
    f.add_argument("--no-maps", action="store_true", help="do not output the layer maps")
    f.add_argument("--out", required=True, help="the .onnx file")
    f.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    d = sub.add_parser("detector", help="a zoo detector (transform and postprocess included)")
    d.add_argument("--name", default="fcos_tiny")
    d.add_argument("--checkpoint", default=None,
                   help="a save_detector checkpoint (default: the shipped one for fcos_tiny; "
                        "other models need one, or --random-weights)")
    d.add_argument("--random-weights", action="store_true",
                   help="export the untrained model (seeded), e.g. to check a graph")
    d.add_argument("--image-size", type=parse_size, default=(640, 512), metavar="WxH")
    d.add_argument("--out", required=True, help="the .onnx file")
    d.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = ap.parse_args(argv)
    out = check_output(Path(args.out), args.overwrite, (".onnx",))
    with staged_outputs(out, overwrite=args.overwrite) as (tmp,):
        ok = _export(args, tmp, out)
        if not ok:
            raise ValueError(f"the onnxruntime check failed; {out} was not written")
    print(f"wrote {out}")
    return 0


def _export(args: argparse.Namespace, tmp: Path, out: Path) -> bool:
    """Exports to ``tmp`` and checks it (the report names ``out``); returns whether it passed."""
    import torch

    from spikefuse.export import onnx as sx
    from spikefuse.export._scripts import filter_from_args

    rng = np.random.default_rng(0)

    if args.what == "filter":
        cfg, module = filter_from_args(args)
        module = module.to(getattr(torch, args.dtype))
        module.excitation = args.excitation
        path = sx.to_onnx(module, tmp, depth=not args.no_depth, maps=not args.no_maps)
        counts = rng.integers(0, 3, (2, 1, cfg.height, cfg.width)) * (
            rng.random((2, 1, cfg.height, cfg.width)) < 0.2)
        vel = rng.uniform(0, 3000, (2, 2))
        depth = None if args.no_depth else rng.uniform(0, 12, (2, 1, cfg.height, cfg.width))
        with torch.no_grad():
            ref = module(torch.from_numpy(counts), torch.from_numpy(vel),
                         None if depth is None else torch.from_numpy(depth))
        got = sx.run_filter_session(sx.session(path), counts, vel, depth)
        same = all(got[i] is None or np.array_equal(got[i], ref[i].numpy())
                   for i in range(len(got)))
        kind = "learned" if module.learnable else "hard-coded"
        print(f"{out}: filter {cfg.width}x{cfg.height}, {args.dtype}, {kind} weights; "
              f"onnxruntime vs torch on a random batch of 2: "
              f"{'identical' if same else 'DIFFERENT'}")
        integer = all(bool((v == v.round()).all()) for v in module.effective_parameters().values())
        return same or not integer

    from spikefuse.detect import build_detector, load_detector
    from spikefuse.detect.infer import default_checkpoint

    w, h = args.image_size
    if args.random_weights and args.checkpoint:
        raise ValueError("--checkpoint and --random-weights exclude each other")
    checkpoint = args.checkpoint
    if checkpoint is None and not args.random_weights:
        if args.name != "fcos_tiny":
            raise ValueError(f"{args.name} has no shipped checkpoint: give --checkpoint, or "
                             "--random-weights for the untrained model")
        checkpoint = default_checkpoint()
    torch.manual_seed(0)
    model = (load_detector(args.name, checkpoint) if checkpoint else
             build_detector(args.name)).eval()
    what = f"weights {Path(checkpoint).name}" if checkpoint else "random weights (seed 0)"
    path = sx.detector_to_onnx(model, tmp, (w, h))
    image = torch.from_numpy(rng.random((3, h, w), dtype=np.float32))
    with torch.no_grad():
        ref = model([image])[0]
    got = sx.run_detector_session(sx.session(path), image.numpy())
    n_ref, n_got = len(ref["boxes"]), len(got["boxes"])
    err = float(np.abs(got["boxes"] - ref["boxes"].numpy()).max()) if n_ref == n_got and n_ref \
        else (0.0 if n_ref == n_got else float("inf"))
    ok = err <= sx.DETECTOR_BOX_TOL_PX
    print(f"{out}: {type(model).__name__}, {what}, image {w}x{h}; onnxruntime vs "
          f"torch: {n_got} vs {n_ref} boxes, max |Δbox| {err:.3g} px "
          f"({'PASS' if ok else 'FAIL'}: tolerance {sx.DETECTOR_BOX_TOL_PX:g} px)")
    return ok


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "to_onnx.py"))
