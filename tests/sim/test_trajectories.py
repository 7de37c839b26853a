"""Prey trajectories: determinism, speed limits, the escape leaving and re-entering the view."""

import math

import numpy as np
import pytest

from spikefuse.events.recording import CameraIntrinsics
from spikefuse.sim.drone import DroneShape, ground_truth_box
from spikefuse.sim.geometry import Pose
from spikefuse.sim.trajectories import (
    TRAJECTORIES,
    PreyTrajectory,
    TrajectoryConfig,
    prey_position,
)

ORIGIN = np.array([3.0, -2.0, 2.0])
T = np.linspace(0.0, 8.0, 8001)


def build(kind, speed=4.0, seed=0, yaw=0.3, **kw):
    return PreyTrajectory.build(TrajectoryConfig(kind=kind, speed_m_s=speed, **kw), seed,
                                ORIGIN, yaw)


@pytest.mark.parametrize("kind", TRAJECTORIES)
@pytest.mark.parametrize("speed", [1.0, 4.0, 10.0])
def test_speed_stays_within_the_limit(kind, speed):
    for seed in range(3):
        tr = build(kind, speed, seed)
        p, v = tr.position_velocity(T)
        fd = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(T)
        assert fd.max() <= speed * (1 + 1e-9)
        assert np.linalg.norm(v, axis=1).max() <= speed * (1 + 1e-9)
        speeds = np.linalg.norm(v, axis=1)
        if kind in ("straight", "zigzag"):
            np.testing.assert_allclose(speeds, speed, rtol=1e-9)
        elif kind == "sinusoid":
            assert speeds.max() == pytest.approx(speed, rel=1e-4)
            assert speeds.min() >= speed * math.sqrt(1 - 0.6**2) * (1 - 1e-9)
        else:  # escape: hovers, or moves at exactly the speed
            hover = speeds < 1e-12
            assert hover.any() and (~hover).any()
            np.testing.assert_allclose(speeds[~hover], speed, rtol=1e-9)
        # the velocity is the derivative of the position
        mid = 0.5 * (v[1:] + v[:-1])
        ok = np.linalg.norm(np.diff(v, axis=0), axis=1) < 1e-9  # away from corners
        np.testing.assert_allclose(np.diff(p, axis=0)[ok] / np.diff(T)[ok, None], mid[ok],
                                   atol=1e-6)


@pytest.mark.parametrize("kind", TRAJECTORIES)
def test_deterministic_for_a_seed_and_different_across_seeds(kind):
    a = build(kind, seed=5).position(T)
    b = build(kind, seed=5).position(T)
    c = build(kind, seed=6).position(T)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_array_equal(prey_position(TrajectoryConfig(kind=kind, speed_m_s=4.0),
                                                T[:10], 5, ORIGIN, 0.3), a[:10])


def test_starts_ahead_of_the_predator():
    tr = build("straight", yaw=math.pi / 2, start_distance_m=6.0)  # predator looks west
    np.testing.assert_allclose(tr.position(0.0), ORIGIN + [-6.0, 0.0, 0.0], atol=1e-12)
    tr = build("straight", yaw=0.0, start_distance_m=5.0, start_bearing_deg=90.0)
    np.testing.assert_allclose(tr.position(0.0), ORIGIN + [5.0, 0.0, 0.0], atol=1e-12)


def test_stays_above_the_floor():
    for seed in range(20):
        tr = build("zigzag", 10.0, seed, start_elevation_deg=-10.0, min_altitude_m=0.5)
        assert tr.position(T)[:, 2].min() >= 0.5 - 1e-12


@pytest.mark.parametrize("kind", ["straight", "sinusoid", "zigzag"])
def test_in_view_kinds_stay_in_the_field_of_view(kind):
    for seed in range(10):
        b = build(kind, 4.0, seed).bearing_deg(T[:4000])  # 4 s
        assert np.abs(b).max() < 35.0


