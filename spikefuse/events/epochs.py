"""Epoch slicing by time and per-epoch count frames.

An epoch ``k`` covers ``[t_start + k·epoch_us, t_start + (k+1)·epoch_us)`` (µs, half-open).
Slices are views into the event array, never copies.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import numba
import numpy as np

from spikefuse.events.types import DEFAULT_EPOCH_US, check_sensor_size, first_decrease


class Epoch(NamedTuple):
    """One epoch of events.

    Attributes:
        index: epoch number from the stream start (0-based).
        t_start_us: first µs of the epoch (inclusive).
        t_end_us: end of the epoch in µs (exclusive).
        events: the epoch's events, a view into the source array.
    """

    index: int
    t_start_us: int
    t_end_us: int
    events: np.ndarray


def _check_epoch_us(epoch_us) -> int:
    try:
        whole = int(epoch_us) == epoch_us
    except (TypeError, ValueError, OverflowError):
        whole = False
    if isinstance(epoch_us, bool) or not whole or epoch_us <= 0:
        raise ValueError(f"epoch_us must be a positive integer number of µs; got {epoch_us!r}")
    return int(epoch_us)


def epoch_edges(
    t_start_us: int, t_end_us: int, epoch_us: int = DEFAULT_EPOCH_US
) -> np.ndarray:
    """Returns the epoch boundaries covering ``[t_start_us, t_end_us]``.

    Args:
        t_start_us: start of the first epoch (µs).
        t_end_us: last timestamp that must fall inside an epoch (µs, inclusive).
        epoch_us: epoch duration (µs).

    Returns:
        int64 array of ``n_epochs + 1`` boundaries; ``n_epochs ≥ 1`` when ``t_end ≥ t_start``.
    """
    epoch_us = _check_epoch_us(epoch_us)
    if t_end_us < t_start_us:
        return np.array([t_start_us], dtype=np.int64)
    n = (int(t_end_us) - int(t_start_us)) // epoch_us + 1
    return int(t_start_us) + epoch_us * np.arange(n + 1, dtype=np.int64)


def epoch_indices(t: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Index of the first event at or after each edge in the sorted timestamps ``t`` (µs)."""
    return np.searchsorted(t, edges, side="left")


def slice_time(events: np.ndarray, t0_us: int, t1_us: int) -> np.ndarray:
    """Returns the events with ``t0_us ≤ t < t1_us`` as a view (``events`` must be time-sorted)."""
    i0, i1 = np.searchsorted(events["t"], [t0_us, t1_us], side="left")
    return events[i0:i1]


def iter_epochs(
    events: np.ndarray,
    epoch_us: int = DEFAULT_EPOCH_US,
    t_start_us: int | None = None,
    t_end_us: int | None = None,
) -> Iterator[Epoch]:
    """Yields consecutive epochs of a time-sorted event array, empty epochs included.

    Args:
        events: structured event array (:data:`~spikefuse.events.types.EVENT_DTYPE`), sorted.
        epoch_us: epoch duration (µs).
        t_start_us: start of epoch 0; the first event's time when ``None``.
        t_end_us: last µs to cover (inclusive); the last event's time when ``None``.

    Yields:
        :class:`Epoch` tuples whose ``events`` are views into ``events``.
    """
    epoch_us = _check_epoch_us(epoch_us)
    t = events["t"]
    if t_start_us is None:
        if t.size == 0:
            return
        t_start_us = int(t[0])
    if t_end_us is None:
        if t.size == 0:
            return
        t_end_us = int(t[-1])
    i = first_decrease(t)
    if i is not None:
        raise ValueError(f"events must be sorted by time; t decreases at event {i} "
                         f"({int(t[i - 1])} → {int(t[i])} µs)")
    edges = epoch_edges(t_start_us, t_end_us, epoch_us)
    idx = epoch_indices(t, edges)
    for k in range(edges.size - 1):
        yield Epoch(k, int(edges[k]), int(edges[k + 1]), events[idx[k] : idx[k + 1]])


@numba.njit(cache=True, nogil=True)
def _first_outside(x, y, width, height):
    for i in range(x.shape[0]):
        if x[i] < 0 or y[i] < 0 or x[i] >= width or y[i] >= height:
            return i
    return -1


@numba.njit(cache=True, nogil=True)
def _accumulate(x, y, out):
    for i in range(x.shape[0]):
        out[y[i], x[i]] += 1


