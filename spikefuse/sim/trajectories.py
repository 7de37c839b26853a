"""Prey trajectories: deterministic functions of time and a seed.

A trajectory is built once from a :class:`TrajectoryConfig`, a seed and the predator's
**initial** pose (:meth:`PreyTrajectory.build`); after that ``position(t)``, ``velocity(t)``
and ``state(t)`` are pure functions of time (vectorized over arrays of times). Everything is
defined in the predator's initial **heading frame** — ``forward`` (horizontal, along the
initial heading), ``right`` (horizontal), ``up`` — with origin at the predator's initial camera
centre, then written in the world (x east, y north, z up). The trajectory does not react to the
predator (a closed-loop chase moves the predator, not the prey).

Kinds (all with speed ``≤ speed_m_s`` at every instant; the moving parts at exactly
``speed_m_s`` except the sinusoid's, whose speed oscillates up to it):

- ``straight``: from the start point (``start_distance_m`` ahead, at ``start_bearing_deg``
  right and ``start_elevation_deg`` up) along a seeded direction within ``cone_deg`` of the
  forward axis — flying away from the predator, drifting across the view.
- ``sinusoid``: a seeded mean direction as ``straight`` plus a horizontal sinusoidal swerve
  across it: velocity ``√(1−a²)·v·m + a·v·cos(2πt/P)·w`` (``a = amplitude_frac``), so its
  speed peaks at exactly ``v``.
- ``zigzag`` (evasive): straight legs of seeded durations in
  ``[zigzag_min_s, zigzag_max_s]``, alternately ``±zigzag_angle_deg`` (jittered by ±15 %)
  off a seeded mean direction, at constant speed; a leg that would take the prey's bearing
  (seen from the predator's initial pose) beyond ``keep_in_view_frac`` of the half field of
  view turns back toward the centre instead.
- ``escape``: hovers in view for about ``escape_in_s`` (×0.7–1.3, seeded), flies sideways
  (side seeded, with a seeded climb or dive of up to 10 % of the way) at constant speed until
  its bearing is ``escape_margin_deg`` beyond the half field of view ``view_half_angle_deg``
  (plus its own radius), **leaves the view** and hovers there at least ``escape_out_s``
  (×1–1.5), then flies straight back to its start, **comes back**; then it repeats toward
  the other side. With the default 70° camera the half field of view is 35°.

The prey's heading (``yaw``) is constant: that of the mean direction of travel (quadrotors fly
sideways without turning, and a spinning body would flood the event stream). It tilts toward
its velocity like a real quadrotor (``tilt_rad_per_m_s`` per m/s, clipped at 0.35 rad). The
prey never goes below ``min_altitude_m``: its height is reflected off that floor (speed
unchanged).

Beyond ``horizon_s`` the piecewise trajectories (zigzag, escape) hold their last leg's
velocity; the default horizon (120 s) is far longer than any simulation here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spikefuse.sim.drone import PreyState

TRAJECTORIES = ("straight", "sinusoid", "zigzag", "escape")
"""Names of the prey trajectories."""

MIN_SPEED_M_S = 1.0
MAX_SPEED_M_S = 10.0
"""The speed range the trajectories are designed for (m/s); see :class:`TrajectoryConfig`."""


@dataclass(frozen=True)
class TrajectoryConfig:
    """Settings of a prey trajectory (see the module notes for each kind).

    Attributes:
        kind: one of :data:`TRAJECTORIES`.
        speed_m_s: flight speed (m/s), in ``[1, 10]`` (:data:`MIN_SPEED_M_S`,
            :data:`MAX_SPEED_M_S`).
        start_distance_m: distance of the start point ahead of the predator (m, > 0).
        start_bearing_deg: start point's bearing, right of the optical axis (deg).
        start_elevation_deg: start point's elevation above the horizontal (deg).
        start_spread_deg: seeded spread of the start point: its bearing is shifted by
            ``U(−s, s)`` and its elevation by ``U(−s/2, s/2)`` (deg); 0 = exactly as given
            (variety for datasets).
        cone_deg: half-angle of the cone around ``forward`` the mean direction of ``straight``,
            ``sinusoid`` and ``zigzag`` is drawn from (deg, uniform in azimuth; elevation
            within a quarter of it).
        period_s: period of the sinusoid (s).
        amplitude_frac: share ``a`` of the speed in the sinusoid's swerve, in ``[0, 1)``.
        zigzag_min_s, zigzag_max_s: range of a zigzag leg's duration (s).
        zigzag_angle_deg: angle of a zigzag leg off the mean direction (deg).
        keep_in_view_frac: a zigzag turns back when its bearing would exceed this fraction of
            ``view_half_angle_deg``.
        view_half_angle_deg: half of the predator camera's horizontal field of view (deg).
        escape_in_s: escape: time hovering in view before each exit (s).
        escape_out_s: escape: time spent out of view (s).
        escape_margin_deg: escape: how far beyond the half field of view it goes (deg).
        prey_radius_m: the prey's bounding radius (m), so that "out of view" means wholly out.
        tilt_rad_per_m_s: forward/side tilt per m/s of velocity (rad·s/m).
        min_altitude_m: the prey's floor (m).
        horizon_s: how far the piecewise kinds are generated (s).
    """

    kind: str = "straight"
    speed_m_s: float = 3.0
    start_distance_m: float = 6.0
    start_bearing_deg: float = 0.0
    start_elevation_deg: float = 0.0
    start_spread_deg: float = 0.0
    cone_deg: float = 30.0
    period_s: float = 1.5
    amplitude_frac: float = 0.6
    zigzag_min_s: float = 0.3
    zigzag_max_s: float = 0.8
    zigzag_angle_deg: float = 60.0
    keep_in_view_frac: float = 0.6
    view_half_angle_deg: float = 35.0
    escape_in_s: float = 0.5
    escape_out_s: float = 0.8
    escape_margin_deg: float = 8.0
    prey_radius_m: float = 0.4
    tilt_rad_per_m_s: float = 0.03
    min_altitude_m: float = 0.5
    horizon_s: float = 120.0

    def __post_init__(self):
        if self.kind not in TRAJECTORIES:
            raise ValueError(f"TrajectoryConfig.kind must be one of {TRAJECTORIES}; got "
                             f"{self.kind!r}")
        for name, value in vars(self).items():
            if name == "kind":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                    value):
                raise ValueError(f"TrajectoryConfig.{name} must be a finite number; got {value!r}")
        if not (MIN_SPEED_M_S <= self.speed_m_s <= MAX_SPEED_M_S):
            raise ValueError(f"TrajectoryConfig.speed_m_s must be in [{MIN_SPEED_M_S}, "
                             f"{MAX_SPEED_M_S}] m/s; got {self.speed_m_s!r}")
        for name in ("start_distance_m", "period_s", "zigzag_min_s", "view_half_angle_deg",
                     "horizon_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrajectoryConfig.{name} must be > 0; got "
                                 f"{getattr(self, name)!r}")
        for name in ("escape_in_s", "escape_out_s", "escape_margin_deg", "prey_radius_m",
                     "tilt_rad_per_m_s", "cone_deg", "start_spread_deg"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrajectoryConfig.{name} must be ≥ 0; got "
                                 f"{getattr(self, name)!r}")
        if self.zigzag_max_s < self.zigzag_min_s:
            raise ValueError("TrajectoryConfig.zigzag_max_s must be ≥ zigzag_min_s")
        if not 0 <= self.amplitude_frac < 1:
            raise ValueError(f"TrajectoryConfig.amplitude_frac must be in [0, 1); got "
                             f"{self.amplitude_frac!r}")
        if not 0 < self.keep_in_view_frac <= 1:
            raise ValueError("TrajectoryConfig.keep_in_view_frac must be in (0, 1]")
        if self.view_half_angle_deg + self.escape_margin_deg >= 85:
            raise ValueError("view_half_angle_deg + escape_margin_deg must stay below 85°")


def _direction(az: float, el: float) -> np.ndarray:
    """Unit vector in the heading frame (forward, right, up) at azimuth ``az`` (right) and
    elevation ``el`` (up), rad."""
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


@dataclass(frozen=True, eq=False)
class PreyTrajectory:
    """A built prey trajectory (use :meth:`build`).

    Attributes:
        config: the settings.
        seed: the seed it was built from.
        origin: the predator's initial camera centre (m), ``(3,)``.
        origin_yaw_rad: the predator's initial heading (rad, 0 = north, positive = left).
        frame: heading-frame axes in the world, rows ``forward, right, up``, ``(3, 3)``.
        start: the start point in the heading frame (m), ``(3,)``.
        yaw_rad: the prey's (constant) world heading (rad).
        knots_t: piecewise kinds: knot times (s), ``(K,)``; closed-form kinds: ``(1,)`` zero.
        knots_p: piecewise kinds: knot positions in the heading frame (m), ``(K, 3)``.
        mean_dir: closed-form kinds: mean direction in the heading frame, ``(3,)``.
        swerve_dir: sinusoid: swerve direction in the heading frame, ``(3,)``.
    """

    config: TrajectoryConfig
    seed: int
    origin: np.ndarray
    origin_yaw_rad: float
    frame: np.ndarray
    start: np.ndarray
    yaw_rad: float
    knots_t: np.ndarray
    knots_p: np.ndarray
    mean_dir: np.ndarray
    swerve_dir: np.ndarray

    @classmethod
    def build(cls, config: TrajectoryConfig, seed: int, origin_position,
              origin_yaw_rad: float = 0.0) -> PreyTrajectory:
        """Builds the trajectory for a seed, relative to the predator's initial pose.

        Args:
            config: the settings.
            seed: any integer; the same seed gives the same trajectory.
            origin_position: the predator's initial camera centre in the world (m), ``(3,)``.
            origin_yaw_rad: the predator's initial heading (rad).

        Returns:
            The :class:`PreyTrajectory`.
        """
        cfg = config
        origin = np.asarray(origin_position, dtype=np.float64).reshape(3)
        s, c = math.sin(origin_yaw_rad), math.cos(origin_yaw_rad)
        frame = np.array([[-s, c, 0.0], [c, s, 0.0], [0.0, 0.0, 1.0]])
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED, 7]))
        d0 = cfg.start_distance_m
        bearing, elevation = cfg.start_bearing_deg, cfg.start_elevation_deg
        if cfg.start_spread_deg > 0:  # its own stream: the rest of the draws do not move
            srng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED, 8]))
            bearing += float(srng.uniform(-1, 1)) * cfg.start_spread_deg
            elevation += float(srng.uniform(-0.5, 0.5)) * cfg.start_spread_deg
        start = d0 * _direction(math.radians(bearing), math.radians(elevation))
        cone = math.radians(cfg.cone_deg)
        az = float(rng.uniform(-cone, cone))
        el = float(rng.uniform(-cone / 4, cone / 4))
        mean_dir = _direction(az, el)
        horiz = np.array([mean_dir[0], mean_dir[1], 0.0])
        horiz /= max(np.linalg.norm(horiz), 1e-12)
        swerve = np.array([-horiz[1], horiz[0], 0.0])  # horizontal, perpendicular
        if rng.uniform() < 0.5:
            swerve = -swerve
        knots_t = np.zeros(1)
        knots_p = start[None, :].copy()
        heading_dir = horiz
        if cfg.kind == "zigzag":
            knots_t, knots_p = _zigzag_knots(cfg, start, mean_dir, rng)
        elif cfg.kind == "escape":
            knots_t, knots_p = _escape_knots(cfg, start, rng)
            heading_dir = np.array([1.0, 0.0, 0.0])  # faces the predator's view axis
        world_dir = heading_dir @ frame
        yaw = math.atan2(-world_dir[0], world_dir[1])
        return cls(cfg, int(seed), origin, float(origin_yaw_rad), frame, start, yaw,
                   knots_t, knots_p, mean_dir, swerve)

    # -- heading-frame kinematics ------------------------------------------------------------

    def _local(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        v = cfg.speed_m_s
        t = np.asarray(t, dtype=np.float64)
        if cfg.kind == "straight":
            pos = self.start + t[:, None] * v * self.mean_dir
            vel = np.broadcast_to(v * self.mean_dir, pos.shape).copy()
            return pos, vel
        if cfg.kind == "sinusoid":
            a = cfg.amplitude_frac
            w = 2 * math.pi / cfg.period_s
            vb = v * math.sqrt(1 - a * a)
            pos = (self.start + t[:, None] * vb * self.mean_dir
                   + (a * v / w) * np.sin(w * t)[:, None] * self.swerve_dir)
            vel = vb * self.mean_dir + a * v * np.cos(w * t)[:, None] * self.swerve_dir
            return pos, vel
        kt, kp = self.knots_t, self.knots_p
        i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, kt.size - 2)
        seg_dt = kt[i + 1] - kt[i]
        seg_v = (kp[i + 1] - kp[i]) / seg_dt[:, None]
        pos = kp[i] + (t - kt[i])[:, None] * seg_v
        return pos, seg_v

    # -- world -------------------------------------------------------------------------------

    def position_velocity(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Prey position (m) and velocity (m/s) in the world at time(s) ``t_s`` (s).

        Returns:
            ``(position, velocity)``, each ``(3,)`` for a scalar time or ``(N, 3)``.
        """
        scalar = np.ndim(t_s) == 0
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        pos_l, vel_l = self._local(t)
        pos = self.origin + pos_l @ self.frame
        vel = vel_l @ self.frame
        floor = self.config.min_altitude_m
        below = pos[:, 2] < floor
        pos[below, 2] = 2 * floor - pos[below, 2]
        vel[below, 2] = -vel[below, 2]
        if scalar:
            return pos[0], vel[0]
        return pos, vel

    def position(self, t_s) -> np.ndarray:
        """Prey position (m) at time(s) ``t_s``: ``(3,)`` or ``(N, 3)``."""
        return self.position_velocity(t_s)[0]

    def velocity(self, t_s) -> np.ndarray:
        """Prey velocity (m/s) at time(s) ``t_s``: ``(3,)`` or ``(N, 3)``."""
        return self.position_velocity(t_s)[1]

    def state(self, t_s: float) -> PreyState:
        """The prey's :class:`~spikefuse.sim.drone.PreyState` at ``t_s`` (s): position, the
        constant heading, and a tilt toward its velocity."""
        pos, vel = self.position_velocity(float(t_s))
        s, c = math.sin(self.yaw_rad), math.cos(self.yaw_rad)
        v_fwd = vel[0] * -s + vel[1] * c
        v_right = vel[0] * c + vel[1] * s
        k = self.config.tilt_rad_per_m_s
        pitch = float(np.clip(-k * v_fwd, -0.35, 0.35))
        roll = float(np.clip(k * v_right, -0.35, 0.35))
        return PreyState(pos, self.yaw_rad, True, pitch, roll)

    def maneuver_times_s(self, until_s: float) -> np.ndarray:
        """The prey's manoeuvre instants in ``(0, until_s]``, s: where a piecewise kind
        (zigzag, escape) changes its velocity (knots where the velocity before and after
        differ), and the sinusoid's swerve reversals (``t = P/4 + k·P/2``, its largest lateral
        acceleration); none for ``straight``."""
        cfg = self.config
        if cfg.kind == "straight":
            return np.zeros(0)
        if cfg.kind == "sinusoid":
            k = np.arange(0, int(2 * until_s / cfg.period_s) + 2)
            t = cfg.period_s / 4 + k * cfg.period_s / 2
            return t[(t > 0) & (t <= until_s)]
        kt, kp = self.knots_t, self.knots_p
        out = []
        for i in range(1, kt.size - 1):
            if kt[i] > until_s:
                break
            v0 = (kp[i] - kp[i - 1]) / max(kt[i] - kt[i - 1], 1e-12)
            v1 = (kp[i + 1] - kp[i]) / max(kt[i + 1] - kt[i], 1e-12)
            if np.linalg.norm(v1 - v0) > 1e-6 and kt[i] > 0:
                out.append(float(kt[i]))
        return np.asarray(out)

    def bearing_deg(self, t_s) -> np.ndarray:
        """Horizontal bearing of the prey seen from the predator's **initial** pose, right of
        its initial optical axis (deg); scalar or ``(N,)``."""
        pos = np.atleast_2d(self.position(t_s))
        rel = (pos - self.origin) @ self.frame.T
        out = np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))
        return out[0] if np.ndim(t_s) == 0 else out


