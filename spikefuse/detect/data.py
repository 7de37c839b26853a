"""Detector training data: frames and boxes from folders in the drone-videos layout.

A root holds ``index.csv``, ``videos/<name>.mp4`` and ``labels/<name>.csv`` (the real videos in
``shared/data/drone-videos``, or a sim dataset written by ``spikefuse dataset``; see
:mod:`spikefuse.events.labels`). Choices made here:

- **Targets.** Each item is ``(image, target)``: ``image`` a float tensor ``(3, H, W)`` in
  ``[0, 1]`` (RGB), ``target`` a dict with ``boxes`` ``(N, 4)`` float32 in ``xyxy`` px of the
  returned image (CSV ``x, y, w, h`` → ``x, y, x + w, y + h``) and ``labels`` ``(N,)`` int64, 1 =
  drone. Frames of a drone video where ``present`` is 0 have no box. Videos of any other class
  (airplane, bird, helicopter) are **negatives**: their CSV boxes are the distractor objects,
  never drones, so their frames have no box — or, with ``distractor_labels``, the object's box
  with its class's index in :data:`~spikefuse.detect.zoo.DETECTION_CLASSES` (2–4), for a
  detector with that many classes that learns what is *not* a drone (one box per frame, so the
  crop keeps its label). A target also carries ``scale`` (``(2,)``, returned px per original
  px in x and y), ``video`` (the dataset's video index), ``frame`` (the video frame),
  ``negative`` (a video of another class) and ``distance_bin`` (index into
  :data:`DISTANCE_BINS`, −1 when unknown), for the metrics; the detector sees only boxes and
  labels.
- **Frames.** Only labelled frames (``< labelled_frames``) are used, every ``frame_stride``-th
  from frame 0 (``frame_offset`` shifts the phase).
- **Splits** are by video, never by frame (:func:`split_videos`): seeded, stratified by class
  and distance bin.
- **Frame access.** One :class:`~spikefuse.events.video.VideoFrames` per video, opened lazily,
  at most ``max_open_videos`` at once (least recently used closed). A forward read within 48
  frames grabs instead of seeking, so items read in frame order decode sequentially; the
  :class:`ChunkShuffleSampler` shuffles runs of consecutive items (training) to keep that
  property. No item decodes a whole video.
- **Augmentation** (training only, seeded per item and epoch): horizontal flip (boxes
  ``x → W − x``), brightness (add ``U(−b, b)``) and contrast (scale about the image mean by
  ``U(1 − c, 1 + c)``) jitter, clipped to ``[0, 1]``; boxes move with the flip only.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from spikefuse.detect.zoo import DETECTION_CLASSES, DRONE_LABEL
from spikefuse.events.labels import (
    DroneVideoInfo,
    drone_video_paths,
    read_drone_index,
    read_drone_label_table,
)
from spikefuse.events.video import VideoFrames

DISTANCE_BINS = ("close", "medium", "distant")
"""Distance bins of the index, in the order of a target's ``distance_bin``."""

SHARED_DATA_ENV = "SPIKEFUSE_SHARED_DATA"
"""Environment variable naming the shared data folder (holding ``drone-videos/``)."""

REPO_ROOT = Path(__file__).resolve().parents[2]
_SHARED_PREFIX = ("..", "shared", "data")


def default_drone_videos_root() -> Path:
    """The shared real videos: ``$SPIKEFUSE_SHARED_DATA/drone-videos``, else
    ``../shared/data/drone-videos`` beside the repository."""
    env = os.environ.get(SHARED_DATA_ENV)
    base = Path(env) if env else REPO_ROOT.parent / "shared" / "data"
    return base / "drone-videos"


def resolve_data_root(root: str | Path | None) -> Path:
    """Finds a data root, robustly to the working directory.

    ``None`` is :func:`default_drone_videos_root`. A relative path is tried against the working
    directory, then the repository root; one starting with ``../shared/data/`` is first mapped
    onto ``$SPIKEFUSE_SHARED_DATA`` when that is set.

    Raises:
        ValueError: when no candidate holds an ``index.csv``, naming those tried.
    """
    if root is None:
        candidates = [default_drone_videos_root()]
    else:
        path = Path(os.path.expanduser(str(root)))
        candidates = []
        if not path.is_absolute():
            parts = path.parts
            env = os.environ.get(SHARED_DATA_ENV)
            if env and parts[:3] == _SHARED_PREFIX:
                candidates.append(Path(env).joinpath(*parts[3:]))
            candidates += [Path.cwd() / path, REPO_ROOT / path]
        else:
            candidates.append(path)
    for c in candidates:
        if (c / "index.csv").is_file():
            return c.resolve()
    raise ValueError(
        f"no drone-videos layout (index.csv, videos/, labels/) at {root!r}; tried "
        f"{[str(c) for c in candidates]} (set {SHARED_DATA_ENV} for the shared data)"
    )


