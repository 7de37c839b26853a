"""Per-epoch samples of event recordings for training the ego-motion filter (and the detector).

:class:`RecordingDataModule` streams recordings (the project's HDF5 files from
``spikefuse simulate``, or anything :func:`~spikefuse.events.open_recording` reads) epoch by
epoch. One sample is one SNN epoch of ``epoch_us`` µs (docs/design.md, "Conventions"), a dict of
tensors:

- ``counts`` int16 ``(1, H, W)``: events per pixel in the epoch (after the polarity setting,
  clipped at 32767) — the filter's layer-1 input;
- ``velocity`` float64 ``(2,)``: self-velocity ``(v_h, v_v)`` px/s held at the epoch start
  (:func:`~spikefuse.snn.streaming.velocity_source`: the recorded self-velocity, else the IMU
  with the intrinsics, else zero);
- ``depth`` float32 ``(1, H, W)``: depth in m held at the epoch start; zeros (= unknown, depth
  bin 0) when the recording has none, with ``has_depth`` False;
- ground truth held at the epoch **end** (when the filter's output is available, the moment
  docs/design.md's metrics score it): ``center`` float64 ``(2,)`` px (NaN when not visible),
  ``box`` float64 ``(4,)`` ``(x, y, w, h)`` px, ``visible`` and ``labelled`` bool (a recording
  without ground truth, or an epoch past ``labelled_until_us``, is unlabelled and never
  visible);
- ``mask`` bool ``(1, H, W)``: the prey mask, the layer-3 target. The recording format stores
  no segmentation, so it is the ground-truth box rasterized (:func:`box_mask`: pixels whose
  centre lies in the box grown by ``mask_margin_px``); all False when the prey is not visible;
- ``recording`` int64 (its index in :attr:`RecordingDataModule.recordings`, or the
  ``ids`` given to :class:`RecordingEpochs`), ``epoch`` int64
  (epoch index from the recording start), ``t_start_us``, ``t_end_us`` int64;
- with ``frames=True`` (the joint module): ``frame`` uint8 ``(3, H_f, W_f)`` — the latest RGB
  frame at or before the epoch start (the first one before any), resized to ``frame_size`` when
  given — with ``frame_index`` int64, ``frame_t_us`` int64, and the frame's own label
  ``frame_box`` float64 ``(4,)`` ``(x0, y0, x1, y1)`` in the returned frame's pixels (NaN when
  the prey is not visible at the frame time) and ``frame_visible`` bool. A recording without
  frames gives zeros with ``frame_index = -1``.

Streaming and memory: each worker opens its recordings itself (nothing file-backed is pickled)
and reads them epoch by epoch through the recording's event source (HDF5 files are read in
bounded blocks), so memory holds a few blocks of events, one depth map, one frame, at most
``shuffle_buffer`` samples, and the open recordings (at most ``max_open_recordings``).

Splitting the work. A shard is one (rank, worker) pair, ``rank · num_workers + worker`` of
``world_size · num_workers``:

- **training** (:class:`RecordingEpochs` with ``balanced=True``): the recordings are cut into
  chunks of ``chunk_epochs`` epochs, the chunks are put in a seeded order that changes every
  training epoch, and shard ``i`` reads the ``i``-th contiguous stretch of ``per_shard``
  epochs of that sequence (wrapping around at the end), ``per_shard`` being the total divided
  by the number of shards, rounded up to whole batches. Every shard thus yields exactly the same
  number of samples — so every DDP rank runs the same number of optimizer steps (a rank that
  ran out early would hang the gradient all-reduce) — every epoch is read at least once per
  training epoch, and a few (at most one batch per shard) twice;
- **validation / test** (``balanced=False``): whole recordings, longest first, each to the
  shard with the fewest epochs so far; every shard reads its recordings in time order, so
  per-recording sequences (tracking, fusion) stay intact. With several ranks, the ranks with
  fewer batches are padded with blank samples (unlabelled, ``recording = -1``, skipped by
  every metric) up to the busiest rank's batch count: under DDP each evaluation forward pass is
  a collective (DDP broadcasts the module's buffers), and a rank that ran out of batches would
  leave the others waiting forever.

Train/validation split is by recording: explicit ``val_recordings``, or a seeded
``val_fraction`` of ``recordings``.
"""

from __future__ import annotations

import glob
import math
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from spikefuse.events.epochs import count_frame
from spikefuse.events.readers import open_recording
from spikefuse.events.recording import Recording
from spikefuse.events.types import DEFAULT_EPOCH_US
from spikefuse.snn.streaming import velocity_source

POLARITIES = ("both", "on", "off")
RECORDING_SUFFIXES = (".h5", ".hdf5", ".aedat4", ".npy", ".npz", ".mp4", ".avi", ".mov", ".mkv")
"""File types :func:`resolve_recordings` accepts (those :func:`open_recording` reads)."""
_COUNT_MAX = 32767


# ---- pure helpers ------------------------------------------------------------------------


