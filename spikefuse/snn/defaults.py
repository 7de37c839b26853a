"""Filter settings from stated rules, and the chase's ``found`` rule.

:class:`~spikefuse.snn.config.FilterConfig`'s own defaults (``V[k] = k`` over 1-px velocity bins,
``D[k] = floor(exp(0.4k)) − 1``, ``min_activity = 1``) are kept as they are (golden vectors
across the project depend on them), but they measure badly on event data:

- the depth table reaches the full span (10) at 6 m, so a prey at 6 m or farther can never
  spike where the depth map covers it (only its silhouette over unknown depth, e.g. the sky,
  is left);
- with 1-px velocity bins every speed below ``Δ_v / τ`` = 265 px/s (τ = 3.78 ms) falls in bin 0,
  ``V[0] = 0``: no inhibition at all. And ``V[k] = k`` is one short at ``θ = 0``: an edge
  sweeping ``d`` px in an epoch leaves a run of ``floor(d) + 1`` active pixels, the last of which
  keeps ``E − V = 1 > 0``;
- ``found`` (``ΣS3 ≥ 1``) is true in every epoch of uniform noise at the paper's event rate.

This module states rules that fix those, using only the existing ``FilterConfig`` fields (so the
torch, streaming, ONNX and HLS implementations agree with them unchanged), plus a ``found`` rule
computed from the layer-4 histograms every implementation already outputs:

1. **Velocity table — run length** (:func:`run_length_velocity_table`): bin ``k`` holds sweeps
   ``d ∈ [kΔ_v, (k+1)Δ_v)`` px per epoch, whose longest run is ``ceil((k+1)·Δ_v)`` pixels, so
   ``V[0] = 0`` (fixed by the semantics) and ``V[k] = min(s, ceil((k+1)·Δ_v)) − θ`` (at least 0)
   for ``k ≥ 1``, ``K_v = ceil((s − 1)/Δ_v)`` (from ``d ≥ s − 1`` every run fills the span).
   The chase uses quarter-pixel bins, ``Δ_v = 0.25`` px: inhibition starts at 66 px/s.
2. **Depth table — none** (:func:`zero_depth_table`): ``D ≡ 0``. The depth map covers the prey,
   so any positive entry at a depth the protocol uses (1–12 m, :data:`PROTOCOL_DEPTH_RANGE_M`)
   raises the prey's bar as much as the background's; a prey 10 m away in a static view leaves
   a median of 7 layer-3 pixels per epoch at ``θ + D = 0`` and 0 at 1 (simulator, 320×240). The
   translational run length, the only inhibition depth could justify, is below one pixel per
   epoch beyond 2.3 m (forward flight at 3 m/s, 200 px from the focus of expansion at 320×240),
   and the residual of forward flight lies at 4–8 m — among the prey's own depths.
3. **Found — calibrated activity and peak concentration** (:func:`snn_found`): found iff
   ``ΣS3 ≥ 4`` and, on *both* histograms, the best window of ``window_frac = 1/8`` of the sensor
   width (40 px at 320 px: 4 bins of 10 px) holds at least 60 % of ``ΣS3``. Noise and
   uncancelled background spread over the sensor (a window holds about ``1/8`` of the columns'
   and ``1/6`` of the rows' share); a prey is one compact cluster. The window is a fixed fraction
   of the width, i.e. a fixed angle (≈ 9° at a 70° field of view), so the rule does not depend
   on the resolution or ``hist_bin``.

Calibration (rule 3's 4 spikes, 60 %, 1/8; rule 1's ``Δ_v``): 320×240, τ = 3780 µs,
``hist_bin`` 10, chosen on a grid (3–6 spikes, 40–70 %, windows of 2–4 bins, ``Δ_v`` 0.1–1 px)
as the setting with the best static-view recall at 1–12 m among those keeping every prey-free
run and noise set at or below 5 % ``found``, on simulator seeds 100–192 (the runs of
``eval/snn_defaults.py --seed-base 100``) and seeded uniform noise; checked on seeds 200–292
(``--seed-base 200``). ``eval/snn_defaults.py`` prints the measured figures. ``Δ_v`` hardly
moved them from 0.1 to 1 px in the simulated forest, and 0.05 px raised the false positives of a
slow yaw (21 % at 0.1 rad/s): 0.25 px keeps the run-length rule's sub-pixel inhibition (it
cancels edge-like scenes exactly: ``tests/snn/test_defaults.py``) with a 37-entry table.

Limits (measured, not fixed by any table): the simulated forest's texture fires dense events even
at sub-pixel sweeps (700–2,600 events per epoch at 0.04–0.17 px per epoch), with layer-2
excitations as high as the prey's own, so in a *turning* view the velocity table cannot cancel
the background without cancelling the prey: ``snn_found`` then rejects the epoch (the background
is spread out) and the prey is rarely found while the camera turns. Sensor noise (the
``noisy-sensors`` preset: 0.5 Hz per pixel and hot pixels) likewise spreads layer 3 and hides a
6 m prey at ``θ = 0``; ``θ = 1`` would remove isolated noise events, but also most of a prey at
10 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from spikefuse.snn.config import DEFAULT_DEPTH_BINS, FilterConfig, depth_bins

CHASE_SPAN = 10
"""Span ``s`` of the chase's filter (the paper's)."""

CHASE_VELOCITY_STEP_PX = 0.25
"""``Δ_v`` of the chase's filter, px swept per velocity bin (quarter-pixel bins)."""

