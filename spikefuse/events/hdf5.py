"""The project's HDF5 recording format, and DSEC-style HDF5 event files.

One file holds a whole :class:`~spikefuse.events.recording.Recording`; the events are chunked,
compressed and indexed by time so a long recording streams epoch by epoch in bounded memory.

Layout (format ``"spikefuse-recording"``, version 1; every time is int64 µs)::

    /                      attrs: format, version, sensor_width, sensor_height (px)
    /provenance            attrs: one string per key (source file, device, generator, seed …)
    /events/t              int64 µs, non-decreasing      } chunked (``chunk_events``),
    /events/x, /events/y   uint16 px (column, row)        } compressed, resizable (N,)
    /events/p              int8, 1 = ON, 0 = OFF          }
    /events/index          int64 (K,): index of the first event with
                           ``t >= t_index0_us + k·index_us``; the last entry is N.
                           attrs: index_us, t_index0_us (like DSEC's ``ms_to_idx``)
    /imu/{t_us, gyro, accel}           gyro rad/s (N, 3), accel m/s² (N, 3), accel optional
    /self_velocity/{t_us, v}           (v_h, v_v) px/s, (N, 2) float64
    /linear_velocity/{t_us, v}         the camera's own (T_x, T_y, T_z) m/s, camera axes
                                       (x right, y down, z forward), (N, 3) float64; optional
                                       (files without it read as ``linear_velocity=None``)
    /depth/{t_us, values}              metres, (N, H, W) float32, one map per chunk
    /frames/{t_us, rgb}                (N, H_f, W_f, 3) uint8, one frame per chunk — or, instead
                                       of ``rgb``, attrs ``frames_video`` on ``/frames`` (a video
                                       path relative to the HDF5 file's folder) and
                                       ``frames_video_start`` (its frame that is frame 0)
    /ground_truth/{t_us, center, box, visible, distance_m}
                                       (N, 2) px, (N, 4) px (x, y, w, h), (N,) bool, (N,) m;
                                       attr ``labelled_until_us`` when the labels stop early
    /camera                attrs: fx, fy, cx, cy (px), width, height (px), distortion (OpenCV)

Compression: Blosc-LZ4 with byte shuffle (through ``hdf5plugin``, the filter DSEC uses) by
default, chosen by measurement on the project's 2-core machine (10 M uniform-random events at
640×480, ``eval/bench_events.py``, machine shared with other jobs): 4.4 B/event, streaming
``iter_epochs`` ≈41 M events/s wall and writes ≈18 M events/s. ``compression="gzip"`` (level 1 +
shuffle) gives 3.3 B/event and files any plain HDF5 tool reads without plugins, but streams at
only ≈15–18 M events/s (HDF5's zlib decoding is the ceiling); ``"lzf"`` (4.4 B/event with shuffle,
≈14 M events/s) and ``None`` (13.4 B/event, ≈90 M events/s) are there too. Readers of Blosc files
outside spikefuse need ``import hdf5plugin`` before opening them.

DSEC-style files (``events/{x, y, t, p}``, optional ``ms_to_idx`` and ``t_offset``, no
``format`` attribute) are read by the same lazy :class:`Hdf5EventSource`.

Every malformed file — not HDF5, truncated, empty, missing or mistyped datasets, mismatched
lengths, decreasing timestamps, coordinates outside the sensor — raises :class:`ValueError`
naming the file and the problem.

Writing is :mod:`spikefuse.events.hdf5_writer`'s; the isolated check every file gets before
this process opens it is :mod:`spikefuse.events.hdf5_check`'s.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numba
import numpy as np

from spikefuse.events.epochs import Epoch
from spikefuse.events.hdf5_check import _VERIFIER, DEFAULT_VERIFY_TIMEOUT_S
from spikefuse.events.recording import (
    CameraIntrinsics,
    GroundTruth,
    ImuData,
    Recording,
)
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import (
    DEFAULT_EPOCH_US,
    EVENT_DTYPE,
    check_sensor_size,
    empty_events,
)

FORMAT_NAME = "spikefuse-recording"
"""Value of the root ``format`` attribute of the project's files."""
FORMAT_VERSION = 1
"""Layout version written; readers refuse newer versions."""
DEFAULT_CHUNK_EVENTS = 1 << 18
"""Events per chunk of each ``/events`` dataset (2 MiB of ``t``)."""
DEFAULT_COMPRESSION = "blosc-lz4"
"""Default filter for every bulk dataset (see the module docstring for the measurements)."""
DEFAULT_GZIP_LEVEL = 1
DEFAULT_INDEX_US = 1000
"""Time-index bin in µs (1 ms, like DSEC's ``ms_to_idx``)."""
DEFAULT_BLOCK_EVENTS = 1 << 20
"""Events read from disk at a time when streaming (≈13 MiB in memory)."""
_CACHE_CHUNKS = 1.25
"""Default HDF5 chunk cache of each event dataset when reading, in chunks: one chunk is kept, so
successive small ``read_time`` calls decompress each chunk once (≈15× faster than no cache),
while streaming stays lean (a larger cache only costs memory there)."""
DEFAULT_CONVERT_BLOCK_US = 100_000
"""Time window (µs) in which non-HDF5 event sources are copied."""
DSEC_SENSOR_SIZE = (640, 480)
"""Sensor size (W, H) assumed for DSEC-style files that do not state one."""

_MAX_INDEX_ENTRIES = 1 << 31
_INDEX_FLUSH_ENTRIES = 1 << 16
_SEARCH_WINDOW = 1 << 16
_SUB_BLOCK_EVENTS = 1 << 18
_INDEX_PAGE = 4096
_EPOCH_BATCH = 1 << 16
_COMPRESSIONS = ("blosc-lz4", "gzip", "lzf", None)
_EVENT_FIELD_DTYPES = {"t": np.int64, "x": np.uint16, "y": np.uint16, "p": np.int8}


# ---------------------------------------------------------------------------------------------
# errors


