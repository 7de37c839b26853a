"""The chase's filter rules (spikefuse.snn.defaults): tables, found rule, measured behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikefuse.events.types import make_events
from spikefuse.snn import StreamingFilter, algorithm1
from spikefuse.snn.config import FilterConfig, FilterOutput, velocity_bin
from spikefuse.snn.defaults import (
    CHASE_MIN_ACTIVITY,
    FILTER_PRESETS,
    PROTOCOL_DEPTH_RANGE_M,
    FoundRule,
    chase_filter_config,
    filter_preset,
    max_depth_inhibition,
    peak_window_counts,
    run_length_k_v,
    run_length_velocity_table,
    snn_found,
    window_bins,
    zero_depth_table,
)
from spikefuse.snn.synthetic import SceneConfig, render_scene

TAU = 3780
W, H = 320, 240


# ---- velocity table ----------------------------------------------------------------------------


def test_run_length_table_hand_cases():
    # s = 3, Δ_v = 0.5: K_v = ceil(2 / 0.5) = 4; bins [.5,1) → run 1, [1,1.5) → 2, [1.5,2) → 2,
    # [2, ∞) → min(3, ceil(2.5)) = 3
    assert run_length_velocity_table(3, 0.5) == (0.0, 1.0, 2.0, 2.0, 3.0)
    # 1-px bins: [1,2) leaves runs of 2, so V[1] = 2 (the default V[1] = 1 is one short)
    assert run_length_velocity_table(3, 1.0) == (0.0, 2.0, 3.0)
    # θ = 1 lowers every entry by one (a run r is silent once r − V ≤ θ), never below 0
    assert run_length_velocity_table(4, 0.5, threshold=1.0) == (0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0)
    # the chase's quarter-pixel bins
    v = run_length_velocity_table(10, 0.25)
    assert len(v) == 37 and run_length_k_v(10, 0.25) == 36
    assert v[:9] == (0.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 3.0)
    assert v[-1] == 10.0 and v[-5] == 9.0
    # Δ_v = 0.1 is not exact in binary: bin 9 is [0.9, 1.0) (run 1), bin 10 [1.0, 1.1) (run 2)
    v = run_length_velocity_table(10, 0.1)
    assert len(v) == 91 and v[9] == 1.0 and v[10] == 2.0
    assert run_length_k_v(1, 0.25) == 1 and run_length_velocity_table(1, 0.25) == (0.0, 1.0)


@pytest.mark.parametrize("bad", [dict(span=0, velocity_step_px=0.25),
                                 dict(span=2.5, velocity_step_px=0.25),
                                 dict(span=10, velocity_step_px=0.0),
                                 dict(span=10, velocity_step_px=math.inf),
                                 dict(span=10, velocity_step_px=0.25, threshold=-1.0)])
def test_run_length_table_rejects(bad):
    with pytest.raises(ValueError):
        run_length_velocity_table(**bad)


def _band_counts(run: int, x0: int = 20, rows: int = 20) -> np.ndarray:
    """A vertical edge's trace in one epoch: ``run`` adjacent active columns over ``rows`` rows."""
    c = np.zeros((H, W), dtype=np.int32)
    c[100:100 + rows, x0:x0 + run] = 1
    return c


@pytest.mark.parametrize("d", [0.3, 0.9, 1.2, 1.6, 2.5, 4.2, 7.7, 8.9, 9.4])
def test_run_length_table_cancels_an_edge_run(d):
    """An edge sweeping ``d`` px per epoch leaves ``floor(d) + 1`` active pixels per row: the
    chase's table silences it; one unit less inhibition does not."""
    cfg = chase_filter_config(W, H, TAU, 10)
    v = d * 1e6 / TAU
    run = min(cfg.span, math.floor(d) + 1)
    counts = _band_counts(run)
    out = algorithm1(counts, v, 0.0, None, cfg)
    assert int(out.s3.sum()) == 0
    k = velocity_bin(v, cfg)
    table = cfg.velocity_table
    weaker = [min(t, table[k] - 1) for t in table[:k]] + [t - 1 for t in table[k:]]
    out = algorithm1(counts, v, 0.0, None, FilterConfig(
        height=H, width=W, velocity_step_px=cfg.velocity_step_px, velocity_table=tuple(weaker),
        depth_table=cfg.depth_table))
    assert int(out.s3.sum()) == 20  # the run's last pixel in every row


