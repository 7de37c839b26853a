"""A latency-aware target tracker: an IMM Kalman filter in image coordinates.

The tracker holds the target between the slow CNN's results (``docs/design.md``, "The target
tracker"). Its state is the target's image position, velocity and acceleration, ``(x, y, v_x,
v_y, a_x, a_y)`` in px, px/s, px/s², with the camera's own rotation removed: every prediction
moves the position by the motion field of the gyro's angular velocity
(:func:`~spikefuse.fusion.motion.motion_field`), so the velocity is the target's motion
relative to a camera that does not turn.

- **Models.** An interacting multiple model (IMM) filter of two models on the same state: a
  constant velocity model (CV: the acceleration is held at zero, white-noise acceleration of
  spectral density ``cv_accel_psd``) and a constant acceleration model (CA: white-noise jerk
  ``ca_jerk_psd``) for manoeuvres. Switching is a Markov chain with mean sojourn
  ``mode_sojourn_s``. ``imm=False`` keeps the CV model alone.
- **Delayed measurements.** A CNN result of a frame captured at ``t`` that becomes available at
  ``t + L`` updates the state *as of* ``t``: the tracker keeps its history (the state after each
  step, the gyro reading and the measurements applied), restores the state of the last step at
  or before ``t``, predicts to ``t``, applies the detection and replays the steps since, with
  their own gyro readings and measurements (event measurements gated again). A result is never
  used before its step hands it over. A frame older than the history is dropped
  (``stale_cnn`` in the output).
- **Gating.** A measurement ``z`` with noise ``R`` is accepted when its normalised innovation
  ``νᵀ S⁻¹ ν`` (``S = H P Hᵀ + R``, the combined prediction) is at most ``gate_chi2``. Event
  measurements outside the gate are dropped. CNN detections outside it are counted; after
  ``reacquire_after`` in a row the track restarts at the newest.
- **Life.** A CNN detection starts a track when there is none. A track ends when its position
  standard deviation exceeds ``max_position_std_px``, or after ``max_coast_us`` without an
  accepted CNN detection, or after ``max_misses`` CNN runs in a row that found nothing (a run
  on a frame older than the history is stale and not counted). Only the last history entry
  loses its estimate when a track ends: a delayed detection captured before the end replays
  the history from there and so continues the old track.
- **Noise.** Measurement noise is a standard deviation proportional to the last box's size
  (its geometric mean side), never below a floor: ``σ = max(floor, k·√(w·h))``, per source
  (``cnn_noise_*``, ``event_noise_*``). The CNN's is estimated from data by
  ``eval/tracker_noise.py`` (``docs/results.md``). The event readout's ``k`` is that script's
  estimate times the readout's 4 epochs: each readout shares its events with the 3 before it,
  so successive readouts' errors are not independent and one readout carries about a quarter
  of what an independent one would.
- **Where events are used.** ``events_when`` says when event measurements are offered: always,
  only while the CNN's latest run found nothing (``"cnn_missing"``, with a gate of
  ``event_gate_chi2`` = 4), or never. The default is never: on the simulated chase protocol a
  local readout is less accurate than the tracker's prediction from CNN results alone, and the
  events made tracking worse in both forests at every CNN latency measured, with either rule
  (``docs/results.md``).

:func:`tracker_step` is the pure step; :class:`TargetTracker` only holds the config and state.
Every array in the state is float64; operations happen in a fixed order so the C++ port
(``hls/src/spikefuse_tracker.cpp``) reproduces them.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from spikefuse.fusion.motion import Camera, as_camera, motion_field, rotational_flow_jacobian
from spikefuse.fusion.tracker import CnnResult, is_real_number

EVENTS_WHEN = ("always", "cnn_missing", "never")
STATE_DIM = 6
N_MODELS = 2
_H = np.zeros((2, STATE_DIM))
_H[0, 0] = _H[1, 1] = 1.0


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of the target tracker (see the module notes).

    Args:
        imm: two models (CV and CA); ``False``: the CV model alone.
        cv_accel_psd: the CV model's white-noise acceleration spectral density, px²/s³.
        ca_jerk_psd: the CA model's white-noise jerk spectral density, px²/s⁵.
        mode_sojourn_s: mean time in one model before a switch, s.
        init_velocity_std_px_s: a new track's velocity standard deviation, px/s.
        init_accel_std_px_s2: a new track's acceleration standard deviation, px/s².
        cnn_noise_floor_px: the CNN position noise's floor (σ), px.
        cnn_noise_box_frac: the CNN noise's share of the box size √(w·h).
        event_noise_floor_px: the event readout's noise floor (σ), px.
        event_noise_box_frac: the event readout's noise share of the box size.
        gate_chi2: the gate on a CNN detection's normalised innovation (2 degrees of freedom;
            9.21 is the 99 % point).
        event_gate_chi2: the gate on an event measurement's normalised innovation.
        events_when: when event measurements are offered to the tracker: ``"always"``;
            ``"cnn_missing"``: only while the CNN's latest run found nothing (the target hidden
            or lost to the detector), so the events carry the track where the CNN cannot (the
            rule reads the runs handed over before the step: a step that hands over a new run
            decides on the one before it); ``"never"`` (the default): the tracker runs on the
            CNN alone. On the chase protocol the events made tracking worse in both forests at
            63, 118 and 200 ms, with either rule (``docs/results.md``).
        reacquire_after: CNN detections outside the gate in a row that restart the track.
        max_misses: CNN runs in a row without a detection that end the track.
        max_coast_us: the longest time without an accepted CNN detection, µs.
        max_position_std_px: the largest position standard deviation (the larger axis of the
            position covariance) a track may have, px.
        history_us: how far back the history reaches (a CNN frame older than this, when its
            result arrives, is dropped), µs.
        default_box_px: the box size assumed before any CNN box, px.

    Raises:
        ValueError: for a non-positive or non-finite setting.
    """

    imm: bool = True
    cv_accel_psd: float = 2.0e4
    ca_jerk_psd: float = 5.0e6
    mode_sojourn_s: float = 1.0
    init_velocity_std_px_s: float = 200.0
    init_accel_std_px_s2: float = 500.0
    cnn_noise_floor_px: float = 1.0
    cnn_noise_box_frac: float = 0.084
    event_noise_floor_px: float = 1.0
    event_noise_box_frac: float = 1.52
    gate_chi2: float = 9.21
    event_gate_chi2: float = 4.0
    events_when: str = "never"
    reacquire_after: int = 1
    max_misses: int = 8
    max_coast_us: int = 1_000_000
    max_position_std_px: float = 150.0
    history_us: int = 600_000
    default_box_px: float = 20.0

    def __post_init__(self) -> None:
        for name in ("cv_accel_psd", "ca_jerk_psd", "mode_sojourn_s", "init_velocity_std_px_s",
                     "init_accel_std_px_s2", "cnn_noise_floor_px", "event_noise_floor_px",
                     "gate_chi2", "event_gate_chi2", "max_position_std_px",
                     "default_box_px"):
            v = getattr(self, name)
            if not (is_real_number(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"TrackerConfig.{name} must be a finite number > 0; got {v!r}")
        for name in ("cnn_noise_box_frac", "event_noise_box_frac"):
            v = getattr(self, name)
            if not (is_real_number(v) and math.isfinite(v) and v >= 0):
                raise ValueError(f"TrackerConfig.{name} must be a finite number ≥ 0; got {v!r}")
        if self.events_when not in EVENTS_WHEN:
            raise ValueError(f"TrackerConfig.events_when must be one of {EVENTS_WHEN}; got "
                             f"{self.events_when!r}")
        for name in ("reacquire_after", "max_misses", "max_coast_us", "history_us"):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"TrackerConfig.{name} must be an integer ≥ 1; got {v!r}")

    def noise_px(self, source: str, box_px: float) -> float:
        """The measurement σ (px) of ``"cnn"`` or ``"event"`` for a box of size ``box_px``."""
        if source == "cnn":
            return max(self.cnn_noise_floor_px, self.cnn_noise_box_frac * box_px)
        return max(self.event_noise_floor_px, self.event_noise_box_frac * box_px)


