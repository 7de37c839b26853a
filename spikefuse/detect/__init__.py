"""The frame pipeline's detectors: a torchvision zoo (:mod:`.zoo`) and frame data (:mod:`.data`).

The data module (:mod:`spikefuse.detect.data`) imports Lightning and is not imported here.
"""

from spikefuse.detect.zoo import (
    DETECTOR_NAMES,
    TinyBackbone,
    build_detector,
    count_parameters,
    load_detector,
    save_detector,
)

__all__ = ["DETECTOR_NAMES", "TinyBackbone", "build_detector", "count_parameters",
           "load_detector", "save_detector"]