def count_epochs(t_start_us: int, t_end_us: int, epoch_us: int) -> int:
    """Number of epochs of ``epoch_us`` µs from ``t_start_us`` covering ``t_end_us`` (inclusive).

    The same grid as :meth:`Recording.iter_epochs`: epoch ``k`` covers
    ``[t_start + k·epoch_us, t_start + (k+1)·epoch_us)`` and the last one contains ``t_end``.

    Returns:
        ``(t_end − t_start) // epoch_us + 1``, or 0 when ``t_end < t_start``.
    """
    if int(epoch_us) != epoch_us or epoch_us < 1:
        raise ValueError(f"epoch_us must be a positive integer number of µs; got {epoch_us!r}")
    if t_end_us < t_start_us:
        return 0
    return (int(t_end_us) - int(t_start_us)) // int(epoch_us) + 1


def box_mask(box_xywh, height: int, width: int, margin_px: float = 0.0) -> np.ndarray:
    """Rasterizes a ground-truth box into a mask.

    Pixel ``(x, y)`` (its centre at integer coordinates, docs/design.md's image convention) is in
    the mask iff ``x0 − m ≤ x ≤ x0 + w + m`` and ``y0 − m ≤ y ≤ y0 + h + m``.

    Args:
        box_xywh: ``(x0, y0, w, h)`` in px (top-left corner); any NaN → an empty mask.
        height: ``H`` in px.
        width: ``W`` in px.
        margin_px: grows the box on every side (px, ≥ 0).

    Returns:
        bool ``(H, W)``.

    Raises:
        ValueError: on a negative margin or a box that is not 4 numbers.
    """
    box = np.asarray(box_xywh, dtype=np.float64).reshape(-1)
    if box.size != 4:
        raise ValueError(f"box must be (x, y, w, h); got {box_xywh!r}")
    if not margin_px >= 0:
        raise ValueError(f"margin_px must be ≥ 0; got {margin_px!r}")
    out = np.zeros((int(height), int(width)), dtype=bool)
    if not np.all(np.isfinite(box)):
        return out
    x0, y0 = box[0] - margin_px, box[1] - margin_px
    x1, y1 = box[0] + box[2] + margin_px, box[1] + box[3] + margin_px
    c0, c1 = max(0, math.ceil(x0)), min(int(width) - 1, math.floor(x1))
    r0, r1 = max(0, math.ceil(y0)), min(int(height) - 1, math.floor(y1))
    if c0 <= c1 and r0 <= r1:
        out[r0:r1 + 1, c0:c1 + 1] = True
    return out


def resolve_recordings(spec: str | Path | Sequence[str | Path] | None) -> list[str]:
    """Expands recording paths and globs into a sorted, de-duplicated list of paths.

    Each entry is a file, a glob (``*``, ``?``, ``[``; ``**`` recursive), or a folder: an RPG
    folder (holding ``events.txt``) is one recording, any other folder stands for the
    ``*.h5`` / ``*.hdf5`` files in it.

    Args:
        spec: one entry or a list of them; ``None`` → ``[]``.

    Returns:
        Paths as strings, in the order given (each glob's matches sorted), duplicates dropped.

    Raises:
        ValueError: for an entry that matches nothing or a file of an unknown type.
    """
    if spec is None:
        return []
    entries = [spec] if isinstance(spec, str | Path) else list(spec)
    out: list[str] = []
    for entry in entries:
        text = str(entry)
        if any(ch in text for ch in "*?["):
            matches = sorted(glob.glob(text, recursive=True))
            matches = [m for m in matches if Path(m).suffix.lower() in RECORDING_SUFFIXES
                       or (Path(m) / "events.txt").is_file()]
            if not matches:
                raise ValueError(f"no recordings match {text!r}")
        else:
            path = Path(text)
            if path.is_dir() and not (path / "events.txt").is_file():
                matches = sorted(str(p) for p in path.iterdir()
                                 if p.suffix.lower() in (".h5", ".hdf5"))
                if not matches:
                    raise ValueError(f"folder {text!r} holds no .h5/.hdf5 recordings")
            elif path.exists():
                if path.is_file() and path.suffix.lower() not in RECORDING_SUFFIXES:
                    raise ValueError(f"{text!r} is not a recording (expected one of "
                                     f"{RECORDING_SUFFIXES} or an RPG folder)")
                matches = [text]
            else:
                raise ValueError(f"no such recording: {text!r}")
        for m in matches:
            if m not in out:
                out.append(m)
    return out


def split_recordings(paths: Sequence[str], val_fraction: float, seed: int
                     ) -> tuple[list[str], list[str]]:
    """Seeded split of recordings into train and validation, by recording.

    Args:
        paths: the recordings.
        val_fraction: share of recordings for validation, in ``[0, 1)``; with at least two
            recordings and a positive fraction at least one goes to each side.
        seed: the split's seed.

    Returns:
        ``(train, val)``, each in the input order.
    """
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val_fraction must be in [0, 1); got {val_fraction!r}")
    n = len(paths)
    if n < 2 or val_fraction == 0:
        return list(paths), []
    n_val = min(max(1, round(val_fraction * n)), n - 1)
    chosen = set(np.random.default_rng(seed).permutation(n)[:n_val].tolist())
    return ([p for i, p in enumerate(paths) if i not in chosen],
            [p for i, p in enumerate(paths) if i in chosen])