def test_default_tables_miss_sub_pixel_and_short_runs():
    """Problem (b): 1-px bins and ``V[k] = k`` leave the run's last pixel."""
    default = FilterConfig(height=H, width=W)
    for d, run in ((0.6, 1), (1.5, 2)):
        out = algorithm1(_band_counts(run), d * 1e6 / TAU, 0.0, None, default)
        assert int(out.s3.sum()) == 20


# ---- depth table -------------------------------------------------------------------------------


def test_zero_depth_table_and_max_inhibition():
    assert zero_depth_table() == (0.0,) * 17
    assert zero_depth_table(0) == (0.0,)
    with pytest.raises(ValueError):
        zero_depth_table(-1)
    cfg = chase_filter_config(W, H, TAU, 10)
    assert max_depth_inhibition(cfg, *PROTOCOL_DEPTH_RANGE_M) == 0.0
    default = FilterConfig(height=H, width=W)
    # problem (a): D[6] = floor(e^2.4) − 1 = 10 = span at 6 m; D[2] = 1 already at 2 m
    assert max_depth_inhibition(default, 6.0, 6.5) == 10.0
    assert max_depth_inhibition(default, 2.0, 2.9) == 1.0
    assert max_depth_inhibition(default, 1.0, 12.0) == 120.0  # D[12]
    with pytest.raises(ValueError):
        max_depth_inhibition(cfg, 3.0, 2.0)
    with pytest.raises(ValueError):
        max_depth_inhibition(cfg, 0.0, 2.0)


def _blob_counts(x0=150, y0=110, size=3) -> np.ndarray:
    c = np.zeros((H, W), dtype=np.int32)
    c[y0:y0 + size, x0:x0 + size] = 1
    return c


@pytest.mark.parametrize("z", np.arange(1.0, 12.01, 0.5))
def test_prey_at_every_protocol_distance_survives_the_depth_table(z):
    """A small prey (3×3 events, 9 layer-3 candidates) under a depth map that covers it."""
    cfg = chase_filter_config(W, H, TAU, 10)
    depth = np.full((H, W), 20.0)
    depth[100:125, 140:165] = z
    counts = _blob_counts()
    ref = algorithm1(counts, 0.0, 0.0, depth, cfg)
    assert int(ref.s3.sum()) == 9 and snn_found(ref)
    ys, xs = np.nonzero(counts)
    ev = make_events(np.zeros(xs.size, np.int64), xs, ys, np.ones(xs.size, np.int64))
    out = StreamingFilter(cfg).process_epoch(ev, 0.0, 0.0, depth)
    assert snn_found(out) and np.array_equal(out.col_hist, ref.col_hist)
    assert abs(out.position[0] - 151) <= 10 and abs(out.position[1] - 111) <= 10


def test_default_depth_table_cancels_a_prey_from_six_metres():
    default = FilterConfig(height=H, width=W)
    bar = np.zeros((H, W), dtype=np.int32)
    bar[100:120, 100:120] = 1  # excitation up to the full span
    for z in (6.0, 8.0, 12.0):
        out = algorithm1(bar, 0.0, 0.0, np.full((H, W), z), default)
        assert not out.found


# ---- found rule --------------------------------------------------------------------------------


def _output(rows, cols, found=True):
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    return FilterOutput(np.zeros(2), found, rows, cols)


def test_window_helpers_hand_cases():
    assert window_bins(32) == 4  # 320 px / 10 px bins: 40 px
    assert window_bins(320) == 40 and window_bins(40) == 5 and window_bins(2) == 1
    assert int(peak_window_counts(np.array([0, 3, 1, 0, 5, 5, 0]), 2)) == 10
    assert int(peak_window_counts(np.array([2, 1]), 4)) == 3  # window clipped to the histogram
    assert peak_window_counts(np.array([[1, 0, 2], [4, 4, 0]]), 2).tolist() == [2, 8]
    with pytest.raises(ValueError):
        window_bins(32, 0.0)
    with pytest.raises(ValueError):
        peak_window_counts(np.array([1, 2]), 0)


