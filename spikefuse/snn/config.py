"""The ego-motion filter's settings and the shared maths every implementation uses.

Every implementation of the filter (the frame-based reference :func:`~spikefuse.snn.reference.
algorithm1`, the torch module, the event-driven :class:`~spikefuse.snn.streaming.StreamingFilter`,
exports) computes the semantics of docs/design.md ("The ego-motion filter (exact
semantics)"). The float maths that could differ between implementations is fixed here, as pure
functions, so that they agree bit for bit:

- velocity bin: ``min(K_v, floor(((|v| · epoch_us) / 1e6) / Δ_v))`` in float64, in exactly that
  operation order (:func:`velocity_bin`);
- depth bin: ``min(K_d, floor(depth / Δ_d))`` in float64; depth that is ``0``, negative or
  non-finite is *unknown* and takes bin 0 (:func:`depth_bins`);
- layer-2 spike: ``(float64(E) − I_v) − I_d > θ`` in float64, strictly, in exactly that order
  (:func:`layer2_spikes`);
- histogram bins of ``β`` px: bin ``j`` covers pixels ``[jβ, min((j+1)β, n) − 1]`` and its centre
  is ``(first + last) / 2`` (:func:`bin_centers`); the position is the centre of the maximum bin,
  the lowest index on ties (:func:`position_from_histograms`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, NamedTuple

import numpy as np

POLARITIES = ("both", "on", "off")
"""Allowed values of :attr:`FilterConfig.polarity`."""

DEFAULT_DEPTH_BINS = 16
"""``K_d`` of the default depth table."""


def default_velocity_table(span: int) -> tuple[float, ...]:
    """The default velocity table ``V[k] = k`` for ``k = 0 … span`` (cancel a run as wide as the
    sweep), so ``K_v = span``.

    Args:
        span: the filter's span ``s`` (px).

    Returns:
        ``span + 1`` floats.
    """
    return tuple(float(k) for k in range(int(span) + 1))


def default_depth_table(n_bins: int = DEFAULT_DEPTH_BINS) -> tuple[float, ...]:
    """The default depth table ``D[k] = floor(exp(0.4·k)) − 1`` for ``k = 0 … n_bins``.

    Args:
        n_bins: ``K_d`` (the table has ``K_d + 1`` entries).

    Returns:
        ``n_bins + 1`` floats, ``D[0] = 0`` … ``D[16] = 600``.
    """
    return tuple(float(math.floor(math.exp(0.4 * k)) - 1) for k in range(int(n_bins) + 1))


def _is_int(v) -> bool:
    return isinstance(v, Integral) and not isinstance(v, bool)


def _check_table(name: str, table, require_zero_first: bool) -> tuple[float, ...]:
    try:
        arr = np.asarray(table, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"FilterConfig.{name} must be a sequence of numbers; got "
                         f"{table!r}") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"FilterConfig.{name} must be a non-empty 1-D sequence; got shape "
                         f"{arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"FilterConfig.{name} holds non-finite entries")
    if np.any(arr < 0):
        raise ValueError(f"FilterConfig.{name} entries must be ≥ 0 (inhibition); got "
                         f"{arr.tolist()}")
    if np.any(np.diff(arr) < 0):
        i = int(np.flatnonzero(np.diff(arr) < 0)[0]) + 1
        raise ValueError(f"FilterConfig.{name} must be monotone non-decreasing; entry {i} "
                         f"({arr[i]}) < entry {i - 1} ({arr[i - 1]})")
    if require_zero_first and arr[0] != 0:
        raise ValueError(f"FilterConfig.{name}[0] must be 0 (no inhibition at rest); got {arr[0]}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class FilterConfig:
    """Settings of the ego-motion filter (docs/design.md, "The ego-motion filter (exact
    semantics)").

    Attributes:
        height: sensor height ``H`` in px (≥ 1).
        width: sensor width ``W`` in px (≥ 1).
        span: span ``s`` — each DVS neuron drives the ``s`` span neurons on its right (2H) and
            above it (2V). ``s ≥ 1``; a span larger than the sensor is allowed (the taps that fall
            outside the sensor see zero padding, so the excitation saturates at the number of
            pixels inside).
        threshold: layer-2 threshold ``θ`` (finite); a neuron spikes iff
            ``(E − I_v) − I_d > θ`` strictly.
        binarize: ``b = min(c, 1)`` (only the first event at a pixel in an epoch counts) when
            true, ``b = c`` otherwise.
        epoch_us: epoch duration ``τ`` in µs (positive integer).
        velocity_step_px: ``Δ_v``, px swept per velocity bin (> 0).
        velocity_table: ``V[0 … K_v]``, inhibition per velocity bin; ``None`` → ``V[k] = k`` for
            ``k = 0 … span``. Monotone non-decreasing, ≥ 0, ``V[0] = 0``.
        depth_step_m: ``Δ_d``, metres per depth bin (> 0).
        depth_table: ``D[0 … K_d]``, inhibition per depth bin; ``None`` →
            ``D[k] = floor(exp(0.4k)) − 1`` for ``k = 0 … 16``. Monotone non-decreasing, ≥ 0.
        hist_bin: layer-4 histogram bin width ``β`` in px (≥ 1).
        min_activity: ``found`` iff at least this many layer-3 pixels spike (≥ 1).
        polarity: which events layer 1 counts: ``"both"``, ``"on"`` (p = 1) or ``"off"`` (p = 0).

    Tables are stored as tuples of floats (the defaults are filled in on construction, so
    ``dataclasses.replace(cfg, span=12)`` keeps the old velocity table; pass
    ``velocity_table=None`` too to get the new default).

    Raises:
        ValueError: naming the field, when a setting is out of range.
    """

    height: int
    width: int
    span: int = 10
    threshold: float = 0.0
    binarize: bool = True
    epoch_us: int = 3780
    velocity_step_px: float = 1.0
    velocity_table: tuple[float, ...] | None = None
    depth_step_m: float = 1.0
    depth_table: tuple[float, ...] | None = None
    hist_bin: int = 1
    min_activity: int = 1
    polarity: str = "both"

    def __post_init__(self):
        for name, lo in (("height", 1), ("width", 1), ("span", 1), ("epoch_us", 1),
                         ("hist_bin", 1), ("min_activity", 1)):
            v = getattr(self, name)
            if not _is_int(v):
                raise ValueError(f"FilterConfig.{name} must be an integer; got {v!r}")
            if v < lo:
                raise ValueError(f"FilterConfig.{name} must be ≥ {lo}; got {v}")
            object.__setattr__(self, name, int(v))
        for name in ("height", "width"):
            if getattr(self, name) > 65536:
                raise ValueError(f"FilterConfig.{name} must be ≤ 65536 px; got "
                                 f"{getattr(self, name)}")
        if not isinstance(self.binarize, bool | np.bool_):
            raise ValueError(f"FilterConfig.binarize must be a bool; got {self.binarize!r}")
        object.__setattr__(self, "binarize", bool(self.binarize))
        for name in ("threshold", "velocity_step_px", "depth_step_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, Real) or not math.isfinite(v):
                raise ValueError(f"FilterConfig.{name} must be a finite number; got {v!r}")
            if name != "threshold" and v <= 0:
                raise ValueError(f"FilterConfig.{name} must be > 0; got {v}")
            object.__setattr__(self, name, float(v))
        if self.polarity not in POLARITIES:
            raise ValueError(f"FilterConfig.polarity must be one of {POLARITIES}; got "
                             f"{self.polarity!r}")
        v_table = (default_velocity_table(self.span) if self.velocity_table is None
                   else self.velocity_table)
        d_table = default_depth_table() if self.depth_table is None else self.depth_table
        object.__setattr__(self, "velocity_table", _check_table("velocity_table", v_table, True))
        object.__setattr__(self, "depth_table", _check_table("depth_table", d_table, False))

    # ---- derived sizes -------------------------------------------------------------------------

    @property
    def sensor_size(self) -> tuple[int, int]:
        """``(W, H)`` in px (the event-core convention)."""
        return (self.width, self.height)

    @property
    def k_v(self) -> int:
        """``K_v``, the largest velocity bin (``len(velocity_table) − 1``)."""
        return len(self.velocity_table) - 1

    @property
    def k_d(self) -> int:
        """``K_d``, the largest depth bin (``len(depth_table) − 1``)."""
        return len(self.depth_table) - 1

    @property
    def n_row_bins(self) -> int:
        """Number of row-histogram bins, ``ceil(H / β)``."""
        return -(-self.height // self.hist_bin)

    @property
    def n_col_bins(self) -> int:
        """Number of column-histogram bins, ``ceil(W / β)``."""
        return -(-self.width // self.hist_bin)

    # ---- serialization -------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (tables as lists), e.g. for JSON/YAML."""
        d = dataclasses.asdict(self)
        d["velocity_table"] = list(self.velocity_table)
        d["depth_table"] = list(self.depth_table)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FilterConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown FilterConfig field(s): {sorted(unknown)}")
        d = dict(d)
        for k in ("velocity_table", "depth_table"):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        return cls(**d)


