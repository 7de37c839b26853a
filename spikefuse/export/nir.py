"""NIR export of the ego-motion filter (the ``nir`` package, optional), with a numpy interpreter.

:func:`to_nir` writes the four-layer SNN as a NIR graph where NIR's primitives fit. One graph
evaluation is one epoch (one time step, ``dt`` = the epoch): inputs are the epoch's totals.

Mapped (node names in brackets)::

    counts (1,H,W) ─[dvs: Threshold 0]──┬─[span_h: Conv2d 1×(2s−1)]──┐
                                        └─[span_v: Conv2d (2s−1)×1]──┼─┐
    velocity_h (K_v,H,W) ─[vel_h_inh: Conv2d 1×1, −ΔV]───────────────┤ │
    velocity_v (K_v,H,W) ─[vel_v_inh: Conv2d 1×1, −ΔV]───────────────┼─┤
    depth (K_d,H,W) ─[depth_inh: Conv2d 1×1, −ΔD, bias −D[0]]─────────┴─┤
                 [layer2_h: IF θ] ← span_h + vel_h_inh + depth_inh     │
                 [layer2_v: IF θ] ← span_v + vel_v_inh + depth_inh ←───┘
                 [layer3: IF 1]   ← layer2_h + layer2_v     (AND: fires iff both spiked)
                 [row_hist: SumPool2d β×W], [col_hist: SumPool2d H×β] ← layer3
    outputs: row_hist, col_hist, s3, s_h, s_v

- **Layer 1** (``binarize``): ``b = min(c, 1) = [c > 0]`` for integer counts, a
  ``Threshold`` at 0; without ``binarize`` the counts feed the span kernels directly.
- **Span kernels**: one-sided, so each is a ``Conv2d`` of odd length ``2s − 1`` with ``"same"``
  padding (``s − 1`` on both sides) whose taps on one side are zero (the fixed sparse support;
  ``"same"`` rather than the integer pair because NIR 1.0's shape inference reads a ``Conv2d``
  kernel as square): 2H tap
  ``s − 1 − k`` holds ``w_h[k]`` (pixel ``k`` to the left), 2V tap ``s − 1 + k`` holds ``w_v[k]``
  (pixel ``k`` below).
- **Velocity and depth neurons**: thermometers — input channel ``k`` (1-based) spikes iff the
  bin is ``≥ k``; the inhibitory weights are the table's differences ``ΔV[k] = V[k] − V[k−1]``
  (1×1 convolutions; the depth one has bias ``−D[0]``, the inhibition of unknown depth), so
  ``Σ_k ΔV[k]·t_k = V[bin]``.
- **Layer 2** ``IF`` (``r = 1``, ``v_threshold = θ``, reset 0): one step from rest integrates
  ``E − I_v − I_d`` and spikes iff it exceeds ``θ`` — the filter's rule (an epoch's neuron
  "spikes at least once iff its final membrane exceeds θ", docs/design.md). NIR sums a node's
  inputs; the interpreter adds them in edge order (``E``, then ``−I_v``, then ``−I_d``: exactly
  ``(E − I_v) − I_d``).
- **Layer 3** AND: ``IF`` with threshold 1 on ``S_h + S_v``.
- **Layer 4** histograms: ``SumPool2d`` over ``β`` rows × the width and the height × ``β``
  columns.

Not mapped (:data:`UNMAPPED`; done outside the graph by :func:`nir_inputs` and
:func:`nir_readout`): the velocity and depth *encoders* (``|v|·τ/Δ``, ``floor``, ``min`` with the
last bin, unknown depth → bin 0) — the graph takes the thermometer spikes; the *fan-out* of a
velocity neuron to every layer-2 neuron — NIR has no broadcast, so the thermometer comes in
already replicated per pixel; the *readout* — arg-max of the histograms (lowest index on ties),
bin centres and ``found = ΣS3 ≥ min_activity``; *partial histogram bins* — NIR's ``SumPool2d``
pads symmetrically, so when ``β`` does not divide ``H`` (or ``W``) the graph outputs per-pixel
row (column) sums and the readout bins them; *polarity selection* — done when counting; the
*surrogate gradient* and the learnable constraints (the graph holds effective values).

Exactness: with integer weights and tables (the hard-coded filter) :func:`run_nir` equals
:func:`~spikefuse.snn.reference.algorithm1` bit for bit. With non-integer tables the telescoped
sum ``Σ ΔV[k]`` may round differently from ``V[bin]`` by an ulp or so (see
``tests/export/test_nir.py`` for the measured agreement).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from spikefuse.snn.config import (
    FilterConfig,
    FilterOutput,
    bin_centers,
    bin_histogram,
    depth_bins,
    position_from_histograms,
    velocity_bin,
)

UNMAPPED = (
    "velocity encoder: |v|*tau/Delta_v, floor, min(K_v) (graph input: thermometer spikes)",
    "depth encoder: floor(depth/Delta_d), min(K_d), unknown depth -> bin 0 (graph input: "
    "per-pixel thermometer spikes)",
    "velocity fan-out to every layer-2 neuron: no broadcast in NIR (input replicated per pixel)",
    "readout: arg-max of the histograms (lowest index on ties), bin centres, found",
    "partial histogram bins when hist_bin does not divide H or W (per-pixel sums, binned in "
    "the readout)",
    "polarity selection (applied when counting events)",
    "surrogate gradients and learnable constraints (effective values exported)",
)
"""What of the filter the NIR graph does not express (see the module docstring)."""


def _require_nir():
    try:
        import nir
    except ImportError as exc:  # pragma: no cover - exercised only without the package
        raise ImportError("the NIR export needs the 'nir' package: pip install nir") from exc
    return nir


def _filter_values(source):
    if isinstance(source, FilterConfig):
        s = source.span
        return (source, np.ones(s), np.ones(s), np.asarray(source.velocity_table, np.float64),
                np.asarray(source.depth_table, np.float64), float(source.threshold))
    from spikefuse.snn.module import EgoMotionFilter

    if not isinstance(source, EgoMotionFilter):
        raise ValueError(f"to_nir takes a FilterConfig or an EgoMotionFilter; got "
                         f"{type(source).__name__}")
    p = {k: v.detach().cpu().double().numpy() for k, v in source.effective_parameters().items()}
    return (source.cfg, p["span_h"], p["span_v"], p["velocity_table"], p["depth_table"],
            float(p["threshold"]))


def to_nir(source, path: str | os.PathLike | None = None, *, depth: bool = True):
    """Builds (and optionally writes) the NIR graph of one filter epoch.

    Args:
        source: a :class:`FilterConfig` (hard-coded filter) or an
            :class:`~spikefuse.snn.module.EgoMotionFilter` (its effective weights).
        path: when given, the graph is written there (``nir.write``, HDF5).
        depth: include the depth input and inhibition (``False``: no depth inhibition, like
            ``depth=None``).

    Returns:
        The ``nir.NIRGraph`` (metadata ``"spikefuse_filter"`` holds the config as JSON).

    Raises:
        ImportError: without the ``nir`` package.
        ValueError: for a bad source.
    """
    nir = _require_nir()
    cfg, w_h, w_v, v_tab, d_tab, theta = _filter_values(source)
    h, w, s = cfg.height, cfg.width, cfg.span
    f64 = np.float64
    k_h = np.zeros((1, 1, 1, 2 * s - 1), f64)
    k_v = np.zeros((1, 1, 2 * s - 1, 1), f64)
    for k in range(s):
        k_h[0, 0, 0, s - 1 - k] = w_h[k]
        k_v[0, 0, s - 1 + k, 0] = w_v[k]
    img = (1, h, w)
    ones = np.ones(img, f64)
    nodes = {
        "counts": nir.Input(input_type=np.array(img)),
        "velocity_h": nir.Input(input_type=np.array((cfg.k_v, h, w))),
        "velocity_v": nir.Input(input_type=np.array((cfg.k_v, h, w))),
        "span_h": nir.Conv2d(input_shape=(h, w), weight=k_h, stride=1, padding="same",
                             dilation=1, groups=1, bias=np.zeros(1, f64)),
        "span_v": nir.Conv2d(input_shape=(h, w), weight=k_v, stride=1, padding="same",
                             dilation=1, groups=1, bias=np.zeros(1, f64)),
        "vel_h_inh": nir.Conv2d(input_shape=(h, w),
                                weight=-np.diff(v_tab).reshape(1, cfg.k_v, 1, 1),
                                stride=1, padding=0, dilation=1, groups=1, bias=np.zeros(1, f64)),
        "vel_v_inh": nir.Conv2d(input_shape=(h, w),
                                weight=-np.diff(v_tab).reshape(1, cfg.k_v, 1, 1),
                                stride=1, padding=0, dilation=1, groups=1, bias=np.zeros(1, f64)),
        "layer2_h": nir.IF(r=ones.copy(), v_threshold=np.full(img, theta),
                           v_reset=np.zeros(img, f64)),
        "layer2_v": nir.IF(r=ones.copy(), v_threshold=np.full(img, theta),
                           v_reset=np.zeros(img, f64)),
        "layer3": nir.IF(r=ones.copy(), v_threshold=ones.copy(), v_reset=np.zeros(img, f64)),
    }
    beta_r = cfg.hist_bin if h % cfg.hist_bin == 0 else 1
    beta_c = cfg.hist_bin if w % cfg.hist_bin == 0 else 1
    nodes["row_hist"] = nir.SumPool2d(kernel_size=np.array([beta_r, w]),
                                      stride=np.array([beta_r, w]), padding=np.array([0, 0]))
    nodes["col_hist"] = nir.SumPool2d(kernel_size=np.array([h, beta_c]),
                                      stride=np.array([h, beta_c]), padding=np.array([0, 0]))
    for name, shape in (("row_hist_out", (1, h // beta_r, 1)),
                        ("col_hist_out", (1, 1, w // beta_c)),
                        ("s3_out", img), ("s_h_out", img), ("s_v_out", img)):
        nodes[name] = nir.Output(output_type=np.array(shape))
    src = "counts"
    edges = []
    if cfg.binarize:
        nodes["dvs"] = nir.Threshold(threshold=np.zeros(img, f64))
        edges.append(("counts", "dvs"))
        src = "dvs"
    edges += [(src, "span_h"), (src, "span_v"),
              ("span_h", "layer2_h"), ("velocity_h", "vel_h_inh"), ("vel_h_inh", "layer2_h")]
    if depth:
        nodes["depth"] = nir.Input(input_type=np.array((cfg.k_d, h, w)))
        nodes["depth_inh"] = nir.Conv2d(
            input_shape=(h, w), weight=-np.diff(d_tab).reshape(1, cfg.k_d, 1, 1), stride=1,
            padding=0, dilation=1, groups=1, bias=np.array([-d_tab[0]], f64))
        edges += [("depth", "depth_inh"), ("depth_inh", "layer2_h")]
    edges += [("span_v", "layer2_v"), ("velocity_v", "vel_v_inh"), ("vel_v_inh", "layer2_v")]
    if depth:
        edges.append(("depth_inh", "layer2_v"))
    edges += [("layer2_h", "layer3"), ("layer2_v", "layer3"),
              ("layer3", "row_hist"), ("layer3", "col_hist"),
              ("row_hist", "row_hist_out"), ("col_hist", "col_hist_out"),
              ("layer3", "s3_out"), ("layer2_h", "s_h_out"), ("layer2_v", "s_v_out")]
    meta = {"spikefuse_filter": json.dumps(cfg.to_dict()), "time_step": "one epoch",
            "unmapped": "; ".join(UNMAPPED)}
    graph = nir.NIRGraph(nodes=nodes, edges=edges, metadata=meta, type_check=True)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        nir.write(str(path), graph)
    return graph


def read_nir(path: str | os.PathLike):
    """Reads a graph written by :func:`to_nir` (``nir.read``, type-checked)."""
    nir = _require_nir()
    return nir.read(str(path))


def thermometer(bin_index, n: int) -> np.ndarray:
    """Thermometer code: ``n`` channels, channel ``k`` (0-based) is 1 iff ``bin ≥ k + 1``.

    Args:
        bin_index: integer bin(s), any shape.
        n: number of channels (the last bin).

    Returns:
        float64 ``(n, *shape)``.
    """
    b = np.asarray(bin_index)
    k = np.arange(1, n + 1).reshape((n,) + (1,) * b.ndim)
    return (b[None] >= k).astype(np.float64)


def nir_inputs(counts: np.ndarray, v_h: float, v_v: float, depth, cfg: FilterConfig
               ) -> dict[str, np.ndarray]:
    """The graph's inputs for one epoch: counts and the encoders' thermometers (per pixel).

    Args:
        counts: ``(H, W)`` non-negative integer counts (polarity applied).
        v_h, v_v: self-velocity, px/s.
        depth: ``(H, W)`` m, or ``None`` (then no ``"depth"`` input).
        cfg: the filter settings.

    Returns:
        ``{"counts": (1,H,W), "velocity_h": (K_v,H,W), "velocity_v": (K_v,H,W)[, "depth":
        (K_d,H,W)]}`` float64.
    """
    h, w = cfg.height, cfg.width
    c = np.asarray(counts)
    if c.shape != (h, w):
        raise ValueError(f"counts must have shape {(h, w)}; got {c.shape}")
    out = {"counts": c.astype(np.float64)[None]}
    for name, v in (("velocity_h", v_h), ("velocity_v", v_v)):
        t = thermometer(velocity_bin(v, cfg), cfg.k_v)
        out[name] = np.broadcast_to(t[:, None, None], (cfg.k_v, h, w)).copy()
    if depth is not None:
        out["depth"] = thermometer(depth_bins(depth, cfg), cfg.k_d)
    return out


def _conv2d(x: np.ndarray, node) -> np.ndarray:
    """NIR ``Conv2d`` (cross-correlation), stride 1, dilation 1, groups 1; integer padding or
    ``"same"`` / ``"valid"`` (odd kernels)."""
    wgt = np.asarray(node.weight, np.float64)
    stride = np.broadcast_to(np.asarray(node.stride), (2,))
    dil = np.broadcast_to(np.asarray(node.dilation), (2,))
    if np.any(stride != 1) or np.any(dil != 1) or int(node.groups) != 1:
        raise ValueError("the interpreter supports stride 1, dilation 1, groups 1 only")
    c_out, c_in, kh, kw = wgt.shape
    if isinstance(node.padding, str | bytes):
        mode = node.padding.decode() if isinstance(node.padding, bytes) else node.padding
        if mode == "valid":
            pad = np.zeros(2, int)
        elif mode == "same" and kh % 2 and kw % 2:
            pad = np.array([(kh - 1) // 2, (kw - 1) // 2])
        else:
            raise ValueError(f"unsupported Conv2d padding {mode!r} for a {kh}x{kw} kernel")
    else:
        pad = np.broadcast_to(np.asarray(node.padding), (2,)).astype(int)
    xp = np.pad(x, ((0, 0), (pad[0], pad[0]), (pad[1], pad[1])))
    ho, wo = xp.shape[1] - kh + 1, xp.shape[2] - kw + 1
    out = np.zeros((c_out, ho, wo))
    for o in range(c_out):
        acc = np.zeros((ho, wo))
        for i in range(c_in):
            for a in range(kh):
                for b in range(kw):
                    if wgt[o, i, a, b] != 0:
                        acc = acc + wgt[o, i, a, b] * xp[i, a:a + ho, b:b + wo]
        out[o] = acc + np.asarray(node.bias, np.float64)[o]
    return out


def _sumpool2d(x: np.ndarray, node) -> np.ndarray:
    k = np.asarray(node.kernel_size).astype(int)
    st = np.asarray(node.stride).astype(int)
    if np.any(np.asarray(node.padding) != 0) or np.any(k != st):
        raise ValueError("the interpreter supports non-overlapping SumPool2d without padding")
    c, h, w = x.shape
    return x[:, : h // k[0] * k[0], : w // k[1] * k[1]].reshape(
        c, h // k[0], k[0], w // k[1], k[1]).sum(axis=(2, 4))


def evaluate_nir(graph, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Evaluates a NIR graph for one time step with numpy (the node types :func:`to_nir` uses:
    Input, Output, Conv2d, Threshold, IF, SumPool2d).

    A node's input is the sum of its incoming edges' values, added in edge order. ``IF`` starts
    from rest: ``v = r·I``, spike ``v > v_threshold``; ``Threshold``: ``x > threshold``.

    Args:
        graph: the ``nir.NIRGraph``.
        inputs: a value per ``Input`` node.

    Returns:
        A value per ``Output`` node.

    Raises:
        ValueError: on a missing input, an unsupported node or a cycle.
    """
    nir = _require_nir()
    incoming: dict[str, list[str]] = {k: [] for k in graph.nodes}
    for a, b in graph.edges:
        incoming[b].append(a)
    values: dict[str, np.ndarray] = {}
    pending = list(graph.nodes)
    while pending:
        progressed = False
        for name in list(pending):
            node = graph.nodes[name]
            if isinstance(node, nir.Input):
                if name not in inputs:
                    raise ValueError(f"missing input {name!r}")
                values[name] = np.asarray(inputs[name], np.float64)
            else:
                if any(src not in values for src in incoming[name]):
                    continue
                srcs = incoming[name]
                x = values[srcs[0]]
                for src in srcs[1:]:
                    x = x + values[src]
                if isinstance(node, nir.Output):
                    values[name] = x
                elif isinstance(node, nir.Conv2d):
                    values[name] = _conv2d(x, node)
                elif isinstance(node, nir.Threshold):
                    values[name] = (x > np.asarray(node.threshold)).astype(np.float64)
                elif isinstance(node, nir.IF):
                    v = np.asarray(node.r) * x
                    values[name] = (v > np.asarray(node.v_threshold)).astype(np.float64)
                elif isinstance(node, nir.SumPool2d):
                    values[name] = _sumpool2d(x, node)
                else:
                    raise ValueError(f"node {name!r}: unsupported type {type(node).__name__}")
            pending.remove(name)
            progressed = True
        if not progressed:
            raise ValueError(f"graph has a cycle or dangling nodes: {pending}")
    return {k: values[k] for k, n in graph.nodes.items() if isinstance(n, nir.Output)}


