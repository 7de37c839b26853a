"""The event dtype, conversion and validation."""

import numpy as np
import pytest

from spikefuse.events import EVENT_DTYPE, as_events, make_events, validate_events


def test_make_events_fields_and_polarity():
    ev = make_events([0, 5, 5], [1, 2, 3], [4, 5, 6], [1, -1, 0])
    assert ev.dtype == EVENT_DTYPE
    assert ev["t"].tolist() == [0, 5, 5]
    assert ev["x"].tolist() == [1, 2, 3]
    assert ev["y"].tolist() == [4, 5, 6]
    assert ev["p"].tolist() == [1, 0, 0]


def test_make_events_rejects_bad_fields():
    with pytest.raises(ValueError, match="same length"):
        make_events([0, 1], [0], [0, 0])
    with pytest.raises(ValueError, match="outside uint16"):
        make_events([0], [-1], [0])
    with pytest.raises(ValueError, match="non-integer"):
        make_events([0.5], [0], [0])
    with pytest.raises(ValueError, match="'p'"):
        make_events([0], [0], [0], [3])


def test_as_events_accepts_tonic_layout_and_keeps_identity():
    tonic = np.zeros(4, dtype=[("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "?")])
    tonic["x"] = [0, 1, 2, 3]
    tonic["t"] = [10, 20, 30, 40]
    tonic["p"] = [True, False, True, False]
    ev = as_events(tonic)
    assert ev.dtype == EVENT_DTYPE
    assert ev["x"].tolist() == [0, 1, 2, 3]
    assert ev["t"].tolist() == [10, 20, 30, 40]
    assert ev["p"].tolist() == [1, 0, 1, 0]
    assert as_events(ev) is ev


def test_as_events_names_missing_field():
    arr = np.zeros(2, dtype=[("t", "<i8"), ("x", "<u2")])
    with pytest.raises(ValueError, match=r"missing field\(s\) \['y'\]"):
        as_events(arr)
    with pytest.raises(ValueError, match="structured array"):
        as_events(np.zeros(3))


def test_validate_events_names_each_problem():
    ev = make_events([0, 10, 20], [0, 1, 2], [0, 1, 2])
    assert validate_events(ev, (3, 3)) is ev
    with pytest.raises(ValueError, match="numpy structured array"):
        validate_events([1, 2, 3])
    with pytest.raises(ValueError, match="missing field"):
        validate_events(np.zeros(2, dtype=[("t", "<i8"), ("x", "<u2"), ("y", "<u2")]))
    wrong = np.zeros(2, dtype=[("t", "<f8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")])
    with pytest.raises(ValueError, match="'t' has dtype float64"):
        validate_events(wrong)
    with pytest.raises(ValueError, match="event 2 has x=2 outside the sensor"):
        validate_events(ev, (2, 3))
    with pytest.raises(ValueError, match="event 2 has y=2 outside the sensor"):
        validate_events(ev, (3, 2))
    dec = make_events([0, 10, 5], [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="timestamps decrease at event 2"):
        validate_events(dec)
    with pytest.raises(ValueError, match="sensor_size"):
        validate_events(ev, (0, 3))


def test_validate_events_empty_is_valid():
    ev = make_events([], [], [])
    assert validate_events(ev, (4, 4)).size == 0
