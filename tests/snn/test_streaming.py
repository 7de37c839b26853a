"""StreamingFilter: every path equals the reference bit for bit; recordings; errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from spikefuse.events import (
    CameraIntrinsics,
    ImuData,
    Recording,
    SampleHoldSeries,
    make_events,
    self_velocity_series,
)
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.reference import algorithm1, counts_from_events
from spikefuse.snn.streaming import (
    StreamingFilter,
    default_sparse_max_events,
    epoch_inputs,
    min_spiking_excitation,
    velocity_source,
)

SIZES = [(1, 1), (5, 7), (17, 33), (2, 65), (40, 3), (31, 64), (24, 130), (48, 200)]


def random_case(rng: np.random.Generator):
    """A seeded random epoch: config, events, velocities, depth."""
    h, w = SIZES[int(rng.integers(len(SIZES)))]
    if rng.random() < 0.3:
        h, w = int(rng.integers(1, 50)), int(rng.integers(1, 150))
    span = int(rng.integers(1, 16)) if rng.random() < 0.8 else int(rng.integers(16, 140))
    kw = {}
    r = rng.random()
    if r < 0.3:  # non-default integer table, other length
        kw["velocity_table"] = tuple(
            float(v) for v in np.cumsum(np.r_[0, rng.integers(0, 4, int(rng.integers(0, 14)))]))
    elif r < 0.4:  # non-integer table
        kw["velocity_table"] = tuple(np.cumsum(np.r_[0.0, rng.uniform(0, 2.5, 6)]).tolist())
    if rng.random() < 0.3:
        kw["depth_table"] = tuple(
            float(v) for v in np.cumsum(rng.integers(0, 3, int(rng.integers(1, 8)))))
    cfg = FilterConfig(
        h, w, span=span,
        threshold=float(rng.choice([0.0, 0.0, 0.5, 1.0, 2.0, -0.5, -1.0, -2.5])),
        binarize=bool(rng.random() < 0.7),
        epoch_us=int(rng.choice([1000, 3780])),
        velocity_step_px=float(rng.choice([1.0, 0.5, 2.0])),
        depth_step_m=float(rng.choice([1.0, 0.5])),
        hist_bin=int(rng.choice([1, 1, 2, 3, 10])),
        min_activity=int(rng.integers(1, 4)),
        polarity=str(rng.choice(["both", "both", "on", "off"])),
        **kw,
    )
    kind = rng.random()
    if kind < 0.1:
        n = 0  # empty epoch
    elif kind < 0.25:  # many events per pixel
        n = int(rng.integers(1, 400))
    else:
        n = int(rng.integers(1, max(2, min(3 * h * w, 3000))))
    if kind < 0.25 and n:
        px = rng.integers(0, w, 5)
        py = rng.integers(0, h, 5)
        pick = rng.integers(0, 5, n)
        x, y = px[pick], py[pick]
    else:
        x, y = rng.integers(0, w, n), rng.integers(0, h, n)
    ev = make_events(np.sort(rng.integers(0, 3780, n)), x, y, rng.integers(0, 2, n))
    depth = None
    if rng.random() < 0.4:
        depth = rng.uniform(-1.0, 20.0, (h, w))
        depth[rng.random((h, w)) < 0.2] = np.nan
        depth[rng.random((h, w)) < 0.1] = 0.0
        if rng.random() < 0.3:
            depth = depth.astype(np.float32)
    v_h, v_v = (float(v) for v in rng.uniform(0, 5000, 2) * (rng.random(2) < 0.8))
    return cfg, ev, v_h, v_v, depth


def assert_same(out, ref, maps):
    assert out.position.dtype == np.float64 and out.position.shape == (2,)
    assert np.array_equal(out.position, ref.position)
    assert out.found == ref.found
    assert out.row_hist.dtype == np.int64 and np.array_equal(out.row_hist, ref.row_hist)
    assert np.array_equal(out.col_hist, ref.col_hist)
    if maps:
        assert np.array_equal(out.s_h, ref.s_h)
        assert np.array_equal(out.s_v, ref.s_v)
        assert np.array_equal(out.s3, ref.s3)
    else:
        assert out.s_h is None and out.s_v is None and out.s3 is None


def paths_for(cfg):
    paths = ["auto", "dense"]
    if cfg.threshold >= 0:
        paths.append("sparse")
    if cfg.binarize:
        paths.append("bitset")
    return paths


@pytest.mark.parametrize("seed", range(8))
def test_all_paths_equal_reference_random(seed):
    """8 × 30 = 240 seeded random epochs, every path, maps on and off, pushes split in chunks,
    followed by an empty epoch (state fully reset)."""
    rng = np.random.default_rng(1000 + seed)
    for _ in range(30):
        cfg, ev, v_h, v_v, depth = random_case(rng)
        ref = algorithm1(counts_from_events(ev, cfg), v_h, v_v, depth, cfg)
        empty = algorithm1(np.zeros((cfg.height, cfg.width), np.int32), v_h, v_v, depth, cfg)
        for path in paths_for(cfg):
            for maps in (False, True):
                budget = int(rng.integers(0, 60)) if path == "auto" else None
                f = StreamingFilter(cfg, path=path, return_maps=maps, sparse_max_events=budget)
                cuts = np.sort(rng.integers(0, ev.size + 1, 2))
                for part in np.split(ev, cuts):
                    f.push(part)
                assert_same(f.end_epoch(v_h, v_v, depth), ref, maps)
                assert_same(f.end_epoch(v_h, v_v, depth), empty, maps)


def test_auto_switches_mid_epoch_and_stays_exact():
    rng = np.random.default_rng(5)
    cfg = FilterConfig(30, 70, span=6)
    ev = make_events(np.arange(500), rng.integers(0, 70, 500), rng.integers(0, 30, 500))
    ref = algorithm1(counts_from_events(ev, cfg), 300.0, 200.0, None, cfg)
    for binarize in (True, False):
        c = dataclasses.replace(cfg, binarize=binarize)
        r = algorithm1(counts_from_events(ev, c), 300.0, 200.0, None, c)
        f = StreamingFilter(c, sparse_max_events=100)
        f.push(ev[:50])
        f.push(ev[50:])
        assert_same(f.end_epoch(300.0, 200.0), r, False)
        assert f.last_path == ("bitset" if binarize else "dense")
        f.push(ev[:50])
        f.end_epoch(300.0, 200.0)
        assert f.last_path == "sparse"
    assert ref.found


def test_process_epoch_plans_the_path_up_front():
    rng = np.random.default_rng(6)
    cfg = FilterConfig(30, 70, span=6)
    big = make_events(np.arange(400), rng.integers(0, 70, 400), rng.integers(0, 30, 400))
    f = StreamingFilter(cfg, sparse_max_events=100)
    f._plan(big.size)  # what process_epoch does first
    f.push(big)
    assert f._st[1] == 0  # nothing was scattered
    f.end_epoch(300.0, 200.0)
    out = f.process_epoch(big, 300.0, 200.0)
    assert f.last_path == "bitset"
    assert_same(out, algorithm1(counts_from_events(big, cfg), 300.0, 200.0, None, cfg), False)
    f.process_epoch(big[:100], 300.0, 200.0)
    assert f.last_path == "sparse"


def test_negative_threshold_never_sparse():
    cfg = FilterConfig(6, 9, threshold=-0.5, span=3)
    with pytest.raises(ValueError, match="threshold"):
        StreamingFilter(cfg, path="sparse")
    f = StreamingFilter(cfg)
    out = f.end_epoch(0.0, 0.0)  # every neuron spikes: 0 − 0 − 0 > −0.5
    assert out.found and out.row_hist.tolist() == [9] * 6
    assert f.last_path == "bitset"


def test_min_spiking_excitation_matches_float_test():
    for i_v, i_d, theta in [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (2.5, 1.0, 0.5), (0.1, 0.2, -0.7),
                            (0.0, 0.0, -3.0), (20.0, 0.0, 0.0)]:
        t = min_spiking_excitation(i_v, i_d, theta, 10)
        for e in range(12):
            assert (e >= t and e <= 10) == ((float(e) - i_v) - i_d > theta and e <= 10)


def test_default_budget_scales_with_sensor():
    assert default_sparse_max_events(FilterConfig(480, 640)) > default_sparse_max_events(
        FilterConfig(260, 346))
    assert default_sparse_max_events(FilterConfig(1, 1)) >= 1


def test_pending_events_and_polarity():
    f = StreamingFilter(FilterConfig(4, 4, polarity="off"))
    f.push(make_events([0, 1, 2], [0, 1, 2], [0, 0, 0], [1, 0, 0]))
    assert f.pending_events == 2
    f.end_epoch()
    assert f.pending_events == 0


def test_push_validation_applies_nothing():
    cfg = FilterConfig(4, 5, span=2)
    f = StreamingFilter(cfg, return_maps=True)
    with pytest.raises(ValueError, match="outside"):
        f.push(make_events([0, 1], [1, 5], [0, 0]))
    with pytest.raises(ValueError, match="structured"):
        f.push(np.zeros(3))
    with pytest.raises(ValueError, match="integer"):
        f.push_arrays(np.zeros(2), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="non-negative"):
        f.push_arrays(np.array([-1, 0]), np.array([0, 0]), np.array([1, 1]))
    assert f.pending_events == 0
    assert not f.end_epoch().s_h.any()


def test_failed_end_epoch_keeps_state():
    cfg = FilterConfig(6, 8, span=3)
    ev = make_events([0, 1, 2, 3], [1, 2, 3, 4], [3, 3, 3, 3])
    f = StreamingFilter(cfg)
    f.push(ev)
    with pytest.raises(ValueError, match="depth"):
        f.end_epoch(0.0, 0.0, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        f.end_epoch(float("nan"), 0.0)
    out = f.end_epoch(0.0, 0.0)
    ref = algorithm1(counts_from_events(ev, cfg), 0.0, 0.0, None, cfg)
    assert_same(out, ref, False)


def test_reset_drops_pending_events():
    cfg = FilterConfig(6, 8, span=3)
    for path in ("sparse", "bitset", "dense"):
        f = StreamingFilter(cfg, path=path)
        f.push(make_events([0, 1], [1, 2], [3, 3]))
        f.reset()
        assert not f.end_epoch().found


def test_constructor_validation():
    cfg = FilterConfig(4, 4, binarize=False)
    with pytest.raises(ValueError, match="path"):
        StreamingFilter(cfg, path="fast")
    with pytest.raises(ValueError, match="binarize"):
        StreamingFilter(cfg, path="bitset")
    with pytest.raises(ValueError, match="sparse_max_events"):
        StreamingFilter(cfg, sparse_max_events=-1)
    with pytest.raises(ValueError, match="FilterConfig"):
        StreamingFilter({"height": 4})


# ---- recordings ----------------------------------------------------------------------------


def make_recording(rng, h=20, w=30, n=4000, t_end=40_000, **streams):
    t = np.sort(rng.integers(0, t_end, n))
    ev = make_events(t, rng.integers(0, w, n), rng.integers(0, h, n), rng.integers(0, 2, n))
    return Recording(ev, (w, h), **streams), ev


def reference_run(rec, ev, cfg, velocity, depth):
    """Per-epoch reference with explicitly sampled-and-held inputs at epoch starts."""
    t0 = rec.t_start_us
    outs = []
    k = 0
    while t0 + k * cfg.epoch_us <= rec.t_end_us:
        a, b = t0 + k * cfg.epoch_us, t0 + (k + 1) * cfg.epoch_us
        sel = ev[(ev["t"] >= a) & (ev["t"] < b)]
        v = velocity(a)
        d = depth(a) if depth else None
        outs.append((b, algorithm1(counts_from_events(sel, cfg), v[0], v[1], d, cfg)))
        k += 1
    return outs


def compare_runs(got, want):
    assert len(got) == len(want) and len(got) > 3
    for (t_a, a), (t_b, b) in zip(got, want, strict=True):
        assert t_a == t_b
        assert_same(a, b, False)


def test_run_with_self_velocity_and_depth(rng):
    h, w = 20, 30
    vel = SampleHoldSeries(np.array([5_000, 12_000, 30_000]),
                           np.array([[0.0, 0.0], [2500.0, 300.0], [600.0, 4000.0]]))
    d0 = np.full((h, w), 4.5)
    d1 = np.full((h, w), np.nan)
    d1[:, :10] = 1.5
    depth = SampleHoldSeries(np.array([8_000, 20_000]), np.stack([d0, d1]), name="depth")
    rec, ev = make_recording(rng, h, w, self_velocity=vel, depth=depth)
    cfg = FilterConfig(h, w, span=4, velocity_table=(0, 0, 1, 1, 2))
    got = list(StreamingFilter(cfg).run(rec))
    want = reference_run(rec, ev, cfg, vel.at, depth.at)
    compare_runs(got, want)
    # the velocity before the first reading is the first reading, and changes are honoured
    assert velocity_source(rec)[1] == "self_velocity"
    inputs = list(epoch_inputs(rec, cfg.epoch_us))
    assert inputs[0][1:3] == (0.0, 0.0)
    assert any(i[1] == 2500.0 for i in inputs) and inputs[-1][1:3] == (600.0, 4000.0)


def test_run_velocity_from_imu(rng):
    h, w = 20, 30
    imu = ImuData(np.arange(0, 40_000, 1000),
                  np.column_stack([np.linspace(0, 2, 40), np.linspace(1, 0, 40), np.zeros(40)]))
    intr = CameraIntrinsics(300.0, 250.0, 15.0, 10.0, w, h)
    rec, ev = make_recording(rng, h, w, imu=imu, intrinsics=intr)
    assert velocity_source(rec)[1] == "imu"
    cfg = FilterConfig(h, w, span=5)
    series = self_velocity_series(imu, intr)
    got = list(StreamingFilter(cfg).run(rec))
    compare_runs(got, reference_run(rec, ev, cfg, series.at, None))
    assert any(o.found for _, o in got)


def test_run_zero_velocity_and_epoch_override(rng):
    rec, ev = make_recording(rng)
    assert velocity_source(rec) == (None, "zero")
    cfg = FilterConfig(20, 30, span=3)
    f = StreamingFilter(cfg)
    compare_runs(list(f.run(rec)), reference_run(rec, ev, cfg, lambda t: (0.0, 0.0), None))
    c2 = dataclasses.replace(cfg, epoch_us=2000)
    compare_runs(list(f.run(rec, epoch_us=2000)),
                 reference_run(rec, ev, c2, lambda t: (0.0, 0.0), None))


def test_run_rejects_other_sensor(rng):
    rec, _ = make_recording(rng)
    with pytest.raises(ValueError, match="sensor"):
        list(StreamingFilter(FilterConfig(21, 30)).run(rec))


def test_run_resets_pending_events(rng):
    rec, ev = make_recording(rng)
    cfg = FilterConfig(20, 30, span=3)
    f = StreamingFilter(cfg)
    f.push(make_events(np.zeros(50, int), np.arange(50) % 30, np.arange(50) % 20))
    compare_runs(list(f.run(rec)), reference_run(rec, ev, cfg, lambda t: (0.0, 0.0), None))


def test_warm_up_leaves_outputs_unchanged():
    import numpy as np

    from spikefuse.events import make_events
    from spikefuse.snn import FilterConfig, StreamingFilter, algorithm1, counts_from_events

    cfg = FilterConfig(height=9, width=13, span=3)
    rng = np.random.default_rng(3)
    ev = make_events(np.zeros(40, np.int64), rng.integers(0, 13, 40), rng.integers(0, 9, 40))
    filt = StreamingFilter(cfg, return_maps=True)
    filt.push(ev[:5])  # pending events are dropped by the warm-up
    filt.warm_up()
    out = filt.process_epoch(ev, 300.0, 0.0)
    ref = algorithm1(counts_from_events(ev, cfg), 300.0, 0.0, None, cfg)
    assert np.array_equal(out.s3, ref.s3) and np.array_equal(out.position, ref.position)


def test_push_and_end_epoch_refuse_bad_polarity_and_velocity():
    f = StreamingFilter(FilterConfig(width=16, height=12))
    ev = make_events([0, 1], [1, 2], [1, 1])
    ev["p"] = [1, 2]
    with pytest.raises(ValueError, match="polarities must be 0"):
        f.push(ev)
    with pytest.raises(ValueError, match="v_h and v_v must be numbers"):
        f.end_epoch(np.array([1.0, 2.0]), 0.0)