class EgoMotion(NamedTuple):
    """The camera's own motion over a step (held since the previous step).

    Attributes:
        omega_rad_s: angular velocity ``(3,)``, rad/s, camera frame (the gyro).
        velocity_m_s: linear velocity ``(3,)``, m/s, camera frame, or ``None`` (unknown).
        depth_m: the target's depth, m, or ``None`` (the translational part is then left out).
    """

    omega_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_m_s: tuple[float, float, float] | None = None
    depth_m: float | None = None


class Measurement(NamedTuple):
    """A position measurement.

    Attributes:
        t_us: when it was taken, µs.
        position: ``(x, y)``, px.
        sigma_px: its standard deviation per axis, px.
        source: ``"cnn"`` or ``"event"``.
    """

    t_us: int
    position: tuple[float, float]
    sigma_px: float
    source: str


class Gaussians(NamedTuple):
    """The IMM's per-model estimates: means ``x (M, 6)``, covariances ``P (M, 6, 6)``,
    model probabilities ``mu (M,)``."""

    x: np.ndarray
    P: np.ndarray
    mu: np.ndarray


class HistoryEntry(NamedTuple):
    """One past step, for replaying delayed measurements.

    Attributes:
        t_us: the step's time, µs.
        ego: the ego-motion held over the interval ending here.
        estimate: the IMM state after the step (``None``: no track then).
        cnn: CNN measurements applied inside the interval ending here, in time order.
        event: the event measurement offered at this step (``None``: none).
        event_used: it passed the gate and was applied.
    """

    t_us: int
    ego: EgoMotion
    estimate: Gaussians | None
    cnn: tuple[Measurement, ...]
    event: Measurement | None
    event_used: bool = False


