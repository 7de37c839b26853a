"""Hand-computed micro-cases of the reference (Algorithm 1, docs/design.md's exact semantics)."""

from __future__ import annotations

import numpy as np
import pytest

from spikefuse.events import make_events
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.reference import algorithm1, counts_from_events, span_excitation

# epoch_us = 1000 µs makes the velocity bin |v| / 1000 px, so v = 1000·i px/s selects V[i] = i.
EPOCH = 1000


def cfg_for(h, w, **kw):
    return FilterConfig(h, w, epoch_us=EPOCH, **kw)


def survivors(out):
    return {(int(x), int(y)) for y, x in zip(*np.nonzero(out.s3), strict=True)}


@pytest.mark.parametrize("w", [1, 3, 6, 10, 14])
@pytest.mark.parametrize("i", [0, 1, 2, 5, 9, 10])
def test_horizontal_run_against_velocity_inhibition(w, i):
    """A run of w active pixels in one row, horizontal inhibition i (V[i] = i), no vertical
    inhibition: pixel x0+k has E_h = min(k+1, s) and E_v = 1, so exactly the pixels
    x0+i … x0+w−1 survive (none when i ≥ s)."""
    cfg = cfg_for(12, 40, span=10)
    c = np.zeros((12, 40), dtype=np.int32)
    x0, y0 = 7, 5
    c[y0, x0:x0 + w] = 1
    out = algorithm1(c, 1000.0 * i, 0.0, None, cfg)
    want = {(x, y0) for x in range(x0 + i, x0 + w)} if i < cfg.span else set()
    assert survivors(out) == want
    assert out.found == bool(want)
    assert int(out.row_hist.sum()) == len(want) == int(out.col_hist.sum())


@pytest.mark.parametrize("w", [2, 7, 12])
@pytest.mark.parametrize("i", [0, 3, 6])
def test_vertical_run_against_velocity_inhibition(w, i):
    """A vertical run at column x0, rows y0 … y0+w−1: E_v[y] = min(y0+w−y, s), so the inhibition
    eats the run's *bottom*: rows y0 … y0+w−1−i survive."""
    cfg = cfg_for(30, 9, span=10)
    c = np.zeros((30, 9), dtype=np.int32)
    x0, y0 = 4, 6
    c[y0:y0 + w, x0] = 1
    out = algorithm1(c, 0.0, 1000.0 * i, None, cfg)
    assert survivors(out) == {(x0, y) for y in range(y0, y0 + w - i)}


@pytest.mark.parametrize("theta", [0.0, 0.5, 1.0, 1.5, 2.0, 3.25])
def test_threshold_is_strict(theta):
    """A 8×4 block at x0 = 5, rows 2…5, horizontal inhibition 2: E_h = min(x−4, s) and
    E_v = 6−y inside it, so S_h ⟺ x−4 > 2+θ and S_v ⟺ 6−y > θ (strict)."""
    cfg = cfg_for(8, 30, span=10, threshold=theta)
    c = np.zeros((8, 30), dtype=np.int32)
    c[2:6, 5:13] = 1
    out = algorithm1(c, 2000.0, 0.0, None, cfg)
    want = {(x, y) for x in range(5, 13) for y in range(2, 6)
            if x - 4 > 2 + theta and 6 - y > theta}
    assert survivors(out) == want
    assert want or theta >= 3


def test_sensor_edges_zero_padding():
    """Runs touching the left, right, top and bottom edges: taps outside the sensor are zero."""
    cfg = cfg_for(8, 12, span=4)
    c = np.zeros((8, 12), dtype=np.int32)
    c[0, 0:5] = 1  # top-left, w = 5
    c[7, 8:12] = 1  # bottom-right, w = 4
    out = algorithm1(c, 2000.0, 0.0, None, cfg)  # i = 2
    assert survivors(out) == {(2, 0), (3, 0), (4, 0), (10, 7), (11, 7)}
    e_h, e_v = span_excitation(c, 4)
    assert e_h[0, :6].tolist() == [1, 2, 3, 4, 4, 3]
    assert e_v[:, 0].tolist() == [1, 0, 0, 0, 0, 0, 0, 0]
    assert e_v[4:, 9].tolist() == [1, 1, 1, 1]


def test_span_larger_than_sensor():
    cfg = cfg_for(3, 5, span=50, velocity_table=tuple(range(51)))
    c = np.zeros((3, 5), dtype=np.int32)
    c[1, :] = 1
    out = algorithm1(c, 3000.0, 0.0, None, cfg)
    assert survivors(out) == {(3, 1), (4, 1)}


def test_depth_inhibition_on_a_block_and_unknown_depth():
    """A w×h block with uniform I_d = D: S_h needs x ≥ x0 + D, S_v needs y ≤ y0+h−1−D, so the
    survivors are a (w−D)×(h−D) rectangle; unknown depth (NaN, 0, negative) gives D[0] = 0."""
    cfg = cfg_for(40, 60, span=10)
    c = np.zeros((40, 60), dtype=np.int32)
    c[5:17, 4:16] = 1  # block A: 12 × 12 at x0 = 4, y0 = 5
    c[22:34, 40:52] = 1  # block B
    depth = np.full((40, 60), np.nan)
    depth[:, :30] = 5.5  # bin 5 → D = 6 over block A
    depth[30:, 30:] = -2.0  # negative: unknown
    depth[:30, 30:] = 0.0  # zero: unknown
    out = algorithm1(c, 0.0, 0.0, depth, cfg)
    a = {(x, y) for x in range(4 + 6, 16) for y in range(5, 17 - 6)}
    b = {(x, y) for x in range(40, 52) for y in range(22, 34)}
    assert survivors(out) == a | b
    out_none = algorithm1(c, 0.0, 0.0, None, cfg)
    assert len(survivors(out_none)) == 2 * 144