@dataclass(frozen=True)
class VideoEntry:
    """One video of a dataset: where it is and its ``index.csv`` row."""

    root: Path
    info: DroneVideoInfo

    @property
    def key(self) -> str:
        """A name unique across roots: ``<root>/<video>``."""
        return f"{self.root}/{self.info.video}"


def list_videos(
    roots: str | Path | Sequence[str | Path] | None, classes: Sequence[str] | None = None
) -> list[VideoEntry]:
    """All videos of one or more roots (resolved with :func:`resolve_data_root`).

    Args:
        roots: a root, a list of roots, or ``None`` for the shared real videos.
        classes: keep only these classes (``index.csv``'s ``class``); all when ``None``.

    Raises:
        ValueError: for a missing root or malformed index, or when no video is left.
    """
    if roots is None or isinstance(roots, str | Path):
        roots = [roots]
    out = []
    for r in roots:
        root = resolve_data_root(r)
        out += [VideoEntry(root, info) for info in read_drone_index(root / "index.csv")]
    if classes is not None:
        keep = {c.lower() for c in classes}
        out = [e for e in out if e.info.object_class.lower() in keep]
    if not out:
        raise ValueError(f"no video in {list(roots)} (classes {classes})")
    return out


def split_videos(
    entries: Sequence[VideoEntry],
    val_fraction: float = 0.2,
    test_fraction: float = 0.0,
    seed: int = 0,
) -> dict[str, list[VideoEntry]]:
    """Splits videos (never frames) into train/val/test, seeded and stratified.

    Strata are (class, distance bin). The split sizes are ``round(n·fraction)`` over all videos;
    each stratum gets ``floor(n_s·fraction)`` and the remaining videos go to the strata with the
    largest remainders (seeded ties), so every split's class/distance mix follows the whole's.
    Within a stratum the videos are shuffled with ``seed`` after sorting by name, so the split
    depends only on the names, the fractions and the seed.

    Args:
        entries: the videos.
        val_fraction: fraction for validation, in ``[0, 1)``.
        test_fraction: fraction for test; ``val_fraction + test_fraction < 1``.
        seed: the shuffle seed.

    Returns:
        ``{"train": [...], "val": [...], "test": [...]}``, each sorted by key.

    Raises:
        ValueError: for fractions out of range.
    """
    for name, f in (("val_fraction", val_fraction), ("test_fraction", test_fraction)):
        if not (0.0 <= float(f) < 1.0):
            raise ValueError(f"{name} must be in [0, 1); got {f!r}")
    if val_fraction + test_fraction >= 1.0:
        raise ValueError("val_fraction + test_fraction must be < 1")
    rng = np.random.default_rng(seed)
    strata: dict[tuple[str, str], list[VideoEntry]] = {}
    for e in sorted(entries, key=lambda e: e.key):
        strata.setdefault((e.info.object_class, e.info.distance_bin), []).append(e)
    keys = sorted(strata)
    for k in keys:
        order = rng.permutation(len(strata[k]))
        strata[k] = [strata[k][i] for i in order]
    n_total = sum(len(v) for v in strata.values())
    assigned = {k: 0 for k in keys}  # videos taken so far from the head of each stratum
    out: dict[str, list[VideoEntry]] = {"val": [], "test": [], "train": []}
    for split, frac in (("val", val_fraction), ("test", test_fraction)):
        want = {k: len(strata[k]) * frac for k in keys}
        count = {k: min(int(math.floor(want[k])), len(strata[k]) - assigned[k]) for k in keys}
        left = int(round(n_total * frac)) - sum(count.values())
        tiebreak = rng.random(len(keys))
        order = sorted(range(len(keys)), key=lambda i: (-(want[keys[i]] - count[keys[i]]),
                                                         tiebreak[i]))
        for i in order:
            if left <= 0:
                break
            k = keys[i]
            if assigned[k] + count[k] < len(strata[k]):
                count[k] += 1
                left -= 1
        for k in keys:
            out[split] += strata[k][assigned[k]:assigned[k] + count[k]]
            assigned[k] += count[k]
    for k in keys:
        out["train"] += strata[k][assigned[k]:]
    return {s: sorted(v, key=lambda e: e.key) for s, v in out.items()}


