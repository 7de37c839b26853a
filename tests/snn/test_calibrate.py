"""Calibration of the inhibition tables on synthetic prey-free sweeps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from spikefuse.events import Recording, SampleHoldSeries
from spikefuse.snn.calibrate import (
    _smallest_feasible,
    calibrate,
    extract_calibration_data,
    fit_tables,
    layer3_counts,
    silent_fraction,
)
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.streaming import StreamingFilter
from spikefuse.snn.synthetic import prey_free_scenes

H, W = 96, 128
# axis-aligned sweeps (see spikefuse.snn.synthetic: diagonal sweeps leave corners the filter
# cannot cancel below V = span)
VELOCITIES = [(400, 0), (900, 0), (1600, 0), (0, 700), (0, -1300), (-1100, 0)]
SCENE = {"width": W, "height": H, "duration_us": 300_000}


@pytest.fixture(scope="module")
def train():
    return [s.recording for s in prey_free_scenes(VELOCITIES, seed=100, **SCENE)]


@pytest.fixture(scope="module")
def held_out():
    return [s.recording for s in prey_free_scenes(VELOCITIES, seed=200, **SCENE)]


@pytest.fixture(scope="module")
def calibrated(train):
    return calibrate(train, FilterConfig(H, W), quantile=0.99)


def silent_with_filter(recordings, cfg):
    """Silent fraction of layer 3 per recording, measured with the streaming filter itself."""
    return [1.0 - float(np.mean([o.found for _, o in StreamingFilter(cfg).run(r)]))
            for r in recordings]


def test_calibrated_tables_silence_held_out_epochs(calibrated, held_out):
    fractions = silent_with_filter(held_out, calibrated)
    n = [len(list(r.iter_epochs(calibrated.epoch_us))) for r in held_out]
    overall = float(np.average(fractions, weights=n))
    assert overall >= 0.99, fractions
    assert min(fractions) >= 0.97, fractions


def test_default_tables_do_not_cancel_these_sweeps(held_out):
    """The default V[k] = k is one or two px short on these scenes (event timing spreads an
    edge's run over ⌈d⌉ + 1 px), which is what calibration is for."""
    assert max(silent_with_filter(held_out, FilterConfig(H, W))) < 0.5


def test_calibrated_table_shape(calibrated):
    v = calibrated.velocity_table
    assert len(v) == 11 and v[0] == 0.0
    assert all(b >= a for a, b in zip(v, v[1:], strict=False))
    assert all(float(x).is_integer() for x in v)
    assert calibrated.depth_table == FilterConfig(H, W).depth_table  # no depth data: prior kept
    assert v[1] < v[3] < v[6] < calibrated.span  # inhibition grows with speed, prey can pass


def test_velocity_entries_are_minimal(train, calibrated):
    """Lowering any fitted velocity entry by one breaks the quantile of its group (or the
    table's monotonicity) on the training set."""
    data = extract_calibration_data(train, FilterConfig(H, W))
    report = fit_tables(data, 0.99)
    assert report.velocity_table == calibrated.velocity_table
    groups = data.group
    v = list(report.velocity_table)
    assert set(report.velocity_bins_seen) == set(np.unique(groups).tolist())
    for g in report.velocity_bins_seen:
        if g == 0:
            continue
        assert silent_fraction(data, v, report.depth_table, groups == g) >= 0.99
        if v[g] - 1 < v[g - 1]:
            continue
        lower = v.copy()
        lower[g] -= 1
        assert silent_fraction(data, lower, report.depth_table, groups == g) < 0.99, g


def test_quantile_one_is_at_least_as_large(train, calibrated):
    strict = calibrate(train, FilterConfig(H, W), quantile=1.0)
    assert all(a >= b for a, b in zip(strict.velocity_table, calibrated.velocity_table,
                                      strict=True))
    loose = calibrate(train, FilterConfig(H, W), quantile=0.5)
    assert all(a <= b for a, b in zip(loose.velocity_table, calibrated.velocity_table,
                                      strict=True))


def test_unseen_bins_hold_or_prior(train):
    cfg = FilterConfig(H, W)
    data = extract_calibration_data(train, cfg)
    prior = fit_tables(data, 0.99, unseen="prior").velocity_table
    hold = fit_tables(data, 0.99, unseen="hold").velocity_table
    seen = set(np.unique(data.group).tolist())
    top = max(seen)
    assert prior[-1] == cfg.velocity_table[-1]  # unseen top bins keep the prior
    assert all(hold[k] == hold[top] for k in range(top, len(hold)))
    for k in seen:
        if all(j in seen for j in range(1, k + 1)):
            assert prior[k] == hold[k]


def with_depth(rec, depth):
    return Recording(rec.events, rec.sensor_size, self_velocity=rec.self_velocity,
                     depth=SampleHoldSeries(np.array([0]), depth[None], name="depth"))


def test_depth_then_velocity_split_and_minimal():
    """Left half near (2.5 m, bin 2), right half far (6.5 m, bin 6); prior D[2…5] = 3,
    D[6…] = 10 (≥ the cancellation needed). The velocity entry is fitted with the prior depth
    table, so V[3] = (total needed without depth) − 3; the far entries then drop from 10 to the
    smallest monotone value, D[6] = D[5] = 3; and D[2] is minimal."""
    depth = np.full((H, W), 2.5)
    depth[:, W // 2:] = 6.5
    scenes = prey_free_scenes([(900, 0), (0, 800)], seed=300, **SCENE)
    recs = [with_depth(s.recording, depth) for s in scenes]
    prior = (0.0, 0.0, 3.0, 3.0, 3.0, 3.0) + (10.0,) * 11
    cfg = FilterConfig(H, W, depth_table=prior)
    data = extract_calibration_data(recs, cfg)
    assert set(np.unique(data.depth_bin).tolist()) == {2, 6}
    report = fit_tables(data, 0.99, unseen="hold")
    no_depth = fit_tables(extract_calibration_data([s.recording for s in scenes], cfg), 0.99)
    v, d = list(report.velocity_table), list(report.depth_table)
    assert no_depth.velocity_table[3] >= 4
    assert v[3] == no_depth.velocity_table[3] - 3
    assert d[:2] == [0.0, 0.0] and d[2] == 3.0 and d[6] == 3.0 and d[-1] == 3.0
    assert report.depth_bins_seen == (2, 6)

    def silent(dt):
        return (layer3_counts(data, v, dt) < cfg.min_activity).mean()

    assert silent(d) >= 0.99
    lower = d.copy()
    lower[2] -= 1  # still monotone
    assert silent(lower) < 0.99
    fitted = dataclasses.replace(cfg, velocity_table=tuple(v), depth_table=tuple(d))
    assert min(silent_with_filter(recs, fitted)) >= 0.99


def test_a_shortfall_is_reported_and_warned():
    """A still camera (group 0: only D and θ act) before dense flicker at 2.5 m (bin 2): no
    depth table up to the prior silences it, so the report lists group 0 as short, with its
    fraction, and calibrate warns naming it; a calibration that reaches its quantile does not
    warn."""
    import warnings

    from spikefuse.events import make_events
    from spikefuse.snn.calibrate import CalibrationShortfall

    rng = np.random.default_rng(5)
    t, x, y = [], [], []
    for k in range(20):  # every epoch: 40 % of the pixels fire once
        on = np.flatnonzero(rng.random(H * W) < 0.4)
        t.append(np.full(on.size, k * 3780 + 10))
        x.append(on % W)
        y.append(on // W)
    ev = make_events(np.concatenate(t), np.concatenate(x), np.concatenate(y),
                     np.ones(sum(a.size for a in t), np.int8))
    rec = Recording(ev, (W, H), self_velocity=SampleHoldSeries(np.array([0]),
                                                               np.zeros((1, 2))),
                    depth=SampleHoldSeries(np.array([0]), np.full((1, H, W), 2.5)))
    cfg = FilterConfig(H, W, depth_table=(0.0, 0.0, 3.0, 3.0, 3.0, 3.0) + (10.0,) * 11)
    report = fit_tables(extract_calibration_data([rec], cfg), 0.99)
    assert report.short_groups == (0,) and report.group_epochs[0] == 20
    assert report.group_silent[0] < 0.99
    assert "velocity group 0 (0.0% of 20 epochs silent)" in report.shortfall_message()
    with pytest.warns(CalibrationShortfall, match="group 0"):
        calibrate([rec], cfg, quantile=0.99)
    assert fit_tables(extract_calibration_data([rec], cfg), 0.99).quantile == 0.99
    good = fit_tables(extract_calibration_data(
        [s.recording for s in prey_free_scenes([(900, 0)], seed=300, **SCENE)], cfg), 0.99)
    assert good.short_groups == () and good.shortfall_message() is None
    with warnings.catch_warnings():
        warnings.simplefilter("error", CalibrationShortfall)
        calibrate([s.recording for s in prey_free_scenes([(900, 0)], seed=300, **SCENE)], cfg,
                  quantile=0.99)


def test_smallest_feasible():
    assert _smallest_feasible(0.0, 10.0, lambda v: v >= 3.0) == 3.0
    assert _smallest_feasible(2.5, 10.0, lambda v: v >= 2.0) == 2.5
    assert _smallest_feasible(2.5, 10.0, lambda v: v >= 2.6) == 3.0
    assert _smallest_feasible(0.0, 4.5, lambda v: v >= 4.2) == 4.5
    assert _smallest_feasible(0.0, 0.0, lambda v: True) == 0.0


def test_errors(train):
    cfg = FilterConfig(H, W)
    data = extract_calibration_data(train[:1], cfg)
    with pytest.raises(ValueError, match="quantile"):
        fit_tables(data, 0.0)
    with pytest.raises(ValueError, match="unseen"):
        fit_tables(data, 0.9, unseen="zero")
    with pytest.raises(ValueError, match="sensor"):
        calibrate(train[:1], FilterConfig(H + 1, W))
    with pytest.raises(ValueError, match="table lengths"):
        layer3_counts(data, (0.0, 1.0), cfg.depth_table)