class FilterOutput(NamedTuple):
    """One epoch's output of the filter.

    numpy arrays from the reference and streaming implementations; torch tensors with a leading
    batch axis from the torch module (shapes in brackets).

    Attributes:
        position: ``(x, y)`` in px, float64, shape ``(2,)`` [``(B, 2)``]: the centres of the
            maximum column bin and the maximum row bin (lowest index on ties). When nothing
            survives the position is bin 0's centre — consumers must check ``found``.
        found: ``Σ S3 ≥ min_activity``, bool [``(B,)``].
        row_hist: int64 counts of layer-3 spikes per row bin, shape ``(n_row_bins,)``
            [``(B, n_row_bins)`` in the module's float dtype: exact integers that stay
            differentiable].
        col_hist: int64 counts per column bin, shape ``(n_col_bins,)`` [``(B, n_col_bins)``].
        s_h: layer-2H spikes, bool ``(H, W)`` [float 0/1 ``(B, 1, H, W)``]; ``None`` when an
            implementation was asked not to materialize the maps.
        s_v: layer-2V spikes, like ``s_h``.
        s3: layer-3 spikes (``S_h ∧ S_v``), like ``s_h``.
    """

    position: Any
    found: Any
    row_hist: Any
    col_hist: Any
    s_h: Any = None
    s_v: Any = None
    s3: Any = None

    @property
    def n_s3(self):
        """Number of layer-3 spikes (``row_hist.sum()`` over the last axis)."""
        return self.row_hist.sum(-1)


