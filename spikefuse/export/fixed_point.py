"""Fixed-point form of the ego-motion filter: quantization and an integer reference.

The HLS kernel computes the layer-2 test in integers. Every quantity it compares — span weights
``w``, velocity table ``V``, depth table ``D`` and threshold ``θ`` — is a raw integer ``q`` on one
grid of ``2^-F`` events (``F = frac_bits``), so

    spike  ⟺  Σ_k w_q[k]·b − V_q[k_v] − D_q[k_d] > θ_q        (integers, exact)

Quantization (:func:`quantize_filter`):

- span weights and table entries: round to nearest (``numpy.rint``, ties to even), error
  ``≤ 2^-(F+1)``; rounding is monotone, so the tables stay monotone non-decreasing, ``≥ 0``, and
  ``V[0] = 0`` stays 0;
- threshold: ``θ_q = floor(θ·2^F)``. The left-hand side is on the grid, and for an integer ``n``,
  ``n > θ·2^F ⟺ n > floor(θ·2^F)``: the quantized test decides exactly as comparing the quantized
  left-hand side with the *unquantized* ``θ``, which rounding ``θ`` would not (its representation
  error is ``< 2^-F``).

The dequantized values ``q·2^-F`` are exact float64 numbers, so the float64 implementations
(:func:`~spikefuse.snn.reference.algorithm1` for unit kernels, :class:`EgoMotionFilter` with the
dequantized kernels otherwise) evaluated on :attr:`QuantizedFilter.cfg` compute *the same*
decisions as the integer kernel, bit for bit, while every sum stays below ``2^53`` (the float64
integers) — which the range checks here guarantee. With the hard-coded filter (unit kernels,
integer tables, integer ``θ``) quantization is lossless for every ``F``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from spikefuse.snn.config import (
    FilterConfig,
    FilterOutput,
    bin_centers,
    bin_histogram,
    position_from_histograms,
)

DEFAULT_FRAC_BITS = 8
"""Default ``F``: weights, tables and ``θ`` on a grid of 1/256 event."""

MAX_FRAC_BITS = 16
"""Largest ``F`` accepted (keeps the default depth table's 600 events within 2^26)."""

RAW_LIMIT = 2**30
"""Every raw weight, table entry, ``|θ_q|`` and the saturated potential stays below this, so the
kernel's int32/uint32 arithmetic (sums of three such values) cannot overflow."""


@dataclass(frozen=True)
class QuantizedFilter:
    """The filter in fixed point: raw integers on a grid of ``2^-frac_bits`` events.

    Attributes:
        cfg: the :class:`FilterConfig` of the *dequantized* tables and threshold
            (``velocity_table = V_q·2^-F`` …, ``threshold = θ_q·2^-F``), every other field as the
            source's. Float64 implementations run on it compute the integer kernel exactly.
        frac_bits: ``F``.
        span_h: raw 2H kernel ``w_h_q[k]`` (``k`` px to the left), ``s`` ints ``≥ 0``.
        span_v: raw 2V kernel ``w_v_q[k]`` (``k`` px below).
        velocity_table: raw ``V_q[0 … K_v]``, monotone, ``V_q[0] = 0``.
        depth_table: raw ``D_q[0 … K_d]``, monotone, ``≥ 0``.
        threshold: raw ``θ_q = floor(θ·2^F)``.
        errors: maximum absolute quantization error (events) per group: ``"span"``,
            ``"velocity_table"``, ``"depth_table"``, ``"threshold"`` (see the module docstring
            for why ``θ``'s does not change any decision).
    """

    cfg: FilterConfig
    frac_bits: int
    span_h: tuple[int, ...]
    span_v: tuple[int, ...]
    velocity_table: tuple[int, ...]
    depth_table: tuple[int, ...]
    threshold: int
    errors: dict[str, float] = field(default_factory=dict, compare=False)

    @property
    def scale(self) -> int:
        """``2^F``: raw units per event."""
        return 1 << self.frac_bits

    @property
    def max_abs_error(self) -> float:
        """Largest error over all groups (events)."""
        return max(self.errors.values(), default=0.0)

    @property
    def unit_kernels(self) -> bool:
        """Both kernels are all ones (the reference :func:`algorithm1` applies)."""
        return all(w == self.scale for w in self.span_h + self.span_v)

    def span_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """Dequantized kernels ``(w_h, w_v)``, float64 ``(s,)`` each, exact."""
        return (np.asarray(self.span_h, dtype=np.float64) / self.scale,
                np.asarray(self.span_v, dtype=np.float64) / self.scale)

    def module(self, **kwargs):
        """The float64 :class:`~spikefuse.snn.module.EgoMotionFilter` computing exactly this
        fixed-point filter (hard-coded, dequantized kernels, tables and ``θ``).

        Args:
            **kwargs: passed to the module (e.g. ``excitation``).
        """
        from spikefuse.snn.module import EgoMotionFilter

        return EgoMotionFilter(self.cfg, learnable=False, span_weights=self.span_weights(),
                               **kwargs)

    def potential_max(self) -> int:
        """Saturation value of the kernel's layer-2 potentials (raw units).

        A potential only grows within an epoch and spikes iff ``E > V_q + D_q + θ_q``; clamping
        it at ``T_max + 1`` (``T_max`` the largest right-hand side over all bins) changes no
        decision. With ``binarize`` the potential never exceeds ``Σ w_q`` either. So
        ``POT_MAX = max(1, min(Σ w_q (binarize only), T_max + 1))``.

        Returns:
            ``POT_MAX`` (≥ 1).
        """
        t_max = max(self.velocity_table) + max(self.depth_table) + self.threshold
        bound = t_max + 1
        if self.cfg.binarize:
            bound = min(bound, max(sum(self.span_h), sum(self.span_v)))
        return max(1, int(bound))


def _check_frac_bits(frac_bits) -> int:
    if isinstance(frac_bits, bool) or int(frac_bits) != frac_bits or not (
            0 <= frac_bits <= MAX_FRAC_BITS):
        raise ValueError(f"frac_bits must be an integer in 0 … {MAX_FRAC_BITS}; got "
                         f"{frac_bits!r}")
    return int(frac_bits)


def _source_values(source, span_weights) -> tuple[FilterConfig, np.ndarray, np.ndarray,
                                                  np.ndarray, np.ndarray, float]:
    if not isinstance(source, FilterConfig):
        import torch

        from spikefuse.snn.module import EgoMotionFilter

        if not isinstance(source, EgoMotionFilter):
            raise ValueError(f"quantize_filter takes a FilterConfig or an EgoMotionFilter; got "
                             f"{type(source).__name__}")
        if span_weights is not None:
            raise ValueError("span_weights are read from the module; do not pass them")
        p = {k: v.detach().cpu().to(dtype=torch.float64).numpy()
             for k, v in source.effective_parameters().items()}
        return (source.cfg, p["span_h"], p["span_v"], p["velocity_table"], p["depth_table"],
                float(p["threshold"]))
    s = source.span
    if span_weights is None:
        w_h = w_v = np.ones(s, dtype=np.float64)
    else:
        w_h, w_v = (np.asarray(w, dtype=np.float64) for w in span_weights)
        for name, w in (("w_h", w_h), ("w_v", w_v)):
            if w.shape != (s,) or not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ValueError(f"span_weights {name} must be {s} finite values ≥ 0; got "
                                 f"{w.tolist()}")
    return (source, w_h, w_v, np.asarray(source.velocity_table, dtype=np.float64),
            np.asarray(source.depth_table, dtype=np.float64), float(source.threshold))


def quantize_filter(source, frac_bits: int = DEFAULT_FRAC_BITS, *, span_weights=None
                    ) -> tuple[QuantizedFilter, float]:
    """Quantizes a filter (hard-coded config or learned module) to fixed point.

    Args:
        source: a :class:`FilterConfig` (kernels all ones unless ``span_weights``) or an
            :class:`~spikefuse.snn.module.EgoMotionFilter` (its effective, constrained values).
        frac_bits: ``F``, fractional bits of every raw value (0 … :data:`MAX_FRAC_BITS`).
        span_weights: optional ``(w_h, w_v)`` with a ``FilterConfig`` source.

    Returns:
        ``(quantized, max_abs_error)``: the :class:`QuantizedFilter` and the largest absolute
        error in events over kernels, tables and ``θ`` (``≤ 2^-(F+1)`` for kernels and tables,
        ``< 2^-F`` for ``θ``; 0 for the hard-coded filter).

    Raises:
        ValueError: for a bad source or ``frac_bits``, or raw values reaching :data:`RAW_LIMIT`.
    """
    f = _check_frac_bits(frac_bits)
    cfg, w_h, w_v, v_tab, d_tab, theta = _source_values(source, span_weights)
    scale = float(1 << f)

    def q(a: np.ndarray, name: str) -> np.ndarray:
        r = np.rint(a * scale)
        if np.any(np.abs(r) >= RAW_LIMIT):
            raise ValueError(f"{name} does not fit the fixed-point range at frac_bits={f}: "
                             f"max |value| {np.abs(a).max()} events ≥ {RAW_LIMIT / scale}")
        return r.astype(np.int64)

    wh_q, wv_q = q(w_h, "span_h"), q(w_v, "span_v")
    v_q, d_q = q(v_tab, "velocity_table"), q(d_tab, "depth_table")
    th = math.floor(theta * scale)
    if abs(th) >= RAW_LIMIT:
        raise ValueError(f"threshold {theta} does not fit the fixed-point range at "
                         f"frac_bits={f}")
    errors = {
        "span": float(max(np.abs(wh_q / scale - w_h).max(), np.abs(wv_q / scale - w_v).max())),
        "velocity_table": float(np.abs(v_q / scale - v_tab).max()),
        "depth_table": float(np.abs(d_q / scale - d_tab).max()),
        "threshold": float(abs(th / scale - theta)),
    }
    deq = dataclasses.replace(
        cfg, threshold=th / scale,
        velocity_table=tuple(float(v) / scale for v in v_q),
        depth_table=tuple(float(v) / scale for v in d_q))
    qf = QuantizedFilter(deq, f, tuple(int(v) for v in wh_q), tuple(int(v) for v in wv_q),
                         tuple(int(v) for v in v_q), tuple(int(v) for v in d_q), int(th), errors)
    pot = qf.potential_max()
    t_max = max(qf.velocity_table) + max(qf.depth_table) + abs(qf.threshold)
    if pot >= RAW_LIMIT or t_max >= RAW_LIMIT:
        raise ValueError(f"potentials or thresholds exceed the kernel's range at frac_bits={f} "
                         f"(POT_MAX {pot}, max threshold {t_max}); use fewer fractional bits")
    return qf, qf.max_abs_error


def choose_frac_bits(source, *, span_weights=None, default: int = DEFAULT_FRAC_BITS) -> int:
    """The smallest ``F`` that quantizes the kernels and tables without error, else ``default``.

    The hard-coded filter (integer weights and tables) gets ``F = 0`` — the narrowest
    potentials. ``θ`` does not enter: its floor quantization never changes a decision when
    everything else is exact.

    Args:
        source: as :func:`quantize_filter`.
        span_weights: as :func:`quantize_filter`.
        default: ``F`` when no ``F ≤ MAX_FRAC_BITS`` is exact.

    Returns:
        ``F``.
    """
    for f in range(MAX_FRAC_BITS + 1):
        try:
            qf, _ = quantize_filter(source, f, span_weights=span_weights)
        except ValueError:
            break
        errs = qf.errors
        if errs["span"] == errs["velocity_table"] == errs["depth_table"] == 0.0:
            return f
    return _check_frac_bits(default)


def membrane_error_bound(qf: QuantizedFilter, max_count: int = 1) -> float:
    """Bound on ``|U_quantized − U_learned|`` (events) of a layer-2 membrane.

    ``U = Σ_k w[k]·b_k − V − D``: each of the ``s`` products moves by at most
    ``err_span·max_count``, ``V`` and ``D`` by their table errors.

    Args:
        qf: the quantized filter (its :attr:`~QuantizedFilter.errors`).
        max_count: the largest layer-1 value ``b`` (1 with ``binarize``).

    Returns:
        The bound in events; with ``θ``'s floor quantization, learned and quantized spikes agree
        wherever ``|U_learned − θ|`` exceeds it plus ``2^-F`` (the grid).
    """
    e = qf.errors
    return (qf.cfg.span * e.get("span", 0.0) * max_count + e.get("velocity_table", 0.0)
            + e.get("depth_table", 0.0))


def fixed_point_epoch(counts: np.ndarray, k_v: tuple[int, int], depth_bin: np.ndarray | None,
                      qf: QuantizedFilter) -> FilterOutput:
    """One epoch in integer arithmetic, as the HLS kernel computes it (saturation included).

    An independent, numpy statement of the kernel: raw integer excitations
    ``E_q = min(POT_MAX, Σ_k w_q[k]·b)``, the test ``E_q − V_q[k_v] − D_q[k_d] > θ_q``, histograms
    and readout as :func:`~spikefuse.snn.reference.algorithm1`.

    Args:
        counts: events per pixel ``(H, W)``, non-negative integers (polarity applied).
        k_v: velocity bins ``(k_h, k_v)`` (:func:`~spikefuse.snn.config.velocity_bin`).
        depth_bin: depth bins ``(H, W)`` (:func:`~spikefuse.snn.config.depth_bins`), or
            ``None`` for no depth inhibition.
        qf: the quantized filter.

    Returns:
        :class:`~spikefuse.snn.config.FilterOutput` with numpy arrays and the layer maps.

    Raises:
        ValueError: on a wrong shape or bins out of range.
    """
    cfg = qf.cfg
    c = np.asarray(counts)
    if c.shape != (cfg.height, cfg.width) or c.dtype.kind not in "iu":
        raise ValueError(f"counts must be integer {(cfg.height, cfg.width)}; got {c.dtype} "
                         f"{c.shape}")
    b = np.minimum(c, 1).astype(np.int64) if cfg.binarize else c.astype(np.int64)
    height, width = b.shape
    pot = qf.potential_max()
    e_h = np.zeros((height, width), dtype=np.int64)
    e_v = np.zeros((height, width), dtype=np.int64)
    for k in range(min(cfg.span, width)):
        e_h[:, k:] += qf.span_h[k] * b[:, : width - k]
    for k in range(min(cfg.span, height)):
        e_v[: height - k, :] += qf.span_v[k] * b[k:, :]
    e_h = np.minimum(e_h, pot)
    e_v = np.minimum(e_v, pot)
    kh, kv = (int(k) for k in k_v)
    if not (0 <= kh <= cfg.k_v and 0 <= kv <= cfg.k_v):
        raise ValueError(f"velocity bins {k_v} outside 0 … {cfg.k_v}")
    i_d = 0
    if depth_bin is not None:
        db = np.asarray(depth_bin)
        if db.shape != (height, width) or db.min(initial=0) < 0 or db.max(initial=0) > cfg.k_d:
            raise ValueError(f"depth bins must be {(height, width)} in 0 … {cfg.k_d}")
        i_d = np.asarray(qf.depth_table, dtype=np.int64)[db]
    s_h = e_h - qf.velocity_table[kh] - i_d > qf.threshold
    s_v = e_v - qf.velocity_table[kv] - i_d > qf.threshold
    s3 = s_h & s_v
    row_hist = bin_histogram(s3.sum(axis=1), cfg.hist_bin)
    col_hist = bin_histogram(s3.sum(axis=0), cfg.hist_bin)
    position = position_from_histograms(col_hist, row_hist, bin_centers(width, cfg.hist_bin),
                                        bin_centers(height, cfg.hist_bin))
    return FilterOutput(position, bool(int(s3.sum()) >= cfg.min_activity), row_hist, col_hist,
                        s_h, s_v, s3)