def target_drone_boxes(target: dict[str, torch.Tensor]) -> torch.Tensor:
    """The drone boxes ``(M, 4)`` of a target (all of them when it has no ``labels``)."""
    labels = target.get("labels")
    return target["boxes"] if labels is None else target["boxes"][labels == DRONE_LABEL]


def photometric_jitter(img: torch.Tensor, rng: np.random.Generator, brightness: float,
                       contrast: float) -> torch.Tensor:
    """Contrast ``U(1 − c, 1 + c)`` about the image mean, then brightness ``U(−b, b)`` added,
    clamped to ``[0, 1]`` (draws contrast, then brightness, from ``rng``).

    Args:
        img: ``(3, H, W)`` float in ``[0, 1]``.
        rng: the generator.
        brightness: amplitude ``b``.
        contrast: amplitude ``c``.

    Returns:
        The jittered image (a new tensor).
    """
    c = rng.uniform(1 - contrast, 1 + contrast)
    b = rng.uniform(-brightness, brightness)
    return ((img - img.mean()) * c + img.mean() + b).clamp_(0.0, 1.0)


def random_crop(img: torch.Tensor, boxes: np.ndarray, size: tuple[int, int],
                object_prob: float, rng: np.random.Generator,
                focus: np.ndarray | None = None) -> tuple[torch.Tensor, np.ndarray]:
    """A random ``size = (width, height)`` crop of an image and its boxes.

    Args:
        img: ``(C, H, W)`` image; when smaller than the crop it is zero-padded at the
            bottom/right first.
        boxes: ``(N, 4)`` xyxy boxes in px (N is 0 or 1 here).
        size: crop ``(width, height)`` in px.
        object_prob: probability of a crop holding the whole focus box (when it fits).
        rng: the random generator.
        focus: xyxy box the crop should hold with ``object_prob``; ``None``: the first box.
            (For a no-drone frame, the labelled bird or airplane: a hard negative.)

    Returns:
        The crop ``(C, height, width)`` and its boxes, shifted, clipped, and dropped when less
        than half of a box's area stays inside.
    """
    cw, ch = size
    _, h, w = img.shape
    if h < ch or w < cw:
        img = torch.nn.functional.pad(img, (0, max(0, cw - w), 0, max(0, ch - h)))
        _, h, w = img.shape
    x0 = int(rng.integers(0, w - cw + 1))
    y0 = int(rng.integers(0, h - ch + 1))
    if focus is None and len(boxes):
        focus = boxes[0]
    if focus is not None and np.all(np.isfinite(focus)) and rng.random() < object_prob:
        bx0, by0, bx1, by1 = focus
        if bx1 - bx0 <= cw and by1 - by0 <= ch:
            lo_x, hi_x = max(0, int(np.ceil(bx1)) - cw), min(w - cw, int(bx0))
            lo_y, hi_y = max(0, int(np.ceil(by1)) - ch), min(h - ch, int(by0))
            if lo_x <= hi_x and lo_y <= hi_y:
                x0 = int(rng.integers(lo_x, hi_x + 1))
                y0 = int(rng.integers(lo_y, hi_y + 1))
    crop = img[:, y0:y0 + ch, x0:x0 + cw]
    if not len(boxes):
        return crop, boxes
    shifted = boxes - np.array([x0, y0, x0, y0], dtype=float)
    clipped = np.clip(shifted, 0, [cw, ch, cw, ch])
    area = np.prod(np.maximum(shifted[:, 2:] - shifted[:, :2], 1e-9), axis=1)
    kept = np.prod(np.maximum(clipped[:, 2:] - clipped[:, :2], 0), axis=1)
    return crop, clipped[kept >= 0.5 * area]