def test_snn_found_hand_cases():
    cols = np.zeros(32, np.int64)
    rows = np.zeros(24, np.int64)
    # 10 spikes: 6 in a 4-bin window on both axes (60 %) → found
    c, r = cols.copy(), rows.copy()
    c[[5, 6, 8]] = [2, 2, 2]
    c[[20, 28]] = [2, 2]
    r[[10, 11]] = [3, 3]
    r[[0, 20]] = [2, 2]
    assert snn_found(_output(r, c))
    # 5 in the window (50 %) → not found
    c2 = c.copy()
    c2[8] = 1
    c2[30] = 1
    assert not snn_found(_output(r, c2))
    # fewer than min_activity spikes, however compact
    few = rows.copy()
    few[3] = CHASE_MIN_ACTIVITY - 1
    few_c = cols.copy()
    few_c[3] = CHASE_MIN_ACTIVITY - 1
    assert not snn_found(_output(few, few_c))
    assert snn_found(_output(few, few_c), min_activity=CHASE_MIN_ACTIVITY - 1)
    # never more than the filter's own found
    assert not snn_found(_output(r, c, found=False))
    # nothing at all
    assert not snn_found(_output(rows, cols, found=False), min_activity=1)
    # a batch (the torch module's layout)
    batch = FilterOutput(np.zeros((2, 2)), np.array([True, True]), np.stack([r, r]),
                         np.stack([c, c2]))
    assert snn_found(batch).tolist() == [True, False]
    with pytest.raises(ValueError):
        snn_found(_output(r, c), peak_percent=101)
    with pytest.raises(ValueError):
        snn_found(_output(r, c), min_activity=0)


def test_chase_filter_config():
    cfg = chase_filter_config(320, 240, 3780, 10)
    assert (cfg.width, cfg.height, cfg.epoch_us, cfg.hist_bin) == (320, 240, 3780, 10)
    assert cfg.span == 10 and cfg.threshold == 0.0 and cfg.binarize and cfg.polarity == "both"
    assert cfg.velocity_step_px == 0.25 and cfg.k_v == 36
    assert cfg.velocity_table == run_length_velocity_table(10, 0.25)
    assert cfg.depth_table == (0.0,) * 17 and cfg.min_activity == CHASE_MIN_ACTIVITY
    assert FilterConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="hist_bin"):
        chase_filter_config(320, 240, 3780, 0)


def test_rules_preset_is_the_chase_filter_and_rule():
    preset = filter_preset("rules", 320, 240)
    assert FILTER_PRESETS[0] == "rules" and preset.name == "rules"
    assert preset.config == chase_filter_config(320, 240, 3780, 10)
    assert preset.found_rule == FoundRule()
    spread = _output([2] * 12, [1] * 24)  # 24 spikes spread over the sensor
    compact = _output([0, 6, 6, 0, 0, 0, 0, 0, 0, 0, 0, 0], [0] * 10 + [12] + [0] * 21)
    assert not preset.found(spread) and preset.found(compact)
    assert preset.found(compact) == snn_found(compact)


def test_paper_preset_is_filter_config_defaults():
    preset = filter_preset("paper", 320, 240, hist_bin=1)
    assert preset.config == FilterConfig(height=240, width=320)
    assert preset.found_rule is None
    spread = _output([2] * 12, [1] * 24)
    assert preset.found(spread) and not preset.found(_output([0] * 12, [0] * 24, found=False))
    assert filter_preset("paper", 320, 240, span=6).config.velocity_table == tuple(
        float(k) for k in range(7))


def test_presets_reject():
    with pytest.raises(ValueError, match="unknown filter preset 'fast'"):
        filter_preset("fast", 320, 240)
    with pytest.raises(ValueError, match="threshold"):
        filter_preset("rules", 320, 240, threshold=-1.0)
    with pytest.raises(ValueError, match="width"):
        filter_preset("paper", 0, 240)
    with pytest.raises(ValueError, match="peak_percent"):
        FoundRule(peak_percent=120)
    with pytest.raises(ValueError, match="min_activity"):
        FoundRule(min_activity=0)
    with pytest.raises(ValueError, match="window_frac"):
        FoundRule(window_frac=0.0)


# ---- measured behaviour ------------------------------------------------------------------------