def nir_readout(outputs: dict[str, np.ndarray], cfg: FilterConfig) -> FilterOutput:
    """The readout the graph leaves out: binning of per-pixel sums, arg-max, centres, found.

    Args:
        outputs: :func:`evaluate_nir`'s result.
        cfg: the filter settings.

    Returns:
        :class:`FilterOutput` of numpy arrays (maps bool).
    """
    rows = np.rint(outputs["row_hist_out"]).astype(np.int64).ravel()
    cols = np.rint(outputs["col_hist_out"]).astype(np.int64).ravel()
    if rows.size == cfg.height and cfg.hist_bin > 1:
        rows = bin_histogram(rows, cfg.hist_bin)
    if cols.size == cfg.width and cfg.hist_bin > 1:
        cols = bin_histogram(cols, cfg.hist_bin)
    pos = position_from_histograms(cols, rows, bin_centers(cfg.width, cfg.hist_bin),
                                   bin_centers(cfg.height, cfg.hist_bin))
    return FilterOutput(pos, bool(int(rows.sum()) >= cfg.min_activity), rows, cols,
                        outputs["s_h_out"][0] > 0, outputs["s_v_out"][0] > 0,
                        outputs["s3_out"][0] > 0)


def run_nir(graph, counts: np.ndarray, v_h: float, v_v: float, depth, cfg: FilterConfig
            ) -> FilterOutput:
    """One epoch through a NIR graph: encoders, :func:`evaluate_nir`, :func:`nir_readout`.

    Args:
        graph: from :func:`to_nir` or :func:`read_nir`.
        counts, v_h, v_v, depth: as :func:`~spikefuse.snn.reference.algorithm1` (``depth`` must
            be ``None`` iff the graph was built with ``depth=False``).
        cfg: the filter settings.

    Returns:
        :class:`FilterOutput`.
    """
    return nir_readout(evaluate_nir(graph, nir_inputs(counts, v_h, v_v, depth, cfg)), cfg)