@dataclass(frozen=True)
class TrackState:
    """The tracker's state between steps.

    Attributes:
        box_px: the last CNN box's size √(w·h), px.
        last_cnn_t_us: the frame time of the last accepted CNN detection, µs.
        misses: CNN runs in a row that found nothing.
        outside_gate: CNN detections in a row outside the gate.
        history: the past steps, oldest first; the last is the state's own step.
    """

    box_px: float = 0.0
    last_cnn_t_us: int = 0
    misses: int = 0
    outside_gate: int = 0
    history: tuple[HistoryEntry, ...] = ()

    @property
    def t_us(self) -> int | None:
        """The time of the last step, µs (``None`` before the first)."""
        return self.history[-1].t_us if self.history else None

    @property
    def estimate(self) -> Gaussians | None:
        """The IMM estimate at :attr:`t_us` (``None``: no track)."""
        return self.history[-1].estimate if self.history else None

    @property
    def active(self) -> bool:
        """Whether a track exists."""
        return self.estimate is not None


class TrackOutput(NamedTuple):
    """One step's output.

    Attributes:
        found: a track exists.
        position: its position ``(x, y)`` px now (NaN without a track).
        velocity: its velocity ``(v_x, v_y)`` px/s (NaN without a track).
        position_std_px: the larger standard deviation of the position, px (NaN without).
        maneuver_probability: the CA model's probability (0 with ``imm=False``).
        event_accepted: the event measurement passed the gate and was applied.
        cnn_accepted: CNN detections applied in this step.
        stale_cnn: CNN results dropped as older than the history.
        data_t_us: when the newest data the output used was taken, µs.
    """

    found: bool
    position: tuple[float, float]
    velocity: tuple[float, float]
    position_std_px: float
    maneuver_probability: float
    event_accepted: bool
    cnn_accepted: int
    stale_cnn: int
    data_t_us: int


# -- the maths -----------------------------------------------------------------------------


def _transition(dt: float, model: int, imm: bool) -> np.ndarray:
    """State transition (without the ego-motion) over ``dt`` s for model 0 (CV) or 1 (CA)."""
    f = np.eye(STATE_DIM)
    f[0, 2] = f[1, 3] = dt
    if model == 1:
        f[0, 4] = f[1, 5] = 0.5 * dt * dt
        f[2, 4] = f[3, 5] = dt
    else:
        f[4, 4] = f[5, 5] = 0.0
    return f


def _process_noise(dt: float, model: int, config: TrackerConfig) -> np.ndarray:
    """Process noise over ``dt`` s: white acceleration (CV) or white jerk (CA), per axis."""
    q = np.zeros((STATE_DIM, STATE_DIM))
    if model == 1:
        s = config.ca_jerk_psd
        blk = s * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                            [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                            [dt ** 3 / 6, dt ** 2 / 2, dt]])
        idx = ((0, 2, 4), (1, 3, 5))
    else:
        s = config.cv_accel_psd
        blk = s * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        idx = ((0, 2), (1, 3))
    for axis in idx:
        for a, i in enumerate(axis):
            for b, j in enumerate(axis):
                q[i, j] = blk[a, b]
    return q


