"""The latency-true timeline: schedules, one engine, results never used early."""

from __future__ import annotations

import numpy as np
import pytest

from spikefuse.fusion import SOURCE_ANCHOR, SOURCE_SNN, FusionConfig
from spikefuse.fusion.timeline import (
    CnnSchedule,
    Detection,
    FrameTimes,
    FusionTimeline,
    run_timeline,
)

HIT = Detection(True, (90.0, 90.0, 110.0, 110.0), 0.9)  # centre (100, 100), area 400 px²
BIG = Detection(True, (0.0, 0.0, 200.0, 200.0), 0.9)  # centre (100, 100), area 40000 px²
MISS = Detection(False)


def _epochs(n: int, dt: int = 1000):
    ends = np.arange(1, n + 1) * dt
    return ends, np.ones(n, bool), np.tile([100.0, 100.0], (n, 1))


def test_max_rate_uses_latest_frame_and_results_only_once_available():
    ends, found, pos = _epochs(20)
    frames = np.arange(0, 20001, 5000)
    tl = run_timeline(ends, found, pos, frames, lambda i: HIT, cnn_latency_us=2500,
                      schedule=CnnSchedule(mode="max_rate"), start_us=0)
    runs = tl.cnn_runs
    assert [r.frame_t_us for r in runs[:5]] == [0, 0, 5000, 5000, 10000]
    assert [r.available_t_us for r in runs[:5]] == [2500, 5000, 7500, 10000, 12500]
    cnn = tl.streams["cnn"].arrays()
    assert list(cnn["t_us"][:3]) == [2500, 5000, 7500]
    assert list(cnn["latency_us"][:4]) == [2500, 5000, 2500, 5000]
    fused = tl.streams["fused"].arrays()
    # the first detection exists at 2500 µs: the epoch ending at 3000 is the first anchored
    assert fused["source"][1] == 0 and not fused["found"][1]
    assert fused["source"][2] == SOURCE_SNN and fused["found"][2:].all()


def test_fixed_period_and_busy_engine():
    ends, found, pos = _epochs(30)
    tl = run_timeline(ends, found, pos, [0], lambda i: HIT, cnn_latency_us=6000,
                      schedule=CnnSchedule(mode="fixed", period_us=4000,
                                           trigger_on_suspicion=False), start_us=0)
    # period 4000 but each run takes 6000 µs: starts wait for the engine
    assert [r.available_t_us - 6000 for r in tl.cnn_runs[:4]] == [0, 6000, 12000, 18000]
    tl = run_timeline(ends, found, pos, [0], lambda i: HIT, cnn_latency_us=1000,
                      schedule=CnnSchedule(mode="fixed", period_us=4000,
                                           trigger_on_suspicion=False), start_us=0)
    assert [r.available_t_us - 1000 for r in tl.cnn_runs[:4]] == [0, 4000, 8000, 12000]


def test_adaptive_period_follows_box_area():
    ends, found, pos = _epochs(60)
    sched = CnnSchedule(mode="adaptive", period_us=20000, far_period_us=3000,
                        area_threshold_px2=9000.0, trigger_on_suspicion=False)
    far = run_timeline(ends, found, pos, [0], lambda i: HIT, 1000, schedule=sched, start_us=0)
    near = run_timeline(ends, found, pos, [0], lambda i: BIG, 1000, schedule=sched, start_us=0)
    starts_far = [r.available_t_us - 1000 for r in far.cnn_runs]
    starts_near = [r.available_t_us - 1000 for r in near.cnn_runs]
    assert starts_far[:4] == [0, 3000, 6000, 9000]
    # the period is chosen once the previous result is in: a close prey (40000 px²) → sparse
    assert starts_near[:3] == [0, 20000, 40000]