@numba.njit(cache=True, nogil=True)
def _recount(prev_x, prev_y, x, y, out):
    for i in range(prev_x.shape[0]):
        out[prev_y[i], prev_x[i]] -= 1
    for i in range(x.shape[0]):
        out[y[i], x[i]] += 1


def _check_inside(events: np.ndarray, width: int, height: int) -> None:
    i = _first_outside(events["x"], events["y"], width, height)
    if i >= 0:
        raise ValueError(
            f"event {i} at (x={int(events['x'][i])}, y={int(events['y'][i])}) lies outside the "
            f"sensor (W, H)=({width}, {height})"
        )


def count_frame(
    events: np.ndarray, sensor_size: tuple[int, int], out: np.ndarray | None = None
) -> np.ndarray:
    """Counts events per pixel (layer 1 of the filter, before binarization).

    Args:
        events: structured event array; coordinates must lie inside the sensor.
        sensor_size: ``(W, H)`` in px.
        out: optional ``(H, W)`` int32 buffer to reuse; it is zeroed first.

    Returns:
        ``(H, W)`` int32 array, ``out[y, x]`` = number of events at pixel ``(x, y)``.

    Raises:
        ValueError: when an event lies outside the sensor or ``out`` has the wrong shape/dtype.
    """
    width, height = check_sensor_size(sensor_size)
    if out is None:
        out = np.zeros((height, width), dtype=np.int32)
    else:
        if out.shape != (height, width) or out.dtype != np.int32:
            raise ValueError(
                f"out must be an int32 array of shape {(height, width)}; got {out.dtype} "
                f"{out.shape}"
            )
        out.fill(0)
    if events.size == 0:
        return out
    _check_inside(events, width, height)
    _accumulate(events["x"], events["y"], out)
    return out


class CountFrameBuffer:
    """A reusable per-epoch count frame that clears in O(events) instead of O(H·W).

    ``update(events)`` un-counts the previous epoch's events and counts the new ones, so a stream
    of sparse epochs never pays for zeroing the whole frame. The returned frame is the buffer
    itself: read it (or copy it) before the next ``update`` and do not write to it.

    Args:
        sensor_size: ``(W, H)`` in px.
    """

    def __init__(self, sensor_size: tuple[int, int]):
        self.width, self.height = check_sensor_size(sensor_size)
        self.frame = np.zeros((self.height, self.width), dtype=np.int32)
        self._prev_x = np.zeros(0, dtype=np.uint16)
        self._prev_y = np.zeros(0, dtype=np.uint16)

    def update(self, events: np.ndarray) -> np.ndarray:
        """Counts ``events`` into the buffer (cleared of the previous epoch).

        Returns:
            The ``(H, W)`` int32 count frame (the internal buffer).

        Raises:
            ValueError: when an event lies outside the sensor (the buffer is then cleared).
        """
        x, y = events["x"], events["y"]
        try:
            _check_inside(events, self.width, self.height)
        except ValueError:
            self.reset()
            raise
        if self._prev_x.size > self.frame.size // 8:
            self.frame.fill(0)
            _accumulate(x, y, self.frame)
        else:
            _recount(self._prev_x, self._prev_y, x, y, self.frame)
        self._prev_x, self._prev_y = x.copy(), y.copy()  # the caller may reuse its array
        return self.frame

    def reset(self) -> None:
        """Zeroes the buffer."""
        self.frame.fill(0)
        self._prev_x = self._prev_y = np.zeros(0, dtype=np.uint16)


def count_frames(
    events: np.ndarray,
    sensor_size: tuple[int, int],
    epoch_us: int = DEFAULT_EPOCH_US,
    t_start_us: int | None = None,
    t_end_us: int | None = None,
) -> np.ndarray:
    """Per-epoch count frames, stacked.

    Returns:
        ``(n_epochs, H, W)`` int32 array (memory grows with the number of epochs; stream with
        :func:`iter_epochs` and :func:`count_frame` for long recordings).
    """
    width, height = check_sensor_size(sensor_size)
    epochs = list(iter_epochs(events, epoch_us, t_start_us, t_end_us))
    out = np.zeros((len(epochs), height, width), dtype=np.int32)
    for ep in epochs:
        count_frame(ep.events, sensor_size, out=out[ep.index])
    return out
