"""The closed-loop chase: controller behaviour and a short end-to-end run."""

from __future__ import annotations

import numpy as np
import pytest

from spikefuse.events.recording import TargetState
from spikefuse.fusion import Detection
from spikefuse.sim.chase import (
    ChaseConfig,
    ChaseController,
    count_escapes,
    oracle_detector,
    run_chase,
)
from spikefuse.sim.geometry import default_intrinsics
from spikefuse.sim.predator import Observation, PredatorState
from spikefuse.sim.simulate import SimConfig
from spikefuse.sim.trajectories import TrajectoryConfig
from spikefuse.snn.config import FilterConfig


def test_count_escapes_hand_computed():
    t = np.arange(10) * 500_000  # 0.5 s apart
    vis = np.array([0, 1, 1, 0, 0, 0, 1, 0, 0, 0], bool)
    # seen from index 1; out 1.5 s (3..5) → escape; out from 7 to the end (1.0 s) → escape
    assert count_escapes(vis, t, 1.0) == (2, True)
    assert count_escapes(vis, t, 1.6) == (0, False)
    assert count_escapes(np.zeros(5, bool), t[:5], 1.0) == (0, False)


def _controller(mode: str, detect, **kw) -> ChaseController:
    fcfg = FilterConfig(width=64, height=48, epoch_us=1000)
    return ChaseController(ChaseConfig(mode=mode, cnn_latency_ms=2.0, snn_latency_ms=0.0,
                                       **kw), fcfg, default_intrinsics(64, 48), detect,
                           oracle=True)


def _obs(t_us: int, frame_t: int | None, truth=None) -> Observation:
    rgb = np.zeros((48, 64, 3), np.uint8)
    return Observation(t_us=t_us, predator=PredatorState(), frame=rgb, frame_t_us=frame_t,
                       truth=truth)


def test_controller_searches_then_turns_towards_the_target():
    # the target is on the right of the image: the predator must turn right (yaw < 0)
    right = TargetState(np.array([56.0, 24.0]), np.array([52.0, 20.0, 8.0, 8.0]), True, 5.0)
    ctl = _controller("cnn", oracle_detector(), hold_s=0.5, search_yaw_rate_rad_s=0.7)
    cmd = ctl(0.0, _obs(0, 0, right))
    assert cmd.yaw_rate == pytest.approx(0.7) and cmd.forward == 0.0  # nothing yet: search
    cmds = [ctl(k * 1e-3, _obs(k * 1000, 0, right)) for k in range(1, 6)]
    # the CNN result (latency 2 ms) is available from 2 ms on
    assert cmds[0].yaw_rate > 0 and cmds[2].yaw_rate < 0 and cmds[2].forward > 0
    assert cmds[2].yaw_rate == pytest.approx(-2.0 * (56.0 - 32.0) / 32.0)


def test_controller_holds_then_searches_after_losing_the_target():
    seen = TargetState(np.array([32.0, 24.0]), np.array([28.0, 20.0, 8.0, 8.0]), True, 5.0)
    gone = TargetState(np.array([np.nan, np.nan]), np.full(4, np.nan), False, np.nan)
    ctl = _controller("cnn", oracle_detector(), hold_s=0.004,
                      schedule=None)
    for k in range(4):
        ctl(k * 1e-3, _obs(k * 1000, 0, seen))
    assert not ctl.commands[-1][2]  # following
    searching = []
    for k in range(4, 20):
        ctl(k * 1e-3, _obs(k * 1000, k * 1000, gone))
        searching.append(ctl.commands[-1][2])
    assert searching[-1] and not searching[0]


def test_config_errors():
    with pytest.raises(ValueError, match="mode"):
        ChaseConfig(mode="bird")
    with pytest.raises(ValueError, match="target_area_fraction"):
        ChaseConfig(target_area_fraction=0.0)
    with pytest.raises(ValueError, match="hold_s"):
        ChaseConfig(hold_s=-1.0)
    with pytest.raises(ValueError, match="miss_rate"):
        oracle_detector(miss_rate=2.0)
    with pytest.raises(ValueError, match="event emulation"):
        run_chase(SimConfig(events=False, width=64, height=48), ChaseConfig(),
                  lambda p: Detection(False), oracle=True)


def test_short_chase_end_to_end():
    sim = SimConfig(world="sparse-forest", seconds=0.4, width=96, height=72,
                    trajectory=TrajectoryConfig(kind="straight", speed_m_s=2.0,
                                                start_distance_m=4.0), seed=3)
    res, ctl, rec = run_chase(sim, ChaseConfig(mode="fused", cnn_latency_ms=30.0,
                                               snn_latency_ms=0.1), oracle_detector(),
                              oracle=True)
    n_epochs = len(ctl.timeline.streams["snn"])
    assert n_epochs == round(0.4e6 / sim.epoch_us) - 1
    assert set(res.reports) == {"snn", "cnn", "fused"}
    # one inference at a time, results only after their latency
    runs = ctl.timeline.cnn_runs
    assert runs and all(r.available_t_us - r.frame_t_us >= 30_000 for r in runs)
    starts = [r.available_t_us - 30_000 for r in runs]
    assert all(b >= a + 30_000 for a, b in zip(starts, starts[1:], strict=False))
    assert res.in_view_fraction > 0.5
    assert res.predator_xy.shape == res.prey_xy.shape == (n_epochs + 1, 2)
    assert np.isfinite(res.distance_m).any()
    assert res.reports["cnn"].score.accuracy == pytest.approx(1.0)  # the oracle is exact


