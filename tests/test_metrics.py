"""Localization metrics on hand-made streams."""

import numpy as np
import pytest

from spikefuse.events import GroundTruth
from spikefuse.metrics import score_outputs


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