@dataclass(frozen=True)
class EpochRange:
    """Consecutive epochs ``first … first + count − 1`` of recording ``recording``."""

    recording: int
    first: int
    count: int


def chunk_ranges(n_epochs: Sequence[int], chunk_epochs: int | None) -> list[EpochRange]:
    """Cuts each recording ``r`` (``n_epochs[r]`` epochs) into chunks of ``chunk_epochs``
    epochs (the last one shorter); ``None`` keeps recordings whole. Empty recordings give
    nothing."""
    if chunk_epochs is not None and (int(chunk_epochs) != chunk_epochs or chunk_epochs < 1):
        raise ValueError(f"chunk_epochs must be a positive integer or None; got {chunk_epochs!r}")
    out = []
    for r, n in enumerate(n_epochs):
        step = int(n) if chunk_epochs is None else int(chunk_epochs)
        for first in range(0, int(n), max(step, 1)):
            out.append(EpochRange(r, first, min(step, int(n) - first)))
    return out


def balanced_shard(ranges: Sequence[EpochRange], n_shards: int, shard: int, per_shard: int
                   ) -> list[EpochRange]:
    """The ``shard``-th contiguous stretch of ``per_shard`` epochs of the concatenated
    ``ranges``, wrapping around at the end (so every shard gets exactly ``per_shard``).

    Args:
        ranges: the chunks, in the order to read them.
        n_shards: the number of shards (only checked against ``shard``).
        shard: this shard, ``0 … n_shards − 1``.
        per_shard: epochs per shard (> 0); ``n_shards · per_shard`` should be at least the
            total so that every epoch is covered.

    Returns:
        Pieces of the chunks, in reading order, summing to ``per_shard`` epochs.
    """
    if not 0 <= shard < n_shards:
        raise ValueError(f"shard must be in [0, {n_shards}); got {shard}")
    total = sum(r.count for r in ranges)
    if total == 0 or per_shard <= 0:
        return []
    starts = np.cumsum([0] + [r.count for r in ranges])
    out: list[EpochRange] = []
    pos, left = (shard * per_shard) % total, per_shard
    while left > 0:
        i = int(np.searchsorted(starts, pos, side="right")) - 1
        r = ranges[i]
        offset = pos - int(starts[i])
        take = min(r.count - offset, left)
        out.append(EpochRange(r.recording, r.first + offset, take))
        left -= take
        pos = (pos + take) % total
    return out


def whole_shards(n_epochs: Sequence[int], n_shards: int) -> list[list[int]]:
    """Assigns whole recordings to shards: longest first, each to the least-loaded shard
    (lowest index on ties). Returns each shard's recording indices in increasing order."""
    loads = [0] * n_shards
    out: list[list[int]] = [[] for _ in range(n_shards)]
    for r in sorted(range(len(n_epochs)), key=lambda i: (-int(n_epochs[i]), i)):
        s = min(range(n_shards), key=lambda k: (loads[k], k))
        out[s].append(r)
        loads[s] += int(n_epochs[r])
    return [sorted(s) for s in out]


# ---- recording metadata -------------------------------------------------------------------


@dataclass(frozen=True)
class RecordingInfo:
    """What the data module learned about one recording when it opened it in ``setup``.

    Attributes:
        path: the file or folder.
        sensor_size: ``(W, H)`` px.
        t_start_us: start of epoch 0 (the recording's first time over every stream), µs.
        t_end_us: the recording's last time, µs.
        n_epochs: epochs covering it (:func:`count_epochs`).
        velocity: where the self-velocity comes from (``"self_velocity"``, ``"imu"``,
            ``"zero"``).
        has_depth: depth maps present.
        frame_size: ``(W, H)`` of its RGB frames, or ``None`` without frames.
        has_ground_truth: ground truth present.
    """

    path: str
    sensor_size: tuple[int, int]
    t_start_us: int
    t_end_us: int
    n_epochs: int
    velocity: str
    has_depth: bool
    frame_size: tuple[int, int] | None
    has_ground_truth: bool


def _open(path: str, verify: bool) -> Recording:
    if Path(path).suffix.lower() in (".h5", ".hdf5"):
        from spikefuse.events.hdf5 import read_hdf5

        return read_hdf5(path, verify=verify)
    return open_recording(path)


