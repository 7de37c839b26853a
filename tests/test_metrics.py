"""Localization metrics on hand-made streams."""

import math

import numpy as np
import pytest

from spikefuse.events import GroundTruth
from spikefuse.metrics import (
    f_beta,
    fused_latency_us,
    report_stream,
    score_outputs,
    tracking_accuracy,
)


def _truth():
    # visible at (100, 100) from 0 µs, absent from 3000 µs, labelled until 5000 µs
    return GroundTruth(np.array([0, 3000]), [[100, 100], [np.nan, np.nan]],
                       np.full((2, 4), np.nan), [True, False], labelled_until_us=5000)


def test_hand_computed_scores():
    t = np.array([1000, 2000, 2500, 3500, 4000, 6000])
    pos = np.array([[110, 100], [200, 100], [0, 0], [100, 100], [0, 0], [100, 100]])
    found = np.array([True, True, False, True, False, True])
    s = score_outputs(t, pos, found, _truth(), radius_px=50, duration_us=5000)
    # 6000 µs is past the labels: ignored. Claims: 1000 (10 px, right), 2000 (100 px, wrong),
    # 3500 (target absent, wrong).
    assert s.outputs == 3
    assert s.accuracy == pytest.approx(1 / 3)
    assert s.recall == pytest.approx(2 / 3)  # visible at 1000, 2000, 2500; claimed at two
    assert s.false_alarm_rate == pytest.approx(1 / 2)  # absent at 3500, 4000
    assert s.median_error_px == pytest.approx(55.0)  # median of 10 and 100
    assert s.throughput_hz == pytest.approx(3 / 5e-3)


def test_errors():
    with pytest.raises(ValueError, match="same N outputs"):
        score_outputs(np.arange(3), np.zeros((2, 2)), np.ones(3, bool), _truth())
    with pytest.raises(ValueError, match="radius_px"):
        score_outputs(np.arange(1), np.zeros((1, 2)), np.ones(1, bool), _truth(), radius_px=0)


def test_tracking_accuracy_hand_computed():
    # ticks every 500 µs from 0 to 4500; visible on 0..2500 (6 ticks)
    t = np.array([600, 1200, 2100])
    pos = np.array([[100, 120], [300, 100], [100, 100]])
    found = np.array([True, True, True])
    acc = tracking_accuracy(t, pos, found, _truth(), radius_px=50, tick_us=500)
    # tick 0, 500: no output yet (miss); 1000: output@600 (20 px, hit); 1500, 2000: output@1200
    # (200 px, miss); 2500: output@2100 (hit) → 2 of 6
    assert acc == pytest.approx(2 / 6)
    # a stale but not-found latest output is a miss
    acc = tracking_accuracy(np.array([0, 1000]), np.array([[100, 100], [100, 100]]),
                            np.array([True, False]), _truth(), radius_px=50, tick_us=500)
    assert acc == pytest.approx(2 / 6)
    with pytest.raises(ValueError, match="decrease"):
        tracking_accuracy(np.array([5, 1]), np.zeros((2, 2)), np.ones(2, bool), _truth())


def test_fused_latency_and_report():
    assert fused_latency_us(1000.0, 4) == 250.0
    assert np.isnan(fused_latency_us(10.0, 0))
    r = report_stream("x", np.array([1000, 2000]), np.array([[110, 100], [100, 100]]),
                      np.array([True, True]), np.array([300, 500]), _truth(),
                      duration_us=5000, tick_us=500)
    row = r.row()
    assert row["stream"] == "x" and row["accuracy"] == 1.0
    assert row["median_latency_ms"] == pytest.approx(0.4)
    assert row["tracking_accuracy"] == pytest.approx(4 / 6)  # ticks 1000..2500 hit


def test_f_beta_hand_cases():
    assert f_beta(0.5, 1.0) == pytest.approx(2 * 0.5 / 1.5)  # F1
    # β = 0.5: (1.25 · 0.8 · 0.4) / (0.25 · 0.8 + 0.4) = 0.4 / 0.6
    assert f_beta(0.8, 0.4, 0.5) == pytest.approx(0.4 / 0.6)
    assert f_beta(0.8, 0.4, 2.0) == pytest.approx(5 * 0.32 / (4 * 0.8 + 0.4))
    assert f_beta(float("nan"), 0.0) == 0.0  # visible, never answered: nothing right
    assert math.isnan(f_beta(1.0, float("nan")))  # never visible: undefined


def test_positions_must_be_n_by_2_and_ticks_whole_us():
    truth = GroundTruth(np.array([0, 1000]), np.array([[10.0, 10.0], [10.0, 10.0]]),
                        np.zeros((2, 4)), np.array([True, True]))
    t, found = np.array([0, 1000]), np.array([True, True])
    xy = np.array([[10.0, 10.0], [10.0, 10.0]])
    assert score_outputs(t, xy, found, truth).accuracy == 1.0
    with pytest.raises(ValueError, match=r"positions must be \(N, 2\)"):
        score_outputs(np.arange(3), np.zeros((2, 3)), np.ones(3, bool), truth)
    with pytest.raises(ValueError, match="tick_us"):
        tracking_accuracy(t, xy, found, truth, tick_us=0.5)
