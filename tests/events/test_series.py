"""Sample-and-hold: the latest reading at or before t, the first one before any came."""

import numpy as np
import pytest

from spikefuse.events import SampleHoldSeries


def test_at_holds_latest_reading():
    s = SampleHoldSeries(np.array([100, 200, 200, 500]), np.array([1.0, 2.0, 3.0, 4.0]))
    assert s.at(0) == 1.0  # before the first reading: the first reading
    assert s.at(100) == 1.0
    assert s.at(199) == 1.0
    assert s.at(200) == 3.0  # equal timestamps: the last of them
    assert s.at(499) == 3.0
    assert s.at(10**9) == 4.0
    assert s.at_many(np.array([0, 250, 500])).tolist() == [1.0, 3.0, 4.0]
    assert len(s) == 4


def test_values_may_be_lazy_sequences():
    class Lazy:
        def __len__(self):
            return 3

        def __getitem__(self, i):
            return np.full((2, 2), i)

    s = SampleHoldSeries(np.array([0, 10, 20]), Lazy(), name="depth")
    assert s.at(15).tolist() == [[1, 1], [1, 1]]
    assert s.at_many(np.array([0, 25])).shape == (2, 2, 2)
    mem = s.to_memory()
    assert isinstance(mem.values, np.ndarray) and mem.values.shape == (3, 2, 2)
    assert mem.values[2].tolist() == [[2, 2], [2, 2]]


def test_rejects_bad_series():
    with pytest.raises(ValueError, match="non-empty"):
        SampleHoldSeries(np.array([], dtype=np.int64), np.array([]))
    with pytest.raises(ValueError, match="2 timestamps but 3 readings"):
        SampleHoldSeries(np.array([0, 1]), np.zeros(3))
    with pytest.raises(ValueError, match="decrease at reading 2"):
        SampleHoldSeries(np.array([0, 5, 4]), np.zeros(3), name="imu")
    with pytest.raises(ValueError, match="integer µs"):
        SampleHoldSeries(np.array([0.5, 1.0]), np.zeros(2))
