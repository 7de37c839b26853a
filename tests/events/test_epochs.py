"""Epoch slicing (views, boundaries) and count frames."""

import numpy as np
import pytest

from spikefuse.events import (
    CountFrameBuffer,
    count_frame,
    count_frames,
    iter_epochs,
    make_events,
    slice_time,
)
from spikefuse.events.epochs import epoch_edges


def _random_events(rng, n, width, height, t_max):
    t = np.sort(rng.integers(0, t_max, n))
    return make_events(t, rng.integers(0, width, n), rng.integers(0, height, n),
                       rng.integers(0, 2, n))


def test_epochs_are_views_and_partition_the_stream(rng):
    ev = _random_events(rng, 5000, 40, 30, 100_000)
    epochs = list(iter_epochs(ev, 3780))
    assert sum(len(e.events) for e in epochs) == ev.size
    for e in epochs:
        assert e.t_end_us - e.t_start_us == 3780
        assert e.events.base is ev or np.shares_memory(e.events, ev) or e.events.size == 0
        if e.events.size:
            assert e.events["t"].min() >= e.t_start_us
            assert e.events["t"].max() < e.t_end_us
    assert epochs[0].t_start_us == ev["t"][0]
    assert epochs[-1].t_start_us <= ev["t"][-1] < epochs[-1].t_end_us


def test_epoch_boundaries_hand_case():
    ev = make_events([0, 9, 10, 19, 20, 45], [0] * 6, [0] * 6)
    sizes = [len(e.events) for e in iter_epochs(ev, 10, t_start_us=0)]
    assert sizes == [2, 2, 1, 0, 1]
    assert epoch_edges(0, 45, 10).tolist() == [0, 10, 20, 30, 40, 50]
    assert [e.index for e in iter_epochs(ev, 10, 0)] == [0, 1, 2, 3, 4]


def test_explicit_range_includes_empty_epochs():
    ev = make_events([100], [0], [0])
    epochs = list(iter_epochs(ev, 50, t_start_us=0, t_end_us=300))
    assert len(epochs) == 7
    assert [len(e.events) for e in epochs] == [0, 0, 1, 0, 0, 0, 0]
    assert list(iter_epochs(make_events([], [], []), 50)) == []


def test_bad_epoch_duration():
    ev = make_events([0], [0], [0])
    for bad in (0, -5, 2.5, True):
        with pytest.raises(ValueError, match="epoch_us"):
            list(iter_epochs(ev, bad))


def test_slice_time_is_half_open_view(rng):
    ev = _random_events(rng, 1000, 10, 10, 10_000)
    part = slice_time(ev, 2000, 3000)
    assert np.shares_memory(part, ev)
    mask = (ev["t"] >= 2000) & (ev["t"] < 3000)
    assert np.array_equal(part, ev[mask])


def test_count_frame_matches_bincount(rng):
    ev = _random_events(rng, 20_000, 33, 17, 1000)
    frame = count_frame(ev, (33, 17))
    ref = np.bincount(ev["y"].astype(int) * 33 + ev["x"], minlength=33 * 17).reshape(17, 33)
    assert frame.dtype == np.int32 and frame.shape == (17, 33)
    assert np.array_equal(frame, ref)
    buf = np.full((17, 33), 7, dtype=np.int32)
    assert count_frame(ev[:0], (33, 17), out=buf) is buf and not buf.any()


def test_count_frame_errors():
    ev = make_events([0], [5], [0])
    with pytest.raises(ValueError, match="outside the sensor"):
        count_frame(ev, (5, 5))
    with pytest.raises(ValueError, match="int32 array of shape"):
        count_frame(ev, (6, 6), out=np.zeros((6, 6), dtype=np.int64))


def test_count_frames_stack_sums_to_total(rng):
    ev = _random_events(rng, 3000, 8, 6, 50_000)
    frames = count_frames(ev, (8, 6), 3780)
    assert frames.shape[1:] == (6, 8)
    assert frames.sum() == ev.size
    assert np.array_equal(frames.sum(axis=0), count_frame(ev, (8, 6)))


def test_count_frame_buffer_equals_fresh_frames(rng):
    ev = _random_events(rng, 30_000, 21, 13, 200_000)
    buf = CountFrameBuffer((21, 13))
    for e in iter_epochs(ev, 1000):  # sparse and (via the fill fallback) dense epochs alike
        assert np.array_equal(buf.update(e.events), count_frame(e.events, (21, 13)))
    bad = make_events([0], [21], [0])
    with pytest.raises(ValueError, match="outside the sensor"):
        buf.update(bad)
    assert not buf.frame.any()


def test_epochs_refuse_unsorted_events_and_bad_epochs():
    ev = make_events([0, 500, 200], [1, 2, 3], [1, 1, 1])
    with pytest.raises(ValueError, match="t decreases at event 2"):
        list(iter_epochs(ev, 100))
    sorted_ev = make_events([0, 200, 500], [1, 2, 3], [1, 1, 1])
    for bad in (float("inf"), None, 0, 2.5):
        with pytest.raises(ValueError, match="epoch_us"):
            list(iter_epochs(sorted_ev, bad))


def test_count_frame_refuses_negative_coordinates_of_signed_arrays():
    ev = np.zeros(2, dtype=[("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("p", "i1")])
    ev["x"] = [3, -1]
    with pytest.raises(ValueError, match=r"event 1 at \(x=-1"):
        count_frame(ev, (8, 8))


def test_count_frame_buffer_copies_the_events_it_must_uncount():
    buf = CountFrameBuffer((8, 8))
    ev = make_events([0, 1], [1, 2], [1, 1])
    buf.update(ev)
    ev["x"] = [5, 6]  # the caller reuses its array
    frame = buf.update(ev).copy()
    assert frame.sum() == 2 and frame[1, 5] == 1 and frame[1, 6] == 1 and frame[1, 1] == 0