def _switch_matrix(dt: float, config: TrackerConfig) -> np.ndarray:
    """``Π[i, j]``: the chance of going from model ``i`` to ``j`` over ``dt`` s."""
    p = 1.0 - math.exp(-dt / config.mode_sojourn_s)
    return np.array([[1.0 - p, p], [p, 1.0 - p]])


def combine(est: Gaussians) -> tuple[np.ndarray, np.ndarray]:
    """The IMM's combined mean ``(6,)`` and covariance ``(6, 6)``."""
    x = np.zeros(STATE_DIM)
    for j in range(est.x.shape[0]):
        x = x + est.mu[j] * est.x[j]
    p = np.zeros((STATE_DIM, STATE_DIM))
    for j in range(est.x.shape[0]):
        d = est.x[j] - x
        p = p + est.mu[j] * (est.P[j] + np.outer(d, d))
    return x, p


def predict(est: Gaussians, dt_s: float, ego: EgoMotion, camera: Camera,
            config: TrackerConfig) -> Gaussians:
    """The IMM prediction over ``dt_s`` ≥ 0 s: mixing, then each model's prediction with the
    ego-motion's motion field at the model's position.

    Args:
        est: the estimate now.
        dt_s: the time step, s.
        ego: the camera's motion over the step.
        camera: the intrinsics.
        config: the settings.

    Returns:
        The predicted estimate.
    """
    m = est.x.shape[0]
    if dt_s <= 0:
        return est
    if m == 2:
        pi = _switch_matrix(dt_s, config)
        c = pi.T @ est.mu
        xs, ps = np.zeros_like(est.x), np.zeros_like(est.P)
        for j in range(m):
            w = np.array([pi[i, j] * est.mu[i] for i in range(m)]) / c[j]
            for i in range(m):
                xs[j] = xs[j] + w[i] * est.x[i]
            for i in range(m):
                d = est.x[i] - xs[j]
                ps[j] = ps[j] + w[i] * (est.P[i] + np.outer(d, d))
        mu = c
    else:
        xs, ps, mu = est.x.copy(), est.P.copy(), est.mu.copy()
    out_x, out_p = np.zeros_like(xs), np.zeros_like(ps)
    for j in range(m):
        model = j if m == 2 else 0
        f = _transition(dt_s, model, config.imm)
        u, v = motion_field(xs[j, 0], xs[j, 1], camera, ego.omega_rad_s, ego.velocity_m_s,
                            ego.depth_m)
        jac = rotational_flow_jacobian(xs[j, 0], xs[j, 1], camera, ego.omega_rad_s)
        f[0:2, 0:2] = f[0:2, 0:2] + dt_s * jac
        x = f @ xs[j]
        # the flow's own first-order term (f @ x already holds dt·J·p; take it back out)
        x[0:2] = x[0:2] - dt_s * (jac @ xs[j, 0:2]) + dt_s * np.array([float(u), float(v)])
        out_x[j] = x
        out_p[j] = f @ ps[j] @ f.T + _process_noise(dt_s, model, config)
    return Gaussians(out_x, out_p, mu)


def innovation(est: Gaussians, z: Measurement) -> tuple[np.ndarray, np.ndarray, float]:
    """The combined prediction's innovation ``ν (2,)``, its covariance ``S (2, 2)`` and the
    normalised innovation ``νᵀ S⁻¹ ν``."""
    x, p = combine(est)
    nu = np.array([float(z.position[0]), float(z.position[1])]) - x[0:2]
    s = p[0:2, 0:2] + (z.sigma_px ** 2) * np.eye(2)
    d2 = float(nu @ np.linalg.solve(s, nu))
    return nu, s, d2


