"""The DVS emulator and frame differencing: hand-computed micro-cases and properties."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spikefuse.events import EVENT_DTYPE, validate_events
from spikefuse.events.emulate import (
    LUMA_BT601,
    DvsConfig,
    DvsEmulator,
    FrameDifferenceConfig,
    FrameDifferencer,
    dvs_interval_events,
    emulate_events,
    frame_difference_events,
    log_intensity,
    to_gray,
)

EPS = 0.02
EXACT = dict(threshold_sigma=0.0, refractory_us=0, log_eps=EPS)


def _intensity_for_log(log_value: float) -> float:
    """The float intensity (1.0 = white) whose DVS log intensity is ``log_value``."""
    return math.exp(log_value) - EPS


def _frame(shape, base=0.3):
    return np.full(shape, base, dtype=np.float64)


def _ramped(shape, pixel, delta_log, base=0.3):
    """A frame equal to ``_frame`` except at ``pixel`` (y, x), whose log intensity is
    ``delta_log`` above the base's."""
    f = _frame(shape, base)
    f[pixel] = _intensity_for_log(math.log(base + EPS) + delta_log)
    return f


# ------------------------------------------------------------------------------------------
# Intensity conventions
# ------------------------------------------------------------------------------------------


def test_to_gray_scales_and_luma(rng):
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    gray = to_gray(rgb)
    expect = rgb.astype(np.float64) @ np.asarray(LUMA_BT601)
    np.testing.assert_allclose(gray, expect, rtol=1e-12)
    assert gray.shape == (5, 7) and gray.dtype == np.float64
    # float frames: 1.0 = white = 255 grey levels; uint16 scaled to 0-255
    np.testing.assert_allclose(to_gray(rgb[:, :, 0] / 255.0), rgb[:, :, 0])
    u16 = (rgb[:, :, 1].astype(np.uint16) * 257)
    np.testing.assert_allclose(to_gray(u16), rgb[:, :, 1], rtol=1e-12)
    np.testing.assert_array_equal(to_gray(rgb[:, :, :1]), rgb[:, :, 0])
    np.testing.assert_allclose(log_intensity(np.full((1, 1), 255.0), 0.5), math.log(1.5))
    with pytest.raises(ValueError, match="grey"):
        to_gray(np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(ValueError, match="dtype"):
        to_gray(np.zeros((4, 4), np.int32))
    with pytest.raises(ValueError, match="non-finite"):
        to_gray(np.full((2, 2), np.nan))


# ------------------------------------------------------------------------------------------
# DVS micro-cases computed by hand
# ------------------------------------------------------------------------------------------


def _exact_emulator(shape=(3, 4), **kw):
    return DvsEmulator(DvsConfig(**{**EXACT, **kw}), (shape[1], shape[0]))


def test_ramp_of_three_thresholds_gives_three_on_events_at_interpolated_times():
    em = _exact_emulator()
    em.reset(_frame((3, 4)), 1000)
    ev = em.step(_ramped((3, 4), (1, 2), 0.45), 31_000)
    assert ev.dtype == EVENT_DTYPE
    np.testing.assert_array_equal(ev["t"], [11_000, 21_000, 31_000])
    assert np.all(ev["x"] == 2) and np.all(ev["y"] == 1) and np.all(ev["p"] == 1)
    # the memorized reference moved by exactly three thresholds
    assert em.reference[1, 2] == pytest.approx(math.log(0.3 + EPS) + 0.45, abs=1e-12)
    # an interval that is not a multiple of 3 µs: crossings rounded to the µs
    em.reset(_frame((3, 4)), 0)
    ev = em.step(_ramped((3, 4), (1, 2), 0.45), 33_333)
    np.testing.assert_array_equal(ev["t"], [11_111, 22_222, 33_333])


def test_decreasing_gives_off_events_and_no_change_gives_none():
    em = _exact_emulator()
    em.reset(_frame((3, 4)), 0)
    ev = em.step(_ramped((3, 4), (0, 0), -0.45), 30_000)
    np.testing.assert_array_equal(ev["t"], [10_000, 20_000, 30_000])
    assert np.all(ev["p"] == 0) and np.all(ev["x"] == 0) and np.all(ev["y"] == 0)
    # holding the same frame: nothing
    assert em.step(_ramped((3, 4), (0, 0), -0.45), 60_000).size == 0
    em.reset(_frame((3, 4)), 0)
    assert em.step(_frame((3, 4)), 30_000).size == 0


def test_reference_is_memorized_between_frames():
    # up by 0.40 (two ON at 0.15/0.40 and 0.30/0.40 of the step; the reference stops at +0.30)
    # then back down to the start (OFF crossings at +0.15 and +0.00: 0.625 and 1.0 of the step)
    em = _exact_emulator()
    em.reset(_frame((3, 4)), 0)
    up = em.step(_ramped((3, 4), (2, 3), 0.40), 40_000)
    np.testing.assert_array_equal(up["t"], [15_000, 30_000])
    assert np.all(up["p"] == 1)
    down = em.step(_frame((3, 4)), 80_000)
    np.testing.assert_array_equal(down["t"], [40_000 + 25_000, 80_000])
    assert np.all(down["p"] == 0)
    # small wiggles under a threshold from the reference never fire
    em.reset(_frame((3, 4)), 0)
    for k, d in enumerate([0.1, -0.1, 0.14, 0.0, -0.14]):
        assert em.step(_ramped((3, 4), (2, 3), d), 10_000 * (k + 1)).size == 0


def test_refractory_period_holds_the_pixel_in_reset():
    # without refractory: 6 ON events 10 ms apart; with 15 ms: the pixel fires at 10 ms, is held
    # until 25 ms (reference = log level then, +0.375), fires at +0.525 (35 ms), is held until
    # 50 ms (reference +0.75) and fires at +0.90 (60 ms)
    frames = [_frame((1, 1)), _ramped((1, 1), (0, 0), 0.45), _ramped((1, 1), (0, 0), 0.90)]
    times = [0, 30_000, 60_000]
    free = emulate_events(zip(times, frames, strict=True), _exact_emulator((1, 1)))
    np.testing.assert_array_equal(free["t"], [10_000, 20_000, 30_000, 40_000, 50_000, 60_000])
    held = emulate_events(
        zip(times, frames, strict=True), _exact_emulator((1, 1), refractory_us=15_000)
    )
    np.testing.assert_array_equal(held["t"], [10_000, 35_000, 60_000])
    assert np.all(held["p"] == 1)


def test_refractory_drops_events_closer_than_it(rng):
    frames = [rng.uniform(0.05, 1.0, (12, 16)) for _ in range(6)]
    times = [0, 8000, 20_000, 21_000, 40_000, 70_000]
    free = emulate_events(
        zip(times, frames, strict=True), DvsEmulator(DvsConfig(refractory_us=0), (16, 12))
    )
    held = emulate_events(
        zip(times, frames, strict=True), DvsEmulator(DvsConfig(refractory_us=3000), (16, 12))
    )
    assert 0 < held.size < free.size
    pix = held["y"].astype(np.int64) * 16 + held["x"]
    order = np.lexsort((held["t"], pix))
    same = pix[order][1:] == pix[order][:-1]
    gaps = np.diff(held["t"][order])[same]
    assert gaps.size and gaps.min() >= 3000
    free_pix = free["y"].astype(np.int64) * 16 + free["x"]
    fo = np.lexsort((free["t"], free_pix))
    free_gaps = np.diff(free["t"][fo])[free_pix[fo][1:] == free_pix[fo][:-1]]
    assert free_gaps.min() < 3000  # the setting did drop something


def test_events_only_where_log_intensity_changed(rng):
    shape = (20, 30)
    base = rng.uniform(0.1, 0.9, shape)
    changed = np.zeros(shape, bool)
    changed[5:9, 10:17] = True
    new = base.copy()
    new[changed] *= rng.uniform(1.5, 3.0, changed.sum())
    em = DvsEmulator(DvsConfig(seed=3), (30, 20))
    em.reset(base, 0)
    ev = em.step(new, 33_333)
    assert ev.size > changed.sum()  # several thresholds crossed per changed pixel
    assert np.all(changed[ev["y"], ev["x"]])
    assert np.all(ev["p"] == 1)
    assert np.all((ev["t"] > 0) & (ev["t"] <= 33_333))
    validate_events(ev, (30, 20))  # sorted by time, inside the sensor


def test_event_count_grows_with_contrast():
    counts = []
    for contrast in (0.1, 0.2, 0.35, 0.5, 0.8, 1.2):
        em = _exact_emulator((1, 1))
        em.reset(_frame((1, 1)), 0)
        counts.append(em.step(_ramped((1, 1), (0, 0), contrast), 30_000).size)
    assert counts == [math.floor(c / 0.15 + 1e-9) for c in (0.1, 0.2, 0.35, 0.5, 0.8, 1.2)]
    # with per-pixel threshold spread, totals over a patch grow too
    totals = []
    for gain in (1.2, 1.5, 2.0, 3.0):
        em = DvsEmulator(DvsConfig(seed=1), (8, 8))
        em.reset(np.full((8, 8), 0.2), 0)
        totals.append(em.step(np.full((8, 8), 0.2 * gain), 30_000).size)
    assert totals == sorted(totals) and totals[0] < totals[-1]


def test_seed_fixes_thresholds_and_noise(rng):
    frames = [rng.uniform(0.05, 1.0, (10, 12)) for _ in range(4)]
    times = [0, 10_000, 25_000, 50_000]
    cfg = DvsConfig(seed=7, noise_rate_hz=50.0, hot_pixel_fraction=0.05)

    def run(c):
        return emulate_events(zip(times, frames, strict=True), DvsEmulator(c, (12, 10)))

    a, b = run(cfg), run(cfg)
    np.testing.assert_array_equal(a, b)
    other = run(DvsConfig(seed=8, noise_rate_hz=50.0, hot_pixel_fraction=0.05))
    assert a.size != other.size or not np.array_equal(a, other)
    # sigma > 0 alone (no noise) already makes seeds differ
    s1 = run(DvsConfig(seed=1))
    s2 = run(DvsConfig(seed=2))
    assert not np.array_equal(s1, s2)
    # reset() restarts the noise: the same emulator gives the same events twice
    em = DvsEmulator(cfg, (12, 10))
    np.testing.assert_array_equal(emulate_events(zip(times, frames, strict=True), em), a)
    np.testing.assert_array_equal(emulate_events(zip(times, frames, strict=True), em), a)


def test_thresholds_drawn_normal_clipped():
    em = DvsEmulator(DvsConfig(seed=0), (200, 100))
    on, off = em.on_thresholds, em.off_thresholds
    assert on.shape == (100, 200)
    assert abs(on.mean() - 0.15) < 0.002 and abs(on.std() - 0.03) < 0.002
    assert abs(off.mean() - 0.15) < 0.002 and not np.array_equal(on, off)
    wide = DvsEmulator(DvsConfig(threshold_sigma=0.2, min_threshold=0.05), (50, 50))
    assert wide.on_thresholds.min() == 0.05 and wide.off_thresholds.min() == 0.05


def test_background_noise_and_hot_pixels_rates():
    shape = (50, 40)
    em = DvsEmulator(DvsConfig(noise_rate_hz=20.0, seed=5), (40, 50))
    em.reset(_frame(shape), 0)
    ev = em.step(_frame(shape), 1_000_000)  # 1 s of a static scene
    expect = 20.0 * 50 * 40
    assert abs(ev.size - expect) < 5 * math.sqrt(expect)
    assert 0.4 < ev["p"].mean() < 0.6
    assert np.all((ev["t"] > 0) & (ev["t"] <= 1_000_000))
    validate_events(ev, (40, 50))
    hot = DvsEmulator(DvsConfig(hot_pixel_fraction=0.01, hot_pixel_rate_hz=200.0, seed=5),
                      (40, 50))
    assert hot.hot_pixels.sum() == 20
    hot.reset(_frame(shape), 0)
    ev = hot.step(_frame(shape), 500_000)
    assert np.all(hot.hot_pixels[ev["y"], ev["x"]]) and np.all(ev["p"] == 1)
    assert abs(ev.size - 20 * 100) < 5 * math.sqrt(2000)


def test_rgb_input_equals_its_luma(rng):
    rgb0 = rng.integers(0, 256, (6, 9, 3), dtype=np.uint8)
    rgb1 = rng.integers(0, 256, (6, 9, 3), dtype=np.uint8)
    a = emulate_events([(0, rgb0), (20_000, rgb1)], DvsEmulator(DvsConfig(), (9, 6)))
    b = emulate_events(
        [(0, to_gray(rgb0) / 255.0), (20_000, to_gray(rgb1) / 255.0)],
        DvsEmulator(DvsConfig(), (9, 6)),
    )
    assert a.size > 0
    np.testing.assert_array_equal(a, b)


def test_arbitrary_times_incremental_and_pure_function_agree(rng):
    frames = [rng.uniform(0.05, 1.0, (7, 5)) for _ in range(5)]
    times = [100, 150, 150, 9_000, 9_001]  # irregular, one zero-length step
    em = _exact_emulator((7, 5), refractory_us=40)
    pieces = []
    em.reset(frames[0], times[0])
    for f, t in zip(frames[1:], times[1:], strict=True):
        pieces.append(em.step(f, t))
    ref = log_intensity(to_gray(frames[0]), EPS)
    release = None
    prev = ref.copy()
    for k, (f, t) in enumerate(zip(frames[1:], times[1:], strict=True)):
        new = log_intensity(to_gray(f), EPS)
        ref_in, ref_copy = ref, ref.copy()
        ev, ref, release = dvs_interval_events(
            prev, new, times[k], t, ref_in, 0.15, 0.15, refractory_us=40, release_us=release
        )
        np.testing.assert_array_equal(ref_in, ref_copy)  # inputs untouched: new state returned
        np.testing.assert_array_equal(ev, pieces[k])
        assert np.all((ev["t"] >= times[k]) & (ev["t"] <= t))
        prev = new
    assert pieces[1].size == 0 or np.all(pieces[1]["t"] == 150)
    allev = np.concatenate(pieces)
    validate_events(allev, (5, 7))


def test_step_errors_and_implicit_reset():
    em = DvsEmulator(DvsConfig(), (4, 3))
    assert em.step(_frame((3, 4)), 0).size == 0  # first step resets
    assert em.t_us == 0
    with pytest.raises(ValueError, match="decrease"):
        em.step(_frame((3, 4)), -1)
    with pytest.raises(ValueError, match="sensor"):
        em.step(_frame((4, 3)), 10)
    with pytest.raises(ValueError, match="sensor_size"):
        DvsEmulator(DvsConfig())
    with pytest.raises(ValueError, match="DvsConfig"):
        DvsEmulator(FrameDifferenceConfig(), (4, 3))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(on_threshold=0.0),
        dict(off_threshold=-0.1),
        dict(threshold_sigma=-0.01),
        dict(refractory_us=-1),
        dict(refractory_us=1.5),
        dict(noise_rate_hz=float("nan")),
        dict(hot_pixel_fraction=1.5),
        dict(log_eps=0.0),
        dict(seed=1.5),
    ],
)
def test_dvs_config_rejects_bad_settings(kwargs):
    with pytest.raises(ValueError):
        DvsConfig(**kwargs)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=1, max_size=12),
    st.floats(0.05, 0.5),
    st.floats(0.05, 0.5),
)
def test_crossing_count_tracks_log_intensity(logs, th_on, th_off):
    """With no refractory and no spread, ON·θ_on − OFF·θ_off is the reference's travel, and the
    last frame is within a threshold of the reference (one pixel, any log path)."""
    em = DvsEmulator(
        DvsConfig(on_threshold=th_on, off_threshold=th_off, **EXACT), (1, 1)
    )
    em.reset(np.full((1, 1), _intensity_for_log(0.0)), 0)
    start = float(em.reference[0, 0])
    events = []
    for k, v in enumerate(logs):
        events.append(em.step(np.full((1, 1), _intensity_for_log(v)), 1000 * (k + 1)))
    ev = np.concatenate(events)
    n_on = int((ev["p"] == 1).sum())
    n_off = int((ev["p"] == 0).sum())
    travel = float(em.reference[0, 0]) - start
    assert travel == pytest.approx(n_on * th_on - n_off * th_off, abs=1e-9)
    last = math.log(_intensity_for_log(logs[-1]) + EPS)
    assert -th_off < last - float(em.reference[0, 0]) < th_on
    assert np.all(np.diff(ev["t"]) >= 0)


