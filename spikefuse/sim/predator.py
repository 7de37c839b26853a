"""The predator drone: velocity-command kinematics, programmed motions, the controller hook.

The predator is driven the way PEDRA/AirSim drones are (paper, section 3.1): every control tick
a :class:`VelocityCommand` — forward, lateral and vertical speed plus yaw and pitch rates — is
chosen, by a programmed motion for open-loop runs or by a :class:`Controller` for closed-loop
ones, and :func:`step_predator` integrates it.

Frames and signs (those of :mod:`spikefuse.sim.geometry`):

- World: ``x`` east, ``y`` north, ``z`` up (m).
- The **heading frame** in which translation is commanded: ``forward`` is horizontal along the
  heading (the camera's optical axis projected on the ground), ``lateral`` is horizontal to the
  right, ``vertical`` is world up. A quadrotor's translation does not tilt with its camera, so
  the camera pitch does not change where ``forward`` goes.
- ``yaw`` (rad): 0 looks north, **positive turns left** (counter-clockwise from above), as
  :func:`spikefuse.sim.geometry.camera_rotation`. ``yaw_rate`` > 0 turns left, so a camera-
  fixed gyro reads ``ω_y = −yaw_rate`` when level (camera ``y`` points down).
- ``pitch`` (rad): the camera's elevation, **positive = nose up**; ``pitch_rate`` > 0 raises it
  and a camera-fixed gyro reads ``ω_x = +pitch_rate``. Pitch is clipped to
  ``±limits.max_pitch_rad``. Roll stays 0.

Kinematics (:func:`step_predator`) is exact for a command held over the step once the
commanded velocity is reached, so stepping by ``a`` then ``b`` gives the state of one step by
``a + b`` (up to rounding); while the velocity still ramps *and* the heading turns, the ramp
aims at the step's start heading, and a split step differs by about ``a·ω·dt²``. The simulator
reads the pose at any instant between two control ticks by stepping from the tick's state, so
its poses are consistent by construction. Translation follows the
commanded velocity with a bounded acceleration (``limits.max_accel_m_s2``; ``inf`` for an
instant response); angular rates are applied at once (clipped to their limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from spikefuse.sim.geometry import Pose, camera_rotation

# --------------------------------------------------------------------------------------------
# Commands, limits, state
# --------------------------------------------------------------------------------------------


def _finite(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number; got {v!r}")
    return float(v)


@dataclass(frozen=True)
class VelocityCommand:
    """One control tick's command, in the heading frame (see the module notes).

    Attributes:
        forward: speed along the heading (m/s), horizontal.
        lateral: speed to the right (m/s), horizontal.
        vertical: speed up (m/s).
        yaw_rate: heading rate (rad/s), positive turns left.
        pitch_rate: camera pitch rate (rad/s), positive raises the nose.
    """

    forward: float = 0.0
    lateral: float = 0.0
    vertical: float = 0.0
    yaw_rate: float = 0.0
    pitch_rate: float = 0.0

    def __post_init__(self):
        for name in ("forward", "lateral", "vertical", "yaw_rate", "pitch_rate"):
            object.__setattr__(self, name, _finite(f"VelocityCommand.{name}",
                                                   getattr(self, name)))


HOVER = VelocityCommand()
"""The zero command."""


@dataclass(frozen=True)
class PredatorLimits:
    """What the predator can do; commands are clipped to these.

    Attributes:
        max_speed_m_s: horizontal speed limit (m/s); a faster command is scaled down keeping
            its direction.
        max_vertical_m_s: vertical speed limit (m/s).
        max_accel_m_s2: acceleration limit when following a velocity command (m/s²); ``inf``
            reaches the commanded velocity at once.
        max_yaw_rate_rad_s: yaw-rate limit (rad/s).
        max_pitch_rate_rad_s: pitch-rate limit (rad/s).
        max_pitch_rad: camera pitch is kept in ``[−max_pitch_rad, +max_pitch_rad]``.
        min_altitude_m: the predator does not descend below this height (m); a descent is
            stopped there.
    """

    max_speed_m_s: float = 15.0
    max_vertical_m_s: float = 5.0
    max_accel_m_s2: float = 10.0
    max_yaw_rate_rad_s: float = 3.0
    max_pitch_rate_rad_s: float = 2.0
    max_pitch_rad: float = math.radians(60.0)
    min_altitude_m: float = 0.2

    def __post_init__(self):
        for name in ("max_speed_m_s", "max_vertical_m_s", "max_accel_m_s2",
                     "max_yaw_rate_rad_s", "max_pitch_rate_rad_s", "max_pitch_rad"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v) or v <= 0:
                raise ValueError(f"PredatorLimits.{name} must be > 0; got {v!r}")
        if self.max_pitch_rad >= math.pi / 2:
            raise ValueError("PredatorLimits.max_pitch_rad must be below π/2 (no looping)")
        _finite("PredatorLimits.min_altitude_m", self.min_altitude_m)


def _vec3(name: str, v) -> np.ndarray:
    arr = np.array(v, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"PredatorState.{name} must be 3 finite numbers; got {v!r}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class PredatorState:
    """The predator at one instant.

    Attributes:
        t_s: time (s).
        position: camera centre in the world (m), ``(3,)``.
        yaw_rad: heading (rad), 0 = north, positive = left of north; wrapped to ``(−π, π]``.
        pitch_rad: camera elevation (rad), positive = up.
        velocity: velocity in the world (m/s), ``(3,)``.
        acceleration: acceleration in the world at this instant (m/s²), ``(3,)`` (what the
            accelerometer sees besides gravity).
        yaw_rate: yaw rate being applied (rad/s).
        pitch_rate: pitch rate being applied (rad/s); 0 while held at a pitch limit.
    """

    t_s: float = 0.0
    position: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 2.0]))
    yaw_rad: float = 0.0
    pitch_rad: float = 0.0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rate: float = 0.0
    pitch_rate: float = 0.0

    def __post_init__(self):
        for name in ("position", "velocity", "acceleration"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        for name in ("t_s", "yaw_rad", "pitch_rad", "yaw_rate", "pitch_rate"):
            object.__setattr__(self, name, _finite(f"PredatorState.{name}", getattr(self, name)))

    @property
    def rotation(self) -> np.ndarray:
        """World-from-camera rotation ``(3, 3)``."""
        return camera_rotation(self.yaw_rad, self.pitch_rad)

    @property
    def pose(self) -> Pose:
        """The camera pose."""
        return Pose(self.position, self.rotation)

    def angular_velocity_camera(self) -> np.ndarray:
        """True angular velocity in camera axes (rad/s), ``(3,)``: what a camera-fixed gyro
        measures. Yaw turns about world ``z``, pitch about the camera's ``x`` axis, so
        ``ω_cam = Rᵀ (yaw_rate·ẑ) + pitch_rate·x̂``."""
        r = self.rotation
        return r.T @ np.array([0.0, 0.0, self.yaw_rate]) + np.array([self.pitch_rate, 0.0, 0.0])

    def velocity_camera(self) -> np.ndarray:
        """Translational velocity in camera axes (m/s), ``(3,)``."""
        return self.rotation.T @ self.velocity


def heading_axes(yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """World directions of the heading frame's ``forward`` and ``lateral`` (right) axes.

    Args:
        yaw_rad: heading (rad), 0 = north, positive = left.

    Returns:
        ``(forward, right)``, unit horizontal ``(3,)`` vectors; at yaw 0 ``(0, 1, 0)`` (north)
        and ``(1, 0, 0)`` (east).
    """
    s, c = math.sin(yaw_rad), math.cos(yaw_rad)
    return np.array([-s, c, 0.0]), np.array([c, s, 0.0])


def clip_command(command: VelocityCommand, limits: PredatorLimits) -> VelocityCommand:
    """The command with its speeds and rates clipped to ``limits``."""
    f, lat = command.forward, command.lateral
    h = math.hypot(f, lat)
    if h > limits.max_speed_m_s:
        f, lat = f * limits.max_speed_m_s / h, lat * limits.max_speed_m_s / h
    return VelocityCommand(
        forward=f,
        lateral=lat,
        vertical=float(np.clip(command.vertical, -limits.max_vertical_m_s,
                               limits.max_vertical_m_s)),
        yaw_rate=float(np.clip(command.yaw_rate, -limits.max_yaw_rate_rad_s,
                               limits.max_yaw_rate_rad_s)),
        pitch_rate=float(np.clip(command.pitch_rate, -limits.max_pitch_rate_rad_s,
                                 limits.max_pitch_rate_rad_s)),
    )


def _wrap(angle: float) -> float:
    a = math.remainder(angle, 2.0 * math.pi)
    return math.pi if a == -math.pi else a


def _heading_velocity(yaw0: float, yaw_rate: float, t: float, fwd: float, lat: float):
    """World horizontal velocity of a heading-frame velocity ``(fwd, lat)`` at ``yaw0+rate·t``
    and its integral over ``[0, t]`` (exact, for a constant yaw rate)."""
    psi = yaw0 + yaw_rate * t
    fwd_ax, right_ax = heading_axes(psi)
    vel = fwd * fwd_ax + lat * right_ax
    if abs(yaw_rate) * t < 1e-9:
        fwd0, right0 = heading_axes(yaw0)
        disp = (fwd * (fwd_ax + fwd0) + lat * (right_ax + right0)) * 0.5 * t
    else:
        # ∫ forward(ψ0+ωs) ds and ∫ right(ψ0+ωs) ds over [0, t].
        c0, s0 = math.cos(yaw0), math.sin(yaw0)
        c1, s1 = math.cos(psi), math.sin(psi)
        int_fwd = np.array([(c1 - c0), (s1 - s0), 0.0]) / yaw_rate
        int_right = np.array([(s1 - s0), -(c1 - c0), 0.0]) / yaw_rate
        disp = fwd * int_fwd + lat * int_right
    return vel, disp


def step_predator(
    state: PredatorState,
    command: VelocityCommand,
    dt_s: float,
    limits: PredatorLimits = PredatorLimits(),
) -> PredatorState:
    """Advances the predator by ``dt_s`` under ``command`` (held over the step).

    The command is clipped to ``limits``; yaw and pitch integrate their rates (pitch clipped to
    its limit); the target velocity is the command in the heading frame. With a finite
    acceleration limit the velocity moves toward the target along a straight line in velocity
    space at ``max_accel_m_s2`` — the target is taken at the heading of the step's start (the
    ramps last a fraction of a second; only the constant-velocity part turns with the heading);
    once reached, the velocity follows the turning heading exactly. Position integrates the
    velocity exactly. The predator stops descending at ``limits.min_altitude_m``.

    Args:
        state: the state at the step's start.
        command: the command held over the step.
        dt_s: the step (s), ≥ 0.
        limits: the predator's limits.

    Returns:
        The new :class:`PredatorState` at ``state.t_s + dt_s`` (a new object; ``state`` is not
        modified).

    Raises:
        ValueError: for a negative or non-finite ``dt_s``.
    """
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s must be a finite number ≥ 0 s; got {dt_s!r}")
    cmd = clip_command(command, limits)
    dt = float(dt_s)

    # Rotation.
    yaw_rate = cmd.yaw_rate
    pitch_rate = cmd.pitch_rate
    pitch1 = state.pitch_rad + pitch_rate * dt
    lim = limits.max_pitch_rad
    if pitch1 > lim or pitch1 < -lim:
        pitch1 = float(np.clip(pitch1, -lim, lim))
        pitch_rate = 0.0  # held at the limit from here on
    yaw0 = state.yaw_rad
    yaw1 = _wrap(yaw0 + yaw_rate * dt)

    # Translation: ramp from v0 toward the target (at the start heading), then follow it.
    v0 = state.velocity.copy()
    fwd_ax0, right_ax0 = heading_axes(yaw0)
    v_target0 = cmd.forward * fwd_ax0 + cmd.lateral * right_ax0
    v_target0[2] = cmd.vertical
    dv = v_target0 - v0
    gap = float(np.linalg.norm(dv))
    a_max = limits.max_accel_m_s2
    t_ramp = 0.0 if gap == 0.0 else (gap / a_max if math.isfinite(a_max) else 0.0)
    if t_ramp >= dt and t_ramp > 0:
        acc = dv / gap * a_max
        vel = v0 + acc * dt
        disp = v0 * dt + 0.5 * acc * dt * dt
    else:
        acc_ramp = dv / gap * a_max if (gap > 0 and t_ramp > 0) else np.zeros(3)
        disp = v0 * t_ramp + 0.5 * acc_ramp * t_ramp * t_ramp
        rest = dt - t_ramp
        yaw_r = yaw0 + yaw_rate * t_ramp
        vel_h, disp_h = _heading_velocity(yaw_r, yaw_rate, rest, cmd.forward, cmd.lateral)
        vel = vel_h.copy()
        vel[2] = cmd.vertical
        disp = disp + disp_h + np.array([0.0, 0.0, cmd.vertical * rest])
        acc = np.zeros(3)
        if yaw_rate != 0.0:  # centripetal acceleration of a turning velocity
            acc = yaw_rate * np.array([-vel[1], vel[0], 0.0])

    pos = state.position + disp
    if pos[2] < limits.min_altitude_m and vel[2] <= 0:
        pos[2] = max(limits.min_altitude_m, min(pos[2], state.position[2]))
        vel[2] = 0.0
        acc[2] = 0.0
    return PredatorState(
        t_s=state.t_s + dt,
        position=pos,
        yaw_rad=yaw1,
        pitch_rad=pitch1,
        velocity=vel,
        acceleration=acc,
        yaw_rate=yaw_rate,
        pitch_rate=pitch_rate,
    )


# --------------------------------------------------------------------------------------------
# Controllers and programmed motions
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Observation:
    """What a controller sees at a control tick (everything the predator's sensors gave so
    far, plus the truth for oracle and test controllers).

    Attributes:
        t_us: the tick's time (µs).
        predator: the predator's true state at the tick.
        events: the DVS events since the previous tick (``EVENT_DTYPE``); empty when the run
            emulates no events.
        frame: the latest RGB frame, uint8 ``(H, W, 3)``, or ``None`` before the first.
        frame_t_us: its time (µs), or ``None``.
        depth: the latest depth map (m, 0 = unknown), float32 ``(H, W)``, or ``None``.
        gyro: the latest gyro reading (rad/s, camera axes) ``(3,)``, or ``None`` (the IMU is
            emulated after the run in this version, so ``None``: use ``predator``).
        truth: the prey's true image position at the tick, a
            :class:`~spikefuse.events.recording.TargetState` (for oracle controllers and
            tests; a real controller must not use it).
        context: free-form extras the simulator passes (e.g. the intrinsics).
    """

    t_us: int
    predator: PredatorState
    events: Any = None
    frame: Any = None
    frame_t_us: int | None = None
    depth: Any = None
    gyro: Any = None
    truth: Any = None
    context: dict = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """Chooses the predator's command at every control tick.

    A controller is any callable ``(t_s, observation) -> VelocityCommand``; it may keep its own
    state (e.g. a tracker). The simulator calls it once per tick, in time order, and holds the
    command until the next tick.
    """

    def __call__(self, t_s: float, observation: Observation) -> VelocityCommand: ...


PROGRAMS = ("hover", "constant-yaw", "yaw-sweep", "sinusoidal-yaw", "forward", "orbit",
            "sinusoidal-pitch", "strafe")
"""Names of the programmed motions (see :class:`MotionProgram`)."""


@dataclass(frozen=True)
class MotionProgram:
    """A programmed (open-loop) predator motion.

    Kinds (``t`` in s, ``P = period_s``):

    - ``hover``: all zero.
    - ``constant-yaw``: ``yaw_rate = yaw_rate_rad_s`` throughout.
    - ``yaw-sweep``: the yaw rate is ``±yaw_rate_rad_s``, its sign flipping every ``P/2``
      (a triangle wave of heading, amplitude ``yaw_rate·P/4`` about the start, starting to the
      left).
    - ``sinusoidal-yaw``: ``yaw_rate = yaw_rate_rad_s·cos(2πt/P)`` (heading
      ``yaw_rate·P/(2π)·sin(2πt/P)``).
    - ``forward``: ``forward = speed_m_s``.
    - ``orbit``: ``lateral = speed_m_s`` and ``yaw_rate = speed_m_s/radius_m`` (turning left):
      a circle of ``radius_m`` around the point that far ahead, which stays in the centre of the
      view.
    - ``sinusoidal-pitch``: ``pitch_rate = pitch_rate_rad_s·cos(2πt/P)``.
    - ``strafe``: ``lateral = speed_m_s·sign(cos(2πt/P))`` (side to side).

    ``forward_m_s`` is added to every kind's forward speed (e.g. a yaw sweep while advancing).

    Attributes:
        kind: one of :data:`PROGRAMS`.
        speed_m_s: translation speed of ``forward``, ``orbit``, ``strafe`` (m/s).
        yaw_rate_rad_s: (peak) yaw rate (rad/s).
        pitch_rate_rad_s: peak pitch rate of ``sinusoidal-pitch`` (rad/s).
        period_s: period of the sweeps (s).
        radius_m: orbit radius (m).
        forward_m_s: extra forward speed (m/s).
    """

    kind: str = "hover"
    speed_m_s: float = 2.0
    yaw_rate_rad_s: float = 0.5
    pitch_rate_rad_s: float = 0.3
    period_s: float = 2.0
    radius_m: float = 8.0
    forward_m_s: float = 0.0

    def __post_init__(self):
        if self.kind not in PROGRAMS:
            raise ValueError(f"MotionProgram.kind must be one of {PROGRAMS}; got {self.kind!r}")
        for name in ("speed_m_s", "yaw_rate_rad_s", "pitch_rate_rad_s", "forward_m_s"):
            _finite(f"MotionProgram.{name}", getattr(self, name))
        for name in ("period_s", "radius_m"):
            v = _finite(f"MotionProgram.{name}", getattr(self, name))
            if v <= 0:
                raise ValueError(f"MotionProgram.{name} must be > 0; got {v!r}")

    def command(self, t_s: float) -> VelocityCommand:
        """The command at time ``t_s`` (s)."""
        w = 2.0 * math.pi / self.period_s
        k = self.kind
        fwd = self.forward_m_s
        if k == "hover":
            return VelocityCommand(forward=fwd)
        if k == "constant-yaw":
            return VelocityCommand(forward=fwd, yaw_rate=self.yaw_rate_rad_s)
        if k == "yaw-sweep":
            # start at the centre of the sweep: a quarter period left, half right, ...
            quarter = ((t_s + self.period_s / 4) % self.period_s) / self.period_s
            sign = 1.0 if quarter < 0.5 else -1.0
            return VelocityCommand(forward=fwd, yaw_rate=sign * self.yaw_rate_rad_s)
        if k == "sinusoidal-yaw":
            return VelocityCommand(forward=fwd, yaw_rate=self.yaw_rate_rad_s * math.cos(w * t_s))
        if k == "forward":
            return VelocityCommand(forward=fwd + self.speed_m_s)
        if k == "orbit":
            return VelocityCommand(forward=fwd, lateral=self.speed_m_s,
                                   yaw_rate=self.speed_m_s / self.radius_m)
        if k == "sinusoidal-pitch":
            return VelocityCommand(forward=fwd,
                                   pitch_rate=self.pitch_rate_rad_s * math.cos(w * t_s))
        # strafe
        sign = 1.0 if math.cos(w * t_s) >= 0 else -1.0
        return VelocityCommand(forward=fwd, lateral=sign * self.speed_m_s)

    def __call__(self, t_s: float, observation: Observation | None = None) -> VelocityCommand:
        """The :class:`Controller` interface: ignores the observation."""
        return self.command(t_s)


__all__ = [
    "HOVER",
    "PROGRAMS",
    "Controller",
    "MotionProgram",
    "Observation",
    "PredatorLimits",
    "PredatorState",
    "VelocityCommand",
    "clip_command",
    "heading_axes",
    "step_predator",
]