def update(est: Gaussians, z: Measurement) -> Gaussians:
    """Each model's Kalman update with ``z`` and the models' new probabilities."""
    m = est.x.shape[0]
    r = (z.sigma_px ** 2) * np.eye(2)
    zp = np.array([float(z.position[0]), float(z.position[1])])
    xs, ps = np.zeros_like(est.x), np.zeros_like(est.P)
    lik = np.zeros(m)
    for j in range(m):
        nu = zp - est.x[j, 0:2]
        s = est.P[j][0:2, 0:2] + r
        k = est.P[j][:, 0:2] @ np.linalg.inv(s)
        xs[j] = est.x[j] + k @ nu
        ikh = np.eye(STATE_DIM) - k @ _H
        ps[j] = ikh @ est.P[j] @ ikh.T + k @ r @ k.T  # Joseph form
        det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
        lik[j] = math.exp(-0.5 * float(nu @ np.linalg.solve(s, nu))) / (2 * math.pi *
                                                                         math.sqrt(det))
    mu = est.mu * lik
    total = float(mu.sum())
    mu = est.mu.copy() if not (total > 0 and math.isfinite(total)) else mu / total
    return Gaussians(xs, ps, mu)


def new_track(z: Measurement, config: TrackerConfig) -> Gaussians:
    """A track started at a measurement: at rest, with the settings' uncertainties."""
    m = 2 if config.imm else 1
    x = np.zeros((m, STATE_DIM))
    x[:, 0], x[:, 1] = float(z.position[0]), float(z.position[1])
    p0 = np.diag([z.sigma_px ** 2] * 2 + [config.init_velocity_std_px_s ** 2] * 2
                 + [config.init_accel_std_px_s2 ** 2] * 2)
    p = np.stack([p0.copy() for _ in range(m)])
    if m == 2:
        p[0, 4, 4] = p[0, 5, 5] = 0.0
        mu = np.array([0.5, 0.5])
    else:
        p[0, 4, 4] = p[0, 5, 5] = 0.0
        mu = np.array([1.0])
    return Gaussians(x, p, mu)


def position_std_px(est: Gaussians) -> float:
    """The larger standard deviation of the combined position, px."""
    _, p = combine(est)
    ev = np.linalg.eigvalsh(p[0:2, 0:2])
    return float(math.sqrt(max(float(ev[-1]), 0.0)))


# -- the step ------------------------------------------------------------------------------


def _gated_update(est: Gaussians | None, z: Measurement, config: TrackerConfig
                  ) -> tuple[Gaussians | None, bool]:
    """``z`` applied when it lies inside its source's gate around ``est``;
    ``(estimate, applied)``."""
    if est is None:
        return est, False
    _, _, d2 = innovation(est, z)
    if d2 > (config.gate_chi2 if z.source == "cnn" else config.event_gate_chi2):
        return est, False
    return update(est, z), True


def _replay(start: Gaussians | None, start_t: int, entries: Sequence[HistoryEntry],
            camera: Camera, config: TrackerConfig, new: Measurement | None = None
            ) -> tuple[list[HistoryEntry], bool]:
    """Re-runs ``entries`` from ``start`` (the estimate at ``start_t``): each interval's CNN
    measurements in time order (a track starts at one when there is none), the prediction to
    the entry's time, then its event measurement, gated.

    Returns:
        ``(entries with their new estimates, whether ``new`` passed the gate)``; ``new`` must
        be one of the entries' CNN measurements (identity), the only one gated.
    """
    out = []
    est, t = start, start_t
    new_ok = True
    for e in entries:
        for z in e.cnn:
            if est is None:
                est = new_track(z, config)
            else:
                est = predict(est, (z.t_us - t) * 1e-6, e.ego, camera, config)
                if z is new:
                    est, new_ok = _gated_update(est, z, config)
                    if not new_ok:
                        return [], False
                else:
                    est = update(est, z)
            t = z.t_us
        used = False
        if est is not None:
            est = predict(est, (e.t_us - t) * 1e-6, e.ego, camera, config)
            if e.event is not None:
                est, used = _gated_update(est, e.event, config)
        t = e.t_us
        out.append(e._replace(estimate=est, event_used=used))
    return out, new_ok


def _measurement(result: CnnResult, config: TrackerConfig) -> tuple[Measurement, float]:
    """A CNN detection as a measurement at its frame's time, and its box size √(w·h) px."""
    box = result.box
    box_px = config.default_box_px if box is None else math.sqrt(
        max(box[2] - box[0], 1.0) * max(box[3] - box[1], 1.0))
    z = Measurement(int(result.frame_t_us), (float(result.position[0]),
                                             float(result.position[1])),
                    config.noise_px("cnn", box_px), "cnn")
    return z, box_px