# ---- shared maths (every implementation uses these, or their exact element-wise equivalent) --


def velocity_bin(v_px_s: float, cfg: FilterConfig) -> int:
    """Velocity bin of a self-velocity component.

    ``min(K_v, floor(((|v| · epoch_us) / 1e6) / Δ_v))`` computed in float64 in that order.

    Args:
        v_px_s: image-plane speed in px/s (its magnitude is used); ``±inf`` gives ``K_v``.
        cfg: the filter settings.

    Returns:
        The bin in ``0 … K_v``.

    Raises:
        ValueError: when ``v_px_s`` is NaN or not a number.
    """
    try:
        v = float(v_px_s)
    except (TypeError, ValueError):
        raise ValueError(f"self-velocity must be a number in px/s; got {v_px_s!r}") from None
    if math.isnan(v):
        raise ValueError("self-velocity is NaN")
    d = abs(v) * float(cfg.epoch_us) / 1e6 / cfg.velocity_step_px
    k_v = cfg.k_v
    if d >= k_v:
        return k_v
    return int(math.floor(d))


def velocity_inhibition(v_px_s: float, cfg: FilterConfig) -> float:
    """Velocity inhibition ``I_v = V[velocity_bin(v)]`` applied to every layer-2 neuron of one
    orientation.

    Args:
        v_px_s: image-plane speed in px/s.
        cfg: the filter settings.

    Returns:
        The inhibition (float, ≥ 0).
    """
    return cfg.velocity_table[velocity_bin(v_px_s, cfg)]


def _check_depth(depth, cfg: FilterConfig) -> np.ndarray:
    d = np.asarray(depth)
    if d.shape != (cfg.height, cfg.width):
        raise ValueError(f"depth must have shape {(cfg.height, cfg.width)} (H, W) in m; got "
                         f"{d.shape}")
    if d.dtype.kind not in "fiu":
        raise ValueError(f"depth must be a real array in m; got dtype {d.dtype}")
    return d


