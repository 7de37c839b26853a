"""The live loop: events → SNN per epoch → target tracker (with the CNN's real latency) → rows.

One thread (the caller's) runs the loop; the source's receivers fill the
:class:`~spikefuse.live.backlog.BatchQueue` and the frame and gyro buffers, the detector runs
in its own process (:class:`~spikefuse.live.cnn.CnnWorker`). Per loop turn:

1. a finished CNN inference becomes a :class:`~spikefuse.fusion.tracker.CnnResult` of its
   frame (captured at the frame's timestamp) available at its receipt mapped to the stream's
   clock; when the worker is idle it gets the newest frame not yet seen;
2. the next event batch is cut on the epoch grid (``t0`` = the first event, ``τ`` = the
   preset's ``epoch_us``): events go to the filter (``StreamingFilter.push``); every boundary
   crossed closes an epoch. An epoch also closes when no later event came within
   ``epoch_timeout_ms`` of its end on the mapped wall clock (a quiet scene still gives one
   output per epoch); events that arrive for a closed epoch are *late*: counted and dropped;
3. closing epoch ``[s, e)``: ``end_epoch`` with the self-velocity held at ``s`` (the gyro with
   the intrinsics, else zero), the preset's ``found``; the tracker steps at ``e`` with the gyro
   held at ``e`` (camera axes = IMU axes; zero without a gyro: a static camera), the CNN
   results received since the last step (a result whose frame is later than ``e`` waits), and
   the SNN's point as the event measurement when ``found`` (the tracker uses it per its
   ``events_when``); one :class:`~spikefuse.live.sinks.OutputRow` goes out with its latencies.

After a drop (the queue's policy) the loop resumes at the epoch of the oldest kept event; the
epochs wholly dropped give no output (:attr:`LiveSummary.skipped_epochs`).
"""

from __future__ import annotations

import array
import math
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from spikefuse.live.backlog import END, BatchQueue
from spikefuse.live.clock import StreamClock, epoch_bounds, epoch_index, percentiles, split_points
from spikefuse.live.sinks import OutputRow, Sinks
from spikefuse.live.sources import FrameSlot, ImuBuffer, LiveSource

STATIC_HFOV_DEG = 70.0
"""Nominal field of view of the tracker's camera when the source has no intrinsics; with no
gyro the camera is static and the intrinsics do not affect the tracker."""


SWITCH_INTERVAL_S = 0.0005
"""The interpreter's thread switch interval during a run (``sys.setswitchinterval``), s."""


