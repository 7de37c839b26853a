"""ONNX export of the ego-motion filter and of a zoo detector, and onnxruntime sessions for them.

**Filter** (:func:`to_onnx`). The exported graph is :class:`EgoMotionFilter`'s own ``forward``
(the same tensor operations in the same order), traced by PyTorch's TorchScript-based exporter
(``dynamo=False``; the dynamo exporter needs ``onnxscript``, which is not a dependency), with
three differences that do not change the function:

- the input checks (which raise ``ValueError`` on bad shapes, negative counts or NaN velocity)
  are data-dependent Python control flow and are left out: the graph trusts its inputs;
- the learnable constraints are resolved at export time: the graph holds the *effective* span
  kernels (``max(raw, 0)``), tables (``cummax`` of the raw entries — ONNX has no ``CumMax``) and
  ``θ`` as constants;
- the spike is the plain strict Heaviside ``float(U − θ > 0)``, the forward pass of every
  surrogate (the surrogate only changes gradients, which ONNX does not carry).

Inputs (batch axis ``B`` dynamic): ``counts`` int32 ``(B, 1, H, W)`` (events per pixel in the
epoch, polarity already applied), ``velocity`` float64 ``(B, 2)`` ``(v_h, v_v)`` px/s and — unless
exported with ``depth=False`` — ``depth`` float64 ``(B, 1, H, W)`` m (0 / negative / non-finite =
unknown → bin 0, i.e. inhibition ``D[0]``; export with ``depth=False`` for the module's
``depth=None``, no depth inhibition at all). Outputs: ``position`` ``(B, 2)`` ``(x, y)`` px,
``found`` bool ``(B,)``, ``row_hist`` ``(B, n_row_bins)``, ``col_hist`` ``(B, n_col_bins)`` and,
with ``maps=True``, ``s_h``, ``s_v``, ``s3`` ``(B, 1, H, W)`` 0/1, all floating outputs in the
module's dtype (float64 by default; export ``module.float()`` for a float32 graph).

onnxruntime's CPU provider has no float64 ``Conv``, so a float64 module with
``excitation="conv"`` is refused (pass ``excitation="shift"``: the same sparse convolution as
``s`` shifted adds, bit-identical for integer weights).

Agreement (``tests/export/test_onnx.py``): with integer weights (the hard-coded filter, any
integer tables) every output of the onnxruntime session is bit-identical to the torch module's;
with learned, non-integer weights the layer-2 membranes ``U`` may differ by rounding (the
excitation is a sum of ``s`` products; with ``binarize`` every product is exact and only the
additions round), so spikes agree wherever ``|U − θ| > FLOAT64_MEMBRANE_TOL`` and the test
measures the actual difference (zero in float64 on the tested cases).

**Detector** (:func:`detector_to_onnx`). A torchvision detection model (``build_detector``)
exports *whole*, its transform (normalisation and resize) and postprocess (score threshold,
top-k, box decoding, NMS) included, for one image of a fixed size: input ``image`` float32
``(3, H, W)`` in ``[0, 1]``, outputs ``boxes`` ``(N, 4)`` ``(x0, y0, x1, y1)`` px in the input
image, ``scores`` ``(N,)``, ``labels`` int64 ``(N,)``, ``N ≤ detections_per_img`` dynamic. Tested
on ``fcos_tiny`` (random weights): boxes within :data:`DETECTOR_BOX_TOL_PX` of torch's.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from spikefuse.snn.config import FilterConfig, FilterOutput
from spikefuse.snn.module import EgoMotionFilter

DEFAULT_OPSET = 17
"""ONNX opset of both exports (torchvision detection models need ≥ 11)."""

FILTER_INPUTS = ("counts", "velocity", "depth")
"""Input names of the filter graph (``depth`` only when exported with ``depth=True``)."""

FILTER_OUTPUTS = ("position", "found", "row_hist", "col_hist", "s_h", "s_v", "s3")
"""Output names of the filter graph (the maps only with ``maps=True``), in
:class:`~spikefuse.snn.config.FilterOutput` order."""

DETECTOR_OUTPUTS = ("boxes", "scores", "labels")
"""Output names of the detector graph."""

FLOAT64_MEMBRANE_TOL = 1e-9
"""Stated tolerance on layer-2 membranes (events) between torch and onnxruntime for learned,
non-integer float64 weights: spikes must agree where ``|U − θ|`` exceeds it."""

DETECTOR_BOX_TOL_PX = 1e-2
"""Stated tolerance (px) between torch's and onnxruntime's detector boxes (float32)."""


class _Heaviside(nn.Module):
    """The strict step ``float(u > 0)`` in ``u``'s dtype — the forward pass of every surrogate."""

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        return (u > 0).to(u.dtype)


