"""Offline tracking of a recording or video: SNN-only, CNN-only and fused streams, scored.

:func:`track_recording` runs the :class:`~spikefuse.snn.StreamingFilter` over every epoch
(timing each epoch on this host), then two timelines over the same SNN outputs and frames:

- the **fused system**: the CNN on its schedule (default adaptive with the on-demand trigger),
  Algorithm 2 once per epoch — its ``"snn"`` and ``"fused"`` streams are reported;
- the **CNN-only system**: the same CNN at its maximum rate (``max_rate``), its ``"cnn"``
  stream reported as CNN-only.

The detector runs only on the frames the engines pick, each frame at most once (a cache is
shared by both timelines). Latencies are simulated on one clock: the CNN's is given or
measured on this host, the SNN's is the measured median per-epoch processing time unless given.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from spikefuse.events.imu import ImuToCamera
from spikefuse.events.recording import Recording
from spikefuse.fusion.timeline import CnnSchedule, Detection, FusionTimeline, run_timeline
from spikefuse.fusion.tracker import FusionConfig, is_real_number, is_whole_number
from spikefuse.metrics import StreamReport, report_stream
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.defaults import FilterPreset
from spikefuse.snn.streaming import StreamingFilter


@dataclass(frozen=True)
class SnnRun:
    """The filter's outputs over a recording.

    Attributes:
        epoch_end_us: epoch ends, µs ``(N,)``.
        found: ``(N,)`` bool.
        position: ``(N, 2)`` px.
        epoch_ms: measured processing time per epoch on this host, ms ``(N,)``.
    """

    epoch_end_us: np.ndarray
    found: np.ndarray
    position: np.ndarray
    epoch_ms: np.ndarray


def _bar(total, desc: str, unit: str, show: bool):
    """A tqdm bar on stderr (disabled unless ``show``)."""
    import sys

    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not show,
                dynamic_ncols=True, mininterval=0.5, delay=0.5, leave=False)


def _epoch_count(recording: Recording, epoch_us: int, max_epochs: int | None) -> int | None:
    t0, t1 = recording.events.t_first_us, recording.events.t_last_us
    if t0 is None or t1 is None:
        return None
    n = (int(t1) - int(t0)) // int(epoch_us) + 1
    return n if max_epochs is None else min(n, max_epochs)


def run_filter(recording: Recording, cfg: FilterConfig | FilterPreset,
               max_epochs: int | None = None, progress: bool = False) -> SnnRun:
    """Runs the streaming filter over a recording, timing each epoch.

    Args:
        recording: the recording (sensor size must match the settings).
        cfg: the filter settings (``epoch_us`` is the epoch), or a
            :class:`~spikefuse.snn.defaults.FilterPreset` whose ``found`` rule then decides
            ``found``.
        max_epochs: stop after this many epochs.
        progress: show a progress bar (epochs) on stderr.

    Returns:
        The :class:`SnnRun`.
    """
    preset = as_preset(cfg)
    filt = StreamingFilter(preset.config)
    filt.warm_up()
    ends, found, pos, ms = [], [], [], []
    it = filt.run(recording)
    bar = _bar(_epoch_count(recording, preset.config.epoch_us, max_epochs), "filter", "epoch",
               progress)
    t0 = time.perf_counter()
    for t_end, out in it:
        t1 = time.perf_counter()
        bar.update(1)
        ends.append(t_end)
        found.append(preset.found(out))
        pos.append((float(out.position[0]), float(out.position[1])))
        ms.append((t1 - t0) * 1e3)
        if max_epochs is not None and len(ends) >= max_epochs:
            break
        t0 = time.perf_counter()
    bar.close()
    return SnnRun(np.asarray(ends, dtype=np.int64), np.asarray(found, dtype=bool),
                  np.asarray(pos, dtype=np.float64).reshape(-1, 2),
                  np.asarray(ms, dtype=np.float64))


class CachedFrameDetector:
    """Runs a frame detector on a recording's frames by index, once per frame.

    Args:
        recording: the recording with ``frames`` (a sample-and-hold series of RGB frames).
        detect: ``detect(rgb uint8 (H, W, 3)) -> Detection``.
    """

    def __init__(self, recording: Recording, detect: Callable[[np.ndarray], Detection]) -> None:
        if recording.frames is None:
            raise ValueError("the recording has no RGB frames for the CNN")
        self.frames = recording.frames
        self.detect = detect
        self.cache: dict[int, Detection] = {}
        self.busy_s = 0.0

    @property
    def frame_t_us(self) -> np.ndarray:
        """Capture times of the frames, µs."""
        return np.asarray(self.frames.t_us, dtype=np.int64)

    def __call__(self, index: int) -> Detection:
        i = int(index)
        if i not in self.cache:
            rgb = np.asarray(self.frames.values[i])
            t0 = time.perf_counter()
            self.cache[i] = self.detect(rgb)
            self.busy_s += time.perf_counter() - t0
        return self.cache[i]


class _Counted:
    """A cached detector that advances a progress bar on each new frame it detects."""

    def __init__(self, detect: Callable[[int], Detection], bar) -> None:
        self.detect, self.bar, self.seen = detect, bar, set()

    def __call__(self, index: int) -> Detection:
        if int(index) not in self.seen:
            self.seen.add(int(index))
            self.bar.update(1)
        return self.detect(index)


@dataclass(frozen=True)
class TrackResult:
    """Everything :func:`track_recording` produced.

    Attributes:
        snn: the filter's outputs.
        fused_timeline: the fused system's timeline (``streams["snn"]``, ``["fused"]``,
            its own ``["cnn"]`` on the fused schedule, ``cnn_runs``).
        cnn_timeline: the CNN-only system's timeline (``streams["cnn"]``).
        reports: ``{"snn", "cnn", "fused"}`` → :class:`~spikefuse.metrics.StreamReport`
            (``None`` without ground truth).
        cnn_latency_us: the CNN latency used.
        snn_latency_us: the SNN latency used.
        duration_us: the span of the epochs.
    """

    snn: SnnRun
    fused_timeline: FusionTimeline
    cnn_timeline: FusionTimeline
    reports: dict[str, StreamReport] | None
    cnn_latency_us: int
    snn_latency_us: int
    duration_us: int

    def streams(self) -> dict[str, Any]:
        """The three reported streams: SNN-only, CNN-only (max rate), fused."""
        return {"snn": self.fused_timeline.streams["snn"],
                "cnn": self.cnn_timeline.streams["cnn"],
                "fused": self.fused_timeline.streams["fused"]}


def missing_rotation_inputs(recording: Recording) -> str | None:
    """What following the camera's rotation lacks in ``recording``: ``"no gyro"``,
    ``"no intrinsics"``, or ``None`` when it has both."""
    if recording.imu is None or len(recording.imu.t_us) == 0:
        return "no gyro"
    return "no intrinsics" if recording.intrinsics is None else None


def _whole_at_least(v, low: int) -> bool:
    return is_whole_number(v) and v >= low


def as_preset(filter_config: FilterConfig | FilterPreset) -> FilterPreset:
    """``filter_config`` as a :class:`~spikefuse.snn.defaults.FilterPreset` (a bare
    :class:`~spikefuse.snn.config.FilterConfig` keeps the filter's own ``found``).

    Raises:
        ValueError: when it is neither.
    """
    if isinstance(filter_config, FilterPreset):
        return filter_config
    if isinstance(filter_config, FilterConfig):
        return FilterPreset("config", filter_config, None)
    raise ValueError(f"filter_config must be a FilterConfig or a FilterPreset; got "
                     f"{type(filter_config).__name__}")


def track_recording(
    recording: Recording,
    filter_config: FilterConfig | FilterPreset,
    detect: Callable[[np.ndarray], Detection],
    cnn_latency_us: int,
    fusion: FusionConfig | None = None,
    schedule: CnnSchedule | None = None,
    snn_latency_us: int | None = None,
    radius_px: float = 50.0,
    max_epochs: int | None = None,
    detect_by_index: bool = False,
    follow_rotation: bool = False,
    imu_to_camera: ImuToCamera | None = None,
    progress: bool = False,
) -> TrackResult:
    """Runs and scores the three pipelines on one recording (module notes).

    Args:
        recording: events, frames and (for scores) ground truth.
        filter_config: the filter (its sensor must match the recording): a
            :class:`~spikefuse.snn.defaults.FilterPreset` (e.g.
            ``filter_preset("rules", W, H)``, the commands' default), whose rule decides
            ``found``, or a bare :class:`~spikefuse.snn.config.FilterConfig` (the filter's own
            ``found``).
        detect: the CNN on one RGB frame.
        cnn_latency_us: CNN latency per inference, µs (> 0).
        fusion: Algorithm 2's settings.
        schedule: the fused system's CNN schedule.
        snn_latency_us: SNN latency per epoch, µs; ``None``: the measured median.
        radius_px: accuracy radius, px.
        max_epochs: stop after this many epochs.
        detect_by_index: ``detect`` takes a frame index of ``recording.frames`` instead of
            the frame (e.g. a caller's own cache of detections); it is called at most once
            per frame either way.
        follow_rotation: the fused system moves the CNN's positions with the camera's rotation
            since their frame (:class:`~spikefuse.fusion.FusionTimeline`'s ``intrinsics``),
            from the recording's gyro held at each epoch's start; needs ``recording.imu`` and
            ``recording.intrinsics``. The CNN-only stream is unchanged.
        imu_to_camera: the IMU's axes in the camera frame, for ``follow_rotation`` only
            (default: aligned; the filter's self-velocity uses the recording's own).
        progress: show progress bars on stderr (the filter's epochs, the CNN's frames).

    Returns:
        The :class:`TrackResult`.
    """
    # every input checked before the filter and the CNN run
    if not _whole_at_least(cnn_latency_us, 1):
        raise ValueError(f"cnn_latency_us must be a whole number of µs ≥ 1; got "
                         f"{cnn_latency_us!r}")
    if snn_latency_us is not None and not _whole_at_least(snn_latency_us, 0):
        raise ValueError(f"snn_latency_us must be a whole number of µs ≥ 0 or None; got "
                         f"{snn_latency_us!r}")
    if not (is_real_number(radius_px) and math.isfinite(radius_px) and radius_px > 0):
        raise ValueError(f"radius_px must be a finite number > 0; got {radius_px!r}")
    if max_epochs is not None and not _whole_at_least(max_epochs, 1):
        raise ValueError(f"max_epochs must be ≥ 1 or None; got {max_epochs!r}")
    if recording.frames is None:
        raise ValueError("the recording has no RGB frames for the CNN")
    if imu_to_camera is not None and not (follow_rotation
                                          and isinstance(imu_to_camera, ImuToCamera)):
        raise ValueError("imu_to_camera (an ImuToCamera) is used only with follow_rotation; "
                         f"got {type(imu_to_camera).__name__} with follow_rotation="
                         f"{follow_rotation}")
    missing = missing_rotation_inputs(recording) if follow_rotation else None
    if missing is not None:
        raise ValueError("following the camera's rotation needs the recording's gyro and "
                         f"intrinsics; it has {missing}"
                         + (" (give a field of view)" if missing == "no intrinsics" else ""))
    filter_config = as_preset(filter_config)
    snn = run_filter(recording, filter_config, max_epochs, progress=progress)
    if snn.epoch_end_us.size == 0:
        raise ValueError("the recording holds no epoch of events")
    if snn_latency_us is None:
        snn_latency_us = int(round(float(np.median(snn.epoch_ms)) * 1000))
    if detect_by_index:
        answers: dict[int, Detection] = {}

        def cached(i: int) -> Detection:
            if int(i) not in answers:
                answers[int(i)] = detect(int(i))
            return answers[int(i)]
    else:
        cached = CachedFrameDetector(recording, detect)
    frames = np.asarray(recording.frames.t_us, dtype=np.int64)
    if progress:
        cached = _Counted(cached, _bar(len(frames), "detect", "frame", True))
    start = int(snn.epoch_end_us[0]) - int(filter_config.config.epoch_us)
    common = dict(snn_latency_us=int(snn_latency_us), start_us=start)
    rotation = {}
    if follow_rotation:
        imu = recording.imu
        mapping = np.asarray((imu_to_camera or ImuToCamera()).rotation)
        starts = snn.epoch_end_us - int(filter_config.config.epoch_us)
        held = np.clip(np.searchsorted(imu.t_us, starts, side="right") - 1, 0, None)
        rotation = {"omega_cam_rad_s": np.asarray(imu.gyro, dtype=np.float64)[held] @ mapping.T,
                    "intrinsics": recording.intrinsics}
    fused_tl = run_timeline(snn.epoch_end_us, snn.found, snn.position, frames, cached,
                            int(cnn_latency_us), fusion, schedule, **common, **rotation)
    cnn_tl = run_timeline(snn.epoch_end_us, snn.found, snn.position, frames, cached,
                          int(cnn_latency_us), fusion,
                          CnnSchedule(mode="max_rate", trigger_on_suspicion=False), **common)
    if progress:
        cached.bar.close()
    duration = int(snn.epoch_end_us[-1] - start)
    reports = None
    truth = recording.ground_truth
    if truth is not None and len(truth):
        streams = {"snn": fused_tl.streams["snn"], "cnn": cnn_tl.streams["cnn"],
                   "fused": fused_tl.streams["fused"]}
        reports = {}
        for name, stream in streams.items():
            a = stream.arrays()
            reports[name] = report_stream(name, a["t_us"], a["position"], a["found"],
                                          a["latency_us"], truth, radius_px, duration)
    return TrackResult(snn, fused_tl, cnn_tl, reports, int(cnn_latency_us), int(snn_latency_us),
                       duration)


__all__ = ["CachedFrameDetector", "SnnRun", "TrackResult", "missing_rotation_inputs",
           "run_filter", "track_recording"]
