"""The :class:`Recording`: an event stream with its slow streams, labels and camera.

Events may live in memory (:class:`ArrayEventSource`) or on disk (the HDF5 reader's source),
behind the same small :class:`EventSource` interface, so a long recording streams epoch by epoch
in bounded memory.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from spikefuse.events.epochs import Epoch, slice_time
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import (
    DEFAULT_EPOCH_US,
    as_events,
    check_sensor_size,
    validate_events,
)


@runtime_checkable
class EventSource(Protocol):
    """What a recording's event stream offers, in memory or on disk."""

    @property
    def num_events(self) -> int: ...

    @property
    def t_first_us(self) -> int | None: ...

    @property
    def t_last_us(self) -> int | None: ...

    def read_time(self, t0_us: int, t1_us: int) -> np.ndarray:
        """Events with ``t0_us ≤ t < t1_us``."""
        ...

    def read_all(self) -> np.ndarray:
        """Every event, in memory."""
        ...

    def iter_epochs(
        self,
        epoch_us: int = DEFAULT_EPOCH_US,
        t_start_us: int | None = None,
        t_end_us: int | None = None,
    ) -> Iterator[Epoch]: ...


class ArrayEventSource:
    """An in-memory event stream; slices are views.

    Args:
        events: structured event array; validated (sorted, dtype) on construction.
        sensor_size: ``(W, H)`` for the coordinate check, or ``None``.
    """

    def __init__(self, events: np.ndarray, sensor_size: tuple[int, int] | None = None):
        self._events = validate_events(as_events(events), sensor_size)

    @property
    def num_events(self) -> int:
        return int(self._events.size)

    @property
    def t_first_us(self) -> int | None:
        return int(self._events["t"][0]) if self._events.size else None

    @property
    def t_last_us(self) -> int | None:
        return int(self._events["t"][-1]) if self._events.size else None

    def read_time(self, t0_us: int, t1_us: int) -> np.ndarray:
        return slice_time(self._events, t0_us, t1_us)

    def read_all(self) -> np.ndarray:
        return self._events

    def iter_epochs(self, epoch_us=DEFAULT_EPOCH_US, t_start_us=None, t_end_us=None):
        from spikefuse.events.epochs import iter_epochs

        return iter_epochs(self._events, epoch_us, t_start_us, t_end_us)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the event sensor (px).

    Attributes:
        fx, fy: focal lengths in px.
        cx, cy: principal point in px.
        width, height: image size in px.
        distortion: lens distortion coefficients (OpenCV order), empty when none.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = ()

    def __post_init__(self):
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"CameraIntrinsics.{name} must be a positive focal length in px")
        check_sensor_size((self.width, self.height))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
        """Square-pixel pinhole with horizontal field of view ``hfov_deg`` (degrees)."""
        if not 0 < hfov_deg < 180:
            raise ValueError(f"hfov_deg must be in (0, 180); got {hfov_deg}")
        f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(f, f, (width - 1) / 2, (height - 1) / 2, int(width), int(height))