CHASE_DEPTH_STEP_M = 1.0
"""``Δ_d`` of the chase's filter, m per depth bin (the table is all zeros, so it only sets the
table's length, kept at the default ``K_d = 16``)."""

CHASE_MIN_ACTIVITY = 4
"""Layer-3 spikes needed for ``found`` (``FilterConfig.min_activity`` and :func:`snn_found`)."""

CHASE_PEAK_PERCENT = 60
"""Share of the layer-3 spikes, in %, the best window must hold on both histograms."""

CHASE_WINDOW_FRAC = 0.125
"""Width of :func:`snn_found`'s window as a fraction of the sensor width (40 px at 320 px)."""

PROTOCOL_DEPTH_RANGE_M = (1.0, 12.0)
"""Nearest and farthest prey distance of the chase protocol (m): the depth table must not
cancel a target anywhere in it."""


def _check_span(span) -> int:
    if not isinstance(span, Integral) or isinstance(span, bool) or span < 1:
        raise ValueError(f"span must be an integer ≥ 1 (px); got {span!r}")
    return int(span)


def _check_positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) \
            or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0; got {value!r}")
    return float(value)


def run_length_k_v(span: int, velocity_step_px: float) -> int:
    """``K_v`` of the run-length table: the first bin whose sweeps all fill the span.

    A sweep of ``d ≥ s − 1`` px per epoch leaves runs of ``floor(d) + 1 ≥ s`` pixels, so
    ``K_v = ceil((s − 1) / Δ_v)`` (at least 1).

    Args:
        span: the filter's span ``s`` (px, ≥ 1).
        velocity_step_px: ``Δ_v``, px swept per velocity bin (> 0).

    Returns:
        ``K_v`` (the table has ``K_v + 1`` entries).

    Raises:
        ValueError: on a span below 1 or a non-positive step.
    """
    s = _check_span(span)
    dv = _check_positive("velocity_step_px", velocity_step_px)
    return max(1, math.ceil(round((s - 1) / dv, 9)))


