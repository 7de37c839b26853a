"""The target tracker: hand-computed cases, delayed measurements, gating, the camera's rotation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikefuse.fusion.ego import rotate_pixel, rotation_from_vector
from spikefuse.fusion.kalman import (
    EgoMotion,
    Measurement,
    TargetTracker,
    TrackerConfig,
    combine,
    initial_state,
    new_track,
    predict,
    tracker_step,
    update,
)
from spikefuse.fusion.motion import Camera, motion_field
from spikefuse.fusion.tracker import CnnResult

CAM = Camera(200.0, 200.0, 160.0, 120.0)
DT = 3780


def detection(t_us: int, pos, latency_us: int = 0, size: float = 10.0) -> CnnResult:
    x, y = float(pos[0]), float(pos[1])
    return CnnResult(int(t_us), int(t_us) + int(latency_us), True, (x, y),
                     (x - size / 2, y - size / 2, x + size / 2, y + size / 2), 1.0)


def run(results: list[CnnResult], steps: int, config: TrackerConfig, omega=(0.0, 0.0, 0.0),
        events: dict[int, Measurement] | None = None):
    """Steps a tracker once per epoch, handing each result over at the first step at or
    after it is available; returns the states and outputs."""
    state = initial_state(0)
    pending = sorted(results, key=lambda r: r.available_t_us)
    states, outs = [], []
    for k in range(1, steps + 1):
        t = k * DT
        ready = [r for r in pending if r.available_t_us <= t]
        pending = [r for r in pending if r.available_t_us > t]
        ev = None if events is None else events.get(k)
        state, out = tracker_step(state, t, EgoMotion(omega), CAM, config, ready, ev)
        states.append(state)
        outs.append(out)
    return states, outs


def cv_truth(t_us: float) -> tuple[float, float]:
    return 40.0 + 150.0 * t_us * 1e-6, 200.0 - 80.0 * t_us * 1e-6


def test_constant_velocity_target_is_followed_exactly():
    cfg = TrackerConfig(cnn_noise_floor_px=0.5, cnn_noise_box_frac=0.0)
    res = [detection(k * DT, cv_truth(k * DT)) for k in range(0, 200, 10)]
    _, outs = run(res, 200, cfg)
    for k in (150, 175, 199):  # between and at detections, after convergence
        t = (k + 1) * DT
        assert outs[k].found
        np.testing.assert_allclose(outs[k].position, cv_truth(t), atol=0.05)
    np.testing.assert_allclose(outs[-1].velocity, (150.0, -80.0), atol=0.5)
    assert outs[-1].maneuver_probability < 0.5  # no acceleration: the CV model wins


def test_hand_computed_single_update():
    """One CV model, a track at (10, 20) with σ² = 4 px², a measurement at (14, 20) with
    σ² = 4: the Kalman gain on the position is 1/2, so the position moves half-way."""
    cfg = TrackerConfig(imm=False, cnn_noise_floor_px=2.0, cnn_noise_box_frac=0.0)
    est = new_track(Measurement(0, (10.0, 20.0), 2.0, "cnn"), cfg)
    est = update(est, Measurement(0, (14.0, 20.0), 2.0, "cnn"))
    x, p = combine(est)
    assert x[0] == pytest.approx(12.0) and x[1] == pytest.approx(20.0)
    assert p[0, 0] == pytest.approx(2.0)
    # CV prediction over 0.1 s with no camera motion: x += v·dt (v still 0), P grows by q·dt³/3
    pred = predict(est, 0.1, EgoMotion(), CAM, cfg)
    xp, pp = combine(pred)
    assert xp[0] == pytest.approx(12.0)
    assert pp[0, 0] == pytest.approx(2.0 + 0.01 * cfg.init_velocity_std_px_s ** 2
                                     + cfg.cv_accel_psd * 0.1 ** 3 / 3)


@pytest.mark.parametrize("latency_steps", [7, 31])
def test_delayed_measurement_equals_on_time_and_repropagated(latency_steps):
    rng = np.random.default_rng(3)
    cfg = TrackerConfig(events_when="always")
    truth = [cv_truth(k * DT) for k in range(0, 260)]
    frames = list(range(0, 200, 9))
    noisy = {k: (truth[k][0] + rng.normal(0, 1.0), truth[k][1] + rng.normal(0, 1.0))
             for k in frames}
    events = {k: Measurement(k * DT, (truth[k][0] + rng.normal(0, 3.0),
                                      truth[k][1] + rng.normal(0, 3.0)), 3.0, "event")
              for k in range(1, 260, 2)}
    on_time = [detection(k * DT, noisy[k]) for k in frames]
    delayed = [detection(k * DT, noisy[k], latency_steps * DT) for k in frames]
    s0, o0 = run(on_time, 250, cfg, omega=(0.05, 0.4, 0.02), events=events)
    s1, o1 = run(delayed, 250, cfg, omega=(0.05, 0.4, 0.02), events=events)
    # once every result has arrived, the two trackers hold the same state
    np.testing.assert_allclose(combine(s1[-1].estimate)[0], combine(s0[-1].estimate)[0],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(combine(s1[-1].estimate)[1], combine(s0[-1].estimate)[1],
                               rtol=1e-9, atol=1e-9)
    assert o1[-1].position == pytest.approx(o0[-1].position, abs=1e-9)
    # and before a delayed result arrives, nothing of it is used
    first = latency_steps  # the first result (frame 0) is handed over at step latency_steps
    assert not any(o.found for o in o1[:first - 1])


def test_measurement_outside_the_gate_changes_nothing():
    cfg = TrackerConfig(events_when="always")
    res = [detection(0, (100.0, 100.0)), detection(10 * DT, (101.0, 100.0))]
    far = {15: Measurement(15 * DT, (180.0, 30.0), 3.0, "event")}
    s_without, o_without = run(res, 20, cfg)
    s_with, o_with = run(res, 20, cfg, events=far)
    assert not o_with[14].event_accepted
    for a, b in zip(s_without, s_with, strict=True):
        if a.estimate is None:
            assert b.estimate is None
            continue
        np.testing.assert_array_equal(a.estimate.x, b.estimate.x)
        np.testing.assert_array_equal(a.estimate.P, b.estimate.P)
    near = {15: Measurement(15 * DT, (101.5, 100.5), 3.0, "event")}
    _, o_near = run(res, 20, cfg, events=near)
    assert o_near[14].event_accepted
    assert o_near[14].position != o_without[14].position


def test_pure_rotation_keeps_a_static_targets_bearing():
    """A static target seen by a yawing camera: the tracker, fed its image positions, keeps
    its rotation-free velocity at zero and predicts where the rotation moves it."""
    omega = np.array([0.0, 0.6, 0.0])
    cfg = TrackerConfig(cnn_noise_floor_px=0.3, cnn_noise_box_frac=0.0)
    start = (200.0, 130.0)

    def image_position(t_us: int) -> tuple[float, float]:
        return rotate_pixel(start, rotation_from_vector(omega * t_us * 1e-6), *CAM)

    res = [detection(k * DT, image_position(k * DT)) for k in range(0, 120, 8)]
    _, outs = run(res, 150, cfg, omega=tuple(omega))
    assert outs[-1].found
    # 30 epochs (113 ms) after the last detection, the prediction follows the rotation
    np.testing.assert_allclose(outs[-1].position, image_position(150 * DT), atol=1.0)
    assert np.hypot(*outs[-1].velocity) < 3.0  # px/s: no motion of its own
    # the bearing in a frame that does not turn (the tracked position rotated back) stays
    for k in (60, 100, 149):
        t = (k + 1) * DT
        back = rotate_pixel(outs[k].position, rotation_from_vector(-omega * t * 1e-6), *CAM)
        assert np.hypot(back[0] - start[0], back[1] - start[1]) < 1.0


def test_prediction_moves_with_the_motion_field():
    cfg = TrackerConfig(imm=False)
    est = new_track(Measurement(0, (250.0, 40.0), 1.0, "cnn"), cfg)
    omega = (0.3, -0.5, 0.1)
    pred = predict(est, 0.004, EgoMotion(omega), CAM, cfg)
    u, v = motion_field(250.0, 40.0, CAM, omega)
    x, _ = combine(pred)
    assert x[0] == pytest.approx(250.0 + 0.004 * float(u))
    assert x[1] == pytest.approx(40.0 + 0.004 * float(v))


def test_manoeuvre_raises_the_ca_probability():
    cfg = TrackerConfig(cnn_noise_floor_px=0.5, cnn_noise_box_frac=0.0)

    def truth(t_us):  # straight, then a hard turn at 0.4 s
        t = t_us * 1e-6
        if t < 0.4:
            return 40.0 + 150.0 * t, 120.0
        return 40.0 + 150.0 * t, 120.0 + 0.5 * 3000.0 * (t - 0.4) ** 2

    res = [detection(k * DT, truth(k * DT)) for k in range(0, 200, 4)]
    _, outs = run(res, 200, cfg)
    before = outs[int(0.38e6 / DT)].maneuver_probability
    after = max(o.maneuver_probability for o in outs[int(0.42e6 / DT):int(0.6e6 / DT)])
    assert after > 0.9 and after > before + 0.3


def test_track_ends_after_misses_and_restarts_on_reacquisition():
    cfg = TrackerConfig(max_misses=3, reacquire_after=2)
    miss = [CnnResult(k * DT, k * DT, False) for k in (10, 20, 30)]
    res = [detection(0, (100.0, 100.0))] + miss
    _, outs = run(res, 40, cfg)
    assert outs[5].found and outs[25].found and not outs[35].found
    # two detections in a row far outside the gate restart the track there
    res = [detection(0, (100.0, 100.0)), detection(10 * DT, (101.0, 100.0)),
           detection(20 * DT, (250.0, 30.0)), detection(30 * DT, (251.0, 30.0))]
    _, outs = run(res, 40, cfg)
    assert np.hypot(outs[25][1][0] - 101.0, outs[25][1][1] - 100.0) < 5  # first one rejected
    assert np.hypot(outs[35][1][0] - 251.0, outs[35][1][1] - 30.0) < 5


def test_stale_results_are_dropped_and_counted():
    cfg = TrackerConfig(history_us=20 * DT)
    res = [detection(0, (100.0, 100.0), latency_us=40 * DT)]
    _, outs = run(res, 45, cfg)
    assert outs[39].stale_cnn == 1 and not any(o.found for o in outs)


def test_target_tracker_holds_the_state_and_checks_time_order():
    tr = TargetTracker(CAM, TrackerConfig(), start_us=0)
    out = tr.step(DT, EgoMotion(), [detection(0, (50.0, 60.0))])
    assert out.found and out.cnn_accepted == 1
    assert out.position == pytest.approx((50.0, 60.0))
    with pytest.raises(ValueError, match="forward in time"):
        tr.step(DT, EgoMotion())


@pytest.mark.parametrize("field,value", [("gate_chi2", 0.0), ("cv_accel_psd", math.inf),
                                         ("max_misses", 0), ("cnn_noise_box_frac", -1.0)])
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        TrackerConfig(**{field: value})


def test_a_result_from_the_future_is_refused_and_old_misses_are_stale():
    cfg = TrackerConfig(history_us=10 * DT)
    state = initial_state(0)
    state, _ = tracker_step(state, DT, EgoMotion(), CAM, cfg)
    with pytest.raises(ValueError, match="only once they exist"):
        tracker_step(state, 2 * DT, EgoMotion(), CAM, cfg, [detection(3 * DT, (5.0, 5.0))])
    _, outs = run([detection(0, (50.0, 50.0)), CnnResult(0, 30 * DT, False)], 35, cfg)
    assert outs[29].stale_cnn == 1  # the miss's frame is older than the history


def test_events_only_while_the_cnn_misses_and_in_their_own_gate():
    near = {15: Measurement(15 * DT, (101.5, 100.5), 3.0, "event"),
            25: Measurement(25 * DT, (101.5, 100.5), 3.0, "event")}
    res = [detection(0, (100.0, 100.0)), detection(10 * DT, (101.0, 100.0)),
           CnnResult(20 * DT, 20 * DT, False)]
    _, outs = run(res, 30, TrackerConfig(events_when="never"), events=near)
    assert not any(o.event_accepted for o in outs)  # the default: the CNN alone
    _, outs = run(res, 30, TrackerConfig(events_when="cnn_missing"), events=near)
    assert not outs[14].event_accepted  # the CNN's last run found the target
    assert outs[24].event_accepted  # after its miss the events carry the track
    _, outs = run(res, 30, TrackerConfig(events_when="always", event_gate_chi2=1e-6),
                  events=near)
    assert not outs[14].event_accepted and not outs[24].event_accepted
    with pytest.raises(ValueError, match="events_when"):
        TrackerConfig(events_when="sometimes")