class DroneFrameDataset(Dataset):
    """Frames with drone boxes from videos in the drone-videos layout (see the module notes).

    Args:
        videos: the videos (from :func:`list_videos` / :func:`split_videos`).
        frame_stride: use every ``frame_stride``-th labelled frame.
        frame_offset: first frame used (``0 ≤ frame_offset < frame_stride`` is typical).
        include_absent: keep drone-video frames without the drone (no box).
        include_negatives: keep the videos of other classes (frames without a drone box).
        distractor_labels: give a negative video's labelled object its box and its class
            (:data:`~spikefuse.detect.zoo.DETECTION_CLASSES`); otherwise its frames have no
            box.
        resize: ``(width, height)`` of the returned images (boxes scaled alike); ``None`` keeps
            the video size.
        augment: apply the random flip and jitter.
        hflip_prob: probability of a horizontal flip.
        brightness: brightness jitter amplitude ``b`` (added, in ``[0, 1]`` units).
        contrast: contrast jitter amplitude ``c`` (factor ``U(1 − c, 1 + c)``).
        crop_size: ``(width, height)`` of a random crop taken when augmenting (after
            ``resize``), or ``None`` for whole frames. Crops make CPU training several times
            cheaper; a fully convolutional detector still runs on whole frames at inference.
        crop_object_prob: probability that a crop contains the whole drone box (when there is
            one and it fits), or on a no-drone frame the labelled object (bird, airplane,
            helicopter: hard negatives); otherwise the crop is placed uniformly at random (its
            box, if any, is clipped and dropped when under half of it stays inside).
        seed: augmentation seed (per item: ``(seed, epoch, index)``).
        max_open_videos: videos kept open at once.
        frame_cache: decoded frames cached per open video.

    Raises:
        ValueError: for bad settings, or a missing video or label file.
    """

    def __init__(
        self,
        videos: Sequence[VideoEntry],
        frame_stride: int = 1,
        frame_offset: int = 0,
        include_absent: bool = True,
        include_negatives: bool = True,
        distractor_labels: bool = False,
        resize: tuple[int, int] | None = None,
        augment: bool = False,
        hflip_prob: float = 0.5,
        brightness: float = 0.2,
        contrast: float = 0.2,
        crop_size: tuple[int, int] | None = None,
        crop_object_prob: float = 0.7,
        seed: int = 0,
        max_open_videos: int = 4,
        frame_cache: int = 4,
    ) -> None:
        if int(frame_stride) < 1 or int(frame_offset) < 0:
            raise ValueError(f"frame_stride must be ≥ 1 and frame_offset ≥ 0; got "
                             f"{frame_stride!r}, {frame_offset!r}")
        if resize is not None:
            resize = tuple(int(v) for v in resize)
            if len(resize) != 2 or min(resize) < 1:
                raise ValueError(f"resize must be (width, height) > 0; got {resize!r}")
        if not 0.0 <= hflip_prob <= 1.0 or brightness < 0 or not 0 <= contrast < 1:
            raise ValueError("hflip_prob must be in [0, 1], brightness ≥ 0, contrast in [0, 1)")
        if crop_size is not None:
            crop_size = tuple(int(v) for v in crop_size)
            if len(crop_size) != 2 or min(crop_size) < 1:
                raise ValueError(f"crop_size must be (width, height) > 0; got {crop_size!r}")
        if not 0.0 <= crop_object_prob <= 1.0:
            raise ValueError(f"crop_object_prob must be in [0, 1]; got {crop_object_prob!r}")
        if int(max_open_videos) < 1:
            raise ValueError(f"max_open_videos must be ≥ 1; got {max_open_videos!r}")
        self.resize = resize
        self.augment = bool(augment)
        self.hflip_prob = float(hflip_prob)
        self.brightness = float(brightness)
        self.contrast = float(contrast)
        self.crop_size = crop_size
        self.crop_object_prob = float(crop_object_prob)
        self.seed = int(seed)
        self.epoch = 0
        self.max_open_videos = int(max_open_videos)
        self.frame_cache = int(frame_cache)
        self.videos: list[VideoEntry] = []
        self._paths: list[Path] = []
        self.distractor_labels = bool(distractor_labels)
        self._boxes: list[np.ndarray] = []  # per video: (labelled, 4) xyxy target box, NaN = none
        self._box_labels: list[int] = []  # per video: the target boxes' class index
        self._objects: list[np.ndarray] = []  # per video: the labelled object's box (any class)
        items: list[tuple[int, int]] = []
        for entry in videos:
            negative = not entry.info.is_drone
            if negative and not include_negatives:
                continue
            object_class = entry.info.object_class.lower()
            if negative and self.distractor_labels and object_class not in DETECTION_CLASSES[2:]:
                raise ValueError(f"{entry.key}: class {entry.info.object_class!r} has no "
                                 f"distractor label (known: {DETECTION_CLASSES[2:]})")
            paths = drone_video_paths(entry.root, entry.info)
            table = read_drone_label_table(paths.labels)
            n = min(table.labelled_frames, entry.info.labelled_frames or table.labelled_frames)
            b = table.box[:n]
            objects = np.concatenate([b[:, :2], b[:, :2] + b[:, 2:]], axis=1)
            boxed = not negative or self.distractor_labels
            xyxy = objects if boxed else np.full((n, 4), np.nan)
            frames = np.arange(int(frame_offset), n, int(frame_stride))
            if not include_absent and not negative:
                frames = frames[table.present[frames]]
            if frames.size == 0:
                continue
            v = len(self.videos)
            self.videos.append(entry)
            self._paths.append(paths.video)
            self._boxes.append(xyxy)
            self._box_labels.append(DETECTION_CLASSES.index(object_class)
                                    if negative and boxed else DRONE_LABEL)
            self._objects.append(objects)
            items += [(v, int(f)) for f in frames]
        self.items = np.asarray(items, dtype=np.int64).reshape(-1, 2)
        self._open: OrderedDict[int, VideoFrames] = OrderedDict()

    def __len__(self) -> int:
        return int(self.items.shape[0])

    def set_epoch(self, epoch: int) -> None:
        """Sets the epoch that seeds the augmentation (called by :class:`ChunkShuffleSampler`)."""
        self.epoch = int(epoch)

    def has_drone(self, index: int) -> bool:
        """Whether item ``index`` has a drone box."""
        v, f = self.items[index]
        return self._box_labels[v] == DRONE_LABEL and bool(np.isfinite(self._boxes[v][f, 0]))

    def _video(self, v: int) -> VideoFrames:
        frames = self._open.get(v)
        if frames is None:
            info = self.videos[v].info
            frames = VideoFrames(self._paths[v], n_frames=info.labelled_frames,
                                 cache_size=self.frame_cache)
            self._open[v] = frames
            while len(self._open) > self.max_open_videos:
                _, old = self._open.popitem(last=False)
                old.close()
        else:
            self._open.move_to_end(v)
        return frames

    def read_frame(self, index: int) -> np.ndarray:
        """The original RGB frame of item ``index``, uint8 ``(H, W, 3)``."""
        v, f = (int(i) for i in self.items[index])
        return self._video(v)[f]

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"item {index} out of range for {len(self)} items")
        index = int(index) % len(self)
        v, f = (int(i) for i in self.items[index])
        entry = self.videos[v]
        rgb = self.read_frame(index)
        h0, w0 = rgb.shape[:2]
        box, label = self._boxes[v][f], self._box_labels[v]
        boxes = box[None, :].copy() if np.isfinite(box[0]) else np.zeros((0, 4))
        focus = self._objects[v][f].copy()
        sx = sy = 1.0
        if self.resize is not None and self.resize != (w0, h0):
            w1, h1 = self.resize
            sx, sy = w1 / w0, h1 / h0
            interp = cv2.INTER_AREA if sx * sy < 1 else cv2.INTER_LINEAR
            rgb = cv2.resize(rgb, (w1, h1), interpolation=interp)
            boxes = boxes * np.array([sx, sy, sx, sy])
            focus = focus * np.array([sx, sy, sx, sy])
        img = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            if rng.random() < self.hflip_prob:
                img = img.flip(-1)
                w = img.shape[-1]
                focus = np.array([w - focus[2], focus[1], w - focus[0], focus[3]])
                boxes = np.stack([w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]],
                                 axis=1) if len(boxes) else boxes
            img = photometric_jitter(img, rng, self.brightness, self.contrast)
            if self.crop_size is not None:
                img, boxes = random_crop(img, boxes, self.crop_size, self.crop_object_prob, rng,
                                         focus=focus)
        h, w = img.shape[-2:]
        if len(boxes):
            boxes = np.clip(boxes, 0, [w, h, w, h])
        dist = entry.info.distance_bin
        target = {
            "boxes": torch.as_tensor(boxes, dtype=torch.float32).reshape(-1, 4),
            "labels": torch.full((len(boxes),), label, dtype=torch.int64),
            "scale": torch.tensor([sx, sy], dtype=torch.float32),
            "video": torch.tensor(v),
            "frame": torch.tensor(f),
            "negative": torch.tensor(not entry.info.is_drone),
            "distance_bin": torch.tensor(DISTANCE_BINS.index(dist) if dist in DISTANCE_BINS
                                         else -1),
        }
        return img, target

    def close(self) -> None:
        """Closes the open videos."""
        for frames in self._open.values():
            frames.close()
        self._open.clear()

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_open"] = OrderedDict()
        return state


