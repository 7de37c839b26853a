"""Synthetic ego-motion scenes for testing and calibrating the filter.

A binary, periodic texture translates across the sensor at a known image-plane velocity (the
static world seen by a rotating camera) and, optionally, a disk with a fine random texture (the
prey) moves independently, bouncing off the sensor borders. The scene is rendered in steps of at
most one pixel of motion; a pixel emits an event whenever its binary value changes (ON when it
turns bright), at the step's time plus a seeded jitter inside the step. Optional uniform
background-activity noise. Deterministic for a seed.

Two textures: ``"mondrian"`` (default) — axis-aligned cells of random size and colour, the
situation the filter is designed for: an edge moving across its own orientation leaves a run as
wide as the sweep; ``"blobs"`` — smoothed white noise, thresholded: edges of every orientation.
Edges nearly parallel to the motion leave long runs *along* it (the aperture problem), which the
orthogonal pass, without velocity inhibition, does not cancel; expect the filter to need tables
close to the span on such scenes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spikefuse.events.recording import GroundTruth, Recording
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import make_events


@dataclass(frozen=True)
class SceneConfig:
    """A synthetic scene.

    Attributes:
        width, height: sensor size in px.
        duration_us: length of the recording in µs.
        velocity_px_s: image-plane velocity ``(v_x, v_y)`` of the background in px/s (signed; the
            recording's self-velocity is its magnitude per axis).
        texture: ``"mondrian"`` or ``"blobs"`` (module docstring).
        texture_scale_px: ``"mondrian"``: smallest cell side in px (cells are 1–2.5× that);
            ``"blobs"``: Gaussian σ of the smoothing in px.
        texture_fill: fraction of the background that is bright (0 < fill < 1).
        prey: whether the moving disk is present.
        prey_radius_px: its radius in px.
        prey_start: its initial centre ``(x, y)`` px; the sensor centre when ``None``.
        prey_velocity_px_s: its image-plane velocity ``(u_x, u_y)`` in px/s.
        noise_rate_hz: background-activity noise per pixel in Hz (0 = none).
        step_us: render step in µs; ``None`` → the time of one pixel of the fastest motion
            (clipped to 20 … 1000 µs).
        seed: random seed (texture, prey texture, jitter, noise).
    """

    width: int = 128
    height: int = 96
    duration_us: int = 200_000
    velocity_px_s: tuple[float, float] = (1000.0, 0.0)
    texture: str = "mondrian"
    texture_scale_px: float = 12.0
    texture_fill: float = 0.5
    prey: bool = False
    prey_radius_px: float = 8.0
    prey_start: tuple[float, float] | None = None
    prey_velocity_px_s: tuple[float, float] = (2500.0, -1800.0)
    noise_rate_hz: float = 0.0
    step_us: int | None = None
    seed: int = 0

    def __post_init__(self):
        if self.width < 1 or self.height < 1 or self.duration_us < 1:
            raise ValueError("SceneConfig: width, height and duration_us must be ≥ 1")
        if not 0 < self.texture_fill < 1:
            raise ValueError(f"SceneConfig.texture_fill must be in (0, 1); got {self.texture_fill}")
        if self.texture_scale_px <= 0 or self.prey_radius_px <= 0:
            raise ValueError("SceneConfig: texture_scale_px and prey_radius_px must be > 0")
        if self.texture not in ("mondrian", "blobs"):
            raise ValueError(f"SceneConfig.texture must be 'mondrian' or 'blobs'; got "
                             f"{self.texture!r}")
        if self.noise_rate_hz < 0:
            raise ValueError("SceneConfig.noise_rate_hz must be ≥ 0")


def periodic_texture(height: int, width: int, scale_px: float, fill: float,
                     rng: np.random.Generator) -> np.ndarray:
    """Binary periodic texture: white noise smoothed by a Gaussian of σ = ``scale_px`` (via FFT,
    so it wraps around), thresholded so that ``fill`` of it is 1.

    Returns:
        uint8 ``(height, width)`` array of 0/1.
    """
    noise = rng.standard_normal((height, width))
    fy = np.fft.fftfreq(height)[:, None]
    fx = np.fft.fftfreq(width)[None, :]
    gain = np.exp(-2.0 * (math.pi * scale_px) ** 2 * (fx**2 + fy**2))
    smooth = np.real(np.fft.ifft2(np.fft.fft2(noise) * gain))
    return (smooth > np.quantile(smooth, 1.0 - fill)).astype(np.uint8)


def mondrian_texture(height: int, width: int, cell_px: float, fill: float,
                     rng: np.random.Generator) -> np.ndarray:
    """Binary periodic texture of axis-aligned cells: columns and rows of random widths in
    ``[cell_px, 2.5·cell_px]`` px, each cell bright with probability ``fill``.

    Args:
        height, width: the smallest canvas size wanted (px).
        cell_px: smallest cell side (px).
        fill: probability that a cell is bright.
        rng: random generator.

    Returns:
        uint8 array of 0/1 at least ``(height, width)``: its size is a whole number of cells, so
        it tiles periodically without a narrower seam cell.
    """
    lo, hi = max(1, int(round(cell_px))), max(1, int(round(2.5 * cell_px)))

    def cuts(n):
        sizes = []
        while sum(sizes) < n:
            sizes.append(int(rng.integers(lo, hi + 1)))
        return np.repeat(np.arange(len(sizes)), sizes), len(sizes)

    ri, nr = cuts(height)
    ci, nc = cuts(width)
    cells = (rng.random((nr, nc)) < fill).astype(np.uint8)
    return cells[ri[:, None], ci[None, :]]


def _bounce(p0: float, u: float, t_s: float, lo: float, hi: float) -> float:
    """Position at ``t_s`` of a point moving at ``u`` from ``p0``, reflecting off ``[lo, hi]``."""
    if hi <= lo:
        return lo
    span = hi - lo
    q = (p0 - lo + u * t_s) % (2 * span)
    return lo + (q if q <= span else 2 * span - q)


@dataclass(frozen=True, eq=False)
class SyntheticScene:
    """A rendered scene: the recording and the prey's track.

    Attributes:
        recording: events, constant self-velocity ``(|v_x|, |v_y|)`` and (with a prey) ground
            truth per render step.
        config: the scene settings.
        prey_t_us: render-step times in µs (``(N,)``), empty without a prey.
        prey_center: integer disk centres ``(x, y)`` px per step (``(N, 2)``).
    """

    recording: Recording
    config: SceneConfig
    prey_t_us: np.ndarray
    prey_center: np.ndarray

    def prey_center_at(self, t_us: float) -> np.ndarray:
        """Prey centre ``(x, y)`` px held at ``t_us`` (latest step at or before it)."""
        if self.prey_t_us.size == 0:
            raise ValueError("this scene has no prey")
        i = max(int(np.searchsorted(self.prey_t_us, t_us, side="right")) - 1, 0)
        return self.prey_center[i].astype(np.float64)

    def prey_mean_center(self, t0_us: int, t1_us: int) -> np.ndarray:
        """Mean prey centre over the render steps in ``[t0_us, t1_us)``."""
        m = (self.prey_t_us >= t0_us) & (self.prey_t_us < t1_us)
        if not m.any():
            return self.prey_center_at(t0_us)
        return self.prey_center[m].mean(axis=0)


def render_scene(cfg: SceneConfig) -> SyntheticScene:
    """Renders the scene into events.

    Args:
        cfg: the scene settings.

    Returns:
        The :class:`SyntheticScene`.
    """
    rng = np.random.default_rng(cfg.seed)
    w, h = cfg.width, cfg.height
    hc, wc = h + 64, w + 64
    if cfg.texture == "mondrian":
        background = mondrian_texture(hc, wc, cfg.texture_scale_px, cfg.texture_fill, rng)
    else:
        background = periodic_texture(hc, wc, cfg.texture_scale_px, cfg.texture_fill, rng)
    hc, wc = background.shape
    prey_tex = rng.integers(0, 2, size=(64, 64), dtype=np.uint8)
    vx, vy = (float(v) for v in cfg.velocity_px_s)
    ux, uy = (float(u) for u in cfg.prey_velocity_px_s)
    speeds = [abs(vx), abs(vy)] + ([abs(ux), abs(uy)] if cfg.prey else [])
    vmax = max(speeds)
    if cfg.step_us is not None:
        step = int(cfg.step_us)
    else:
        step = 1000 if vmax == 0 else int(min(1000, max(20, math.floor(1e6 / vmax))))
    if step < 1:
        raise ValueError("SceneConfig.step_us must be ≥ 1")
    r = float(cfg.prey_radius_px)
    x0, y0 = cfg.prey_start if cfg.prey_start is not None else ((w - 1) / 2, (h - 1) / 2)
    yy, xx = np.mgrid[0:h, 0:w]

    def frame(t_us: int):
        t_s = t_us * 1e-6
        ox = math.floor(vx * t_s)
        oy = math.floor(vy * t_s)
        f = background[(yy - oy) % hc, (xx - ox) % wc]
        if not cfg.prey:
            return f, None
        cx = math.floor(_bounce(x0, ux, t_s, r, w - 1 - r))
        cy = math.floor(_bounce(y0, uy, t_s, r, h - 1 - r))
        disk = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
        f = f.copy()
        f[disk] = prey_tex[(yy[disk] - cy) % 64, (xx[disk] - cx) % 64]
        return f, (cx, cy)

    times = np.arange(0, cfg.duration_us, step, dtype=np.int64)
    prev, c = frame(0)
    centers = [c] if cfg.prey else []
    ts, xs, ys, ps = [], [], [], []
    for t in times[1:]:
        cur, c = frame(int(t))
        if cfg.prey:
            centers.append(c)
        ch = np.nonzero(cur != prev)
        if ch[0].size:
            jitter = rng.integers(0, step, size=ch[0].size)
            ts.append(t + jitter)
            ys.append(ch[0])
            xs.append(ch[1])
            ps.append(cur[ch] > prev[ch])
        prev = cur
    if cfg.noise_rate_hz > 0:
        n = rng.poisson(cfg.noise_rate_hz * w * h * cfg.duration_us * 1e-6)
        ts.append(rng.integers(0, cfg.duration_us, size=n))
        xs.append(rng.integers(0, w, size=n))
        ys.append(rng.integers(0, h, size=n))
        ps.append(rng.integers(0, 2, size=n).astype(bool))
    if ts:
        t_all = np.concatenate(ts)
        order = np.argsort(t_all, kind="stable")
        events = make_events(t_all[order], np.concatenate(xs)[order],
                             np.concatenate(ys)[order], np.concatenate(ps)[order])
    else:
        events = make_events(np.zeros(0, np.int64), np.zeros(0, np.int64),
                             np.zeros(0, np.int64))
    velocity = SampleHoldSeries(np.array([0], dtype=np.int64),
                                np.array([[abs(vx), abs(vy)]], dtype=np.float64),
                                name="self_velocity")
    gt = None
    prey_t = np.zeros(0, dtype=np.int64)
    prey_c = np.zeros((0, 2), dtype=np.int64)
    if cfg.prey:
        prey_t = times
        prey_c = np.asarray(centers, dtype=np.int64)
        box = np.column_stack([prey_c - r, np.full((prey_c.shape[0], 2), 2 * r)])
        gt = GroundTruth(prey_t, prey_c.astype(np.float64), box,
                         np.ones(prey_t.size, dtype=bool))
    rec = Recording(
        events, (w, h), self_velocity=velocity, ground_truth=gt,
        provenance={"generator": "spikefuse.snn.synthetic", "seed": str(cfg.seed)},
    )
    return SyntheticScene(rec, cfg, prey_t, prey_c)


def prey_free_scenes(velocities, seed: int = 0, **scene) -> list[SyntheticScene]:
    """One prey-free scene per background velocity, seeds ``seed, seed + 1, …``.

    Args:
        velocities: ``(v_x, v_y)`` px/s per scene.
        seed: first seed.
        **scene: further :class:`SceneConfig` fields (size, duration, texture …).

    Returns:
        The rendered scenes.
    """
    return [render_scene(SceneConfig(velocity_px_s=tuple(v), seed=seed + i, prey=False, **scene))
            for i, v in enumerate(velocities)]
