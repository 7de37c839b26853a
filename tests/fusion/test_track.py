"""``track_recording``: its inputs are checked before the filter or the CNN runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikefuse.events import Recording, make_events
from spikefuse.fusion.track import track_recording
from spikefuse.snn.config import FilterConfig


def _never(*_):
    raise AssertionError("the CNN ran before the inputs were checked")


@pytest.mark.parametrize("kwargs, match", [
    ({"cnn_latency_us": 0.5}, "cnn_latency_us must be a whole number"),
    ({"cnn_latency_us": 63000.9}, "cnn_latency_us must be a whole number"),
    ({"cnn_latency_us": math.inf}, "cnn_latency_us"),
    ({"snn_latency_us": math.nan}, "snn_latency_us"),
    ({"radius_px": -5.0}, "radius_px"),
    ({"max_epochs": 0}, "max_epochs"),
    ({}, "no RGB frames"),
])
def test_bad_inputs_fail_before_anything_runs(kwargs, match, monkeypatch):
    import spikefuse.fusion.track as track

    monkeypatch.setattr(track, "run_filter", _never)
    rec = Recording(make_events(np.arange(10) * 100, np.arange(10), np.arange(10)), (16, 12))
    args = {"cnn_latency_us": 63_000, **kwargs}
    with pytest.raises(ValueError, match=match):
        track_recording(rec, FilterConfig(width=16, height=12), _never, **args)