@dataclass(frozen=True, eq=False)
class ImuData:
    """IMU readings in the IMU's own axes.

    Attributes:
        t_us: times in µs, shape ``(N,)``, non-decreasing.
        gyro: angular rate in rad/s, shape ``(N, 3)``.
        accel: linear acceleration in m/s², shape ``(N, 3)``, or ``None``.
    """

    t_us: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray | None = None

    def __post_init__(self):
        raw = np.asarray(self.t_us)
        if raw.dtype.kind == "f" and not bool(np.all(np.isfinite(raw) & (raw == np.round(raw)))):
            raise ValueError("imu: t_us must be whole µs (got fractional or non-finite times)")
        t = raw.astype(np.int64)
        gyro = np.asarray(self.gyro, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise ValueError("imu: t_us must be a non-empty 1-D array")
        if gyro.shape != (t.size, 3):
            raise ValueError(f"imu: gyro must have shape ({t.size}, 3); got {gyro.shape}")
        if np.any(np.diff(t) < 0):
            raise ValueError("imu: timestamps decrease")
        object.__setattr__(self, "t_us", t)
        object.__setattr__(self, "gyro", gyro)
        if self.accel is not None:
            accel = np.asarray(self.accel, dtype=np.float64)
            if accel.shape != (t.size, 3):
                raise ValueError(f"imu: accel must have shape ({t.size}, 3); got {accel.shape}")
            object.__setattr__(self, "accel", accel)

    def __len__(self) -> int:
        return int(self.t_us.size)

    @property
    def rate_hz(self) -> float:
        """Mean sample rate (Hz); NaN with fewer than two readings."""
        if self.t_us.size < 2 or self.t_us[-1] == self.t_us[0]:
            return float("nan")
        return (self.t_us.size - 1) / ((self.t_us[-1] - self.t_us[0]) * 1e-6)


class TargetState(NamedTuple):
    """Ground truth at one instant: centre ``(x, y)`` px, box ``(x, y, w, h)`` px (top-left
    corner), visibility, distance in m (NaN when unknown)."""

    center: np.ndarray
    box: np.ndarray
    visible: bool
    distance_m: float


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Target ground truth at increasing times (per frame or per epoch), sampled and held.

    Attributes:
        t_us: times in µs, shape ``(N,)``.
        center: target centre ``(x, y)`` in px, shape ``(N, 2)``; NaN where not visible.
        box: ``(x, y, w, h)`` in px, top-left corner, shape ``(N, 4)``; NaN where not visible.
        visible: target in view, shape ``(N,)`` bool.
        distance_m: camera–target distance in m, shape ``(N,)``; NaN when unknown.
        labelled_until_us: end (µs, exclusive) of the labelled span, for labels that stop before
            the recording does (the drone-video CSVs); ``None`` means labelled throughout. Past
            it, :meth:`is_labelled` is false and the held sample says nothing about the target.
    """

    t_us: np.ndarray
    center: np.ndarray
    box: np.ndarray
    visible: np.ndarray
    distance_m: np.ndarray | None = None
    labelled_until_us: int | None = None

    def __post_init__(self):
        t = np.asarray(self.t_us, dtype=np.int64)
        n = t.size
        center = np.asarray(self.center, dtype=np.float64).reshape(n, 2)
        box = np.asarray(self.box, dtype=np.float64).reshape(n, 4)
        visible = np.asarray(self.visible, dtype=bool).reshape(n)
        dist = (
            np.full(n, np.nan)
            if self.distance_m is None
            else np.asarray(self.distance_m, dtype=np.float64).reshape(n)
        )
        if n == 0:
            raise ValueError("ground truth needs at least one sample")
        if np.any(np.diff(t) < 0):
            raise ValueError("ground truth timestamps decrease")
        for name, arr in (("t_us", t), ("center", center), ("box", box), ("visible", visible)):
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "distance_m", dist)

    def __len__(self) -> int:
        return int(self.t_us.size)

    @classmethod
    def from_boxes(cls, t_us, box, visible, distance_m=None,
                   labelled_until_us: int | None = None) -> GroundTruth:
        """Builds ground truth from ``(x, y, w, h)`` boxes; centres are the box centres."""
        box = np.asarray(box, dtype=np.float64).reshape(-1, 4)
        center = box[:, :2] + box[:, 2:] / 2
        return cls(t_us, center, box, visible, distance_m, labelled_until_us)

    def is_labelled(self, t_us) -> bool | np.ndarray:
        """Whether ``t_us`` (scalar or array, µs) lies in the labelled span."""
        if self.labelled_until_us is None:
            return True if np.ndim(t_us) == 0 else np.ones(np.shape(t_us), dtype=bool)
        return np.asarray(t_us) < self.labelled_until_us if np.ndim(t_us) else \
            bool(t_us < self.labelled_until_us)

    def at(self, t_us: int) -> TargetState:
        """The ground truth held at ``t_us`` (latest at or before it, else the first)."""
        i = max(int(np.searchsorted(self.t_us, t_us, side="right")) - 1, 0)
        return TargetState(self.center[i], self.box[i], bool(self.visible[i]),
                           float(self.distance_m[i]))


@dataclass(eq=False)
class Recording:
    """An event recording with its optional companion streams.

    Attributes:
        events: the event stream (an :class:`EventSource`; a numpy event array is wrapped).
        sensor_size: ``(W, H)`` of the event sensor in px.
        imu: gyroscope/accelerometer readings, or ``None``.
        self_velocity: ``(v_h, v_v)`` in px/s per reading, shape ``(N, 2)``, or ``None``.
        linear_velocity: the camera's own linear velocity ``(T_x, T_y, T_z)`` in m/s, camera
            axes (x right, y down, z forward), per reading, shape ``(N, 3)`` — as the flight
            controller knows it (e.g. at the IMU rate) — or ``None`` (files without it).
            Keyword-only.
        depth: depth maps in m, shape ``(N, H, W)``, aligned to the event sensor, or ``None``.
        frames: RGB frames, uint8 ``(N, H_f, W_f, 3)`` — a numpy array or a lazy array-like
            (an h5py dataset, :class:`~spikefuse.events.video.VideoFrames`) — or ``None``.
        ground_truth: target ground truth, or ``None``.
        intrinsics: event-camera intrinsics, or ``None``.
        provenance: free-form strings: source file, device, generator, seed, licence …
    """

    events: Any
    sensor_size: tuple[int, int]
    imu: ImuData | None = None
    self_velocity: SampleHoldSeries | None = None
    linear_velocity: SampleHoldSeries | None = field(default=None, kw_only=True)
    depth: SampleHoldSeries | None = None
    frames: SampleHoldSeries | None = None
    ground_truth: GroundTruth | None = None
    intrinsics: CameraIntrinsics | None = None
    provenance: dict[str, str] = field(default_factory=dict)
    closer: Callable[[], None] | None = field(default=None, repr=False)

    def __post_init__(self):
        self.sensor_size = check_sensor_size(self.sensor_size)
        if isinstance(self.events, np.ndarray):
            self.events = ArrayEventSource(self.events, self.sensor_size)
        elif not isinstance(self.events, EventSource):
            raise ValueError(
                f"Recording.events must be an event array or EventSource; got "
                f"{type(self.events).__name__}"
            )
        width, height = self.sensor_size
        if self.depth is not None:
            shape = tuple(np.shape(self.depth.values)[1:])
            if shape != (height, width):
                raise ValueError(
                    f"depth maps have shape {shape}; they must be aligned to the event sensor "
                    f"{(height, width)} (H, W)"
                )
        if self.self_velocity is not None:
            shape = tuple(np.shape(self.self_velocity.values)[1:])
            if shape != (2,):
                raise ValueError(f"self_velocity readings must be (v_h, v_v); got shape {shape}")
        if self.linear_velocity is not None:
            if not isinstance(self.linear_velocity, SampleHoldSeries):
                raise ValueError(f"linear_velocity must be a SampleHoldSeries; got "
                                 f"{type(self.linear_velocity).__name__}")
            shape = tuple(np.shape(self.linear_velocity.values)[1:])
            if shape != (3,):
                raise ValueError(f"linear_velocity readings must be (T_x, T_y, T_z) m/s; got "
                                 f"shape {shape}")
        if self.frames is not None:
            shape = tuple(np.shape(self.frames.values)[1:])
            if len(shape) != 3 or shape[2] != 3:
                raise ValueError(f"frames must be RGB (N, H, W, 3); got per-frame shape {shape}")
        k = self.intrinsics
        if k is not None and (k.width, k.height) != (width, height):
            raise ValueError(f"the intrinsics are for a {k.width}×{k.height} sensor; the events' "
                             f"is {width}×{height} (the gyro's self-velocity would be mis-scaled)")

    @property
    def num_events(self) -> int:
        return self.events.num_events

    @property
    def t_start_us(self) -> int | None:
        """Earliest time of any stream (µs), ``None`` when the recording holds nothing."""
        starts = [self.events.t_first_us] + [
            int(s.t_us[0]) for s in self._timed_streams() if s is not None
        ]
        starts = [s for s in starts if s is not None]
        return min(starts) if starts else None

    @property
    def t_end_us(self) -> int | None:
        """Latest time of any stream (µs)."""
        ends = [self.events.t_last_us] + [
            int(s.t_us[-1]) for s in self._timed_streams() if s is not None
        ]
        ends = [e for e in ends if e is not None]
        return max(ends) if ends else None

    @property
    def duration_us(self) -> int:
        if self.t_start_us is None:
            return 0
        return self.t_end_us - self.t_start_us

    def _timed_streams(self):
        return (self.imu, self.self_velocity, self.linear_velocity, self.depth, self.frames,
                self.ground_truth)

    def streams(self) -> list[str]:
        """Names of the streams present, in a fixed order."""
        names = ["events"]
        for name in ("imu", "self_velocity", "linear_velocity", "depth", "frames",
                     "ground_truth", "intrinsics"):
            if getattr(self, name) is not None:
                names.append(name)
        return names

    def iter_epochs(
        self,
        epoch_us: int = DEFAULT_EPOCH_US,
        t_start_us: int | None = None,
        t_end_us: int | None = None,
    ) -> Iterator[Epoch]:
        """Epochs of events from the recording start (every stream considered) to its end."""
        if t_start_us is None:
            t_start_us = self.t_start_us
        if t_end_us is None:
            t_end_us = self.t_end_us
        if t_start_us is None or t_end_us is None:
            return iter(())
        return self.events.iter_epochs(epoch_us, t_start_us, t_end_us)

    def summary(self) -> dict[str, Any]:
        """Facts for ``spikefuse inspect``: duration, counts, rates, streams."""
        dur = self.duration_us
        out: dict[str, Any] = {
            "sensor_size": list(self.sensor_size),
            "duration_s": dur * 1e-6,
            "events": self.num_events,
            "event_rate_per_s": self.num_events / (dur * 1e-6) if dur > 0 else float("nan"),
            "streams": self.streams(),
        }
        if self.imu is not None:
            out["imu_samples"] = len(self.imu)
            out["imu_rate_hz"] = self.imu.rate_hz
            out["gyro_max_abs_rad_s"] = float(np.abs(self.imu.gyro).max())
        for name in ("self_velocity", "linear_velocity", "depth", "frames", "ground_truth"):
            s = getattr(self, name)
            if s is not None:
                out[f"{name}_samples"] = len(s)
        if self.frames is not None:
            out["frame_size"] = list(np.shape(self.frames.values)[1:3][::-1])
        if self.intrinsics is not None:
            out["intrinsics"] = {
                k: getattr(self.intrinsics, k) for k in ("fx", "fy", "cx", "cy")
            }
        if self.provenance:
            out["provenance"] = dict(self.provenance)
        return out

    def close(self) -> None:
        """Releases any open file behind the streams."""
        if self.closer is not None:
            self.closer()
            self.closer = None

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
