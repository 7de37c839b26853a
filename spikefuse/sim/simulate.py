"""The predator–prey simulator: world + prey + predator → a :class:`Recording`.

:func:`simulate` steps time in integer µs and produces every stream of the project's recording
format (docs/design.md, "Data formats"):

- **events** — the intensity render is fed to :class:`~spikefuse.events.emulate.DvsEmulator`
  (the same emulator the video → events mode uses) at an **adaptive sub-frame rate**: each
  render step is ``max_px_per_render / s`` where ``s`` (px/s) bounds the image-plane speed of
  every pixel — the exact pinhole flow of the camera's rotation and translation, sampled over
  the image, for any depth between the nearest one seen in the last render and the sky, and,
  over the prey's image region, with the camera–prey relative velocity and the prey's depth
  range (:func:`image_speed_bound`) — so no pixel moves more than about ``max_px_per_render`` px
  between two renders (the DVS interpolates log intensity linearly in between). Steps are
  clipped to ``[min_render_us, max_render_us]`` and never cross a control tick, a frame or a
  depth time;
- **RGB frames** at ``fps`` (30) and **depth** at ``depth.fps`` (90; optional multiplicative
  noise, holes and a maximum range; unknown depth is stored as 0, docs/design.md's convention);
- **ground truth** at every epoch start ``k·epoch_us`` *and* at every frame time, merged into
  one time-sorted :class:`GroundTruth` (the recording format holds one), all with the exact
  amodal box (:func:`spikefuse.sim.drone.ground_truth_box`, closed form, tens of µs): frame
  entries use the frame's prey mask for occlusion, epoch entries the latest render's.
  ``ground_truth.at(frame_t)`` is the frame's label;
- **IMU** — gyro (200 Hz) and accelerometer (62.5 Hz) from the predator's true motion, with
  bias and noise (:mod:`spikefuse.sim.imu_emulation`; camera-frame axes, specific force);
- **self-velocity** — one reading per epoch (at its start): the true mean image-centre speed
  of the static scene over the epoch, from the predator's poses at the epoch's two ends and a
  reference depth (``self_velocity_z_ref_m``, or the median depth of the latest depth map),
  optionally with the paper's ``V·(1 ± noise/100)`` noise;
- **linear velocity** — the predator's own velocity in camera axes (m/s, x right, y down,
  z forward: :meth:`~spikefuse.sim.predator.PredatorState.velocity_camera`) on the gyro's
  clock, as its flight controller would know it: optionally with the same ``V·(1 ± noise/100)``
  noise (signed, per component and sample) and a constant bias
  (:func:`~spikefuse.sim.imu_emulation.noisy_linear_velocity`);
- **intrinsics** (pinhole, ``hfov_deg``) and **provenance** (every setting as JSON, the seed,
  the render count).

The predator is stepped every control tick (``control_hz``) by the programmed motion, or by a
:class:`~spikefuse.sim.predator.Controller` given to :func:`simulate` (closed loop); between
ticks its pose at any instant is computed exactly from the tick's state.

Determinism: everything random (world layout, trajectory, DVS thresholds and noise, IMU noise,
depth noise, velocity noise, linear-velocity noise) derives from ``SimConfig.seed``; one config
gives the same streams bit for bit. With ``out_path`` the recording is streamed into
:class:`~spikefuse.events.hdf5_writer.Hdf5RecordingWriter` as it is made (events, frames and
depth maps never accumulate in memory) and the file is re-opened lazily for the returned
recording.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spikefuse.events.emulate import DvsConfig, DvsEmulator
from spikefuse.events.recording import CameraIntrinsics, GroundTruth, Recording, TargetState
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import DEFAULT_EPOCH_US, empty_events
from spikefuse.sim.drone import DroneShape, PreyState, ground_truth_box, prey_points
from spikefuse.sim.geometry import Pose
from spikefuse.sim.imu_emulation import (
    NOISE_DISTRIBUTIONS,
    ImuConfig,
    emulate_imu,
    epoch_self_velocity,
    noisy_linear_velocity,
    noisy_self_velocity,
    sample_times_us,
    specific_force_camera,
)
from spikefuse.sim.predator import (
    Controller,
    MotionProgram,
    Observation,
    PredatorLimits,
    PredatorState,
    VelocityCommand,
    clip_command,
    heading_axes,
    step_predator,
)
from spikefuse.sim.render import Renderer
from spikefuse.sim.trajectories import PreyTrajectory, TrajectoryConfig
from spikefuse.sim.world import World, load_world

GENERATOR = "spikefuse.sim.simulate"
"""The ``generator`` provenance entry of simulated recordings."""

_SEED_WORLD, _SEED_DVS, _SEED_IMU, _SEED_DEPTH, _SEED_VELOCITY = 1, 2, 3, 4, 5
_SEED_LINEAR_VELOCITY = 6


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DepthConfig:
    """The depth camera (aligned to the event sensor).

    Attributes:
        fps: depth maps per second (default 90); 0 records no depth.
        noise_rel: standard deviation of a multiplicative Gaussian noise, relative to the
            depth (e.g. 0.02 = 2 %), drawn per pixel per map; 0 = exact.
        noise_quadratic_per_m: extra stereo-like noise ``σ = k·z²`` (m⁻¹); 0 = none.
        hole_fraction: expected fraction of pixels without depth, in square blobs of
            ``hole_size_px`` drawn per map; 0 = none.
        hole_size_px: side of a hole blob (px).
        max_range_m: depth beyond this is unknown (0); ``inf`` keeps everything finite.
    """

    fps: float = 90.0
    noise_rel: float = 0.0
    noise_quadratic_per_m: float = 0.0
    hole_fraction: float = 0.0
    hole_size_px: int = 4
    max_range_m: float = math.inf

    def __post_init__(self):
        for name in ("fps", "noise_rel", "noise_quadratic_per_m", "hole_fraction"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v >= 0):
                raise ValueError(f"DepthConfig.{name} must be a finite number ≥ 0; got {v!r}")
        if self.hole_fraction >= 1:
            raise ValueError("DepthConfig.hole_fraction must be < 1")
        if isinstance(self.hole_size_px, bool) or int(self.hole_size_px) != self.hole_size_px \
                or self.hole_size_px < 1:
            raise ValueError("DepthConfig.hole_size_px must be a positive integer")
        if not self.max_range_m > 0:
            raise ValueError("DepthConfig.max_range_m must be > 0")


@dataclass(frozen=True)
class SimConfig:
    """Everything one simulation run depends on.

    Attributes:
        world: a shipped world's name (``configs/worlds/<name>.yaml``) or a YAML path.
        world_overrides: fields of the :class:`~spikefuse.sim.world.WorldConfig` to replace
            (a mapping; stored as sorted ``(key, value)`` pairs so the config stays hashable).
        world_seed: seed of the world layout; ``None`` uses ``seed``.
        trajectory: the prey's trajectory (speed, kind …). Its ``view_half_angle_deg`` and
            ``prey_radius_m`` are set from ``hfov_deg`` and the prey's shape.
        prey: include the prey (``False``: a prey-free run, e.g. for calibration).
        prey_span_m: the prey's motor-to-motor span (m).
        predator: the programmed motion (ignored when a controller is given to
            :func:`simulate`); default a moderate sinusoidal yaw (peak 0.5 rad/s, period 2 s).
        predator_position: the predator's start (m, world).
        predator_yaw_deg: its start heading (deg, 0 = north, positive = left).
        predator_pitch_deg: its start camera pitch (deg, positive = up).
        limits: the predator's kinematic limits.
        seconds: simulated duration (s).
        width, height: sensor size (px); the frames and depth share it.
        hfov_deg: horizontal field of view (deg); pinhole, square pixels.
        fps: RGB frames per second.
        depth: the depth camera.
        epoch_us: the epoch of per-epoch ground truth and self-velocity (µs).
        control_hz: control ticks per second (default 30: a tick at every frame; ticks are
            on the same clock as the frames, ``round(k·1e6/rate)`` µs).
        events: emulate events (sub-frame rendering); ``False`` renders only frames and depth
            (fast, e.g. for detector datasets).
        dvs: the DVS pixel model; its ``seed`` is replaced by one derived from ``seed``.
        imu: the IMU; its ``seed`` is replaced by one derived from ``seed``.
        max_px_per_render: bound on any pixel's motion between two renders (px).
        min_render_us, max_render_us: clip of the render step (µs).
        supersample: the renderer's rays per pixel side.
        self_velocity_noise_percent: the paper's ``V·(1 ± n/100)`` noise on the recorded
            self-velocity (%); 0 records the truth.
        self_velocity_noise: ``"uniform"`` or ``"normal"`` (see
            :func:`~spikefuse.sim.imu_emulation.noisy_self_velocity`).
        self_velocity_z_ref_m: reference depth of the self-velocity's translation term (m);
            ``None``: the median depth of the latest depth map (rotation only without depth).
        linear_velocity_noise_percent: the paper's ``V·(1 ± n/100)`` noise on the recorded
            linear velocity (%, each signed component of each sample); 0 records the truth.
        linear_velocity_noise: ``"uniform"`` or ``"normal"`` (see
            :func:`~spikefuse.sim.imu_emulation.noisy_linear_velocity`).
        linear_velocity_bias_m_s: constant bias ``(x, y, z)`` added to the recorded linear
            velocity (m/s, camera axes); default ``(0, 0, 0)``: none.
        seed: the one seed everything random derives from.
    """

    world: str = "sparse-forest"
    world_overrides: Mapping[str, Any] | tuple = ()
    world_seed: int | None = None
    trajectory: TrajectoryConfig = TrajectoryConfig()
    prey: bool = True
    prey_span_m: float = 0.5
    predator: MotionProgram = MotionProgram(kind="sinusoidal-yaw", yaw_rate_rad_s=0.5,
                                            period_s=2.0)
    predator_position: tuple[float, float, float] = (0.0, 0.0, 2.0)
    predator_yaw_deg: float = 0.0
    predator_pitch_deg: float = 0.0
    limits: PredatorLimits = PredatorLimits()
    seconds: float = 1.0
    width: int = 640
    height: int = 480
    hfov_deg: float = 70.0
    fps: float = 30.0
    depth: DepthConfig = DepthConfig()
    epoch_us: int = DEFAULT_EPOCH_US
    control_hz: float = 30.0
    events: bool = True
    dvs: DvsConfig = DvsConfig()
    imu: ImuConfig = ImuConfig()
    max_px_per_render: float = 1.0
    min_render_us: int = 50
    max_render_us: int = 20_000
    supersample: int = 1
    self_velocity_noise_percent: float = 0.0
    self_velocity_noise: str = "uniform"
    self_velocity_z_ref_m: float | None = None
    linear_velocity_noise_percent: float = 0.0
    linear_velocity_noise: str = "uniform"
    linear_velocity_bias_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0

    def __post_init__(self):
        def pos_number(name):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"SimConfig.{name} must be a positive number; got {v!r}")

        for name in ("seconds", "hfov_deg", "fps", "control_hz", "max_px_per_render",
                     "prey_span_m"):
            pos_number(name)
        if self.hfov_deg >= 180:
            raise ValueError("SimConfig.hfov_deg must be below 180")
        for name in ("width", "height", "epoch_us", "min_render_us", "max_render_us",
                     "supersample", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or (v < 1 and name != "seed"):
                raise ValueError(f"SimConfig.{name} must be a positive integer; got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.world_seed is not None:
            object.__setattr__(self, "world_seed", int(self.world_seed))
        if self.min_render_us > self.max_render_us:
            raise ValueError("SimConfig.min_render_us must be ≤ max_render_us")
        if self.self_velocity_noise not in NOISE_DISTRIBUTIONS:
            raise ValueError(f"SimConfig.self_velocity_noise must be one of "
                             f"{NOISE_DISTRIBUTIONS}; got {self.self_velocity_noise!r}")
        v = self.self_velocity_noise_percent
        if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v)
                                                                         and v >= 0):
            raise ValueError("SimConfig.self_velocity_noise_percent must be a number ≥ 0")
        if self.self_velocity_z_ref_m is not None and not self.self_velocity_z_ref_m > 0:
            raise ValueError("SimConfig.self_velocity_z_ref_m must be > 0 m or None")
        if self.linear_velocity_noise not in NOISE_DISTRIBUTIONS:
            raise ValueError(f"SimConfig.linear_velocity_noise must be one of "
                             f"{NOISE_DISTRIBUTIONS}; got {self.linear_velocity_noise!r}")
        v = self.linear_velocity_noise_percent
        if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v)
                                                                         and v >= 0):
            raise ValueError("SimConfig.linear_velocity_noise_percent must be a number ≥ 0")
        try:
            bias = () if isinstance(self.linear_velocity_bias_m_s, str) else tuple(
                float(x) for x in self.linear_velocity_bias_m_s)
        except (TypeError, ValueError):
            bias = ()
        if len(bias) != 3 or not all(math.isfinite(x) for x in bias):
            raise ValueError(f"SimConfig.linear_velocity_bias_m_s must be 3 finite numbers "
                             f"(m/s); got {self.linear_velocity_bias_m_s!r}")
        object.__setattr__(self, "linear_velocity_bias_m_s", bias)
        pos = tuple(float(x) for x in self.predator_position)
        if len(pos) != 3 or not all(math.isfinite(x) for x in pos):
            raise ValueError("SimConfig.predator_position must be 3 finite numbers (m)")
        object.__setattr__(self, "predator_position", pos)
        items = dict(self.world_overrides).items()
        object.__setattr__(self, "world_overrides", tuple(sorted(
            (str(k), tuple(v) if isinstance(v, list) else v) for k, v in items)))
        for name, cls in (("trajectory", TrajectoryConfig), ("predator", MotionProgram),
                          ("limits", PredatorLimits), ("depth", DepthConfig),
                          ("dvs", DvsConfig), ("imu", ImuConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"SimConfig.{name} must be a {cls.__name__}")

    @property
    def sensor_size(self) -> tuple[int, int]:
        """``(W, H)`` in px."""
        return (self.width, self.height)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The camera: square-pixel pinhole with ``hfov_deg``."""
        return CameraIntrinsics.from_fov(self.width, self.height, self.hfov_deg)

    def to_dict(self) -> dict[str, Any]:
        """Every setting as plain JSON-able values (nested dicts for the sub-configs)."""
        out = dataclasses.asdict(self)
        out["world_overrides"] = dict(self.world_overrides)
        return _jsonable(out)