def _apply_detection(state: TrackState, z: Measurement, camera: Camera,
                     config: TrackerConfig) -> tuple[TrackState, str]:
    """One CNN detection as of its time: ``(state, "accepted" | "stale" | "outside")``."""
    hist = list(state.history)
    ts = [e.t_us for e in hist]
    j = bisect_right(ts, z.t_us) - 1  # the last step at or before the capture
    if j < 0:
        return state, "stale"
    if ts[j] == z.t_us and j >= 1:
        j -= 1  # a capture at a step's time belongs to the interval ending there
    if ts[j] == z.t_us:  # at the history's first step: applied there, the rest replayed
        base0 = hist[0].estimate
        if base0 is None:
            base, ok = new_track(z, config), True
        else:
            base, ok = _gated_update(base0, z, config)
        restart = not ok and state.outside_gate + 1 >= config.reacquire_after
        if not ok and not restart:
            return replace(state, outside_gate=state.outside_gate + 1), "outside"
        if restart:
            base = new_track(z, config)
        hist[0] = hist[0]._replace(estimate=base, cnn=hist[0].cnn + (z,))
        tail, _ = _replay(base, ts[0], hist[1:], camera, config)
        hist = hist[:1]
    else:
        def with_z(entries: list[HistoryEntry], keep_earlier: bool) -> list[HistoryEntry]:
            first = entries[0]
            kept = tuple(m for m in first.cnn if keep_earlier or m.t_us > z.t_us)
            cnn = tuple(sorted(kept + (z,), key=lambda m: m.t_us))
            return [first._replace(cnn=cnn)] + list(entries[1:])

        tail, ok = _replay(hist[j].estimate, ts[j], with_z(hist[j + 1:], True), camera,
                           config, new=z)
        if not ok:
            if state.outside_gate + 1 < config.reacquire_after:
                return replace(state, outside_gate=state.outside_gate + 1), "outside"
            tail, _ = _replay(None, ts[j], with_z(hist[j + 1:], False), camera, config)
        hist = hist[:j + 1]
    hist = hist + tail
    return replace(state, history=tuple(hist),
                   last_cnn_t_us=max(state.last_cnn_t_us, z.t_us), misses=0,
                   outside_gate=0), "accepted"


def apply_cnn_results(state: TrackState, results: Sequence[CnnResult], camera: Camera,
                      config: TrackerConfig) -> tuple[TrackState, int, int]:
    """Applies CNN results, each as of its frame's capture time, and replays the history to
    the state's time (see the module notes).

    Args:
        state: the state after the last step (with at least one step in its history).
        results: results handed over now, in the order they became available.
        camera: the intrinsics.
        config: the settings.

    Returns:
        ``(state, detections accepted, results dropped as older than the history)``.
    """
    accepted = stale = 0
    for r in results:
        if state.history and int(r.frame_t_us) > state.history[-1].t_us:
            raise ValueError(f"a CNN result of a frame captured at {int(r.frame_t_us)} µs "
                             f"reached the tracker at its step of {state.history[-1].t_us} µs: "
                             "results are handed over only once they exist")
        if not r.found:  # a miss older than the history is stale, as a detection is
            if not state.history or r.frame_t_us < state.history[0].t_us:
                stale += 1
            else:
                state = replace(state, misses=state.misses + 1)
            continue
        z, box_px = _measurement(r, config)
        state, what = _apply_detection(state, z, camera, config)
        if what == "stale":
            stale += 1
        elif what == "accepted":
            accepted += 1
            state = replace(state, box_px=box_px)
    return state, accepted, stale


def initial_state(start_us: int) -> TrackState:
    """A tracker with no track whose history starts at ``start_us`` (a CNN frame captured
    then or later can be applied)."""
    return TrackState(history=(HistoryEntry(int(start_us), EgoMotion(),
                                                                None, (), None),))


def _alive(est: Gaussians, state: TrackState, t_us: int, config: TrackerConfig) -> bool:
    return (state.misses < config.max_misses
            and t_us - state.last_cnn_t_us <= config.max_coast_us
            and position_std_px(est) <= config.max_position_std_px)


