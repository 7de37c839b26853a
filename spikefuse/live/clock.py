"""Time in the live runtime: the epoch grid on the stream's clock, and the stream's clock on the
wall clock.

Two clocks meet here (``docs/design.md``, "Time and latency"):

- the **stream clock**: the sensor's event timestamps, µs. Epochs are cut on it: epoch ``k``
  covers ``[t0 + k·τ, t0 + (k+1)·τ)`` with ``t0`` the first event received;
- the **wall clock**: this host's monotonic clock (``time.monotonic_ns``, ns; on Linux it is
  one clock for every process of the host, so a local sender's stamps compare with ours).

:class:`StreamClock` maps one onto the other. Its offset is the smallest ``receive − event
time`` seen so far over the batches, i.e. the mapping of the best-delivered batch: a batch
delivered later than that (transport, the sender's batching, our own backlog) shows as extra
latency, the fixed part of the transport delay does not.
"""

from __future__ import annotations

import math

import numpy as np


def epoch_index(t_us: int, t0_us: int, epoch_us: int) -> int:
    """The epoch a time falls in.

    Args:
        t_us: a stream time, µs.
        t0_us: the grid's origin (epoch 0 starts there), µs.
        epoch_us: the epoch duration ``τ``, µs (> 0).

    Returns:
        ``floor((t_us − t0_us) / epoch_us)`` (negative before the origin).
    """
    return (int(t_us) - int(t0_us)) // int(epoch_us)


def epoch_bounds(k: int, t0_us: int, epoch_us: int) -> tuple[int, int]:
    """Epoch ``k``'s ``[start, end)`` in µs."""
    start = int(t0_us) + int(k) * int(epoch_us)
    return start, start + int(epoch_us)


def split_points(t_us: np.ndarray, t0_us: int, epoch_us: int, k: int) -> tuple[int, np.ndarray]:
    """Where a sorted batch of timestamps crosses the epoch boundaries from epoch ``k`` on.

    Args:
        t_us: event times, µs, non-decreasing, shape ``(N,)``.
        t0_us: the grid's origin, µs.
        epoch_us: ``τ``, µs.
        k: the current epoch (events before its start are late).

    Returns:
        ``(n_late, cuts)``: the number of leading events before epoch ``k``'s start, and the
        indices ``cuts[j]`` of the first event at or after the end of epoch ``k + j``, for every
        boundary the batch crosses (``len(cuts)`` epochs end inside or at the end of the batch).
    """
    t = np.asarray(t_us)
    if t.size == 0:
        return 0, np.zeros(0, dtype=np.int64)
    start, end = epoch_bounds(k, t0_us, epoch_us)
    n_late = int(np.searchsorted(t, start, side="left"))
    last = int(t[-1])
    if last < end:
        return n_late, np.zeros(0, dtype=np.int64)
    n_cross = epoch_index(last, t0_us, epoch_us) - k
    ends = end + np.arange(n_cross, dtype=np.int64) * int(epoch_us)
    return n_late, np.searchsorted(t, ends, side="left").astype(np.int64)


def percentiles(values, qs=(50.0, 99.0)) -> tuple[float, ...]:
    """Percentiles of the finite values (NaN each when there are none)."""
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return tuple(float("nan") for _ in qs)
    return tuple(float(v) for v in np.percentile(a, qs))


class StreamClock:
    """The stream clock on the wall clock: ``wall_ns ≈ t_us·1000 + offset_ns``.

    The offset is the smallest ``receive_ns − t_us·1000`` observed (:meth:`observe`): the
    mapping of the best-delivered batch so far. Before any observation it is unknown.
    """

    def __init__(self) -> None:
        self.offset_ns: int | None = None

    def observe(self, t_us: int, receive_ns: int) -> None:
        """Takes a batch whose newest event (``t_us``, µs) arrived at ``receive_ns`` (ns)."""
        off = int(receive_ns) - int(t_us) * 1000
        if self.offset_ns is None or off < self.offset_ns:
            self.offset_ns = off

    def to_wall_ns(self, t_us: int) -> float:
        """The wall time (ns) of a stream time (NaN while unknown)."""
        if self.offset_ns is None:
            return math.nan
        return int(t_us) * 1000 + self.offset_ns

    def to_stream_us(self, wall_ns: int) -> int | None:
        """The stream time (µs, floor) of a wall time, or ``None`` while unknown."""
        if self.offset_ns is None:
            return None
        return (int(wall_ns) - self.offset_ns) // 1000


__all__ = ["StreamClock", "epoch_bounds", "epoch_index", "percentiles", "split_points"]
