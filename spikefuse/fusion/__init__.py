"""Fusion of the SNN and CNN pipelines: Algorithm 2 and the latency-true timeline."""

from spikefuse.fusion.ego import RotationHistory, rotate_pixel, rotation_from_vector
from spikefuse.fusion.timeline import (
    SCHEDULE_MODES,
    CnnSchedule,
    Detection,
    FrameSource,
    FrameTimes,
    FusionTimeline,
    OutputStream,
    TimelineStep,
    detection_to_result,
    run_timeline,
)
from spikefuse.fusion.tracker import (
    SOURCE_ANCHOR,
    SOURCE_NAMES,
    SOURCE_NONE,
    SOURCE_SNN,
    CnnResult,
    FusedOutput,
    FusionConfig,
    FusionState,
    FusionTracker,
    apply_cnn_result,
    fusion_step,
    within,
)

__all__ = ["SCHEDULE_MODES", "SOURCE_ANCHOR", "SOURCE_NAMES", "SOURCE_NONE", "SOURCE_SNN",
           "CnnResult", "CnnSchedule", "Detection", "FrameSource", "FrameTimes", "FusedOutput",
           "FusionConfig", "FusionState", "FusionTimeline", "FusionTracker", "OutputStream",
           "RotationHistory", "TimelineStep", "apply_cnn_result", "detection_to_result",
           "fusion_step", "rotate_pixel", "rotation_from_vector", "run_timeline", "within"]
