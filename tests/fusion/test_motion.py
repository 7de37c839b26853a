"""The motion field (:mod:`spikefuse.fusion.motion`) against the simulator's own geometry.

The simulator moves the predator (:func:`~spikefuse.sim.predator.step_predator`) and projects
the world (:func:`~spikefuse.sim.geometry.project`); the image velocity of static points
measured there by a finite difference must be what :func:`motion_field` predicts from the
predator's camera-frame angular and linear velocity
(:meth:`~spikefuse.sim.predator.PredatorState.angular_velocity_camera`,
:meth:`~spikefuse.sim.predator.PredatorState.velocity_camera`): the two sides' conventions
(axes, signs, depth) must agree.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikefuse.fusion.motion import (
    Camera,
    as_camera,
    compensate_events,
    motion_field,
    rotational_flow_jacobian,
)
from spikefuse.sim.geometry import default_intrinsics, project
from spikefuse.sim.predator import PredatorLimits, PredatorState, VelocityCommand, step_predator

INSTANT = PredatorLimits(max_accel_m_s2=math.inf)
"""Limits under which the commanded velocity holds from the first instant (no ramp)."""
DT_S = 1e-5
"""Finite-difference step (s): the first-order error is about ``rate·dt`` ≈ 1e-5 relative."""
RTOL = 1e-4


def _state(command: VelocityCommand, yaw_rad=0.0, pitch_rad=0.0) -> PredatorState:
    """The predator flying ``command`` (its velocity and rates already the command's)."""
    start = PredatorState(position=(1.0, -2.0, 3.0), yaw_rad=yaw_rad, pitch_rad=pitch_rad)
    return step_predator(start, command, 0.0, INSTANT)


def _static_points(state: PredatorState, intr, rng, n=200):
    """Random static world points in front of the camera: pixels inside the image, depths
    (z along the optical axis) from 1.5 to 40 m."""
    u = rng.uniform(0, intr.width - 1, n)
    v = rng.uniform(0, intr.height - 1, n)
    z = rng.uniform(1.5, 40.0, n)
    pc = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=1)
    return state.pose.camera_to_world(pc), z


def _measured_and_predicted(command, rng, yaw_rad=0.0, pitch_rad=0.0):
    """``(uv0, z0, finite-difference flow, motion_field flow, ω, T)`` for one motion."""
    intr = default_intrinsics()
    s0 = _state(command, yaw_rad, pitch_rad)
    s1 = step_predator(s0, command, DT_S, INSTANT)
    pts, z = _static_points(s0, intr, rng)
    uv0, z0 = project(pts, s0.pose, intr)
    uv1, _ = project(pts, s1.pose, intr)
    np.testing.assert_allclose(z0, z, rtol=1e-12)
    measured = (uv1 - uv0) / DT_S
    omega, vel = s0.angular_velocity_camera(), s0.velocity_camera()
    u, v = motion_field(uv0[:, 0], uv0[:, 1], as_camera(intr), omega, vel, z0)
    return uv0, z0, measured, np.stack([u, v], axis=1), omega, vel


def _assert_flow_close(measured, predicted, rtol=RTOL):
    err = np.linalg.norm(measured - predicted, axis=1)
    scale = np.linalg.norm(predicted, axis=1)
    assert np.all(scale > 0)
    assert np.max(err / scale) < rtol, np.max(err / scale)


# ---------------------------------------------------------------------------------------------
# against the simulator's projection


def test_pure_yaw_moves_the_whole_image_left_for_positive_omega_y(rng):
    # turning right (yaw rate < 0) is ω_y > 0 in camera axes (y down)
    uv0, z0, measured, predicted, omega, vel = _measured_and_predicted(
        VelocityCommand(yaw_rate=-0.8), rng)
    np.testing.assert_allclose(omega, [0.0, 0.8, 0.0], atol=1e-12)
    np.testing.assert_allclose(vel, 0.0, atol=1e-12)
    _assert_flow_close(measured, predicted)
    assert np.all(measured[:, 0] < 0) and np.all(predicted[:, 0] < 0)
    # rotation alone: the flow does not depend on depth
    u, v = motion_field(uv0[:, 0], uv0[:, 1], as_camera(default_intrinsics()), omega)
    np.testing.assert_allclose(np.stack([u, v], axis=1), predicted, rtol=1e-12)


