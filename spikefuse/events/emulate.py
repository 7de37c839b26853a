"""Frames → events: a DVS emulator (log-intensity interpolation) and frame differencing.

Two ways to turn a sequence of ``(t_us, frame)`` into events, both incremental (``reset`` with
the first frame, then ``step`` per frame, at any non-decreasing times) so a video reader and the
synthetic-world renderer can share them:

- :class:`DvsEmulator` — a v2e/ESIM-style DVS pixel model. Each pixel keeps a memorized
  reference log intensity; between two frames the log intensity is interpolated linearly in
  time, and every crossing of ``reference ± threshold`` is an event at its interpolated
  crossing time. Per-pixel thresholds are drawn once (normal, seeded), an optional refractory
  period holds a pixel in reset after each event, optional background-activity and hot-pixel
  noise is added.
- :class:`FrameDifferencer` — the paper's real-drone mode: one event per pixel whose grey
  level changed by more than a threshold between consecutive frames, at the new frame's time.

Intensity conventions (:func:`to_gray`): frames are grey ``(H, W)`` or RGB ``(H, W, 3)``;
``uint8`` values are grey levels 0–255, ``uint16`` values are scaled to that range, floats are
linear intensities with **1.0 = white** (i.e. 255 grey levels; values above 1 are allowed).
RGB is turned into luma with the ITU-R BT.601 weights ``0.299 R + 0.587 G + 0.114 B`` (the
weights of OpenCV's ``COLOR_RGB2GRAY``), computed in float without rounding. Frame differencing
thresholds grey levels (0–255); the DVS works in ``log(I + log_eps)`` with ``I = grey / 255`` in
``[0, 1]`` (natural log).

Events are :data:`~spikefuse.events.types.EVENT_DTYPE` arrays sorted by time; ties are in pixel
order (row-major: ``y``, then ``x``), noise events after signal events.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numba
import numpy as np

from spikefuse.events.types import check_sensor_size, empty_events

LUMA_BT601 = (0.299, 0.587, 0.114)
"""RGB → luma weights (ITU-R BT.601, as OpenCV's ``COLOR_RGB2GRAY``)."""

_CROSS_TOL = 1e-6
"""Relative slack (in thresholds) when counting crossings, so that a change of exactly
``k·threshold`` yields ``k`` events despite floating-point rounding."""

_NEVER = np.iinfo(np.int64).min // 4


# --------------------------------------------------------------------------------------------
# Intensity
# --------------------------------------------------------------------------------------------


def to_gray(frame) -> np.ndarray:
    """Converts a frame to grey levels on the 0–255 scale.

    Args:
        frame: ``(H, W)`` grey or ``(H, W, 3)`` RGB (``(H, W, 1)`` is read as grey); ``uint8``
            (grey levels 0–255), ``uint16`` (scaled by 255/65535) or float (linear intensity,
            1.0 = white = 255 grey levels).

    Returns:
        float64 ``(H, W)`` grey levels (255 = white); RGB via BT.601 luma
        (:data:`LUMA_BT601`). Always a new array.

    Raises:
        ValueError: for other shapes or dtypes, or non-finite values.
    """
    arr = np.asarray(frame)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 3 and arr.shape[2] == 3:
        gray = (
            LUMA_BT601[0] * arr[:, :, 0].astype(np.float64)
            + LUMA_BT601[1] * arr[:, :, 1].astype(np.float64)
            + LUMA_BT601[2] * arr[:, :, 2].astype(np.float64)
        )
        kind_source = arr
    elif arr.ndim == 2:
        gray = arr.astype(np.float64)  # always a copy
        kind_source = arr
    else:
        raise ValueError(
            f"a frame must be grey (H, W) or RGB (H, W, 3); got shape {arr.shape}"
        )
    dtype = kind_source.dtype
    if dtype == np.uint8:
        return gray
    if dtype == np.uint16:
        gray *= 255.0 / 65535.0
        return gray
    if dtype.kind == "f":
        if not np.all(np.isfinite(gray)):
            raise ValueError("a frame holds non-finite intensities")
        if gray.size and gray.min() < 0:
            raise ValueError(f"a frame holds negative intensities (min {gray.min()})")
        gray *= 255.0
        return gray
    raise ValueError(
        f"frames must be uint8, uint16 or float; got dtype {dtype} (convert first)"
    )


def log_intensity(gray: np.ndarray, log_eps: float) -> np.ndarray:
    """The DVS's log intensity ``log(gray/255 + log_eps)`` (natural log).

    Args:
        gray: grey levels on the 0–255 scale, ``(H, W)`` (see :func:`to_gray`).
        log_eps: offset added to the normalized intensity (``[0, 1]``) before the log, > 0.

    Returns:
        float64 ``(H, W)`` log intensity.
    """
    if not (log_eps > 0):
        raise ValueError(f"log_eps must be > 0; got {log_eps}")
    out = np.asarray(gray, dtype=np.float64) / 255.0
    out += log_eps
    return np.log(out, out=out)


# --------------------------------------------------------------------------------------------
# Frame differencing
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameDifferenceConfig:
    """Settings of frame differencing (the paper's real-drone mode).

    Attributes:
        threshold: grey-level change (0–255 scale, :func:`to_gray`) a pixel must exceed
            (strictly) between consecutive frames to emit an event. Default 15 (≈ 6 % of the
            range; the paper does not give its value).
    """

    threshold: float = 15.0

    def __post_init__(self):
        if not (math.isfinite(self.threshold) and self.threshold >= 0):
            raise ValueError(
                f"FrameDifferenceConfig.threshold must be a finite grey level ≥ 0; got "
                f"{self.threshold!r}"
            )


def frame_difference_events(prev_gray, gray, t_us: int, threshold: float) -> np.ndarray:
    """Events where the grey level changed by more than ``threshold`` between two frames.

    Args:
        prev_gray: the previous frame, grey ``(H, W)`` or RGB ``(H, W, 3)`` (see
            :func:`to_gray`; grey levels 0–255).
        gray: the new frame, same shape.
        t_us: the new frame's time (µs); every event gets it.
        threshold: grey levels (0–255); a pixel fires iff ``|gray − prev_gray| > threshold``.

    Returns:
        Events (:data:`EVENT_DTYPE`), one per changed pixel, in row-major pixel order, ``p = 1``
        (ON) where the intensity rose, 0 (OFF) where it fell.

    Raises:
        ValueError: when the shapes differ or ``threshold`` is negative.
    """
    if not (threshold >= 0):
        raise ValueError(f"threshold must be ≥ 0 grey levels; got {threshold}")
    a = to_gray(prev_gray)
    b = to_gray(gray)
    if a.shape != b.shape:
        raise ValueError(f"frames differ in shape: {a.shape} then {b.shape}")
    return _difference_events(a, b, t_us, threshold)


def _difference_events(a: np.ndarray, b: np.ndarray, t_us: int, threshold: float) -> np.ndarray:
    """:func:`frame_difference_events` on grey levels already converted by :func:`to_gray`."""
    diff = b - a
    ys, xs = np.nonzero(np.abs(diff) > threshold)
    out = empty_events(ys.size)
    out["t"] = int(t_us)
    out["x"] = xs
    out["y"] = ys
    out["p"] = diff[ys, xs] > 0
    return out


class FrameDifferencer:
    """Stateful frame differencing with the same ``reset``/``step`` interface as the DVS.

    Args:
        config: the settings.
        sensor_size: ``(W, H)`` in px; frames must be ``(H, W)`` or ``(H, W, 3)``.
    """

    def __init__(self, config: FrameDifferenceConfig | None = None, sensor_size=None):
        self.config = FrameDifferenceConfig() if config is None else config
        if not isinstance(self.config, FrameDifferenceConfig):
            raise ValueError(f"config must be a FrameDifferenceConfig; got {self.config!r}")
        if sensor_size is None:
            raise ValueError("sensor_size (W, H) is required")
        self.sensor_size = check_sensor_size(sensor_size)
        self._prev: np.ndarray | None = None
        self.t_us: int | None = None

    def reset(self, first_frame, t_us: int) -> None:
        """Starts a new stream at ``first_frame`` (time ``t_us`` µs); emits nothing."""
        self._prev = _checked_gray(first_frame, self.sensor_size)
        self.t_us = int(t_us)

    def step(self, frame, t_us: int) -> np.ndarray:
        """Events between the previous frame and ``frame`` (at ``t_us`` µs).

        The first call without :meth:`reset` resets and returns no events.

        Raises:
            ValueError: for a frame of the wrong size or a time before the previous frame's.
        """
        gray = _checked_gray(frame, self.sensor_size)
        t_us = int(t_us)
        if self._prev is None:
            self._prev, self.t_us = gray, t_us
            return empty_events()
        _check_time(self.t_us, t_us)
        ev = _difference_events(self._prev, gray, t_us, self.config.threshold)
        self._prev, self.t_us = gray, t_us
        return ev


# --------------------------------------------------------------------------------------------
# DVS emulation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DvsConfig:
    """Settings of the DVS pixel model (defaults: v2e's thresholds 0.15, sigma 0.03).

    Attributes:
        on_threshold: mean ON contrast threshold (log-intensity step, natural log).
        off_threshold: mean OFF contrast threshold (magnitude).
        threshold_sigma: per-pixel standard deviation of both thresholds (normal, drawn once
            per emulator from ``seed``; ON and OFF drawn independently); 0 for uniform pixels.
        min_threshold: thresholds are clipped to at least this (keeps them positive).
        refractory_us: after an event a pixel is held in reset for this long (µs): it emits
            nothing, and when released its reference is the log intensity at that instant
            (what a real pixel does; the change during the period is lost). 0 disables it; then
            the reference moves by exactly one threshold per event (ESIM/v2e). Default 100 µs.
        noise_rate_hz: background-activity rate per pixel (events/s/pixel), Poisson, uniform
            over pixels and time, random polarity. Default 0.
        hot_pixel_fraction: fraction of pixels (chosen once from ``seed``) that fire ON events
            at ``hot_pixel_rate_hz`` regardless of the scene. Default 0.
        hot_pixel_rate_hz: event rate of a hot pixel (events/s).
        log_eps: offset added to the normalized intensity (grey/255, ``[0, 1]``) before the
            log; larger values damp events in dark, noisy regions. Default 0.02 (≈ 5 grey
            levels).
        seed: seeds thresholds, hot pixels and noise; ``None`` draws fresh entropy.

    Noise and hot-pixel events are added to the output; they do not move a pixel's reference
    nor respect its refractory period.
    """

    on_threshold: float = 0.15
    off_threshold: float = 0.15
    threshold_sigma: float = 0.03
    min_threshold: float = 0.01
    refractory_us: int = 100
    noise_rate_hz: float = 0.0
    hot_pixel_fraction: float = 0.0
    hot_pixel_rate_hz: float = 100.0
    log_eps: float = 0.02
    seed: int | None = 0

    def __post_init__(self):
        for name in ("on_threshold", "off_threshold", "min_threshold", "log_eps"):
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"DvsConfig.{name} must be a positive number; got {v!r}")
        for name in ("threshold_sigma", "noise_rate_hz", "hot_pixel_rate_hz"):
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v >= 0):
                raise ValueError(f"DvsConfig.{name} must be a number ≥ 0; got {v!r}")
        if not (0 <= self.hot_pixel_fraction <= 1):
            raise ValueError(
                f"DvsConfig.hot_pixel_fraction must be in [0, 1]; got {self.hot_pixel_fraction!r}"
            )
        r = self.refractory_us
        if isinstance(r, bool) or int(r) != r or r < 0:
            raise ValueError(f"DvsConfig.refractory_us must be an integer ≥ 0 µs; got {r!r}")
        if self.seed is not None and (isinstance(self.seed, bool) or int(self.seed) != self.seed):
            raise ValueError(f"DvsConfig.seed must be an integer or None; got {self.seed!r}")