def _advance(state: TrackState, t_us: int, ego: EgoMotion, camera: Camera,
             config: TrackerConfig) -> TrackState:
    """Adds the step at ``t_us`` to the history with the predicted estimate (no event yet)."""
    if state.t_us is None:
        state = initial_state(t_us - 1)
    last_t = state.history[-1].t_us
    if t_us <= last_t:
        raise ValueError(f"tracker steps must move forward in time; got {t_us} µs after "
                         f"{last_t} µs")
    est = state.estimate
    if est is not None:
        est = predict(est, (t_us - last_t) * 1e-6, ego, camera, config)
    entry = HistoryEntry(int(t_us), ego, est, (), None, False)
    return replace(state, history=state.history + (entry,))


class PreparedStep(NamedTuple):
    """A step of the tracker before its event measurement (:func:`tracker_prepare`).

    Attributes:
        state: the state with the step in its history: predicted to the step's time, the CNN
            results handed over applied as of their frames.
        accepted: CNN detections accepted.
        stale: CNN results dropped as older than the history.
        offers_events: an event measurement at this step is offered to the tracker
            (``events_when``, read on the CNN runs handed over before the step).
    """

    state: TrackState
    accepted: int
    stale: int
    offers_events: bool


def tracker_prepare(state: TrackState, t_us: int, ego: EgoMotion, camera: Camera,
                    config: TrackerConfig, cnn_results: Sequence[CnnResult] = ()
                    ) -> PreparedStep:
    """The first half of :func:`tracker_step`: the step joins the history (the estimate
    predicted to ``t_us`` with ``ego``), then the CNN results handed over now are applied as of
    their frames' capture, replaying the history since.

    Args: as :func:`tracker_step`'s, without the event measurement.

    Raises:
        ValueError: when ``t_us`` is not after the previous step, the gyro is not finite, or a
            result's frame comes after the step.
    """
    if not all(math.isfinite(float(v)) for v in ego.omega_rad_s):
        raise ValueError(f"the angular velocity must be finite rad/s; got {ego.omega_rad_s!r}")
    offers = config.events_when == "always" or (config.events_when == "cnn_missing"
                                                 and state.misses > 0)
    state = _advance(state, int(t_us), ego, camera, config)
    state, accepted, stale = apply_cnn_results(state, cnn_results, camera, config)
    return PreparedStep(state, accepted, stale, offers)


def tracker_finish(prepared: PreparedStep, config: TrackerConfig,
                   event: Measurement | None = None) -> tuple[TrackState, TrackOutput]:
    """The second half of :func:`tracker_step`: the event measurement (when offered, taken at
    the step's time) is applied if it lies inside its gate and kept in the history for later
    replays; the history loses what is older than ``history_us``; a track that can no longer
    be trusted ends.

    Raises:
        ValueError: for an event measurement without source ``"event"``, a finite position
            and ``sigma_px`` > 0.
    """
    if event is not None and not (event.source == "event" and event.sigma_px > 0 and
                                  all(math.isfinite(float(v)) for v in event.position)):
        raise ValueError(f"the event measurement must have source 'event', a finite position "
                         f"and sigma_px > 0; got {event!r}")
    state, accepted, stale, offers = prepared
    t = state.history[-1].t_us
    if event is not None and offers:  # not offered: it stays out of the history, and replays
        last = state.history[-1]
        est, used = _gated_update(last.estimate, event, config)
        state = replace(state, history=state.history[:-1] + (
            last._replace(estimate=est, event=event, event_used=used),))
    cutoff = t - config.history_us
    hist = state.history
    k = 0
    while k < len(hist) - 1 and hist[k + 1].t_us <= cutoff:
        k += 1
    state = replace(state, history=hist[k:])
    est = state.estimate
    if est is not None and not _alive(est, state, t, config):
        hist = state.history[:-1] + (state.history[-1]._replace(estimate=None),)
        state = replace(state, misses=0, outside_gate=0, history=hist)
        est = None
    if est is None:
        nan = (float("nan"), float("nan"))
        return state, TrackOutput(False, nan, nan, float("nan"), 0.0, False, accepted, stale,
                                  t)
    event_used = state.history[-1].event_used
    x, _ = combine(est)
    maneuver = float(est.mu[1]) if est.mu.size == 2 else 0.0
    data_t = t if event_used else state.last_cnn_t_us
    return state, TrackOutput(True, (float(x[0]), float(x[1])), (float(x[2]), float(x[3])),
                              position_std_px(est), maneuver, event_used, accepted, stale,
                              int(data_t))