@pytest.mark.parametrize("v_h", [0.0, 150.0, 400.0, 1500.0])
def test_uniform_noise_is_rarely_found(v_h):
    """Problem (c): the paper's 1.28 M events/s scaled to 320×240 (1,209 events per epoch)."""
    cfg = chase_filter_config(W, H, TAU, 10)
    rng = np.random.default_rng(17)
    n = int(1.28e6 * W * H / (640 * 480) * TAU * 1e-6)
    filt = StreamingFilter(cfg)
    found = raw = 0
    epochs = 200
    for _ in range(epochs):
        ev = make_events(np.zeros(n, np.int64), rng.integers(0, W, n), rng.integers(0, H, n),
                         rng.integers(0, 2, n))
        out = filt.process_epoch(ev, v_h, 0.0, None)
        found += snn_found(out)
        raw += bool(out.found)
    assert found / epochs <= 0.05
    if v_h == 0.0:
        assert raw == epochs  # the filter's own found alone fires on every noise epoch


def test_sparse_noise_is_rarely_found():
    """A few isolated events (2 k events/s: 7 per epoch) look compact by chance only rarely."""
    cfg = chase_filter_config(W, H, TAU, 10)
    rng = np.random.default_rng(5)
    filt = StreamingFilter(cfg)
    found = sum(snn_found(filt.process_epoch(
        make_events(np.zeros(7, np.int64), rng.integers(0, W, 7), rng.integers(0, H, 7),
                    rng.integers(0, 2, 7)))) for _ in range(400))
    assert found / 400 <= 0.05


@pytest.mark.parametrize("speed", [30.0, 100.0, 300.0, 1000.0, 3000.0])
def test_moving_bar_in_a_static_view_is_found(speed):
    """A 12×4 px bar (a drone about 10 m away) crossing an empty static view at 320×240."""
    cfg = chase_filter_config(W, H, TAU, 10)
    filt = StreamingFilter(cfg)
    x = 20.0
    n_found = n_hit = 0
    epochs = 30
    for _ in range(epochs):
        frame = np.zeros((H, W), dtype=np.int32)
        start, x = x, x + speed * TAU * 1e-6
        # every pixel the bar's two vertical edges cross in the epoch (at least where they are)
        lo, hi = math.floor(start), math.floor(x)
        for c in set(range(lo, hi + 1)) | set(range(lo + 12, hi + 13)):
            frame[118:122, c] = 1
        ys, xs = np.nonzero(frame)
        ev = make_events(np.zeros(xs.size, np.int64), xs, ys, np.ones(xs.size, np.int64))
        out = filt.process_epoch(ev, 0.0, 0.0, None)
        ok = snn_found(out)
        n_found += ok
        n_hit += ok and abs(out.position[1] - 120) <= 10 and lo - 10 <= out.position[0] <= hi + 22
        if x > 280:
            x = 20.0
    assert n_found >= 0.9 * epochs and n_hit == n_found


@pytest.mark.parametrize("velocity", [(100.0, 0.0), (300.0, 0.0), (0.0, 400.0), (300.0, 300.0)])
def test_moving_background_cancelled_and_prey_found(velocity):
    """Edge-like (mondrian) background moving with the camera: the run-length table cancels it
    (the default tables do not) and a textured disk moving on its own survives."""
    cfg = chase_filter_config(160, 120, TAU, 10)
    free = render_scene(SceneConfig(width=160, height=120, duration_us=150_000,
                                    velocity_px_s=velocity, seed=3))
    outs = [out for _, out in StreamingFilter(cfg).run(free.recording)]
    n3 = [out.n_s3 for out in outs]
    assert np.mean([snn_found(out) for out in outs]) <= 0.05
    default = FilterConfig(width=160, height=120)
    n3_default = [out.n_s3 for _, out in StreamingFilter(default).run(free.recording)]
    assert sum(n3_default) > 10 * max(1, sum(n3))
    scene = render_scene(SceneConfig(width=160, height=120, duration_us=150_000,
                                     velocity_px_s=velocity, prey=True, prey_radius_px=6.0,
                                     prey_velocity_px_s=(-700.0, 400.0), seed=3))
    hits = []
    for t_end, out in StreamingFilter(cfg).run(scene.recording):
        centre = scene.prey_mean_center(t_end - TAU, t_end)
        hits.append(snn_found(out) and bool(np.all(np.abs(out.position - centre) <= 16)))
    assert np.mean(hits) >= 0.9