def _zigzag_knots(cfg: TrajectoryConfig, start: np.ndarray, mean_dir: np.ndarray,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    v = cfg.speed_m_s
    mean_az = math.atan2(mean_dir[1], mean_dir[0])
    mean_el = math.asin(np.clip(mean_dir[2], -1, 1)) * 0.5
    limit = math.radians(cfg.view_half_angle_deg) * cfg.keep_in_view_frac
    angle = math.radians(cfg.zigzag_angle_deg)
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    ts = [0.0]
    ps = [start.copy()]
    t = 0.0
    p = start.copy()
    while t < cfg.horizon_s:
        dur = float(rng.uniform(cfg.zigzag_min_s, cfg.zigzag_max_s))
        jitter = float(rng.uniform(0.85, 1.15))
        el = mean_el + float(rng.uniform(-0.15, 0.15))
        az = mean_az + sign * angle * jitter
        q = p + dur * v * _direction(az, el)
        bearing = math.atan2(q[1], max(q[0], 1e-9))
        if abs(bearing) > limit or q[0] < 1.0:
            # turn back toward the initial view axis instead
            p_bearing = math.atan2(p[1], max(p[0], 1e-9))
            sign = -1.0 if p_bearing > 0 else 1.0
            az = sign * min(angle * jitter, math.radians(80.0))
            q = p + dur * v * _direction(az, el)
        t += dur
        p = q
        ts.append(t)
        ps.append(p.copy())
        sign = -sign
    return np.asarray(ts), np.asarray(ps)


def _escape_knots(cfg: TrajectoryConfig, start: np.ndarray,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    v = cfg.speed_m_s
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    depth = start[0]
    half = math.radians(cfg.view_half_angle_deg + cfg.escape_margin_deg)
    # lateral offset at which the whole prey is beyond the margin (its radius added)
    lateral_out = depth * math.tan(half) + cfg.prey_radius_m / math.cos(half)
    ts = [0.0]
    ps = [start.copy()]
    t = 0.0
    while t < cfg.horizon_s:
        out = start.copy()
        out[1] = side * lateral_out
        out[2] += float(rng.uniform(-0.1, 0.1)) * lateral_out  # a seeded climb or dive
        leg = float(np.linalg.norm(out - start)) / v
        legs = ((cfg.escape_in_s * float(rng.uniform(0.7, 1.3)), start), (leg, out),
                (cfg.escape_out_s * float(rng.uniform(1.0, 1.5)), out), (leg, start))
        for dur, target in legs:
            if dur <= 0:
                continue
            t += dur
            ts.append(t)
            ps.append(np.asarray(target, dtype=np.float64).copy())
        side = -side
    return np.asarray(ts), np.asarray(ps)


def prey_position(config: TrajectoryConfig, t_s, seed: int, origin_position,
                  origin_yaw_rad: float = 0.0) -> np.ndarray:
    """Convenience: the prey position (m) at ``t_s`` for a config and seed (builds the
    trajectory each call; build a :class:`PreyTrajectory` once for many calls)."""
    return PreyTrajectory.build(config, seed, origin_position, origin_yaw_rad).position(t_s)


__all__ = [
    "MAX_SPEED_M_S",
    "MIN_SPEED_M_S",
    "TRAJECTORIES",
    "PreyTrajectory",
    "TrajectoryConfig",
    "prey_position",
]