@contextmanager
def _guard(path, what: str):
    """Turns any exception raised by h5py (OSError, KeyError, TypeError, RuntimeError …) into a
    ValueError naming ``path`` and ``what`` was being read."""
    try:
        yield
    except ValueError as exc:
        if str(exc).startswith(f"{path}:"):
            raise
        raise ValueError(f"{path}: {what}: {exc}") from exc
    except Exception as exc:  # h5py surfaces corrupt files as many exception types
        hint = ""
        if "filter" in str(exc).lower():
            hint = (
                " (the file needs an HDF5 compression filter this installation lacks; DSEC's "
                "Blosc-compressed files need the hdf5plugin package)"
            )
        raise ValueError(f"{path}: {what}: {type(exc).__name__}: {exc}{hint}") from exc


def _decode(value) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray) and value.shape == ():
        return _decode(value[()])
    return str(value)


_NO_TIME = np.iinfo(np.int64).min


@numba.njit(cache=True, nogil=True)
def _pack_checked(t, x, y, p, out, prev_t, width, height, strict):  # pragma: no cover - jitted
    """Packs raw event fields into the structured ``out`` while validating them, in one pass.

    Returns:
        ``(-1, 0)`` when every event is valid, else ``(j, code)`` for the first bad event ``j``:
        1 time decreases, 2 x outside ``[0, width)``, 3 y outside ``[0, height)``, 4 polarity
        not 0/1 (``strict``; otherwise ``p > 0`` is ON).
    """
    last = prev_t
    for i in range(t.shape[0]):
        ti = t[i]
        if ti < last:
            return i, 1
        last = ti
        xi = x[i]
        if xi < 0 or xi >= width:
            return i, 2
        yi = y[i]
        if yi < 0 or yi >= height:
            return i, 3
        pi = p[i]
        if strict:
            if pi < 0 or pi > 1:
                return i, 4
        else:
            pi = 1 if pi > 0 else 0
        out[i].t = ti
        out[i].x = xi
        out[i].y = yi
        out[i].p = pi
    return -1, 0


def _check_positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")
    return int(value)


def _check_epoch_us(epoch_us) -> int:
    if isinstance(epoch_us, bool) or int(epoch_us) != epoch_us or epoch_us <= 0:
        raise ValueError(f"epoch_us must be a positive integer number of µs; got {epoch_us!r}")
    return int(epoch_us)


# ---------------------------------------------------------------------------------------------
# lazy array-likes


class Hdf5Array:
    """A lazy, read-only view of an HDF5 dataset for :class:`SampleHoldSeries` values.

    Indexing reads from disk; a read error (a corrupt chunk, a closed file) raises
    :class:`ValueError` naming the file instead of an h5py exception.

    Attributes:
        dataset: the underlying ``h5py.Dataset``.
        shape: dataset shape, e.g. ``(N, H, W)`` for depth.
        dtype: dataset dtype.
    """

    def __init__(self, dataset: h5py.Dataset, path: str | Path, name: str):
        self.dataset = dataset
        self.shape = tuple(dataset.shape)
        self.dtype = dataset.dtype
        self._path = path
        self._name = name

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key) -> np.ndarray:
        with _guard(self._path, f"reading {self._name}"):
            return self.dataset[key]

    def __array__(self, dtype=None, copy=None):
        arr = self[()]
        return arr if dtype is None else arr.astype(dtype)

    def __repr__(self) -> str:
        return f"Hdf5Array({self._name!r}, shape={self.shape}, dtype={self.dtype})"


# ---------------------------------------------------------------------------------------------
# the on-disk event source