def draw_thresholds(
    config: DvsConfig, shape: tuple[int, int], rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ON and OFF thresholds: normal around the means, clipped to ``min_threshold``.

    Args:
        config: the settings (means, sigma, minimum).
        shape: ``(H, W)``.
        rng: the generator to draw from.

    Returns:
        ``(on, off)``, float64 ``(H, W)`` each, in log-intensity units.
    """
    on = np.full(shape, float(config.on_threshold))
    off = np.full(shape, float(config.off_threshold))
    if config.threshold_sigma > 0:
        on += rng.normal(0.0, config.threshold_sigma, shape)
        off += rng.normal(0.0, config.threshold_sigma, shape)
    return np.maximum(on, config.min_threshold), np.maximum(off, config.min_threshold)


@numba.njit(cache=True, nogil=True)
def _dvs_kernel(log0, log1, t0, t1, ref, release, th_on, th_off, refractory, tol):
    """Crossings of every pixel between two frames; updates ``ref``/``release`` in place.

    All arrays are flat (one entry per pixel). ``release[i] > t0`` means the pixel is held in
    reset until ``release[i]`` µs. Returns ``(t, pixel, p)`` in pixel order, each pixel's
    events in time order.
    """
    n_pix = log0.shape[0]
    dt = t1 - t0
    # Upper bound on a pixel's events: max(|log1 − ref|, |log1 − log0|)/θ + 2. A pixel whose
    # log intensity did not change emits nothing.
    cap = 0
    for i in range(n_pix):
        d = log1[i] - log0[i]
        if d != 0.0:
            th = min(th_on[i], th_off[i])
            cap += int(math.floor(max(abs(log1[i] - ref[i]), abs(d)) / th)) + 2
    out_t = np.empty(cap, dtype=np.int64)
    out_pix = np.empty(cap, dtype=np.int64)
    out_p = np.empty(cap, dtype=np.int8)
    n = 0
    for i in range(n_pix):
        a = log0[i]
        b = log1[i]
        d = b - a
        r = ref[i]
        if release[i] > t0:  # held in reset, pending release
            tr = release[i]
            if tr > t1:
                continue
            r = a + d * ((tr - t0) / dt)
            ts = tr
        else:
            ts = t0
        if d == 0.0:
            ref[i] = r
            continue
        if d > 0:
            th = th_on[i]
            pol = 1
        else:
            th = th_off[i]
            pol = 0
        if refractory == 0:
            k = int(math.floor(abs(b - r) / th + tol)) if (b - r) * d > 0 else 0
            for j in range(1, k + 1):
                level = r + j * th if pol == 1 else r - j * th
                frac = (level - a) / d
                if frac > 1.0:
                    frac = 1.0
                elif frac < 0.0:
                    frac = 0.0
                if n >= cap:
                    raise RuntimeError("DVS kernel: event buffer overflow")
                out_t[n] = t0 + int(math.floor(frac * dt + 0.5))
                out_pix[n] = i
                out_p[n] = pol
                n += 1
            ref[i] = r + k * th if pol == 1 else r - k * th
        else:
            while True:
                excess = (b - r) if pol == 1 else (r - b)
                if excess < th * (1.0 - tol):
                    break
                level = r + th if pol == 1 else r - th
                frac = (level - a) / d
                if frac > 1.0:
                    frac = 1.0
                elif frac < 0.0:
                    frac = 0.0
                tc = t0 + int(math.floor(frac * dt + 0.5))
                if tc < ts:
                    tc = ts
                if n >= cap:
                    raise RuntimeError("DVS kernel: event buffer overflow")
                out_t[n] = tc
                out_pix[n] = i
                out_p[n] = pol
                n += 1
                r = level
                tr = tc + refractory
                release[i] = tr
                if tr > t1:
                    break
                r = a + d * ((tr - t0) / dt)
                ts = tr
            ref[i] = r
    return out_t[:n], out_pix[:n], out_p[:n]


@numba.njit(cache=True, nogil=True)
def _fill_sorted(t, pix, p, t_lo, n_bins, width, out):
    """Counting sort of events by time (stable: ties keep their order) into ``out``."""
    counts = np.zeros(n_bins + 1, dtype=np.int64)
    for k in range(t.shape[0]):
        counts[t[k] - t_lo + 1] += 1
    for b in range(1, n_bins + 1):
        counts[b] += counts[b - 1]
    for k in range(t.shape[0]):
        j = counts[t[k] - t_lo]
        counts[t[k] - t_lo] = j + 1
        rec = out[j]
        rec.t = t[k]
        rec.x = pix[k] % width
        rec.y = pix[k] // width
        rec.p = p[k]


@numba.njit(cache=True, nogil=True)
def _fill_ordered(t, pix, p, order, width, out):
    for j in range(order.shape[0]):
        k = order[j]
        rec = out[j]
        rec.t = t[k]
        rec.x = pix[k] % width
        rec.y = pix[k] // width
        rec.p = p[k]


def _events_from_pixels(t, pix, p, width) -> np.ndarray:
    """Events from flat pixel indices, sorted by time (stable: ties keep pixel order)."""
    out = empty_events(t.size)
    if t.size == 0:
        return out
    t_lo, t_hi = int(t.min()), int(t.max())
    n_bins = t_hi - t_lo + 1
    if n_bins <= 4 * t.size + (1 << 20):
        _fill_sorted(t, pix, p, t_lo, n_bins, int(width), out)
    else:
        _fill_ordered(t, pix, p, np.argsort(t, kind="stable"), int(width), out)
    return out


def dvs_interval_events(
    log_prev: np.ndarray,
    log_new: np.ndarray,
    t0_us: int,
    t1_us: int,
    reference: np.ndarray,
    on_thresholds,
    off_thresholds,
    *,
    refractory_us: int = 0,
    release_us: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The DVS events between two frames, as a pure function of the pixel state.

    The log intensity of each pixel moves linearly from ``log_prev`` at ``t0_us`` to ``log_new``
    at ``t1_us``. With ``refractory_us = 0`` a pixel emits an ON event each time it crosses
    ``reference + k·θ_on`` (k = 1, 2, …), at the interpolated crossing time rounded to the µs,
    and its reference moves to the last level crossed (OFF alike with ``θ_off``). With a
    refractory period, after each event the pixel is held in reset until ``t + refractory_us``
    and its reference is then the log intensity at release.

    Args:
        log_prev: log intensity at ``t0_us``, float ``(H, W)``.
        log_new: log intensity at ``t1_us``, float ``(H, W)``.
        t0_us: time of the previous frame (µs).
        t1_us: time of the new frame (µs), ``≥ t0_us``.
        reference: each pixel's memorized log intensity, float ``(H, W)``.
        on_thresholds: ON thresholds, scalar or ``(H, W)`` (log units, > 0).
        off_thresholds: OFF thresholds (magnitudes), scalar or ``(H, W)``.
        refractory_us: refractory period (µs, ≥ 0).
        release_us: per-pixel end of the current reset hold (µs), int64 ``(H, W)``; a pixel
            with ``release_us > t0_us`` is held until then. ``None``: none held.

    Returns:
        ``(events, new_reference, new_release_us)``: events in ``[t0_us, t1_us]`` sorted by time
        (ties in row-major pixel order), and the updated state (new arrays; the inputs are not
        modified).

    Raises:
        ValueError: for mismatched shapes, ``t1_us < t0_us``, non-positive thresholds.
    """
    log_prev = np.asarray(log_prev, dtype=np.float64)
    log_new = np.asarray(log_new, dtype=np.float64)
    if log_prev.ndim != 2 or log_prev.shape != log_new.shape:
        raise ValueError(f"log frames must be (H, W) of one shape; got {log_prev.shape}, "
                         f"{log_new.shape}")
    shape = log_prev.shape
    ref = np.array(reference, dtype=np.float64)
    if ref.shape != shape:
        raise ValueError(f"reference has shape {ref.shape}; expected {shape}")
    th_on = np.broadcast_to(np.asarray(on_thresholds, dtype=np.float64), shape)
    th_off = np.broadcast_to(np.asarray(off_thresholds, dtype=np.float64), shape)
    if not (np.all(th_on > 0) and np.all(th_off > 0)):
        raise ValueError("thresholds must be > 0")
    _check_time(int(t0_us), int(t1_us))
    r = int(refractory_us)
    if r < 0:
        raise ValueError(f"refractory_us must be ≥ 0; got {refractory_us}")
    release = (
        np.full(shape, _NEVER, dtype=np.int64)
        if release_us is None
        else np.array(release_us, dtype=np.int64)
    )
    if release.shape != shape:
        raise ValueError(f"release_us has shape {release.shape}; expected {shape}")
    ref_flat = ref.reshape(-1)
    rel_flat = release.reshape(-1)
    t, pix, p = _dvs_kernel(
        log_prev.reshape(-1), log_new.reshape(-1), int(t0_us), int(t1_us), ref_flat, rel_flat,
        np.ascontiguousarray(th_on).reshape(-1), np.ascontiguousarray(th_off).reshape(-1),
        r, _CROSS_TOL,
    )
    return _events_from_pixels(t, pix, p, shape[1]), ref, release


class DvsEmulator:
    """An incremental DVS emulator (v2e/ESIM-style pixel model, see :class:`DvsConfig`).

    Feed it frames at any non-decreasing times: :meth:`reset` with the first, then
    :meth:`step` with each next one; every step returns the events between the previous frame
    and the new one, sorted by time. Between frames the log intensity ``log(I + log_eps)`` is
    interpolated linearly in time; each pixel emits as many events as thresholds were crossed,
    each at its crossing time (rounded to the µs, so in ``[t_prev, t_new]``). Per-pixel thresholds
    and hot pixels are drawn at construction from ``config.seed``; the noise generator restarts
    from the seed at each :meth:`reset`, so one config and one frame sequence give the same
    events every time.

    Args:
        config: the settings (default :class:`DvsConfig`).
        sensor_size: ``(W, H)`` in px; frames must be ``(H, W)`` grey or ``(H, W, 3)`` RGB.

    Attributes:
        on_thresholds, off_thresholds: per-pixel thresholds, float64 ``(H, W)``.
        hot_pixels: bool ``(H, W)`` mask of hot pixels.
        reference: each pixel's memorized log intensity, ``(H, W)`` (after :meth:`reset`).
        t_us: time of the last frame (µs), ``None`` before :meth:`reset`.
    """

    def __init__(self, config: DvsConfig | None = None, sensor_size=None):
        self.config = DvsConfig() if config is None else config
        if not isinstance(self.config, DvsConfig):
            raise ValueError(f"config must be a DvsConfig; got {self.config!r}")
        if sensor_size is None:
            raise ValueError("sensor_size (W, H) is required")
        self.sensor_size = check_sensor_size(sensor_size)
        width, height = self.sensor_size
        shape = (height, width)
        seq = np.random.SeedSequence(self.config.seed)
        s_thresh, s_hot, self._noise_seed = seq.spawn(3)
        self.on_thresholds, self.off_thresholds = draw_thresholds(
            self.config, shape, np.random.default_rng(s_thresh)
        )
        self.hot_pixels = np.zeros(shape, dtype=bool)
        n_hot = int(round(self.config.hot_pixel_fraction * width * height))
        if n_hot:
            idx = np.random.default_rng(s_hot).choice(width * height, n_hot, replace=False)
            self.hot_pixels.reshape(-1)[idx] = True
        self._hot_idx = np.flatnonzero(self.hot_pixels.reshape(-1))
        self._th_on_flat = self.on_thresholds.reshape(-1)
        self._th_off_flat = self.off_thresholds.reshape(-1)
        self.reference: np.ndarray | None = None
        self._log: np.ndarray | None = None
        self._release: np.ndarray | None = None
        self._noise_rng: np.random.Generator | None = None
        self.t_us: int | None = None

    def log_frame(self, frame) -> np.ndarray:
        """The log intensity the emulator sees for ``frame``, float64 ``(H, W)``."""
        return log_intensity(_checked_gray(frame, self.sensor_size), self.config.log_eps)

    def reset(self, first_frame, t_us: int) -> None:
        """Starts a new stream: every pixel's reference is ``first_frame``'s log intensity.

        Args:
            first_frame: grey ``(H, W)`` or RGB ``(H, W, 3)`` (see :func:`to_gray`).
            t_us: its time (µs).
        """
        self.reset_log(self.log_frame(first_frame), t_us)

    def log_linear(self, intensity: np.ndarray) -> np.ndarray:
        """The log intensity ``log(I + log_eps)`` of a linear intensity image ``I`` in
        ``[0, 1]`` (float, ``(H, W)``, e.g. a renderer's output), float64 ``(H, W)``, a new
        array: what :meth:`log_frame` gives for the same image up to rounding, without the
        grey-level round trip and checks (the simulator's hot path; the caller guarantees
        finite, non-negative values)."""
        arr = np.asarray(intensity)
        if arr.shape != (self.sensor_size[1], self.sensor_size[0]):
            raise ValueError(f"intensity is {arr.shape}; the sensor is "
                             f"{(self.sensor_size[1], self.sensor_size[0])}")
        out = np.add(arr, float(self.config.log_eps), dtype=np.float64)
        return np.log(out, out=out)

    def reset_log(self, log: np.ndarray, t_us: int) -> None:
        """:meth:`reset` with the first frame's log intensity already computed (float64
        ``(H, W)``, see :meth:`log_frame` / :meth:`log_linear`; kept, not copied)."""
        self._log = log
        self.reference = self._log.copy()
        self._release = np.full(self._log.shape, _NEVER, dtype=np.int64)
        self._noise_rng = np.random.default_rng(self._noise_seed)
        self.t_us = int(t_us)

    def step(self, frame, t_us: int) -> np.ndarray:
        """Events between the previous frame and ``frame`` at ``t_us`` µs.

        The first call without :meth:`reset` resets with ``frame`` and returns no events.

        Args:
            frame: grey ``(H, W)`` or RGB ``(H, W, 3)`` (see :func:`to_gray`).
            t_us: its time (µs), ≥ the previous frame's.

        Returns:
            Events (:data:`EVENT_DTYPE`) with ``t_prev ≤ t ≤ t_us`` (a crossing within 0.5 µs
            of the previous frame rounds to its time), sorted by time; consecutive steps
            therefore concatenate into a time-sorted stream.

        Raises:
            ValueError: for a frame of the wrong size or a time before the previous frame's.
        """
        if self._log is None:
            self.reset(frame, t_us)
            return empty_events()
        return self.step_log(self.log_frame(frame), t_us)

    def step_log(self, new_log: np.ndarray, t_us: int) -> np.ndarray:
        """:meth:`step` with the new frame's log intensity already computed (float64
        ``(H, W)``, see :meth:`log_frame` / :meth:`log_linear`; kept, not copied). The first
        call without a reset resets and returns no events."""
        t_us = int(t_us)
        if self._log is None:
            self.reset_log(new_log, t_us)
            return empty_events()
        _check_time(self.t_us, t_us)
        t, pix, p = _dvs_kernel(
            self._log.reshape(-1), new_log.reshape(-1), self.t_us, t_us,
            self.reference.reshape(-1), self._release.reshape(-1),
            self._th_on_flat, self._th_off_flat, int(self.config.refractory_us), _CROSS_TOL,
        )
        noise = self._noise(self.t_us, t_us)
        if noise is not None:
            t = np.concatenate([t, noise[0]])
            pix = np.concatenate([pix, noise[1]])
            p = np.concatenate([p, noise[2]])
        self._log = new_log
        self.t_us = t_us
        return _events_from_pixels(t, pix, p, self.sensor_size[0])

    def _noise(self, t0: int, t1: int):
        dt = t1 - t0
        if dt <= 0:
            return None
        cfg = self.config
        rng = self._noise_rng
        parts = []
        n_pix = self.sensor_size[0] * self.sensor_size[1]
        if cfg.noise_rate_hz > 0:
            n = rng.poisson(cfg.noise_rate_hz * n_pix * dt * 1e-6)
            parts.append((
                rng.integers(t0 + 1, t1 + 1, n, dtype=np.int64),
                rng.integers(0, n_pix, n, dtype=np.int64),
                rng.integers(0, 2, n, dtype=np.int8),
            ))
        if self._hot_idx.size and cfg.hot_pixel_rate_hz > 0:
            counts = rng.poisson(cfg.hot_pixel_rate_hz * dt * 1e-6, self._hot_idx.size)
            n = int(counts.sum())
            parts.append((
                rng.integers(t0 + 1, t1 + 1, n, dtype=np.int64),
                np.repeat(self._hot_idx, counts).astype(np.int64),
                np.ones(n, dtype=np.int8),
            ))
        if not parts:
            return None
        return tuple(np.concatenate([q[k] for q in parts]) for k in range(3))


def emulate_events(frames, emulator: DvsEmulator | FrameDifferencer) -> np.ndarray:
    """Runs an emulator over a sequence of ``(t_us, frame)`` and concatenates the events.

    Args:
        frames: iterable of ``(t_us, frame)`` with non-decreasing ``t_us``; the first frame
            resets the emulator.
        emulator: a :class:`DvsEmulator` or :class:`FrameDifferencer`.

    Returns:
        All events (:data:`EVENT_DTYPE`), sorted by time.
    """
    chunks = []
    first = True
    for t_us, frame in frames:
        if first:
            emulator.reset(frame, t_us)
            first = False
        else:
            chunks.append(emulator.step(frame, t_us))
    return np.concatenate(chunks) if chunks else empty_events()


def _checked_gray(frame, sensor_size) -> np.ndarray:
    gray = to_gray(frame)
    width, height = sensor_size
    if gray.shape != (height, width):
        raise ValueError(
            f"frame of size {gray.shape[::-1]} (W, H) does not match the sensor {sensor_size}"
        )
    return gray


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _check_time(t_prev: int, t_new: int) -> None:
    if t_new < t_prev:
        raise ValueError(f"frame times must not decrease: {t_new} µs after {t_prev} µs")


__all__ = [
    "LUMA_BT601",
    "DvsConfig",
    "DvsEmulator",
    "FrameDifferenceConfig",
    "FrameDifferencer",
    "draw_thresholds",
    "dvs_interval_events",
    "emulate_events",
    "frame_difference_events",
    "log_intensity",
    "to_gray",
]
