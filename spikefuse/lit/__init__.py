"""Lightning systems and data modules of spikefuse."""

from spikefuse.detect.data import DroneVideoDataModule
from spikefuse.lit.detector import DetectorModule, DroneFrameMetrics

__all__ = ["DetectorModule", "DroneFrameMetrics", "DroneVideoDataModule"]