def test_on_demand_runs_only_when_suspicion_crosses():
    ends, found, pos = _epochs(20)
    fusion = FusionConfig(suspicion_threshold=3)
    tl = run_timeline(ends, found, pos, [0], lambda i: HIT, cnn_latency_us=2000,
                      fusion=fusion, schedule=CnnSchedule(mode="on_demand"), start_us=0)
    fused = tl.streams["fused"].arrays()
    # suspicion 0,1,2,3,4: crosses 3 at the 5th epoch (end 5000 µs) → one run, 5000 → 7000
    assert list(fused["suspicion"][:5]) == [0, 1, 2, 3, 4]
    assert len(tl.cnn_runs) == 1
    assert tl.cnn_runs[0].available_t_us == 7000
    assert fused["found"][4] and fused["source"][4] == SOURCE_SNN  # suspicion > 3 alone
    # anchored from the epoch ending at 7000 on; an SNN jump is then replaced by the anchor


def test_anchor_replaces_inconsistent_snn_and_cnn_miss_drops_it():
    n = 12
    ends = np.arange(1, n + 1) * 1000
    found = np.ones(n, bool)
    pos = np.tile([100.0, 100.0], (n, 1))
    pos[5] = [400.0, 300.0]  # one inconsistent SNN output
    answers = {0: HIT, 1: MISS}
    tl = run_timeline(ends, found, pos, [0, 8000], lambda i: answers[i], cnn_latency_us=500,
                      fusion=FusionConfig(suspicion_threshold=50, suspicion_max=60),
                      schedule=CnnSchedule(mode="fixed", period_us=8000,
                                           trigger_on_suspicion=False), start_us=0)
    fused = tl.streams["fused"].arrays()
    assert fused["source"][5] == SOURCE_ANCHOR
    np.testing.assert_array_equal(fused["position"][5], [100.0, 100.0])
    # the miss of the frame at 8000 µs is available at 8500: from the epoch ending at 9000 on,
    # no anchor, suspicion far below 50: no output
    assert fused["found"][:8].all() and not fused["found"][8:].any()


def test_snn_latency_delays_availability_and_epochs_must_increase():
    tl = FusionTimeline(FrameTimes((0,)), lambda i: HIT, cnn_latency_us=100,
                        snn_latency_us=300)
    step = tl.step(1000, True, (1.0, 2.0))
    assert step.snn_t_us == 1300 and tl.streams["snn"].latency_us == [300]
    with pytest.raises(ValueError, match="increase"):
        tl.step(1000, True, (1.0, 2.0))


def test_no_frame_yet_means_no_inference():
    ends, found, pos = _epochs(10)
    tl = run_timeline(ends, found, pos, [5500], lambda i: HIT, cnn_latency_us=1000,
                      schedule=CnnSchedule(mode="max_rate"), start_us=0)
    assert tl.cnn_runs and min(r.frame_t_us for r in tl.cnn_runs) == 5500
    assert all(r.available_t_us - 1000 >= 5500 for r in tl.cnn_runs)


@pytest.mark.parametrize("kwargs, match", [
    ({"mode": "sometimes"}, "mode"),
    ({"period_us": 0}, "period_us"),
    ({"on_demand_fallback_us": -1}, "on_demand_fallback_us"),
])
def test_schedule_rejects_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CnnSchedule(**kwargs)


def test_timeline_rejects_bad_input():
    with pytest.raises(ValueError, match="cnn_latency_us"):
        FusionTimeline(FrameTimes((0,)), lambda i: HIT, cnn_latency_us=-5)
    with pytest.raises(ValueError, match="same N"):
        run_timeline([1000, 2000], [True], [[0, 0], [1, 1]], [0], lambda i: HIT, 100)
    with pytest.raises(ValueError, match="non-decreasing"):
        FrameTimes((5, 1))


@pytest.mark.parametrize("consistent_output, expected_ms", [
    ("snn", [3000, 4000, 5000]),     # the SNN output, then the anchor it moved (data of 1000 µs)
    ("anchor", [4000, 4000, 5000]),  # the CNN's anchor (frame 0), then the moved one (1000 µs)
])
def test_fused_latency_counts_from_the_data_an_anchor_output_shows(consistent_output,
                                                                   expected_ms):
    fusion = FusionConfig(consistent_output=consistent_output, anchor_follows_snn=True)
    tl = FusionTimeline(FrameTimes((0,)), lambda i: HIT, cnn_latency_us=100,
                        snn_latency_us=3000, fusion=fusion,
                        schedule=CnnSchedule(mode="fixed", period_us=10 ** 6,
                                             trigger_on_suspicion=False), start_us=0)
    tl.step(1000, True, (101.0, 100.0))  # consistent with the CNN's (100, 100): moves the anchor
    tl.step(2000, True, (300.0, 300.0))  # inconsistent: the anchor is shown
    tl.step(3000, True, (300.0, 300.0))
    fused = tl.streams["fused"]
    assert fused.source == [SOURCE_SNN if consistent_output == "snn" else SOURCE_ANCHOR,
                            SOURCE_ANCHOR, SOURCE_ANCHOR]
    assert fused.latency_us == expected_ms