@dataclass(frozen=True)
class LiveConfig:
    """Settings of the live loop.

    Attributes:
        max_lag_epochs: the backlog's bound in epochs of event time (the drop policy).
        max_queued_events: the backlog's bound in events.
        epoch_timeout_ms: an epoch with no later event closes this long (ms) after its end.
        duration_s: stop after this many wall seconds from the first event (``None``: at the
            stream's end or on Ctrl-C).
        max_epochs: stop after this many epochs (``None``: no limit).
        view_every: with a view, log events and layer 3 every this many epochs.
    """

    max_lag_epochs: float = 8.0
    max_queued_events: int = 2_000_000
    epoch_timeout_ms: float = 10.0
    duration_s: float | None = None
    max_epochs: int | None = None
    view_every: int = 8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.epoch_timeout_ms) and self.epoch_timeout_ms >= 0):
            raise ValueError(f"--epoch-timeout-ms must be ≥ 0; got {self.epoch_timeout_ms}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"--duration must be > 0 s; got {self.duration_s}")
        if self.max_epochs is not None and self.max_epochs < 1:
            raise ValueError(f"--max-epochs must be ≥ 1; got {self.max_epochs}")
        if int(self.view_every) < 1:
            raise ValueError(f"--view-every must be ≥ 1; got {self.view_every}")


@dataclass
class LiveSummary:
    """What a run did (:meth:`as_dict` for JSON, :meth:`format` for people).

    Latencies in ms; rates in events/s; ``*_p50``/``*_p99`` percentiles over the epochs (or the
    CNN runs).
    """

    source: str = ""
    sensor_size: tuple[int, int] = (0, 0)
    epoch_us: int = 0
    epochs: int = 0
    skipped_epochs: int = 0
    wall_s: float = 0.0
    stream_s: float = 0.0
    events_received: int = 0
    events_processed: int = 0
    events_dropped: int = 0
    batches_dropped: int = 0
    events_late: int = 0
    max_queued_events: int = 0
    received_rate_per_s: float = math.nan
    sustained_rate_per_s: float = math.nan
    e2e_p50_ms: float = math.nan
    e2e_p99_ms: float = math.nan
    e2e_max_ms: float = math.nan
    event_latency_p50_ms: float = math.nan
    event_latency_p99_ms: float = math.nan
    frames_received: int = 0
    imu_received: int = 0
    cnn_runs: int = 0
    cnn_found: int = 0
    cnn_latency_p50_ms: float = math.nan
    cnn_latency_p99_ms: float = math.nan
    cnn_compute_p50_ms: float = math.nan
    tracker_found_epochs: int = 0
    snn_found_epochs: int = 0
    udp_errors: int = 0
    interrupted: bool = False
    stop_reason: str = ""
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """The summary as plain JSON-able values (NaN → ``None``)."""
        d = asdict(self)
        d["sensor_size"] = list(self.sensor_size)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in d.items()}

    def format(self) -> str:
        """A few lines for stderr."""
        def f(v, unit="ms"):
            return "n/a" if not math.isfinite(v) else f"{v:.2f} {unit}"

        lines = [
            f"{self.source}: {self.epochs} epochs of {self.epoch_us} µs in {self.wall_s:.1f} s "
            f"({self.stop_reason})",
            f"  events: {self.events_received} received, {self.events_processed} filtered, "
            f"{self.events_dropped} dropped ({self.batches_dropped} batches), "
            f"{self.events_late} late; {self.skipped_epochs} epochs skipped",
            f"  rate: {self.sustained_rate_per_s / 1e6:.3f} M events/s sustained "
            f"(received {self.received_rate_per_s / 1e6:.3f} M/s)",
            f"  end-to-end latency (receipt → output): p50 {f(self.e2e_p50_ms)}, "
            f"p99 {f(self.e2e_p99_ms)}, max {f(self.e2e_max_ms)}",
            f"  from the event timestamp: p50 {f(self.event_latency_p50_ms)}, "
            f"p99 {f(self.event_latency_p99_ms)}",
            f"  CNN: {self.cnn_runs} runs on {self.frames_received} frames received, "
            f"{self.cnn_found} found; latency p50 {f(self.cnn_latency_p50_ms)}, "
            f"p99 {f(self.cnn_latency_p99_ms)} (compute p50 {f(self.cnn_compute_p50_ms)})",
            f"  found: tracker {self.tracker_found_epochs} epochs, SNN "
            f"{self.snn_found_epochs} epochs",
        ]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def self_velocity(gyro_rad_s, intrinsics) -> tuple[float, float]:
    """``(v_h, v_v)`` px/s of the static scene from the gyro (camera axes = IMU axes):
    ``v_h = f_x·|ω_y|``, ``v_v = f_y·|ω_x|`` (docs/design.md, "Conventions")."""
    return (float(intrinsics.fx) * abs(float(gyro_rad_s[1])),
            float(intrinsics.fy) * abs(float(gyro_rad_s[0])))


def output_source(found: bool, cnn_accepted: int, event_accepted: bool) -> str:
    """The row's ``source``: ``"none"``, ``"cnn"``, ``"event"`` or ``"track"``."""
    if not found:
        return "none"
    if cnn_accepted:
        return "cnn"
    return "event" if event_accepted else "track"


