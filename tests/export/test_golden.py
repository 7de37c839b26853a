"""Golden vector sources and formats."""

from __future__ import annotations

import numpy as np

from spikefuse.export.fixed_point import fixed_point_epoch, quantize_filter
from spikefuse.export.golden import (
    FILTER_MAGIC,
    _rle,
    random_epochs,
    reference_output,
    synthetic_epochs,
    write_filter_vectors,
)
from spikefuse.snn.config import FilterConfig, depth_bins, velocity_bin
from spikefuse.snn.reference import counts_from_events

CFG = FilterConfig(height=24, width=40, span=5, hist_bin=4)


def test_rle_hand_case():
    assert _rle(np.array([0, 0, 3, 3, 3, 1])) == [2, 0, 3, 3, 1, 1]
    assert _rle(np.zeros(0)) == []


def test_random_epochs_are_seeded_and_varied():
    a, b = random_epochs(CFG, 6, seed=3), random_epochs(CFG, 6, seed=3)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.events, y.events) and (x.v_h, x.v_v) == (y.v_h, y.v_v)
    assert a[0].events.size == 0
    assert any(e.depth is not None for e in a)
    assert not np.array_equal(a[1].events, random_epochs(CFG, 6, seed=4)[1].events)
    for e in a:  # inside the sensor, time-sorted
        if e.events.size:
            assert e.events["x"].max() < CFG.width and e.events["y"].max() < CFG.height
            assert np.all(np.diff(e.events["t"]) >= 0)


def test_reference_output_agrees_with_the_integer_reference():
    qf, _ = quantize_filter(CFG, 3)
    for ep in random_epochs(CFG, 6, seed=1) + synthetic_epochs(CFG, 3, seed=1):
        ref = reference_output(qf, ep)
        kv = (velocity_bin(ep.v_h, CFG), velocity_bin(ep.v_v, CFG))
        got = fixed_point_epoch(counts_from_events(ep.events, CFG), kv,
                                None if ep.depth is None else depth_bins(ep.depth, CFG), qf)
        for name in ref._fields:
            assert np.array_equal(np.asarray(getattr(got, name)),
                                  np.asarray(getattr(ref, name))), name


def test_filter_vector_file_layout(tmp_path):
    qf, _ = quantize_filter(CFG, 0)
    eps = random_epochs(CFG, 3, seed=2)
    summary = write_filter_vectors(tmp_path / "g.txt", qf, eps)
    lines = (tmp_path / "g.txt").read_text().splitlines()
    assert lines[0] == FILTER_MAGIC
    assert lines[1].startswith("params 40 24 5 1 0 4 1 3780 ")
    assert lines[2].startswith("velocity_samples ") and lines[3].startswith("depth_samples ")
    assert lines[4] == "epochs 3"
    assert summary["epochs"] == 3 and summary["events"] == sum(e.events.size for e in eps)
    expects = [ln for ln in lines if ln.startswith("expect ")]
    assert len(expects) == 3
    maps = [ln.split() for ln in lines if ln.startswith("maps_rle ")]
    assert all(sum(int(c) for c in m[2::2]) == 24 * 40 for m in maps)