class ChunkShuffleSampler(Sampler[int]):
    """Shuffles runs of ``chunk`` consecutive items, keeping the order inside each run.

    The items of a :class:`DroneFrameDataset` are grouped by video in frame order, so a run
    reads nearby frames of one video sequentially (cheap to decode) while the runs come in a
    seeded random order that changes each epoch (``set_epoch``, which Lightning calls).

    Args:
        dataset: the dataset (its ``set_epoch`` is called too, for the augmentation).
        chunk: run length (1 = a plain shuffle).
        seed: the shuffle seed.
    """

    def __init__(self, dataset: Dataset, chunk: int = 8, seed: int = 0) -> None:
        if int(chunk) < 1:
            raise ValueError(f"chunk must be ≥ 1; got {chunk!r}")
        self.dataset = dataset
        self.chunk = int(chunk)
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(epoch)

    def __len__(self) -> int:
        return len(self.dataset)

    def __iter__(self) -> Iterator[int]:
        n = len(self.dataset)
        starts = np.arange(0, n, self.chunk)
        order = np.random.default_rng([self.seed, self.epoch]).permutation(starts.size)
        for s in starts[order]:
            yield from range(int(s), min(int(s) + self.chunk, n))


def collate_detection(batch):
    """Collates ``(image, target)`` items into a tuple of image and target lists."""
    images, targets = zip(*batch, strict=True)
    return list(images), list(targets)