def test_binarize_off_counts_events():
    cfg_b = cfg_for(20, 20, span=10)
    cfg_c = cfg_for(20, 20, span=10, binarize=False)
    c = np.zeros((20, 20), dtype=np.int32)
    c[10, 5] = 5
    assert not algorithm1(c, 3000.0, 3000.0, None, cfg_b).found  # E = 1 ≤ 3
    out = algorithm1(c, 3000.0, 3000.0, None, cfg_c)  # E = 5 > 3 at the pixel only
    assert survivors(out) == {(5, 10)}
    assert out.position.tolist() == [5.0, 10.0]


def test_ties_lowest_index_and_histogram_bins():
    cfg = cfg_for(10, 11, span=3)
    c = np.zeros((10, 11), dtype=np.int32)
    c[1, 2] = 1
    c[3, 5] = 1
    out = algorithm1(c, 0.0, 0.0, None, cfg)
    assert survivors(out) == {(2, 1), (5, 3)}
    assert out.position.tolist() == [2.0, 1.0]
    binned = algorithm1(c, 0.0, 0.0, None, cfg_for(10, 11, span=3, hist_bin=4))
    assert binned.col_hist.tolist() == [1, 1, 0]  # bins [0-3], [4-7], [8-10]
    assert binned.row_hist.tolist() == [2, 0, 0]
    assert binned.position.tolist() == [1.5, 1.5]
    c[9, 10] = 1
    c[8, 10] = 1
    last = algorithm1(c, 0.0, 0.0, None, cfg_for(10, 11, span=3, hist_bin=4))
    assert last.col_hist.tolist() == [1, 1, 2] and last.position[0] == 9.0  # partial bin 8…10


def test_nothing_survives_reports_bin_zero():
    cfg = cfg_for(9, 13, hist_bin=4)
    out = algorithm1(np.zeros((9, 13), dtype=np.int32), 0.0, 0.0, None, cfg)
    assert not out.found
    assert out.position.tolist() == [1.5, 1.5]
    assert out.row_hist.dtype == np.int64 and out.row_hist.shape == (3,)
    assert out.col_hist.shape == (4,)
    assert out.s3.dtype == bool and out.s3.shape == (9, 13) and not out.s3.any()


@pytest.mark.parametrize(("min_activity", "found"), [(1, True), (3, True), (4, False)])
def test_min_activity(min_activity, found):
    cfg = cfg_for(5, 20, span=10, min_activity=min_activity)
    c = np.zeros((5, 20), dtype=np.int32)
    c[2, 3:8] = 1  # w = 5, i = 2 → 3 survivors
    out = algorithm1(c, 2000.0, 0.0, None, cfg)
    assert len(survivors(out)) == 3
    assert out.found == found
    assert out.row_hist.sum() == 3


def test_layer_maps_are_consistent():
    rng = np.random.default_rng(3)
    cfg = cfg_for(17, 33, span=5)
    c = rng.integers(0, 3, size=(17, 33)).astype(np.int32)
    out = algorithm1(c, 2000.0, 1000.0, None, cfg)
    assert np.array_equal(out.s3, out.s_h & out.s_v)
    assert out.row_hist.tolist() == out.s3.sum(axis=1).tolist()
    assert out.col_hist.tolist() == out.s3.sum(axis=0).tolist()


@pytest.mark.parametrize(("polarity", "count"), [("both", 3), ("on", 2), ("off", 1)])
def test_counts_from_events_polarity(polarity, count):
    cfg = FilterConfig(4, 5, polarity=polarity)
    ev = make_events([0, 1, 2], [1, 1, 4], [2, 2, 3], [1, 0, 1])
    c = counts_from_events(ev, cfg)
    assert c.dtype == np.int32 and c.shape == (4, 5)
    assert int(c.sum()) == count
    if polarity == "on":
        assert c[2, 1] == 1 and c[3, 4] == 1


def test_polarity_changes_the_filter_output():
    ev = make_events(np.arange(6), [3, 4, 5, 6, 7, 8], [2] * 6, [1, 1, 1, 0, 0, 0])
    on = FilterConfig(5, 12, span=4, epoch_us=EPOCH, polarity="on")
    out = algorithm1(counts_from_events(ev, on), 1000.0, 0.0, None, on)
    assert survivors(out) == {(4, 2), (5, 2)}


def test_input_validation():
    cfg = FilterConfig(4, 5)
    with pytest.raises(ValueError, match="shape"):
        algorithm1(np.zeros((5, 4), dtype=np.int32), 0, 0, None, cfg)
    with pytest.raises(ValueError, match="integer"):
        algorithm1(np.zeros((4, 5)), 0, 0, None, cfg)
    with pytest.raises(ValueError, match="non-negative"):
        algorithm1(-np.ones((4, 5), dtype=np.int32), 0, 0, None, cfg)
    with pytest.raises(ValueError, match="numpy"):
        algorithm1([[0] * 5] * 4, 0, 0, None, cfg)
    with pytest.raises(ValueError, match="NaN"):
        algorithm1(np.zeros((4, 5), dtype=np.int32), float("nan"), 0, None, cfg)
    with pytest.raises(ValueError, match="depth"):
        algorithm1(np.zeros((4, 5), dtype=np.int32), 0, 0, np.zeros((4, 4)), cfg)
    with pytest.raises(ValueError, match="outside"):
        counts_from_events(make_events([0], [5], [0]), cfg)
    with pytest.raises(ValueError, match="structured"):
        counts_from_events(np.zeros(3), cfg)
