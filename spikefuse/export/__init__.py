"""Deployment: ONNX graphs, the HLS kernel's tables and golden vectors, NIR.

- :mod:`~spikefuse.export.onnx` — :func:`to_onnx` (the filter, dynamic batch),
  :func:`detector_to_onnx` (a zoo detector), onnxruntime sessions;
- :mod:`~spikefuse.export.fixed_point` — :func:`quantize_filter` (learned → fixed point, with
  the error), :func:`fixed_point_epoch` (the kernel's integer arithmetic in numpy);
- :mod:`~spikefuse.export.hls` — :func:`to_hls` (``sf_params.h``, golden vectors), building and
  running the g++ C-simulation of ``hls/``;
- :mod:`~spikefuse.export.golden` — epoch sources and the golden vector formats;
- :mod:`~spikefuse.export.estimate` — cycle and memory estimates of the kernel;
- :mod:`~spikefuse.export.nir` — :func:`to_nir` and a numpy NIR interpreter (needs ``nir``).

Names are imported on first use, so ``import spikefuse.export`` pulls in neither torch nor nir.
"""

from __future__ import annotations

import importlib

_NAMES = {
    "to_onnx": "onnx",
    "detector_to_onnx": "onnx",
    "ExportableFilter": "onnx",
    "session": "onnx",
    "run_filter_session": "onnx",
    "run_detector_session": "onnx",
    "QuantizedFilter": "fixed_point",
    "quantize_filter": "fixed_point",
    "choose_frac_bits": "fixed_point",
    "fixed_point_epoch": "fixed_point",
    "membrane_error_bound": "fixed_point",
    "to_hls": "hls",
    "HlsExport": "hls",
    "HlsGeometry": "hls",
    "geometry": "hls",
    "build_csim": "hls",
    "run_csim": "hls",
    "GoldenEpoch": "golden",
    "FusionStep": "golden",
    "random_epochs": "golden",
    "synthetic_epochs": "golden",
    "sim_epochs": "golden",
    "write_filter_vectors": "golden",
    "write_fusion_vectors": "golden",
    "estimate_cycles": "estimate",
    "to_nir": "nir",
    "read_nir": "nir",
    "run_nir": "nir",
}

__all__ = sorted(_NAMES)


def __getattr__(name):
    if name in _NAMES:
        module = importlib.import_module(f"spikefuse.export.{_NAMES[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