def run_length_velocity_table(span: int, velocity_step_px: float,
                              threshold: float = 0.0) -> tuple[float, ...]:
    """The velocity table that cancels the run a moving edge leaves in one epoch.

    An edge sweeping ``d`` px in an epoch leaves a run of ``floor(d) + 1`` active pixels along
    the motion; the layer-2 neuron at the run's end sees ``E = run`` (at most ``s``). Bin ``k``
    holds ``d ∈ [kΔ_v, (k+1)Δ_v)``, whose longest run is ``ceil((k+1)·Δ_v)``, so the smallest
    inhibition that silences every run of the bin is
    ``V[k] = max(0, min(s, ceil((k+1)·Δ_v)) − θ)`` for ``k ≥ 1``; ``V[0] = 0`` (the semantics
    fix it: bin 0 is left to ``θ``). ``K_v`` is :func:`run_length_k_v`.

    Example: ``s = 10, Δ_v = 0.25, θ = 0`` → ``V = [0, 1, 1, 1, 2, 2, 2, 2, 3, …, 10]``
    (37 entries): a quarter-pixel sweep already inhibits one pixel, ``d ∈ [1, 1.25)`` two.

    Args:
        span: the filter's span ``s`` (px, ≥ 1).
        velocity_step_px: ``Δ_v``, px swept per velocity bin (> 0); bins finer than a pixel
            start inhibiting at ``Δ_v`` px per epoch instead of 1 px.
        threshold: the layer-2 threshold ``θ`` the table is for (≥ 0): a run of ``r`` is silent
            once ``r − V ≤ θ``.

    Returns:
        ``K_v + 1`` floats, monotone non-decreasing, ``V[0] = 0``.

    Raises:
        ValueError: on a span below 1, a non-positive step or a negative or non-finite
            threshold.
    """
    s = _check_span(span)
    dv = _check_positive("velocity_step_px", velocity_step_px)
    if isinstance(threshold, bool) or not isinstance(threshold, Real) \
            or not math.isfinite(threshold) or threshold < 0:
        raise ValueError(f"threshold must be a finite number ≥ 0; got {threshold!r}")
    k_v = run_length_k_v(s, dv)
    table = [0.0]
    for k in range(1, k_v + 1):
        run = min(s, math.ceil(round((k + 1) * dv, 9)))
        table.append(float(max(0.0, run - float(threshold))))
    return tuple(table)


def zero_depth_table(n_bins: int = DEFAULT_DEPTH_BINS) -> tuple[float, ...]:
    """The depth table of no depth inhibition, ``D ≡ 0`` (rule 2 of the module docstring).

    Args:
        n_bins: ``K_d`` (the table has ``K_d + 1`` entries; the default keeps the default
            table's length, so table shapes in exports do not change).

    Returns:
        ``n_bins + 1`` zeros.

    Raises:
        ValueError: when ``n_bins`` is not an integer ≥ 0.
    """
    if not isinstance(n_bins, Integral) or isinstance(n_bins, bool) or n_bins < 0:
        raise ValueError(f"n_bins must be an integer ≥ 0; got {n_bins!r}")
    return (0.0,) * (int(n_bins) + 1)


def max_depth_inhibition(cfg: FilterConfig, near_m: float, far_m: float) -> float:
    """The largest depth inhibition ``D[bin(z)]`` for any depth ``z`` in ``[near_m, far_m]``.

    A target at such a depth keeps a layer-2 spike only where ``E − I_v > θ + D[bin(z)]``; with
    ``θ + D ≥ s`` it is cancelled outright, and every unit of ``D`` removes its weakest pixels.

    Args:
        cfg: the filter settings.
        near_m: nearest depth (m, > 0).
        far_m: farthest depth (m, ≥ ``near_m``).

    Returns:
        The largest entry of ``cfg.depth_table`` over the bins those depths fall in.

    Raises:
        ValueError: when the range is empty, non-finite or not positive.
    """
    near = _check_positive("near_m", near_m)
    far = _check_positive("far_m", far_m)
    if far < near:
        raise ValueError(f"far_m ({far}) must be ≥ near_m ({near})")
    probe = np.array([[near, far]], dtype=np.float64)
    lo, hi = depth_bins(probe, FilterConfig(height=1, width=2, depth_step_m=cfg.depth_step_m,
                                             depth_table=cfg.depth_table))[0]
    return float(max(cfg.depth_table[int(lo):int(hi) + 1]))