class Hdf5EventSource:
    """Events of an HDF5 file, read lazily: an :class:`~spikefuse.events.recording.EventSource`.

    Made by :func:`read_hdf5` (for the project's format and DSEC-style files). Time lookups use
    the file's time index (if any) to bound a window, bisect on disk while the window is large,
    then ``searchsorted`` inside it; the window's edges are checked against the timestamps, so a
    corrupt index raises instead of returning wrong events. Every block read is validated:
    non-decreasing timestamps (also across block boundaries), coordinates inside the sensor and
    polarity 0/1 — the checks of :func:`~spikefuse.events.types.validate_events` — in the same
    compiled pass that packs the raw field arrays into the event array (a third of the cost of
    packing and checking with numpy). Not thread-safe; not picklable (h5py handles).

    Args:
        t, x, y, p: the four 1-D event datasets (same length).
        path: the file, for messages.
        sensor_size: ``(W, H)`` in px.
        index: the time-index dataset, or ``None`` (then lookups bisect the timestamps).
        index_us: index bin in µs.
        t_index0_us: time of index entry 0 in µs (absolute, offset included).
        t_offset_us: added to every stored timestamp (DSEC's ``t_offset``); 0 for the project's
            format.
        strict_dtypes: require the project's field dtypes (int64/uint16/uint16/int8) and
            polarity 0/1; otherwise any integer fields are converted and polarity ``p > 0`` is
            ON (DSEC).
        block_events: events read from disk at a time when streaming.
    """

    def __init__(
        self,
        t: h5py.Dataset,
        x: h5py.Dataset,
        y: h5py.Dataset,
        p: h5py.Dataset,
        *,
        path: str | Path,
        sensor_size: tuple[int, int],
        index: h5py.Dataset | None = None,
        index_us: int | None = None,
        t_index0_us: int | None = None,
        t_offset_us: int = 0,
        strict_dtypes: bool = True,
        block_events: int = DEFAULT_BLOCK_EVENTS,
    ):
        self.path = path
        self.sensor_size = check_sensor_size(sensor_size)
        self.block_events = _check_positive_int(block_events, "block_events")
        self._ds = {"t": t, "x": x, "y": y, "p": p}
        self._strict = bool(strict_dtypes)
        self._t_offset = int(t_offset_us)
        n = None
        for name, ds in self._ds.items():
            if not isinstance(ds, h5py.Dataset):
                raise ValueError(f"{path}: events/{name} is not a dataset")
            if ds.ndim != 1:
                raise ValueError(f"{path}: events/{name} must be 1-D; has shape {ds.shape}")
            kind, size = ds.dtype.kind, ds.dtype.itemsize
            want = np.dtype(_EVENT_FIELD_DTYPES[name])
            if self._strict and (kind != want.kind or size != want.itemsize):
                raise ValueError(
                    f"{path}: events/{name} has dtype {ds.dtype}; expected {want.name}"
                )
            if kind not in "iu":
                raise ValueError(
                    f"{path}: events/{name} has dtype {ds.dtype}; expected integers"
                )
            if n is None:
                n = ds.shape[0]
            elif ds.shape[0] != n:
                raise ValueError(
                    f"{path}: event datasets differ in length: events/t has {n}, "
                    f"events/{name} has {ds.shape[0]}"
                )
        self._n = int(n)
        chunks = t.chunks
        self._chunk = int(chunks[0]) if chunks else 0
        self._index = None
        if index is not None:
            if not isinstance(index, h5py.Dataset) or index.ndim != 1:
                raise ValueError(f"{path}: the time index must be a 1-D dataset")
            if index.dtype.kind not in "iu":
                raise ValueError(
                    f"{path}: the time index has dtype {index.dtype}; expected integers"
                )
            if index_us is None or t_index0_us is None:
                raise ValueError(f"{path}: the time index lacks index_us / t_index0_us")
            self._index = index
            self._index_len = int(index.shape[0])
            self._index_page: tuple[int, np.ndarray] = (-1, np.zeros(0, dtype=np.int64))
            self._index_us = _check_positive_int(index_us, f"{path}: index_us")
            self._t_index0 = int(t_index0_us)
        self._t_first: int | None = None
        self._t_last: int | None = None
        if self._n:
            first = self._read_t(0, 1)
            last = self._read_t(self._n - 1, self._n)
            self._t_first, self._t_last = int(first[0]), int(last[0])
            if self._t_last < self._t_first:
                raise ValueError(
                    f"{path}: timestamps decrease: the last event (t={self._t_last} µs) is "
                    f"before the first (t={self._t_first} µs)"
                )

    # -- EventSource ---------------------------------------------------------------------------

    @property
    def num_events(self) -> int:
        return self._n

    @property
    def t_first_us(self) -> int | None:
        return self._t_first

    @property
    def t_last_us(self) -> int | None:
        return self._t_last

    def read_time(self, t0_us: int, t1_us: int) -> np.ndarray:
        """Events with ``t0_us ≤ t < t1_us`` (µs), read from disk and validated.

        Returns:
            A new :data:`~spikefuse.events.types.EVENT_DTYPE` array.

        Raises:
            ValueError: when the file is corrupt in the part read.
        """
        t0_us, t1_us = int(t0_us), int(t1_us)
        if t1_us <= t0_us or self._n == 0:
            return empty_events(0)
        lo0, hi0 = self._bounds(t0_us)
        lo1, hi1 = self._bounds(t1_us)
        if (
            hi0 - lo0 > _SEARCH_WINDOW
            or hi1 - lo1 > _SEARCH_WINDOW
            or hi1 - lo0 > self.block_events
        ):
            # loose bounds (no index, a crowded bin) or a long span: bisect, read by blocks
            return self.read_range(self.index_of(t0_us), self.index_of(t1_us))
        # tight bounds: one read of t covers both lookups and the events themselves
        a, b = max(lo0 - 1, 0), min(hi1 + 1, self._n)
        w = self._read_t(a, b) if b > a else np.zeros(0, dtype=np.int64)
        if (
            w.size == 0
            or (lo0 > 0 and not w[0] < t0_us)
            or (hi1 < self._n and not w[hi1 - a] >= t1_us)
            or np.any(w[1:] < w[:-1])
        ):
            raise ValueError(
                f"{self.path}: timestamps decrease or the time index is inconsistent between "
                f"events {a} and {b} (reading t={t0_us}…{t1_us} µs)"
            )
        j0 = int(np.searchsorted(w, t0_us, side="left"))
        j1 = int(np.searchsorted(w, t1_us, side="left"))
        out = np.empty(j1 - j0, dtype=EVENT_DTYPE)
        if j1 > j0:
            self._fill(out, a + j0, a + j1, None, t=w[j0:j1])
        return out

    def read_all(self) -> np.ndarray:
        """Every event, in memory (``13·N`` bytes), validated."""
        return self.read_range(0, self._n)

    def iter_epochs(
        self,
        epoch_us: int = DEFAULT_EPOCH_US,
        t_start_us: int | None = None,
        t_end_us: int | None = None,
    ) -> Iterator[Epoch]:
        """Yields consecutive epochs, empty ones included, reading in bounded blocks.

        Same epochs as :func:`spikefuse.events.epochs.iter_epochs` on the whole array: epoch
        ``k`` covers ``[t_start + k·epoch_us, t_start + (k+1)·epoch_us)`` and the last epoch
        contains ``t_end_us``. Memory holds one block of ``block_events`` events plus the
        events of the epoch being assembled (more only when one epoch outgrows a block).

        Args:
            epoch_us: epoch duration (µs).
            t_start_us: start of epoch 0 (µs); the first event's time when ``None``.
            t_end_us: last µs to cover (inclusive); the last event's time when ``None``.

        Returns:
            An iterator of :class:`~spikefuse.events.epochs.Epoch`; each ``events`` is a view into
            the block in memory (keeping it alive while referenced).

        Raises:
            ValueError: on a bad ``epoch_us`` (at once) or a corrupt block (when reached).
        """
        epoch_us = _check_epoch_us(epoch_us)
        if t_start_us is None or t_end_us is None:
            if self._n == 0:
                return iter(())
            t_start_us = self._t_first if t_start_us is None else t_start_us
            t_end_us = self._t_last if t_end_us is None else t_end_us
        t_start_us, t_end_us = int(t_start_us), int(t_end_us)
        if t_end_us < t_start_us:
            return iter(())
        n_epochs = (t_end_us - t_start_us) // epoch_us + 1
        return self._epochs(epoch_us, t_start_us, n_epochs)

    # -- more than the protocol ----------------------------------------------------------------

    def index_of(self, t_us: int) -> int:
        """Index of the first event with ``t ≥ t_us`` (µs); ``num_events`` when none.

        Raises:
            ValueError: when the time index or the timestamps around the answer are corrupt.
        """
        t_us = int(t_us)
        if self._n == 0 or t_us <= self._t_first:
            return 0
        if t_us > self._t_last:
            return self._n
        lo, hi = self._bounds(t_us)  # 1 ≤ lo ≤ hi ≤ n − 1, checked below
        while hi - lo > _SEARCH_WINDOW:
            mid = (lo + hi) // 2
            if int(self._read_t(mid, mid + 1)[0]) < t_us:
                lo = mid + 1
            else:
                hi = mid
        w = self._read_t(lo - 1, hi + 1)
        if not (w[0] < t_us <= w[-1]) or np.any(w[1:] < w[:-1]):
            raise ValueError(
                f"{self.path}: timestamps decrease or the time index is inconsistent near event "
                f"{lo - 1} (looking up t={t_us} µs)"
            )
        return lo - 1 + int(np.searchsorted(w, t_us, side="left"))

    def read_range(self, i0: int, i1: int) -> np.ndarray:
        """Events ``i0 … i1−1`` by position, validated (and checked against event ``i0−1``).

        Returns:
            A new :data:`~spikefuse.events.types.EVENT_DTYPE` array of ``max(0, i1 − i0)``
            events.
        """
        i0, i1 = max(int(i0), 0), min(int(i1), self._n)
        if i1 <= i0:
            return empty_events(0)
        prev = int(self._read_t(i0 - 1, i0)[0]) if i0 > 0 else None
        out = np.empty(i1 - i0, dtype=EVENT_DTYPE)
        self._read_into(out, i0, i1, prev)
        return out

    def iter_blocks(self, i0: int = 0, i1: int | None = None) -> Iterator[np.ndarray]:
        """Yields events ``i0 … i1−1`` in validated blocks of at most ``block_events``, aligned
        to the file's chunks (each chunk is decompressed once)."""
        i1 = self._n if i1 is None else min(int(i1), self._n)
        i0 = max(int(i0), 0)
        return (block for block, _ in self._blocks(i0, i1))

    def __repr__(self) -> str:
        return (
            f"Hdf5EventSource({str(self.path)!r}, events={self._n}, "
            f"sensor_size={self.sensor_size})"
        )

    # -- internals -----------------------------------------------------------------------------

    def _read_t(self, i0: int, i1: int) -> np.ndarray:
        with _guard(self.path, f"reading events/t[{i0}:{i1}]"):
            t = self._ds["t"][i0:i1]
        return self._to_time(t, i0)

    def _to_time(self, t: np.ndarray, i0: int) -> np.ndarray:
        if t.dtype == np.int64 and self._t_offset == 0:
            return t
        if t.dtype.kind == "u" and t.dtype.itemsize == 8 and t.size and t.max() > 2**62:
            raise ValueError(f"{self.path}: events/t near event {i0} overflows int64 µs")
        t = t.astype(np.int64)
        if self._t_offset:
            t += self._t_offset
        return t

    def _bounds(self, t_us: int) -> tuple[int, int]:
        """``[lo, hi]`` holding the first event with ``t ≥ t_us`` (from the first and last
        times and the time index); ``lo == hi`` is the answer itself.

        Raises:
            ValueError: when the index contradicts itself.
        """
        n = self._n
        if n == 0 or t_us <= self._t_first:
            return 0, 0
        if t_us > self._t_last:
            return n, n
        lo, hi = self._index_window(t_us)
        lo, hi = max(lo, 1), min(hi, n - 1)
        if lo > hi:
            raise ValueError(
                f"{self.path}: the time index is inconsistent with the timestamps near "
                f"t={t_us} µs"
            )
        return lo, hi

    def _index_window(self, t_us: int) -> tuple[int, int]:
        """Bounds ``[lo, hi]`` on the first event with ``t ≥ t_us`` from the time index.

        Entry ``k`` is the first event with ``t ≥ T_k = t_index0 + k·index_us``; with
        ``T_k ≤ t_us < T_{k+1}`` the answer lies in ``[index[k], index[k+1]]``.
        """
        n_idx = 0 if self._index is None else self._index_len
        if n_idx == 0:
            return 0, self._n
        k = (t_us - self._t_index0) // self._index_us
        if k < 0:
            return 0, self._index_entry(0)
        if k >= n_idx - 1:
            return self._index_entry(n_idx - 1), self._n
        return self._index_entry(k), self._index_entry(k + 1)

    def _index_entry(self, k: int) -> int:
        """Entry ``k`` of the time index, read by pages of ``_INDEX_PAGE`` entries (the last
        page is kept, so successive lookups rarely touch the file)."""
        page = k // _INDEX_PAGE
        if self._index_page[0] != page:
            a = page * _INDEX_PAGE
            b = min(self._index_len, a + _INDEX_PAGE)
            with _guard(self.path, f"reading the time index [{a}:{b}]"):
                vals = np.asarray(self._index[a:b], dtype=np.int64)
            if vals.size and (vals.min() < 0 or vals.max() > self._n):
                raise ValueError(
                    f"{self.path}: the time index holds positions outside 0…{self._n} "
                    f"(entries {a}…{b - 1})"
                )
            self._index_page = (page, vals)
        return int(self._index_page[1][k - page * _INDEX_PAGE])

    def _read_field(self, name: str, i0: int, i1: int) -> np.ndarray:
        with _guard(self.path, f"reading events/{name}[{i0}:{i1}]"):
            arr = self._ds[name][i0:i1]
        if arr.shape != (i1 - i0,):
            raise ValueError(f"{self.path}: events/{name}[{i0}:{i1}] read short")
        return arr

    def _read_block(
        self,
        i0: int,
        i1: int,
        prev_t: int | None,
        head: np.ndarray | None = None,
        times: list[np.ndarray] | None = None,
    ) -> np.ndarray:
        """Reads and validates events ``i0 … i1−1``.

        Args:
            i0, i1: event positions.
            prev_t: time of event ``i0−1`` (µs) for the monotonicity check, or ``None``.
            head: events to place before the block in the returned array (the carry of an
                epoch being assembled), saving a concatenation.
            times: when given, receives the block's timestamps as contiguous int64 pieces (µs),
                for fast searches (``searchsorted`` on the packed field would copy it).

        Returns:
            A new event array, ``head`` then the block.
        """
        h = 0 if head is None else head.size
        out = np.empty(h + i1 - i0, dtype=EVENT_DTYPE)
        if h:
            out[:h] = head
        self._read_into(out[h:], i0, i1, prev_t, times)
        return out

    def _read_into(
        self,
        body: np.ndarray,
        i0: int,
        i1: int,
        prev_t: int | None,
        times: list[np.ndarray] | None = None,
    ) -> None:
        """Reads and validates events ``i0 … i1−1`` into ``body`` chunk by chunk, so the raw
        field arrays in memory stay one chunk small."""
        sub = self._chunk or _SUB_BLOCK_EVENTS
        start = i0
        while start < i1:
            stop = min(i1, (start // sub + 1) * sub)
            t = self._fill(body[start - i0 : stop - i0], start, stop, prev_t)
            prev_t = int(t[-1])
            if times is not None:
                times.append(t)
            del t
            start = stop

    def _fill(
        self, body: np.ndarray, i0: int, i1: int, prev_t: int | None, t: np.ndarray | None = None
    ) -> np.ndarray:
        """Reads events ``i0 … i1−1`` into ``body``, validating them; returns their times
        (int64 µs). ``t`` gives the times when already read (µs, offset applied)."""
        if t is None:
            t = self._to_time(self._read_field("t", i0, i1), i0)
        x = self._read_field("x", i0, i1)
        y = self._read_field("y", i0, i1)
        p = self._read_field("p", i0, i1)
        if p.dtype.kind not in "iu" or x.dtype.kind not in "iu" or y.dtype.kind not in "iu":
            raise ValueError(f"{self.path}: event fields must be integers")
        width, height = self.sensor_size
        j, code = _pack_checked(t, x, y, p, body, _NO_TIME if prev_t is None else prev_t,
                                width, height, self._strict)
        if code:
            self._raise_bad_event(i0, j, code, t, x, y, p, prev_t)
        return t

    def _raise_bad_event(self, i0, j, code, t, x, y, p, prev_t) -> None:
        path, i = self.path, i0 + j
        if code == 1:
            before = prev_t if j == 0 else int(t[j - 1])
            raise ValueError(
                f"{path}: timestamps decrease at event {i}: t={int(t[j])} µs after "
                f"t={before} µs"
            )
        if code in (2, 3):
            name, arr, limit = ("x", x, self.sensor_size[0]) if code == 2 else (
                "y", y, self.sensor_size[1])
            dim = "width" if code == 2 else "height"
            raise ValueError(
                f"{path}: event {i} has {name}={int(arr[j])} outside the sensor ({dim} "
                f"{limit}); sensor_size is {self.sensor_size}"
            )
        raise ValueError(
            f"{path}: event {i} has polarity {int(p[j])}; expected 0 (OFF) or 1 (ON)"
        )

    def _ranges(self, i0: int, i1: int) -> Iterator[tuple[int, int, bool]]:
        """Splits ``[i0, i1)`` into blocks of at most ``block_events`` aligned to the chunks."""
        step = self.block_events
        if self._chunk and step >= self._chunk:
            step -= step % self._chunk
        start = i0
        while start < i1:
            stop = min(i1, (start // step + 1) * step)
            yield start, stop, stop >= i1
            start = stop

    def _blocks(self, i0: int, i1: int) -> Iterator[tuple[np.ndarray, bool]]:
        """Validated blocks of ``[i0, i1)``, with a flag on the last one."""
        if i1 <= i0:
            return
        prev = int(self._read_t(i0 - 1, i0)[0]) if i0 > 0 else None
        for start, stop, last in self._ranges(i0, i1):
            block = self._read_block(start, stop, prev)
            prev = int(block["t"][-1])
            yield block, last

    def _epochs(self, epoch_us: int, t_start: int, n_epochs: int) -> Iterator[Epoch]:
        t_stop = t_start + n_epochs * epoch_us
        i0, i1 = self.index_of(t_start), self.index_of(t_stop)
        prev = int(self._read_t(i0 - 1, i0)[0]) if 0 < i0 < i1 else None
        k = 0
        carry: np.ndarray | None = None  # events of epoch k read so far (all in epoch k)
        pending: list[np.ndarray] = []  # whole blocks of an epoch larger than a block
        for start, stop, last in self._ranges(i0, i1):
            head = None if pending else carry
            times: list[np.ndarray] = []
            block = self._read_block(start, stop, prev, head, times)
            carry = None
            prev = int(times[-1][-1])
            if not last:
                # epochs ending at or before the last time read are complete
                k_done = min(n_epochs, (prev - t_start) // epoch_us)
                if k_done <= k:
                    pending.append(block)
                    continue
            else:
                k_done = n_epochs
            # events read earlier (carry, pending blocks) all belong to epoch k
            n_head = sum(b.size for b in pending) + (0 if head is None else head.size)
            buf = np.concatenate(pending + [block]) if pending else block
            pending = []
            del block, head
            a = k
            while a < k_done:  # in batches, so long runs of empty epochs stay cheap
                b = min(k_done, a + _EPOCH_BATCH)
                # edge position = earlier events before it (all of epoch k) + new ones before it
                ks = np.arange(a, b + 1, dtype=np.int64)
                edges = t_start + epoch_us * ks
                idx = np.where(ks > k, n_head, 0)
                for piece in times:
                    idx += np.searchsorted(piece, edges, side="left")
                if b == k_done:
                    times = []
                    # copy the remainder so the block can be freed once its epochs are dropped
                    pos = int(idx[-1])
                    carry = buf[pos:].copy() if pos < buf.size else None
                for j in range(b - a):
                    yield Epoch(a + j, int(edges[j]), int(edges[j + 1]), buf[idx[j] : idx[j + 1]])
                a = b
            k = k_done
            del buf
        # no events in [t_start, t_stop) left: the remaining epochs are empty
        empty = empty_events(0)
        for j in range(k, n_epochs):
            yield Epoch(j, t_start + j * epoch_us, t_start + (j + 1) * epoch_us, empty)


# ---------------------------------------------------------------------------------------------
# reading


def read_hdf5(
    path: str | Path,
    *,
    sensor_size: tuple[int, int] | str | None = None,
    block_events: int = DEFAULT_BLOCK_EVENTS,
    chunk_cache_bytes: int | None = None,
    verify: bool = True,
    verify_timeout_s: float = DEFAULT_VERIFY_TIMEOUT_S,
) -> Recording:
    """Opens an HDF5 recording: the project's format or a DSEC-style event file.

    The kind is decided by the root ``format`` attribute: ``"spikefuse-recording"`` is the
    project's format; a file without one that holds ``events/{x, y, t, p}`` is DSEC-style (``t``
    µs relative to ``t_offset``, optional ``ms_to_idx``; polarity ``p > 0`` is ON).

    Events stay on disk (:class:`Hdf5EventSource`); depth maps and frames stay lazy
    (:class:`Hdf5Array` or video-backed values in their
    :class:`~spikefuse.events.series.SampleHoldSeries`); IMU, self-velocity, linear velocity
    and ground truth are read into memory. Frames stored as a sibling video (``frames_video``)
    are read lazily with :class:`spikefuse.events.video.VideoFrames`; when that video is
    missing the recording is read without frames, with a warning. Close the recording (or use
    ``with``) to close the file.

    Args:
        path: the ``.h5`` file.
        sensor_size: ``(W, H)`` in px. For the project's format it must match the file when
            given. For DSEC-style files: the file's ``sensor_width``/``sensor_height`` (or
            ``width``/``height``) attributes when ``None``, else DSEC's 640×480; ``"infer"``
            scans the coordinates (one pass over the file) and uses ``max + 1`` with a warning.
        block_events: events read at a time when streaming (memory ≈ 13 B per event).
        chunk_cache_bytes: HDF5 chunk cache of each event dataset in bytes; by default room
            for one chunk (1.25 × its size). Other datasets use HDF5's default (1 MiB).
        verify: check the file in a separate process first (see the module docstring): every
            group, attribute and dataset description is read and every stored chunk decoded
            there, so a file on which libhdf5 or a filter loops forever or crashes raises
            ValueError instead of hanging or killing this process. ``False`` skips the check
            (for trusted files, e.g. in hot loops); a file changed after the check is read
            unchecked.
        verify_timeout_s: seconds the check may go without progress before the file is
            declared corrupt (progress is reported per object and per 16 MiB decoded).

    Returns:
        The :class:`~spikefuse.events.recording.Recording`; its ``closer`` closes the file.

    Raises:
        ValueError: naming the file and the problem, for any file that is missing, not HDF5,
            truncated, of another layout, or malformed — also when the checking process
            crashes or makes no progress for ``verify_timeout_s`` on it.
        RuntimeError: when the checking process cannot start (not the file's fault).
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: no such file")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not an HDF5 file")
    block_events = _check_positive_int(block_events, "block_events")
    if isinstance(verify_timeout_s, bool) or not (
        isinstance(verify_timeout_s, (int, float)) and 0 < verify_timeout_s < math.inf
    ):
        raise ValueError(
            f"verify_timeout_s must be a positive number of seconds; got {verify_timeout_s!r}"
        )
    try:  # registers Blosc, Zstd … filters (DSEC's files use Blosc) when it is installed
        import hdf5plugin  # noqa: F401
    except ImportError:
        pass
    if verify:
        _VERIFIER.check(path, float(verify_timeout_s))
    try:
        f = h5py.File(path, "r")
    except Exception as exc:
        raise ValueError(
            f"{path}: not a readable HDF5 file (empty, truncated or another format): {exc}"
        ) from exc
    closers = [f.close]
    try:
        with _guard(path, "reading the file's layout"):
            fmt = f.attrs.get("format")
            fmt = None if fmt is None else _decode(fmt)
            if fmt == FORMAT_NAME:
                rec = _read_project(f, path, sensor_size, block_events, closers,
                                    chunk_cache_bytes)
            elif fmt is None and isinstance(f.get("events"), h5py.Group):
                rec = _read_dsec(f, path, sensor_size, block_events, chunk_cache_bytes)
            elif fmt is not None:
                raise ValueError(
                    f"{path}: unknown format {fmt!r}; expected {FORMAT_NAME!r} or a DSEC-style "
                    "file without a format attribute"
                )
            else:
                raise ValueError(
                    f"{path}: neither a spikefuse recording (no 'format' attribute) nor a "
                    "DSEC-style file (no 'events' group with x, y, t, p)"
                )
    except BaseException:
        for close in reversed(closers):
            try:
                close()
            except Exception:
                pass
        raise

    def closer() -> None:
        for close in reversed(closers):
            close()

    rec.closer = closer
    return rec


def _dataset(group: h5py.Group, name: str, path, where: str) -> h5py.Dataset:
    obj = group.get(name)
    if obj is None:
        raise ValueError(f"{path}: missing dataset {where}/{name}")
    if not isinstance(obj, h5py.Dataset):
        raise ValueError(f"{path}: {where}/{name} is not a dataset")
    return obj


def _event_dataset(group: h5py.Group, name: str, path, cache_bytes: int | None) -> h5py.Dataset:
    """Opens ``group/name`` with its own chunk cache (HDF5 keeps the settings of the first open,
    so the dataset is opened here before anything else touches it)."""
    if group.get(name, getclass=True) is not h5py.Dataset:
        missing = name not in group
        raise ValueError(
            f"{path}: {'missing dataset' if missing else 'not a dataset:'} {group.name}/{name}"
            .replace("//", "/")
        )
    with _guard(path, f"opening {group.name}/{name}"):
        probe = group[name]
        chunks, itemsize = probe.chunks, probe.dtype.itemsize
        del probe
        if cache_bytes is None:
            cache_bytes = int(_CACHE_CHUNKS * itemsize * math.prod(chunks)) if chunks else 0
        dapl = h5py.h5p.create(h5py.h5p.DATASET_ACCESS)
        dapl.set_chunk_cache(521, max(int(cache_bytes), 0), 0.75)
        return h5py.Dataset(h5py.h5d.open(group.id, name.encode(), dapl=dapl))


def _read_array(group: h5py.Group, name: str, path, where: str, kinds: str) -> np.ndarray:
    ds = _dataset(group, name, path, where)
    if ds.dtype.kind not in kinds:
        want = {"iu": "integers", "biu": "booleans or integers"}.get(kinds, "numbers")
        raise ValueError(f"{path}: {where}/{name} has dtype {ds.dtype}; expected {want}")
    with _guard(path, f"reading {where}/{name}"):
        return ds[()]


def _group(f: h5py.File, name: str, path) -> h5py.Group | None:
    obj = f.get(name)
    if obj is None:
        return None
    if not isinstance(obj, h5py.Group):
        raise ValueError(f"{path}: /{name} must be a group")
    return obj


def _int_attr(attrs, name: str, path, where: str) -> int:
    if name not in attrs:
        raise ValueError(f"{path}: {where} lacks the attribute {name!r}")
    value = attrs[name]
    arr = np.asarray(value)
    if arr.shape != () or arr.dtype.kind not in "iu":
        raise ValueError(f"{path}: {where} attribute {name!r} must be an integer; got {value!r}")
    return int(arr)


@contextmanager
def _prefixed(path, where: str):
    """Prefixes ValueErrors raised by the core dataclasses with the file and stream."""
    try:
        yield
    except ValueError as exc:
        if str(exc).startswith(f"{path}:"):
            raise
        raise ValueError(f"{path}: {where}: {exc}") from exc


def _read_project(f, path, sensor_size, block_events, closers, cache_bytes) -> Recording:
    version = _int_attr(f.attrs, "version", path, "the root")
    if version > FORMAT_VERSION or version < 1:
        raise ValueError(
            f"{path}: format version {version} is not supported (this spikefuse reads "
            f"version {FORMAT_VERSION}); upgrade spikefuse"
        )
    with _prefixed(path, "sensor size"):
        file_size = check_sensor_size(
            (
                _int_attr(f.attrs, "sensor_width", path, "the root"),
                _int_attr(f.attrs, "sensor_height", path, "the root"),
            )
        )
    if sensor_size is not None and check_sensor_size(sensor_size) != file_size:
        raise ValueError(
            f"{path}: the file's sensor is {file_size} (W, H) but sensor_size={sensor_size!r}"
        )
    g = _group(f, "events", path)
    if g is None:
        raise ValueError(f"{path}: missing group /events")
    fields = {name: _event_dataset(g, name, path, cache_bytes) for name in ("t", "x", "y", "p")}
    index = g.get("index")
    index_us = t_index0 = None
    if index is not None:
        if not isinstance(index, h5py.Dataset):
            raise ValueError(f"{path}: /events/index is not a dataset")
        attrs = index.attrs if "index_us" in index.attrs else g.attrs
        index_us = _int_attr(attrs, "index_us", path, "/events/index")
        t_index0 = _int_attr(attrs, "t_index0_us", path, "/events/index")
    events = Hdf5EventSource(
        **fields, path=path, sensor_size=file_size, index=index, index_us=index_us,
        t_index0_us=t_index0, strict_dtypes=True, block_events=block_events,
    )
    width, height = file_size
    kwargs: dict[str, Any] = {}

    g = _group(f, "imu", path)
    if g is not None:
        with _prefixed(path, "/imu"):
            accel = (
                _read_array(g, "accel", path, "/imu", "fiu") if "accel" in g else None
            )
            kwargs["imu"] = ImuData(
                _read_array(g, "t_us", path, "/imu", "iu"),
                _read_array(g, "gyro", path, "/imu", "fiu"),
                accel,
            )
    g = _group(f, "self_velocity", path)
    if g is not None:
        with _prefixed(path, "/self_velocity"):
            v = _read_array(g, "v", path, "/self_velocity", "fiu").astype(np.float64)
            if v.ndim != 2 or v.shape[1:] != (2,):
                raise ValueError(f"v must be (N, 2) px/s; got shape {v.shape}")
            kwargs["self_velocity"] = SampleHoldSeries(
                _read_array(g, "t_us", path, "/self_velocity", "iu"), v, "self_velocity"
            )
    g = _group(f, "linear_velocity", path)
    if g is not None:
        with _prefixed(path, "/linear_velocity"):
            v = _read_array(g, "v", path, "/linear_velocity", "fiu").astype(np.float64)
            if v.ndim != 2 or v.shape[1:] != (3,):
                raise ValueError(f"v must be (N, 3) m/s; got shape {v.shape}")
            kwargs["linear_velocity"] = SampleHoldSeries(
                _read_array(g, "t_us", path, "/linear_velocity", "iu"), v, "linear_velocity"
            )
    g = _group(f, "depth", path)
    if g is not None:
        with _prefixed(path, "/depth"):
            ds = _dataset(g, "values", path, "/depth")
            if ds.dtype.kind != "f" or ds.ndim != 3:
                raise ValueError(
                    f"values must be (N, H, W) floats in m; got {ds.dtype} {ds.shape}"
                )
            if ds.shape[1:] != (height, width):
                raise ValueError(
                    f"depth maps are {ds.shape[1:]} (H, W) but the sensor is {(height, width)}"
                )
            kwargs["depth"] = SampleHoldSeries(
                _read_array(g, "t_us", path, "/depth", "iu"), Hdf5Array(ds, path, "/depth"),
                "depth",
            )
    g = _group(f, "frames", path)
    if g is not None:
        with _prefixed(path, "/frames"):
            kwargs["frames"] = _read_frames(g, f, path, closers)
    g = _group(f, "ground_truth", path)
    if g is not None:
        with _prefixed(path, "/ground_truth"):
            where = "/ground_truth"
            dist = (
                _read_array(g, "distance_m", path, where, "fiu")
                if "distance_m" in g else None
            )
            t = _read_array(g, "t_us", path, where, "iu")
            center = _read_array(g, "center", path, where, "fiu")
            box = _read_array(g, "box", path, where, "fiu")
            visible = _read_array(g, "visible", path, where, "biu")
            n = t.shape[0] if t.ndim == 1 else -1
            for name, arr, shape in (
                ("center", center, (n, 2)), ("box", box, (n, 4)), ("visible", visible, (n,))
            ) + ((("distance_m", dist, (n,)),) if dist is not None else ()):
                if arr.shape != shape:
                    raise ValueError(f"{name} must have shape {shape}; got {arr.shape}")
            until = (
                _int_attr(g.attrs, "labelled_until_us", path, where)
                if "labelled_until_us" in g.attrs else None
            )
            kwargs["ground_truth"] = GroundTruth(t, center, box, visible, dist, until)
    g = _group(f, "camera", path)
    if g is not None:
        with _prefixed(path, "/camera"):
            a = g.attrs
            missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in a]
            if missing:
                raise ValueError(f"missing attribute(s) {missing}")
            dist = np.asarray(a.get("distortion", np.zeros(0)), dtype=np.float64).ravel()
            kwargs["intrinsics"] = CameraIntrinsics(
                float(a["fx"]), float(a["fy"]), float(a["cx"]), float(a["cy"]),
                _int_attr(a, "width", path, "/camera"), _int_attr(a, "height", path, "/camera"),
                tuple(float(v) for v in dist),
            )
    provenance: dict[str, str] = {}
    g = _group(f, "provenance", path)
    if g is not None:
        provenance = {str(k): _decode(v) for k, v in g.attrs.items()}
    elif "provenance" in f.attrs:
        try:
            provenance = {str(k): str(v) for k, v in json.loads(f.attrs["provenance"]).items()}
        except (json.JSONDecodeError, AttributeError, TypeError) as exc:
            raise ValueError(f"{path}: the provenance attribute is not a JSON object") from exc
    with _prefixed(path, "recording"):
        return Recording(events, file_size, provenance=provenance, **kwargs)


def _read_frames(g: h5py.Group, f: h5py.File, path: Path, closers: list) -> SampleHoldSeries:
    t = _read_array(g, "t_us", path, "/frames", "iu")
    video = g.attrs.get("frames_video", f.attrs.get("frames_video"))
    if video is not None:
        from spikefuse.events.video import VideoFrames

        video_path = path.parent / _decode(video)
        absolute = g.attrs.get("frames_video_absolute")
        if not video_path.is_file() and absolute is not None:
            video_path = Path(_decode(absolute))
        if not video_path.is_file():
            tried = video_path if absolute is None else (
                f"{path.parent / _decode(video)} or {video_path}")
            warnings.warn(
                f"{path}: the frames' video {tried} is missing; reading without frames",
                stacklevel=4,
            )
            return None
        start = _int_attr(g.attrs, "frames_video_start", path, "/frames") if (
            "frames_video_start" in g.attrs) else 0
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"t_us must be a non-empty 1-D array; got shape {t.shape}")
        values = VideoFrames(video_path, start_frame=start, n_frames=int(t.size))
        closers.append(values.close)
    else:
        ds = _dataset(g, "rgb", path, "/frames")
        if ds.dtype != np.uint8 or ds.ndim != 4 or ds.shape[3] != 3:
            raise ValueError(f"rgb must be uint8 (N, H, W, 3); got {ds.dtype} {ds.shape}")
        values = Hdf5Array(ds, path, "/frames/rgb")
    return SampleHoldSeries(t, values, "frames")


def _read_dsec(f, path, sensor_size, block_events, cache_bytes) -> Recording:
    g = f["events"]
    missing = [k for k in ("x", "y", "t", "p") if not isinstance(g.get(k), h5py.Dataset)]
    if missing:
        raise ValueError(
            f"{path}: not a spikefuse recording (no 'format' attribute) and not a DSEC-style "
            f"file: events/{{{', '.join(missing)}}} missing"
        )
    fields = {name: _event_dataset(g, name, path, cache_bytes) for name in ("t", "x", "y", "p")}
    t_offset = 0
    for holder in (f, g):
        obj = holder.get("t_offset") if "t_offset" in holder else None
        if isinstance(obj, h5py.Dataset):
            with _guard(path, "reading t_offset"):
                arr = np.asarray(obj[()])
            if arr.size != 1 or arr.dtype.kind not in "iu":
                raise ValueError(f"{path}: t_offset must be one integer (µs); got {arr!r}")
            t_offset = int(arr.ravel()[0])
            break
        if "t_offset" in holder.attrs:
            t_offset = _int_attr(holder.attrs, "t_offset", path, "t_offset")
            break
    index = None
    for holder in (f, g):
        obj = holder.get("ms_to_idx") if "ms_to_idx" in holder else None
        if obj is not None:
            if not isinstance(obj, h5py.Dataset):
                raise ValueError(f"{path}: ms_to_idx is not a dataset")
            index = obj
            break
    if sensor_size is None:
        size = None
        for wk, hk in (("sensor_width", "sensor_height"), ("width", "height")):
            for holder in (f.attrs, g.attrs):
                if wk in holder and hk in holder:
                    size = (_int_attr(holder, wk, path, "the file"),
                            _int_attr(holder, hk, path, "the file"))
                    break
            if size is not None:
                break
        sensor_size = size if size is not None else DSEC_SENSOR_SIZE
    inferred = isinstance(sensor_size, str)
    if inferred:
        if sensor_size != "infer":
            raise ValueError(f"sensor_size must be (W, H), None or 'infer'; got {sensor_size!r}")
        sensor_size = (65536, 65536)
    with _prefixed(path, "sensor size"):
        sensor_size = check_sensor_size(sensor_size)
    events = Hdf5EventSource(
        **fields, path=path, sensor_size=sensor_size, index=index, index_us=1000,
        t_index0_us=t_offset, t_offset_us=t_offset, strict_dtypes=False,
        block_events=block_events,
    )
    if inferred:
        x_max = y_max = -1
        for block in events.iter_blocks():
            x_max = max(x_max, int(block["x"].max()))
            y_max = max(y_max, int(block["y"].max()))
        sensor_size = (max(x_max, 0) + 1, max(y_max, 0) + 1)
        warnings.warn(
            f"{path}: sensor size inferred from the largest coordinates as {sensor_size} (W, H); "
            "pass sensor_size to state it",
            stacklevel=4,
        )
        events.sensor_size = sensor_size
    provenance = {"source": str(path), "source_format": "dsec-hdf5"}
    with _prefixed(path, "recording"):
        return Recording(events, sensor_size, provenance=provenance)


__all__ = ["DEFAULT_BLOCK_EVENTS", "DEFAULT_CHUNK_EVENTS", "DEFAULT_COMPRESSION",
           "DEFAULT_INDEX_US", "DSEC_SENSOR_SIZE", "FORMAT_NAME", "FORMAT_VERSION", "Hdf5Array",
           "Hdf5EventSource", "read_hdf5"]