def test_timeline_rejects_non_finite_inputs():
    with pytest.raises(ValueError, match="non-finite box"):
        FusionTimeline(FrameTimes((0,)), lambda i: Detection(True, (np.nan, 0, 10, 10)),
                       cnn_latency_us=100, start_us=0).step(1000, False, (0.0, 0.0))
    with pytest.raises(ValueError, match="period_us must be a finite number of µs ≥ 1"):
        CnnSchedule(mode="fixed", period_us=0.5)
    with pytest.raises(ValueError, match="period_us"):
        CnnSchedule(mode="fixed", period_us=float("inf"))
    ends, found, pos = _epochs(3)
    with pytest.raises(ValueError, match=r"positions must be \(N, 2\)"):
        run_timeline(ends, found, pos.T, [0], lambda i: HIT, cnn_latency_us=100)


def _rotating(n: int, omega, intrinsics=None, detect=lambda i: HIT, latency=3000):
    """A timeline whose camera turns at ``omega`` (rad/s) for ``n`` epochs of 1 ms; the SNN
    reports nothing; one frame at 0 µs."""
    from spikefuse.sim.geometry import default_intrinsics

    intr = default_intrinsics(320, 240, 70.0) if intrinsics is None else intrinsics
    tl = FusionTimeline(FrameTimes((0,)), detect, latency, FusionConfig(),
                        CnnSchedule(mode="fixed", period_us=10**9, trigger_on_suspicion=False),
                        intrinsics=intr)
    outs = [tl.step(k * 1000, False, (0.0, 0.0), omega_cam_rad_s=omega) for k in
            range(1, n + 1)]
    return tl, outs, intr


def test_following_the_rotation_moves_cnn_results_and_the_anchor():
    from spikefuse.fusion.ego import rotate_pixel, rotation_from_vector

    omega = np.array([0.0, 2.0, 0.0])  # yawing: the scene moves left in the image
    tl, outs, intr = _rotating(10, omega)
    cam = (intr.fx, intr.fy, intr.cx, intr.cy)
    # the detection of the frame at 0 µs arrives at 3 ms: moved by 3 ms of rotation
    first = next(k for k, o in enumerate(outs) if o.cnn_results)
    assert first == 2
    expect = rotate_pixel((100.0, 100.0), rotation_from_vector(omega * 3e-3), *cam)
    np.testing.assert_allclose(outs[2].cnn_results[0].position, expect)
    np.testing.assert_allclose(outs[2].fused.position, expect)
    # the held anchor keeps moving: at 10 ms it is 10 ms of rotation from the frame
    expect10 = rotate_pixel((100.0, 100.0), rotation_from_vector(omega * 10e-3), *cam)
    np.testing.assert_allclose(outs[-1].fused.position, expect10, atol=1e-9)
    assert expect10[0] < expect[0] < 100.0
    # the box moved with its centre; the CNN stream keeps the detector's raw centre
    box = outs[2].cnn_results[0].box
    assert ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2) == pytest.approx(expect)
    assert tl.streams["cnn"].position[0] == (100.0, 100.0)


