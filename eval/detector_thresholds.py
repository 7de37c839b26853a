"""Detector metrics against the score threshold on the held-out real drone videos.

Runs a detector checkpoint once over the validation frames of the drone-videos layout (held out
by video, as in training: ``val_fraction`` 0.2, ``split_seed`` 0, every ``--stride``-th labelled
frame, whole frames), or over every video of a layout with ``--all``, and prints, per score
threshold:

- ``centre acc (top box)``: frames with a drone whose top-scoring drone box, whatever its score,
  has its centre within 50 px of the true one (what ``DetectorModule`` logs as
  ``val/centre_acc``);
- ``centre acc (called)``: the same, counting only frames where the top score reaches the
  threshold (what the fusion and ``spikefuse detect`` use: below it the CNN reports no drone);
- per distance bin (close / medium / distant) of the latter;
- ``false drone``: frames of bird / airplane / helicopter videos called "drone".

With the shipped detector its shipped verifier is used (``--verifier none``: the detector
alone). Choosing a threshold on these same frames and quoting them is optimistic: the layout has no
separate test split. Example::

    python eval/detector_thresholds.py runs/detector/version_2/checkpoints/last.ckpt
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def called_metrics(records: list[tuple], threshold: float, bins: tuple[str, ...]
                   ) -> dict[str, float]:
    """The metrics of ``(score, hit, has_drone, negative, distance_bin)`` records at a
    threshold (pure; ``score`` is ``-inf`` without a drone box)."""
    drone = [r for r in records if r[2]]
    neg = [r for r in records if r[3]]
    out = {"centre_top": sum(r[1] for r in drone) / len(drone) if drone else float("nan"),
           "centre_called": (sum(r[1] and r[0] >= threshold for r in drone) / len(drone)
                             if drone else float("nan")),
           "false_drone": (sum(r[0] >= threshold for r in neg) / len(neg)
                           if neg else float("nan")),
           "drone_frames": float(len(drone)), "negative_frames": float(len(neg))}
    for b in bins:
        sel = [r for r in drone if r[4] == b]
        out[f"called_{b}"] = (sum(r[1] and r[0] >= threshold for r in sel) / len(sel)
                              if sel else float("nan"))
    return out


def score_frames(model, verifier, root: str | None, stride: int, radius: float = 50.0,
                 top_k: int = 5, offset: int = 0, detector_weight: float | None = None,
                 all_videos: bool = False) -> list[tuple]:
    """Runs ``model`` (eval mode), verified by ``verifier`` when given, on every ``stride``-th
    held-out frame, from frame ``offset``, of the drone-videos layout at ``root`` (``None``: the
    shared one) — of every video there with ``all_videos``.

    Returns:
        ``(score, hit, has_drone, negative, distance_bin)`` per frame, for
        :func:`called_metrics`: the frame's (verified) top drone score (``-inf`` without a
        box), whether that box's centre is within ``radius`` px of the true drone's, whether
        the frame has a drone, whether it comes from a bird/airplane/helicopter video, and the
        drone's distance bin name (``None`` without one).
    """
    import torch

    from spikefuse.detect.data import DISTANCE_BINS, DroneVideoDataModule, target_drone_boxes
    from spikefuse.detect.verify import DETECTOR_SCORE_WEIGHT, verify_output
    from spikefuse.lit.detector import top_drone_hit

    weight = DETECTOR_SCORE_WEIGHT if detector_weight is None else detector_weight

    if all_videos:
        from torch.utils.data import DataLoader

        from spikefuse.detect.data import DroneFrameDataset, collate_detection, list_videos

        entries = list_videos(root)
        if not entries:
            raise ValueError(f"{root}: no video in the drone-videos layout (index.csv, "
                             "videos/, labels/)")
        dataset = DroneFrameDataset(entries, frame_stride=stride, frame_offset=offset,
                                    augment=False)
        loader = DataLoader(dataset, batch_size=4, collate_fn=collate_detection)
    else:
        dm = DroneVideoDataModule(root=root, batch_size=4, num_workers=0,
                                  eval_frame_stride=stride, eval_frame_offset=offset,
                                  augment=False)
        dm.setup("validate")
        loader = dm.val_dataloader()
    records = []
    with torch.no_grad():
        for images, targets in loader:
            for image, pred, t in zip(images, model(images), targets, strict=True):
                if verifier is not None:
                    pred = verify_output(pred, image, verifier, top_k,
                                         detector_weight=weight)
                score, hit = top_drone_hit(pred, t, radius)
                d = int(t.get("distance_bin", torch.tensor(-1)))
                records.append((score, hit, target_drone_boxes(t).shape[0] > 0,
                                bool(t.get("negative", torch.tensor(False))),
                                DISTANCE_BINS[d] if 0 <= d < len(DISTANCE_BINS) else None))
    return records


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", help="a DetectorModule .ckpt or an exported .pt")
    p.add_argument("--root", default=None, help="drone-videos root (the shared one)")
    p.add_argument("--all", action="store_true", dest="all_videos",
                   help="score every video of the root, not only the held-out 20 %% (e.g. a "
                        "folder of your own videos the detector never trained on)")
    p.add_argument("--stride", type=int, default=30, help="every N-th labelled frame (30)")
    p.add_argument("--offset", type=int, default=0,
                   help="first frame (0); e.g. 15 for the frames between the reported ones, "
                        "to choose a setting on frames the figures do not use")
    p.add_argument("--radius", type=float, default=50.0, help="centre radius, px (50)")
    p.add_argument("--thresholds", type=float, nargs="+", default=list(THRESHOLDS))
    p.add_argument("--verifier", default="auto",
                   help="the detector's second stage (spikefuse.detect.verify): auto (the "
                        "shipped verifier with the shipped detector), none, or a verifier "
                        "file; each frame is scored by the best verified box of the top-k")
    p.add_argument("--top-k", type=int, default=5, help="verifier candidates per frame (5)")
    p.add_argument("--detector-weight", type=float, default=None, metavar="W",
                   help="w of the combined score score^w · probability^(1-w) (default "
                        "spikefuse.detect.verify.DETECTOR_SCORE_WEIGHT, 0.3; 0.5 is the "
                        "geometric mean)")
    args = p.parse_args(argv)
    if not (math.isfinite(args.radius) and args.radius > 0):
        p.error(f"--radius must be a finite number > 0; got {args.radius}")
    if not all(math.isfinite(t) and 0 <= t <= 1 for t in args.thresholds):
        p.error(f"--thresholds must be numbers in [0, 1]; got {args.thresholds}")

    import torch

    from spikefuse.detect.data import DISTANCE_BINS
    from spikefuse.detect.zoo import load_detector

    torch.set_num_threads(2)
    ckpt = Path(args.checkpoint)
    if ckpt.suffix == ".ckpt":
        from spikefuse.lit.detector import DetectorModule

        model = DetectorModule.load_from_checkpoint(ckpt, map_location="cpu",
                                                    weights_only=False).model
    else:
        model = load_detector(None, ckpt)
    model.eval()
    from spikefuse.detect.infer import resolve_verifier
    from spikefuse.detect.verify import load_verifier

    vpath = resolve_verifier(args.verifier, ckpt)
    verifier = None if vpath is None else load_verifier(vpath)
    from spikefuse.detect.verify import DETECTOR_SCORE_WEIGHT

    weight = DETECTOR_SCORE_WEIGHT if args.detector_weight is None else args.detector_weight
    if not 0 <= weight <= 1:
        p.error(f"--detector-weight must be in [0, 1]; got {weight}")
    records = score_frames(model, verifier, args.root, args.stride, args.radius, args.top_k,
                           args.offset, weight, all_videos=args.all_videos)
    first = called_metrics(records, 0.5, DISTANCE_BINS)
    if verifier is not None:
        print(f"verified by {vpath} (top {args.top_k} boxes; score "
              f"detector^{weight:g} · verifier^{1 - weight:g})")
    print(f"{ckpt}: {int(first['drone_frames'])} frames with a drone, "
          f"{int(first['negative_frames'])} bird/airplane/helicopter frames "
          f"({'every video' if args.all_videos else 'held-out videos'} of "
          f"{args.root or 'the shared layout'}, every frame {args.stride} apart from frame "
          f"{args.offset}); centre "
          f"acc (top box, any score) {first['centre_top']:.3f}")
    head = ["threshold", "centre acc (called)", *(f"{b}" for b in DISTANCE_BINS), "false drone"]
    print(" | ".join(head))
    for th in args.thresholds:
        m = called_metrics(records, th, DISTANCE_BINS)
        print(" | ".join([f"{th:.2f}", f"{m['centre_called']:.3f}",
                          *(f"{m[f'called_{b}']:.3f}" for b in DISTANCE_BINS),
                          f"{m['false_drone']:.3f}"]))
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "detector_thresholds.py"))