def depth_bins(depth_m, cfg: FilterConfig) -> np.ndarray:
    """Depth bin per pixel: ``min(K_d, floor(depth / Δ_d))`` in float64.

    Depth that is ``0``, negative or non-finite is *unknown* and takes bin 0 (negative depth
    cannot be measured; treating it as unknown keeps every implementation in agreement).

    Args:
        depth_m: depth in metres, shape ``(H, W)``, any real dtype (converted to float64).
        cfg: the filter settings.

    Returns:
        int64 array ``(H, W)`` of bins in ``0 … K_d``.

    Raises:
        ValueError: on a wrong shape or dtype.
    """
    d = _check_depth(depth_m, cfg).astype(np.float64)
    known = np.isfinite(d) & (d > 0)
    with np.errstate(invalid="ignore", over="ignore"):
        q = np.minimum(np.floor(np.where(known, d, 0.0) / cfg.depth_step_m), float(cfg.k_d))
    return np.where(known, q, 0.0).astype(np.int64)


def depth_inhibition(depth_m, cfg: FilterConfig) -> np.ndarray:
    """Depth inhibition ``I_d[y, x] = D[depth_bin[y, x]]``.

    Args:
        depth_m: depth in metres ``(H, W)``, or ``None`` (no depth: zero inhibition).
        cfg: the filter settings.

    Returns:
        float64 array ``(H, W)``.
    """
    if depth_m is None:
        return np.zeros((cfg.height, cfg.width), dtype=np.float64)
    table = np.asarray(cfg.depth_table, dtype=np.float64)
    return table[depth_bins(depth_m, cfg)]


def layer2_spikes(excitation, i_v: float, i_d, threshold: float) -> np.ndarray:
    """Layer-2 spike indicator ``(float64(E) − I_v) − I_d > θ`` (strict), element-wise.

    Args:
        excitation: ``E_h`` or ``E_v``, integer array ``(H, W)``.
        i_v: velocity inhibition of that orientation.
        i_d: depth inhibition, float64 ``(H, W)`` or a scalar.
        threshold: ``θ``.

    Returns:
        bool array ``(H, W)``.
    """
    return (np.asarray(excitation, dtype=np.float64) - float(i_v)) - i_d > float(threshold)


def bin_centers(n_pixels: int, hist_bin: int) -> np.ndarray:
    """Centres of the histogram bins of ``hist_bin`` px over ``n_pixels`` px.

    Bin ``j`` covers pixels ``[jβ, min((j+1)β, n) − 1]``; its centre is ``(first + last) / 2``
    (so a partial last bin is centred on the pixels it covers).

    Args:
        n_pixels: number of pixels along the axis (≥ 1).
        hist_bin: bin width ``β`` in px (≥ 1).

    Returns:
        float64 array of ``ceil(n / β)`` centres in px.
    """
    n, beta = int(n_pixels), int(hist_bin)
    if n < 1 or beta < 1:
        raise ValueError(f"bin_centers needs n_pixels ≥ 1 and hist_bin ≥ 1; got {n}, {beta}")
    first = np.arange(0, n, beta, dtype=np.int64)
    last = np.minimum(first + beta, n) - 1
    return (first + last) / 2.0


def bin_histogram(per_pixel: np.ndarray, hist_bin: int) -> np.ndarray:
    """Sums a per-pixel histogram into bins of ``hist_bin`` px (last bin possibly partial).

    Args:
        per_pixel: ``(n,)`` counts.
        hist_bin: ``β`` px.

    Returns:
        int64 ``(ceil(n / β),)``.
    """
    per_pixel = np.asarray(per_pixel, dtype=np.int64)
    return np.add.reduceat(per_pixel, np.arange(0, per_pixel.size, int(hist_bin)))


def position_from_histograms(
    col_hist: np.ndarray, row_hist: np.ndarray, col_centers: np.ndarray, row_centers: np.ndarray
) -> np.ndarray:
    """Position ``(x, y)``: the centres of the maximum column and row bins (lowest index on ties).

    Args:
        col_hist: ``(n_col_bins,)`` counts.
        row_hist: ``(n_row_bins,)`` counts.
        col_centers: ``(n_col_bins,)`` centres in px (:func:`bin_centers`).
        row_centers: ``(n_row_bins,)`` centres in px.

    Returns:
        float64 ``(2,)`` ``(x, y)`` in px.
    """
    return np.array([col_centers[int(np.argmax(col_hist))],
                     row_centers[int(np.argmax(row_hist))]], dtype=np.float64)


def polarity_code(polarity: str) -> int:
    """Integer code of a polarity setting for kernels: 0 both, 1 ON only, 2 OFF only."""
    if polarity not in POLARITIES:
        raise ValueError(f"polarity must be one of {POLARITIES}; got {polarity!r}")
    return POLARITIES.index(polarity)
