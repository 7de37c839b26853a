"""FilterConfig validation, defaults and the shared maths (bins, centres)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spikefuse.snn.config import (
    FilterConfig,
    FilterOutput,
    bin_centers,
    bin_histogram,
    default_depth_table,
    depth_bins,
    depth_inhibition,
    layer2_spikes,
    polarity_code,
    position_from_histograms,
    velocity_bin,
    velocity_inhibition,
)


def test_defaults():
    cfg = FilterConfig(480, 640)
    assert cfg.span == 10 and cfg.threshold == 0.0 and cfg.binarize and cfg.epoch_us == 3780
    assert cfg.velocity_table == tuple(float(k) for k in range(11))
    assert cfg.k_v == 10
    assert cfg.depth_table[:8] == (0.0, 0.0, 1.0, 2.0, 3.0, 6.0, 10.0, 15.0)
    assert cfg.depth_table == tuple(float(math.floor(math.exp(0.4 * k)) - 1) for k in range(17))
    assert cfg.k_d == 16 and cfg.depth_table[16] == 600.0
    assert cfg.sensor_size == (640, 480)
    assert all(isinstance(v, float) for v in cfg.velocity_table + cfg.depth_table)


def test_velocity_table_default_follows_span():
    cfg = FilterConfig(10, 10, span=4)
    assert cfg.velocity_table == (0.0, 1.0, 2.0, 3.0, 4.0) and cfg.k_v == 4


def test_span_larger_than_sensor_allowed():
    cfg = FilterConfig(3, 2, span=50)
    assert cfg.span == 50


def test_bins_counts():
    cfg = FilterConfig(25, 33, hist_bin=10)
    assert (cfg.n_row_bins, cfg.n_col_bins) == (3, 4)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"height": 0}, "height"),
        ({"width": -3}, "width"),
        ({"height": 2.5}, "height"),
        ({"span": 0}, "span"),
        ({"span": True}, "span"),
        ({"threshold": math.nan}, "threshold"),
        ({"threshold": math.inf}, "threshold"),
        ({"binarize": 1}, "binarize"),
        ({"epoch_us": 0}, "epoch_us"),
        ({"epoch_us": 3.5}, "epoch_us"),
        ({"velocity_step_px": 0.0}, "velocity_step_px"),
        ({"velocity_step_px": math.inf}, "velocity_step_px"),
        ({"depth_step_m": -1.0}, "depth_step_m"),
        ({"velocity_table": ()}, "velocity_table"),
        ({"velocity_table": (1.0, 2.0)}, "velocity_table"),
        ({"velocity_table": (0.0, 2.0, 1.0)}, "velocity_table"),
        ({"velocity_table": (0.0, math.nan)}, "velocity_table"),
        ({"depth_table": (0.0, -1.0)}, "depth_table"),
        ({"depth_table": (3.0, 2.0)}, "depth_table"),
        ({"depth_table": (0.0, math.inf)}, "depth_table"),
        ({"hist_bin": 0}, "hist_bin"),
        ({"min_activity": 0}, "min_activity"),
        ({"polarity": "positive"}, "polarity"),
    ],
)
def test_validation_names_field(kwargs, field):
    base = {"height": 4, "width": 5}
    base.update(kwargs)
    with pytest.raises(ValueError, match=field):
        FilterConfig(**base)


def test_depth_table_may_start_above_zero():
    cfg = FilterConfig(2, 2, depth_table=(1.0, 1.0, 4.0))
    assert cfg.k_d == 2


def test_frozen_and_dict_roundtrip():
    cfg = FilterConfig(7, 9, span=3, velocity_table=(0, 1, 1, 5), hist_bin=2, polarity="on")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.span = 4
    again = FilterConfig.from_dict(cfg.to_dict())
    assert again == cfg
    with pytest.raises(ValueError, match="unknown"):
        FilterConfig.from_dict({**cfg.to_dict(), "bogus": 1})


def test_velocity_bin_edges_and_clamp():
    cfg = FilterConfig(4, 4, span=10, epoch_us=1000)  # d = |v| / 1000 px per epoch
    assert velocity_bin(0.0, cfg) == 0
    assert velocity_bin(999.0, cfg) == 0
    assert velocity_bin(1000.0, cfg) == 1
    assert velocity_bin(2999.0, cfg) == 2
    assert velocity_bin(3000.0, cfg) == 3
    assert velocity_bin(-3000.0, cfg) == 3  # magnitude
    assert velocity_bin(10_000.0, cfg) == 10
    assert velocity_bin(1e12, cfg) == 10  # clamped to K_v
    assert velocity_bin(math.inf, cfg) == 10
    with pytest.raises(ValueError, match="NaN"):
        velocity_bin(math.nan, cfg)
    half = dataclasses.replace(cfg, velocity_step_px=0.5)
    assert velocity_bin(1500.0, half) == 3
    assert velocity_bin(1499.0, half) == 2


def test_velocity_bin_operation_order_is_float64():
    cfg = FilterConfig(4, 4, epoch_us=3780)
    v = 1000.0
    assert velocity_bin(v, cfg) == math.floor(abs(v) * 3780 / 1e6 / 1.0) == 3


def test_velocity_inhibition_uses_table():
    cfg = FilterConfig(4, 4, span=3, epoch_us=1000, velocity_table=(0.0, 2.0, 2.5, 7.0))
    assert velocity_inhibition(500.0, cfg) == 0.0
    assert velocity_inhibition(1000.0, cfg) == 2.0
    assert velocity_inhibition(2000.0, cfg) == 2.5
    assert velocity_inhibition(1e9, cfg) == 7.0


def test_depth_bins_unknown_and_clamp():
    cfg = FilterConfig(1, 12)
    depth = np.array([[0.0, -3.0, np.nan, np.inf, -np.inf, 0.99, 1.0, 2.5, 16.0, 100.0, 1e308,
                       5e-324]])
    assert depth_bins(depth, cfg).tolist() == [[0, 0, 0, 0, 0, 0, 1, 2, 16, 16, 16, 0]]
    two = dataclasses.replace(cfg, depth_step_m=2.0)
    assert depth_bins(np.full((1, 12), 3.9), two).tolist() == [[1] * 12]
    assert depth_bins(np.full((1, 12), 5, dtype=np.int32), cfg).tolist() == [[5] * 12]


def test_depth_inhibition():
    cfg = FilterConfig(1, 4)
    d = np.array([[np.nan, 5.5, 1.0, 40.0]], dtype=np.float32)
    assert depth_inhibition(d, cfg).tolist() == [[0.0, 6.0, 0.0, 600.0]]
    assert depth_inhibition(None, cfg).tolist() == [[0.0] * 4]
    with pytest.raises(ValueError, match="shape"):
        depth_inhibition(np.zeros((2, 4)), cfg)
    with pytest.raises(ValueError, match="dtype"):
        depth_inhibition(np.zeros((1, 4), dtype=bool), cfg)
    assert default_depth_table(2) == (0.0, 0.0, 1.0)


def test_layer2_spikes_strict():
    e = np.array([[0, 1, 2, 3]])
    assert layer2_spikes(e, 1.0, 0.0, 1.0).tolist() == [[False, False, False, True]]
    assert layer2_spikes(e, 0.0, np.array([[0, 0, 2, 0]]), 0.0).tolist() == [
        [False, True, False, True]]


def test_bin_centers_partial_last_bin():
    assert bin_centers(7, 3).tolist() == [1.0, 4.0, 6.0]
    assert bin_centers(10, 1).tolist() == [float(i) for i in range(10)]
    assert bin_centers(5, 10).tolist() == [2.0]
    assert bin_centers(20, 10).tolist() == [4.5, 14.5]
    with pytest.raises(ValueError):
        bin_centers(0, 1)


def test_bin_histogram_and_position_ties():
    assert bin_histogram(np.array([1, 2, 3, 4, 5, 6, 7]), 3).tolist() == [6, 15, 7]
    pos = position_from_histograms(np.array([0, 3, 3]), np.array([2, 2]),
                                   np.array([1.0, 4.0, 6.0]), np.array([0.5, 2.5]))
    assert pos.tolist() == [4.0, 0.5]


def test_polarity_code():
    assert [polarity_code(p) for p in ("both", "on", "off")] == [0, 1, 2]
    with pytest.raises(ValueError):
        polarity_code("x")


def test_filter_output_n_s3():
    out = FilterOutput(np.zeros(2), False, np.array([1, 2]), np.array([3]))
    assert out.n_s3 == 3 and out.s3 is None
