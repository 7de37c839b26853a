"""Export a detector checkpoint (a Lightning ``.ckpt`` of DetectorModule) to the compact
:func:`spikefuse.detect.save_detector` file that ``spikefuse detect/track/demo`` load.

    python train/export_detector.py runs/detector-default/.../checkpoints/best.ckpt \\
        spikefuse/detect/checkpoints/fcos_tiny_default.pt

The weights are read with ``weights_only=True``; the output holds the zoo name, the class
count, the build settings and the weights only (no optimizer state).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spikefuse.detect.zoo import (  # noqa: E402
    _extract_state_dict,
    load_detector,
    save_detector,
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    p.add_argument("checkpoint", help="a Lightning .ckpt (or any load_detector input)")
    p.add_argument("out", help="the .pt file to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    args = p.parse_args(argv)
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise ValueError(f"{out} exists; pass --overwrite to replace it")
    import torch

    obj = torch.load(args.checkpoint, map_location="cpu", weights_only=True)
    _, meta = _extract_state_dict(obj, Path(args.checkpoint))
    model = load_detector(None, args.checkpoint)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_detector(model, out, meta["name"], meta.get("num_classes") or 2, **meta["kwargs"])
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB): {meta['name']}, "
          f"{meta['kwargs']}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "export_detector.py"))