def recording_info(path: str, epoch_us: int, verify: bool = True) -> RecordingInfo:
    """Opens a recording (checking HDF5 files in a separate process when ``verify``) and reads
    its :class:`RecordingInfo`."""
    rec = _open(path, verify)
    try:
        t0, t1 = rec.t_start_us, rec.t_end_us
        n = 0 if t0 is None else count_epochs(t0, t1, epoch_us)
        frames = None
        if rec.frames is not None:
            h, w = np.shape(rec.frames.values)[1:3]
            frames = (int(w), int(h))
        return RecordingInfo(path=str(path), sensor_size=tuple(rec.sensor_size),
                             t_start_us=int(t0 or 0), t_end_us=int(t1 or 0), n_epochs=n,
                             velocity=velocity_source(rec)[1], has_depth=rec.depth is not None,
                             frame_size=frames, has_ground_truth=rec.ground_truth is not None)
    finally:
        rec.close()


# ---- the streaming dataset ----------------------------------------------------------------


class _OpenRecording:
    """A worker's open recording with its in-memory self-velocity and held depth / frame."""

    def __init__(self, path: str, verify: bool):
        self.rec = _open(path, verify)
        self.velocity, _ = velocity_source(self.rec)
        self.depth_idx, self.depth = -1, None
        self.frame_key, self.frame = None, None

    def close(self) -> None:
        self.rec.close()


