"""Moving image positions with the camera's rotation: against the sim's camera geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikefuse.fusion.ego import RotationHistory, rotate_pixel, rotation_from_vector
from spikefuse.sim.geometry import Pose, camera_rotation, default_intrinsics

INTR = default_intrinsics(320, 240, 70.0)
CAM = (INTR.fx, INTR.fy, INTR.cx, INTR.cy)


def _project(pose: Pose, point_w: np.ndarray) -> tuple[float, float]:
    pc = pose.world_to_camera(point_w[None])[0]
    return INTR.fx * pc[0] / pc[2] + INTR.cx, INTR.fy * pc[1] / pc[2] + INTR.cy


def test_rodrigues_hand_cases():
    np.testing.assert_allclose(rotation_from_vector((0, 0, math.pi / 2)) @ [1, 0, 0],
                               [0, 1, 0], atol=1e-12)
    assert np.array_equal(rotation_from_vector((0.0, 0.0, 0.0)), np.eye(3))
    r = rotation_from_vector((0.3, -0.2, 0.5))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


@pytest.mark.parametrize("yaw1, pitch1", [(0.25, 0.0), (-0.1, 0.08), (0.05, -0.2)])
def test_rotate_pixel_matches_the_sim_cameras_projection(yaw1, pitch1):
    """A static world point seen by two camera poses: the pixel moved by their relative
    rotation is where the second pose projects the point."""
    rng = np.random.default_rng(0)
    r0 = camera_rotation(0.1, 0.05)
    r1 = camera_rotation(0.1 + yaw1, 0.05 + pitch1)
    pos = np.array([1.0, -2.0, 2.0])
    p0, p1 = Pose(pos, r0), Pose(pos, r1)
    for _ in range(20):
        d = r0 @ np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0])
        point = pos + rng.uniform(2.0, 30.0) * d
        moved = rotate_pixel(_project(p0, point), r0.T @ r1, *CAM)
        np.testing.assert_allclose(moved, _project(p1, point), atol=1e-9)


def test_first_order_shift_at_the_centre_and_behind_the_camera():
    w, dt = np.array([0.02, 0.5, 0.0]), 1e-3  # pitch and yaw rates, rad/s
    moved = rotate_pixel((INTR.cx, INTR.cy), rotation_from_vector(w * dt), *CAM)
    assert moved[0] - INTR.cx == pytest.approx(-INTR.fx * w[1] * dt, rel=1e-5)
    assert moved[1] - INTR.cy == pytest.approx(INTR.fy * w[0] * dt, rel=1e-5)
    assert rotate_pixel((INTR.cx, INTR.cy), rotation_from_vector((0, math.pi, 0)), *CAM) is None


def test_history_integrates_and_holds():
    h = RotationHistory(start_us=0)
    for k in range(1, 101):  # 100 steps of 1 ms at a constant body rate
        h.add(k * 1000, (0.1, -0.4, 0.2))
    np.testing.assert_allclose(h.between(0, 100_000),
                               rotation_from_vector(np.array([0.1, -0.4, 0.2]) * 0.1),
                               atol=1e-12)
    np.testing.assert_allclose(h.between(30_000, 30_000), np.eye(3), atol=1e-12)
    # between two entries the earlier one holds; before the first, the start
    np.testing.assert_array_equal(h.at(30_500), h.at(30_000))
    np.testing.assert_array_equal(h.at(-5), np.eye(3))
    # composing: 0→40 ms then 40→100 ms is 0→100 ms
    np.testing.assert_allclose(h.between(0, 40_000) @ h.between(40_000, 100_000),
                               h.between(0, 100_000), atol=1e-12)
    with pytest.raises(ValueError, match="must not decrease"):
        h.add(99_000, (0, 0, 0))
    with pytest.raises(ValueError, match="three finite"):
        h.add(101_000, (0, float("nan"), 0))
    with pytest.raises(ValueError, match="three finite"):
        h.add(101_000, (0, 0))