_NESTED = {"trajectory": TrajectoryConfig, "predator": MotionProgram, "limits": PredatorLimits,
           "depth": DepthConfig, "dvs": DvsConfig, "imu": ImuConfig}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def sim_config_from_dict(data: Mapping[str, Any], base: SimConfig | None = None) -> SimConfig:
    """Builds a :class:`SimConfig` from a (nested) mapping, e.g. a YAML preset.

    Nested sections (``trajectory``, ``predator``, ``limits``, ``depth``, ``dvs``, ``imu``)
    update the corresponding sub-config field by field; a ``size`` key ``"WxH"`` sets
    ``width`` and ``height``.

    Args:
        data: the settings; unknown keys raise.
        base: the config to update (default :class:`SimConfig`'s defaults).

    Returns:
        The new config.

    Raises:
        ValueError: on unknown keys or invalid values.
    """
    cfg = SimConfig() if base is None else base
    data = dict(data)
    if "size" in data:
        w, h = parse_size(data.pop("size"))
        data["width"], data["height"] = w, h
    known = {f.name for f in dataclasses.fields(SimConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown simulation settings {unknown}; known: {sorted(known)}")
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key in _NESTED:
            sub = getattr(cfg, key)
            if isinstance(value, _NESTED[key]):
                changes[key] = value
                continue
            if not isinstance(value, Mapping):
                raise ValueError(f"simulation setting {key!r} must be a mapping")
            sub_known = {f.name for f in dataclasses.fields(sub)}
            bad = sorted(set(value) - sub_known)
            if bad:
                raise ValueError(f"unknown {key} settings {bad}; known: {sorted(sub_known)}")
            vals = {k: (float(v) if isinstance(v, str) and v in ("inf", ".inf") else v)
                    for k, v in value.items()}
            vals = {k: (tuple(v) if isinstance(v, list) else v) for k, v in vals.items()}
            changes[key] = dataclasses.replace(sub, **vals)
        elif key == "world_overrides":
            merged = dict(cfg.world_overrides)
            merged.update(dict(value or {}))
            changes[key] = merged
        else:
            if isinstance(value, list):
                value = tuple(value)
            changes[key] = value
    return dataclasses.replace(cfg, **changes)


def load_sim_config(paths: Sequence[str | Path] = (), base: SimConfig | None = None,
                    **overrides: Any) -> SimConfig:
    """Composes YAML presets (``configs/sim/*.yaml``, in order) and keyword overrides.

    Args:
        paths: YAML files, or names of presets in ``configs/sim`` (without ``.yaml``).
        base: the starting config (default :class:`SimConfig`'s defaults).
        **overrides: settings applied last (nested sections as mappings).

    Returns:
        The composed :class:`SimConfig`.
    """
    import yaml

    cfg = SimConfig() if base is None else base
    for p in paths:
        path = _preset_path(p)
        with open(path) as fh:
            data = yaml.safe_load(fh) or {}
        if not isinstance(data, dict):
            raise ValueError(f"simulation preset {path} must be a mapping")
        try:
            cfg = sim_config_from_dict(data, cfg)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    if overrides:
        cfg = sim_config_from_dict(overrides, cfg)
    return cfg


def presets_dir() -> Path:
    """The folder of the shipped simulation presets (``configs/sim``)."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        cand = parent / "configs" / "sim"
        if cand.is_dir():
            return cand
    raise ValueError(f"no configs/sim folder above {here}")


def _preset_path(p: str | Path) -> Path:
    path = Path(p)
    if path.is_file():
        return path
    if path.suffix not in (".yaml", ".yml"):
        cand = presets_dir() / f"{p}.yaml"
        if cand.is_file():
            return cand
    raise ValueError(f"no simulation preset {p!r} (a YAML file or a name in {presets_dir()})")


def parse_size(text) -> tuple[int, int]:
    """``"640x480"`` (or a pair) → ``(640, 480)``."""
    if isinstance(text, list | tuple):
        w, h = text
    else:
        try:
            w, h = str(text).lower().split("x")
        except ValueError:
            raise ValueError(f"a size must look like 640x480; got {text!r}") from None
    try:
        w, h = int(w), int(h)
    except ValueError:
        raise ValueError(f"a size must look like 640x480; got {text!r}") from None
    if w < 1 or h < 1:
        raise ValueError(f"a size must be positive; got {text!r}")
    return w, h


def derived_seed(seed: int, stream: int) -> int:
    """A 32-bit seed for one random stream of a run, derived from the run's seed."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, 0x51A, stream])
               .generate_state(1)[0])


# --------------------------------------------------------------------------------------------
# Pure helpers: image-plane speed bound, depth sensor, fast prey box
# --------------------------------------------------------------------------------------------


def _grid(intr: CameraIntrinsics, n: int = 9, rect=None) -> tuple[np.ndarray, np.ndarray]:
    """Normalized image points ``(x, y)`` of an ``n × n`` grid over ``rect`` (px, continuous
    ``(x0, x1, y0, y1)``; default the whole image, pixel edges included)."""
    x0, x1, y0, y1 = ((-0.5, intr.width - 0.5, -0.5, intr.height - 0.5) if rect is None
                      else rect)
    xs = (np.linspace(x0, x1, n) - intr.cx) / intr.fx
    ys = (np.linspace(y0, y1, n) - intr.cy) / intr.fy
    return np.tile(xs, n), np.repeat(ys, n)  # = meshgrid(xs, ys), raveled


def flow_speed_bound(omega_cam, velocity_cam, z_min_m: float, intr: CameraIntrinsics,
                     grid: tuple[np.ndarray, np.ndarray], z_max_m: float = math.inf) -> float:
    """Bound on the image speed (px/s) of points seen at the ``grid`` pixels, at any depth in
    ``[z_min_m, z_max_m]``.

    The pinhole flow at normalized image point ``(x, y)`` of a point at depth ``Z`` is the
    rotational part ``ẋ = xy·ω_x − (1+x²)·ω_y + y·ω_z``, ``ẏ = (1+y²)·ω_x − xy·ω_y − x·ω_z``
    (independent of depth) plus the translational part ``(x·T_z − T_x, y·T_z − T_y)/Z``
    (times ``f_x``, ``f_y``). At a given point the flow is affine in ``1/Z``, so its norm over
    ``1/Z ∈ [1/z_max, 1/z_min]`` peaks at one of the two ends: the bound per point is exact
    (rotation and translation keep their signs, so a turn that compensates a sideways motion
    gives a small bound). The maximum over the grid is raised by 2 % for the points between
    grid points.

    Args:
        omega_cam: angular velocity (rad/s, camera axes), ``(3,)``.
        velocity_cam: the camera's velocity relative to the points (m/s, camera axes), ``(3,)``.
        z_min_m: the nearest depth of the points (m); ``inf`` drops the translation.
        intr: the camera.
        grid: normalized sample points (see :func:`_grid`).
        z_max_m: the farthest depth (m); ``inf`` (the sky) by default.

    Returns:
        px/s.
    """
    x, y = grid
    wx, wy, wz = (float(v) for v in omega_cam)
    ru = intr.fx * (x * y * wx - (1 + x * x) * wy + y * wz)
    rv = intr.fy * ((1 + y * y) * wx - x * y * wy - x * wz)
    if not (z_min_m > 0) or math.isinf(z_min_m):
        return 1.02 * float(np.sqrt(ru * ru + rv * rv).max())
    tx, ty, tz = (float(v) for v in velocity_cam)
    tu = intr.fx * (x * tz - tx)
    tv = intr.fy * (y * tz - ty)
    best = 0.0
    for inv_z in (1.0 / z_min_m, 0.0 if math.isinf(z_max_m) else 1.0 / z_max_m):
        u = ru + tu * inv_z
        v = rv + tv * inv_z
        best = max(best, float(np.sqrt(u * u + v * v).max()))
    return 1.02 * best


def image_speed_bound(omega_cam, velocity_cam, z_min_m, intr, prey_rel_velocity_cam=None,
                      prey_z_min_m=math.inf, grid=None, prey_grid=None,
                      prey_z_max_m=math.inf) -> float:
    """Bound on the image-plane speed (px/s) of every pixel: static scene and prey.

    The larger of :func:`flow_speed_bound` for the static scene (whole image, the camera's
    velocity, depths from the nearest scene depth to the sky) and for the prey (the prey's
    image region, the camera's velocity relative to the prey, the prey's depth range).

    Args:
        omega_cam: camera angular velocity (rad/s, camera axes).
        velocity_cam: camera velocity (m/s, camera axes).
        z_min_m: nearest scene depth (m).
        intr: the camera.
        prey_rel_velocity_cam: camera velocity relative to the prey (m/s, camera axes), or
            ``None`` without prey in view.
        prey_z_min_m: the prey's nearest depth (m).
        grid: the whole image's sample points (default a 9 × 9 grid).
        prey_grid: the prey region's sample points (default the whole image).
        prey_z_max_m: the prey's farthest depth (m).

    Returns:
        px/s.
    """
    grid = _grid(intr) if grid is None else grid
    s = flow_speed_bound(omega_cam, velocity_cam, z_min_m, intr, grid)
    if prey_rel_velocity_cam is not None and prey_z_min_m > 0:
        s = max(s, flow_speed_bound(omega_cam, prey_rel_velocity_cam, prey_z_min_m, intr,
                                    grid if prey_grid is None else prey_grid, prey_z_max_m))
    return s


def prey_image_rect(prey_cam: np.ndarray, radius_m: float, intr: CameraIntrinsics,
                    margin_px: float = 2.0):
    """Image rectangle (px, clipped to the image) holding a sphere of ``radius_m`` about the
    camera-frame point ``prey_cam``, or ``None`` when it is not in view (or too close).

    The sphere's image lies within ``±(r/(z − r))`` (normalized) of the centre's projection,
    for ``z > r``.
    """
    z = float(prey_cam[2])
    if z <= radius_m * 1.05:
        return None
    xc, yc = prey_cam[0] / z, prey_cam[1] / z
    half = radius_m / (z - radius_m) * math.sqrt(1 + xc * xc + yc * yc)
    x0 = intr.fx * (xc - half) + intr.cx - margin_px
    x1 = intr.fx * (xc + half) + intr.cx + margin_px
    y0 = intr.fy * (yc - half) + intr.cy - margin_px
    y1 = intr.fy * (yc + half) + intr.cy + margin_px
    x0, x1 = max(x0, -0.5), min(x1, intr.width - 0.5)
    y0, y1 = max(y0, -0.5), min(y1, intr.height - 0.5)
    if x1 <= x0 or y1 <= y0:
        return None
    return (x0, x1, y0, y1)


def depth_sensor(depth_z: np.ndarray, cfg: DepthConfig, rng: np.random.Generator) -> np.ndarray:
    """What the depth camera reports for a rendered z-depth map.

    Args:
        depth_z: rendered z-depth (m, ``inf`` = sky), ``(H, W)``.
        cfg: noise, holes, range.
        rng: generator (drawn from only for the enabled effects, in the order noise, holes).

    Returns:
        float32 ``(H, W)`` m, 0 where unknown (sky, holes, beyond range, non-positive).
    """
    z = np.array(depth_z, dtype=np.float32)
    if cfg.noise_rel > 0 or cfg.noise_quadratic_per_m > 0:
        finite = np.isfinite(z)
        zf = np.where(finite, z, 0.0)
        sigma = cfg.noise_rel * zf + cfg.noise_quadratic_per_m * zf * zf
        noise = rng.standard_normal(z.shape).astype(np.float32)
        z = np.where(finite, z + noise * sigma, z).astype(np.float32)
    if cfg.hole_fraction > 0:
        s = int(cfg.hole_size_px)
        h, w = z.shape
        coarse = rng.uniform(size=(-(-h // s), -(-w // s))) < cfg.hole_fraction
        holes = np.repeat(np.repeat(coarse, s, axis=0), s, axis=1)[:h, :w]
        z[holes] = 0.0
    bad = ~np.isfinite(z) | (z <= 0) | (z > cfg.max_range_m)
    z[bad] = 0.0
    return z


def fast_prey_box(prey: PreyState | None, body_points: np.ndarray, pose: Pose,
                  intr: CameraIntrinsics, mask_has_prey: bool | None = None):
    """Ground truth of the prey from points on its surface (an approximation of the exact box).

    Like :func:`spikefuse.sim.drone.ground_truth_box` (amodal box clipped to the image's pixel
    edges, centre = projection of the body centre, distance to the body centre), but the box
    is the extent of the projected ``body_points`` — a fixed sample of the surface — so it is
    at most a fraction of a px inside the exact one. Points behind the camera are dropped.

    Args:
        prey: the prey, or ``None``.
        body_points: surface points in the prey's body frame (m), ``(N, 3)``.
        pose: the camera.
        intr: the camera's intrinsics.
        mask_has_prey: whether the latest render's prey mask holds a prey pixel (occlusion);
            ``None`` skips the occlusion check.

    Returns:
        ``(center (2,), box (4,), visible, distance_m)``, NaN where not visible.
    """
    nan2, nan4 = np.full(2, np.nan), np.full(4, np.nan)
    if prey is None or not prey.visible_in_world:
        return nan2, nan4, False, float("nan")
    dist = float(np.linalg.norm(prey.position - pose.position))
    pts = body_points @ prey.rotation.T + prey.position
    pc = (pts - pose.position) @ pose.rotation
    front = pc[:, 2] > 1e-3
    if not np.any(front) or mask_has_prey is False:
        return nan2, nan4, False, dist
    pc = pc[front]
    u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
    v = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
    x0, x1 = max(float(u.min()), -0.5), min(float(u.max()), intr.width - 0.5)
    y0, y1 = max(float(v.min()), -0.5), min(float(v.max()), intr.height - 0.5)
    if x1 <= x0 or y1 <= y0:
        return nan2, nan4, False, dist
    c = (prey.position - pose.position) @ pose.rotation
    if c[2] > 0:
        center = np.array([intr.fx * c[0] / c[2] + intr.cx, intr.fy * c[1] / c[2] + intr.cy])
    else:
        center = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    return center, np.array([x0, y0, x1 - x0, y1 - y0]), True, dist


def _prey_box(prey: PreyState | None, pose: Pose, intr: CameraIntrinsics, shape: DroneShape,
              mask_has_prey: bool | None):
    """:func:`~spikefuse.sim.drone.ground_truth_box` (exact amodal box) with the occlusion
    taken from a flag (whether the latest render's prey mask holds a prey pixel; ``None``
    skips the check) instead of a mask."""
    center, box, visible, dist = ground_truth_box(prey, pose, intr, shape)
    if visible and mask_has_prey is False:
        return np.full(2, np.nan), np.full(4, np.nan), False, dist
    return center, box, visible, dist


def static_displacement_px(depth_prev: np.ndarray, pose_prev: Pose, pose_new: Pose,
                           intr: CameraIntrinsics, stride: int = 4) -> float:
    """Measured largest image displacement (px) of the static scene between two poses.

    Back-projects pixels (every ``stride``-th row and column, plus the last ones) of the
    previous render with their depth (sky as 10⁶ m, i.e. rotation only) and re-projects them
    from the new pose. For instrumenting the adaptive render step.

    Returns:
        px (0 when no pixel is in front of the new camera).
    """
    h, w = depth_prev.shape
    ys = np.unique(np.r_[np.arange(0, h, stride), h - 1])
    xs = np.unique(np.r_[np.arange(0, w, stride), w - 1])
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    z = depth_prev[gy, gx].astype(np.float64)
    z = np.where(np.isfinite(z) & (z > 0), z, 1e6)
    xn = (gx - intr.cx) / intr.fx
    yn = (gy - intr.cy) / intr.fy
    pc = np.stack([xn * z, yn * z, z], axis=-1).reshape(-1, 3)
    pw = pose_prev.camera_to_world(pc)
    q = pose_new.world_to_camera(pw)
    ok = q[:, 2] > 1e-6
    if not np.any(ok):
        return 0.0
    u = intr.fx * q[ok, 0] / q[ok, 2] + intr.cx
    v = intr.fy * q[ok, 1] / q[ok, 2] + intr.cy
    return float(np.hypot(u - gx.reshape(-1)[ok], v - gy.reshape(-1)[ok]).max())


def prey_displacement_px(body_points, prey_prev: PreyState, prey_new: PreyState,
                         pose_prev: Pose, pose_new: Pose, intr: CameraIntrinsics) -> float:
    """Measured largest image displacement (px) of the prey's surface points between two
    instants (points in front of both cameras only)."""
    a = (body_points @ prey_prev.rotation.T + prey_prev.position - pose_prev.position) \
        @ pose_prev.rotation
    b = (body_points @ prey_new.rotation.T + prey_new.position - pose_new.position) \
        @ pose_new.rotation
    ok = (a[:, 2] > 1e-3) & (b[:, 2] > 1e-3)
    if not np.any(ok):
        return 0.0
    ua = np.stack([intr.fx * a[ok, 0] / a[ok, 2], intr.fy * a[ok, 1] / a[ok, 2]], 1)
    ub = np.stack([intr.fx * b[ok, 0] / b[ok, 2], intr.fy * b[ok, 1] / b[ok, 2]], 1)
    return float(np.linalg.norm(ub - ua, axis=1).max())


# --------------------------------------------------------------------------------------------
# The simulation loop
# --------------------------------------------------------------------------------------------


@dataclass
class RenderStep:
    """One render step, as recorded in :func:`simulate`'s ``diagnostics`` list.

    Attributes:
        t0_us, t1_us: the step (µs).
        speed_bound_px_s: the image-speed bound used to choose it (px/s).
        bound_px: ``speed_bound_px_s · (t1 − t0)`` (px).
        static_px: measured largest displacement of the static scene (px).
        prey_px: measured largest displacement of the prey (px; 0 without prey in view).
        n_events: events the step produced.
    """

    t0_us: int
    t1_us: int
    speed_bound_px_s: float
    bound_px: float
    static_px: float
    prey_px: float
    n_events: int


class _Track:
    """The predator's motion: state at the current control tick and the held command."""

    def __init__(self, state: PredatorState, limits: PredatorLimits):
        self.limits = limits
        self.tick_state = state
        self.tick_us = 0
        self.command = VelocityCommand()
        self._memo: dict[int, PredatorState] = {}  # states since the tick (immutable)

    def set_command(self, t_us: int, command: VelocityCommand) -> None:
        self.tick_state = self.at(t_us)
        self.tick_us = t_us
        self.command = clip_command(command, self.limits)
        # re-evaluate at dt = 0 so the rates and acceleration are the new command's
        self.tick_state = step_predator(self.tick_state, self.command, 0.0, self.limits)
        self._memo.clear()

    def at(self, t_us: int) -> PredatorState:
        dt = (t_us - self.tick_us) * 1e-6
        if dt < 0:
            raise AssertionError("predator track queried before its tick")
        if dt == 0:
            return self.tick_state
        # the loop asks for the same instants several times (step end, next step's start,
        # probes): the state is a pure function of (tick state, command, t)
        state = self._memo.get(t_us)
        if state is None:
            if len(self._memo) >= 8:
                self._memo.clear()
            state = self._memo[t_us] = step_predator(self.tick_state, self.command, dt,
                                                     self.limits)
        return state


def _target_velocity(state: PredatorState, cmd: VelocityCommand) -> np.ndarray:
    fwd, right = heading_axes(state.yaw_rad)
    v = cmd.forward * fwd + cmd.lateral * right
    v[2] = cmd.vertical
    return v


def _omega_for_command(state: PredatorState, cmd: VelocityCommand) -> np.ndarray:
    return dataclasses.replace(state, yaw_rate=cmd.yaw_rate,
                               pitch_rate=cmd.pitch_rate).angular_velocity_camera()


def simulate(
    cfg: SimConfig,
    out_path: str | Path | None = None,
    controller: Controller | None = None,
    progress: bool = True,
    *,
    overwrite: bool = False,
    on_frame: Callable[[int, np.ndarray], None] | None = None,
    diagnostics: list | None = None,
    stats: dict | None = None,
    compression: str | None = "blosc-lz4",
    render_threads: int | None = None,
    world: World | None = None,
) -> Recording:
    """Runs one simulation.

    Args:
        cfg: the settings.
        out_path: an ``.h5`` file to stream the recording into (bounded memory); ``None``
            keeps everything in memory.
        controller: a closed-loop :class:`~spikefuse.sim.predator.Controller` called every
            control tick with an :class:`~spikefuse.sim.predator.Observation`; ``None`` uses
            ``cfg.predator`` (open loop).
        progress: show a tqdm progress bar (simulated seconds).
        overwrite: replace an existing ``out_path``.
        on_frame: called as ``on_frame(t_us, rgb)`` for every RGB frame (e.g. a video writer);
            ``rgb`` is reused afterwards — copy it to keep it.
        diagnostics: when a list, one :class:`RenderStep` per render step is appended, with
            the measured displacements (costly: for tests and tuning).
        stats: when a dict, timing and counts are stored in it (``renders``, ``events``,
            ``wall_s``, ``setup_s`` (world build and renderer set-up, included in ``wall_s``),
            ``render_s``, ``dvs_s``, ``gt_s``, ``write_s``).
        compression: the HDF5 writer's compression: ``"blosc-lz4"`` (default, the writer's
            default: several times faster to write than gzip, which at 640×480 took about a
            quarter of the run), ``"gzip"`` (files readable without ``hdf5plugin``),
            ``"lzf"`` or ``None``.
        render_threads: threads of each render (:class:`~spikefuse.sim.render.Renderer`'s
            ``num_threads``; ``None``: the CPUs the process may run on). The recording does
            not depend on it.
        world: the :class:`~spikefuse.sim.world.World` ``cfg`` names, built beforehand (e.g.
            once for the chases a process flies in it); ``None`` builds it here. Its config
            and seed must be ``cfg``'s (``load_world(cfg.world, **cfg.world_overrides)`` and
            ``cfg.world_seed``, else ``cfg.seed``); the recording does not depend on who
            built it.

    Returns:
        The :class:`~spikefuse.events.recording.Recording` (file-backed and lazy when
        ``out_path`` is given: close it when done).

    Raises:
        ValueError: on invalid settings, when ``out_path`` exists without ``overwrite``, or
            for a ``world`` built from other settings.
    """
    wall0 = time.perf_counter()
    timers = {"render_s": 0.0, "dvs_s": 0.0, "gt_s": 0.0, "write_s": 0.0}
    intr = cfg.intrinsics
    width, height = cfg.sensor_size
    world_cfg = load_world(cfg.world, **dict(cfg.world_overrides))
    world_seed = cfg.seed if cfg.world_seed is None else cfg.world_seed
    if world is None:
        world = World.build(world_cfg, world_seed)
    elif world.config != world_cfg or world.seed != world_seed:
        raise ValueError(f"the world given was built from {world.config.name!r} with seed "
                         f"{world.seed}; this simulation's is {world_cfg.name!r} with seed "
                         f"{world_seed} (or other settings): build it with "
                         "World.build(load_world(cfg.world, **cfg.world_overrides), seed)")
    shape = DroneShape(span_m=cfg.prey_span_m)
    renderer = Renderer(world, intr, prey_shape=shape, supersample=cfg.supersample,
                        num_threads=render_threads)
    buf = renderer.new_buffers()
    body_points = prey_points(PreyState(np.zeros(3)), shape, 400)
    timers["setup_s"] = time.perf_counter() - wall0

    # predator and prey
    yaw0 = math.radians(cfg.predator_yaw_deg)
    state0 = PredatorState(position=cfg.predator_position, yaw_rad=yaw0,
                           pitch_rad=math.radians(cfg.predator_pitch_deg))
    track = _Track(state0, cfg.limits)
    traj_cfg = dataclasses.replace(cfg.trajectory, view_half_angle_deg=cfg.hfov_deg / 2,
                                   prey_radius_m=shape.bounding_radius_m)
    trajectory = PreyTrajectory.build(traj_cfg, cfg.seed, cfg.predator_position, yaw0)

    def prey_at(t_us: int) -> PreyState | None:
        return trajectory.state(t_us * 1e-6) if cfg.prey else None

    program = cfg.predator

    # schedules (µs)
    t_end = int(round(cfg.seconds * 1e6))
    frame_t = sample_times_us(cfg.fps, t_end - 1)
    depth_t = (sample_times_us(cfg.depth.fps, t_end - 1) if cfg.depth.fps > 0
               else np.zeros(0, np.int64))
    tick_t = sample_times_us(cfg.control_hz, t_end - 1)  # on the frames' clock at 30 Hz
    n_epochs = -(-t_end // cfg.epoch_us)
    edges = cfg.epoch_us * np.arange(n_epochs + 1, dtype=np.int64)
    gyro_t = sample_times_us(cfg.imu.gyro_rate_hz, t_end - 1)
    accel_t = sample_times_us(cfg.imu.accel_rate_hz, t_end - 1)

    # probes: instants where the predator's state is recorded without a render
    probe_kinds = {}
    for kind, times in (("edge", edges), ("gyro", gyro_t), ("accel", accel_t)):
        for t in times.tolist():
            probe_kinds.setdefault(t, []).append(kind)
    probe_times = np.array(sorted(probe_kinds), dtype=np.int64)
    probe_i = 0
    edge_rot, edge_pos, edge_zref = [], [], []
    gyro_true, accel_true, lin_true = [], [], []
    epoch_gt: list[tuple[int, Any]] = []
    z_ref_current = math.nan

    dvs_cfg = dataclasses.replace(cfg.dvs, seed=derived_seed(cfg.seed, _SEED_DVS))
    imu_cfg = dataclasses.replace(cfg.imu, seed=derived_seed(cfg.seed, _SEED_IMU))
    depth_rng = np.random.default_rng(derived_seed(cfg.seed, _SEED_DEPTH))
    vel_rng = np.random.default_rng(derived_seed(cfg.seed, _SEED_VELOCITY))
    lin_rng = np.random.default_rng(derived_seed(cfg.seed, _SEED_LINEAR_VELOCITY))
    dvs = DvsEmulator(dvs_cfg, cfg.sensor_size) if cfg.events else None

    provenance = {
        "generator": GENERATOR,
        "seed": str(cfg.seed),
        "world": world_cfg.name,
        "world_seed": str(world_seed),
        "dvs_seed": str(dvs_cfg.seed),
        "imu_seed": str(imu_cfg.seed),
        "trajectory": cfg.trajectory.kind,
        "prey_speed_m_s": str(cfg.trajectory.speed_m_s),
        "predator": "controller" if controller is not None else program.kind,
        "config": json.dumps(cfg.to_dict(), sort_keys=True),
        "imu_axes": "camera frame (x right, y down, z forward); accel = specific force a - g "
                    "(+9.81 m/s^2 along up, i.e. accel_y = -9.81 when level and still); "
                    f"gyro {cfg.imu.gyro_rate_hz} Hz, accel {cfg.imu.accel_rate_hz} Hz held "
                    "on the gyro clock",
        "ground_truth": "per epoch start (k*epoch_us) and per frame, exact amodal box, "
                        "merged in time order",
        "depth": "z-depth in m, 0 = unknown",
        "self_velocity": "true mean image-centre speed per epoch (px/s)"
                         + (f" with {cfg.self_velocity_noise} noise "
                            f"{cfg.self_velocity_noise_percent}%"
                            if cfg.self_velocity_noise_percent > 0 else ""),
        "linear_velocity": "predator's own velocity, camera frame (x right, y down, z forward), "
                           "m/s, on the gyro clock"
                           + (f" with {cfg.linear_velocity_noise} noise "
                              f"{cfg.linear_velocity_noise_percent}%"
                              if cfg.linear_velocity_noise_percent > 0 else "")
                           + (f" plus bias {list(cfg.linear_velocity_bias_m_s)} m/s"
                              if any(cfg.linear_velocity_bias_m_s) else ""),
        "epoch_us": str(cfg.epoch_us),
    }

    writer = None
    if out_path is not None:
        from spikefuse.events.hdf5_writer import Hdf5RecordingWriter

        out_path = Path(out_path)
        writer = Hdf5RecordingWriter(out_path, cfg.sensor_size, overwrite=overwrite,
                                     provenance=provenance, intrinsics=intr,
                                     compression=compression)
    mem_events: list[np.ndarray] = []
    mem_frames: list[np.ndarray] = []
    mem_depth: list[np.ndarray] = []
    frame_gt: list[tuple[int, Any]] = []
    n_events = 0
    n_renders = 0
    tick_events: list[np.ndarray] = []
    latest_frame: tuple[int, np.ndarray] | None = None
    latest_depth: np.ndarray | None = None
    mask_has_prey: bool | None = None
    z_min = math.inf
    grid = _grid(intr)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(cfg.seconds, 6), unit="sim s", desc="simulate",
                   bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}]")

    def render(t_us, state, prey, need_rgb):
        nonlocal n_renders
        t0 = time.perf_counter()
        renderer.render(state.pose, prey, t_us * 1e-6, buf, need_rgb=need_rgb,
                        need_depth=True, need_mask=True)
        timers["render_s"] += time.perf_counter() - t0
        n_renders += 1

    def emit_events(ev):
        nonlocal n_events
        if ev.size == 0:
            return
        n_events += ev.size
        if controller is not None:
            tick_events.append(ev)
        if writer is not None:
            t0 = time.perf_counter()
            writer.append_events(ev)
            timers["write_s"] += time.perf_counter() - t0
        else:
            mem_events.append(ev)

    def outputs_at(t_us, state, prey, fi, di):
        """Frame / depth outputs of a render at ``t_us`` (indices into the schedules)."""
        nonlocal latest_frame, latest_depth, z_ref_current
        if fi is not None:
            t0 = time.perf_counter()
            gt = ground_truth_box(prey, state.pose, intr, shape, buf.prey_mask)
            timers["gt_s"] += time.perf_counter() - t0
            frame_gt.append((t_us, gt))
            rgb = buf.rgb
            if on_frame is not None:
                on_frame(t_us, rgb)
            if writer is not None:
                t0 = time.perf_counter()
                writer.append_frame(t_us, rgb)
                timers["write_s"] += time.perf_counter() - t0
            else:
                mem_frames.append(rgb.copy())
            if controller is not None:
                latest_frame = (t_us, rgb.copy())
        if di is not None:
            d = depth_sensor(buf.depth, cfg.depth, depth_rng)
            sub = buf.depth[::4, ::4]
            fin = sub[np.isfinite(sub) & (sub > 0)]
            z_ref_current = float(np.median(fin)) if fin.size else math.nan
            if writer is not None:
                t0 = time.perf_counter()
                writer.append_depth(t_us, d)
                timers["write_s"] += time.perf_counter() - t0
            else:
                mem_depth.append(d)
            if controller is not None:
                latest_depth = d

    def run_probes(t_lo, t_hi):
        """Records the predator (and prey) at probe instants in ``[t_lo, t_hi)``."""
        nonlocal probe_i
        while probe_i < probe_times.size and probe_times[probe_i] < t_hi:
            tp = int(probe_times[probe_i])
            if tp < t_lo:
                raise AssertionError("probe skipped")
            st = track.at(tp)
            for kind in probe_kinds[tp]:
                if kind == "edge":
                    edge_rot.append(st.rotation)
                    edge_pos.append(st.position.copy())
                    edge_zref.append(z_ref_current)
                    if tp < t_end:
                        t0 = time.perf_counter()
                        epoch_gt.append((tp, _prey_box(prey_at(tp), st.pose, intr, shape,
                                                       mask_has_prey)))
                        timers["gt_s"] += time.perf_counter() - t0
                elif kind == "gyro":
                    gyro_true.append(st.angular_velocity_camera())
                    lin_true.append(st.velocity_camera())
                else:
                    accel_true.append((st.rotation, st.acceleration.copy()))
            probe_i += 1

    def control(t_us):
        state = track.at(t_us)
        if controller is None:
            cmd = program.command(t_us * 1e-6)
        else:
            ev = np.concatenate(tick_events) if tick_events else empty_events()
            tick_events.clear()
            prey = prey_at(t_us)
            obs = Observation(
                t_us=t_us, predator=state, events=ev,
                frame=None if latest_frame is None else latest_frame[1],
                frame_t_us=None if latest_frame is None else latest_frame[0],
                depth=latest_depth, gyro=None,
                truth=TargetState(*_prey_box(prey, state.pose, intr, shape, mask_has_prey)),
                context={"intrinsics": intr, "sensor_size": cfg.sensor_size},
            )
            cmd = controller(t_us * 1e-6, obs)
            if not isinstance(cmd, VelocityCommand):
                raise ValueError(f"the controller must return a VelocityCommand; got "
                                 f"{type(cmd).__name__}")
        track.set_command(t_us, cmd)

    try:
        # t = 0: first command, first render
        fi_next, di_next = 0, 0
        control(0)
        tick_i = 1
        next_tick = int(tick_t[1]) if tick_t.size > 1 else t_end
        t = 0
        state = track.at(0)
        prey = prey_at(0)
        need_rgb = frame_t.size > 0 and frame_t[0] == 0
        need_depth = depth_t.size > 0 and depth_t[0] == 0
        if cfg.events or need_rgb or need_depth:
            render(0, state, prey, need_rgb)
            mask_has_prey = bool(buf.prey_mask.any()) if prey is not None else None
            z_min = float(buf.depth.min())  # inf when all sky
        if dvs is not None:
            t0 = time.perf_counter()
            dvs.reset_log(dvs.log_linear(buf.intensity), 0)
            timers["dvs_s"] += time.perf_counter() - t0
        outputs_at(0, state, prey, 0 if need_rgb else None, 0 if need_depth else None)
        if need_rgb:
            fi_next = 1
        if need_depth:
            di_next = 1
        prev_depth = buf.depth.copy() if diagnostics is not None else None
        prev_pose, prev_prey = state.pose, prey

        while t < t_end:
            stops = [next_tick, t_end]
            if fi_next < frame_t.size:
                stops.append(int(frame_t[fi_next]))
            if di_next < depth_t.size:
                stops.append(int(depth_t[di_next]))
            t_next = min(stops)
            speed = 0.0
            if cfg.events:
                state = track.at(t)
                cmd = track.command
                omega = _omega_for_command(state, cmd)
                vel_w = state.velocity
                rot = state.rotation
                v_cam = rot.T @ vel_w
                prey_rel = None
                prey_z = prey_z_far = math.inf
                prey_grid = None
                if prey is not None:
                    pc = rot.T @ (prey.position - state.position)
                    rect = prey_image_rect(pc, shape.bounding_radius_m, intr)
                    if rect is not None:
                        prey_z = float(pc[2]) - shape.bounding_radius_m
                        prey_z_far = float(pc[2]) + shape.bounding_radius_m
                        prey_rel = rot.T @ (vel_w - trajectory.velocity(t * 1e-6))
                        prey_grid = _grid(intr, 5, rect)
                speed = image_speed_bound(omega, v_cam, max(z_min, 0.05), intr, prey_rel,
                                          prey_z, grid, prey_grid, prey_z_far)
                # while the velocity ramps toward the command the flow is largest at one of
                # the two ends (it is convex in the velocity): bound with the target too
                v_tgt = _target_velocity(state, cmd)
                if not np.allclose(v_tgt, vel_w, atol=1e-9):
                    rel_t = None
                    if prey_rel is not None:
                        rel_t = rot.T @ (v_tgt - trajectory.velocity(t * 1e-6))
                    speed = max(speed, image_speed_bound(omega, rot.T @ v_tgt,
                                                         max(z_min, 0.05), intr, rel_t,
                                                         prey_z, grid, prey_grid, prey_z_far))
                dt = (cfg.max_render_us if speed <= 0 else
                      int(cfg.max_px_per_render / speed * 1e6))
                dt = min(max(dt, cfg.min_render_us), cfg.max_render_us)
                # split the way to the next stop into equal steps (no sliver steps)
                remaining = t_next - t
                n_steps = -(-remaining // dt)
                t_next = t + -(-remaining // n_steps)
            run_probes(t, t_next)
            is_frame = fi_next < frame_t.size and frame_t[fi_next] == t_next
            is_depth = di_next < depth_t.size and depth_t[di_next] == t_next
            state = track.at(t_next)
            prey = prey_at(t_next)
            if cfg.events or is_frame or is_depth:
                render(t_next, state, prey, bool(is_frame))
                mask_has_prey = bool(buf.prey_mask.any()) if prey is not None else None
                z_min = float(buf.depth.min())
                if dvs is not None:
                    t0 = time.perf_counter()
                    ev = dvs.step_log(dvs.log_linear(buf.intensity), t_next)
                    timers["dvs_s"] += time.perf_counter() - t0
                    emit_events(ev)
                    if diagnostics is not None:
                        pose = state.pose
                        s_px = static_displacement_px(prev_depth, prev_pose, pose, intr)
                        p_px = 0.0
                        if prey is not None and prev_prey is not None:
                            p_px = prey_displacement_px(body_points, prev_prey, prey,
                                                        prev_pose, pose, intr)
                        diagnostics.append(RenderStep(t, t_next, speed,
                                                      speed * (t_next - t) * 1e-6, s_px, p_px,
                                                      int(ev.size)))
                        prev_depth = buf.depth.copy()
                        prev_pose, prev_prey = pose, prey
                outputs_at(t_next, state, prey, fi_next if is_frame else None,
                           di_next if is_depth else None)
            if is_frame:
                fi_next += 1
            if is_depth:
                di_next += 1
            if bar is not None:
                bar.update((t_next - t) * 1e-6)
            t = t_next
            if t == next_tick and t < t_end:
                control(t)
                tick_i += 1
                next_tick = int(tick_t[tick_i]) if tick_i < tick_t.size else t_end
        run_probes(t_end, np.iinfo(np.int64).max)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        renderer.close()
        if bar is not None:
            bar.close()

    # slow streams
    t0 = time.perf_counter()
    rot_a = np.array([r for r, _ in accel_true])
    acc_a = np.array([a for _, a in accel_true])
    imu = emulate_imu(gyro_t, np.array(gyro_true), accel_t,
                      specific_force_camera(rot_a, acc_a, cfg.imu.gravity_m_s2), imu_cfg).imu
    z_ref = (np.array(edge_zref[:-1]) if cfg.self_velocity_z_ref_m is None
             else cfg.self_velocity_z_ref_m)
    v_true = epoch_self_velocity(np.array(edge_rot), np.array(edge_pos), edges, intr.fx,
                                 intr.fy, z_ref)
    v_rec = noisy_self_velocity(v_true, cfg.self_velocity_noise_percent, vel_rng,
                                cfg.self_velocity_noise)
    self_velocity = SampleHoldSeries(edges[:-1], v_rec, name="self_velocity")
    linear_velocity = SampleHoldSeries(
        gyro_t, noisy_linear_velocity(np.array(lin_true).reshape(-1, 3),
                                      cfg.linear_velocity_noise_percent, lin_rng,
                                      cfg.linear_velocity_noise, cfg.linear_velocity_bias_m_s),
        name="linear_velocity")
    ground_truth = _merge_ground_truth(epoch_gt, frame_gt)
    provenance["renders"] = str(n_renders)
    provenance["events"] = str(n_events)
    timers["gt_s"] += time.perf_counter() - t0

    if writer is not None:
        t0 = time.perf_counter()
        try:
            writer.set_imu(imu)
            writer.set_self_velocity(self_velocity)
            writer.set_linear_velocity(linear_velocity)
            writer.set_ground_truth(ground_truth)
            writer.update_provenance({"renders": provenance["renders"],
                                      "events": provenance["events"]})
            writer.close()
        except BaseException:
            writer.abort()
            raise
        timers["write_s"] += time.perf_counter() - t0
    if stats is not None:
        stats.update(timers)
        stats.update(renders=n_renders, events=n_events, frames=int(frame_t.size),
                     depth_maps=int(depth_t.size), epochs=int(n_epochs),
                     wall_s=time.perf_counter() - wall0, sim_s=cfg.seconds)
    if writer is not None:
        from spikefuse.events.hdf5 import read_hdf5

        # the file was just written by this call: trusted, no checking process (it decoded
        # the whole file again, ~5 % of a run at 640×480)
        return read_hdf5(out_path, verify=False)
    events = np.concatenate(mem_events) if mem_events else empty_events()
    return Recording(
        events=events,
        sensor_size=cfg.sensor_size,
        imu=imu,
        self_velocity=self_velocity,
        linear_velocity=linear_velocity,
        depth=(SampleHoldSeries(depth_t, np.stack(mem_depth), name="depth")
               if mem_depth else None),
        frames=(SampleHoldSeries(frame_t, np.stack(mem_frames), name="frames")
                if mem_frames else None),
        ground_truth=ground_truth,
        intrinsics=intr,
        provenance=provenance,
    )


def _merge_ground_truth(epoch_gt, frame_gt) -> GroundTruth:
    """One time-sorted ground truth; at equal times the frame's (exact) entry wins."""
    entries = {t: gt for t, gt in epoch_gt}
    entries.update({t: gt for t, gt in frame_gt})
    times = np.array(sorted(entries), dtype=np.int64)
    center = np.array([entries[t][0] for t in times.tolist()]).reshape(-1, 2)
    box = np.array([entries[t][1] for t in times.tolist()]).reshape(-1, 4)
    visible = np.array([entries[t][2] for t in times.tolist()], dtype=bool)
    dist = np.array([entries[t][3] for t in times.tolist()], dtype=np.float64)
    return GroundTruth(times, center, box, visible, dist)


def frame_labels(recording: Recording) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-frame labels of a simulated recording: ground truth held at each frame time.

    Returns:
        ``(t_us (N,), present bool (N,), box (N, 4) px xywh, NaN where absent)``.
    """
    if recording.frames is None or recording.ground_truth is None:
        raise ValueError("the recording has no frames or no ground truth")
    t = recording.frames.t_us
    gt = recording.ground_truth
    idx = np.maximum(np.searchsorted(gt.t_us, t, side="right") - 1, 0)
    return t, gt.visible[idx], gt.box[idx]


__all__ = [
    "GENERATOR",
    "DepthConfig",
    "RenderStep",
    "SimConfig",
    "depth_sensor",
    "derived_seed",
    "fast_prey_box",
    "frame_labels",
    "flow_speed_bound",
    "image_speed_bound",
    "load_sim_config",
    "parse_size",
    "presets_dir",
    "prey_displacement_px",
    "prey_image_rect",
    "sim_config_from_dict",
    "simulate",
    "static_displacement_px",
]
