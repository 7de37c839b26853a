"""Sample-and-hold series for the slow streams: IMU, self-velocity, depth, frames, labels."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class SampleHoldSeries:
    """Readings at increasing times, held until the next one.

    ``at(t)`` is the latest reading at or before ``t``; before the first reading it is the first
    reading (docs/design.md, "Conventions").

    Attributes:
        t_us: reading times in µs, shape ``(N,)``, non-decreasing, ``N ≥ 1``.
        values: readings, any array-like indexable by an int along axis 0 with ``len == N``
            (a numpy array, or an h5py dataset so large streams stay on disk), shape ``(N, ...)``.
        name: what the series holds, used in messages (e.g. ``"depth"``).
    """

    t_us: np.ndarray
    values: Any
    name: str = "series"

    def __post_init__(self):
        t = np.asarray(self.t_us)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"{self.name}: t_us must be a non-empty 1-D array; got {t.shape}")
        if t.dtype.kind not in "iu":
            if t.dtype.kind == "f" and np.all(np.isfinite(t)) and np.all(t == np.round(t)):
                t = t.astype(np.int64)
            else:
                raise ValueError(f"{self.name}: t_us must be integer µs; got dtype {t.dtype}")
        t = t.astype(np.int64, copy=False)
        if len(self.values) != t.size:
            raise ValueError(
                f"{self.name}: {t.size} timestamps but {len(self.values)} readings"
            )
        dec = np.flatnonzero(t[1:] < t[:-1])
        if dec.size:
            i = int(dec[0]) + 1
            raise ValueError(f"{self.name}: timestamps decrease at reading {i}")
        object.__setattr__(self, "t_us", t)

    def __len__(self) -> int:
        return int(self.t_us.size)

    def index_at(self, t_us) -> np.ndarray | int:
        """Index of the reading held at ``t_us`` (scalar or array of µs)."""
        i = np.searchsorted(self.t_us, t_us, side="right") - 1
        i = np.maximum(i, 0)
        return int(i) if np.ndim(i) == 0 else i

    def at(self, t_us: int):
        """The reading held at ``t_us`` µs: the latest at or before it, else the first."""
        return self.values[self.index_at(t_us)]

    def at_many(self, t_us: np.ndarray) -> np.ndarray:
        """Readings held at each of ``t_us`` (µs), stacked, shape ``(len(t_us), ...)``."""
        idx = np.atleast_1d(self.index_at(np.asarray(t_us)))
        if isinstance(self.values, np.ndarray):
            return self.values[idx]
        return np.stack([np.asarray(self.values[int(i)]) for i in idx])

    def to_memory(self) -> SampleHoldSeries:
        """A copy whose values are a numpy array (reads a lazy on-disk dataset)."""
        if hasattr(self.values, "shape"):  # numpy arrays and h5py datasets slice in one read
            values = np.asarray(self.values[:])
        else:
            values = np.stack([np.asarray(self.values[i]) for i in range(len(self.values))])
        return SampleHoldSeries(self.t_us.copy(), values, self.name)


class LazyFrames:
    """Base of read-only frame sequences decoded when indexed (image files, a bag's topic).

    Array-like: ``len``, ``shape`` ``(N, H, W, 3)``, ``dtype`` uint8, ``ndim``; an int index
    (negative allowed) returns one RGB frame ``(H, W, 3)`` (a copy), a slice, an index array or
    ``()`` a stacked ``(K, H, W, 3)`` array. A subclass implements ``__len__`` and
    ``_decode(i) -> (H, W, 3) uint8`` for ``0 ≤ i < len``, and calls :meth:`_init_shape` once
    it can decode; :meth:`_check_size` refuses a frame whose size differs from the first.
    """

    dtype = np.dtype(np.uint8)
    ndim = 4
    shape: tuple[int, int, int, int]

    def __len__(self) -> int:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def _decode(self, i: int) -> np.ndarray:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def _init_shape(self) -> None:
        self.shape = (len(self), *self._decode(0).shape)

    def _check_size(self, rgb: np.ndarray, source: str) -> np.ndarray:
        """``rgb``, or a :class:`ValueError` naming ``source`` when its size is not the
        first frame's."""
        if hasattr(self, "shape") and rgb.shape != self.shape[1:]:
            raise ValueError(f"{source}: size {rgb.shape[:2]} differs from the first frame's "
                             f"{self.shape[1:3]} (H, W)")
        return rgb

    def __getitem__(self, key) -> np.ndarray:
        n = len(self)
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            i = int(key)
            if not -n <= i < n:
                raise IndexError(f"frame {i} out of range for {n} frames")
            return np.array(self._decode(i % n), copy=True)
        if isinstance(key, slice):
            idx = range(*key.indices(n))
        elif isinstance(key, tuple) and key == ():
            idx = range(n)
        else:
            idx = np.arange(n)[np.asarray(key)].reshape(-1).tolist()
        frames = [self._decode(int(i)) for i in idx]
        if not frames:
            return np.empty((0, *self.shape[1:]), np.uint8)
        return np.stack(frames)

    def __array__(self, dtype=None, copy=None):
        arr = self[:]
        return arr if dtype is None else arr.astype(dtype)
