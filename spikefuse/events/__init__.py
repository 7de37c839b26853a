"""Events: the one event dtype, epochs, sample-and-hold series, recordings and their formats."""

from spikefuse.events.emulate import (
    DvsConfig,
    DvsEmulator,
    FrameDifferenceConfig,
    frame_difference_events,
)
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
from spikefuse.events.labels import DroneVideoInfo, read_drone_index, read_drone_labels
from spikefuse.events.readers import open_recording
from spikefuse.events.recording import (
    ArrayEventSource,
    CameraIntrinsics,
    EventSource,
    GroundTruth,
    ImuData,
    Recording,
    TargetState,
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
    "DvsConfig",
    "DvsEmulator",
    "FrameDifferenceConfig",
    "frame_difference_events",
    "DroneVideoInfo",
    "read_drone_index",
    "read_drone_labels",
    "video_to_recording",
]


def __getattr__(name):
    # video_to_recording pulls in OpenCV; import it only when asked for.
    if name == "video_to_recording":
        from spikefuse.events.video import video_to_recording

        return video_to_recording
    raise AttributeError(f"module 'spikefuse.events' has no attribute {name!r}")