def _as_numpy(a) -> np.ndarray:
    if hasattr(a, "detach"):  # a torch tensor (the module's outputs)
        a = a.detach().cpu().numpy()
    return np.asarray(a)


def window_bins(n_col_bins: int, window_frac: float = CHASE_WINDOW_FRAC) -> int:
    """Bins in :func:`snn_found`'s window: ``max(1, floor(window_frac · n_col_bins + 0.5))``.

    Args:
        n_col_bins: number of column-histogram bins (``ceil(W / β)``).
        window_frac: window width as a fraction of the sensor width, in ``(0, 1]``.

    Returns:
        The window length in bins (used on both histograms: rows and columns share ``β``).

    Raises:
        ValueError: on a fraction outside ``(0, 1]`` or fewer than one bin.
    """
    if isinstance(window_frac, bool) or not isinstance(window_frac, Real) \
            or not 0 < window_frac <= 1:
        raise ValueError(f"window_frac must be in (0, 1]; got {window_frac!r}")
    if not isinstance(n_col_bins, Integral) or n_col_bins < 1:
        raise ValueError(f"n_col_bins must be an integer ≥ 1; got {n_col_bins!r}")
    return max(1, math.floor(float(window_frac) * int(n_col_bins) + 0.5))


def peak_window_counts(hist, window: int) -> np.ndarray:
    """The largest sum of ``window`` consecutive bins of a histogram (along its last axis).

    Args:
        hist: counts, shape ``(n,)`` or ``(…, n)`` (numpy or torch; exact integers).
        window: window length in bins (≥ 1; clipped to ``n``).

    Returns:
        int64 array of the leading shape (a 0-d array for a 1-D histogram).

    Raises:
        ValueError: on an empty histogram or a window below 1.
    """
    h = _as_numpy(hist)
    if h.ndim == 0 or h.shape[-1] == 0:
        raise ValueError(f"a histogram needs at least one bin; got shape {h.shape}")
    if not isinstance(window, Integral) or window < 1:
        raise ValueError(f"window must be an integer ≥ 1 (bins); got {window!r}")
    h = np.rint(h).astype(np.int64)
    w = min(int(window), h.shape[-1])
    c = np.concatenate([np.zeros(h.shape[:-1] + (1,), np.int64), np.cumsum(h, axis=-1)], axis=-1)
    return (c[..., w:] - c[..., :-w]).max(axis=-1)


def _check_found_settings(min_activity, peak_percent, prefix: str = "") -> None:
    """:class:`ValueError` (names prefixed with ``prefix``) unless ``min_activity ≥ 1`` and
    ``0 ≤ peak_percent ≤ 100`` are integers."""
    if not isinstance(min_activity, Integral) or isinstance(min_activity, bool) \
            or min_activity < 1:
        raise ValueError(f"{prefix}min_activity must be an integer ≥ 1; got {min_activity!r}")
    if not isinstance(peak_percent, Integral) or isinstance(peak_percent, bool) \
            or not 0 <= peak_percent <= 100:
        raise ValueError(f"{prefix}peak_percent must be an integer in 0 … 100; got "
                         f"{peak_percent!r}")


