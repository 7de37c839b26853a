"""Predator kinematics: hand cases, limits, exact sub-stepping, programmed motions."""

import math

import numpy as np
import pytest

from spikefuse.sim.geometry import camera_rotation
from spikefuse.sim.imu_emulation import angular_velocity_camera
from spikefuse.sim.predator import (
    PROGRAMS,
    Controller,
    MotionProgram,
    PredatorLimits,
    PredatorState,
    VelocityCommand,
    heading_axes,
    step_predator,
)

INSTANT = PredatorLimits(max_accel_m_s2=math.inf)


def run(state, command, seconds, dt=0.01, limits=INSTANT):
    for _ in range(int(round(seconds / dt))):
        state = step_predator(state, command, dt, limits)
    return state


def test_forward_2_m_s_for_1_s_at_yaw_0_goes_2_m_north():
    s0 = PredatorState(position=[1.0, 2.0, 3.0])
    s1 = run(s0, VelocityCommand(forward=2.0), 1.0)
    np.testing.assert_allclose(s1.position, [1.0, 4.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(s1.velocity, [0.0, 2.0, 0.0], atol=1e-12)
    assert s1.t_s == pytest.approx(1.0)


def test_lateral_is_right_and_vertical_is_up():
    s1 = run(PredatorState(), VelocityCommand(lateral=1.5, vertical=0.5), 2.0)
    np.testing.assert_allclose(s1.position, [3.0, 0.0, 3.0], atol=1e-12)  # east, up


def test_heading_axes_follow_geometry():
    for yaw in (0.0, 0.7, -2.0):
        fwd, right = heading_axes(yaw)
        r = camera_rotation(yaw, 0.0)
        np.testing.assert_allclose(fwd, r[:, 2], atol=1e-12)  # optical axis when level
        np.testing.assert_allclose(right, r[:, 0], atol=1e-12)


def test_yaw_rate_integrates_and_wraps():
    s1 = run(PredatorState(), VelocityCommand(yaw_rate=0.5), 2.0)
    assert s1.yaw_rad == pytest.approx(1.0)
    s2 = run(PredatorState(), VelocityCommand(yaw_rate=2.0), 2.0)  # 4 rad → 4 − 2π
    assert s2.yaw_rad == pytest.approx(4.0 - 2 * math.pi)
    # yaw +π/2 (left) looks west
    s3 = step_predator(PredatorState(), VelocityCommand(yaw_rate=math.pi / 2), 1.0, INSTANT)
    np.testing.assert_allclose(s3.pose.forward, [-1.0, 0.0, 0.0], atol=1e-12)


def test_turning_while_moving_follows_a_circle():
    # forward v while turning at w: a circle of radius v/w; after a half turn it is 2r west
    v, w = 2.0, 0.5
    s = step_predator(PredatorState(position=[0, 0, 2]), VelocityCommand(forward=v, yaw_rate=w),
                      math.pi / w, INSTANT)
    np.testing.assert_allclose(s.position, [-2 * v / w, 0.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(s.velocity, [0.0, -v, 0.0], atol=1e-9)
    assert np.linalg.norm(s.acceleration) == pytest.approx(v * w)  # centripetal


def test_sub_steps_equal_one_step():
    lim = PredatorLimits(max_accel_m_s2=4.0)
    cmd = VelocityCommand(forward=3.0, lateral=-1.0, vertical=0.4, yaw_rate=0.3,
                          pitch_rate=0.2)
    one = step_predator(PredatorState(), cmd, 0.1, lim)
    two = step_predator(step_predator(PredatorState(), cmd, 0.03, lim), cmd, 0.07, lim)
    # while ramping and turning, the ramp's target is taken at each step's start heading:
    # the split differs by ~a·ω·dt² (here < 0.2 mm, < 5 mm/s)
    np.testing.assert_allclose(two.position, one.position, atol=2e-4)
    np.testing.assert_allclose(two.velocity, one.velocity, atol=5e-3)
    assert two.yaw_rad == pytest.approx(one.yaw_rad, abs=1e-12)
    assert two.pitch_rad == pytest.approx(one.pitch_rad, abs=1e-12)
    # without turning the ramp is exact
    cmd2 = VelocityCommand(forward=3.0, vertical=-0.5)
    a = step_predator(PredatorState(), cmd2, 1.0, lim)
    b = run(PredatorState(), cmd2, 1.0, dt=0.05, limits=lim)
    np.testing.assert_allclose(a.position, b.position, atol=1e-12)


def test_acceleration_limit_ramps_the_velocity():
    lim = PredatorLimits(max_accel_m_s2=4.0)
    s = step_predator(PredatorState(), VelocityCommand(forward=2.0), 0.25, lim)
    np.testing.assert_allclose(s.velocity, [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.acceleration, [0.0, 4.0, 0.0], atol=1e-12)
    assert s.position[1] == pytest.approx(0.5 * 4.0 * 0.25**2)
    s = step_predator(PredatorState(), VelocityCommand(forward=2.0), 1.0, lim)
    # 0.5 s ramp (0.5 m) then 0.5 s at 2 m/s (1 m)
    assert s.position[1] == pytest.approx(1.5)
    np.testing.assert_allclose(s.acceleration, 0.0, atol=1e-12)


def test_limits_clip_speed_rates_pitch_and_altitude():
    lim = PredatorLimits(max_speed_m_s=5.0, max_yaw_rate_rad_s=1.0, max_pitch_rad=0.5,
                         max_accel_m_s2=math.inf, min_altitude_m=0.5)
    s = step_predator(PredatorState(), VelocityCommand(forward=30.0, lateral=40.0,
                                                       yaw_rate=9.0), 0.001, lim)
    assert np.linalg.norm(s.velocity[:2]) == pytest.approx(5.0)
    assert s.yaw_rate == 1.0
    s = run(PredatorState(), VelocityCommand(pitch_rate=1.0), 2.0, limits=lim)
    assert s.pitch_rad == pytest.approx(0.5)
    assert s.pitch_rate == 0.0
    s = run(PredatorState(position=[0, 0, 1.0]), VelocityCommand(vertical=-2.0), 1.0,
            limits=lim)
    assert s.position[2] == pytest.approx(0.5)
    assert s.velocity[2] == 0.0


def test_angular_velocity_matches_the_rotation_derivative():
    lim = PredatorLimits(max_accel_m_s2=math.inf)
    s = PredatorState(yaw_rad=0.4, pitch_rad=0.3)
    cmd = VelocityCommand(yaw_rate=0.7, pitch_rate=-0.2)
    s = step_predator(s, cmd, 0.01, lim)
    h = 1e-5
    s2 = step_predator(s, cmd, h, lim)
    np.testing.assert_allclose(s.angular_velocity_camera(),
                               angular_velocity_camera(s.rotation, s2.rotation, h), atol=1e-5)
    level = step_predator(PredatorState(), VelocityCommand(yaw_rate=0.5, pitch_rate=0.1),
                          1e-9, lim)
    np.testing.assert_allclose(level.angular_velocity_camera(), [0.1, -0.5, 0.0], atol=1e-7)


def test_command_validation():
    with pytest.raises(ValueError, match="forward"):
        VelocityCommand(forward=float("nan"))
    with pytest.raises(ValueError, match="dt_s"):
        step_predator(PredatorState(), VelocityCommand(), -1.0)
    with pytest.raises(ValueError, match="kind"):
        MotionProgram(kind="loop")


@pytest.mark.parametrize("kind", PROGRAMS)
def test_programs_are_controllers_with_bounded_commands(kind):
    prog = MotionProgram(kind=kind, speed_m_s=2.0, yaw_rate_rad_s=0.8, period_s=1.0)
    assert isinstance(prog, Controller)
    cmds = [prog(t, None) for t in np.linspace(0, 3, 301)]
    assert all(abs(c.yaw_rate) <= 0.8 + 1e-12 for c in cmds)
    assert all(math.hypot(c.forward, c.lateral) <= 2.0 + 1e-12 for c in cmds)


def test_yaw_sweep_and_orbit_shapes():
    sweep = MotionProgram(kind="yaw-sweep", yaw_rate_rad_s=1.0, period_s=2.0)
    s = PredatorState()
    yaws = []
    for k in range(400):
        s = step_predator(s, sweep(k * 0.005), 0.005, INSTANT)
        yaws.append(s.yaw_rad)
    yaws = np.array(yaws)
    # a triangle wave of amplitude rate·P/4 = 0.5 rad centred on the start heading
    assert yaws.max() == pytest.approx(0.5, abs=0.01)
    assert yaws.min() == pytest.approx(-0.5, abs=0.01)
    assert yaws[-1] == pytest.approx(0.0, abs=0.01)
    orbit = MotionProgram(kind="orbit", speed_m_s=2.0, radius_m=5.0)
    s = PredatorState(position=[0, 0, 2])
    centre = np.array([0.0, 5.0, 2.0])  # 5 m ahead
    for k in range(500):
        s = step_predator(s, orbit(k * 0.01), 0.01, INSTANT)
        assert np.linalg.norm(s.position - centre) == pytest.approx(5.0, abs=1e-6)
        to_c = (centre - s.position) / 5.0
        assert float(to_c @ s.pose.forward) == pytest.approx(1.0, abs=1e-6)