def tracker_prediction(prepared: PreparedStep) -> tuple[np.ndarray, np.ndarray] | None:
    """Where the track is at a prepared step, before its event measurement: the combined
    position ``(2,)`` px and its covariance ``(2, 2)`` px², or ``None`` without a track (what
    an event readout's window is built from)."""
    if prepared.state.estimate is None:
        return None
    x, p = combine(prepared.state.estimate)
    return x[0:2].copy(), p[0:2, 0:2].copy()


def tracker_step(state: TrackState, t_us: int, ego: EgoMotion, camera: Camera,
                 config: TrackerConfig, cnn_results: Sequence[CnnResult] = (),
                 event: Measurement | None = None) -> tuple[TrackState, TrackOutput]:
    """One step of the tracker, at ``t_us``: :func:`tracker_prepare`, then
    :func:`tracker_finish`.

    In order: the step joins the history (the estimate predicted to ``t_us`` with ``ego``, the
    camera's motion since the last step); the CNN results handed over now are applied as of
    their frames' capture, replaying the history since; the event measurement, taken at
    ``t_us``, is applied if it is offered and lies inside its gate; the history loses what is
    older than ``history_us``; a track that can no longer be trusted ends (module notes).

    Args:
        state: the state after the previous step (:func:`initial_state`, or ``TrackState()``:
            the history then starts 1 µs before the first step).
        t_us: this step's time, µs (strictly after the previous step's).
        ego: the camera's motion over the interval ending at ``t_us``.
        camera: the intrinsics.
        config: the settings.
        cnn_results: CNN results that became available since the previous step, in order.
        event: an event measurement at ``t_us`` (``None``: none).

    Returns:
        ``(new_state, output)``.

    Raises:
        ValueError: when ``t_us`` is not after the previous step, or for a bad input.
    """
    prepared = tracker_prepare(state, int(t_us), ego, camera, config, cnn_results)
    return tracker_finish(prepared, config, event)


@dataclass
class TargetTracker:
    """The tracker with its state: call :meth:`step` once per SNN epoch.

    Args:
        camera: the intrinsics (anything with ``fx, fy, cx, cy``: :func:`as_camera`).
        config: the settings.
        start_us: where the history starts (a CNN frame captured then or later can be
            applied).
    """

    camera: Camera
    config: TrackerConfig = field(default_factory=TrackerConfig)
    start_us: int = 0
    state: TrackState = field(init=False)

    def __post_init__(self) -> None:
        self.camera = as_camera(self.camera)
        self.state = initial_state(self.start_us)

    def prepare(self, t_us: int, ego: EgoMotion, cnn_results: Sequence[CnnResult] = ()
                ) -> PreparedStep:
        """:func:`tracker_prepare` from the current state (the state is kept until
        :meth:`finish`)."""
        return tracker_prepare(self.state, t_us, ego, self.camera, self.config, cnn_results)

    def finish(self, prepared: PreparedStep, event: Measurement | None = None) -> TrackOutput:
        """:func:`tracker_finish`; keeps the new state and returns the output."""
        self.state, out = tracker_finish(prepared, self.config, event)
        return out

    def step(self, t_us: int, ego: EgoMotion, cnn_results: Sequence[CnnResult] = (),
             event: Measurement | None = None) -> TrackOutput:
        """Runs :func:`tracker_step` and keeps the new state; returns the output."""
        self.state, out = tracker_step(self.state, t_us, ego, self.camera, self.config,
                                       cnn_results, event)
        return out


__all__ = ["EgoMotion", "Gaussians", "HistoryEntry", "Measurement", "TargetTracker",
           "TrackOutput", "TrackState", "TrackerConfig", "apply_cnn_results", "combine",
           "PreparedStep", "initial_state", "innovation", "new_track", "position_std_px",
           "predict", "tracker_finish", "tracker_prediction", "tracker_prepare", "tracker_step",
           "update"]
