"""Lightning systems and data modules of spikefuse."""

from spikefuse.detect.data import DroneVideoDataModule
from spikefuse.lit.detector import DetectorModule, DroneFrameMetrics
from spikefuse.lit.filter import FilterModule, LocalizationCounts
from spikefuse.lit.joint import SpikeFuseModule
from spikefuse.lit.recording_data import RecordingDataModule, RecordingEpochs
from spikefuse.lit.verifier import CropDataset, VerifierModule

__all__ = ["CropDataset", "DetectorModule", "DroneFrameMetrics", "DroneVideoDataModule",
           "FilterModule", "LocalizationCounts", "RecordingDataModule", "RecordingEpochs",
           "SpikeFuseModule", "VerifierModule"]