# ------------------------------------------------------------------------------------------
# Frame differencing
# ------------------------------------------------------------------------------------------


def test_frame_difference_micro_case():
    prev = np.full((3, 3), 100, np.uint8)
    new = prev.copy()
    new[0, 0] = 120  # +20 > 15: ON
    new[1, 2] = 80  # −20: OFF
    new[2, 2] = 110  # +10: under the threshold
    new[2, 1] = 115  # +15: equal, not exceeding
    ev = frame_difference_events(prev, new, 5000, 15.0)
    assert ev.dtype == EVENT_DTYPE
    assert ev.tolist() == [(5000, 0, 0, 1), (5000, 2, 1, 0)]
    # float frames are on the 0-1 scale: the same frames as intensities give the same events
    np.testing.assert_array_equal(
        frame_difference_events(prev / 255.0, new / 255.0, 5000, 15.0), ev
    )
    # the stateful form, and RGB input
    fd = FrameDifferencer(FrameDifferenceConfig(threshold=15.0), (3, 3))
    fd.reset(np.repeat(prev[:, :, None], 3, axis=2), 0)
    np.testing.assert_array_equal(fd.step(np.repeat(new[:, :, None], 3, axis=2), 5000), ev)
    assert fd.step(np.repeat(new[:, :, None], 3, axis=2), 9000).size == 0
    with pytest.raises(ValueError, match="decrease"):
        fd.step(prev, 100)
    with pytest.raises(ValueError):
        FrameDifferenceConfig(threshold=-1.0)
    with pytest.raises(ValueError, match="shape"):
        frame_difference_events(prev, new[:2], 0, 15.0)


def test_log_fast_path_matches_step(rng):
    """``step_log(log_linear(I))`` (the simulator's hot path) is ``step(I)`` up to the
    rounding of the grey-level round trip: same log intensity within 1e-12, and the same
    events when both are fed the same log frames."""
    frames = [rng.uniform(0.0, 1.0, (10, 12)).astype(np.float32) for _ in range(4)]
    times = [0, 10_000, 25_000, 50_000]
    cfg = DvsConfig(seed=3, noise_rate_hz=20.0)
    em = DvsEmulator(cfg, (12, 10))
    for f in frames:
        np.testing.assert_allclose(em.log_linear(f), em.log_frame(f), rtol=0, atol=1e-12)
    a = emulate_events(zip(times, frames, strict=True), DvsEmulator(cfg, (12, 10)))
    fast = DvsEmulator(cfg, (12, 10))
    parts = [fast.step_log(fast.log_frame(f), t) for t, f in zip(times, frames, strict=True)]
    np.testing.assert_array_equal(np.concatenate(parts), a)
    with pytest.raises(ValueError, match="sensor"):
        fast.log_linear(np.zeros((3, 3)))
