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