def test_following_a_still_camera_changes_nothing():
    still, _, intr = _rotating(12, (0.0, 0.0, 0.0))
    plain = run_timeline(np.arange(1, 13) * 1000, np.zeros(12, bool), np.zeros((12, 2)), [0],
                         lambda i: HIT, 3000, FusionConfig(),
                         CnnSchedule(mode="fixed", period_us=10**9, trigger_on_suspicion=False),
                         start_us=0)
    for name in ("snn", "cnn", "fused"):
        a, b = still.streams[name].arrays(), plain.streams[name].arrays()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def test_following_the_rotation_needs_the_gyro():
    tl, _, _ = _rotating(2, (0.0, 0.1, 0.0))
    with pytest.raises(ValueError, match="omega_cam_rad_s"):
        tl.step(3000, False, (0.0, 0.0))
    with pytest.raises(ValueError, match="omega_cam_rad_s"):
        tl.step(3000, False, (0.0, 0.0), omega_cam_rad_s=(0.0, float("inf"), 0.0))
    # a refused step leaves the timeline as it was: the same epoch can follow
    tl.step(3000, False, (0.0, 0.0), omega_cam_rad_s=(0.0, 0.1, 0.0))
    assert len(tl.streams["snn"]) == 3
    with pytest.raises(ValueError, match="intrinsics"):
        FusionTimeline(FrameTimes((0,)), lambda i: HIT, 1000,
                       intrinsics=type("I", (), {"fx": 0.0, "fy": 1.0, "cx": 0, "cy": 0})())
    with pytest.raises(ValueError, match="fx, fy, cx, cy"):
        FusionTimeline(FrameTimes((0,)), lambda i: HIT, 1000, intrinsics=(200.0, 200.0))
    # an epoch ending before the clock's start is refused before anything changes
    from spikefuse.sim.geometry import default_intrinsics

    late = FusionTimeline(FrameTimes((0,)), lambda i: HIT, 1000, start_us=5000,
                          intrinsics=default_intrinsics(320, 240, 70.0))
    with pytest.raises(ValueError, match="before the clock's start"):
        late.step(3000, False, (0.0, 0.0), omega_cam_rad_s=(0.0, 0.0, 0.0))
    late.step(6000, False, (0.0, 0.0), omega_cam_rad_s=(0.0, 0.0, 0.0))
    assert len(late.streams["snn"]) == 1


def test_snn_trusted_stream_records_the_trust_check():
    """An SNN 200 px off the CNN's detections loses the trust after two checks; the fused stream
    is then the CNN's anchor, and its ``snn_trusted`` says so."""
    n = 40
    ends = np.arange(1, n + 1) * 1000
    pos = np.tile([300.0, 300.0], (n, 1))
    fusion = FusionConfig(snn_radius_px=10.0, anchor_radius_px=10.0, suspicion_threshold=1,
                          trust_window=2, trust_min_agreements=1)
    tl = run_timeline(ends, np.ones(n, bool), pos, [0], lambda i: HIT, cnn_latency_us=2500,
                      fusion=fusion, schedule=CnnSchedule(mode="max_rate"), start_us=0)
    fused = tl.streams["fused"].arrays()
    assert fused["snn_trusted"].shape == (n,)
    # checks at 2500 and 5000 µs (epochs ending 3000, 5000): both disagree
    assert fused["snn_trusted"][:4].all() and not fused["snn_trusted"][4:].any()
    assert (fused["source"][2:] == SOURCE_ANCHOR).all()  # the SNN is never consistent
    assert np.allclose(fused["position"][4:], [100.0, 100.0])


def test_the_tracker_replaces_algorithm_2_and_uses_results_only_once_available():
    from spikefuse.events.recording import CameraIntrinsics
    from spikefuse.fusion.kalman import TrackerConfig
    from spikefuse.fusion.tracker import SOURCE_TRACK

    intr = CameraIntrinsics(200.0, 200.0, 160.0, 120.0, 320, 240)
    n, dt = 120, 3780
    ends = np.arange(1, n + 1) * dt
    frames = np.arange(0, n * dt, 33333)

    def truth(t_us):
        return 60.0 + 100.0 * t_us * 1e-6, 90.0

    def detect(i):
        x, y = truth(frames[i])
        return Detection(True, (x - 5, y - 5, x + 5, y + 5), 0.9)

    tl = run_timeline(ends, np.zeros(n, bool), np.zeros((n, 2)), frames, detect,
                      cnn_latency_us=60_000, schedule=CnnSchedule(mode="max_rate"), start_us=0,
                      omega_cam_rad_s=np.zeros((n, 3)), intrinsics=intr,
                      tracker=TrackerConfig())
    fused = tl.streams["fused"].arrays()
    first = int(np.searchsorted(ends, 60_000))  # the first result exists at 60 ms
    assert not fused["found"][:first].any() and fused["found"][first]
    assert set(fused["source"][fused["found"]]) == {SOURCE_TRACK}
    # once tracking, the fused output is where the target is now, not where it was
    late = np.flatnonzero(fused["found"])[-1]
    x_now = truth(fused["t_us"][late])[0]
    assert abs(fused["position"][late, 0] - x_now) < 1.0
    cnn = tl.streams["cnn"].arrays()
    assert abs(cnn["position"][-1, 0] - x_now) > 5.0  # the CNN's last result is 60 ms old