class ExportableFilter(EgoMotionFilter):
    """:class:`EgoMotionFilter` in export form: the same ``forward``, constants resolved.

    Built from a (possibly learnable, trained) module: its effective span kernels, tables and
    ``θ`` become buffers of a hard-coded filter, the tables are returned as stored (no
    ``cummax``), the spike is :class:`_Heaviside`, and the input checks only cast. Not for
    training; for tracing.

    Args:
        module: the filter to export.
        excitation: ``"shift"`` or ``"conv"``; ``None`` keeps the module's.
    """

    def __init__(self, module: EgoMotionFilter, excitation: str | None = None):
        if not isinstance(module, EgoMotionFilter):
            raise ValueError(f"to_onnx exports an EgoMotionFilter; got {type(module).__name__}")
        p = module.effective_parameters()
        device = module.span_h_raw.device
        super().__init__(module.cfg, learnable=False,
                         span_weights=(p["span_h"].cpu().numpy(), p["span_v"].cpu().numpy()),
                         surrogate=_Heaviside(), excitation=excitation or module.excitation,
                         dtype=module.dtype, device=device)
        self.threshold_raw.copy_(p["threshold"])
        self.register_buffer("velocity_table_eff", p["velocity_table"].clone())
        self.register_buffer("depth_table_eff", p["depth_table"].clone())

    @property
    def velocity_table(self) -> torch.Tensor:
        return self.velocity_table_eff

    @property
    def depth_table(self) -> torch.Tensor:
        return self.depth_table_eff

    def _check_counts(self, counts) -> torch.Tensor:
        return counts.to(dtype=self.dtype)

    def _check_velocity(self, velocity, batch: int) -> torch.Tensor:
        return velocity.to(dtype=torch.float64)

    def _check_depth(self, depth, batch: int):
        return depth


class _FilterGraph(nn.Module):
    """Tuple-returning wrapper traced by the exporter."""

    def __init__(self, filt: ExportableFilter, depth: bool, maps: bool):
        super().__init__()
        self.filt = filt
        self.with_depth = depth
        self.maps = maps

    def forward(self, counts, velocity, depth=None):
        out = self.filt(counts, velocity, depth if self.with_depth else None)
        return tuple(out) if self.maps else tuple(out[:4])