def test_following_the_rotation_integrates_the_predators_true_turn():
    """With ``follow_rotation`` the timeline's integrated rotation between any two ticks is
    the predator's camera rotation between them (from its logged yaw and pitch), to well under
    a pixel at the image corners — the gyro reading at a tick is the rate held over the epoch
    just ended."""
    from spikefuse.fusion.ego import rotate_pixel
    from spikefuse.sim.geometry import camera_rotation

    sim = SimConfig(world="sparse-forest", seconds=0.4, width=96, height=72,
                    trajectory=TrajectoryConfig(kind="zigzag", speed_m_s=3.0,
                                                start_distance_m=3.0), seed=1)
    _, ctl, _ = run_chase(sim, ChaseConfig(mode="fused", cnn_latency_ms=30.0,
                                           snn_latency_ms=0.1, follow_rotation=True),
                          oracle_detector(), oracle=True)
    hist = ctl.timeline.rotation
    path = ctl.predator_path
    intr = default_intrinsics(96, 72, sim.hfov_deg)
    cam = (intr.fx, intr.fy, intr.cx, intr.cy)
    turned = 0.0
    for i, j in [(0, 20), (10, 60), (30, 104), (0, 104)]:
        (t0, _, yaw0, pitch0), (t1, _, yaw1, pitch1) = path[i], path[j]
        true = camera_rotation(yaw0, pitch0).T @ camera_rotation(yaw1, pitch1)
        turned = max(turned, abs(yaw1 - yaw0) + abs(pitch1 - pitch0))
        for p in [(intr.cx, intr.cy), (0.0, 0.0), (95.0, 71.0)]:
            a = rotate_pixel(p, true, *cam)
            b = rotate_pixel(p, hist.between(t0, t1), *cam)
            assert np.hypot(a[0] - b[0], a[1] - b[1]) < 0.05
    assert turned > 0.05  # the predator really turned (rad)
    assert ChaseConfig().follow_rotation is True
    assert run_chase(sim, ChaseConfig(mode="cnn", cnn_latency_ms=30.0, snn_latency_ms=0.1,
                                      follow_rotation=False),
                     oracle_detector(), oracle=True)[1].timeline.rotation is None


@pytest.mark.parametrize("world,seed", [("open-field", 0), ("dense-forest", 2)])
def test_in_fov_holds_every_tick_the_prey_is_in_view(world, seed):
    """``in_fov`` (the prey's amodal box inside the image, from the logged predator pose and
    the prey's path, occlusion ignored) is true at every tick at which the sim's ground truth
    has the prey in view; a slow CNN loses a fast prey, so both values occur."""
    from spikefuse.sim.chase_report import chase_row

    sim = SimConfig(world=world, seconds=1.0, width=96, height=72, seed=seed,
                    trajectory=TrajectoryConfig(kind="zigzag", speed_m_s=8.0,
                                                start_distance_m=2.5))
    res, ctl, rec = run_chase(sim, ChaseConfig(mode="cnn", cnn_latency_ms=300.0,
                                               snn_latency_ms=0.1), oracle_detector(),
                              oracle=True)
    gt = rec.ground_truth
    ticks = np.array([p[0] for p in ctl.predator_path])
    idx = np.searchsorted(gt.t_us, ticks)
    assert np.array_equal(np.asarray(gt.t_us)[idx], ticks)  # the truth is sampled at ticks
    visible = np.asarray(gt.visible)[idx]
    assert res.in_fov.shape == (len(ticks),) == (res.predator_xy.shape[0],)
    assert not np.any(visible & ~res.in_fov)
    assert res.in_fov.any() and not res.in_fov.all()
    assert res.in_fov_fraction == pytest.approx(res.in_fov.mean())
    assert res.in_fov_fraction >= visible.mean()
    row = chase_row(res)
    assert row["in_fov"] == res.in_fov_fraction
    assert row["cnn_recall"] == pytest.approx(res.reports["cnn"].score.recall, nan_ok=True)


def test_the_falanga_baseline_offers_its_events_where_fused_offers_none():
    from spikefuse.sim.chase import ChaseConfig

    assert ChaseConfig(mode="fused").resolved_tracker().events_when == "never"
    assert ChaseConfig(mode="falanga").resolved_tracker().events_when == "cnn_missing"
    assert ChaseConfig(mode="falanga").resolved_readout().kind == "falanga"
    assert ChaseConfig(mode="cnn").resolved_tracker() is None