class LiveRuntime:
    """The live loop (module notes) over one source.

    Args:
        source: an opened :class:`~spikefuse.live.sources.LiveSource` (not yet started).
        preset: the filter's :class:`~spikefuse.snn.defaults.FilterPreset` for the source's
            sensor.
        sinks: where the rows go.
        tracker_config: the :class:`~spikefuse.fusion.kalman.TrackerConfig`.
        cnn: the detector worker, or ``None`` (no CNN).
        intrinsics: the event camera's intrinsics (for the gyro), or ``None``.
        config: the loop's settings.
        view: a :class:`~spikefuse.live.view.RerunView`, or ``None``.

    Raises:
        ValueError: when the preset's sensor differs from the source's.
    """

    def __init__(self, source: LiveSource, preset, sinks: Sinks, tracker_config,
                 cnn=None, intrinsics=None, config: LiveConfig | None = None,
                 view=None) -> None:
        from spikefuse.snn.streaming import StreamingFilter

        self.source = source
        self.preset = preset
        self.sinks = sinks
        self.tracker_config = tracker_config
        self.cnn = cnn
        self.intrinsics = intrinsics
        self.config = config or LiveConfig()
        self.view = view
        cfg = preset.config
        if tuple(cfg.sensor_size) != tuple(source.info.sensor_size):
            raise ValueError(f"the filter is for {cfg.sensor_size} (W, H); the source's sensor "
                             f"is {tuple(source.info.sensor_size)}")
        self.epoch_us = int(cfg.epoch_us)
        self.filter = StreamingFilter(cfg, return_maps=view is not None)
        self.filter.warm_up()
        self.queue = BatchQueue(self.epoch_us, self.config.max_lag_epochs,
                                self.config.max_queued_events, block=source.info.lossless)
        self.frames = FrameSlot()
        self.imu = ImuBuffer()
        self.clock = StreamClock()

    # ---- the loop ------------------------------------------------------------------------------

    def run(self) -> LiveSummary:
        """Runs until the stream ends, a limit is reached or Ctrl-C; returns the summary.

        Ctrl-C (``KeyboardInterrupt``) stops the loop cleanly: every row written so far is
        complete, the summary has ``interrupted`` set, and the interrupt is raised again after
        :meth:`finish_summary` by the caller's choice (see :mod:`spikefuse.cli.run_cmd`).

        Raises:
            ValueError: when a receiver or the CNN worker fails.
        """
        from spikefuse.fusion.kalman import TargetTracker
        from spikefuse.fusion.motion import as_camera

        info = self.source.info
        s = LiveSummary(source=info.name, sensor_size=tuple(info.sensor_size),
                        epoch_us=self.epoch_us)
        self._s = s
        self._e2e = array.array("d")
        self._evlat = array.array("d")
        self._cnn_lat = array.array("d")
        self._cnn_ms = array.array("d")
        self._pending: list = []
        self._last_cnn_latency = math.nan
        self._last_seq = 0
        self._t0: int | None = None
        self._k = 0
        self._ep_events = 0
        self._ep_recv: int | None = None
        self._ep_last_t = -1
        self._ep_segments: list[np.ndarray] = []
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._tracker = None
        self._camera = None
        if self.intrinsics is not None:
            self._camera = as_camera(self.intrinsics)
        else:
            from spikefuse.events.recording import CameraIntrinsics

            self._camera = as_camera(CameraIntrinsics.from_fov(*info.sensor_size,
                                                               STATIC_HFOV_DEG))
        self._use_gyro = info.has_imu
        self._velocity_from_gyro = info.has_imu and self.intrinsics is not None
        if info.has_imu and self.intrinsics is None:
            s.notes.append("the gyro moves the tracker's prediction with a nominal "
                           f"{STATIC_HFOV_DEG:g}° field of view and is not used by the filter: "
                           "no intrinsics (pass --hfov DEG)")
        start_ns = time.monotonic_ns()
        # hand the interpreter lock between the receivers and this loop every 0.5 ms instead
        # of every 5 ms (a receiver's batch would otherwise wait up to 5 ms for the loop)
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.source.start(self.queue, self.frames, self.imu)
        try:
            s.stop_reason = self._loop(TargetTracker)
        except KeyboardInterrupt:
            s.interrupted = True
            s.stop_reason = "interrupted"
        finally:
            sys.setswitchinterval(old_switch)
            self.source.stop()
            if self.cnn is not None:
                self.cnn.close()
            if self.view is not None:
                self.view.close()
        s.wall_s = (time.monotonic_ns() - start_ns) / 1e9
        self._fill_summary()
        return s

    def _loop(self, tracker_cls) -> str:
        cfg = self.config
        timeout_ns = int(cfg.epoch_timeout_ms * 1e6)
        while True:
            if self.source.error is not None:
                exc = self.source.error
                raise ValueError(f"{self.source.info.name}: the receiver failed: "
                                 f"{' '.join(str(exc).split()) or type(exc).__name__}")
            self._service_cnn()
            if cfg.max_epochs is not None and self._s.epochs >= cfg.max_epochs:
                return f"{cfg.max_epochs} epochs"
            if cfg.duration_s is not None and self._first_ns is not None and \
                    time.monotonic_ns() - self._first_ns >= cfg.duration_s * 1e9:
                return f"{cfg.duration_s:g} s"
            wait = 0.05
            if self._t0 is not None and self.clock.offset_ns is not None:
                _, end = epoch_bounds(self._k, self._t0, self.epoch_us)
                due = self.clock.to_wall_ns(end) + timeout_ns
                wait = min(wait, max(0.0, (due - time.monotonic_ns()) / 1e9))
            if self.cnn is not None and not self.cnn.idle:
                wait = min(wait, 0.01)
            item = self.queue.get(wait)
            if item is END:
                if self.source.error is not None:
                    continue  # raised at the top of the loop
                if self._ep_events:
                    self._close_epoch()
                return "end of stream"
            if item is False:
                self._close_idle_epochs(timeout_ns)
                continue
            if self._tracker is None:
                self._t0 = int(item.events["t"][0])
                self._tracker = tracker_cls(self._camera, self.tracker_config, self._t0 - 1)
                self._first_ns = item.receive_ns
            self._take(item)

    def _take(self, batch) -> None:
        ev = batch.events
        t = ev["t"]
        self.clock.observe(int(t[-1]), batch.receive_ns)
        if batch.dropped_before:
            # resume at the oldest kept event: close what the epoch in progress holds, skip
            # the epochs wholly dropped
            k_new = epoch_index(int(t[0]), self._t0, self.epoch_us)
            if k_new > self._k:
                if self._ep_events:
                    self._close_epoch()
                if k_new > self._k:
                    self._s.skipped_epochs += k_new - self._k
                    self._k = k_new
        n_late, cuts = split_points(t, self._t0, self.epoch_us, self._k)
        self._s.events_late += n_late
        i = n_late
        for c in cuts.tolist():
            self._push(ev[i:c], batch.receive_ns)
            if self._ep_recv is None:
                self._ep_recv = batch.receive_ns  # an empty epoch: the batch that closed it
            self._close_epoch()
            i = c
        self._push(ev[i:], batch.receive_ns)
        self._last_ns = time.monotonic_ns()

    def _push(self, seg: np.ndarray, receive_ns: int) -> None:
        if seg.size == 0:
            return
        self.filter.push(seg)
        self._ep_events += int(seg.size)
        self._s.events_processed += int(seg.size)
        self._ep_recv = receive_ns
        self._ep_last_t = int(seg["t"][-1])
        if self.view is not None:
            self._ep_segments.append(seg)

    def _close_idle_epochs(self, timeout_ns: int) -> None:
        if self._t0 is None or self.clock.offset_ns is None:
            return
        now = time.monotonic_ns()
        while True:
            _, end = epoch_bounds(self._k, self._t0, self.epoch_us)
            if self.clock.to_wall_ns(end) + timeout_ns > now:
                return
            if self._ep_recv is None:
                self._ep_recv = now  # nothing arrived: the output is due now
            self._close_epoch()

    def _close_epoch(self) -> None:
        from spikefuse.fusion.kalman import EgoMotion, Measurement

        start, end = epoch_bounds(self._k, self._t0, self.epoch_us)
        v_h = v_v = 0.0
        omega = (0.0, 0.0, 0.0)
        if self._use_gyro:
            g0 = self.imu.held(start)
            if g0 is not None and self._velocity_from_gyro:
                v_h, v_v = self_velocity(g0, self.intrinsics)
            g1 = self.imu.held(end)
            if g1 is not None:
                omega = g1
        out = self.filter.end_epoch(v_h, v_v)
        snn_found = self.preset.found(out)
        ready = [r for r in self._pending if r.frame_t_us <= end]
        self._pending = [r for r in self._pending if r.frame_t_us > end]
        meas = None
        if snn_found:
            st = self._tracker.state
            box = st.box_px if st.box_px > 0 else self.tracker_config.default_box_px
            meas = Measurement(end, (float(out.position[0]), float(out.position[1])),
                               self.tracker_config.noise_px("event", box), "event")
        o = self._tracker.step(end, EgoMotion(tuple(float(v) for v in omega)), ready, meas)
        now = time.monotonic_ns()
        e2e = (now - self._ep_recv) / 1e6 if self._ep_recv is not None else math.nan
        evlat = ((now - self.clock.to_wall_ns(self._ep_last_t)) / 1e6
                 if self._ep_last_t >= 0 else math.nan)
        s = self._s
        row = OutputRow(end, bool(o.found), float(o.position[0]), float(o.position[1]),
                        output_source(o.found, o.cnn_accepted, o.event_accepted),
                        self._last_cnn_latency, e2e, evlat, self._ep_last_t, self._ep_events,
                        self.queue.dropped_events + s.events_late, bool(snn_found),
                        float(out.position[0]), float(out.position[1]))
        self.sinks.write(row)
        self._e2e.append(e2e)
        self._evlat.append(evlat)
        s.epochs += 1
        s.tracker_found_epochs += bool(o.found)
        s.snn_found_epochs += bool(snn_found)
        if self.view is not None:
            self.view.log_epoch(end, self._ep_segments, out, snn_found, row,
                                self._s.epochs % self.config.view_every == 0)
        self._k += 1
        self._ep_events = 0
        self._ep_recv = None
        self._ep_last_t = -1
        self._ep_segments = []

    def _service_cnn(self) -> None:
        cnn = self.cnn
        if cnn is None:
            return
        from spikefuse.fusion.timeline import Detection, detection_to_result

        oc = cnn.poll()
        if oc is not None:
            avail = self.clock.to_stream_us(oc.receive_ns)
            avail = oc.frame_t_us if avail is None else max(int(avail), oc.frame_t_us)
            lat = (oc.receive_ns - self.clock.to_wall_ns(oc.frame_t_us)) / 1e6
            self._last_cnn_latency = lat
            self._cnn_lat.append(lat)
            self._cnn_ms.append(oc.compute_ms)
            self._s.cnn_found += bool(oc.found)
            self._pending.append(detection_to_result(Detection(oc.found, oc.box, oc.score),
                                                     oc.frame_t_us, avail))
            if self.view is not None:
                self.view.log_cnn(oc)
        if cnn.idle and self.clock.offset_ns is not None:
            f = self.frames.newest()
            if f is not None and f.seq != self._last_seq:
                self._last_seq = f.seq
                cnn.submit(f.seq, f.t_us, f.rgb)
                if self.view is not None:
                    self.view.log_frame(f)

    # ---- the summary ---------------------------------------------------------------------------

    def _fill_summary(self) -> None:
        s = self._s
        q = self.queue
        s.events_received = q.received_events
        s.events_dropped = q.dropped_events
        s.batches_dropped = q.dropped_batches
        s.max_queued_events = q.max_queued_events
        s.frames_received = self.frames.received
        s.imu_received = self.imu.received
        s.udp_errors = self.sinks.udp_errors
        s.cnn_runs = 0 if self.cnn is None else self.cnn.runs
        if self._t0 is not None:
            s.stream_s = s.epochs * self.epoch_us / 1e6
        if q.first_receive_ns is not None and q.last_receive_ns is not None and \
                q.last_receive_ns > q.first_receive_ns:
            s.received_rate_per_s = q.received_events / ((q.last_receive_ns -
                                                          q.first_receive_ns) / 1e9)
        if self._first_ns is not None and self._last_ns is not None and \
                self._last_ns > self._first_ns:
            s.sustained_rate_per_s = s.events_processed / ((self._last_ns - self._first_ns)
                                                           / 1e9)
        s.e2e_p50_ms, s.e2e_p99_ms, s.e2e_max_ms = percentiles(self._e2e, (50, 99, 100))
        s.event_latency_p50_ms, s.event_latency_p99_ms = percentiles(self._evlat)
        s.cnn_latency_p50_ms, s.cnn_latency_p99_ms = percentiles(self._cnn_lat)
        (s.cnn_compute_p50_ms,) = percentiles(self._cnn_ms, (50,))
        if s.events_dropped:
            s.notes.append(f"dropped {s.events_dropped} events: the filter fell more than "
                           f"{self.config.max_lag_epochs:g} epochs behind (--max-lag-epochs)")


__all__ = ["LiveConfig", "LiveRuntime", "LiveSummary", "output_source", "self_velocity"]
