"""Calibration of the inhibition tables on prey-free recordings.

The paper sets the inhibitory weights "to ensure exact cancelation of ego-motion when there is no
prey drone". :func:`calibrate` fits the velocity table ``V`` (per velocity bin) and the depth
table ``D`` (per depth bin) so that layer 3 stays *silent* — fewer than ``min_activity`` layer-3
spikes, i.e. ``found`` is false — in at least ``quantile`` of the epochs, with the smallest
integer entries that do so.

Algorithm (every step is exact: the candidate pixels' excitations are extracted once and the
filter's float test ``(E − I_v) − I_d > θ`` is re-evaluated for each trial table):

1. **Extract.** Every epoch of every recording gives its velocity bins ``(k_h, k_v)``
   (:func:`~spikefuse.snn.config.velocity_bin`, velocity held at the epoch start), and, for the
   pixels where both ``E_h > θ`` and ``E_v > θ`` (the only pixels that can reach layer 3 with
   non-negative tables), ``E_h``, ``E_v`` and the depth bin.
2. **Velocity table, depth table fixed** (at ``cfg.depth_table``). Epochs are grouped by
   ``g = max(k_h, k_v)``: an epoch of group ``g`` depends on ``V[0 … g]`` only, and on ``V[g]``
   monotonically (more inhibition, fewer spikes). For ``g = 1 … K_v`` in increasing order,
   ``V[g]`` is the smallest value ``≥ V[g−1]`` (``V[g−1]`` itself or an integer, found by binary
   search) that silences at least ``quantile`` of group ``g``'s epochs. ``V[0] = 0`` is fixed, so
   group 0 (no self-motion) is left to the depth table and ``θ``. A bin without epochs keeps the
   prior ``max(V[g−1], cfg.velocity_table[g])`` (``unseen="prior"``) or ``V[g−1]``
   (``unseen="hold"``).
3. **Depth table, velocity table fixed.** For ``j = 0 … K_d`` in increasing order, ``D[j]`` is
   lowered to the smallest value in ``[D[j−1], D_prior[j]]`` (again ``D[j−1]`` or an integer,
   binary search) that keeps every group's silent fraction at or above
   ``min(quantile, its fraction before this step)``. Bins that no candidate pixel falls in keep
   the prior (``"prior"``) or drop to ``D[j−1]`` (``"hold"``).

Only group 0 can end below ``quantile`` (*short*): a velocity entry of ``⌈max E − θ⌉`` silences
any other group, but group 0 — epochs sweeping less than one velocity step ``Δ_v`` px, where
``V[0] = 0`` — has only the depth table (at most its prior) and ``θ``. A short group constrains
the depth step only by its fraction before it; at 0 that is no constraint at all, so the depth
entries are lowered as far as the other groups allow (to their minimum when there are none).
:attr:`CalibrationReport.short_groups` lists short groups; :func:`calibrate` warns
(:class:`CalibrationShortfall`) naming them, since its tables then do not cancel those
recordings' ego-motion at the quantile asked for.

So each fitted entry is minimal: lowering any velocity entry with data by one breaks its group's
quantile (or monotonicity), lowering any depth entry with data by one breaks some group's
target. The result generalizes as far as the recordings cover the velocity and depth bins.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spikefuse.events.readers import open_recording
from spikefuse.events.recording import Recording
from spikefuse.snn import kernels
from spikefuse.snn.config import FilterConfig, depth_bins, velocity_bin
from spikefuse.snn.reference import counts_from_events
from spikefuse.snn.streaming import epoch_inputs

UNSEEN = ("prior", "hold")


class CalibrationShortfall(UserWarning):
    """The fitted tables leave some velocity group's layer 3 silent in fewer epochs than the
    quantile asked for (see :attr:`CalibrationReport.short_groups`)."""


@dataclass(frozen=True, eq=False)
class CalibrationData:
    """Per-epoch layer-3 candidates of prey-free recordings.

    Attributes:
        k_h, k_v: velocity bins per epoch, int64 ``(n_epochs,)``.
        epoch: epoch index of each candidate pixel, int64 ``(n,)``.
        e_h, e_v: its excitations, int64 ``(n,)``.
        depth_bin: its depth bin, int64 ``(n,)``; ``-1`` where the epoch had no depth map (no
            depth inhibition at all).
        cfg: the settings the data were extracted with (span, binarize, θ, bins, polarity).
    """

    k_h: np.ndarray
    k_v: np.ndarray
    epoch: np.ndarray
    e_h: np.ndarray
    e_v: np.ndarray
    depth_bin: np.ndarray
    cfg: FilterConfig

    @property
    def n_epochs(self) -> int:
        return int(self.k_h.size)

    @property
    def group(self) -> np.ndarray:
        """``max(k_h, k_v)`` per epoch."""
        return np.maximum(self.k_h, self.k_v)


def _as_recordings(recordings) -> list:
    if isinstance(recordings, Recording | str | Path):
        recordings = [recordings]
    return list(recordings)


def extract_calibration_data(recordings: Iterable[Recording] | Recording,
                             cfg: FilterConfig) -> CalibrationData:
    """Step 1 of :func:`calibrate`: the layer-3 candidates of every epoch.

    Args:
        recordings: prey-free :class:`~spikefuse.events.Recording` objects (or paths for
            :func:`~spikefuse.events.open_recording`), sensors matching ``cfg``.
        cfg: the settings (span, binarize, θ, epoch, velocity step and ``K_v``, depth step and
            ``K_d``, polarity); its tables are not used here.

    Returns:
        :class:`CalibrationData`.

    Raises:
        ValueError: on a sensor-size mismatch or when there are no epochs at all.
    """
    k_h, k_v, ep_idx, e_h, e_v, dbin = [], [], [], [], [], []
    n = 0
    for item in _as_recordings(recordings):
        rec = open_recording(item) if isinstance(item, str | Path) else item
        try:
            if tuple(rec.sensor_size) != cfg.sensor_size:
                raise ValueError(f"recording sensor {tuple(rec.sensor_size)} differs from the "
                                 f"config's {cfg.sensor_size}")
            last_depth, last_bins = None, None
            for ep, v_h, v_v, depth in epoch_inputs(rec, cfg.epoch_us):
                counts = counts_from_events(ep.events, cfg)
                idx, eh, ev = kernels.excitation_candidates(counts, cfg.binarize, cfg.span,
                                                            cfg.threshold)
                if depth is None:
                    db = np.full(idx.size, -1, dtype=np.int64)
                else:
                    if depth is not last_depth:
                        last_bins = depth_bins(depth, cfg).ravel()
                        last_depth = depth
                    db = last_bins[idx]
                k_h.append(velocity_bin(v_h, cfg))
                k_v.append(velocity_bin(v_v, cfg))
                ep_idx.append(np.full(idx.size, n, dtype=np.int64))
                e_h.append(eh.astype(np.int64))
                e_v.append(ev.astype(np.int64))
                dbin.append(db)
                n += 1
        finally:
            if isinstance(item, str | Path):
                rec.close()
    if n == 0:
        raise ValueError("calibration needs at least one epoch of events")
    return CalibrationData(np.asarray(k_h, dtype=np.int64), np.asarray(k_v, dtype=np.int64),
                           np.concatenate(ep_idx), np.concatenate(e_h), np.concatenate(e_v),
                           np.concatenate(dbin), cfg)


def layer3_counts(data: CalibrationData, velocity_table, depth_table,
                  threshold: float | None = None) -> np.ndarray:
    """Layer-3 spikes per epoch of ``data`` with the given tables (exact float test).

    Args:
        data: the extracted candidates.
        velocity_table: ``V`` (length ``K_v + 1`` of ``data.cfg``).
        depth_table: ``D`` (length ``K_d + 1``).
        threshold: ``θ``; ``data.cfg.threshold`` when ``None`` (must not be lower than it).

    Returns:
        int64 ``(n_epochs,)``.
    """
    theta = data.cfg.threshold if threshold is None else float(threshold)
    v = np.asarray(velocity_table, dtype=np.float64)
    d = np.asarray(depth_table, dtype=np.float64)
    if v.size != data.cfg.k_v + 1 or d.size != data.cfg.k_d + 1:
        raise ValueError("table lengths must match the config the data were extracted with")
    i_vh = v[data.k_h][data.epoch]
    i_vv = v[data.k_v][data.epoch]
    i_d = np.where(data.depth_bin < 0, 0.0, d[np.maximum(data.depth_bin, 0)])
    s3 = (((data.e_h.astype(np.float64) - i_vh) - i_d > theta)
          & ((data.e_v.astype(np.float64) - i_vv) - i_d > theta))
    return np.bincount(data.epoch[s3], minlength=data.n_epochs)


def silent_fraction(data: CalibrationData, velocity_table, depth_table,
                    epochs: np.ndarray | None = None) -> float:
    """Fraction of epochs (all, or the boolean/int selection ``epochs``) whose layer 3 is silent
    (fewer than ``min_activity`` spikes) with the given tables; NaN for an empty selection."""
    silent = layer3_counts(data, velocity_table, depth_table) < data.cfg.min_activity
    if epochs is not None:
        silent = silent[epochs]
    return float(silent.mean()) if silent.size else float("nan")


def _smallest_feasible(lo: float, hi: float, feasible: Callable[[float], bool]) -> float:
    """Smallest of ``lo`` and the integers in ``(lo, hi]`` that is feasible, else ``hi``.

    ``feasible`` must be monotone (false … false, true … true) and ``feasible(hi)`` true.
    """
    if feasible(lo):
        return lo
    a = math.floor(lo) + 1
    b = math.floor(hi)
    if a > b:
        return hi
    if not feasible(float(b)):
        return hi
    while a < b:
        mid = (a + b) // 2
        if feasible(float(mid)):
            b = mid
        else:
            a = mid + 1
    return float(a)


@dataclass(frozen=True)
class CalibrationReport:
    """What :func:`fit_tables` found.

    Attributes:
        velocity_table, depth_table: the fitted tables.
        velocity_bins_seen: velocity groups ``g`` with epochs.
        depth_bins_seen: depth bins with candidate pixels.
        group_epochs: epochs per velocity group ``g = 0 … K_v``.
        group_silent: silent fraction per group with the fitted tables (NaN without epochs).
        silent: overall silent fraction.
        quantile: the silent fraction asked for per group.
    """

    velocity_table: tuple[float, ...]
    depth_table: tuple[float, ...]
    velocity_bins_seen: tuple[int, ...]
    depth_bins_seen: tuple[int, ...]
    group_epochs: tuple[int, ...]
    group_silent: tuple[float, ...]
    silent: float
    quantile: float = 1.0

    @property
    def short_groups(self) -> tuple[int, ...]:
        """Velocity groups with epochs whose silent fraction is below ``quantile``."""
        return tuple(g for g, (n, f) in enumerate(zip(self.group_epochs, self.group_silent,
                                                      strict=True))
                     if n and f < self.quantile)

    def shortfall_message(self) -> str | None:
        """One line naming the short groups, or ``None`` when every group reached the
        quantile."""
        short = self.short_groups
        if not short:
            return None
        parts = ", ".join(f"velocity group {g} ({self.group_silent[g]:.1%} of "
                          f"{self.group_epochs[g]} epochs silent)" for g in short)
        return (f"layer 3 stays silent in fewer than {self.quantile:.1%} of the epochs of "
                f"{parts} even with the fitted tables: they do not cancel "
                "these recordings' ego-motion (group 0: less than one velocity step of sweep "
                "per epoch, where only the depth table and θ act; lowering the depth entries "
                "only kept its silent share from falling)")


def fit_tables(data: CalibrationData, quantile: float = 0.99,
               unseen: str = "prior") -> CalibrationReport:
    """Steps 2–3 of :func:`calibrate` on extracted data.

    Args:
        data: :func:`extract_calibration_data` output; ``data.cfg``'s tables are the priors.
        quantile: required silent fraction per velocity group, in ``(0, 1]``.
        unseen: ``"prior"`` or ``"hold"`` for bins without data (module docstring).

    Returns:
        :class:`CalibrationReport`.
    """
    if not 0 < quantile <= 1:
        raise ValueError(f"quantile must be in (0, 1]; got {quantile}")
    if unseen not in UNSEEN:
        raise ValueError(f"unseen must be one of {UNSEEN}; got {unseen!r}")
    cfg = data.cfg
    group = data.group
    n_groups = cfg.k_v + 1
    members = [np.flatnonzero(group == g) for g in range(n_groups)]
    prior_v = list(cfg.velocity_table)
    d_table = list(cfg.depth_table)
    v_table = [0.0] * n_groups
    e_max = int(max(data.e_h.max(initial=0), data.e_v.max(initial=0)))
    v_hi = float(max(0, math.ceil(e_max - cfg.threshold)))
    seen_v = []
    for g in range(1, n_groups):
        lo = v_table[g - 1]
        if members[g].size == 0:
            v_table[g] = max(lo, prior_v[g]) if unseen == "prior" else lo
            for k in range(g + 1, n_groups):
                v_table[k] = v_table[g]
            continue
        seen_v.append(g)
        sel = members[g]

        def ok(val, g=g, sel=sel):
            trial = v_table[:g] + [val] * (n_groups - g)
            return silent_fraction(data, trial, d_table, sel) >= quantile

        v_table[g] = _smallest_feasible(lo, max(lo, v_hi), ok)
    if 0 in [g for g in range(n_groups) if members[g].size]:
        seen_v.insert(0, 0)

    # depth: lower each entry as far as every group's target allows
    def fractions(dt):
        silent = layer3_counts(data, v_table, dt) < cfg.min_activity
        return [float(silent[m].mean()) if m.size else 1.0 for m in members]

    targets = [min(quantile, f) for f in fractions(d_table)]
    present = np.unique(data.depth_bin[data.depth_bin >= 0])
    seen_d = [int(j) for j in present]
    prior_d = list(d_table)
    for j in range(cfg.k_d + 1):
        lo = d_table[j - 1] if j > 0 else 0.0
        if j not in seen_d:
            d_table[j] = prior_d[j] if unseen == "prior" else lo
            continue

        def ok_d(val, j=j):
            trial = d_table[:j] + [val] + d_table[j + 1:]
            return all(f >= t for f, t in zip(fractions(trial), targets, strict=True))

        d_table[j] = _smallest_feasible(lo, prior_d[j], ok_d)
    fr = fractions(d_table)
    group_silent = tuple(fr[g] if members[g].size else float("nan") for g in range(n_groups))
    return CalibrationReport(
        velocity_table=tuple(float(v) for v in v_table),
        depth_table=tuple(float(v) for v in d_table),
        velocity_bins_seen=tuple(seen_v),
        depth_bins_seen=tuple(seen_d),
        group_epochs=tuple(int(m.size) for m in members),
        group_silent=group_silent,
        silent=silent_fraction(data, v_table, d_table),
        quantile=float(quantile),
    )


def calibrate(recordings: Iterable[Recording] | Recording, cfg: FilterConfig,
              quantile: float = 0.99, unseen: str = "prior") -> FilterConfig:
    """Fits the velocity and depth tables on prey-free recordings (module docstring).

    Args:
        recordings: prey-free recordings (or paths), sensors matching ``cfg``; their
            self-velocity comes from ``self_velocity``, else the IMU with intrinsics, else zero.
        cfg: the settings; its tables are the priors (the depth table is held fixed while the
            velocity table is fitted, then lowered) and their lengths (``K_v``, ``K_d``) are kept.
        quantile: required silent fraction of layer 3 per velocity bin, in ``(0, 1]``.
        unseen: ``"prior"`` (bins without data keep the prior, made monotone) or ``"hold"``
            (they repeat the previous entry: the smallest tables).

    Returns:
        ``cfg`` with the fitted ``velocity_table`` and ``depth_table``.

    Warns:
        CalibrationShortfall: when some velocity group's layer 3 stays silent in fewer epochs
            than ``quantile`` (:meth:`CalibrationReport.shortfall_message`).
    """
    data = extract_calibration_data(recordings, cfg)
    report = fit_tables(data, quantile, unseen)
    message = report.shortfall_message()
    if message is not None:
        warnings.warn(message, CalibrationShortfall, stacklevel=2)
    return dataclasses.replace(cfg, velocity_table=report.velocity_table,
                               depth_table=report.depth_table)
