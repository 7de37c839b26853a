"""Self-velocity from the gyroscope: v_h = f_x·|ω_yaw|, v_v = f_y·|ω_pitch|."""

import numpy as np
import pytest

from spikefuse.events import (
    CameraIntrinsics,
    ImuData,
    ImuToCamera,
    self_velocity_from_gyro,
    self_velocity_series,
)


def test_hand_case_identity_mapping():
    gyro = np.array([[0.1, -0.2, 5.0], [0.0, 0.0, 0.0]])  # pitch, yaw, roll (rad/s)
    v = self_velocity_from_gyro(gyro, fx_px=500.0, fy_px=400.0)
    assert v.tolist() == [[100.0, 40.0], [0.0, 0.0]]  # roll is ignored


def test_axis_mapping_and_translation():
    gyro = np.array([[0.0, 0.0, 0.3]])  # an IMU whose z axis is the camera's yaw
    mapping = ImuToCamera.from_axes(yaw_axis=2, pitch_axis=0, roll_axis=1, signs=(1, -1, 1))
    v = self_velocity_from_gyro(gyro, 100.0, 100.0, mapping, translation_px_s=[5.0, -2.0])
    assert v[0].tolist() == pytest.approx([35.0, 2.0])


def test_series_from_imu():
    imu = ImuData(np.array([0, 1000]), np.array([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]]))
    k = CameraIntrinsics(300.0, 200.0, 0, 0, 640, 480)
    s = self_velocity_series(imu, k)
    assert s.at(500).tolist() == [300.0, 0.0]
    assert s.at(1000).tolist() == [0.0, 400.0]


def test_errors():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        self_velocity_from_gyro(np.zeros((2, 2)), 1.0, 1.0)
    with pytest.raises(ValueError, match="non-finite"):
        self_velocity_from_gyro(np.array([[np.nan, 0, 0]]), 1.0, 1.0)
    with pytest.raises(ValueError, match="positive"):
        self_velocity_from_gyro(np.zeros((1, 3)), 0.0, 1.0)
    with pytest.raises(ValueError, match="permutation"):
        ImuToCamera.from_axes(0, 0, 1)
    with pytest.raises(ValueError, match="orthonormal"):
        ImuToCamera(((2.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)))
