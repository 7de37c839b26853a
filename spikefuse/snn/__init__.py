"""The ego-motion filter (the SNN): settings, reference, streaming runner, calibration.

- :mod:`~spikefuse.snn.config` — :class:`FilterConfig`, :class:`FilterOutput` and the shared
  maths (bins, inhibition, centres) every implementation uses;
- :mod:`~spikefuse.snn.reference` — :func:`algorithm1`, the frame-based numpy reference;
- :mod:`~spikefuse.snn.streaming` — :class:`StreamingFilter`, the fast event-driven runner;
- :mod:`~spikefuse.snn.calibrate` — :func:`calibrate`, the inhibition tables from prey-free data;
- :mod:`~spikefuse.snn.defaults` — the chase's settings from stated rules
  (:func:`~spikefuse.snn.defaults.chase_filter_config`) and its ``found`` rule
  (:func:`~spikefuse.snn.defaults.snn_found`);
- :mod:`~spikefuse.snn.synthetic` — synthetic ego-motion scenes;
- :mod:`~spikefuse.snn.viz` — pictures of the layers;
- :mod:`~spikefuse.snn.module` — :class:`EgoMotionFilter`, the torch module (imported on first
  use of the name, so ``import spikefuse.snn`` does not import torch).
"""

from spikefuse.snn.calibrate import calibrate
from spikefuse.snn.config import (
    FilterConfig,
    FilterOutput,
    bin_centers,
    depth_bins,
    depth_inhibition,
    velocity_bin,
    velocity_inhibition,
)
from spikefuse.snn.reference import algorithm1, counts_from_events
from spikefuse.snn.streaming import StreamingFilter

__all__ = [
    "EgoMotionFilter",
    "FilterConfig",
    "FilterOutput",
    "StreamingFilter",
    "algorithm1",
    "bin_centers",
    "calibrate",
    "counts_from_events",
    "depth_bins",
    "depth_inhibition",
    "velocity_bin",
    "velocity_inhibition",
]


def __getattr__(name):
    if name == "EgoMotionFilter":
        from spikefuse.snn.module import EgoMotionFilter

        return EgoMotionFilter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
