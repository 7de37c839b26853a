"""Tests of spikefuse.detect; :func:`make_tiny_layout` writes a small drone-videos folder."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

TINY_SIZE = (128, 96)  # (W, H)
TINY_FRAMES = 12  # video frames; the last 2 are unlabelled
TINY_LABELLED = 10


def tiny_box(video: int, frame: int) -> tuple[int, int, int, int]:
    """The ``(x, y, w, h)`` drawn in frame ``frame`` of tiny video ``video``."""
    return (10 + 5 * frame + 20 * video, 20 + 2 * frame, 16, 12)


TINY_VIDEOS = (
    # name, class, distance bin, absent frames
    ("V_DRONE_001", "drone", "close", {3}),
    ("V_DRONE_002", "drone", "distant", set()),
    ("V_BIRD_001", "bird", "medium", set()),
    ("V_AIRPLANE_001", "airplane", "medium", set()),
)


def make_tiny_layout(root: Path, videos=TINY_VIDEOS, seed: int = 0) -> Path:
    """Writes ``index.csv``, ``videos/*.mp4`` (mp4v) and ``labels/*.csv``: a bright box on a
    dark, slightly noisy background, labelled in every labelled frame where it is present (the
    bird/airplane videos label their own object, as the real data does)."""
    rng = np.random.default_rng(seed)
    (root / "videos").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(parents=True, exist_ok=True)
    w, h = TINY_SIZE
    rows = []
    for v, (name, cls, dist, absent) in enumerate(videos):
        writer = cv2.VideoWriter(str(root / "videos" / f"{name}.mp4"),
                                 cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
        assert writer.isOpened()
        with (root / "labels" / f"{name}.csv").open("w", newline="") as fh:
            out = csv.writer(fh)
            out.writerow(["frame", "present", "x", "y", "w", "h"])
            for f in range(TINY_FRAMES):
                img = rng.integers(20, 40, size=(h, w, 3), dtype=np.uint8)
                bx, by, bw, bh = tiny_box(v, f)
                if f not in absent:
                    img[by:by + bh, bx:bx + bw] = 230
                writer.write(img)
                if f < TINY_LABELLED:
                    out.writerow([f, 0, "", "", "", ""] if f in absent else
                                 [f, 1, bx, by, bw, bh])
        writer.release()
        rows.append([name, cls, dist, "", TINY_LABELLED, TINY_FRAMES, TINY_LABELLED + 1, w, h,
                     "30.00"])
    with (root / "index.csv").open("w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(["video", "class", "distance_bin", "drone_type", "labelled_frames",
                      "video_frames", "label_rows", "width", "height", "fps"])
        out.writerows(rows)
    return root
