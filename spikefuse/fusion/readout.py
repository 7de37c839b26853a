"""Event measurements for the target tracker: local readouts in a gate around the prediction.

The global SNN output (the filter's histogram peak) looks at the whole image, where on a
moving camera the background's survivors usually beat the target's. A tracker knows where the
target should be, so it reads the events only in a window around its prediction
(``docs/design.md``, "Event measurements"):

- :class:`EventBuffer` keeps the events of the last few epochs with the gyro reading of each;
- :func:`window_half_size_px` sizes the window from the prediction's covariance;
- :func:`centre_surround_readout` compensates the buffered events for the camera's rotation to
  the readout time (:func:`~spikefuse.fusion.motion.compensate_events`), counts them in the
  window, and takes the peak of a centre–surround response whose centre is the size of the
  last CNN box: a blob of the target's size stands out, an edge of the background (which
  fills centre and surround alike) does not;
- :func:`falanga_readout` is the event baseline of Falanga, Kleber & Scaramuzza (2020,
  *Dynamic obstacle avoidance for quadrotors with event cameras*) in the same window:
  IMU-compensated events, a normalised mean-timestamp image thresholded, the largest
  connected cluster's centroid.

A readout returns a position and a strength, or ``None``; the tracker turns it into a
measurement with its noise (:class:`~spikefuse.fusion.kalman.TrackerConfig`) and accepts it
only inside its gate.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from spikefuse.fusion.motion import Camera, compensate_events

READOUTS = ("centre-surround", "falanga")


@dataclass(frozen=True)
class ReadoutConfig:
    """Settings of the local event readouts.

    Args:
        kind: ``"centre-surround"`` or ``"falanga"``.
        epochs: how many of the last epochs' events are read (compensated to now).
        gate_sigmas: the window's half size in standard deviations of the prediction.
        min_half_size_px: the smallest window half size, px.
        max_half_size_px: the largest window half size, px.
        surround_factor: the surround box's side over the centre box's side.
        min_box_px: the smallest centre box side, px.
        max_box_px: the largest centre box side, px.
        min_events: the least centre–surround response (events above the surround's share)
            for a readout; Falanga: the least events in the largest cluster.
        falanga_threshold: Falanga: the normalised mean timestamp above which a pixel is kept
            (0 … 1: 0 keeps every active pixel).

    Raises:
        ValueError: for an unknown kind or an out-of-range setting.
    """

    kind: str = "centre-surround"
    epochs: int = 4
    gate_sigmas: float = 3.0
    min_half_size_px: float = 12.0
    max_half_size_px: float = 16.0
    surround_factor: float = 2.0
    min_box_px: int = 3
    max_box_px: int = 64
    min_events: float = 4.0
    falanga_threshold: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in READOUTS:
            raise ValueError(f"ReadoutConfig.kind must be one of {READOUTS}; got {self.kind!r}")
        if not (isinstance(self.epochs, int) and self.epochs >= 1):
            raise ValueError(f"ReadoutConfig.epochs must be an integer ≥ 1; got {self.epochs!r}")
        for name in ("gate_sigmas", "min_half_size_px", "max_half_size_px", "surround_factor",
                     "min_events"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ReadoutConfig.{name} must be a finite number > 0; got {v!r}")
        if self.max_half_size_px < self.min_half_size_px:
            raise ValueError("ReadoutConfig.max_half_size_px must be ≥ min_half_size_px")
        if self.surround_factor <= 1:
            raise ValueError("ReadoutConfig.surround_factor must be > 1")
        if not 1 <= self.min_box_px <= self.max_box_px:
            raise ValueError("ReadoutConfig needs 1 ≤ min_box_px ≤ max_box_px")
        if not 0 <= self.falanga_threshold < 1:
            raise ValueError("ReadoutConfig.falanga_threshold must be in [0, 1)")


class Readout(NamedTuple):
    """A local readout: ``position`` ``(x, y)`` px and ``strength`` (events above the
    surround's share, or the cluster's events for Falanga)."""

    position: tuple[float, float]
    strength: float


class EventBuffer:
    """The events of the last ``epochs`` epochs, each epoch with its end and its gyro reading.

    Args:
        epochs: how many epochs are kept.
    """

    def __init__(self, epochs: int) -> None:
        self._items: deque[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]] = \
            deque(maxlen=int(epochs))

    def add(self, events: np.ndarray, t_end_us: int, omega_rad_s) -> None:
        """Adds one epoch: its events (``EVENT_DTYPE``), its end (µs) and the camera's angular
        velocity over it (rad/s, camera frame)."""
        self._items.append((np.asarray(events["x"], dtype=np.float64),
                            np.asarray(events["y"], dtype=np.float64),
                            np.asarray(events["t"], dtype=np.int64),
                            np.asarray(omega_rad_s, dtype=np.float64).reshape(3),
                            int(t_end_us)))

    def compensated(self, camera: Camera, centre: tuple[float, float], reach_px: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kept events near ``centre`` moved for the camera's rotation to the newest
        epoch's end: ``(x, y, t)``. An event moves to its epoch's end with that epoch's rate,
        then across each later epoch with that one's (first-order steps of the motion field).
        Events farther than ``reach_px`` plus the largest such shift are left out."""
        items = list(self._items)
        xs, ys, ts = [], [], []
        for k, (x, y, t, _, _) in enumerate(items):
            if t.size == 0:
                continue
            w_max = max(float(np.abs(it[3]).max()) for it in items[k:])
            span_s = (items[-1][4] - int(t[0])) * 1e-6
            margin = reach_px + 2.0 + 2.0 * max(camera.fx, camera.fy) * w_max * span_s
            near = (np.abs(x - centre[0]) <= margin) & (np.abs(y - centre[1]) <= margin)
            if not near.any():
                continue
            cx, cy, ct = x[near], y[near], t[near]
            cx, cy = compensate_events(cx, cy, ct, items[k][4], camera, items[k][3])
            for j in range(k + 1, len(items)):
                cx, cy = compensate_events(cx, cy, np.full(ct.shape, items[j - 1][4]),
                                           items[j][4], camera, items[j][3])
            xs.append(cx)
            ys.append(cy)
            ts.append(ct)
        if not xs:
            e = np.zeros(0)
            return e, e, np.zeros(0, np.int64)
        return np.concatenate(xs), np.concatenate(ys), np.concatenate(ts)


def window_half_size_px(covariance_px2: np.ndarray, config: ReadoutConfig) -> float:
    """The window's half size: ``gate_sigmas`` standard deviations of the prediction's larger
    axis, clipped to ``[min_half_size_px, max_half_size_px]``."""
    ev = np.linalg.eigvalsh(np.asarray(covariance_px2, dtype=np.float64))
    s = math.sqrt(max(float(ev[-1]), 0.0))
    return float(min(max(config.gate_sigmas * s, config.min_half_size_px),
                     config.max_half_size_px))


def _window_counts(x: np.ndarray, y: np.ndarray, x0: int, y0: int, size: int) -> np.ndarray:
    """Event counts ``(size, size)`` of the window whose top-left pixel is ``(x0, y0)``."""
    xi = np.floor(x + 0.5).astype(np.int64) - x0
    yi = np.floor(y + 0.5).astype(np.int64) - y0
    ok = (xi >= 0) & (xi < size) & (yi >= 0) & (yi < size)
    img = np.zeros((size, size), dtype=np.float64)
    np.add.at(img, (yi[ok], xi[ok]), 1.0)
    return img


def _box_sums(img: np.ndarray, half: int) -> np.ndarray:
    """Sum over the ``(2·half+1)²`` box around each pixel (zero outside), same shape."""
    pad = np.pad(img, half + 1)
    ii = pad.cumsum(0).cumsum(1)
    n = 2 * half + 1
    h, w = img.shape
    return (ii[n:n + h, n:n + w] - ii[0:h, n:n + w] - ii[n:n + h, 0:w] + ii[0:h, 0:w])


def centre_surround_readout(buffer: EventBuffer, camera: Camera,
                            centre: tuple[float, float], half_size_px: float, box_px: float,
                            config: ReadoutConfig) -> Readout | None:
    """The centre–surround peak of the compensated events in the window (module notes).

    Args:
        buffer: the recent events (read at its newest epoch's end).
        camera: the intrinsics.
        centre: the prediction ``(x, y)`` px.
        half_size_px: the window's half size, px.
        box_px: the target's size (the last CNN box's √(w·h)), px.
        config: the settings.

    Returns:
        The :class:`Readout`, or ``None`` when nothing in the window reaches ``min_events``.
    """
    c = int(np.clip(round(box_px), config.min_box_px, config.max_box_px))
    hc = max(c // 2, 1)
    hs = max(int(round(hc * config.surround_factor)), hc + 1)
    half = int(math.ceil(half_size_px))
    x, y, _ = buffer.compensated(camera, centre, half + hs)
    if x.size == 0:
        return None
    size = 2 * (half + hs) + 1
    x0 = int(round(centre[0])) - half - hs
    y0 = int(round(centre[1])) - half - hs
    img = _window_counts(x, y, x0, y0, size)
    inner = _box_sums(img, hc)
    outer = _box_sums(img, hs)
    a_in, a_out = (2 * hc + 1) ** 2, (2 * hs + 1) ** 2
    resp = inner - (outer - inner) * (a_in / (a_out - a_in))
    # candidates: centres inside the window proper
    core = resp[hs:hs + 2 * half + 1, hs:hs + 2 * half + 1]
    k = int(np.argmax(core))
    r, q = divmod(k, core.shape[1])
    best = float(core[r, q])
    if not best >= config.min_events:
        return None
    # the centroid of the events in the centre box at the peak
    py, px = r + hs, q + hs
    patch = img[py - hc:py + hc + 1, px - hc:px + hc + 1]
    total = float(patch.sum())
    gy, gx = np.mgrid[-hc:hc + 1, -hc:hc + 1]
    dx = float((patch * gx).sum() / total) if total > 0 else 0.0
    dy = float((patch * gy).sum() / total) if total > 0 else 0.0
    return Readout((x0 + px + dx, y0 + py + dy), best)


def falanga_readout(buffer: EventBuffer, camera: Camera,
                    centre: tuple[float, float], half_size_px: float, box_px: float,
                    config: ReadoutConfig) -> Readout | None:
    """Falanga et al.'s detector in the window: compensated events, the normalised
    mean-timestamp image ``ρ = (T̄ − min T̄) / (max T̄ − min T̄)`` over active pixels,
    thresholded at ``falanga_threshold``, the largest 8-connected cluster's centroid.

    Args: as :func:`centre_surround_readout` (``box_px`` unused but for the signature).

    Returns:
        The :class:`Readout` (strength: events in the cluster), or ``None``.
    """
    import cv2

    del box_px
    half = int(math.ceil(half_size_px))
    x, y, t = buffer.compensated(camera, centre, half)
    if x.size == 0:
        return None
    size = 2 * half + 1
    x0 = int(round(centre[0])) - half
    y0 = int(round(centre[1])) - half
    xi = np.floor(x + 0.5).astype(np.int64) - x0
    yi = np.floor(y + 0.5).astype(np.int64) - y0
    ok = (xi >= 0) & (xi < size) & (yi >= 0) & (yi < size)
    xi, yi, tt = xi[ok], yi[ok], t[ok].astype(np.float64)
    if xi.size == 0:
        return None
    count = np.zeros((size, size))
    tsum = np.zeros((size, size))
    np.add.at(count, (yi, xi), 1.0)
    np.add.at(tsum, (yi, xi), tt - float(tt.min()))
    active = count > 0
    mean_t = np.where(active, tsum / np.maximum(count, 1.0), 0.0)
    lo, hi = float(mean_t[active].min()), float(mean_t[active].max())
    rho = np.where(active, (mean_t - lo) / (hi - lo) if hi > lo else 1.0, 0.0)
    mask = (active & (rho > config.falanga_threshold)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    best, best_events = -1, 0.0
    for lab in range(1, n):
        ev = float(count[labels == lab].sum())
        if ev > best_events:
            best, best_events = lab, ev
    if best_events < config.min_events:
        return None
    sel = labels == best
    gy, gx = np.nonzero(sel)
    w = count[sel]
    return Readout((x0 + float((gx * w).sum() / w.sum()), y0 + float((gy * w).sum() / w.sum())),
                   best_events)


def readout_function(kind: str):
    """The readout of a :data:`READOUTS` name."""
    if kind == "centre-surround":
        return centre_surround_readout
    if kind == "falanga":
        return falanga_readout
    raise ValueError(f"readout must be one of {READOUTS}; got {kind!r}")


__all__ = ["READOUTS", "EventBuffer", "Readout", "ReadoutConfig", "centre_surround_readout",
           "falanga_readout", "readout_function", "window_half_size_px"]