def snn_found(output, *, min_activity: int = CHASE_MIN_ACTIVITY,
              peak_percent: int = CHASE_PEAK_PERCENT,
              window_frac: float = CHASE_WINDOW_FRAC):
    """The chase's ``found`` (rule 3 of the module docstring), from the layer-4 histograms.

    With ``n = ΣS3 = Σ row_hist``, ``w`` = :func:`window_bins` of the column histogram's length
    and ``P_r``, ``P_c`` the largest sums of ``w`` consecutive row and column bins
    (:func:`peak_window_counts`)::

        found = output.found  and  n ≥ min_activity
                and  100·P_r ≥ peak_percent·n  and  100·P_c ≥ peak_percent·n

    in exact integer arithmetic, so it never reports what the filter's own ``found`` rejects.
    Pure: it reads only ``found``, ``row_hist`` and ``col_hist``, which every implementation
    outputs (numpy arrays, or torch tensors with a leading batch axis).

    Args:
        output: a :class:`~spikefuse.snn.config.FilterOutput` (or anything with ``found``,
            ``row_hist``, ``col_hist``).
        min_activity: layer-3 spikes needed (≥ 1).
        peak_percent: share of them the best window must hold on both axes, in % (0–100).
        window_frac: window width as a fraction of the sensor width, in ``(0, 1]``.

    Returns:
        ``bool`` for one epoch, a bool array for a batch.

    Raises:
        ValueError: on out-of-range settings or histograms of mismatched leading shapes.
    """
    _check_found_settings(min_activity, peak_percent)
    rows = np.rint(_as_numpy(output.row_hist)).astype(np.int64)
    cols = np.rint(_as_numpy(output.col_hist)).astype(np.int64)
    if rows.shape[:-1] != cols.shape[:-1]:
        raise ValueError(f"row_hist {rows.shape} and col_hist {cols.shape} must share their "
                         "leading (batch) shape")
    w = window_bins(cols.shape[-1], window_frac)
    n = rows.sum(axis=-1)
    p_r = peak_window_counts(rows, w)
    p_c = peak_window_counts(cols, w)
    base = _as_numpy(output.found).astype(bool)
    ok = (base & (n >= min_activity) & (100 * p_r >= peak_percent * n)
          & (100 * p_c >= peak_percent * n))
    return bool(ok) if ok.ndim == 0 else ok


def chase_filter_config(width: int, height: int, epoch_us: int, hist_bin: int) -> FilterConfig:
    """The filter settings of the chase, from the rules of the module docstring.

    Span 10, ``θ = 0``, binarized, both polarities; ``Δ_v = 0.25`` px with the run-length
    velocity table (:func:`run_length_velocity_table`, 37 entries); no depth inhibition
    (:func:`zero_depth_table`, ``Δ_d = 1`` m, 17 entries); ``min_activity = 4``. Use
    :func:`snn_found` on its outputs for the chase's ``found``.

    Args:
        width: sensor width ``W`` (px).
        height: sensor height ``H`` (px).
        epoch_us: epoch ``τ`` (µs); the tables are in px per epoch, so they do not depend on it.
        hist_bin: layer-4 histogram bin ``β`` (px).

    Returns:
        The :class:`~spikefuse.snn.config.FilterConfig`.

    Raises:
        ValueError: naming the field, on an out-of-range setting (``FilterConfig``'s checks).
    """
    return filter_preset("rules", width, height, epoch_us=epoch_us, hist_bin=hist_bin).config


DEFAULT_HIST_BIN_PX = 10
"""Layer-4 histogram bin ``β`` (px) of both presets: every measured figure uses 10 px."""


@dataclass(frozen=True)
class FoundRule:
    """:func:`snn_found` with its settings bound: ``rule(output) -> bool``.

    Attributes:
        min_activity: layer-3 spikes needed (≥ 1).
        peak_percent: share of them, in %, the best window must hold on both histograms.
        window_frac: the window's width as a fraction of the sensor width, in ``(0, 1]``.

    Raises:
        ValueError: on out-of-range settings.
    """

    min_activity: int = CHASE_MIN_ACTIVITY
    peak_percent: int = CHASE_PEAK_PERCENT
    window_frac: float = CHASE_WINDOW_FRAC

    def __post_init__(self):
        _check_found_settings(self.min_activity, self.peak_percent, "FoundRule.")
        window_bins(1, self.window_frac)  # checks the fraction

    def __call__(self, output):
        return snn_found(output, min_activity=self.min_activity,
                         peak_percent=self.peak_percent, window_frac=self.window_frac)