class RecordingEpochs(IterableDataset):
    """Per-epoch samples of recordings, streamed (see the module notes for the sample keys
    and how shards split the work).

    Args:
        infos: the recordings (from :func:`recording_info`).
        epoch_us: epoch duration in µs.
        balanced: training mode (chunks, balanced shards, exact ``len``) when true; evaluation
            mode (whole recordings in time order) when false.
        batch_size: samples per batch; in training each shard yields a multiple of it.
        num_workers: the DataLoader's workers (0 = in the main process); checked in each
            worker.
        rank: this process's rank.
        world_size: number of processes.
        chunk_epochs: training chunk length in epochs (``None``: whole recordings).
        shuffle: training: a new seeded chunk order every epoch; and ``shuffle_buffer``.
        shuffle_buffer: training: samples held in a seeded shuffle buffer (0 = none; memory
            grows with it).
        seed: seed of the chunk order and the buffer.
        max_epochs_per_recording: use only the first epochs of each recording.
        polarity: ``"both"``, ``"on"`` (p = 1) or ``"off"`` (p = 0) events are counted.
        mask_margin_px: the prey mask is the box grown by this (px).
        frames: add the synchronized RGB frame.
        frame_size: ``(W, H)`` to resize frames to (boxes scaled alike); ``None`` keeps them.
        verify: open HDF5 files with the separate-process check (the data module checks each
            file once in ``setup`` and passes ``False`` here).
        max_open_recordings: recordings a worker keeps open at once.
        ids: the ``recording`` id of each of ``infos`` in the samples (default their
            positions; the data module passes its own indices).
    """

    def __init__(
        self,
        infos: Sequence[RecordingInfo],
        epoch_us: int = DEFAULT_EPOCH_US,
        balanced: bool = False,
        batch_size: int = 1,
        num_workers: int = 0,
        rank: int = 0,
        world_size: int = 1,
        chunk_epochs: int | None = 128,
        shuffle: bool = False,
        shuffle_buffer: int = 0,
        seed: int = 0,
        max_epochs_per_recording: int | None = None,
        polarity: str = "both",
        mask_margin_px: float = 0.0,
        frames: bool = False,
        frame_size: tuple[int, int] | None = None,
        verify: bool = False,
        max_open_recordings: int = 4,
        ids: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        if ids is not None and len(ids) != len(infos):
            raise ValueError(f"ids must give one id per recording ({len(infos)}); got {len(ids)}")
        if polarity not in POLARITIES:
            raise ValueError(f"polarity must be one of {POLARITIES}; got {polarity!r}")
        for name, v, lo in (("batch_size", batch_size, 1), ("num_workers", num_workers, 0),
                            ("world_size", world_size, 1), ("shuffle_buffer", shuffle_buffer, 0),
                            ("max_open_recordings", max_open_recordings, 1)):
            if isinstance(v, bool) or int(v) != v or v < lo:
                raise ValueError(f"{name} must be an integer ≥ {lo}; got {v!r}")
        if not 0 <= rank < world_size:
            raise ValueError(f"rank must be in [0, {world_size}); got {rank!r}")
        if max_epochs_per_recording is not None and max_epochs_per_recording < 1:
            raise ValueError("max_epochs_per_recording must be ≥ 1 or None")
        if frame_size is not None:
            frame_size = tuple(int(v) for v in frame_size)
            if len(frame_size) != 2 or min(frame_size) < 1:
                raise ValueError(f"frame_size must be (W, H) > 0; got {frame_size!r}")
        sizes = {tuple(i.sensor_size) for i in infos}
        if len(sizes) > 1:
            raise ValueError(f"recordings of different sensor sizes {sorted(sizes)} (W, H)")
        self.infos = list(infos)
        self.ids = list(range(len(self.infos))) if ids is None else [int(i) for i in ids]
        self.sensor_size = sizes.pop() if sizes else None
        self.epoch_us = int(epoch_us)
        self.balanced = bool(balanced)
        self.batch_size = int(batch_size)
        self.num_workers = int(num_workers)
        self.rank, self.world_size = int(rank), int(world_size)
        self.chunk_epochs = chunk_epochs
        self.shuffle = bool(shuffle)
        self.shuffle_buffer = int(shuffle_buffer)
        self.seed = int(seed)
        self.polarity = polarity
        self.mask_margin_px = float(mask_margin_px)
        self.frames = bool(frames)
        self.frame_size = frame_size
        self.verify = bool(verify)
        self.max_open_recordings = int(max_open_recordings)
        self.n_epochs = [i.n_epochs if max_epochs_per_recording is None
                         else min(i.n_epochs, int(max_epochs_per_recording)) for i in self.infos]
        self.epoch = 0
        self.chunks = chunk_ranges(self.n_epochs, chunk_epochs if balanced else None)

    # ---- sharding ---------------------------------------------------------------------------

    @property
    def n_shards(self) -> int:
        """``world_size · max(1, num_workers)``."""
        return self.world_size * max(1, self.num_workers)

    @property
    def total_epochs(self) -> int:
        """Epochs over every recording (after ``max_epochs_per_recording``)."""
        return int(sum(self.n_epochs))

    @property
    def per_shard(self) -> int:
        """Training: samples each shard yields (a multiple of ``batch_size``)."""
        total = self.total_epochs
        if total == 0:
            return 0
        batches = math.ceil(total / self.n_shards / self.batch_size)
        return batches * self.batch_size

    def __len__(self) -> int:
        """Training only: samples this rank yields per epoch (evaluation datasets have no
        length, so that loops run until every shard is exhausted)."""
        if not self.balanced:
            raise TypeError("evaluation RecordingEpochs have no length (shards differ)")
        return self.per_shard * max(1, self.num_workers)

    def set_epoch(self, epoch: int) -> None:
        """Sets the training epoch that seeds the chunk order and the shuffle buffer."""
        self.epoch = int(epoch)

    def shard_ranges(self, shard: int) -> list[EpochRange]:
        """The epoch ranges shard ``shard`` reads this epoch, in order."""
        if self.balanced:
            order = list(range(len(self.chunks)))
            if self.shuffle:
                order = np.random.default_rng([self.seed, self.epoch]).permutation(
                    len(self.chunks)).tolist()
            return balanced_shard([self.chunks[i] for i in order], self.n_shards, shard,
                                  self.per_shard)
        recs = whole_shards(self.n_epochs, self.n_shards)[shard]
        return [EpochRange(r, 0, self.n_epochs[r]) for r in recs if self.n_epochs[r] > 0]

    def padding(self, shard: int) -> int:
        """Evaluation with several ranks: the padding samples shard ``shard`` appends.

        Under DDP every forward pass of a rank is a collective (DDP broadcasts the module's
        buffers), so every rank must run the same number of evaluation batches. Ranks whose
        recordings give fewer batches than the busiest rank's get padding samples
        (:meth:`padding_sample`: unlabelled, ``recording = -1``) from their last worker: first
        to fill its last, partial batch, then whole batches. No padding with one rank or in
        training (balanced shards are equal already).
        """
        if self.balanced or self.world_size == 1:
            return 0
        workers = max(1, self.num_workers)
        bs = self.batch_size
        shards = whole_shards(self.n_epochs, self.n_shards)
        counts = [sum(self.n_epochs[r] for r in recs) for recs in shards]
        batches = [sum(-(-counts[r * workers + w] // bs) for w in range(workers))
                   for r in range(self.world_size)]
        rank, worker = divmod(shard, workers)
        missing = max(batches) - batches[rank]
        if worker != workers - 1 or missing == 0:
            return 0
        return (-counts[shard]) % bs + missing * bs

    def padding_sample(self) -> dict[str, torch.Tensor]:
        """A sample that carries nothing: zero counts, unlabelled, ``recording = epoch = -1``
        (every metric and loss skips it)."""
        width, height = self.sensor_size
        nan2, nan4 = torch.full((2,), float("nan"), dtype=torch.float64), \
            torch.full((4,), float("nan"), dtype=torch.float64)
        out = {"counts": torch.zeros(1, height, width, dtype=torch.int16),
               "velocity": torch.zeros(2, dtype=torch.float64),
               "depth": torch.zeros(1, height, width, dtype=torch.float32),
               "has_depth": torch.tensor(False), "center": nan2, "box": nan4,
               "visible": torch.tensor(False), "labelled": torch.tensor(False),
               "mask": torch.zeros(1, height, width, dtype=torch.bool),
               "recording": torch.tensor(-1), "epoch": torch.tensor(-1),
               "t_start_us": torch.tensor(-1), "t_end_us": torch.tensor(-1)}
        if self.frames:
            sizes = [i.frame_size for i in self.infos if i.frame_size is not None]
            w, h = self.frame_size or (sizes[0] if sizes else self.sensor_size)
            out.update({"frame": torch.zeros(3, h, w, dtype=torch.uint8),
                        "frame_index": torch.tensor(-1), "frame_t_us": torch.tensor(-1),
                        "frame_box": nan4.clone(), "frame_visible": torch.tensor(False)})
        return out

    def _shard(self) -> int:
        info = get_worker_info()
        workers, worker = (1, 0) if info is None else (info.num_workers, info.id)
        if max(1, self.num_workers) != workers:
            raise ValueError(f"RecordingEpochs was built for num_workers={self.num_workers} but "
                             f"runs with {workers} worker(s)")
        return self.rank * workers + worker

    # ---- reading ----------------------------------------------------------------------------

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        shard = self._shard()
        samples = self._samples(self.shard_ranges(shard))
        if self.balanced and self.shuffle and self.shuffle_buffer > 1:
            samples = _shuffled(samples, self.shuffle_buffer,
                                np.random.default_rng([self.seed, self.epoch, shard, 1]))
        yield from samples
        pad = self.padding(shard)
        if pad:
            blank = self.padding_sample()
            for _ in range(pad):
                yield blank

    def _samples(self, ranges: Sequence[EpochRange]) -> Iterator[dict[str, torch.Tensor]]:
        opened: OrderedDict[int, _OpenRecording] = OrderedDict()
        try:
            for rng in ranges:
                state = opened.get(rng.recording)
                if state is None:
                    state = _OpenRecording(self.infos[rng.recording].path, self.verify)
                    opened[rng.recording] = state
                    while len(opened) > self.max_open_recordings:
                        opened.popitem(last=False)[1].close()
                else:
                    opened.move_to_end(rng.recording)
                yield from self._read_range(rng, state)
        finally:
            for state in opened.values():
                state.close()

    def _read_range(self, rng: EpochRange, state: _OpenRecording
                    ) -> Iterator[dict[str, torch.Tensor]]:
        info = self.infos[rng.recording]
        rec = state.rec
        width, height = info.sensor_size
        e = self.epoch_us
        t0 = info.t_start_us + rng.first * e
        t1 = info.t_start_us + (rng.first + rng.count) * e - 1
        gt = rec.ground_truth
        for k, ep in enumerate(rec.iter_epochs(e, t0, t1)):
            events = ep.events
            if self.polarity == "on":
                events = events[events["p"] == 1]
            elif self.polarity == "off":
                events = events[events["p"] == 0]
            counts = np.minimum(count_frame(events, (width, height)), _COUNT_MAX)
            if state.velocity is not None:
                v = state.velocity.values[state.velocity.index_at(ep.t_start_us)]
                velocity = (float(v[0]), float(v[1]))
            else:
                velocity = (0.0, 0.0)
            if rec.depth is not None:
                i = rec.depth.index_at(ep.t_start_us)
                if i != state.depth_idx:
                    state.depth = torch.from_numpy(
                        np.asarray(rec.depth.values[i], dtype=np.float32).copy())[None]
                    state.depth_idx = i
                depth = state.depth
            else:
                depth = torch.zeros(1, height, width, dtype=torch.float32)
            labelled = gt is not None and bool(gt.is_labelled(ep.t_end_us))
            if labelled:
                truth = gt.at(ep.t_end_us)
                visible = bool(truth.visible)
                center = np.asarray(truth.center, dtype=np.float64)
                box = np.asarray(truth.box, dtype=np.float64)
            else:
                visible = False
                center = np.full(2, np.nan)
                box = np.full(4, np.nan)
            if not visible:
                center, box = np.full(2, np.nan), np.full(4, np.nan)
            mask = box_mask(box, height, width, self.mask_margin_px)
            sample = {
                "counts": torch.from_numpy(counts.astype(np.int16))[None],
                "velocity": torch.tensor(velocity, dtype=torch.float64),
                "depth": depth,
                "has_depth": torch.tensor(rec.depth is not None),
                "center": torch.from_numpy(center),
                "box": torch.from_numpy(box),
                "visible": torch.tensor(visible),
                "labelled": torch.tensor(labelled),
                "mask": torch.from_numpy(mask)[None],
                "recording": torch.tensor(self.ids[rng.recording], dtype=torch.int64),
                "epoch": torch.tensor(rng.first + k, dtype=torch.int64),
                "t_start_us": torch.tensor(ep.t_start_us, dtype=torch.int64),
                "t_end_us": torch.tensor(ep.t_end_us, dtype=torch.int64),
            }
            if self.frames:
                sample.update(self._frame(state, ep.t_start_us))
            yield sample

    def _frame(self, state: _OpenRecording, t_us: int) -> dict[str, torch.Tensor]:
        rec = state.rec
        if rec.frames is None:
            w, h = self.frame_size or self.sensor_size
            return {"frame": torch.zeros(3, h, w, dtype=torch.uint8),
                    "frame_index": torch.tensor(-1), "frame_t_us": torch.tensor(-1),
                    "frame_box": torch.full((4,), float("nan"), dtype=torch.float64),
                    "frame_visible": torch.tensor(False)}
        i = rec.frames.index_at(t_us)
        if state.frame_key != i:
            rgb = np.asarray(rec.frames.values[i])
            h0, w0 = rgb.shape[:2]
            scale = (1.0, 1.0)
            if self.frame_size is not None and self.frame_size != (w0, h0):
                w1, h1 = self.frame_size
                scale = (w1 / w0, h1 / h0)
                interp = cv2.INTER_AREA if scale[0] * scale[1] < 1 else cv2.INTER_LINEAR
                rgb = cv2.resize(rgb, (w1, h1), interpolation=interp)
            frame_t = int(rec.frames.t_us[i])
            gt = rec.ground_truth
            box = np.full(4, np.nan)
            visible = False
            if gt is not None and bool(gt.is_labelled(frame_t)):
                truth = gt.at(frame_t)
                if truth.visible and np.all(np.isfinite(truth.box)):
                    visible = True
                    # the box in the frame's pixels: the sensor and the RGB camera are aligned
                    # and share the image size in the project's recordings; scale otherwise
                    sw, sh = w0 / self.sensor_size[0], h0 / self.sensor_size[1]
                    x, y, w, h = truth.box
                    box = np.array([x * sw * scale[0], y * sh * scale[1],
                                    (x + w) * sw * scale[0], (y + h) * sh * scale[1]])
            state.frame_key = i
            state.frame = {
                "frame": torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).clone(),
                "frame_index": torch.tensor(i, dtype=torch.int64),
                "frame_t_us": torch.tensor(frame_t, dtype=torch.int64),
                "frame_box": torch.from_numpy(box),
                "frame_visible": torch.tensor(visible),
            }
        return state.frame


def _shuffled(samples: Iterator, size: int, rng: np.random.Generator) -> Iterator:
    """A seeded shuffle buffer: holds ``size`` samples, yields a random one as each new one
    arrives, then the rest in random order."""
    buf: list = []
    for s in samples:
        if len(buf) < size:
            buf.append(s)
            continue
        i = int(rng.integers(size))
        buf[i], s = s, buf[i]
        yield s
    for i in rng.permutation(len(buf)):
        yield buf[int(i)]


class _EpochLoader(DataLoader):
    """A DataLoader that tells its :class:`RecordingEpochs` the training epoch when iterated
    (Lightning's ``set_epoch`` only reaches samplers, and an IterableDataset has none)."""

    def __init__(self, dataset: RecordingEpochs, epoch_fn: Callable[[], int], **kwargs):
        super().__init__(dataset, **kwargs)
        self._epoch_fn = epoch_fn

    def __iter__(self):
        self.dataset.set_epoch(self._epoch_fn())
        return super().__iter__()


# ---- the data module ----------------------------------------------------------------------


class RecordingDataModule(L.LightningDataModule):
    """Event recordings → per-epoch samples for :class:`~spikefuse.lit.FilterModule` and
    :class:`~spikefuse.lit.SpikeFuseModule` (see the module notes).

    Args:
        recordings: recording paths, globs or folders (:func:`resolve_recordings`): the
            training recordings, minus the validation share when ``val_recordings`` is not
            given.
        val_recordings: explicit validation recordings (then every ``recordings`` entry
            trains).
        test_recordings: test recordings (default: the validation ones).
        val_fraction: share of ``recordings`` held out for validation when
            ``val_recordings`` is not given, by recording.
        split_seed: seed of that split.
        epoch_us: the SNN epoch τ in µs (must equal the filter's).
        batch_size: training samples (epochs) per batch.
        eval_batch_size: validation/test batch size (default ``batch_size``).
        num_workers: DataLoader workers per process.
        chunk_epochs: training chunk length (epochs) for shuffling and balancing; ``None``
            keeps recordings whole.
        shuffle: reshuffle the training chunks every epoch and use the shuffle buffer.
        shuffle_buffer: training samples held for shuffling (memory: about
            ``7·H·W`` bytes each, plus the frame).
        seed: seed of the chunk order and the shuffle buffer.
        max_epochs_per_recording: use only the first epochs of each recording (quick runs).
        polarity: ``"both"``, ``"on"`` or ``"off"``: which events are counted.
        mask_margin_px: the prey mask is the ground-truth box grown by this (px).
        frames: add the synchronized RGB frame (for the joint module).
        frame_size: ``(W, H)`` to resize frames to; ``None`` keeps their size.
        persistent_workers: keep the workers between epochs.
        pin_memory: pin batches (for a GPU).
        verify: check each HDF5 file in a separate process once in ``setup``
            (:func:`~spikefuse.events.hdf5.read_hdf5`); workers then open them unchecked.

    Raises:
        ValueError: at ``setup`` for missing recordings, recordings of different sensor
            sizes, or no training recording.
    """

    def __init__(
        self,
        recordings: list[str] | str | None = None,
        val_recordings: list[str] | str | None = None,
        test_recordings: list[str] | str | None = None,
        val_fraction: float = 0.25,
        split_seed: int = 0,
        epoch_us: int = DEFAULT_EPOCH_US,
        batch_size: int = 16,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        chunk_epochs: int | None = 128,
        shuffle: bool = True,
        shuffle_buffer: int = 64,
        seed: int = 0,
        max_epochs_per_recording: int | None = None,
        polarity: str = "both",
        mask_margin_px: float = 0.0,
        frames: bool = False,
        frame_size: tuple[int, int] | None = None,
        persistent_workers: bool = False,
        pin_memory: bool = False,
        verify: bool = True,
    ) -> None:
        super().__init__()
        if polarity not in POLARITIES:
            raise ValueError(f"polarity must be one of {POLARITIES}; got {polarity!r}")
        if not 0 <= val_fraction < 1:
            raise ValueError(f"val_fraction must be in [0, 1); got {val_fraction!r}")
        for name, v in (("batch_size", batch_size), ("epoch_us", epoch_us)):
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer; got {v!r}")
        if int(num_workers) != num_workers or num_workers < 0:
            raise ValueError(f"num_workers must be an integer ≥ 0; got {num_workers!r}")
        self.save_hyperparameters()
        self.recordings: list[RecordingInfo] = []
        self.splits: dict[str, list[int]] = {}

    @property
    def sensor_size(self) -> tuple[int, int] | None:
        """``(W, H)`` of the recordings (after ``setup``)."""
        return self.recordings[0].sensor_size if self.recordings else None

    def setup(self, stage: str | None = None) -> None:
        if self.recordings:
            return
        hp = self.hparams
        given = resolve_recordings(hp.recordings)
        if hp.val_recordings is not None:
            train, val = given, resolve_recordings(hp.val_recordings)
        else:
            train, val = split_recordings(given, hp.val_fraction, hp.split_seed)
        test = resolve_recordings(hp.test_recordings) if hp.test_recordings is not None else val
        paths: list[str] = []
        for p in (*train, *val, *test):
            if p not in paths:
                paths.append(p)
        self.recordings = [recording_info(p, hp.epoch_us, hp.verify) for p in paths]
        sizes = {i.sensor_size for i in self.recordings}
        if len(sizes) > 1:
            raise ValueError("recordings of different sensor sizes (W, H): " + ", ".join(
                f"{i.path} {i.sensor_size}" for i in self.recordings))
        index = {p: i for i, p in enumerate(paths)}
        self.splits = {"train": [index[p] for p in train], "val": [index[p] for p in val],
                       "test": [index[p] for p in test]}
        if stage in (None, "fit") and not train:
            raise ValueError("RecordingDataModule needs at least one training recording")

    def _rank(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            return 0, 1
        return int(trainer.global_rank), int(trainer.world_size)

    def _current_epoch(self) -> int:
        trainer = getattr(self, "trainer", None)
        return int(trainer.current_epoch) if trainer is not None else 0

    def dataset(self, split: str) -> RecordingEpochs:
        """The :class:`RecordingEpochs` of ``"train"``, ``"val"`` or ``"test"`` for this rank."""
        if not self.recordings:
            self.setup()
        hp = self.hparams
        rank, world = self._rank()
        train = split == "train"
        return RecordingEpochs(
            [self.recordings[i] for i in self.splits[split]], ids=self.splits[split],
            epoch_us=hp.epoch_us,
            balanced=train,
            batch_size=hp.batch_size if train else (hp.eval_batch_size or hp.batch_size),
            num_workers=hp.num_workers, rank=rank, world_size=world,
            chunk_epochs=hp.chunk_epochs, shuffle=hp.shuffle and train,
            shuffle_buffer=hp.shuffle_buffer if train else 0, seed=hp.seed,
            max_epochs_per_recording=hp.max_epochs_per_recording, polarity=hp.polarity,
            mask_margin_px=hp.mask_margin_px, frames=hp.frames,
            frame_size=tuple(hp.frame_size) if hp.frame_size is not None else None,
            verify=False)

    def _loader(self, split: str) -> DataLoader | list:
        if not self.recordings:
            self.setup()
        if not self.splits.get(split):
            return []
        hp = self.hparams
        ds = self.dataset(split)
        workers = int(hp.num_workers)
        return _EpochLoader(ds, self._current_epoch, batch_size=ds.batch_size,
                            num_workers=workers, pin_memory=hp.pin_memory,
                            persistent_workers=hp.persistent_workers and workers > 0)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train")

    def val_dataloader(self) -> DataLoader | list:
        return self._loader("val")

    def test_dataloader(self) -> DataLoader | list:
        return self._loader("test")

    def state_dict(self) -> dict[str, Any]:
        return {"recordings": [i.path for i in self.recordings]}


__all__ = ["EpochRange", "RecordingDataModule", "RecordingEpochs", "RecordingInfo",
           "balanced_shard", "box_mask", "chunk_ranges", "count_epochs", "recording_info",
           "resolve_recordings", "split_recordings", "whole_shards"]
