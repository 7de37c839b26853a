"""A second stage for the detector: a small drone / not-drone classifier on its top boxes.

The shipped detector (``fcos_tiny``) finds the drone among its first few boxes far more often
than as its top box, and it calls birds, airplanes and helicopters "drone" at any threshold that
keeps the distant drones. :class:`BoxVerifier` looks again at each of the detector's ``top_k``
drone boxes — a square crop around the box with ``context`` times its size, resized to
``crop_size`` px — and gives the probability that it holds a drone.
:func:`choose_verified_box` then picks the box with the highest combined score
``score^w · probability^(1−w)`` (``w`` = :data:`DETECTOR_SCORE_WEIGHT`); a frame has a drone iff
that score reaches the detector's threshold (:class:`~spikefuse.detect.infer.FrameDetector` with
``verifier=``).

Training data come from the detector itself (:func:`mine_crops`): on the training videos (split
by video, as the detector's), each of its top boxes is a positive when its centre is close to
the true drone's (within ``max(min_radius_px, 0.75 · the drone box's longer side)``), a
negative when it is more than ``negative_radius_px`` away or the frame has no drone (the boxes
in between are left out); the true drone boxes (jittered) are positives, and the labelled
airplanes, birds and helicopters — whole, and parts of them (:func:`part_box`: a head-on
airliner's wing or nose is the detector's usual false drone) — negatives.
:func:`mine_background_crops` adds windows on the frames' most structured background (grass
stalks, masts, shorelines, roofs: the static edges a drone-sized box can fall on) as further
negatives, wherever no labelled object is.
``train/train_verifier.py`` mines and trains (:class:`spikefuse.lit.VerifierModule`).

:class:`VerifierEnsemble` combines several verifiers (and, with ``flip``, each crop's mirror
image) by the geometric mean of their probabilities.

Files (:func:`save_verifier`, :func:`save_verifier_ensemble` / :func:`load_verifier`) are plain
dicts read with ``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torchvision.ops import roi_align

from spikefuse.detect.zoo import DRONE_LABEL, load_weights_only

VERIFIER_FORMAT = "spikefuse-box-verifier-1"
ENSEMBLE_FORMAT = "spikefuse-box-verifier-ensemble-1"
CROP_SETTINGS = ("crop_size", "context", "min_side_px")
"""The :class:`BoxVerifier` arguments that decide its crops (not its classifier)."""


def context_boxes(boxes: torch.Tensor, context: float, min_side_px: float) -> torch.Tensor:
    """Square crop windows around boxes: centred on each box, side
    ``max(context · longer side, min_side_px)``.

    Args:
        boxes: ``(K, 4)`` ``(x0, y0, x1, y1)`` px.
        context: side of the window over the box's longer side (≥ 1).
        min_side_px: the smallest side, px (> 0).

    Returns:
        ``(K, 4)`` windows, px (they may reach outside the image).
    """
    b = boxes.to(torch.float32).reshape(-1, 4)
    cx, cy = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
    side = torch.maximum((b[:, 2:] - b[:, :2]).amax(dim=1) * float(context),
                         torch.full_like(cx, float(min_side_px)))
    h = side / 2
    return torch.stack([cx - h, cy - h, cx + h, cy + h], dim=1)


def crop_boxes(image: torch.Tensor, boxes: torch.Tensor, crop_size: int = 64,
               context: float = 2.0, min_side_px: float = 32.0) -> torch.Tensor:
    """Crops square windows around boxes (:func:`context_boxes`) and resizes them (bilinear,
    ``roi_align``); the parts outside the image are 0.

    Args:
        image: ``(3, H, W)`` float in ``[0, 1]``.
        boxes: ``(K, 4)`` ``(x0, y0, x1, y1)`` px.
        crop_size: output side, px.
        context: see :func:`context_boxes`.
        min_side_px: see :func:`context_boxes`.

    Returns:
        ``(K, 3, crop_size, crop_size)`` in ``image``'s dtype.
    """
    if image.ndim != 3 or image.shape[0] != 3:
        raise ValueError(f"image must be (3, H, W); got {tuple(image.shape)}")
    win = context_boxes(boxes, context, min_side_px).to(image.dtype)
    if win.shape[0] == 0:
        return image.new_zeros((0, 3, crop_size, crop_size))
    return roi_align(image[None], [win], output_size=(int(crop_size), int(crop_size)),
                     spatial_scale=1.0, sampling_ratio=2, aligned=True)


class BoxVerifier(nn.Module):
    """A drone / not-drone classifier on box crops: four 3×3 conv blocks (BN, ReLU, 2×2 max
    pool), global average pooling, one linear logit.

    Args:
        crop_size: crop side, px (a multiple of 16).
        context: crop window side over the box's longer side.
        min_side_px: smallest crop window side, px.
        width: channels of the first block (doubling twice).
    """

    def __init__(self, crop_size: int = 64, context: float = 2.0, min_side_px: float = 32.0,
                 width: int = 16) -> None:
        super().__init__()
        if int(crop_size) < 16 or int(crop_size) % 16:
            raise ValueError(f"crop_size must be a multiple of 16 (≥ 16); got {crop_size!r}")
        if not (math.isfinite(context) and context >= 1):
            raise ValueError(f"context must be ≥ 1; got {context!r}")
        if not (math.isfinite(min_side_px) and min_side_px > 0):
            raise ValueError(f"min_side_px must be > 0; got {min_side_px!r}")
        if int(width) < 1:
            raise ValueError(f"width must be ≥ 1; got {width!r}")
        self.crop_size, self.context = int(crop_size), float(context)
        self.min_side_px, self.width = float(min_side_px), int(width)
        chans = [3, width, 2 * width, 4 * width, 4 * width]
        layers: list[nn.Module] = []
        for a, b in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.Conv2d(a, b, 3, padding=1, bias=False), nn.BatchNorm2d(b),
                       nn.ReLU(inplace=True), nn.MaxPool2d(2)]
        self.features = nn.Sequential(*layers)
        self.head = nn.Linear(chans[-1], 1)

    def config(self) -> dict[str, Any]:
        """The constructor arguments (for :func:`save_verifier`)."""
        return {"crop_size": self.crop_size, "context": self.context,
                "min_side_px": self.min_side_px, "width": self.width}

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        """Logits of ``(K, 3, S, S)`` crops in ``[0, 1]`` → ``(K,)``."""
        x = self.features(crops - 0.5)
        return self.head(x.mean(dim=(2, 3))).squeeze(1)

    def crop_settings(self) -> dict[str, Any]:
        """The :data:`CROP_SETTINGS` part of :meth:`config`: verifiers with equal ones crop
        a box alike."""
        return {k: self.config()[k] for k in CROP_SETTINGS}

    def crops(self, image: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """:func:`crop_boxes` with this verifier's settings."""
        return crop_boxes(image, boxes, self.crop_size, self.context, self.min_side_px)

    def uint8_crops(self, image: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """:meth:`crops` of a float image as stored for training: ``(K, 3, S, S)`` uint8."""
        return (self.crops(image.float(), boxes).clamp(0, 1) * 255).round().to(torch.uint8)

    def probabilities(self, image: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """``(K,)`` drone probabilities of ``boxes`` on ``image`` (``(3, H, W)`` in
        ``[0, 1]``), in evaluation mode."""
        return _scored_in_eval_mode(
            self, boxes, lambda: torch.sigmoid(self(self.crops(image, boxes).to(torch.float32))))


def save_verifier(verifier: BoxVerifier, path: str | Path, **meta: Any) -> Path:
    """Writes a verifier (weights and settings, plus plain-value ``meta``) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": VERIFIER_FORMAT, **_weights(verifier), "meta": dict(meta)}, path)
    return path


def _weights(verifier: BoxVerifier) -> dict[str, Any]:
    """A verifier's settings and a CPU copy of its weights, as files hold them."""
    return {"config": verifier.config(),
            "state_dict": {k: v.detach().cpu().clone() for k, v in verifier.state_dict().items()}}


@torch.no_grad()
def _scored_in_eval_mode(module: nn.Module, boxes: torch.Tensor, score) -> torch.Tensor:
    """``score()`` run in evaluation mode without gradients (the mode restored after);
    ``(0,)`` without boxes."""
    if boxes.shape[0] == 0:
        return torch.zeros(0)
    was = module.training
    module.eval()
    try:
        return score()
    finally:
        module.train(was)


class VerifierEnsemble(nn.Module):
    """Several verifiers as one: a box's probability is the geometric mean of its members'
    (a product of experts: one confident "no" outweighs a lukewarm "yes"), over each crop and,
    with ``flip``, its mirror image too.

    The members may differ in their crop settings; each crops the boxes its own way. The
    mirror view flips each member's crop left to right, which is the crop of the mirrored image
    at the mirrored box.

    Args:
        members: the verifiers (at least one).
        flip: also score the mirrored crops (test-time augmentation).
    """

    def __init__(self, members: Sequence[BoxVerifier], flip: bool = False) -> None:
        super().__init__()
        members = list(members)
        if not members or not all(isinstance(m, BoxVerifier) for m in members):
            raise ValueError("a verifier ensemble needs at least one BoxVerifier; got "
                             f"{[type(m).__name__ for m in members]}")
        self.members = nn.ModuleList(members)
        self.flip = bool(flip)

    def log_probabilities(self, image: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """``(K,)`` float64 mean log drone probability of ``boxes`` over members and views."""
        k = boxes.shape[0]
        crops_by_setting: dict[tuple, torch.Tensor] = {}  # members with equal settings share
        logs = []
        for member in self.members:
            setting = tuple(member.crop_settings().items())
            if setting not in crops_by_setting:
                crops = member.crops(image, boxes).to(torch.float32)
                if self.flip:
                    crops = torch.cat([crops, torch.flip(crops, dims=[3])])
                crops_by_setting[setting] = crops
            logits = member(crops_by_setting[setting]).double()
            logs += list(torch.nn.functional.logsigmoid(logits).reshape(-1, k))
        return torch.stack(logs).mean(dim=0)

    def probabilities(self, image: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """``(K,)`` geometric-mean drone probabilities (float32) of ``boxes`` on ``image``
        (``(3, H, W)`` in ``[0, 1]``), in evaluation mode."""
        return _scored_in_eval_mode(
            self, boxes,
            lambda: torch.exp(self.log_probabilities(image, boxes)).to(torch.float32))


def save_verifier_ensemble(ensemble: VerifierEnsemble, path: str | Path, **meta: Any) -> Path:
    """Writes an ensemble (each member's weights and settings, ``flip``, plain-value ``meta``)
    to ``path``; :func:`load_verifier` reads it back."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": ENSEMBLE_FORMAT, "flip": ensemble.flip,
                "members": [_weights(m) for m in ensemble.members], "meta": dict(meta)}, path)
    return path


def load_verifier(path: str | Path) -> BoxVerifier | VerifierEnsemble:
    """Reads a :func:`save_verifier` or :func:`save_verifier_ensemble` file safely
    (``weights_only=True``), in evaluation mode.

    Raises:
        ValueError: when the file is missing or not a verifier file.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"verifier file {path} does not exist")
    data = load_weights_only(path)
    fmt = data.get("format") if isinstance(data, dict) else None
    if fmt == ENSEMBLE_FORMAT:
        return VerifierEnsemble([_verifier_from(m) for m in data["members"]],
                                flip=bool(data["flip"])).eval()
    if fmt != VERIFIER_FORMAT:
        raise ValueError(f"{path} is not a box verifier file (format {VERIFIER_FORMAT!r} or "
                         f"{ENSEMBLE_FORMAT!r})")
    return _verifier_from(data).eval()


def _verifier_from(data: dict) -> BoxVerifier:
    verifier = BoxVerifier(**data["config"])
    verifier.load_state_dict(data["state_dict"])
    return verifier


def drone_candidates(output: dict, top_k: int, min_score: float
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """A detector output's ``top_k`` best drone boxes with a score ≥ ``min_score``.

    Args:
        output: one image's torchvision detection output (``boxes``, ``scores``,
            ``labels``).
        top_k: the most boxes kept (≥ 1).
        min_score: the lowest detector score kept.

    Returns:
        ``(boxes (K, 4), scores (K,))``, best first, ``K ≤ top_k``.
    """
    if int(top_k) < 1:
        raise ValueError(f"top_k must be ≥ 1; got {top_k!r}")
    keep = (output["labels"] == DRONE_LABEL) & (output["scores"] >= float(min_score))
    boxes, scores = output["boxes"][keep], output["scores"][keep]
    order = torch.argsort(scores, descending=True)[: int(top_k)]
    return boxes[order], scores[order]


DETECTOR_SCORE_WEIGHT = 0.3
"""The detector score's exponent ``w`` in the combined score ``score^w · probability^(1−w)``
(0.5 would be the geometric mean). Chosen with the shipped detector and
verifier at the threshold 0.5 among 0.5, 0.4, 0.3, 0.2, 0.1 by the rule "best centre accuracy
with at most 5 % false drones" on held-out frames (every 30th from frame 15 and every 3rd from
frame 1), then checked on every 3rd frame from frame 2 (docs/results.md, "Detector")."""


def choose_verified_box(scores: torch.Tensor, probabilities: torch.Tensor,
                        detector_weight: float = DETECTOR_SCORE_WEIGHT) -> tuple[int, float]:
    """The box with the highest combined score ``score^w · probability^(1−w)``.

    Args:
        scores: ``(K,)`` detector scores in ``[0, 1]``.
        probabilities: ``(K,)`` verifier probabilities.
        detector_weight: ``w`` in ``[0, 1]`` (0: the verifier alone; 0.5: the geometric mean).

    Returns:
        ``(index, combined score)``; ``(-1, 0.0)`` when ``K = 0``.
    """
    if scores.shape != probabilities.shape:
        raise ValueError(f"scores {tuple(scores.shape)} and probabilities "
                         f"{tuple(probabilities.shape)} differ in shape")
    if not (math.isfinite(detector_weight) and 0.0 <= detector_weight <= 1.0):
        raise ValueError(f"detector_weight must be in [0, 1]; got {detector_weight!r}")
    if scores.numel() == 0:
        return -1, 0.0
    w = float(detector_weight)
    combined = (scores.double().clamp(min=0) ** w) * (probabilities.double().clamp(min=0)
                                                      ** (1.0 - w))
    i = int(torch.argmax(combined))
    return i, float(combined[i])


def verify_output(output: dict, image: torch.Tensor, verifier: BoxVerifier | VerifierEnsemble,
                  top_k: int = 5, min_score: float = 0.05,
                  detector_weight: float = DETECTOR_SCORE_WEIGHT) -> dict[str, torch.Tensor]:
    """A detector output re-scored by the verifier: its one drone box is the candidate with
    the best combined score (:func:`choose_verified_box`), that score its score.

    Args:
        output: one image's torchvision detection output.
        image: that image, ``(3, H, W)`` in ``[0, 1]`` (the boxes' px).
        verifier: the verifier.
        top_k: candidates (:func:`drone_candidates`).
        min_score: their lowest detector score.
        detector_weight: the combined score's ``w`` (:func:`choose_verified_box`).

    Returns:
        ``{"boxes" (n, 4), "scores" (n,), "labels" (n,)}`` with ``n`` 1, or 0 without a
        candidate — the same keys as a detector output, so what reads one reads this.
    """
    boxes, scores = drone_candidates(output, top_k, min_score)
    i, combined = choose_verified_box(scores, verifier.probabilities(image, boxes),
                                      detector_weight)
    if i < 0:
        return {"boxes": boxes.new_zeros((0, 4)), "scores": scores.new_zeros(0),
                "labels": torch.zeros(0, dtype=torch.int64)}
    return {"boxes": boxes[i:i + 1], "scores": torch.tensor([combined], dtype=scores.dtype),
            "labels": torch.tensor([DRONE_LABEL], dtype=torch.int64)}


def label_candidates(boxes: torch.Tensor, drone_box: torch.Tensor | None,
                     min_radius_px: float = 15.0, negative_radius_px: float = 50.0
                     ) -> torch.Tensor:
    """Training labels of detector boxes: 1 (on the drone), 0 (not), −1 (left out).

    Args:
        boxes: ``(K, 4)`` detector boxes px.
        drone_box: the true drone box ``(4,)`` px, or ``None`` when the frame has none.
        min_radius_px: a box whose centre is within ``max(min_radius_px, 0.75 · the drone
            box's longer side)`` of the drone's is a positive.
        negative_radius_px: one farther than this is a negative.

    Returns:
        ``(K,)`` int64.
    """
    k = boxes.shape[0]
    if drone_box is None:
        return torch.zeros(k, dtype=torch.int64)
    c = (boxes[:, :2] + boxes[:, 2:]) / 2
    t = (drone_box[:2] + drone_box[2:]) / 2
    d = (c - t).norm(dim=1)
    pos_r = max(float(min_radius_px), 0.75 * float((drone_box[2:] - drone_box[:2]).max()))
    out = torch.full((k,), -1, dtype=torch.int64)
    out[d <= pos_r] = 1
    out[d > float(negative_radius_px)] = 0
    return out


def jitter_box(box: torch.Tensor, rng: np.random.Generator, shift: float = 0.15,
               scale: float = 0.2) -> torch.Tensor:
    """A box moved by up to ``shift`` of its size and scaled by ``1 ± scale`` (uniform)."""
    w, h = float(box[2] - box[0]), float(box[3] - box[1])
    cx = float(box[0] + box[2]) / 2 + rng.uniform(-shift, shift) * w
    cy = float(box[1] + box[3]) / 2 + rng.uniform(-shift, shift) * h
    s = 1 + rng.uniform(-scale, scale)
    return torch.tensor([cx - s * w / 2, cy - s * h / 2, cx + s * w / 2, cy + s * h / 2])


def part_box(box: torch.Tensor, rng: np.random.Generator, low: float = 0.3,
             high: float = 0.6) -> torch.Tensor:
    """A random box inside ``box`` with each side ``U(low, high)`` times ``box``'s."""
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = (x1 - x0) * rng.uniform(low, high), (y1 - y0) * rng.uniform(low, high)
    px, py = x0 + rng.uniform(0, x1 - x0 - w), y0 + rng.uniform(0, y1 - y0 - h)
    return torch.tensor([px, py, px + w, py + h])


@torch.no_grad()
def mine_crops(model: nn.Module, frames: Iterable[tuple[torch.Tensor, dict]],
               verifier: BoxVerifier, top_k: int = 5, min_score: float = 0.05,
               jitter_copies: int = 2, seed: int = 0, min_radius_px: float = 15.0,
               negative_radius_px: float = 50.0, part_copies: int = 2
               ) -> dict[str, torch.Tensor]:
    """Verifier training crops from a detector's boxes on labelled frames (module notes).

    Args:
        model: the detector (evaluation mode is set).
        frames: ``(image (3, H, W) in [0, 1], target)`` pairs as
            :class:`~spikefuse.detect.data.DroneFrameDataset` gives them (with
            ``distractor_labels=True`` the airplanes, birds and helicopters have boxes).
        verifier: gives the crop settings.
        top_k: detector boxes per frame.
        min_score: their lowest score.
        jitter_copies: jittered copies of each true drone box (positives).
        seed: the jitter's seed.
        min_radius_px: see :func:`label_candidates`.
        negative_radius_px: see :func:`label_candidates`.
        part_copies: parts (:func:`part_box`) of each true distractor box (negatives).

    Returns:
        ``{"crops": (N, 3, S, S) uint8, "labels": (N,) int64, "source": (N,) int64}`` with
        ``source`` 0 = a detector box, 1 = a true drone box, 2 = a true distractor box,
        3 = a part of one (4 = background, :func:`mine_background_crops`).
    """
    model.eval()
    rng = np.random.default_rng(seed)
    crops, labels, source = [], [], []
    for image, target in frames:
        out = model([image])[0]
        boxes, _ = drone_candidates(out, top_k, min_score)
        tb, tl = target["boxes"], target["labels"]
        drone = tb[tl == DRONE_LABEL]
        drone_box = drone[0] if drone.shape[0] else None
        lab = label_candidates(boxes, drone_box, min_radius_px, negative_radius_px)
        keep = lab >= 0
        extra, extra_lab, extra_src = [], [], []
        if drone_box is not None:
            extra += [drone_box] + [jitter_box(drone_box, rng) for _ in range(jitter_copies)]
            extra_lab += [1] * (1 + jitter_copies)
            extra_src += [1] * (1 + jitter_copies)
        for b in tb[tl != DRONE_LABEL]:
            extra += [b] + [part_box(b, rng) for _ in range(part_copies)]
            extra_lab += [0] * (1 + part_copies)
            extra_src += [2] + [3] * part_copies
        all_boxes = torch.cat([boxes[keep].float(),
                               torch.stack(extra).float() if extra else torch.zeros(0, 4)])
        if all_boxes.shape[0] == 0:
            continue
        crops.append(verifier.uint8_crops(image, all_boxes))
        labels.append(torch.cat([lab[keep], torch.tensor(extra_lab, dtype=torch.int64)]))
        source.append(torch.cat([torch.zeros(int(keep.sum()), dtype=torch.int64),
                                 torch.tensor(extra_src, dtype=torch.int64)]))
    s = verifier.crop_size
    if not crops:
        return {"crops": torch.zeros(0, 3, s, s, dtype=torch.uint8),
                "labels": torch.zeros(0, dtype=torch.int64),
                "source": torch.zeros(0, dtype=torch.int64)}
    return {"crops": torch.cat(crops), "labels": torch.cat(labels), "source": torch.cat(source)}


def edge_energy(image: torch.Tensor) -> torch.Tensor:
    """Gradient magnitude of an image's grey level (central differences, 0 at the border).

    Args:
        image: ``(3, H, W)`` float in ``[0, 1]``.

    Returns:
        ``(H, W)`` float32, ``|∇ grey|`` per pixel (grey level per pixel step).
    """
    if image.ndim != 3 or image.shape[0] != 3:
        raise ValueError(f"image must be (3, H, W); got {tuple(image.shape)}")
    g = image.to(torch.float32).mean(dim=0)
    gx, gy = torch.zeros_like(g), torch.zeros_like(g)
    gx[:, 1:-1] = (g[:, 2:] - g[:, :-2]) / 2
    gy[1:-1, :] = (g[2:, :] - g[:-2, :]) / 2
    return torch.sqrt(gx * gx + gy * gy)


def background_boxes(image: torch.Tensor, avoid: torch.Tensor, count: int,
                     rng: np.random.Generator, side_px: tuple[float, float] = (16.0, 64.0),
                     candidates: int = 64, margin_px: float = 25.0) -> torch.Tensor:
    """The ``count`` most structured of ``candidates`` random drone-sized boxes that stay clear
    of every box in ``avoid``.

    Each candidate has a side drawn log-uniformly from ``side_px`` and an aspect ratio
    (width / height) from ``U(0.7, 1.5)``, a uniform position inside the image; it is scored by
    the mean :func:`edge_energy` inside it, and it is dropped when it comes within
    ``margin_px`` of an ``avoid`` box (the gap between the two boxes, px).

    Args:
        image: ``(3, H, W)`` float in ``[0, 1]``.
        avoid: ``(K, 4)`` ``(x0, y0, x1, y1)`` px: labelled objects (drones, distractors).
        count: boxes to return (≥ 0); fewer when fewer candidates stay clear.
        rng: the random generator.
        side_px: smallest and largest box side, px.
        candidates: random boxes drawn.
        margin_px: clearance from ``avoid``, px.

    Returns:
        ``(n ≤ count, 4)`` float32 boxes, px, most structured first.
    """
    if count < 0 or candidates < 1:
        raise ValueError(f"count must be ≥ 0 and candidates ≥ 1; got {count}, {candidates}")
    lo, hi = (float(v) for v in side_px)
    if not 0 < lo <= hi:
        raise ValueError(f"side_px must be 0 < low ≤ high; got {side_px!r}")
    _, height, width = image.shape
    side = np.exp(rng.uniform(np.log(lo), np.log(hi), candidates))
    aspect = rng.uniform(0.7, 1.5, candidates)
    w = np.minimum(side * np.sqrt(aspect), width - 1)
    h = np.minimum(side / np.sqrt(aspect), height - 1)
    x0 = rng.uniform(0, width - 1 - w)
    y0 = rng.uniform(0, height - 1 - h)
    boxes = np.stack([x0, y0, x0 + w, y0 + h], axis=1)
    a = avoid.to(torch.float64).reshape(-1, 4).numpy()
    if a.shape[0]:
        gap_x = np.maximum(a[None, :, 0] - boxes[:, None, 2], boxes[:, None, 0] - a[None, :, 2])
        gap_y = np.maximum(a[None, :, 1] - boxes[:, None, 3], boxes[:, None, 1] - a[None, :, 3])
        clear = (np.maximum(gap_x, gap_y) > margin_px).all(axis=1)
        boxes = boxes[clear]
    if boxes.shape[0] == 0 or count == 0:
        return torch.zeros(0, 4)
    integral = torch.nn.functional.pad(edge_energy(image).to(torch.float64), (1, 0, 1, 0))
    integral = integral.cumsum(0).cumsum(1).numpy()
    ix0, iy0 = np.floor(boxes[:, 0]).astype(int), np.floor(boxes[:, 1]).astype(int)
    ix1, iy1 = np.ceil(boxes[:, 2]).astype(int) + 1, np.ceil(boxes[:, 3]).astype(int) + 1
    ix1, iy1 = np.minimum(ix1, width), np.minimum(iy1, height)
    total = integral[iy1, ix1] - integral[iy0, ix1] - integral[iy1, ix0] + integral[iy0, ix0]
    energy = total / ((ix1 - ix0) * (iy1 - iy0))
    order = np.argsort(-energy, kind="stable")[:count]
    return torch.from_numpy(boxes[order]).to(torch.float32)


@torch.no_grad()
def mine_background_crops(frames: Iterable[tuple[torch.Tensor, dict]], verifier: BoxVerifier,
                          copies: int = 2, seed: int = 0, candidates: int = 64
                          ) -> dict[str, torch.Tensor]:
    """Negative crops of structured background (:func:`background_boxes`), ``copies`` per
    frame, clear of every labelled box (drone and distractor).

    Args:
        frames: ``(image, target)`` pairs as for :func:`mine_crops`.
        verifier: gives the crop settings.
        copies: boxes per frame.
        seed: the sampling seed.
        candidates: random boxes drawn per frame.

    Returns:
        :func:`mine_crops`' dict, all labels 0, ``source`` 4.
    """
    rng = np.random.default_rng(seed)
    crops = []
    for image, target in frames:
        boxes = background_boxes(image, target["boxes"], copies, rng, candidates=candidates)
        if boxes.shape[0]:
            crops.append(verifier.uint8_crops(image, boxes))
    s = verifier.crop_size
    out = torch.cat(crops) if crops else torch.zeros(0, 3, s, s, dtype=torch.uint8)
    n = out.shape[0]
    return {"crops": out, "labels": torch.zeros(n, dtype=torch.int64),
            "source": torch.full((n,), 4, dtype=torch.int64)}


__all__ = ["CROP_SETTINGS", "DETECTOR_SCORE_WEIGHT", "ENSEMBLE_FORMAT", "VERIFIER_FORMAT",
           "BoxVerifier", "VerifierEnsemble", "background_boxes", "choose_verified_box",
           "context_boxes", "crop_boxes", "drone_candidates", "edge_energy", "jitter_box",
           "label_candidates", "load_verifier", "mine_background_crops", "mine_crops",
           "part_box", "save_verifier", "save_verifier_ensemble", "verify_output"]