FILTER_PRESETS = ("rules", "paper")
"""Names :func:`filter_preset` accepts; the first is every command's default."""

DEFAULT_FILTER_PRESET = FILTER_PRESETS[0]


@dataclass(frozen=True)
class FilterPreset:
    """A named filter setting: the :class:`~spikefuse.snn.config.FilterConfig` and the rule
    that decides ``found`` from its outputs.

    Attributes:
        name: one of :data:`FILTER_PRESETS`.
        config: the filter settings.
        found_rule: the :class:`FoundRule` to apply to each output, or ``None`` for the
            filter's own ``found`` (``ΣS3 ≥ min_activity``).
    """

    name: str
    config: FilterConfig
    found_rule: FoundRule | None

    def found(self, output) -> bool:
        """``found`` of one filter output under this preset."""
        return bool(output.found) if self.found_rule is None else bool(self.found_rule(output))


def filter_preset(name: str, width: int, height: int, *, epoch_us: int = 3780,
                  hist_bin: int = DEFAULT_HIST_BIN_PX, span: int = CHASE_SPAN,
                  threshold: float = 0.0) -> FilterPreset:
    """The filter settings of a named preset for a sensor.

    - ``"rules"`` (the default of every command): the settings of the module docstring's rules
      — the run-length velocity table over ``Δ_v = 0.25`` px bins for this span and threshold,
      no depth inhibition, ``min_activity = 4`` and :class:`FoundRule` for ``found``. A prey is
      not cancelled at any depth, and ``found`` stays at or below 5 % of epochs on noise and on
      prey-free moving runs (``eval/snn_defaults.py``).
    - ``"paper"``: the paper's tables (:class:`~spikefuse.snn.config.FilterConfig`'s own field
      defaults: ``V[k] = k`` over 1-px bins — the table follows the span —,
      ``D[k] = floor(exp(0.4k)) − 1``) and the filter's own ``found`` with ``min_activity = 1``.
      The depth table reaches the full span at 6 m, so it cancels a prey at 6 m or farther
      where the depth map covers it.

    Args:
        name: the preset, one of :data:`FILTER_PRESETS`.
        width: sensor width ``W`` (px).
        height: sensor height ``H`` (px).
        epoch_us: epoch ``τ`` (µs).
        hist_bin: layer-4 histogram bin ``β`` (px).
        span: span ``s`` (px).
        threshold: layer-2 threshold ``θ`` (≥ 0 for ``"rules"``: its table is built for it).

    Returns:
        The :class:`FilterPreset`.

    Raises:
        ValueError: on an unknown name or an out-of-range setting (naming it).
    """
    if name not in FILTER_PRESETS:
        raise ValueError(f"unknown filter preset {name!r}; choose one of "
                         f"{', '.join(FILTER_PRESETS)}")
    paper = FilterConfig(height=height, width=width, span=span, threshold=threshold,
                         epoch_us=epoch_us, hist_bin=hist_bin)  # checks every field
    if name == "paper":
        return FilterPreset(name, paper, None)
    cfg = FilterConfig(
        height=height, width=width, span=span, threshold=threshold, binarize=True,
        epoch_us=epoch_us, velocity_step_px=CHASE_VELOCITY_STEP_PX,
        velocity_table=run_length_velocity_table(span, CHASE_VELOCITY_STEP_PX, threshold),
        depth_step_m=CHASE_DEPTH_STEP_M, depth_table=zero_depth_table(DEFAULT_DEPTH_BINS),
        hist_bin=hist_bin, min_activity=CHASE_MIN_ACTIVITY, polarity="both")
    return FilterPreset(name, cfg, FoundRule())
