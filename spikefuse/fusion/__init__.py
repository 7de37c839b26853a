"""Fusion of the SNN and CNN pipelines: Algorithm 2 and the latency-true timeline."""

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

__all__ = ["SOURCE_ANCHOR", "SOURCE_NAMES", "SOURCE_NONE", "SOURCE_SNN", "CnnResult",
           "FusedOutput", "FusionConfig", "FusionState", "FusionTracker", "apply_cnn_result",
           "fusion_step", "within"]