def test_escape_leaves_the_view_and_comes_back():
    k = CameraIntrinsics.from_fov(320, 240, 70.0)
    shape = DroneShape()
    for seed in range(2):
        tr = build("escape", 5.0, seed, yaw=0.0, view_half_angle_deg=35.0,
                   prey_radius_m=shape.bounding_radius_m)
        pose = Pose.from_euler(ORIGIN, 0.0)
        t = np.arange(0.0, 6.0, 0.04)
        visible = np.array([ground_truth_box(tr.state(ti), pose, k, shape)[2] for ti in t])
        assert visible[0]
        changes = np.flatnonzero(np.diff(visible.astype(int)))
        # in → out → in → out → in ... at least one full exit and return
        assert len(changes) >= 2
        assert not visible[changes[0] + 1] and visible[changes[1] + 1]
        out = t[~visible]
        assert out.size * 0.04 >= 0.8  # out of view for at least escape_out_s
        # it comes back to its start
        start = tr.position(0.0)
        assert min(np.linalg.norm(tr.position(ti) - start) for ti in t[changes[1]:]) < 1e-6
        assert np.abs(tr.bearing_deg(t)).max() > 35.0 + 8.0 - 1e-6


def test_prey_state_faces_a_constant_heading_and_tilts_with_speed():
    tr = build("zigzag", 8.0, 1)
    s0, s1 = tr.state(0.1), tr.state(2.0)
    assert s0.yaw_rad == s1.yaw_rad
    assert abs(s0.pitch_rad) + abs(s0.roll_rad) > 0.05  # 8 m/s · 0.03 rad/(m/s) = 0.24 rad


def test_config_validation():
    with pytest.raises(ValueError, match="speed_m_s"):
        TrajectoryConfig(speed_m_s=25.0)
    with pytest.raises(ValueError, match="kind"):
        TrajectoryConfig(kind="loop")
    with pytest.raises(ValueError, match="amplitude_frac"):
        TrajectoryConfig(amplitude_frac=1.0)


def test_start_spread_varies_the_start_point_per_seed():
    starts = []
    for seed in range(20):
        tr = build("straight", seed=seed, yaw=0.0, start_distance_m=6.0, start_spread_deg=15.0)
        rel = tr.position(0.0) - ORIGIN  # yaw 0: forward = north (y), right = east (x)
        assert np.linalg.norm(rel) == pytest.approx(6.0)
        bearing = math.degrees(math.atan2(rel[0], rel[1]))
        elevation = math.degrees(math.asin(rel[2] / 6.0))
        assert abs(bearing) <= 15.0 and abs(elevation) <= 7.5
        starts.append((bearing, elevation))
    assert np.std(np.array(starts), axis=0).min() > 2.0
    # without spread the other draws (the direction) are unchanged
    a = build("zigzag", seed=4, start_spread_deg=0.0).velocity(T[:50])
    b = build("zigzag", seed=4, start_spread_deg=10.0).velocity(T[:50])
    np.testing.assert_array_equal(a, b)


def test_maneuver_times_are_the_velocity_changes():
    from spikefuse.sim.trajectories import PreyTrajectory, TrajectoryConfig

    origin = np.zeros(3)
    assert PreyTrajectory.build(TrajectoryConfig(kind="straight"), 0, origin) \
        .maneuver_times_s(4.0).size == 0
    sin = PreyTrajectory.build(TrajectoryConfig(kind="sinusoid", period_s=1.5), 0, origin)
    np.testing.assert_allclose(sin.maneuver_times_s(2.0), [0.375, 1.125, 1.875])
    zig = PreyTrajectory.build(TrajectoryConfig(kind="zigzag"), 3, origin)
    times = zig.maneuver_times_s(4.0)
    assert times.size >= 4 and np.all((times > 0) & (times <= 4.0))
    for t in times:  # the velocity turns there
        v0, v1 = zig.velocity(t - 1e-3), zig.velocity(t + 1e-3)
        assert np.linalg.norm(v1 - v0) > 0.1
