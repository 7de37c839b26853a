"""A latency-true timeline: SNN epochs, one CNN engine with a latency, and the fusion.

Time is simulated, in µs, on one clock (docs/design.md, "Time and latency"):

- SNN epoch ``k`` ends at ``e_k``; its output is available at ``a_k = e_k + snn_latency_us``.
  The fusion steps once per epoch, at ``a_k``, and its output is available at
  ``a_k + fusion_latency_us``.
- The CNN engine runs one inference at a time. An inference started at ``s`` runs on the latest
  frame captured at or before ``s``; its result is available at ``s + cnn_latency_us`` and is
  handed to the fusion at the first step at or after that moment — never earlier.
- When inferences start is the :class:`CnnSchedule`: ``max_rate`` (again as soon as the engine
  is free), ``fixed`` (every ``period_us``), ``adaptive`` (every ``far_period_us`` while the last
  detection's box is smaller than ``area_threshold_px2`` or there is none — far prey, the CNN as
  fast as the schedule allows — else every ``period_us``), ``on_demand`` (only when the fusion's
  suspicion crosses its threshold, plus every ``on_demand_fallback_us`` if set). With
  ``trigger_on_suspicion`` the trigger also starts an inference in the periodic modes. A start
  that falls while the engine is busy waits for it. The authors' constants: every 50 epochs,
  every 8 when the box area is under 9000 px².
- On a moving camera (``intrinsics`` given, the gyro fed at every step) the fusion's positions
  follow the camera's rotation: a CNN result enters the fusion moved from its frame's capture
  to the epoch's end, and the held anchor is moved from one epoch end to the next
  (:mod:`spikefuse.fusion.ego`). The CNN stream keeps the detector's positions.

- With a target tracker (``tracker`` given, a moving camera's ``intrinsics`` too) the fused
  stream is the tracker's (:mod:`spikefuse.fusion.kalman`) instead of Algorithm 2's: every CNN
  result is applied as of its frame's capture, and with a ``readout`` the epoch's events give
  a local measurement in the tracker's gate (:mod:`spikefuse.fusion.readout`). Without a
  readout it is "CNN + tracker", the strong baseline.

The engine is advanced lazily at each fusion step, so a closed-loop caller (the chase) can feed
epochs as they happen; :func:`run_timeline` is the offline wrapper over precomputed SNN outputs.
Three streams come out, each output with its availability time and its latency (availability
minus the time of the newest sensor data it used): SNN-only, CNN-only, fused.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, NamedTuple, Protocol

import numpy as np

from spikefuse.events.types import DEFAULT_EPOCH_US, empty_events
from spikefuse.fusion.ego import RotationHistory, as_angular_velocity, rotate_pixel
from spikefuse.fusion.kalman import (
    EgoMotion,
    Measurement,
    TargetTracker,
    TrackerConfig,
    tracker_prediction,
)
from spikefuse.fusion.motion import as_camera
from spikefuse.fusion.readout import (
    EventBuffer,
    ReadoutConfig,
    readout_function,
    window_half_size_px,
)
from spikefuse.fusion.tracker import (
    SOURCE_NONE,
    SOURCE_SNN,
    SOURCE_TRACK,
    SOURCE_TRACK_EVENT,
    CnnResult,
    FusedOutput,
    FusionConfig,
    FusionTracker,
    is_real_number,
)
from spikefuse.metrics import as_positions

SCHEDULE_MODES = ("max_rate", "fixed", "adaptive", "on_demand")


@dataclass(frozen=True)
class CnnSchedule:
    """When the CNN engine starts an inference (see the module notes).

    Args:
        mode: ``"max_rate"``, ``"fixed"``, ``"adaptive"`` or ``"on_demand"``.
        period_us: the ``fixed`` period, and ``adaptive``'s period for a close prey, µs
            (default 50 epochs).
        far_period_us: ``adaptive``'s period for a far or unseen prey, µs (default 8 epochs).
        area_threshold_px2: ``adaptive``: a box smaller than this (px²) means a far prey.
        trigger_on_suspicion: start an inference when the fusion asks (suspicion crossing its
            threshold), in every mode.
        on_demand_fallback_us: ``on_demand``: also start one every this long (µs); ``None``:
            only on demand.

    Raises:
        ValueError: for an unknown mode or a non-positive period.
    """

    mode: Literal["max_rate", "fixed", "adaptive", "on_demand"] = "adaptive"
    period_us: int = 50 * DEFAULT_EPOCH_US
    far_period_us: int = 8 * DEFAULT_EPOCH_US
    area_threshold_px2: float = 9000.0
    trigger_on_suspicion: bool = True
    on_demand_fallback_us: int | None = None

    def __post_init__(self) -> None:
        if self.mode not in SCHEDULE_MODES:
            raise ValueError(f"mode must be one of {SCHEDULE_MODES}; got {self.mode!r}")
        for name in ("period_us", "far_period_us", "on_demand_fallback_us"):
            v = getattr(self, name)
            if v is None and name == "on_demand_fallback_us":
                continue
            if not (is_real_number(v) and math.isfinite(v) and v >= 1):
                raise ValueError(f"{name} must be a finite number of µs ≥ 1; got {v!r}")
        if not (is_real_number(self.area_threshold_px2)
                and math.isfinite(self.area_threshold_px2) and self.area_threshold_px2 >= 0):
            raise ValueError(f"area_threshold_px2 must be ≥ 0; got {self.area_threshold_px2!r}")

    def period_after(self, last: CnnResult | None) -> int | None:
        """The wait (µs) from one start to the next given the last result; ``None``: no
        periodic start (``on_demand`` without fallback)."""
        if self.mode == "max_rate":
            return 0
        if self.mode == "fixed":
            return int(self.period_us)
        if self.mode == "adaptive":
            far = last is None or not last.found or last.box_area_px2 < self.area_threshold_px2
            return int(self.far_period_us if far else self.period_us)
        return None if self.on_demand_fallback_us is None else int(self.on_demand_fallback_us)


class Detection(NamedTuple):
    """A detector's answer for one frame.

    Attributes:
        found: a drone was detected (top score at or above the detector's threshold).
        box: the top drone box ``(x0, y0, x1, y1)`` px, or ``None``.
        score: its score.
    """

    found: bool
    box: tuple[float, float, float, float] | None = None
    score: float = 0.0


class FrameSource(Protocol):
    """Frames the CNN may run on: ``latest(t_us)`` gives ``(frame_t_us, key)`` of the latest
    frame captured at or before ``t_us``, or ``None`` before the first; ``key`` is what the
    detect function takes."""

    def latest(self, t_us: int) -> tuple[int, Any] | None: ...


@dataclass(frozen=True)
class FrameTimes:
    """A :class:`FrameSource` over known capture times; the key is the frame index.

    Args:
        t_us: capture times, non-decreasing, µs.
    """

    t_us: tuple[int, ...]

    def __post_init__(self) -> None:
        t = np.asarray(self.t_us, dtype=np.int64)
        if t.ndim != 1 or (t.size > 1 and np.any(np.diff(t) < 0)):
            raise ValueError("frame times must be a non-decreasing 1-D sequence of µs")
        object.__setattr__(self, "t_us", tuple(int(v) for v in t))

    def latest(self, t_us: int) -> tuple[int, int] | None:
        i = bisect_right(self.t_us, int(t_us)) - 1
        return None if i < 0 else (self.t_us[i], i)


def detection_to_result(det: Detection, frame_t_us: int, available_t_us: int) -> CnnResult:
    """A :class:`Detection` as the fusion's :class:`CnnResult` (the box centre).

    Raises:
        ValueError: when a found detection's box is not four finite numbers.
    """
    if det.found and det.box is not None:
        x0, y0, x1, y1 = (float(v) for v in det.box)
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
            raise ValueError(f"the detector found a drone with a non-finite box {det.box!r}")
        return CnnResult(int(frame_t_us), int(available_t_us), True,
                         ((x0 + x1) / 2, (y0 + y1) / 2), (x0, y0, x1, y1), float(det.score))
    return CnnResult(int(frame_t_us), int(available_t_us), False, (0.0, 0.0), None,
                     float(det.score))


@dataclass
class OutputStream:
    """One pipeline's outputs, in availability order.

    Attributes:
        name: ``"snn"``, ``"cnn"`` or ``"fused"``.
        t_us: availability time per output, µs.
        position: ``(x, y)`` px per output (NaN when not found for the fused stream).
        found: whether each output claims the target.
        latency_us: availability minus the time of the newest sensor data used, µs.
        source: fused only: :data:`~spikefuse.fusion.SOURCE_NONE`/``_SNN``/``_ANCHOR``.
        suspicion: fused only: the suspicion after each step.
        snn_trusted: fused only: the SNN was trusted in each step
            (:attr:`~spikefuse.fusion.FusionConfig.trust_window`; always without the check).
    """

    name: str
    t_us: list[int] = field(default_factory=list)
    position: list[tuple[float, float]] = field(default_factory=list)
    found: list[bool] = field(default_factory=list)
    latency_us: list[int] = field(default_factory=list)
    source: list[int] = field(default_factory=list)
    suspicion: list[int] = field(default_factory=list)
    snn_trusted: list[bool] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t_us)

    def arrays(self) -> dict[str, np.ndarray]:
        """The stream as numpy arrays (``t_us`` int64 ``(N,)``, ``position`` ``(N, 2)`` …)."""
        return {
            "t_us": np.asarray(self.t_us, dtype=np.int64),
            "position": np.asarray(self.position, dtype=np.float64).reshape(-1, 2),
            "found": np.asarray(self.found, dtype=bool),
            "latency_us": np.asarray(self.latency_us, dtype=np.int64),
            "source": np.asarray(self.source, dtype=np.int8),
            "suspicion": np.asarray(self.suspicion, dtype=np.int64),
            "snn_trusted": np.asarray(self.snn_trusted, dtype=bool),
        }

    def latest_at(self, t_us: int) -> int:
        """Index of the latest output available at or before ``t_us`` (−1 if none)."""
        return bisect_right(self.t_us, int(t_us)) - 1


class TimelineStep(NamedTuple):
    """What one epoch produced.

    Attributes:
        snn_t_us: the SNN output's availability.
        fused_t_us: the fused output's availability.
        fused: the fused output (:class:`~spikefuse.fusion.FusedOutput`).
        cnn_results: CNN results handed to the fusion at this step (already available).
        cnn_started: CNN inferences started while advancing to this step.
    """

    snn_t_us: int
    fused_t_us: int
    fused: Any
    cnn_results: tuple[CnnResult, ...]
    cnn_started: int


class FusionTimeline:
    """SNN epochs, the CNN engine and the fusion on one clock (see the module notes).

    Args:
        frames: where the CNN's frames come from (:class:`FrameTimes` offline).
        detect: ``detect(key) -> Detection`` for a frame key of ``frames``.
        cnn_latency_us: the CNN's latency per inference, µs (measured or given).
        fusion: the fusion settings.
        schedule: the CNN schedule.
        snn_latency_us: processing latency of an SNN epoch after its end, µs.
        fusion_latency_us: latency of a fusion step, µs.
        start_us: the clock's start (the first inference may start here when a frame exists).
        intrinsics: the camera's pinhole intrinsics (anything with ``fx, fy, cx, cy``, px) to
            move the fusion's positions with the camera's rotation: :meth:`step` then takes the
            gyro's angular velocity, a CNN result enters the fusion moved from its frame's
            capture to the epoch's end, and the held anchor and previous SNN position are moved
            from one epoch end to the next (:mod:`spikefuse.fusion.ego`; a frame time between
            two epoch ends takes the earlier one's rotation, at most one epoch's turn off; a
            detection whose direction has turned behind the camera is dropped, not taken as a
            miss). The CNN stream keeps the raw results. ``None``: positions are not moved (a
            static camera).
        tracker: the target tracker's settings: the fused stream is then the tracker's
            (needs ``intrinsics``); ``None``: Algorithm 2 (``fusion``).
        readout: the local event readout feeding the tracker (needs ``tracker``; :meth:`step`
            then takes the epoch's events); ``None``: the tracker sees the CNN only.
        apply_readout: the readouts update the tracker; ``False``: they are only recorded in
            ``readout_log`` (``(t_us, position, strength, predicted position, window half
            size px, box px)`` per readout), to estimate their noise from data.
        snn_reacquire: with a tracker, while it has no track, the fused output is Algorithm 2's
            when that is the SNN's position (the suspicion above its threshold: the paper's
            case 1, finding the target before any CNN result); ``False``: no output then.

    Raises:
        ValueError: for a negative latency, ``intrinsics`` without finite ``fx, fy > 0, cx,
            cy``, a tracker without intrinsics or a readout without a tracker.
    """

    def __init__(
        self,
        frames: FrameSource,
        detect: Callable[[Any], Detection],
        cnn_latency_us: int,
        fusion: FusionConfig | None = None,
        schedule: CnnSchedule | None = None,
        snn_latency_us: int = 0,
        fusion_latency_us: int = 0,
        start_us: int = 0,
        intrinsics: Any = None,
        tracker: TrackerConfig | None = None,
        readout: ReadoutConfig | None = None,
        apply_readout: bool = True,
        snn_reacquire: bool = False,
    ) -> None:
        if tracker is None and readout is not None:
            raise ValueError("an event readout feeds the target tracker: give tracker too")
        if tracker is not None and intrinsics is None:
            raise ValueError("the target tracker needs the camera's intrinsics")
        for name, v in (("cnn_latency_us", cnn_latency_us), ("snn_latency_us", snn_latency_us),
                        ("fusion_latency_us", fusion_latency_us)):
            if not (int(v) == v and v >= 0):
                raise ValueError(f"{name} must be an integer ≥ 0 µs; got {v!r}")
        if int(cnn_latency_us) == 0 and (schedule or CnnSchedule()).mode == "max_rate":
            raise ValueError("max_rate needs cnn_latency_us > 0 (one inference at a time)")
        self.frames = frames
        self.detect = detect
        self.cnn_latency_us = int(cnn_latency_us)
        self.snn_latency_us = int(snn_latency_us)
        self.fusion_latency_us = int(fusion_latency_us)
        self.schedule = schedule or CnnSchedule()
        self.tracker = FusionTracker(fusion or FusionConfig())
        self.streams = {n: OutputStream(n) for n in ("snn", "cnn", "fused")}
        self.cnn_runs: list[CnnResult] = []
        self._free_at = int(start_us)  # engine free from then on
        self._running: CnnResult | None = None
        self._pending: list[CnnResult] = []  # finished, not yet handed to the fusion
        self._last_start: int | None = None
        self._last_result: CnnResult | None = None
        self._request_at: int | None = None
        self._start_us = int(start_us)
        self._last_epoch_end: int | None = None
        self._camera = None
        self._rotation: RotationHistory | None = None
        if intrinsics is not None:
            try:
                self._camera = tuple(float(getattr(intrinsics, k))
                                     for k in ("fx", "fy", "cx", "cy"))
            except (AttributeError, TypeError, ValueError) as exc:
                raise ValueError(f"intrinsics must have numeric fx, fy, cx, cy (px), e.g. a "
                                 f"CameraIntrinsics; got {intrinsics!r}") from exc
            if not all(math.isfinite(v) for v in self._camera) or min(self._camera[:2]) <= 0:
                raise ValueError(f"intrinsics need finite fx, fy > 0, cx, cy; got "
                                 f"{self._camera!r}")
            self._rotation = RotationHistory(int(start_us))
        self.target: TargetTracker | None = None
        """The target tracker (with ``tracker``); its ``stale`` CNN results, dropped as older
        than its history, are counted in ``tracker_stale``."""
        self.readout = readout
        self.apply_readout = bool(apply_readout)
        self.snn_reacquire = bool(snn_reacquire)
        self.readout_log: list[tuple] = []
        self._events: EventBuffer | None = None
        self._track_pending: list[CnnResult] = []  # available, frame after the last epoch end
        self.tracker_stale = 0
        if tracker is not None:
            if tracker.history_us <= self.cnn_latency_us:
                raise ValueError(f"the tracker's history ({tracker.history_us} µs) must reach "
                                 f"further back than the CNN's latency ({self.cnn_latency_us} "
                                 "µs), or no CNN result could be applied")
            # the history starts just before the clock, so a first epoch ending at the start
            # still moves the tracker forward
            self.target = TargetTracker(as_camera(intrinsics), tracker, int(start_us) - 1)
            if readout is not None:
                self._events = EventBuffer(readout.epochs)

    @property
    def rotation(self) -> RotationHistory | None:
        """The camera's integrated rotation (with ``intrinsics``), else ``None``."""
        return self._rotation

    def _rotated(self, point: tuple[float, float], t0_us: int,
                 t1_us: int) -> tuple[float, float] | None:
        return rotate_pixel(point, self._rotation.between(t0_us, t1_us), *self._camera)

    def _follow_rotation(self, e: int, omega_cam_rad_s: Any,
                         results: tuple[CnnResult, ...]) -> tuple[CnnResult, ...]:
        """Integrates the gyro up to the epoch end ``e``; moves the fusion's held positions
        from the previous epoch end and the new CNN results from their frames to ``e``."""
        prev = self._rotation.t_us[-1]
        self._rotation.add(e, omega_cam_rad_s)
        st = self.tracker.state
        anchor = st.anchor if st.anchor is None else self._rotated(st.anchor, prev, e)
        prev_snn = st.prev_snn if st.prev_snn is None else self._rotated(st.prev_snn, prev, e)
        self.tracker.state = replace(st, anchor=anchor, prev_snn=prev_snn,
                                     anchor_area_px2=0.0 if anchor is None else st.anchor_area_px2)
        moved = []
        for r in results:
            if r.found:
                p = self._rotated(r.position, r.frame_t_us, e)
                if p is None:  # turned more than 90° since the frame: it cannot be placed now
                    continue
                dx, dy = p[0] - r.position[0], p[1] - r.position[1]
                box = None if r.box is None else (r.box[0] + dx, r.box[1] + dy,
                                                  r.box[2] + dx, r.box[3] + dy)
                r = r._replace(position=p, box=box)
            moved.append(r)
        return tuple(moved)

    def _track(self, e: int, omega_cam_rad_s: Any, results: tuple[CnnResult, ...],
               events: np.ndarray | None, alg2: FusedOutput) -> FusedOutput:
        """One step of the target tracker at the epoch end ``e``: the CNN results as of their
        frames, the event readout in the gate; its output replaces Algorithm 2's."""
        ego = EgoMotion(tuple(float(v) for v in omega_cam_rad_s))
        # a result available by the step (epoch end + SNN latency) may come from a frame
        # captured after the epoch end: it waits for the first epoch end at or after it
        ready = self._track_pending + list(results)
        results = tuple(r for r in ready if r.frame_t_us <= e)
        self._track_pending = [r for r in ready if r.frame_t_us > e]
        prepared = self.target.prepare(e, ego, results)
        measurement = None
        if self._events is not None:
            self._events.add(events if events is not None else empty_events(), e, omega_cam_rad_s)
            # (a readout the tracker is not offered is not computed, but for the log)
            pred = tracker_prediction(prepared) \
                if prepared.offers_events or not self.apply_readout else None
            if pred is not None:
                box = prepared.state.box_px if prepared.state.box_px > 0 \
                    else self.target.config.default_box_px
                half = window_half_size_px(pred[1], self.readout)
                found = readout_function(self.readout.kind)(
                    self._events, self.target.camera, (float(pred[0][0]), float(pred[0][1])),
                    half, box, self.readout)
                if found is not None:
                    self.readout_log.append((e, found.position, found.strength,
                                             (float(pred[0][0]), float(pred[0][1])), half, box))
                    if self.apply_readout:
                        measurement = Measurement(
                            e, found.position, self.target.config.noise_px("event", box), "event")
        out = self.target.finish(prepared, measurement)
        self.tracker_stale += out.stale_cnn
        nan = (float("nan"), float("nan"))
        if not out.found:
            if self.snn_reacquire and alg2.source == SOURCE_SNN:
                return alg2  # no track: the global SNN output finds the target (case 1)
            return FusedOutput(False, nan, SOURCE_NONE, alg2.suspicion, alg2.request_cnn, False,
                               e, alg2.snn_trusted)
        source = SOURCE_TRACK_EVENT if out.event_accepted else SOURCE_TRACK
        return FusedOutput(True, out.position, source, alg2.suspicion, alg2.request_cnn,
                           out.event_accepted, min(out.data_t_us, e), alg2.snn_trusted)

    def _next_start(self) -> int | None:
        """When the next inference would start (ignoring frame availability)."""
        cands = []
        period = self.schedule.period_after(self._last_result)
        if period is not None:
            cands.append(self._start_us if self._last_start is None
                         else self._last_start + period)
        if self._request_at is not None:
            cands.append(self._request_at)
        if not cands:
            return None
        return max(self._free_at, min(cands))

    def _advance(self, now_us: int) -> int:
        """Runs the engine up to ``now_us``; returns how many inferences started."""
        started = 0
        while True:
            if self._running is not None:
                if self._running.available_t_us > now_us:
                    return started
                self._pending.append(self._running)
                self._last_result = self._running
                self._running = None
            s = self._next_start()
            if s is None or s > now_us:
                return started
            frame = self.frames.latest(s)
            if frame is None:
                # no frame captured yet: the engine idles until the next step
                self._free_at = now_us + 1
                return started
            frame_t, key = frame
            det = self.detect(key)
            done = s + self.cnn_latency_us
            result = detection_to_result(det, frame_t, done)
            self._running = result
            self.cnn_runs.append(result)
            self._free_at = done
            self._last_start = s
            if self._request_at is not None and self._request_at <= s:
                self._request_at = None
            started += 1

    def step(self, epoch_end_us: int, snn_found: bool,
             snn_position: tuple[float, float],
             omega_cam_rad_s: Any = None, events: np.ndarray | None = None) -> TimelineStep:
        """One SNN epoch: advance the engine to the output's availability, fuse, record.

        Args:
            epoch_end_us: the epoch's end, µs (strictly increasing across calls).
            snn_found: the SNN found activity.
            snn_position: the SNN position ``(x, y)`` px.
            omega_cam_rad_s: with ``intrinsics``: the gyro's angular velocity over the epoch
                (since the previous epoch end), rad/s, camera frame ``(3,)``; else ignored.
            events: with a ``readout``: the epoch's events (``EVENT_DTYPE``); ``None``: none.

        Returns:
            The :class:`TimelineStep` (its ``cnn_results`` as the fusion received them: moved
            with the rotation when ``intrinsics`` are given).

        Raises:
            ValueError: when epochs are not in increasing time order, or the timeline follows
                the rotation and ``omega_cam_rad_s`` is missing or not finite.
        """
        e = int(epoch_end_us)
        if self._last_epoch_end is not None and e <= self._last_epoch_end:
            raise ValueError(f"epoch ends must increase; got {e} after {self._last_epoch_end}")
        if self._rotation is not None:
            omega_cam_rad_s = as_angular_velocity(
                omega_cam_rad_s, "this timeline follows the camera's rotation (intrinsics "
                "given): step()'s omega_cam_rad_s, the gyro's angular velocity,")
            if e < self._rotation.t_us[-1]:
                raise ValueError(f"epoch end {e} µs is before the clock's start "
                                 f"{self._rotation.t_us[-1]} µs")
        self._last_epoch_end = e
        a = e + self.snn_latency_us
        started = self._advance(a)
        results = tuple(r for r in self._pending if r.available_t_us <= a)
        self._pending = [r for r in self._pending if r.available_t_us > a]
        cnn = self.streams["cnn"]
        for r in results:
            cnn.t_us.append(r.available_t_us)
            cnn.position.append(r.position)
            cnn.found.append(r.found)
            cnn.latency_us.append(r.available_t_us - r.frame_t_us)
        raw_results = results
        if self._rotation is not None:
            results = self._follow_rotation(e, omega_cam_rad_s, results)
        snn_pos = (float(snn_position[0]), float(snn_position[1]))
        snn = self.streams["snn"]
        snn.t_us.append(a)
        snn.position.append(snn_pos)
        snn.found.append(bool(snn_found))
        snn.latency_us.append(a - e)
        out = self.tracker.step(bool(snn_found), snn_pos, a, results, data_t_us=e)
        if self.target is not None:
            out = self._track(e, omega_cam_rad_s, raw_results, events, out)
        f_t = a + self.fusion_latency_us
        fused = self.streams["fused"]
        fused.t_us.append(f_t)
        fused.position.append(out.position)
        fused.found.append(out.found)
        fused.latency_us.append(f_t - min(out.data_t_us, e))
        fused.source.append(out.source)
        fused.suspicion.append(out.suspicion)
        fused.snn_trusted.append(out.snn_trusted)
        if out.request_cnn and (self.schedule.trigger_on_suspicion
                                or self.schedule.mode == "on_demand"):
            self._request_at = a
            started += self._advance(a)
        return TimelineStep(a, f_t, out, results, started)

    def finish(self, end_us: int) -> None:
        """Moves the results finished by ``end_us`` into the CNN stream (no fusion step)."""
        self._advance(int(end_us))
        cnn = self.streams["cnn"]
        for r in [r for r in self._pending if r.available_t_us <= end_us]:
            cnn.t_us.append(r.available_t_us)
            cnn.position.append(r.position)
            cnn.found.append(r.found)
            cnn.latency_us.append(r.available_t_us - r.frame_t_us)
        self._pending = [r for r in self._pending if r.available_t_us > end_us]


def run_timeline(
    epoch_end_us: Sequence[int] | np.ndarray,
    snn_found: Sequence[bool] | np.ndarray,
    snn_position: Sequence[Sequence[float]] | np.ndarray,
    frame_t_us: Sequence[int] | np.ndarray,
    detect: Callable[[int], Detection],
    cnn_latency_us: int,
    fusion: FusionConfig | None = None,
    schedule: CnnSchedule | None = None,
    snn_latency_us: int = 0,
    fusion_latency_us: int = 0,
    start_us: int | None = None,
    omega_cam_rad_s: Sequence[Sequence[float]] | np.ndarray | None = None,
    intrinsics: Any = None,
    tracker: TrackerConfig | None = None,
) -> FusionTimeline:
    """Runs the timeline over precomputed SNN outputs (offline).

    Args:
        epoch_end_us: epoch ends, increasing, µs, shape ``(N,)``.
        snn_found: per epoch, shape ``(N,)``.
        snn_position: per epoch ``(x, y)`` px, shape ``(N, 2)``.
        frame_t_us: RGB frame capture times, µs.
        detect: ``detect(frame_index) -> Detection``.
        cnn_latency_us: CNN latency per inference, µs.
        fusion: fusion settings.
        schedule: CNN schedule.
        snn_latency_us: SNN processing latency after an epoch's end, µs.
        fusion_latency_us: fusion step latency, µs.
        start_us: the clock's start; default: the first epoch's start (its end minus the
            first epoch interval, or the first frame time when there is one epoch).
        omega_cam_rad_s: with ``intrinsics``: the gyro's angular velocity per epoch, rad/s,
            camera frame, shape ``(N, 3)`` (see :class:`FusionTimeline`).
        intrinsics: the camera's intrinsics to follow its rotation, or ``None``.
        tracker: the target tracker's settings (needs ``intrinsics``): the fused stream is
            then "CNN + tracker" (offline there are no events for a readout); ``None``:
            Algorithm 2.

    Returns:
        The finished :class:`FusionTimeline` (``streams``, ``cnn_runs``).

    Raises:
        ValueError: on mismatched lengths, or ``intrinsics`` without ``omega_cam_rad_s``.
    """
    ends = np.asarray(epoch_end_us, dtype=np.int64)
    found = np.asarray(snn_found, dtype=bool)
    pos = as_positions(snn_position)
    if not (ends.ndim == 1 and found.shape == ends.shape and pos.shape[0] == ends.size):
        raise ValueError(f"epoch_end_us {ends.shape}, snn_found {found.shape} and snn_position "
                         f"{pos.shape} must describe the same N epochs")
    omega = None
    if intrinsics is not None:
        if omega_cam_rad_s is None:
            raise ValueError("following the camera's rotation (intrinsics given) needs "
                             "omega_cam_rad_s, the gyro per epoch")
        omega = np.asarray(omega_cam_rad_s, dtype=np.float64)
        if omega.shape != (ends.size, 3) or not np.all(np.isfinite(omega)):
            raise ValueError(f"omega_cam_rad_s must be finite rad/s of shape ({ends.size}, 3); "
                             f"got {omega.shape}")
    frames = FrameTimes(tuple(int(t) for t in np.asarray(frame_t_us, dtype=np.int64)))
    if start_us is None:
        if ends.size > 1:
            start_us = int(ends[0] - (ends[1] - ends[0]))
        else:
            start_us = frames.t_us[0] if frames.t_us else 0
    tl = FusionTimeline(frames, detect, cnn_latency_us, fusion, schedule, snn_latency_us,
                        fusion_latency_us, start_us, intrinsics, tracker)
    for k in range(ends.size):
        tl.step(int(ends[k]), bool(found[k]), (float(pos[k, 0]), float(pos[k, 1])),
                None if omega is None else omega[k])
    if ends.size:
        tl.finish(int(ends[-1]) + snn_latency_us)
    return tl


__all__ = ["SCHEDULE_MODES", "CnnSchedule", "Detection", "FrameSource", "FrameTimes",
           "FusionTimeline", "OutputStream", "TimelineStep", "detection_to_result",
           "run_timeline"]
