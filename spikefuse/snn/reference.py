"""The frame-based reference of the ego-motion filter (the paper's Algorithm 1), in numpy.

Readable, not fast (``O(s·H·W)`` per epoch): this is the executable statement of docs/design.md's
"exact semantics" against which every other implementation is tested.
"""

from __future__ import annotations

import numpy as np

from spikefuse.events.epochs import count_frame
from spikefuse.snn.config import (
    FilterConfig,
    FilterOutput,
    bin_centers,
    bin_histogram,
    depth_inhibition,
    layer2_spikes,
    position_from_histograms,
    velocity_inhibition,
)


def counts_from_events(events: np.ndarray, cfg: FilterConfig) -> np.ndarray:
    """Layer-1 input: events per pixel in one epoch, honouring ``cfg.polarity``.

    Args:
        events: structured event array (``EVENT_DTYPE``) of one epoch; coordinates inside the
            ``(W, H)`` sensor.
        cfg: the filter settings (``polarity``: ``"both"``, ``"on"`` keeps ``p == 1``, ``"off"``
            keeps ``p == 0``).

    Returns:
        int32 ``(H, W)`` count frame.

    Raises:
        ValueError: when ``events`` is not a structured event array or lies outside the sensor.
    """
    if not isinstance(events, np.ndarray) or events.dtype.names is None:
        raise ValueError("events must be a numpy structured event array (EVENT_DTYPE)")
    for f in ("x", "y", "p"):
        if f not in events.dtype.names:
            raise ValueError(f"events lack the field {f!r}")
    if cfg.polarity == "on":
        events = events[events["p"] == 1]
    elif cfg.polarity == "off":
        events = events[events["p"] == 0]
    return count_frame(events, cfg.sensor_size)


def _check_counts(counts, cfg: FilterConfig) -> np.ndarray:
    if not isinstance(counts, np.ndarray):
        raise ValueError(f"counts must be a numpy array; got {type(counts).__name__}")
    if counts.dtype.kind not in "iu":
        raise ValueError(f"counts must be an integer array; got dtype {counts.dtype}")
    if counts.shape != (cfg.height, cfg.width):
        raise ValueError(f"counts must have shape {(cfg.height, cfg.width)} (H, W); got "
                         f"{counts.shape}")
    if counts.size and counts.min() < 0:
        raise ValueError("counts must be non-negative")
    return counts.astype(np.int64)


def span_excitation(b: np.ndarray, span: int) -> tuple[np.ndarray, np.ndarray]:
    """Layer-2 excitation with unit weights and zero padding outside the sensor.

    ``E_h[y, x] = Σ_{k<s} b[y, x−k]`` (each DVS neuron drives the ``s`` neurons on its right) and
    ``E_v[y, x] = Σ_{k<s} b[y+k, x]`` (the ``s`` neurons above it).

    Args:
        b: layer-1 output ``(H, W)`` (binarized or raw counts), integer.
        span: ``s`` ≥ 1.

    Returns:
        ``(E_h, E_v)``, int64 ``(H, W)`` each.
    """
    height, width = b.shape
    b = b.astype(np.int64)
    e_h = np.zeros((height, width), dtype=np.int64)
    e_v = np.zeros((height, width), dtype=np.int64)
    for k in range(min(span, width)):
        e_h[:, k:] += b[:, : width - k]
    for k in range(min(span, height)):
        e_v[: height - k, :] += b[k:, :]
    return e_h, e_v


def algorithm1(
    counts: np.ndarray,
    v_h: float,
    v_v: float,
    depth: np.ndarray | None,
    cfg: FilterConfig,
) -> FilterOutput:
    """One epoch of the ego-motion filter, frame-based (docs/design.md's exact semantics).

    1. ``b = min(c, 1)`` when ``cfg.binarize`` else ``b = c``;
    2. ``E_h``, ``E_v`` by :func:`span_excitation`;
    3. ``I_vh = V[bin(v_h)]``, ``I_vv = V[bin(v_v)]``, ``I_d = D[bin(depth)]``
       (:mod:`spikefuse.snn.config`);
    4. ``S_h = (E_h − I_vh) − I_d > θ``, ``S_v = (E_v − I_vv) − I_d > θ``;
    5. ``S3 = S_h ∧ S_v``;
    6. row/column histograms of ``S3`` in bins of ``β`` px, position = centres of their maxima
       (lowest index on ties), ``found = ΣS3 ≥ min_activity``.

    Args:
        counts: events per pixel in the epoch, non-negative integer ``(H, W)`` (polarity already
            applied, see :func:`counts_from_events`).
        v_h: horizontal self-velocity in px/s (magnitude used).
        v_v: vertical self-velocity in px/s.
        depth: depth in m ``(H, W)`` (0 / negative / non-finite = unknown), or ``None``.
        cfg: the filter settings.

    Returns:
        :class:`~spikefuse.snn.config.FilterOutput` with numpy arrays and all layer maps.

    Raises:
        ValueError: on a wrong shape or dtype, negative counts or a NaN velocity.
    """
    c = _check_counts(counts, cfg)
    b = np.minimum(c, 1) if cfg.binarize else c
    e_h, e_v = span_excitation(b, cfg.span)
    i_vh = velocity_inhibition(v_h, cfg)
    i_vv = velocity_inhibition(v_v, cfg)
    i_d = depth_inhibition(depth, cfg)
    s_h = layer2_spikes(e_h, i_vh, i_d, cfg.threshold)
    s_v = layer2_spikes(e_v, i_vv, i_d, cfg.threshold)
    s3 = s_h & s_v
    row_hist = bin_histogram(s3.sum(axis=1), cfg.hist_bin)
    col_hist = bin_histogram(s3.sum(axis=0), cfg.hist_bin)
    position = position_from_histograms(
        col_hist, row_hist, bin_centers(cfg.width, cfg.hist_bin),
        bin_centers(cfg.height, cfg.hist_bin),
    )
    found = bool(int(s3.sum()) >= cfg.min_activity)
    return FilterOutput(position, found, row_hist, col_hist, s_h, s_v, s3)
