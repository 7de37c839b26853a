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


def test_threshold_sweep_hand_computed():
    from spikefuse.metrics import best_threshold, threshold_sweep

    visible = np.array([1, 1, 1, 0, 0, 1], dtype=bool)
    score = np.array([0.9, 0.45, 0.6, 0.7, 0.2, 0.3])
    error = np.array([10.0, 20.0, 80.0, np.nan, np.nan, np.nan])  # the third box is elsewhere
    rows = threshold_sweep(visible, score, error, np.array([0.5, 0.4, 0.8]), radius_px=50.0)
    assert [r["threshold"] for r in rows] == [0.4, 0.5, 0.8]
    # 0.4: claims 0.9 (hit), 0.45 (hit), 0.6 (elsewhere), 0.7 (absent): 2 hits, 2 wrong, 2 missed
    assert {k: rows[0][k] for k in ("hits", "wrong_claims", "misses")} == \
        {"hits": 2, "wrong_claims": 2, "misses": 2}
    assert rows[0]["recall"] == 0.5 and rows[0]["f1"] == pytest.approx(4 / 8)
    # 0.5: 1 hit (0.9), wrong 0.6 and 0.7, 3 missed: F1 2 / 7
    assert (rows[1]["hits"], rows[1]["wrong_claims"], rows[1]["misses"]) == (1, 2, 3)
    assert rows[1]["f1"] == pytest.approx(2 / 7)
    # 0.8: 1 hit, nothing wrong, 3 missed: F1 2 / 5
    assert rows[2]["f1"] == pytest.approx(2 / 5)
    assert best_threshold(rows)["threshold"] == 0.4
    # equal F1: the higher threshold (fewer claims)
    assert best_threshold([{"threshold": 0.3, "f1": 0.5}, {"threshold": 0.6, "f1": 0.5},
                           {"threshold": 0.9, "f1": float("nan")}])["threshold"] == 0.6
    with pytest.raises(ValueError, match="no threshold"):
        best_threshold(threshold_sweep(np.zeros(2, bool), np.zeros(2), np.full(2, np.nan),
                                       np.array([0.5])))
    with pytest.raises(ValueError, match="one length"):
        threshold_sweep(visible, score[:3], error, np.array([0.5]))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        threshold_sweep(visible, score, error, np.array([1.5]))