def test_pure_pitch_moves_the_image_down_for_nose_up(rng):
    _, _, measured, predicted, omega, vel = _measured_and_predicted(
        VelocityCommand(pitch_rate=0.5), rng, pitch_rad=0.2)
    np.testing.assert_allclose(omega, [0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(vel, 0.0, atol=1e-12)
    _assert_flow_close(measured, predicted)
    assert np.all(measured[:, 1] > 0)


def test_pure_forward_flight_expands_from_the_principal_point(rng):
    intr = default_intrinsics()
    uv0, z0, measured, predicted, omega, vel = _measured_and_predicted(
        VelocityCommand(forward=4.0), rng, yaw_rad=0.7)
    np.testing.assert_allclose(omega, 0.0, atol=1e-12)
    np.testing.assert_allclose(vel, [0.0, 0.0, 4.0], atol=1e-12)
    _assert_flow_close(measured, predicted)
    r = uv0 - np.array([intr.cx, intr.cy])
    # radial (outward, no sideways part) ...
    assert np.all(np.sum(measured * r, axis=1) > 0)
    cross = measured[:, 0] * r[:, 1] - measured[:, 1] * r[:, 0]
    np.testing.assert_allclose(cross / (np.linalg.norm(measured, axis=1)
                                        * np.linalg.norm(r, axis=1)), 0.0, atol=1e-4)
    # ... at |flow| = |r|·T_z/Z: nearer points move faster
    np.testing.assert_allclose(np.linalg.norm(measured, axis=1) * z0 / np.linalg.norm(r, axis=1),
                               4.0, rtol=RTOL)


def test_combined_rotation_and_translation(rng):
    cmd = VelocityCommand(forward=3.0, lateral=-1.5, vertical=-0.8, yaw_rate=0.6,
                          pitch_rate=-0.4)
    uv0, z0, measured, predicted, omega, vel = _measured_and_predicted(
        cmd, rng, yaw_rad=1.0, pitch_rad=0.25)
    # every component is in play: yaw at a pitch has ω_y and ω_z, the level translation has
    # all of T_x, T_y, T_z in the pitched camera
    assert np.all(np.abs(omega) > 0.1) and np.all(np.abs(vel) > 0.5)
    _assert_flow_close(measured, predicted)
    # and the translation matters: rotation alone is far off for the near points
    u, v = motion_field(uv0[:, 0], uv0[:, 1], as_camera(default_intrinsics()), omega)
    near = z0 < 5
    rot_only_err = np.linalg.norm(np.stack([u, v], axis=1)[near] - measured[near], axis=1)
    assert np.median(rot_only_err / np.linalg.norm(measured[near], axis=1)) > 0.05


# ---------------------------------------------------------------------------------------------
# hand-computed cases

CAM = Camera(fx=500.0, fy=400.0, cx=320.0, cy=240.0)


def test_principal_point_hand_cases():
    u, v = motion_field(CAM.cx, CAM.cy, CAM, [0.0, 0.3, 0.0])
    assert u == pytest.approx(-500.0 * 0.3) and v == 0.0
    u, v = motion_field(CAM.cx, CAM.cy, CAM, [0.2, 0.0, 0.0])
    assert u == 0.0 and v == pytest.approx(400.0 * 0.2)
    u, v = motion_field(CAM.cx, CAM.cy, CAM, [0.0, 0.0, 1.0])  # roll: still at the centre
    assert u == 0.0 and v == 0.0
    assert np.shape(u) == ()


def test_translation_hand_case():
    # x̄ = 0.1, ȳ = −0.2, T = (1, 2, 3) m/s, Z = 4 m, no rotation
    x, y = CAM.cx + 0.1 * CAM.fx, CAM.cy - 0.2 * CAM.fy
    u, v = motion_field(x, y, CAM, [0.0, 0.0, 0.0], [1.0, 2.0, 3.0], 4.0)
    assert u == pytest.approx(500.0 * (-1.0 + 0.1 * 3.0) / 4.0)
    assert v == pytest.approx(400.0 * (-2.0 - 0.2 * 3.0) / 4.0)


def test_unknown_depth_drops_the_translation(rng):
    x = rng.uniform(0, 640, 6)
    y = rng.uniform(0, 480, 6)
    w = [0.1, -0.4, 0.05]
    t = [2.0, -1.0, 5.0]
    rot_u, rot_v = motion_field(x, y, CAM, w)
    depth = np.array([0.0, np.nan, -3.0, np.inf, 2.0, 10.0])
    u, v = motion_field(x, y, CAM, w, t, depth)
    unknown = slice(0, 4)
    np.testing.assert_array_equal(u[unknown], rot_u[unknown])
    np.testing.assert_array_equal(v[unknown], rot_v[unknown])
    assert np.all(u[4:] != rot_u[4:]) and np.all(np.isfinite(u)) and np.all(np.isfinite(v))
    # no depth at all, or no velocity: rotation only
    for args in ((t, None), (None, depth)):
        u2, v2 = motion_field(x, y, CAM, w, *args)
        np.testing.assert_array_equal(u2, rot_u)
        np.testing.assert_array_equal(v2, rot_v)
    # a scalar depth broadcasts
    u3, _ = motion_field(x, y, CAM, w, t, 2.0)
    u4, _ = motion_field(x, y, CAM, w, t, np.full(6, 2.0))
    np.testing.assert_array_equal(u3, u4)


def test_as_camera_accepts_intrinsics_and_rejects_bad_ones():
    intr = default_intrinsics()
    cam = as_camera(intr)
    assert cam == Camera(intr.fx, intr.fy, intr.cx, intr.cy)
    for bad in (object(), Camera(0.0, 1.0, 0.0, 0.0), Camera(1.0, 1.0, math.nan, 0.0)):
        with pytest.raises(ValueError, match="fx"):
            as_camera(bad)


# ---------------------------------------------------------------------------------------------
# the Jacobian and event compensation


def test_rotational_flow_jacobian_matches_a_numerical_derivative(rng):
    h = 1e-2  # px: the field is quadratic in x, y, so central differences are exact
    for _ in range(20):
        x, y = rng.uniform(0, 640), rng.uniform(0, 480)
        w = rng.normal(0.0, 1.0, 3)
        jac = rotational_flow_jacobian(x, y, CAM, w)
        num = np.zeros((2, 2))
        for j, (dx, dy) in enumerate(((h, 0.0), (0.0, h))):
            up = np.array(motion_field(x + dx, y + dy, CAM, w))
            dn = np.array(motion_field(x - dx, y - dy, CAM, w))
            num[:, j] = (up - dn) / (2 * h)
        assert jac.shape == (2, 2)
        np.testing.assert_allclose(jac, num, rtol=1e-7, atol=1e-9)


def _edge_events(rng, omega_y, epoch_us, n=400):
    """Events of a static vertical edge (at ``x̄ = tan θ0`` at t = 0, rows ``ȳ0``) seen by a
    camera yawing at ``ω_y``: where each edge point is at its event time and at the epoch end.

    Rotating by ``α = ω_y·t`` about the camera's y axis maps ``(tan θ, ȳ)`` to
    ``(tan(θ − α), ȳ·cos θ / cos(θ − α))``.
    """
    theta0 = 0.35
    t_us = np.sort(rng.integers(0, epoch_us + 1, n))
    y0 = rng.uniform(-0.4, 0.4, n)

    def at(t_s):
        a = omega_y * t_s
        return (CAM.cx + CAM.fx * np.tan(theta0 - a),
                CAM.cy + CAM.fy * y0 * math.cos(theta0) / np.cos(theta0 - a))

    x, y = at(t_us * 1e-6)
    x_end, y_end = at(np.full(n, epoch_us * 1e-6))
    return x, y, t_us, x_end, y_end


def test_compensation_collapses_a_static_edge_to_one_column(rng):
    omega_y, epoch_us = 2.0, 20_000
    x, y, t_us, x_end, y_end = _edge_events(rng, omega_y, epoch_us)
    assert np.ptp(x) > 15.0  # the raw edge smears over many columns
    w = [0.0, omega_y, 0.0]
    cx, cy = compensate_events(x, y, t_us, epoch_us, CAM, w)
    assert cx.dtype == np.float64 and cx.shape == x.shape
    # one column, where the edge is at the epoch end, up to the first-order step's error
    # ½·ẍ·τ² with ẍ = 2·f_x·ω²·tan θ·sec² θ (≈ 0.33 px here, against a 22 px smear)
    theta = 0.35
    second_order = (CAM.fx * omega_y**2 * math.tan(theta) / math.cos(theta) ** 2
                    * (epoch_us * 1e-6) ** 2)
    assert np.ptp(cx) < 1.05 * second_order
    assert np.max(np.abs(cx - x_end)) < 1.05 * second_order
    # the rows drift too (by up to ~2 px here); compensated to a fraction of a pixel
    assert np.max(np.abs(y - y_end)) > 1.5 and np.max(np.abs(cy - y_end)) < 0.25
    at_end = t_us == epoch_us
    np.testing.assert_array_equal(cx[at_end], x[at_end])
    # the opposite rotation makes it worse, not better
    wx, _ = compensate_events(x, y, t_us, epoch_us, CAM, [0.0, -omega_y, 0.0])
    assert np.ptp(wx) > 1.5 * np.ptp(x)
    # pure rotation: a depth with zero velocity changes nothing
    dx, _ = compensate_events(x, y, t_us, epoch_us, CAM, w, [0.0, 0.0, 0.0], 3.0)
    np.testing.assert_array_equal(dx, cx)


def test_rotation_following_is_the_motion_fields_rotation_to_first_order():
    """Algorithm 2's held positions follow the camera with the exact rotation
    (``rotate_pixel``); over one epoch it agrees with the motion field's rotational part."""
    from spikefuse.fusion.ego import rotate_pixel, rotation_from_vector
    from spikefuse.fusion.motion import Camera, motion_field

    cam = Camera(228.5, 228.5, 159.5, 119.5)
    omega = np.array([0.4, -1.2, 0.3])
    dt = 3780e-6
    rng = np.random.default_rng(7)
    for x, y in rng.uniform((0, 0), (320, 240), (20, 2)):
        exact = rotate_pixel((x, y), rotation_from_vector(omega * dt), *cam)
        u, v = motion_field(x, y, cam, omega)
        assert exact[0] == pytest.approx(x + float(u) * dt, abs=0.02)
        assert exact[1] == pytest.approx(y + float(v) * dt, abs=0.02)
