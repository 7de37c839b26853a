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


def _turning_recording(with_gyro=True, with_intrinsics=True):
    """0.1 s of sparse events, frames every 10 ms, a camera yawing at 1 rad/s."""
    from spikefuse.events.recording import CameraIntrinsics, ImuData
    from spikefuse.events.series import SampleHoldSeries

    rng = np.random.default_rng(0)
    n = 2000
    ev = make_events(np.sort(rng.integers(0, 100_000, n)), rng.integers(0, 64, n),
                     rng.integers(0, 48, n), rng.integers(0, 2, n))
    frames = SampleHoldSeries(np.arange(0, 100_000, 10_000),
                              np.zeros((10, 48, 64, 3), np.uint8), name="frames")
    t_imu = np.arange(0, 100_000, 1000)
    imu = ImuData(t_imu, np.tile([0.0, 1.0, 0.0], (t_imu.size, 1))) if with_gyro else None
    intr = CameraIntrinsics.from_fov(64, 48, 70.0) if with_intrinsics else None
    return Recording(ev, (64, 48), imu=imu, frames=frames, intrinsics=intr)


def test_following_the_rotation_moves_the_fused_anchor_not_the_cnn_stream():
    from spikefuse.fusion import FusionConfig
    from spikefuse.fusion.timeline import CnnSchedule, Detection

    rec = _turning_recording()
    cfg = FilterConfig(width=64, height=48, epoch_us=1000, min_activity=10**6)  # SNN silent
    det = lambda frame: Detection(True, (30.0, 22.0, 34.0, 26.0), 0.9)  # noqa: E731
    args = (rec, cfg, det, 20_000, FusionConfig(),
            CnnSchedule(mode="max_rate", trigger_on_suspicion=False), 100)
    plain = track_recording(*args)
    turned = track_recording(*args, follow_rotation=True)
    for tl in ("cnn_timeline", "fused_timeline"):  # the CNN streams keep the raw boxes
        np.testing.assert_array_equal(getattr(plain, tl).streams["cnn"].arrays()["position"],
                                      getattr(turned, tl).streams["cnn"].arrays()["position"])
    a = plain.fused_timeline.streams["fused"].arrays()
    b = turned.fused_timeline.streams["fused"].arrays()
    assert np.array_equal(a["found"], b["found"]) and a["found"].sum() > 50
    # yawing left-to-right at 1 rad/s moves the scene left: f·ω·(20 … 40 ms) ≈ 0.9 … 1.9 px
    shift = (b["position"] - a["position"])[a["found"]]
    assert np.all(shift[:, 0] < -0.5) and np.all(shift[:, 0] > -2.5)
    assert np.all(np.abs(shift[:, 1]) < 0.05)


@pytest.mark.parametrize("gyro, intr, match", [(False, True, "no gyro"),
                                               (True, False, "no intrinsics")])
def test_following_the_rotation_needs_a_gyro_and_intrinsics(gyro, intr, match, monkeypatch):
    import spikefuse.fusion.track as track

    monkeypatch.setattr(track, "run_filter", _never)
    with pytest.raises(ValueError, match=match):
        track_recording(_turning_recording(gyro, intr), FilterConfig(width=64, height=48),
                        _never, 63_000, follow_rotation=True)


def test_imu_to_camera_only_with_follow_rotation(monkeypatch):
    import spikefuse.fusion.track as track
    from spikefuse.events.imu import ImuToCamera

    monkeypatch.setattr(track, "run_filter", _never)
    rec = _turning_recording()
    with pytest.raises(ValueError, match="imu_to_camera"):
        track_recording(rec, FilterConfig(width=64, height=48), _never, 63_000,
                        imu_to_camera=ImuToCamera())
    with pytest.raises(ValueError, match="imu_to_camera"):
        track_recording(rec, FilterConfig(width=64, height=48), _never, 63_000,
                        follow_rotation=True, imu_to_camera=np.eye(3))


def test_run_filter_decides_found_by_the_presets_rule():
    """Uniform noise: the filter's own ``found`` fires in every epoch, the rules preset's
    compact-spot rule in almost none; positions are the same filter's either way."""
    from spikefuse.fusion.track import as_preset, run_filter
    from spikefuse.snn.defaults import filter_preset

    rng = np.random.default_rng(3)
    n = 60_000
    ev = make_events(np.sort(rng.integers(0, 60 * 3780, n)), rng.integers(0, 160, n),
                     rng.integers(0, 120, n), rng.integers(0, 2, n))
    rec = Recording(ev, (160, 120))
    preset = filter_preset("rules", 160, 120)
    ruled = run_filter(rec, preset)
    own = run_filter(rec, preset.config)
    assert ruled.found.size == own.found.size == 60
    assert own.found.all() and ruled.found.mean() <= 0.05
    assert np.array_equal(ruled.position, own.position)
    assert as_preset(preset) is preset and as_preset(preset.config).found_rule is None
    with pytest.raises(ValueError, match="FilterConfig or a FilterPreset"):
        as_preset({"width": 160})