class DroneVideoDataModule(L.LightningDataModule):
    """Train/val/test frames from one or more drone-videos roots, split by video.

    Args:
        root: a root or a list of roots (real videos, sim datasets); ``None`` = the shared real
            videos (:func:`default_drone_videos_root`). Relative paths: see
            :func:`resolve_data_root`.
        batch_size: frames per batch.
        num_workers: DataLoader worker processes.
        val_fraction: fraction of videos for validation.
        test_fraction: fraction of videos for test.
        split_seed: the split's seed.
        classes: index classes to use (``None``: all; negatives are the non-drone ones).
        frame_stride: training frame stride.
        eval_frame_stride: validation/test frame stride (``None``: ``frame_stride``).
        eval_frame_offset: first validation/test frame (other frames of the same held-out
            videos, e.g. to choose a setting on frames the reported figures do not use).
        include_absent: keep drone-video frames without the drone.
        include_negatives: keep airplane/bird/helicopter videos (no-drone frames).
        distractor_labels: label their objects with their own classes, for a detector with
            ``len(DETECTION_CLASSES)`` classes (see :class:`DroneFrameDataset`); the metrics
            still score drones only.
        resize: ``(width, height)`` of the images, ``None`` for the video size.
        augment: augment the training frames.
        hflip_prob: flip probability.
        brightness: brightness jitter amplitude.
        contrast: contrast jitter amplitude.
        crop_size: ``(width, height)`` random training crops (``None``: whole frames); see
            :class:`DroneFrameDataset`.
        crop_object_prob: probability that a training crop holds the drone.
        eval_roots: validate and test only on the held-out videos of these roots (e.g. the
            real videos while training on real + sim); ``None``: every root's.
        max_videos_per_split: keep at most this many videos per split (evenly spread over the
            sorted list), for quick runs; ``None`` for all.
        shuffle_chunk: run length of :class:`ChunkShuffleSampler` for training.
        seed: augmentation and shuffle seed.
    """

    def __init__(
        self,
        root: str | list[str] | None = None,
        batch_size: int = 4,
        num_workers: int = 0,
        val_fraction: float = 0.2,
        test_fraction: float = 0.0,
        split_seed: int = 0,
        classes: list[str] | None = None,
        frame_stride: int = 10,
        eval_frame_stride: int | None = None,
        eval_frame_offset: int = 0,
        include_absent: bool = True,
        include_negatives: bool = True,
        distractor_labels: bool = False,
        resize: tuple[int, int] | None = None,
        augment: bool = True,
        hflip_prob: float = 0.5,
        brightness: float = 0.2,
        contrast: float = 0.2,
        crop_size: tuple[int, int] | None = None,
        crop_object_prob: float = 0.7,
        eval_roots: list[str] | None = None,
        max_videos_per_split: int | None = None,
        shuffle_chunk: int = 8,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if int(batch_size) < 1 or int(num_workers) < 0:
            raise ValueError("batch_size must be ≥ 1 and num_workers ≥ 0")
        if int(eval_frame_offset) < 0:
            raise ValueError(f"eval_frame_offset must be ≥ 0; got {eval_frame_offset!r}")
        self.save_hyperparameters()
        self.splits: dict[str, list[VideoEntry]] | None = None
        self.datasets: dict[str, DroneFrameDataset] = {}

    def _split(self) -> dict[str, list[VideoEntry]]:
        if self.splits is None:
            hp = self.hparams
            entries = list_videos(hp.root, hp.classes)
            # each root is split on its own, so a root's split does not change when other
            # roots (e.g. sim datasets) are added: validating on the real videos alone never
            # sees a video that a real+sim training run trained on
            splits: dict[str, list[VideoEntry]] = {"train": [], "val": [], "test": []}
            for root in dict.fromkeys(e.root for e in entries):
                part = split_videos([e for e in entries if e.root == root], hp.val_fraction,
                                    hp.test_fraction, hp.split_seed)
                for k in splits:
                    splits[k] += part[k]
            splits = {k: sorted(v, key=lambda e: e.key) for k, v in splits.items()}
            if hp.eval_roots is not None:
                keep = {Path(resolve_data_root(r)).resolve() for r in hp.eval_roots}
                for k in ("val", "test"):
                    splits[k] = [e for e in splits[k] if Path(e.root).resolve() in keep]
            if hp.max_videos_per_split is not None:
                m = int(hp.max_videos_per_split)
                for k, v in splits.items():
                    if len(v) > m:
                        splits[k] = [v[i] for i in np.linspace(0, len(v) - 1, m).round()
                                     .astype(int)]
            self.splits = splits
        return self.splits

    def _dataset(self, split: str) -> DroneFrameDataset:
        if split not in self.datasets:
            hp = self.hparams
            train = split == "train"
            stride = hp.frame_stride if train or hp.eval_frame_stride is None else \
                hp.eval_frame_stride
            self.datasets[split] = DroneFrameDataset(
                self._split()[split], frame_stride=stride,
                frame_offset=0 if train else int(hp.eval_frame_offset),
                include_absent=hp.include_absent, include_negatives=hp.include_negatives,
                distractor_labels=hp.distractor_labels,
                resize=hp.resize, augment=hp.augment and train, hflip_prob=hp.hflip_prob,
                brightness=hp.brightness, contrast=hp.contrast, seed=hp.seed,
                crop_size=hp.crop_size if train else None,
                crop_object_prob=hp.crop_object_prob,
            )
        return self.datasets[split]

    def setup(self, stage: str | None = None) -> None:
        if stage in (None, "fit"):
            self._dataset("train")
        if stage in (None, "fit", "validate"):
            self._dataset("val")
        if stage in (None, "test"):
            self._dataset("test")

    def _loader(self, split: str, sampler: Sampler | None = None) -> DataLoader:
        ds = self._dataset(split)
        if len(ds) == 0:
            raise ValueError(f"the {split} split holds no frame (videos: "
                             f"{len(self._split()[split])}); adjust the fractions or roots")
        hp = self.hparams
        return DataLoader(ds, batch_size=hp.batch_size, sampler=sampler,
                          num_workers=hp.num_workers, collate_fn=collate_detection,
                          persistent_workers=False)

    def train_dataloader(self) -> DataLoader:
        ds = self._dataset("train")
        return self._loader("train", ChunkShuffleSampler(ds, self.hparams.shuffle_chunk,
                                                         self.hparams.seed))

    def val_dataloader(self) -> DataLoader:
        return self._loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._loader("test")

    def predict_dataloader(self) -> DataLoader:
        return self._loader("val")

    def teardown(self, stage: str | None = None) -> None:
        for ds in self.datasets.values():
            ds.close()


__all__ = ["DISTANCE_BINS", "DRONE_LABEL", "SHARED_DATA_ENV", "ChunkShuffleSampler",
           "DroneFrameDataset", "DroneVideoDataModule", "VideoEntry", "collate_detection",
           "default_drone_videos_root", "list_videos", "random_crop", "resolve_data_root",
           "target_drone_boxes",
           "split_videos"]
