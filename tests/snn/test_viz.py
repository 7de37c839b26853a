"""spikefuse.snn.viz: pictures of the layers."""

from __future__ import annotations

import numpy as np
import pytest


def test_merge_outputs_hand_case():
    from spikefuse.snn.config import FilterOutput
    from spikefuse.snn.viz import merge_outputs

    a = np.zeros((2, 3), bool)
    b = np.zeros((2, 3), bool)
    a[0, 0] = b[1, 2] = True
    o1 = FilterOutput(np.array([0.5, 0.5]), True, np.array([1, 0]), np.array([1, 0, 0]), a, a, a)
    o2 = FilterOutput(np.array([2.0, 1.0]), False, np.array([0, 1]), np.array([0, 0, 1]), b, b,
                      b)
    m = merge_outputs([o1, o2])
    assert m.found and np.array_equal(m.position, [2.0, 1.0])
    assert m.row_hist.tolist() == [1, 1] and m.col_hist.tolist() == [1, 0, 1]
    assert m.s3.tolist() == [[True, False, False], [False, False, True]]
    assert not merge_outputs([o1, o2], found=[False, False]).found
    assert merge_outputs([o1._replace(s3=None), o2]).s3 is None
    with pytest.raises(ValueError, match="at least one"):
        merge_outputs([])
    with pytest.raises(ValueError, match="2 outputs"):
        merge_outputs([o1, o2], found=[True])
