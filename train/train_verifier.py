"""Mine crops with a detector and train its second stage, the box verifier.

    python train/train_verifier.py --out runs/verifier2                # shipped detector
    python train/train_verifier.py --out runs/verifier3 --background-copies 2

The shipped verifier is these two combined (``train/ensemble_verifiers.py``, see
``spikefuse.detect.infer.VERIFIER_COMMAND``); ``--save PATH`` writes the verifier there
instead of ``OUT/verifier.pt``.

1. **Mine** (:func:`spikefuse.detect.verify.mine_crops`): the detector runs on every
   ``--frame-stride``-th labelled frame of the *training* videos of each ``--root`` (split by
   video exactly as the detector's data module splits them: ``val_fraction`` 0.2,
   ``split_seed`` 0), keeping its ``--top-k`` drone boxes; with the true drone boxes (jittered)
   and the labelled airplanes, birds and helicopters (whole and in parts) they make the
   training crops; ``--background-copies`` windows per training frame on its most structured
   background (:func:`spikefuse.detect.verify.mine_background_crops`) are more negatives
   (cached apart, ``crops_train_background.pt``, so changing them re-mines only them). The held-out
   videos of the first root give validation crops the same way. Crops are cached in ``--out``
   (``crops_<split>.pt``, keyed by the mining and crop settings, not the classifier's width, so
   a wider verifier trains on the same crops).
2. **Train** :class:`spikefuse.lit.VerifierModule` with a Lightning Trainer (progress bar, CSV
   logs and checkpoints in ``--out``) for ``--epochs`` epochs.
3. **Save** the verifier (:func:`spikefuse.detect.verify.save_verifier`) to ``--save``.

Score the detector with it on the held-out videos with
``python eval/detector_thresholds.py DETECTOR --verifier VERIFIER``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout


CROP_FIELDS = ("crops", "labels", "source")


def concat_crops(parts: list[dict]) -> dict:
    """Crop sets (``crops``, ``labels``, ``source``) one after the other."""
    import torch

    return {k: torch.cat([d[k] for d in parts]) for k in CROP_FIELDS}


def cached_crops(path: Path, key: dict, mine) -> dict:
    """The crops cached at ``path`` when they were mined with ``key``; else ``mine()``'s,
    saved there with the key."""
    import torch

    key_text = json.dumps(key, sort_keys=True)
    if path.is_file():
        data = torch.load(path, weights_only=True)
        if data.get("key") == key_text:
            return data
    data = mine()
    data["key"] = key_text
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(data, path)
    return data


def split_frames(args, root: str, split: str):
    """The ``(image, target)`` items of one split of one root (every ``--frame-stride``-th
    labelled frame, distractors labelled), and their number."""
    from spikefuse.detect.data import DroneVideoDataModule

    dm = DroneVideoDataModule(root=root, batch_size=1, num_workers=0,
                              frame_stride=args.frame_stride,
                              eval_frame_stride=args.frame_stride, augment=False,
                              distractor_labels=True)
    dm.setup("fit")
    ds = dm.datasets["train" if split == "train" else "val"]
    return (ds[i] for i in range(len(ds))), len(ds)


def crop_key(verifier_cfg: dict) -> dict:
    from spikefuse.detect.verify import CROP_SETTINGS

    return {k: verifier_cfg[k] for k in CROP_SETTINGS}


def mine_per_root(args, roots: list[str], split: str, label: str, mine_frames) -> dict:
    """``mine_frames(frames)`` on one split of each root, printed as it goes, joined."""
    parts = []
    t0 = time.perf_counter()
    for root in roots:
        frames, n = split_frames(args, root, split)
        parts.append(mine_frames(frames))
        print(f"{label}: {root}: {n} frames → {parts[-1]['labels'].numel()} crops "
              f"({int(parts[-1]['labels'].sum())} positive), "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
    return concat_crops(parts)


def mine_split(args, split: str, roots: list[str], verifier_cfg: dict, model) -> dict:
    """The crops of one split (cached in ``args.out``)."""
    from spikefuse.detect.verify import BoxVerifier, mine_crops

    key = {"split": split, "roots": roots, "detector": str(args.detector),
           "stride": args.frame_stride, "top_k": args.top_k, "min_score": args.min_score,
           "crop": crop_key(verifier_cfg), "jitter_copies": args.jitter_copies,
           "part_copies": args.part_copies}

    def mine() -> dict:
        return mine_per_root(args, roots, split, split, lambda frames: mine_crops(
            model, frames, BoxVerifier(**verifier_cfg), args.top_k, args.min_score,
            args.jitter_copies, seed=args.seed, part_copies=args.part_copies))

    return cached_crops(Path(args.out) / f"crops_{split}.pt", key, mine)


def mine_background_split(args, roots: list[str], verifier_cfg: dict) -> dict:
    """The background negatives of the training videos (cached in ``args.out``)."""
    from spikefuse.detect.verify import BoxVerifier, mine_background_crops

    key = {"roots": roots, "stride": args.frame_stride, "copies": args.background_copies,
           "seed": args.seed, "crop": crop_key(verifier_cfg)}

    def mine() -> dict:
        return mine_per_root(args, roots, "train", "background", lambda frames:
                             mine_background_crops(frames, BoxVerifier(**verifier_cfg),
                                                   args.background_copies, seed=args.seed))

    return cached_crops(Path(args.out) / "crops_train_background.pt", key, mine)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--detector", default=None, help="detector checkpoint (the shipped one)")
    p.add_argument("--root", nargs="+", default=None,
                   help="drone-videos roots (default: the shared real videos, then "
                        "data/sim-chase when it exists); validation uses the first")
    p.add_argument("--out", default="runs/verifier", help="cache, logs and checkpoints")
    p.add_argument("--save", default=None, help="the verifier file (default OUT/verifier.pt)")
    p.add_argument("--frame-stride", type=int, default=10, help="every N-th frame (10)")
    p.add_argument("--top-k", type=int, default=5, help="detector boxes per frame (5)")
    p.add_argument("--min-score", type=float, default=0.05, help="their lowest score (0.05)")
    p.add_argument("--jitter-copies", type=int, default=2, help="jittered true boxes (2)")
    p.add_argument("--part-copies", type=int, default=2,
                   help="parts of each airplane/bird/helicopter box, as negatives (2)")
    p.add_argument("--background-copies", type=int, default=0,
                   help="structured-background negatives per training frame (0)")
    p.add_argument("--crop-size", type=int, default=64)
    p.add_argument("--context", type=float, default=2.0)
    p.add_argument("--min-side", type=float, default=32.0)
    p.add_argument("--width", type=int, default=16)
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--lr", type=float, default=0.002)
    p.add_argument("--pos-weight", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    if args.background_copies < 0:
        p.error(f"--background-copies must be ≥ 0; got {args.background_copies}")

    import lightning as L
    import torch
    from torch.utils.data import DataLoader

    from spikefuse.detect.infer import default_checkpoint
    from spikefuse.detect.verify import save_verifier
    from spikefuse.detect.zoo import load_detector
    from spikefuse.lit.verifier import CropDataset, VerifierModule

    torch.set_num_threads(args.threads)
    if args.root is None:
        from spikefuse.detect.data import default_drone_videos_root

        args.root = [str(default_drone_videos_root())]
        if Path("data/sim-chase/index.csv").is_file():
            args.root.append("data/sim-chase")
    args.detector = args.detector or str(default_checkpoint())
    model = load_detector(None, args.detector).eval()
    vcfg = {"crop_size": args.crop_size, "context": args.context,
            "min_side_px": args.min_side, "width": args.width}
    train = mine_split(args, "train", args.root, vcfg, model)
    val = mine_split(args, "val", args.root[:1], vcfg, model)
    if args.background_copies > 0:
        bg = mine_background_split(args, args.root, vcfg)
        train = concat_crops([train, bg])
    for name, d in (("train", train), ("val", val)):
        print(f"{name}: {d['labels'].numel()} crops, {int(d['labels'].sum())} positive")

    L.seed_everything(args.seed, verbose=False)
    module = VerifierModule(**vcfg, lr=args.lr, pos_weight=args.pos_weight)
    train_dl = DataLoader(CropDataset(train["crops"], train["labels"], augment=True,
                                      seed=args.seed), batch_size=args.batch_size, shuffle=True)
    val_dl = DataLoader(CropDataset(val["crops"], val["labels"]), batch_size=256)
    trainer = L.Trainer(accelerator="cpu", devices=1, max_epochs=args.epochs,
                        default_root_dir=args.out, log_every_n_steps=10,
                        logger=L.pytorch.loggers.CSVLogger(args.out, name="logs"))
    trainer.fit(module, train_dl, val_dl)
    save = Path(args.save or Path(args.out) / "verifier.pt")
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    save_verifier(module.model, save, detector=Path(args.detector).name, top_k=args.top_k,
                  min_score=args.min_score, epochs=args.epochs, frame_stride=args.frame_stride,
                  background_copies=args.background_copies,
                  train_crops=int(train["labels"].numel()),
                  val_accuracy=metrics.get("val/accuracy", float("nan")))
    print(f"verifier saved to {save} ({save.stat().st_size / 1e3:.0f} kB); "
          + ", ".join(f"{k} {v:.3f}" for k, v in sorted(metrics.items())))
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "train_verifier.py"))
