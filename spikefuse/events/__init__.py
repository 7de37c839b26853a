"""Events: the one event dtype, epochs, sample-and-hold series, recordings and their formats."""

from spikefuse.events.epochs import (
    CountFrameBuffer,
    Epoch,
    count_frame,
    count_frames,
    epoch_edges,
    iter_epochs,
    slice_time,
)
from spikefuse.events.imu import ImuToCamera, self_velocity_from_gyro, self_velocity_series
from spikefuse.events.recording import (
    ArrayEventSource,
    CameraIntrinsics,
    EventSource,
    GroundTruth,
    ImuData,
    Recording,
    TargetState,
    open_recording,
)
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import (
    DEFAULT_EPOCH_US,
    EVENT_DTYPE,
    EVENT_FIELDS,
    as_events,
    check_sensor_size,
    empty_events,
    make_events,
    validate_events,
)

__all__ = [
    "DEFAULT_EPOCH_US",
    "EVENT_DTYPE",
    "EVENT_FIELDS",
    "ArrayEventSource",
    "CameraIntrinsics",
    "CountFrameBuffer",
    "Epoch",
    "EventSource",
    "GroundTruth",
    "ImuData",
    "ImuToCamera",
    "Recording",
    "SampleHoldSeries",
    "TargetState",
    "as_events",
    "check_sensor_size",
    "count_frame",
    "count_frames",
    "empty_events",
    "epoch_edges",
    "iter_epochs",
    "make_events",
    "open_recording",
    "self_velocity_from_gyro",
    "self_velocity_series",
    "slice_time",
    "validate_events",
]