def test_tracker_and_readout_need_what_they_use():
    from spikefuse.fusion.kalman import TrackerConfig
    from spikefuse.fusion.readout import ReadoutConfig

    frames = FrameTimes((0,))
    with pytest.raises(ValueError, match="intrinsics"):
        FusionTimeline(frames, lambda k: HIT, 1000, tracker=TrackerConfig())
    with pytest.raises(ValueError, match="tracker too"):
        FusionTimeline(frames, lambda k: HIT, 1000, readout=ReadoutConfig())


def test_the_tracker_waits_for_frames_after_the_epoch_and_needs_history_for_the_latency():
    from spikefuse.events.recording import CameraIntrinsics
    from spikefuse.fusion.kalman import TrackerConfig

    intr = CameraIntrinsics(200.0, 200.0, 160.0, 120.0, 320, 240)
    n = 30
    ends = np.arange(1, n + 1) * 4000
    frames = np.arange(0, n * 4000, 1000)  # frames between epoch ends
    tl = run_timeline(ends, np.zeros(n, bool), np.zeros((n, 2)), frames, lambda i: HIT,
                      cnn_latency_us=1000, snn_latency_us=3000,
                      schedule=CnnSchedule(mode="max_rate"), start_us=4000,
                      omega_cam_rad_s=np.zeros((n, 3)), intrinsics=intr,
                      tracker=TrackerConfig())
    assert tl.streams["fused"].arrays()["found"][2:].all() and tl.tracker_stale == 0
    with pytest.raises(ValueError, match="further back than the CNN's latency"):
        run_timeline(ends, np.zeros(n, bool), np.zeros((n, 2)), frames, lambda i: HIT,
                     cnn_latency_us=36000, omega_cam_rad_s=np.zeros((n, 3)), intrinsics=intr,
                     tracker=TrackerConfig(history_us=20000))


def test_without_a_track_the_snn_may_find_the_target():
    from spikefuse.events.recording import CameraIntrinsics
    from spikefuse.fusion.kalman import TrackerConfig
    from spikefuse.fusion.tracker import SOURCE_SNN

    intr = CameraIntrinsics(200.0, 200.0, 160.0, 120.0, 320, 240)
    n = 20
    ends = np.arange(1, n + 1) * 4000
    common = dict(cnn_latency_us=50_000, schedule=CnnSchedule(mode="max_rate"), start_us=0,
                  omega_cam_rad_s=np.zeros((n, 3)), intrinsics=intr, tracker=TrackerConfig())
    args = (ends, np.ones(n, bool), np.tile([80.0, 60.0], (n, 1)), np.arange(0, 80_000, 33_333),
            lambda i: HIT)
    quiet = run_timeline(*args, **common).streams["fused"].arrays()
    tl = FusionTimeline(FrameTimes(tuple(int(v) for v in args[3])), args[4], 50_000,
                        schedule=CnnSchedule(mode="max_rate"), start_us=0, intrinsics=intr,
                        tracker=TrackerConfig(), snn_reacquire=True)
    outs = [tl.step(int(e), True, (80.0, 60.0), (0.0, 0.0, 0.0)).fused for e in ends]
    # before the first CNN result (50 ms) only the SNN can claim the target
    assert not quiet["found"][:12].any()
    early = [o for o, e in zip(outs, ends, strict=True) if e < 50_000]
    assert any(o.found and o.source == SOURCE_SNN for o in early)
    assert all(o.source != SOURCE_SNN for o, e in zip(outs, ends, strict=True) if e > 60_000)