@contextlib.contextmanager
def _quiet_export() -> Iterator[None]:
    """Silences the TorchScript exporter's deprecation and tracer warnings."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _check_sensor(cfg: FilterConfig, sensor_size) -> None:
    if sensor_size is None:
        return
    try:
        w, h = (int(v) for v in sensor_size)
    except (TypeError, ValueError):
        raise ValueError(f"sensor_size must be (W, H) px; got {sensor_size!r}") from None
    if (w, h) != cfg.sensor_size:
        raise ValueError(f"sensor_size {(w, h)} (W, H) differs from the filter's "
                         f"{cfg.sensor_size}")


def to_onnx(
    filter_module: EgoMotionFilter,
    path: str | os.PathLike,
    sensor_size: tuple[int, int] | None = None,
    *,
    depth: bool = True,
    maps: bool = True,
    batch: int = 1,
    excitation: str | None = None,
    opset: int = DEFAULT_OPSET,
) -> Path:
    """Exports one epoch of the ego-motion filter to ONNX (dynamic batch axis).

    Args:
        filter_module: the filter (hard-coded or learnable; float64 or float32).
        path: the ``.onnx`` file to write (parent folders are created).
        sensor_size: ``(W, H)`` px; checked against the module's config when given (the graph
            is always built for the module's sensor).
        depth: give the graph a ``depth`` input (``False``: no depth inhibition, like
            ``depth=None`` in the module).
        maps: also output the layer maps ``s_h``, ``s_v``, ``s3``.
        batch: the batch size of the example traced (the batch axis stays dynamic).
        excitation: ``"shift"`` / ``"conv"`` evaluation of the span convolutions; ``None`` keeps
            the module's (see the module docstring for float64 ``"conv"``).
        opset: ONNX opset (≥ 12, for ``GreaterOrEqual``).

    Returns:
        The path written.

    Raises:
        ValueError: for a non-filter module, a sensor mismatch, a batch < 1, an opset < 12, or a
            float64 ``"conv"`` export (onnxruntime has no float64 ``Conv``).
    """
    filt = ExportableFilter(filter_module, excitation).eval()
    cfg = filt.cfg
    _check_sensor(cfg, sensor_size)
    if isinstance(batch, bool) or int(batch) != batch or batch < 1:
        raise ValueError(f"batch must be an integer ≥ 1; got {batch!r}")
    if int(opset) < 12:
        raise ValueError(f"opset must be ≥ 12; got {opset}")
    if filt.excitation == "conv" and filt.dtype == torch.float64:
        raise ValueError("onnxruntime has no float64 Conv: export a float64 filter with "
                         "excitation='shift' (bit-identical for integer weights) or export "
                         "module.float()")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    graph = _FilterGraph(filt, depth, maps).eval()
    b, h, w = int(batch), cfg.height, cfg.width
    dev = filt.span_h_raw.device
    args = [torch.zeros((b, 1, h, w), dtype=torch.int32, device=dev),
            torch.zeros((b, 2), dtype=torch.float64, device=dev)]
    inputs = ["counts", "velocity"]
    if depth:
        args.append(torch.ones((b, 1, h, w), dtype=torch.float64, device=dev))
        inputs.append("depth")
    outputs = list(FILTER_OUTPUTS if maps else FILTER_OUTPUTS[:4])
    dynamic = {name: {0: "batch"} for name in inputs + outputs}
    with _quiet_export(), torch.no_grad():
        torch.onnx.export(graph, tuple(args), str(path), dynamo=False, opset_version=int(opset),
                          input_names=inputs, output_names=outputs, dynamic_axes=dynamic,
                          do_constant_folding=True)
    return path


def session(path: str | os.PathLike, threads: int | None = None):
    """An onnxruntime CPU inference session.

    Args:
        path: the ``.onnx`` file.
        threads: intra-op threads (``None``: onnxruntime's default); inter-op is 1.

    Returns:
        ``onnxruntime.InferenceSession``.
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads is not None:
        opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def run_filter_session(sess, counts, velocity, depth=None) -> FilterOutput:
    """Runs an exported filter on numpy inputs.

    Args:
        sess: a session of a :func:`to_onnx` graph.
        counts: ``(B, 1, H, W)`` non-negative integer counts (cast to int32).
        velocity: ``(B, 2)`` px/s (cast to float64).
        depth: ``(B, 1, H, W)`` m (cast to float64); required iff the graph has a depth input.

    Returns:
        :class:`~spikefuse.snn.config.FilterOutput` of numpy arrays (maps ``None`` when the
        graph was exported without them).

    Raises:
        ValueError: when ``depth`` is given to a graph without a depth input or vice versa.
    """
    names = [i.name for i in sess.get_inputs()]
    feed = {"counts": np.ascontiguousarray(counts, dtype=np.int32),
            "velocity": np.ascontiguousarray(velocity, dtype=np.float64)}
    if ("depth" in names) != (depth is not None):
        raise ValueError("this graph " + ("needs" if "depth" in names else "has no") +
                         " depth input")
    if depth is not None:
        feed["depth"] = np.ascontiguousarray(depth, dtype=np.float64)
    outs = sess.run(None, feed)
    return FilterOutput(*outs) if len(outs) == 7 else FilterOutput(*outs, None, None, None)


class _DetectorGraph(nn.Module):
    """One image in, ``(boxes, scores, labels)`` out."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor):
        det = self.model([image])[0]
        return det["boxes"], det["scores"], det["labels"]


def detector_to_onnx(
    model: nn.Module,
    path: str | os.PathLike,
    image_size: tuple[int, int],
    *,
    opset: int = DEFAULT_OPSET,
) -> Path:
    """Exports a torchvision detection model (transform and postprocess included) to ONNX.

    Args:
        model: e.g. ``spikefuse.detect.build_detector("fcos_tiny")`` or a loaded checkpoint; put
            in eval mode (a copy is not made; the caller's mode is restored).
        path: the ``.onnx`` file to write.
        image_size: ``(W, H)`` px of the frames the graph takes (fixed).
        opset: ONNX opset (≥ 11).

    Returns:
        The path written.

    Raises:
        ValueError: for a bad ``image_size`` or an opset < 11.
    """
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (W, H) px; got {image_size!r}") from None
    if w < 1 or h < 1:
        raise ValueError(f"image_size must be positive (W, H) px; got {image_size!r}")
    if int(opset) < 11:
        raise ValueError(f"torchvision detection models export with opset ≥ 11; got {opset}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    was_training = model.training
    model.eval()
    try:
        device = next(model.parameters()).device
        example = torch.rand((3, h, w), generator=torch.Generator().manual_seed(0)).to(device)
        with _quiet_export(), torch.no_grad():
            torch.onnx.export(_DetectorGraph(model), (example,), str(path), dynamo=False,
                              opset_version=int(opset), input_names=["image"],
                              output_names=list(DETECTOR_OUTPUTS),
                              dynamic_axes={k: {0: "detections"} for k in DETECTOR_OUTPUTS},
                              do_constant_folding=True)
    finally:
        model.train(was_training)
    return path


def run_detector_session(sess, image) -> dict[str, np.ndarray]:
    """Runs an exported detector on one ``(3, H, W)`` float image in ``[0, 1]``.

    Returns:
        ``{"boxes": (N, 4), "scores": (N,), "labels": (N,)}``.
    """
    out = sess.run(None, {"image": np.ascontiguousarray(image, dtype=np.float32)})
    return dict(zip(DETECTOR_OUTPUTS, out, strict=True))


def graph_inputs(path: str | os.PathLike) -> Sequence[tuple[str, list]]:
    """``(name, shape)`` of an ONNX file's inputs (symbolic dims as strings)."""
    import onnx

    model = onnx.load(str(path))
    out = []
    for i in model.graph.input:
        dims = [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim]
        out.append((i.name, dims))
    return out
