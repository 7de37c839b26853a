"""IMU emulation and the true self-velocity, from the predator's simulated motion.

Everything here is a pure function of arrays (and a seeded generator): the simulator
(:mod:`spikefuse.sim.simulate`) samples the predator's true angular rate and specific force at
the IMU's sample times and hands them to :func:`emulate_imu`, and it hands the predator's poses
at the epoch boundaries to :func:`epoch_self_velocity`.

Conventions:

- **Axes.** Every reading is in the camera frame (x right, y down, z forward; docs/design.md), i.e.
  the IMU is assumed aligned with the pixel array, as on iniVation cameras, so
  :func:`spikefuse.events.imu.self_velocity_from_gyro` with its default (identity) mapping reads
  the emulated gyro as it is: yaw is about camera ``y``, pitch about camera ``x``.
- **Gyroscope** (rad/s): the true angular velocity of the camera, in camera axes, plus a
  constant bias (drawn once per run, or given) plus white Gaussian noise per sample.
- **Accelerometer** (m/s²): the **specific force** ``f = a − g`` that a real accelerometer
  measures (``a`` the camera's acceleration, ``g = (0, 0, −9.81)`` in the world, z up), in camera
  axes, plus bias and white noise. Hovering level it reads **+9.81 m/s² along the axis that
  points up**; with the camera's ``y`` pointing down that is ``accel_y = −9.81``.
- **Rates.** Gyro at 200 Hz and accelerometer at 62.5 Hz by default, each on its own clock
  (sample ``k`` at ``round(k·1e6/rate)`` µs). :class:`~spikefuse.events.recording.ImuData` holds
  one time base, so the recording's IMU is the gyro's: each gyro row carries the latest
  accelerometer sample at or before it (sample-and-hold, the first one before any); the
  accelerometer's own samples are returned beside it (:class:`ImuEmulation`).
- **Self-velocity** (px/s): the image-plane speed of the static scene at the image centre,
  ``v_h = f_x·|ω_y + T_x/Z|`` and ``v_v = f_y·|ω_x − T_y/Z|`` (camera frame, ``T`` the camera's
  translational velocity in m/s, ``Z`` a reference depth in m): the exact pinhole flow of a
  point on the optical axis at depth ``Z``. Rotation and translation keep their signs, so a
  sideways motion compensated by a turn (an orbit) gives a small flow, as it should. Forward
  motion (``T_z``) expands the image about the centre and adds nothing there. The per-epoch
  value is the **mean** over the epoch, from the poses at its two ends.
- **Noise of the self-velocity** (the paper's ``V·(1 ± noise/100)``): each component of each
  epoch is multiplied by ``1 + u`` with ``u`` drawn independently, either **uniform** in
  ``[−noise/100, +noise/100]`` (the default: the paper gives a ± bound) or **normal** with
  standard deviation ``noise/100``; results are clipped at 0 (speeds are magnitudes).
- **Linear velocity** (m/s, camera axes): the camera's own velocity ``Rᵀ v`` as its flight
  controller would know it (:func:`noisy_linear_velocity`): the same ``V·(1 ± noise/100)``
  factors, one per component per sample, but signed (no clipping: a velocity has a
  direction), plus a constant bias ``(x, y, z)`` m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from spikefuse.events.recording import ImuData

GRAVITY_M_S2 = 9.81
"""Standard gravity used by default (m/s²)."""

NOISE_DISTRIBUTIONS = ("uniform", "normal")
"""Allowed distributions of the self-velocity noise factor."""


def _finite_nonneg(name: str, v) -> None:
    if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            and v >= 0):
        raise ValueError(f"ImuConfig.{name} must be a finite number ≥ 0; got {v!r}")


def _vec3(name: str, v) -> tuple[float, float, float] | None:
    if v is None:
        return None
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"ImuConfig.{name} must be three finite numbers (x, y, z); got {v!r}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class ImuConfig:
    """Settings of the emulated IMU (camera-frame axes, see the module notes).

    Defaults are those of a consumer MEMS IMU (e.g. the DVXplorer's): a few mrad/s of noise
    and bias on the gyro, a few cm/s² on the accelerometer.

    Attributes:
        gyro_rate_hz: gyroscope sample rate (Hz), default 200.
        accel_rate_hz: accelerometer sample rate (Hz), default 62.5.
        gyro_noise_rad_s: standard deviation of the gyro's white noise per sample (rad/s).
        gyro_bias_rad_s: constant gyro bias ``(x, y, z)`` in rad/s; ``None`` draws it once per
            run from ``N(0, gyro_bias_sigma_rad_s²)`` per axis.
        gyro_bias_sigma_rad_s: standard deviation of the drawn gyro bias (rad/s).
        accel_noise_m_s2: standard deviation of the accelerometer's white noise (m/s²).
        accel_bias_m_s2: constant accelerometer bias (m/s²); ``None`` draws it from
            ``N(0, accel_bias_sigma_m_s2²)``.
        accel_bias_sigma_m_s2: standard deviation of the drawn accelerometer bias (m/s²).
        gravity_m_s2: magnitude of gravity (m/s²).
        seed: seeds biases and noise; ``None`` draws fresh entropy.
    """

    gyro_rate_hz: float = 200.0
    accel_rate_hz: float = 62.5
    gyro_noise_rad_s: float = 0.003
    gyro_bias_rad_s: tuple[float, float, float] | None = None
    gyro_bias_sigma_rad_s: float = 0.005
    accel_noise_m_s2: float = 0.05
    accel_bias_m_s2: tuple[float, float, float] | None = None
    accel_bias_sigma_m_s2: float = 0.05
    gravity_m_s2: float = GRAVITY_M_S2
    seed: int | None = 0

    def __post_init__(self):
        for name in ("gyro_rate_hz", "accel_rate_hz"):
            v = getattr(self, name)
            _finite_nonneg(name, v)
            if v <= 0:
                raise ValueError(f"ImuConfig.{name} must be > 0 Hz; got {v!r}")
        for name in ("gyro_noise_rad_s", "gyro_bias_sigma_rad_s", "accel_noise_m_s2",
                     "accel_bias_sigma_m_s2", "gravity_m_s2"):
            _finite_nonneg(name, getattr(self, name))
        object.__setattr__(self, "gyro_bias_rad_s", _vec3("gyro_bias_rad_s",
                                                          self.gyro_bias_rad_s))
        object.__setattr__(self, "accel_bias_m_s2", _vec3("accel_bias_m_s2",
                                                          self.accel_bias_m_s2))
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or int(self.seed) != self.seed):
            raise ValueError(f"ImuConfig.seed must be an integer or None; got {self.seed!r}")


class ImuEmulation(NamedTuple):
    """The emulated IMU of one run.

    Attributes:
        imu: the recording's IMU: gyro at its own rate, each row with the latest accelerometer
            sample held (see the module notes).
        accel_t_us: the accelerometer's own sample times (µs), int64 ``(M,)``.
        accel: the accelerometer's own samples (m/s², camera axes), float64 ``(M, 3)``.
        gyro_bias: the gyro bias used (rad/s), ``(3,)``.
        accel_bias: the accelerometer bias used (m/s²), ``(3,)``.
    """

    imu: ImuData
    accel_t_us: np.ndarray
    accel: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray


def sample_times_us(rate_hz: float, t_end_us: int, t_start_us: int = 0) -> np.ndarray:
    """Sample times of a clock at ``rate_hz`` from ``t_start_us`` up to ``t_end_us`` (inclusive).

    Sample ``k`` is at ``t_start_us + round(k·1e6/rate_hz)`` µs, so a 62.5 Hz clock ticks every
    16 000 µs exactly and a 30 fps one at 0, 33 333, 66 667 … without drift.

    Args:
        rate_hz: sample rate (Hz), > 0.
        t_end_us: last time that may carry a sample (µs, inclusive).
        t_start_us: time of sample 0 (µs).

    Returns:
        int64 ``(N,)``; empty when ``t_end_us < t_start_us``.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive and finite; got {rate_hz!r}")
    span = int(t_end_us) - int(t_start_us)
    if span < 0:
        return np.zeros(0, dtype=np.int64)
    n = int(math.floor(span * rate_hz / 1e6 + 1e-9)) + 1
    t = np.round(np.arange(n + 1) * (1e6 / rate_hz)).astype(np.int64)
    return int(t_start_us) + t[t <= span]


def rotation_log(rotation: np.ndarray) -> np.ndarray:
    """The rotation vector (axis × angle, rad) of a rotation matrix: ``R = exp([r]×)``.

    Args:
        rotation: ``(3, 3)`` or ``(N, 3, 3)`` rotation matrices.

    Returns:
        ``(3,)`` or ``(N, 3)`` rotation vectors, angle in ``[0, π]`` (accurate for angles well
        below π, which is all this module needs: rotations over one epoch or one IMU period).
    """
    r = np.asarray(rotation, dtype=np.float64)
    single = r.ndim == 2
    r = r.reshape(-1, 3, 3)
    skew = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                     r[:, 1, 0] - r[:, 0, 1]], axis=1) * 0.5
    s = np.linalg.norm(skew, axis=1)
    c = np.clip((np.trace(r, axis1=1, axis2=2) - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arctan2(s, c)
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 1.0 + angle**2 / 6.0)
    out = skew * scale[:, None]
    return out[0] if single else out


def angular_velocity_camera(r0: np.ndarray, r1: np.ndarray, dt_s: float) -> np.ndarray:
    """Mean angular velocity in the camera frame between two world-from-camera rotations.

    ``R1 = R0 · exp([ω]× · dt)``, so ``ω = log(R0ᵀ R1) / dt`` — the rate a gyroscope fixed to
    the camera measures (rad/s, camera axes: x right, y down, z forward).

    Args:
        r0: world-from-camera rotation at the start, ``(3, 3)`` or ``(N, 3, 3)``.
        r1: the same at the end, same shape.
        dt_s: the interval (s), > 0.

    Returns:
        ``(3,)`` or ``(N, 3)`` rad/s.
    """
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0; got {dt_s!r}")
    r0 = np.asarray(r0, dtype=np.float64)
    r1 = np.asarray(r1, dtype=np.float64)
    return rotation_log(np.swapaxes(r0, -1, -2) @ r1) / dt_s


def specific_force_camera(
    rotation: np.ndarray, accel_world: np.ndarray, gravity_m_s2: float = GRAVITY_M_S2
) -> np.ndarray:
    """What an accelerometer fixed to the camera measures: ``Rᵀ (a − g)``, ``g = (0, 0, −g)``.

    Args:
        rotation: world-from-camera rotations, ``(N, 3, 3)`` (world x east, y north, z up).
        accel_world: the camera's acceleration in the world (m/s²), ``(N, 3)``.
        gravity_m_s2: magnitude of gravity (m/s²).

    Returns:
        ``(N, 3)`` m/s² in camera axes; hovering level: ``(0, −9.81, 0)`` (up is ``−y``).
    """
    rot = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
    a = np.asarray(accel_world, dtype=np.float64).reshape(-1, 3)
    f_world = a + np.array([0.0, 0.0, float(gravity_m_s2)])
    return np.einsum("nji,nj->ni", rot, f_world)


def imu_biases(cfg: ImuConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The gyro and accelerometer biases of one run (given, or drawn from ``rng``).

    Both are drawn (in this order) even when given, so that fixing one bias does not change
    the noise sequence that follows.

    Returns:
        ``(gyro_bias (3,) rad/s, accel_bias (3,) m/s²)``.
    """
    g = rng.normal(0.0, 1.0, 3) * cfg.gyro_bias_sigma_rad_s
    a = rng.normal(0.0, 1.0, 3) * cfg.accel_bias_sigma_m_s2
    if cfg.gyro_bias_rad_s is not None:
        g = np.asarray(cfg.gyro_bias_rad_s, dtype=np.float64)
    if cfg.accel_bias_m_s2 is not None:
        a = np.asarray(cfg.accel_bias_m_s2, dtype=np.float64)
    return g, a


def emulate_imu(
    gyro_t_us: np.ndarray,
    omega_camera: np.ndarray,
    accel_t_us: np.ndarray,
    specific_force: np.ndarray,
    cfg: ImuConfig = ImuConfig(),
) -> ImuEmulation:
    """Noisy, biased gyro and accelerometer readings from the true ones.

    Args:
        gyro_t_us: gyro sample times (µs), int ``(N,)``, non-decreasing, ``N ≥ 1``.
        omega_camera: true angular velocity at those times (rad/s, camera axes), ``(N, 3)``.
        accel_t_us: accelerometer sample times (µs), int ``(M,)``, non-decreasing, ``M ≥ 1``.
        specific_force: true specific force at those times (m/s², camera axes, see
            :func:`specific_force_camera`), ``(M, 3)``.
        cfg: noise and bias settings; ``cfg.seed`` seeds everything, so the same inputs and
            config give the same readings.

    Returns:
        :class:`ImuEmulation`: ``gyro = ω + bias + N(0, σ²)``, ``accel = f + bias + N(0, σ²)``,
        the recording's :class:`ImuData` on the gyro's clock with the accelerometer held.

    Raises:
        ValueError: on mismatched shapes or empty inputs.
    """
    gt = np.asarray(gyro_t_us, dtype=np.int64)
    at = np.asarray(accel_t_us, dtype=np.int64)
    omega = np.asarray(omega_camera, dtype=np.float64)
    force = np.asarray(specific_force, dtype=np.float64)
    if gt.ndim != 1 or gt.size == 0 or omega.shape != (gt.size, 3):
        raise ValueError(f"gyro: need times (N,) and rates (N, 3); got {gt.shape}, {omega.shape}")
    if at.ndim != 1 or at.size == 0 or force.shape != (at.size, 3):
        raise ValueError(f"accel: need times (M,) and forces (M, 3); got {at.shape}, "
                         f"{force.shape}")
    rng = np.random.default_rng(cfg.seed)
    gyro_bias, accel_bias = imu_biases(cfg, rng)
    gyro = omega + gyro_bias + rng.normal(0.0, 1.0, omega.shape) * cfg.gyro_noise_rad_s
    accel = force + accel_bias + rng.normal(0.0, 1.0, force.shape) * cfg.accel_noise_m_s2
    held = np.maximum(np.searchsorted(at, gt, side="right") - 1, 0)
    imu = ImuData(gt, gyro, accel[held])
    return ImuEmulation(imu, at, accel, gyro_bias, accel_bias)


def self_velocity_px_s(
    omega_camera: np.ndarray,
    velocity_camera: np.ndarray,
    fx_px: float,
    fy_px: float,
    z_ref_m,
) -> np.ndarray:
    """The image-centre speed of the static scene, ``(v_h, v_v)`` in px/s.

    ``v_h = f_x·|ω_y + T_x/Z|``, ``v_v = f_y·|ω_x − T_y/Z|`` (see the module notes for the
    derivation's conventions).

    Args:
        omega_camera: angular velocity (rad/s, camera axes), ``(N, 3)``.
        velocity_camera: translational velocity of the camera (m/s, camera axes), ``(N, 3)``.
        fx_px, fy_px: focal lengths (px).
        z_ref_m: reference depth (m), scalar or ``(N,)``; ``inf``, NaN or ≤ 0 drops the
            translation term (nothing near enough to measure it on).

    Returns:
        float64 ``(N, 2)`` px/s, ≥ 0.
    """
    w = np.asarray(omega_camera, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(velocity_camera, dtype=np.float64).reshape(-1, 3)
    if v.shape != w.shape:
        raise ValueError(f"omega and velocity must both be (N, 3); got {w.shape}, {v.shape}")
    z = np.broadcast_to(np.asarray(z_ref_m, dtype=np.float64), (w.shape[0],))
    ok = np.isfinite(z) & (z > 0)
    inv_z = np.where(ok, 1.0 / np.where(ok, z, 1.0), 0.0)
    v_h = fx_px * np.abs(w[:, 1] + v[:, 0] * inv_z)
    v_v = fy_px * np.abs(w[:, 0] - v[:, 1] * inv_z)
    return np.stack([v_h, v_v], axis=1)


def epoch_self_velocity(
    rotations: np.ndarray,
    positions: np.ndarray,
    t_us: np.ndarray,
    fx_px: float,
    fy_px: float,
    z_ref_m,
) -> np.ndarray:
    """The true mean self-velocity of each epoch, from the poses at the epoch boundaries.

    Epoch ``k`` runs from ``t_us[k]`` to ``t_us[k+1]``; its mean angular velocity is
    ``log(R_kᵀ R_{k+1})/τ`` and its mean translational velocity ``R_kᵀ (p_{k+1} − p_k)/τ``
    (both in the camera frame at the epoch start), combined by :func:`self_velocity_px_s`.

    Args:
        rotations: world-from-camera rotations at the boundaries, ``(K+1, 3, 3)``.
        positions: camera positions at the boundaries (m), ``(K+1, 3)``.
        t_us: boundary times (µs), ``(K+1,)``, increasing.
        fx_px, fy_px: focal lengths (px).
        z_ref_m: reference depth per epoch (m), scalar or ``(K,)``.

    Returns:
        float64 ``(K, 2)`` px/s.
    """
    rot = np.asarray(rotations, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    t = np.asarray(t_us, dtype=np.int64)
    if rot.shape[0] != t.size or pos.shape != (t.size, 3) or t.size < 2:
        raise ValueError("need at least two boundaries with matching rotations and positions")
    dt = np.diff(t) * 1e-6
    if np.any(dt <= 0):
        raise ValueError("boundary times must increase")
    omega = rotation_log(np.swapaxes(rot[:-1], -1, -2) @ rot[1:]) / dt[:, None]
    vel_world = np.diff(pos, axis=0) / dt[:, None]
    vel_cam = np.einsum("nji,nj->ni", rot[:-1], vel_world)
    return self_velocity_px_s(omega, vel_cam, fx_px, fy_px, z_ref_m)


def noisy_self_velocity(
    v_px_s: np.ndarray,
    noise_percent: float,
    rng: np.random.Generator,
    distribution: str = "uniform",
) -> np.ndarray:
    """The paper's ``V·(1 ± noise/100)`` self-velocity noise.

    Args:
        v_px_s: true self-velocity, ``(N, 2)`` px/s.
        noise_percent: noise level in % (≥ 0); 0 returns a copy of ``v_px_s``.
        rng: generator for the factors (one per component per row).
        distribution: ``"uniform"`` — factor ``1 + u``, ``u ~ U[−n/100, n/100]`` — or
            ``"normal"`` — ``u ~ N(0, (n/100)²)``.

    Returns:
        float64 ``(N, 2)`` px/s, clipped at 0.
    """
    v = np.array(v_px_s, dtype=np.float64)
    if not (math.isfinite(noise_percent) and noise_percent >= 0):
        raise ValueError(f"noise_percent must be a finite number ≥ 0; got {noise_percent!r}")
    if distribution not in NOISE_DISTRIBUTIONS:
        raise ValueError(f"distribution must be one of {NOISE_DISTRIBUTIONS}; got "
                         f"{distribution!r}")
    if noise_percent == 0:
        return v
    n = noise_percent / 100.0
    if distribution == "uniform":
        u = rng.uniform(-n, n, v.shape)
    else:
        u = rng.normal(0.0, n, v.shape)
    return np.maximum(v * (1.0 + u), 0.0)


def noisy_linear_velocity(
    v_m_s: np.ndarray,
    noise_percent: float,
    rng: np.random.Generator,
    distribution: str = "uniform",
    bias_m_s=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """The camera's linear velocity as its flight controller knows it: ``V·(1 + u) + b``.

    The paper's ``V·(1 ± noise/100)`` model (as :func:`noisy_self_velocity`), applied to each
    signed component of each sample, plus a constant bias ``b``; nothing is clipped.

    Args:
        v_m_s: true velocity of the camera in camera axes (m/s; x right, y down, z forward),
            ``(N, 3)``.
        noise_percent: noise level in % (≥ 0); 0 draws nothing from ``rng``.
        rng: generator for the factors (one per component per row).
        distribution: ``"uniform"`` — ``u ~ U[−n/100, n/100]`` — or ``"normal"`` —
            ``u ~ N(0, (n/100)²)``.
        bias_m_s: constant bias ``(b_x, b_y, b_z)`` added to every sample (m/s, camera axes).

    Returns:
        float64 ``(N, 3)`` m/s (a new array).

    Raises:
        ValueError: for velocities that are not ``(N, 3)``, a negative or non-finite noise
            level, an unknown distribution or a bias that is not three finite numbers.
    """
    v = np.array(v_m_s, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"v_m_s must be (N, 3) m/s; got shape {v.shape}")
    if isinstance(noise_percent, bool) or not (
            isinstance(noise_percent, int | float) and math.isfinite(noise_percent)
            and noise_percent >= 0):
        raise ValueError(f"noise_percent must be a finite number ≥ 0; got {noise_percent!r}")
    if distribution not in NOISE_DISTRIBUTIONS:
        raise ValueError(f"distribution must be one of {NOISE_DISTRIBUTIONS}; got "
                         f"{distribution!r}")
    try:
        bias = np.asarray(bias_m_s, dtype=np.float64)
    except (TypeError, ValueError):
        bias = np.full(0, np.nan)
    if bias.shape != (3,) or not np.all(np.isfinite(bias)):
        raise ValueError(f"bias_m_s must be three finite numbers (x, y, z) m/s; got "
                         f"{bias_m_s!r}")
    if noise_percent > 0:
        n = noise_percent / 100.0
        if distribution == "uniform":
            u = rng.uniform(-n, n, v.shape)
        else:
            u = rng.normal(0.0, n, v.shape)
        v = v * (1.0 + u)
    return v + bias


__all__ = [
    "GRAVITY_M_S2",
    "NOISE_DISTRIBUTIONS",
    "ImuConfig",
    "ImuEmulation",
    "angular_velocity_camera",
    "emulate_imu",
    "epoch_self_velocity",
    "imu_biases",
    "noisy_linear_velocity",
    "noisy_self_velocity",
    "rotation_log",
    "sample_times_us",
    "self_velocity_px_s",
    "specific_force_camera",
]
