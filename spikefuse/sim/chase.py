"""The closed-loop chase: the predator flies on the output of SNN, CNN or fusion.

:class:`ChaseController` is a :class:`~spikefuse.sim.predator.Controller` for
:func:`~spikefuse.sim.simulate.simulate` with one control tick per SNN epoch. At every tick it

1. feeds the events since the previous tick to a :class:`~spikefuse.snn.StreamingFilter` and
   ends the epoch with the self-velocity the gyro gives (the predator's true angular velocity
   with the paper's ``V·(1 ± noise/100)`` noise, as ``v_h = f_x·|ω_y|``, ``v_v = f_y·|ω_x|``;
   the translation is not known to an IMU) and the latest depth map;
2. steps a :class:`~spikefuse.fusion.FusionTimeline` (the CNN engine runs the detector on the
   latest frame with the given latency, one inference at a time; with ``follow_rotation`` the
   gyro's reading, the rate held over the epoch just ended, moves the fusion's positions);
3. steers on the latest output *available* at the tick of the stream its ``mode`` names
   (:data:`CHASE_MODES`: the target tracker with or without events, Algorithm 2, CNN-only,
   SNN-only): turn (yaw, pitch) to centre the target, approach with a
   speed that falls as the target's apparent size (the last CNN box area) grows; keep going
   towards the last estimate for ``hold_s``; then rotate in place to search (the paper's
   Case 1).

The controller never reads ``Observation.truth`` except through an ``oracle`` detector, which
uses it as a stand-in CNN (documented, for fast sweeps); :func:`run_chase` scores a run against
the recording's ground truth afterwards.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from spikefuse.events.recording import Recording
from spikefuse.fusion.kalman import TrackerConfig
from spikefuse.fusion.readout import ReadoutConfig
from spikefuse.fusion.timeline import CnnSchedule, Detection, FusionTimeline
from spikefuse.fusion.tracker import FusionConfig
from spikefuse.metrics import StreamReport, fused_latency_us, report_stream
from spikefuse.sim.predator import Observation, VelocityCommand
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.defaults import snn_found
from spikefuse.snn.streaming import StreamingFilter

CHASE_MODES = ("fused", "cnn-track", "falanga", "alg2", "cnn", "snn")
"""The steering modes: ``fused`` (the target tracker with the local event readout),
``cnn-track`` (the tracker on CNN results alone: the strong baseline), ``falanga`` (the tracker
with Falanga et al.'s event readout in the same gate), ``alg2`` (Algorithm 2), ``cnn`` (the
paper's CNN-only: the last detection held), ``snn`` (the global SNN output alone)."""

TRACKER_MODES = ("fused", "cnn-track", "falanga")
"""The modes that steer on the target tracker (:mod:`spikefuse.fusion.kalman`)."""

MANEUVER_WINDOW_S = 0.3
"""The time after each prey manoeuvre that ``maneuver_median_error_px`` covers, s."""

CLOSE_DISTANCE_M = 3.0
"""The close phase (the paper's case 3): the predator within this distance of the prey, m."""


def steering_stream(mode: str) -> str:
    """The timeline stream a mode steers on: ``"cnn"``, ``"snn"`` or ``"fused"`` (the
    tracker's or Algorithm 2's fused stream)."""
    return mode if mode in ("cnn", "snn") else "fused"


@dataclass(frozen=True)
class ChaseConfig:
    """Settings of the chase controller.

    Args:
        mode: which stream steers (:data:`CHASE_MODES`).
        yaw_gain_rad_s: yaw rate per unit horizontal offset (offset −1…1 from the image centre
            to its edge), rad/s.
        pitch_gain_rad_s: pitch rate per unit vertical offset, rad/s.
        search_yaw_rate_rad_s: yaw rate while searching (turning left), rad/s.
        approach_speed_m_s: forward speed towards a small (far) target, m/s.
        target_area_fraction: the box area (share of the image) at which the predator stops
            approaching; the speed falls linearly to 0 there.
        unknown_size_speed_fraction: share of ``approach_speed_m_s`` when no box size is known
            (SNN-only steering).
        hold_s: keep steering towards the last estimate this long after it was given, s.
        velocity_noise_percent: noise of the gyro-derived self-velocity (the paper's model).
        cnn_latency_ms: CNN latency per inference (ms, simulated time).
        snn_latency_ms: SNN processing latency per epoch (ms); ``None``: measured on this
            host before the run (:func:`measure_filter_latency_ms`).
        schedule: the CNN schedule (``None``: ``max_rate`` for CNN-only and the tracker modes,
            the adaptive schedule with the on-demand trigger for ``alg2`` and ``snn``).
        fusion: Algorithm 2's settings; default 40 px radii (below the 50 px accuracy radius:
            the simulated SNN is less accurate than that, see
            :class:`~spikefuse.fusion.FusionConfig`) and the SNN-trust check on (the SNN
            steers only while at least 2 of the last 4 CNN detections agreed with it: the
            dense-forest SNN is rarely right, and without the check its outputs lost the prey;
            docs/results.md).
        tracker: the target tracker's settings (the tracker modes).
        readout: the local event readout's settings (``fused``; ``falanga`` uses them with
            ``kind="falanga"``).
        readout_applies: the readouts update the tracker; ``False``: they are only recorded
            (the timeline's ``readout_log``), to estimate their noise from data
            (``eval/tracker_noise.py``).
        snn_found_rule: the global SNN output claims the target only by
            :func:`~spikefuse.snn.defaults.snn_found` (enough layer-3 spikes, concentrated in
            one window on both axes), which rejects noise and cancelled background; ``False``:
            the filter's own ``found`` (any layer-3 spike).
        snn_reacquire: the tracker modes steer on the global SNN output while the tracker has
            no track and Algorithm 2 would show the SNN (the timeline's ``snn_reacquire``).
        follow_rotation: the fusion moves the CNN's positions (and its held anchor) with the
            predator's rotation since the frame was captured, from the gyro
            (:class:`~spikefuse.fusion.FusionTimeline`'s ``intrinsics``); the CNN-only stream
            stays as the detector gave it. On by default: in the chase protocol the fused
            chases kept the prey in view longer with it in both forests (docs/results.md).
        seed: seed of the velocity noise.
    """

    mode: Literal["fused", "cnn", "snn"] = "fused"
    yaw_gain_rad_s: float = 2.0
    pitch_gain_rad_s: float = 1.0
    search_yaw_rate_rad_s: float = 0.8
    approach_speed_m_s: float = 3.0
    target_area_fraction: float = 0.03
    unknown_size_speed_fraction: float = 0.5
    hold_s: float = 0.3
    velocity_noise_percent: float = 0.0
    cnn_latency_ms: float = 63.0
    snn_latency_ms: float | None = None
    schedule: CnnSchedule | None = None
    fusion: FusionConfig = field(
        default_factory=lambda: FusionConfig(snn_radius_px=40.0, anchor_radius_px=40.0,
                                             trust_window=4, trust_min_agreements=2))
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    readout: ReadoutConfig = field(default_factory=ReadoutConfig)
    readout_applies: bool = True
    snn_found_rule: bool = True
    snn_reacquire: bool = False
    follow_rotation: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in CHASE_MODES:
            raise ValueError(f"mode must be one of {CHASE_MODES}; got {self.mode!r}")
        for name in ("yaw_gain_rad_s", "pitch_gain_rad_s", "search_yaw_rate_rad_s",
                     "approach_speed_m_s", "hold_s", "velocity_noise_percent",
                     "cnn_latency_ms", "snn_latency_ms"):
            v = getattr(self, name)
            if v is None and name == "snn_latency_ms":
                continue
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number ≥ 0; got {v!r}")
        if not 0 < self.target_area_fraction <= 1:
            raise ValueError(f"target_area_fraction must be in (0, 1]; got "
                             f"{self.target_area_fraction!r}")
        if not 0 <= self.unknown_size_speed_fraction <= 1:
            raise ValueError("unknown_size_speed_fraction must be in [0, 1]")
        if self.mode in ("cnn", *TRACKER_MODES) and self.cnn_latency_ms <= 0:
            raise ValueError(f"a {self.mode} chase needs cnn_latency_ms > 0")

    def resolved_tracker(self) -> TrackerConfig | None:
        """The tracker in use (the tracker modes), else ``None``. ``falanga`` is the event
        baseline, so it offers its readouts even where ``tracker`` offers none
        (``events_when="never"`` becomes ``"cnn_missing"``: after a CNN miss)."""
        if self.mode not in TRACKER_MODES:
            return None
        if self.mode == "falanga" and self.tracker.events_when == "never":
            return dataclasses.replace(self.tracker, events_when="cnn_missing")
        return self.tracker

    def resolved_readout(self) -> ReadoutConfig | None:
        """The event readout in use: ``fused``'s, ``falanga``'s, or ``None``."""
        if self.mode == "fused":
            return self.readout
        if self.mode == "falanga":
            return dataclasses.replace(self.readout, kind="falanga")
        return None

    def resolved_schedule(self) -> CnnSchedule:
        """The schedule in use (see ``schedule``)."""
        if self.schedule is not None:
            return self.schedule
        if self.mode == "cnn" or self.mode in TRACKER_MODES:
            return CnnSchedule(mode="max_rate", trigger_on_suspicion=False)
        return CnnSchedule(mode="adaptive", trigger_on_suspicion=True)


def fused_steers_as_cnn_track(config: ChaseConfig) -> bool:
    """Whether a ``fused`` chase with these settings is the ``cnn-track`` chase: the tracker
    is never offered the event readout (``tracker.events_when == "never"``, the default) and
    the readout would update it (``readout_applies``), so the two fly the same computation,
    chase for chase (the readout is not even computed).

    Args:
        config: the chase settings (their ``mode`` is ignored).

    Returns:
        ``True`` when the ``fused`` and ``cnn-track`` chases of these settings are the same.
    """
    return config.tracker.events_when == "never" and config.readout_applies


def measure_filter_latency_ms(cfg: FilterConfig, events_per_s: float = 1.28e6,
                              epochs: int = 30, seed: int = 0) -> float:
    """Median host time (ms) of one filter epoch on uniform random events at the paper's
    layer-1 rate (1.28 M events/s by default), after a warm-up.

    Args:
        cfg: the filter.
        events_per_s: event rate of the synthetic epochs.
        epochs: epochs timed.
        seed: the events' seed.
    """
    import time

    from spikefuse.events.types import make_events

    rng = np.random.default_rng(seed)
    n = max(1, int(events_per_s * cfg.epoch_us * 1e-6))
    w, h = cfg.sensor_size
    filt = StreamingFilter(cfg)
    filt.warm_up()
    times = []
    for _ in range(epochs):
        ev = make_events(np.zeros(n, np.int64), rng.integers(0, w, n), rng.integers(0, h, n),
                         rng.integers(0, 2, n))
        t0 = time.perf_counter()
        filt.push(ev)
        filt.end_epoch(1000.0, 500.0)
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


class _FrameHistory:
    """The last few frames a tick saw (a :class:`~spikefuse.fusion.FrameSource`)."""

    def __init__(self, size: int = 4) -> None:
        self.items: deque[tuple[int, Any]] = deque(maxlen=size)

    def add(self, t_us: int, payload: Any) -> None:
        if not self.items or self.items[-1][0] != t_us:
            self.items.append((int(t_us), payload))

    def latest(self, t_us: int) -> tuple[int, Any] | None:
        for t, payload in reversed(self.items):
            if t <= t_us:
                return t, payload
        return None


def oracle_detector(miss_rate: float = 0.0, jitter_px: float = 0.0,
                    seed: int = 0) -> Callable[[Any], Detection]:
    """A stand-in CNN that reads the ground truth stored with each frame.

    For fast sweeps and tests, not for reported CNN accuracy. The chase stores the tick's
    truth with a frame (the tick at which the frame first appears, at most one epoch after its
    capture).

    Args:
        miss_rate: probability of missing a visible target.
        jitter_px: standard deviation of the box-centre noise, px.
        seed: the noise seed.

    Returns:
        ``detect(payload) -> Detection`` for the chase's frame payloads.
    """
    if not 0 <= miss_rate <= 1 or jitter_px < 0:
        raise ValueError("miss_rate must be in [0, 1] and jitter_px ≥ 0")
    rng = np.random.default_rng(seed)

    def detect(payload: Any) -> Detection:
        truth = payload[1]
        if truth is None or not truth.visible or rng.random() < miss_rate:
            return Detection(False)
        x, y, w, h = (float(v) for v in truth.box)
        dx, dy = rng.normal(0.0, jitter_px, 2) if jitter_px > 0 else (0.0, 0.0)
        return Detection(True, (x + dx, y + dy, x + w + dx, y + h + dy), 1.0)

    return detect


class ChaseController:
    """A closed-loop controller on the filter, the CNN engine and the fusion (module notes).

    Args:
        config: the chase settings.
        filter_config: the filter's settings (sensor size and epoch must match the sim's).
        intrinsics: the camera's ``CameraIntrinsics`` (for the self-velocity).
        detect: the CNN as ``detect(rgb uint8 (H, W, 3)) -> Detection`` (e.g. a
            :class:`~spikefuse.detect.infer.FrameDetector`), or ``oracle_detector(...)``
            (then set ``oracle=True``).
        oracle: ``detect`` takes ``(rgb, truth)`` payloads instead of frames.
        record_layer3: keep each epoch's layer-3 survivors in :attr:`layer3` (for the chase's
            video; the outputs are the same either way).
    """

    def __init__(self, config: ChaseConfig, filter_config: FilterConfig, intrinsics: Any,
                 detect: Callable[[Any], Detection], oracle: bool = False,
                 record_layer3: bool = False) -> None:
        self.config = config
        self.filter = StreamingFilter(filter_config, return_maps=bool(record_layer3))
        self.layer3: list[tuple[int, np.ndarray]] | None = [] if record_layer3 else None
        """``(epoch end µs, (N, 2) int (x, y) px)`` per epoch with ``record_layer3``."""
        self.fx = float(intrinsics.fx)
        self.fy = float(intrinsics.fy)
        self.width, self.height = filter_config.sensor_size
        self.frames = _FrameHistory()
        self.oracle = bool(oracle)
        snn_ms = config.snn_latency_ms
        if snn_ms is None:
            snn_ms = measure_filter_latency_ms(filter_config)
        self.snn_latency_ms = float(snn_ms)
        frame_detect = detect if self.oracle else (lambda payload: detect(payload[0]))
        self.timeline = FusionTimeline(
            self.frames, frame_detect, int(round(config.cnn_latency_ms * 1000)),
            config.fusion, config.resolved_schedule(),
            snn_latency_us=int(round(self.snn_latency_ms * 1000)),
            intrinsics=intrinsics if config.follow_rotation or config.mode in TRACKER_MODES
            else None,
            tracker=config.resolved_tracker(),
            readout=config.resolved_readout(), apply_readout=config.readout_applies,
            snn_reacquire=config.snn_reacquire)
        self.rng = np.random.default_rng(config.seed)
        self.last_tick_us: int | None = None
        self.commands: list[tuple[int, VelocityCommand, bool]] = []  # (t, command, searching)
        # (t, position, yaw, pitch) per tick
        self.predator_path: list[tuple[int, np.ndarray, float, float]] = []

    @staticmethod
    def _gyro(obs: Observation) -> np.ndarray:
        """The gyro's reading (rad/s, camera frame): the true angular velocity without one."""
        return obs.predator.angular_velocity_camera() if obs.gyro is None else \
            np.asarray(obs.gyro, dtype=np.float64)

    def _self_velocity(self, w: np.ndarray) -> tuple[float, float]:
        """The filter's self-velocity (px/s) from the gyro reading ``w`` (rad/s)."""
        v = np.array([self.fx * abs(float(w[1])), self.fy * abs(float(w[0]))])
        n = self.config.velocity_noise_percent
        if n > 0:
            v = v * (1.0 + self.rng.uniform(-n / 100, n / 100, 2))
        return float(max(v[0], 0.0)), float(max(v[1], 0.0))

    def _estimate(self, t_us: int) -> tuple[tuple[float, float], int] | None:
        """The latest claimed position available at ``t_us`` and its time, or ``None``."""
        stream = self.timeline.streams[steering_stream(self.config.mode)]
        hold_us = self.config.hold_s * 1e6
        i = stream.latest_at(t_us)
        while i >= 0 and t_us - stream.t_us[i] <= hold_us:
            if stream.found[i]:
                return stream.position[i], stream.t_us[i]
            i -= 1
        return None

    def _size_fraction(self, t_us: int) -> float | None:
        """The image share of the latest CNN box available at ``t_us`` (``None``: none yet)."""
        for r in reversed(self.timeline.cnn_runs):
            if r.available_t_us <= t_us and r.found and r.box is not None:
                return r.box_area_px2 / float(self.width * self.height)
        return None

    def __call__(self, t_s: float, obs: Observation) -> VelocityCommand:
        t_us = int(obs.t_us)
        if obs.frame is not None and obs.frame_t_us is not None:
            if not self.frames.items or self.frames.items[-1][0] != obs.frame_t_us:
                self.frames.add(obs.frame_t_us, (np.array(obs.frame, copy=True), obs.truth))
        if obs.events is not None and len(obs.events):
            self.filter.push(obs.events)
        if self.last_tick_us is not None:
            gyro = self._gyro(obs)
            v_h, v_v = self._self_velocity(gyro)
            depth = None if obs.depth is None else np.asarray(obs.depth, dtype=np.float64)
            out = self.filter.end_epoch(v_h, v_v, depth)
            if self.layer3 is not None:
                ys, xs = np.nonzero(out.s3)
                self.layer3.append((t_us, np.stack([xs, ys], 1)))
            found = snn_found(out) if self.config.snn_found_rule else bool(out.found)
            # the state at a tick carries the rates held since the previous tick (the sim
            # applies this tick's command afterwards): the reading now is the epoch's rate
            self.timeline.step(t_us, bool(found),
                               (float(out.position[0]), float(out.position[1])),
                               omega_cam_rad_s=gyro, events=obs.events)
        self.last_tick_us = t_us
        self.predator_path.append((t_us, np.array(obs.predator.position, dtype=float),
                                   float(obs.predator.yaw_rad), float(obs.predator.pitch_rad)))
        est = self._estimate(t_us)
        cfg = self.config
        if est is None:
            cmd = VelocityCommand(yaw_rate=cfg.search_yaw_rate_rad_s)
            self.commands.append((t_us, cmd, True))
            return cmd
        (x, y), _ = est
        off_x = (x - self.width / 2) / (self.width / 2)
        off_y = (y - self.height / 2) / (self.height / 2)
        size = self._size_fraction(t_us)
        if size is None or cfg.mode == "snn":
            speed = cfg.approach_speed_m_s * cfg.unknown_size_speed_fraction
        else:
            speed = cfg.approach_speed_m_s * float(np.clip(1 - size / cfg.target_area_fraction,
                                                           0.0, 1.0))
        cmd = VelocityCommand(forward=speed, yaw_rate=-cfg.yaw_gain_rad_s * off_x,
                              pitch_rate=-cfg.pitch_gain_rad_s * off_y)
        self.commands.append((t_us, cmd, False))
        return cmd


@dataclass(frozen=True)
class ChaseResult:
    """One chase, scored against the recording's ground truth.

    Attributes:
        mode: the steering stream.
        reports: per stream (``"snn"``, ``"cnn"``, ``"fused"``), a
            :class:`~spikefuse.metrics.StreamReport`.
        in_view_fraction: share of the ground truth's samples (epoch edges and frames) with
            the prey in view: inside the field of view and not hidden behind the scene.
        in_fov: per control tick (the rows of ``predator_xy``), the prey inside the field of
            view, hidden or not (its amodal box overlaps the image), bool ``(N,)``; its share
            is :attr:`in_fov_fraction`.
        escapes: times the prey stayed out of view for ≥ ``escape_s`` after having been seen.
        escaped_at_end: the run ended in such an escape.
        distance_t_s: times of the distance samples (s).
        distance_m: predator–prey distance per sample (m).
        predator_xy: predator positions (m, world, top view) per tick, ``(N, 2)``.
        prey_xy: prey positions at the same ticks, ``(N, 2)``.
        cnn_runs: CNN inferences run.
        steer_error_px: per ground-truth sample, the distance of the controller's estimate
            (the latest claimed position of the steering stream available then, within
            ``hold_s``) from the prey's centre, px: NaN while the prey is not in view, ``inf``
            without an estimate, ``(N,)``.
        maneuver_times_s: the prey's manoeuvre instants in the chase, s.
        maneuver_window: per ground-truth sample, within 0.3 s after a prey manoeuvre
            (:meth:`~spikefuse.sim.trajectories.PreyTrajectory.maneuver_times_s`), ``(N,)``.
        fused_latency_ms: the paper's fused latency: the total latency of every SNN epoch and
            CNN run over the number of their outputs, ms.
        seconds: simulated duration.
    """

    mode: str
    reports: dict[str, StreamReport]
    in_view_fraction: float
    in_fov: np.ndarray
    escapes: int
    escaped_at_end: bool
    distance_t_s: np.ndarray
    distance_m: np.ndarray
    predator_xy: np.ndarray
    prey_xy: np.ndarray
    cnn_runs: int
    fused_latency_ms: float
    seconds: float
    steer_error_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    maneuver_window: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    maneuver_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def in_fov_fraction(self) -> float:
        """Share of the control ticks with the prey inside the field of view (``in_fov``),
        NaN without ticks: ``in_fov_fraction − in_view_fraction`` is, to the sampling, the
        share it was hidden by the scene while in the field of view."""
        return float(self.in_fov.mean()) if self.in_fov.size else float("nan")


def count_escapes(visible: np.ndarray, t_us: np.ndarray, escape_s: float) -> tuple[int, bool]:
    """Out-of-view spells of at least ``escape_s`` after the prey was first seen.

    Args:
        visible: per sample, bool ``(N,)``.
        t_us: sample times, µs ``(N,)``.
        escape_s: minimum spell, s.

    Returns:
        ``(count, the last sample is inside such a spell)``.
    """
    vis = np.asarray(visible, dtype=bool)
    t = np.asarray(t_us, dtype=np.int64)
    seen = np.flatnonzero(vis)
    if seen.size == 0:
        return 0, False
    count, start, at_end = 0, None, False
    for i in range(int(seen[0]), vis.size):
        if not vis[i] and start is None:
            start = t[i]
        elif vis[i] and start is not None:
            count += int((t[i] - start) >= escape_s * 1e6)
            start = None
    if start is not None and (t[-1] - start) >= escape_s * 1e6:
        count += 1
        at_end = True
    return count, at_end


def score_chase(controller: ChaseController, recording: Recording, sim_config: Any,
                radius_px: float = 50.0, escape_s: float = 1.0) -> ChaseResult:
    """Scores a finished chase (see :class:`ChaseResult`).

    Args:
        controller: the controller after the run.
        recording: the run's recording (its per-epoch ground truth).
        sim_config: the run's :class:`~spikefuse.sim.simulate.SimConfig` (for the prey path).
        radius_px: accuracy radius, px.
        escape_s: minimum out-of-view spell counted as an escape, s.
    """
    from spikefuse.sim.drone import DroneShape, ground_truth_box
    from spikefuse.sim.geometry import Pose, default_intrinsics
    from spikefuse.sim.trajectories import PreyTrajectory

    truth = recording.ground_truth
    if truth is None:
        raise ValueError("the recording has no ground truth to score the chase against")
    duration = int(round(sim_config.seconds * 1e6))
    tl = controller.timeline
    reports = {}
    for name, stream in tl.streams.items():
        a = stream.arrays()
        reports[name] = report_stream(name, a["t_us"], a["position"], a["found"],
                                      a["latency_us"], truth, radius_px, duration)
    visible = np.asarray(truth.visible, dtype=bool)
    escapes, at_end = count_escapes(visible, truth.t_us, escape_s)
    dist = np.asarray(truth.distance_m, dtype=np.float64) if truth.distance_m is not None \
        else np.full(len(truth), np.nan)
    path_t = np.array([p[0] for p in controller.predator_path], dtype=np.int64)
    pred_xy = np.array([p[1][:2] for p in controller.predator_path]).reshape(-1, 2)
    shape = DroneShape(span_m=sim_config.prey_span_m)
    traj_cfg = dataclasses.replace(sim_config.trajectory,
                                   view_half_angle_deg=sim_config.hfov_deg / 2,
                                   prey_radius_m=shape.bounding_radius_m)
    traj = PreyTrajectory.build(traj_cfg, sim_config.seed, sim_config.predator_position,
                                math.radians(sim_config.predator_yaw_deg))
    prey_xy = np.asarray(traj.position(path_t * 1e-6)).reshape(-1, 3)[:, :2]
    intr = default_intrinsics(sim_config.width, sim_config.height, sim_config.hfov_deg)
    in_fov = np.array([ground_truth_box(traj.state(t * 1e-6), Pose.from_euler(pos, yaw, pitch),
                                        intr, shape)[2]
                       for t, pos, yaw, pitch in controller.predator_path], dtype=bool)
    t_truth = np.asarray(truth.t_us, dtype=np.int64)
    steer = np.full(t_truth.size, np.nan)
    centres = np.asarray(truth.center, dtype=np.float64).reshape(-1, 2)
    for i in np.flatnonzero(visible):
        est = controller._estimate(int(t_truth[i]))
        steer[i] = np.inf if est is None else float(np.hypot(est[0][0] - centres[i, 0],
                                                              est[0][1] - centres[i, 1]))
    manoeuvres = traj.maneuver_times_s(sim_config.seconds)
    window = np.zeros(t_truth.size, dtype=bool)
    for m in manoeuvres:
        window |= (t_truth * 1e-6 >= m) & (t_truth * 1e-6 <= m + MANEUVER_WINDOW_S)
    n_epochs = len(tl.streams["snn"])
    total = n_epochs * tl.snn_latency_us + len(tl.cnn_runs) * tl.cnn_latency_us
    mode = controller.config.mode
    n_out = n_epochs + len(tl.cnn_runs)
    return ChaseResult(
        mode=mode, reports=reports, in_view_fraction=float(visible.mean()) if visible.size
        else float("nan"), in_fov=in_fov, escapes=escapes, escaped_at_end=at_end,
        distance_t_s=np.asarray(truth.t_us) * 1e-6, distance_m=dist, predator_xy=pred_xy,
        prey_xy=prey_xy, cnn_runs=len(tl.cnn_runs),
        fused_latency_ms=fused_latency_us(total, n_out) / 1000.0, seconds=sim_config.seconds,
        steer_error_px=steer, maneuver_window=window, maneuver_times_s=manoeuvres)


def run_chase(sim_config: Any, chase: ChaseConfig, detect: Callable[[Any], Detection],
              oracle: bool = False, filter_config: FilterConfig | None = None,
              out_path: Any = None, progress: bool = False,
              on_frame: Callable[[int, np.ndarray], None] | None = None,
              radius_px: float = 50.0, *, world: Any = None,
              render_threads: int | None = None, record_layer3: bool = False
              ) -> tuple[ChaseResult, ChaseController, Recording]:
    """Simulates one closed-loop chase and scores it.

    The sim's control rate is set to one tick per epoch (``1e6 / epoch_us`` Hz).

    Args:
        sim_config: the :class:`~spikefuse.sim.simulate.SimConfig` (events on).
        chase: the controller settings.
        detect: the CNN (see :class:`ChaseController`).
        oracle: ``detect`` is an :func:`oracle_detector`.
        filter_config: the filter (default: ``FilterConfig`` for the sim's sensor and epoch).
        out_path: an HDF5 path for the recording, or ``None`` (in memory).
        progress: show the sim's progress bar.
        on_frame: passed to :func:`~spikefuse.sim.simulate.simulate`.
        radius_px: accuracy radius, px.
        world: the sim's :class:`~spikefuse.sim.world.World`, built beforehand (``None``: the
            sim builds it; see :func:`~spikefuse.sim.simulate.simulate`).
        render_threads: threads of each render (``None``: the CPUs this process may run on;
            the chase does not depend on it).
        record_layer3: the controller keeps each epoch's layer-3 survivors (for a video).

    Returns:
        ``(result, controller, recording)``; close the recording when file-backed.
    """
    from spikefuse.sim.geometry import default_intrinsics
    from spikefuse.sim.simulate import simulate

    if not sim_config.events:
        raise ValueError("a chase needs event emulation (SimConfig.events=True)")
    cfg = dataclasses.replace(sim_config, control_hz=1e6 / sim_config.epoch_us)
    fcfg = filter_config or FilterConfig(width=cfg.width, height=cfg.height,
                                         epoch_us=cfg.epoch_us)
    if fcfg.sensor_size != (cfg.width, cfg.height) or fcfg.epoch_us != cfg.epoch_us:
        raise ValueError(f"the filter's sensor {fcfg.sensor_size} / epoch {fcfg.epoch_us} µs "
                         f"must match the sim's {(cfg.width, cfg.height)} / {cfg.epoch_us} µs")
    intr = default_intrinsics(cfg.width, cfg.height, cfg.hfov_deg)
    controller = ChaseController(chase, fcfg, intr, detect, oracle=oracle,
                                 record_layer3=record_layer3)
    recording = simulate(cfg, out_path, controller=controller, progress=progress,
                         on_frame=on_frame, world=world, render_threads=render_threads)
    return score_chase(controller, recording, cfg, radius_px), controller, recording


__all__ = ["CHASE_MODES", "ChaseConfig", "ChaseController", "ChaseResult", "count_escapes",
           "fused_steers_as_cnn_track", "measure_filter_latency_ms", "oracle_detector",
           "run_chase", "score_chase"]
