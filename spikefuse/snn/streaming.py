"""The event-driven (``O(m)``) ego-motion filter: events in, one position per epoch out.

:class:`StreamingFilter` computes exactly :func:`~spikefuse.snn.reference.algorithm1`
(docs/design.md, "The ego-motion filter (exact semantics)") with numba kernels
(:mod:`spikefuse.snn.kernels`) and persistent state, so the hot path allocates no ``H × W``
array per epoch (only the two small histograms and the output):

- ``push(events)`` is layer 1: it records each event (a bit per pixel with ``binarize``, else a
  count) and, on the *sparse* path, adds its span weights to the ``2s`` layer-2 membrane
  potentials it drives (with ``binarize`` only the first event at a pixel in the epoch does);
- ``end_epoch(v_h, v_v, depth)`` evaluates layers 2–4 and resets the state.

Paths — all exact, tested against the reference on random cases:

- ``"sparse"``: evaluate and reset only the touched span neurons, ``O(s·m)``; valid for
  ``θ ≥ 0`` (an untouched neuron has ``E = 0`` and ``(0 − I_v) − I_d ≤ 0 ≤ θ``);
- ``"bitset"`` (``binarize`` only): layer 1 is a bitmap; at epoch end 64 neurons per machine word
  get their ``E_h``, ``E_v`` as bit-sliced counters, compared with the integer threshold that is
  exactly equivalent to the float test (:func:`min_spiking_excitation`); rows and words that
  cannot spike are skipped; per-pixel depth is applied to the surviving candidates only;
- ``"dense"``: layer 1 is a count frame and one fused pass evaluates every pixel, ``O(H·W + m)``;
- ``"auto"`` (default): an epoch with more than ``sparse_max_events`` events (default
  :func:`default_sparse_max_events`, measured) runs ``"bitset"`` (``binarize``) or ``"dense"``,
  a smaller one ``"sparse"``. :meth:`StreamingFilter.process_epoch` and
  :meth:`StreamingFilter.run` know the count up front; with bare ``push`` calls an epoch starts
  sparse and switches once the budget is exceeded. ``θ < 0`` never uses the sparse path.

Layer maps: with ``return_maps=True`` every output carries the ``(H, W)`` bool maps ``s_h``,
``s_v``, ``s3`` (allocated per epoch, slower); by default they are ``None`` and only the
position, ``found`` and the histograms are produced.

Position bias: span neurons lie to the right of (2H) and above (2V) their DVS neuron, so a
compact, dense active region loses about ``I_vh`` columns on its left and ``I_vv`` rows at its
bottom: its histogram peaks sit about ``(I_vh/2, −I_vv/2)`` px from its centre. The output
reports the peaks as docs/design.md defines them, without correction.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from spikefuse.events.epochs import Epoch
from spikefuse.events.imu import self_velocity_series
from spikefuse.events.recording import Recording
from spikefuse.events.series import SampleHoldSeries
from spikefuse.snn import kernels
from spikefuse.snn.config import (
    FilterConfig,
    FilterOutput,
    bin_centers,
    polarity_code,
    velocity_inhibition,
)

PATHS = ("auto", "sparse", "bitset", "dense")
"""Allowed values of ``StreamingFilter(path=...)``."""


def default_sparse_max_events(cfg: FilterConfig) -> int:
    """Events scattered per epoch beyond which ``path="auto"`` leaves the sparse path.

    Measured break-even on this project's 2-core x86 CPU (uniform-random events, span 10;
    ``eval/bench_filter.py``): with ``binarize`` the bitset pass costs about as much as the sparse
    path at ~200, ~300 and ~600 events per epoch for 346×260, 640×480 and 1280×720, which
    ``max(128, H·W / (128·s))`` approximates; without ``binarize`` the count-frame dense pass
    breaks even near ``H·W / (2·s)`` events.

    Args:
        cfg: the filter settings.

    Returns:
        The event budget of the sparse path.
    """
    hw = cfg.height * cfg.width
    if cfg.binarize:
        return max(128, hw // (128 * cfg.span))
    return max(128, hw // (2 * cfg.span))


def velocity_source(recording: Recording) -> tuple[SampleHoldSeries | None, str]:
    """Where a recording's self-velocity comes from.

    Order: ``recording.self_velocity``; else the gyroscope (``recording.imu``) with
    ``recording.intrinsics`` through :func:`spikefuse.events.self_velocity_series`; else none
    (the filter then uses zero velocity, i.e. no velocity inhibition — right for a static camera).

    Args:
        recording: the recording.

    Returns:
        ``(series or None, source)`` with ``source`` one of ``"self_velocity"``, ``"imu"``,
        ``"zero"``; the series holds ``(v_h, v_v)`` px/s readings in memory.
    """
    if recording.self_velocity is not None:
        return recording.self_velocity.to_memory(), "self_velocity"
    if recording.imu is not None and recording.intrinsics is not None:
        return self_velocity_series(recording.imu, recording.intrinsics), "imu"
    return None, "zero"


def epoch_inputs(
    recording: Recording, epoch_us: int
) -> Iterator[tuple[Epoch, float, float, np.ndarray | None]]:
    """The filter's inputs per epoch: events, held self-velocity, held depth.

    Slow streams are sampled and held at each epoch's *start* (docs/design.md, "Conventions"):
    velocity by :func:`velocity_source` (zero when there is none), depth from
    ``recording.depth`` (``None`` when absent); a depth map is read from its series only when
    the held reading changes.

    Args:
        recording: the recording (events source, streams).
        epoch_us: epoch duration in µs.

    Yields:
        ``(epoch, v_h, v_v, depth)`` with ``v_*`` in px/s and ``depth`` ``(H, W)`` m or ``None``.
    """
    velocity, _ = velocity_source(recording)
    depth_series = recording.depth
    depth_idx = -1
    depth = None
    for ep in recording.iter_epochs(epoch_us):
        if velocity is not None:
            v = velocity.values[velocity.index_at(ep.t_start_us)]
            v_h, v_v = float(v[0]), float(v[1])
        else:
            v_h = v_v = 0.0
        if depth_series is not None:
            i = depth_series.index_at(ep.t_start_us)
            if i != depth_idx:
                depth = np.asarray(depth_series.values[i])
                depth_idx = i
        yield ep, v_h, v_v, depth


def min_spiking_excitation(i_v: float, i_d: float, theta: float, e_max: int) -> int:
    """Smallest integer ``E`` in ``0 … e_max`` with ``(float64(E) − i_v) − i_d > θ``, or
    ``e_max + 1`` when none.

    The float expression is monotone non-decreasing in ``E`` (IEEE rounding is monotone), so
    ``E ≥ result`` is *exactly* the layer-2 spike test for integer ``E ≤ e_max``.
    """
    lo, hi = 0, int(e_max) + 1
    while lo < hi:
        mid = (lo + hi) // 2
        if (float(mid) - i_v) - i_d > theta:
            hi = mid
        else:
            lo = mid + 1
    return lo


class StreamingFilter:
    """Event-driven ego-motion filter with persistent state (see the module docstring).

    Paths (all exact, see the module docstring): ``"sparse"`` scatters span weights per event and
    evaluates only touched neurons (needs ``θ ≥ 0``); ``"bitset"`` keeps layer 1 as a bitmap and
    evaluates 64 neurons per machine word with bit-sliced counters (``binarize`` only);
    ``"dense"`` keeps a count frame and evaluates every pixel; ``"auto"`` runs an epoch of more
    than ``sparse_max_events`` events on ``"bitset"`` (``binarize``) or ``"dense"``, a smaller one
    on ``"sparse"`` (with bare ``push`` calls: starts sparse, switches when the budget is passed).

    Args:
        cfg: the filter settings.
        path: ``"auto"``, ``"sparse"``, ``"bitset"`` or ``"dense"``.
        sparse_max_events: event budget of the sparse path per epoch for ``"auto"``; ``None`` →
            :func:`default_sparse_max_events`.
        return_maps: when true every output carries the ``(H, W)`` bool maps ``s_h``, ``s_v``,
            ``s3`` (allocated per epoch); when false (the fast path) they are ``None``.

    Raises:
        ValueError: on an unknown path, ``"sparse"`` with ``θ < 0``, ``"bitset"`` without
            ``binarize``, or a negative budget.
    """

    def __init__(
        self,
        cfg: FilterConfig,
        *,
        path: str = "auto",
        sparse_max_events: int | None = None,
        return_maps: bool = False,
    ):
        if not isinstance(cfg, FilterConfig):
            raise ValueError(f"cfg must be a FilterConfig; got {type(cfg).__name__}")
        if path not in PATHS:
            raise ValueError(f"path must be one of {PATHS}; got {path!r}")
        if path == "sparse" and cfg.threshold < 0:
            raise ValueError("the sparse path needs threshold ≥ 0 (untouched neurons would spike)")
        if path == "bitset" and not cfg.binarize:
            raise ValueError("the bitset path needs binarize=True")
        if sparse_max_events is None:
            sparse_max_events = default_sparse_max_events(cfg)
        if int(sparse_max_events) != sparse_max_events or sparse_max_events < 0:
            raise ValueError(f"sparse_max_events must be a non-negative integer; got "
                             f"{sparse_max_events!r}")
        self.cfg = cfg
        self.path = path
        self.return_maps = bool(return_maps)
        if path in ("dense", "bitset") or cfg.threshold < 0:
            self._max_scatter = 0
        elif path == "sparse":
            self._max_scatter = int(np.iinfo(np.int64).max)
        else:
            self._max_scatter = int(sparse_max_events)
        # layer-1 store: a bitmap when binarizing (except the count-frame dense path), else counts
        self._use_bits = cfg.binarize and path != "dense"
        h, w = cfg.height, cfg.width
        pot = np.int16 if (cfg.binarize and cfg.span < 32767) else np.int32
        self._row_any = np.zeros(h, dtype=np.uint8)
        if self._use_bits:
            self._bits = np.zeros((h, (w + 63) // 64), dtype=np.uint64)
            self._cnt = np.zeros((1, 1), dtype=np.int32)
        else:
            self._bits = np.zeros((1, 1), dtype=np.uint64)
            self._cnt = np.zeros((h, w), dtype=np.int32)
        scatter = self._max_scatter > 0
        self._eh = np.zeros((h, w) if scatter else (1, w), dtype=pot)
        self._evt = np.zeros((w, h) if scatter else (1, 1), dtype=pot)
        idx = np.int32 if h * w < 2**31 else np.int64
        self._touched = np.zeros(h * w if scatter else 1, dtype=idx)
        self._st = np.zeros(4, dtype=np.int64)
        self._colsum = np.zeros(w, dtype=np.int64)
        self._e_max = min(cfg.span, max(h, w)) if cfg.binarize else 0
        self._n_planes = max(1, int(cfg.span).bit_length())
        self._vplanes = np.zeros(self._bits.shape[1] * self._n_planes, dtype=np.uint64)
        self._hplanes = np.zeros(self._n_planes, dtype=np.uint64)
        self._vplanes4 = np.zeros(self._bits.shape[1] * 4, dtype=np.uint64)
        self._pol = polarity_code(cfg.polarity)
        self._d_table = np.asarray(cfg.depth_table, dtype=np.float64)
        self._d_min = float(min(cfg.depth_table))
        self._no_depth = np.zeros((1, 1), dtype=np.float64)
        self._no_map = np.zeros((1, 1), dtype=np.bool_)
        self._col_centers = bin_centers(w, cfg.hist_bin)
        self._row_centers = bin_centers(h, cfg.hist_bin)
        self.last_path: str | None = None
        self._inh_cache: dict = {}
        self._t_cache: dict = {}
        self.reset()

    # ---- layer 1 -------------------------------------------------------------------------------

    @property
    def pending_events(self) -> int:
        """Events counted by layer 1 since the last epoch end (after the polarity setting)."""
        return int(self._st[kernels.ST_COUNTED])

    def push(self, events: np.ndarray) -> None:
        """Feeds events of the current epoch to layer 1.

        Args:
            events: structured event array with fields ``x``, ``y``, ``p`` (``EVENT_DTYPE``);
                timestamps are not used (the caller decides the epoch).

        Raises:
            ValueError: when ``events`` is not a structured event array or an event lies outside
                the sensor (nothing of that call is applied then).
        """
        if not isinstance(events, np.ndarray) or events.dtype.names is None:
            raise ValueError("events must be a numpy structured event array (EVENT_DTYPE)")
        if events.ndim != 1:
            raise ValueError(f"events must be 1-D; got shape {events.shape}")
        if events.size == 0:
            return
        try:
            xs, ys, ps = events["x"], events["y"], events["p"]
        except ValueError:
            raise ValueError("events need the fields 'x', 'y' and 'p'") from None
        self.push_arrays(xs, ys, ps)

    def push_arrays(self, xs: np.ndarray, ys: np.ndarray, ps: np.ndarray) -> None:
        """Like :meth:`push` with separate integer ``x``, ``y``, ``p`` arrays of shape ``(N,)``."""
        if xs.dtype.kind not in "iu" or ys.dtype.kind not in "iu" or ps.dtype.kind not in "iub":
            raise ValueError("event coordinates and polarities must be integer arrays")
        if not (xs.shape == ys.shape == ps.shape) or xs.ndim != 1:
            raise ValueError(f"x, y, p must be 1-D of one length; got {xs.shape}, {ys.shape}, "
                             f"{ps.shape}")
        if xs.size == 0:
            return
        if (xs.dtype.kind == "i" or ys.dtype.kind == "i") and (xs.min() < 0 or ys.min() < 0):
            raise ValueError("event coordinates must be non-negative")
        if ps.dtype.kind != "b" and (ps.min() < 0 or ps.max() > 1):
            raise ValueError(f"event polarities must be 0 (OFF) or 1 (ON); got values in "
                             f"[{int(ps.min())}, {int(ps.max())}] (make_events reads -1 as OFF)")
        bad = kernels.check_coordinates(xs, ys, self.cfg.width, self.cfg.height)
        if bad >= 0:
            raise ValueError(f"event {bad} at (x={int(xs[bad])}, y={int(ys[bad])}) lies outside "
                             f"the sensor {self.cfg.sensor_size} (W, H)")
        cfg = self.cfg
        if self._use_bits:
            kernels.push_bits(xs, ys, ps, self._pol, cfg.span, self._max_scatter, self._bits,
                              self._row_any, self._eh, self._evt, self._touched, self._st)
        else:
            kernels.push_events(xs, ys, ps, self._pol, cfg.binarize, cfg.span, self._max_scatter,
                                self._cnt, self._eh, self._evt, self._touched, self._st)

    # ---- layers 2–4 ----------------------------------------------------------------------------

    def end_epoch(self, v_h: float = 0.0, v_v: float = 0.0, depth=None) -> FilterOutput:
        """Evaluates layers 2–4 for the events pushed since the last call, then resets.

        Args:
            v_h: horizontal self-velocity in px/s (held at the epoch's start).
            v_v: vertical self-velocity in px/s.
            depth: depth in m ``(H, W)`` (0 / negative / non-finite = unknown), or ``None``.

        Returns:
            :class:`~spikefuse.snn.config.FilterOutput` (numpy); the maps are ``None`` unless
            ``return_maps``.

        Raises:
            ValueError: on a NaN velocity or a depth map of the wrong shape/dtype (the state is
                kept, so the call can be repeated with valid inputs).
        """
        try:
            key = (float(v_h), float(v_v))
        except (TypeError, ValueError):
            raise ValueError(f"v_h and v_v must be numbers (px/s); got {v_h!r}, {v_v!r}") from None
        inh = self._inh_cache.get(key)
        if inh is None:
            inh = (velocity_inhibition(v_h, self.cfg), velocity_inhibition(v_v, self.cfg))
            if len(self._inh_cache) > 4096:
                self._inh_cache.clear()
            self._inh_cache[key] = inh
        return self._end(inh[0], inh[1], depth)

    def _end(self, i_vh: float, i_vv: float, depth) -> FilterOutput:
        cfg = self.cfg
        if depth is None:
            d, has_depth = self._no_depth, False
        else:
            d = np.asarray(depth)
            if d.shape != (cfg.height, cfg.width):
                raise ValueError(f"depth must have shape {(cfg.height, cfg.width)} (H, W) in m; "
                                 f"got {d.shape}")
            if d.dtype.kind not in "fiu":
                raise ValueError(f"depth must be a real array in m; got dtype {d.dtype}")
            has_depth = True
        row_hist = np.zeros(cfg.n_row_bins, dtype=np.int64)
        col_hist = np.zeros(cfg.n_col_bins, dtype=np.int64)
        maps = self.return_maps
        if maps:
            s_h = np.zeros((cfg.height, cfg.width), dtype=np.bool_)
            s_v = np.zeros((cfg.height, cfg.width), dtype=np.bool_)
            s3 = np.zeros((cfg.height, cfg.width), dtype=np.bool_)
        else:
            s_h = s_v = s3 = self._no_map
        st = self._st
        n_t = int(st[kernels.ST_TOUCHED])
        theta = cfg.threshold
        k_d = cfg.k_d
        d_step = cfg.depth_step_m
        if st[kernels.ST_DENSE]:
            if n_t:
                kernels.reset_scattered(self._touched, n_t, cfg.span, self._eh, self._evt)
            if self._use_bits:
                key = (i_vh, i_vv, has_depth)
                ts = self._t_cache.get(key)
                if ts is None:
                    i_d0 = self._d_min if has_depth else 0.0
                    ts = (min_spiking_excitation(i_vh, i_d0, theta, self._e_max),
                          min_spiking_excitation(i_vv, i_d0, theta, self._e_max))
                    if len(self._t_cache) > 4096:
                        self._t_cache.clear()
                    self._t_cache[key] = ts
                t_h, t_v = ts
                if cfg.span <= 15 and not maps:
                    n3 = kernels.end_bitset4(self._bits, self._row_any, cfg.width, cfg.span, t_h,
                                             t_v, i_vh, i_vv, theta, d, has_depth, d_step,
                                             self._d_table, k_d, cfg.hist_bin, row_hist,
                                             col_hist, self._vplanes4)
                else:
                    n3 = kernels.end_bitset(self._bits, cfg.width, cfg.span, self._n_planes, t_h,
                                            t_v, i_vh, i_vv, theta, d, has_depth, d_step,
                                            self._d_table, k_d, cfg.hist_bin, row_hist, col_hist,
                                            maps, s_h, s_v, s3, self._vplanes, self._hplanes)
                    self._row_any.fill(0)
                self.last_path = "bitset"
            else:
                n3 = kernels.end_dense(self._cnt, cfg.binarize, cfg.span, i_vh, i_vv, theta, d,
                                       has_depth, d_step, self._d_table, k_d, cfg.hist_bin,
                                       row_hist, col_hist, maps, s_h, s_v, s3, self._colsum)
                self.last_path = "dense"
        else:
            n3 = kernels.end_sparse(self._touched, n_t, cfg.span, i_vh, i_vv, theta, d,
                                    has_depth, d_step, self._d_table, k_d, self._eh, self._evt,
                                    cfg.hist_bin, row_hist, col_hist, maps, s_h, s_v, s3)
            if self._use_bits:
                kernels.clear_bits_touched(self._touched, n_t, cfg.width, self._bits)
                self._row_any.fill(0)
            else:
                kernels.clear_cnt_touched(self._touched, n_t, self._cnt)
            self.last_path = "sparse"
        st[:] = 0
        if self._max_scatter == 0:
            st[kernels.ST_DENSE] = 1
        position = np.array([self._col_centers[int(col_hist.argmax())],
                             self._row_centers[int(row_hist.argmax())]], dtype=np.float64)
        found = bool(n3 >= cfg.min_activity)
        if not maps:
            s_h = s_v = s3 = None
        return FilterOutput(position, found, row_hist, col_hist, s_h, s_v, s3)

    def reset(self) -> None:
        """Drops the events pushed since the last epoch end."""
        for a in (self._cnt, self._bits, self._row_any, self._eh, self._evt, self._vplanes,
                  self._vplanes4, self._colsum):
            a.fill(0)
        self._st[:] = 0
        if self._max_scatter == 0:
            self._st[kernels.ST_DENSE] = 1

    def warm_up(self) -> None:
        """Compiles (or loads from numba's cache) every kernel this filter may use, so the first
        real epochs are not slowed by JIT compilation; call it before timing. Runs two synthetic
        epochs (one within the sparse budget, one beyond it), with and without depth, then
        :meth:`reset`; the filter's outputs are unaffected."""
        from spikefuse.events.types import make_events

        cfg = self.cfg
        rng = np.random.default_rng(0)
        n_big = int(min(max(self._max_scatter, 0) + 1, 4 * cfg.height * cfg.width))
        for n in sorted({1, n_big}):
            events = make_events(np.zeros(n, np.int64), rng.integers(0, cfg.width, n),
                                 rng.integers(0, cfg.height, n), rng.integers(0, 2, n))
            for depth in (None, np.ones((cfg.height, cfg.width), dtype=np.float64)):
                self.reset()
                self.process_epoch(events, 1.0, 1.0, depth)
        self.reset()

    def _plan(self, n_events: int) -> None:
        """At an epoch's start, skips the sparse path when the epoch's size is known to exceed
        its budget (no scattering that would be thrown away at the switch)."""
        if self._st[kernels.ST_COUNTED] == 0 and n_events > self._max_scatter:
            self._st[kernels.ST_DENSE] = 1

    def process_epoch(self, events: np.ndarray, v_h: float = 0.0, v_v: float = 0.0,
                      depth=None) -> FilterOutput:
        """One whole epoch: ``push(events)`` then ``end_epoch(v_h, v_v, depth)``.

        With the whole epoch in hand, ``path="auto"`` picks the path from its event count up
        front instead of switching mid-epoch.
        """
        if isinstance(events, np.ndarray):
            self._plan(events.size)
        self.push(events)
        return self.end_epoch(v_h, v_v, depth)

    # ---- recordings ----------------------------------------------------------------------------

    def run(
        self, recording: Recording, epoch_us: int | None = None
    ) -> Iterator[tuple[int, FilterOutput]]:
        """Runs the filter over a recording, epoch by epoch (empty epochs included).

        Self-velocity and depth are sampled and held at each epoch's start
        (:func:`epoch_inputs`): ``recording.self_velocity``, else the IMU with the intrinsics,
        else zero velocity; depth from ``recording.depth`` when present.

        Args:
            recording: a :class:`~spikefuse.events.Recording` whose sensor matches the config.
            epoch_us: epoch duration in µs; ``None`` → ``cfg.epoch_us``. Another value also
                replaces ``τ`` in the velocity bins (``d = |v|·τ``).

        Yields:
            ``(t_end_us, output)`` per epoch, ``t_end_us`` exclusive.

        Raises:
            ValueError: when the recording's sensor size differs from the config's.
        """
        cfg = self.cfg
        if tuple(recording.sensor_size) != cfg.sensor_size:
            raise ValueError(f"recording sensor {tuple(recording.sensor_size)} (W, H) differs "
                             f"from the filter's {cfg.sensor_size}")
        if epoch_us is not None and epoch_us != cfg.epoch_us:
            cfg = dataclasses.replace(cfg, epoch_us=epoch_us)
        self.reset()
        for ep, v_h, v_v, depth in epoch_inputs(recording, cfg.epoch_us):
            self._plan(ep.events.size)
            self.push(ep.events)
            if cfg is self.cfg:
                out = self.end_epoch(v_h, v_v, depth)
            else:
                out = self._end(velocity_inhibition(v_h, cfg), velocity_inhibition(v_v, cfg),
                                depth)
            yield ep.t_end_us, out
