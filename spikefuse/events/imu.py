"""Self-velocity (px/s) from gyroscope readings and the camera's focal lengths."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikefuse.events.recording import CameraIntrinsics, ImuData
from spikefuse.events.series import SampleHoldSeries


@dataclass(frozen=True)
class ImuToCamera:
    """How the IMU's axes map onto the camera frame (x right, y down, z forward).

    ``omega_camera = rotation @ omega_imu``. The default (identity) suits sensors whose IMU is
    aligned with the pixel array, as on iniVation DVXplorer/DAVIS cameras.

    Attributes:
        rotation: 3×3 rotation, row-major, from IMU axes to camera axes.
    """

    rotation: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                                        (0.0, 0.0, 1.0))

    def __post_init__(self):
        r = np.asarray(self.rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise ValueError(f"ImuToCamera.rotation must be a finite 3×3 matrix; got {r.shape}")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
            raise ValueError("ImuToCamera.rotation must be orthonormal")

    @classmethod
    def from_axes(cls, yaw_axis: int = 1, pitch_axis: int = 0, roll_axis: int = 2,
                  signs: tuple[int, int, int] = (1, 1, 1)) -> ImuToCamera:
        """Builds the mapping from which IMU axis measures camera pitch (about x), yaw (about y)
        and roll (about z). Signs flip an axis; magnitudes do not depend on them."""
        axes = (pitch_axis, yaw_axis, roll_axis)
        if sorted(axes) != [0, 1, 2]:
            raise ValueError(f"pitch/yaw/roll axes must be a permutation of 0, 1, 2; got {axes}")
        r = np.zeros((3, 3))
        for cam_axis, (imu_axis, sign) in enumerate(zip(axes, signs, strict=True)):
            r[cam_axis, imu_axis] = 1.0 if sign >= 0 else -1.0
        return cls(tuple(tuple(float(v) for v in row) for row in r))


def self_velocity_from_gyro(
    gyro_rad_s: np.ndarray,
    fx_px: float,
    fy_px: float,
    mapping: ImuToCamera = ImuToCamera(),
    translation_px_s: np.ndarray | None = None,
) -> np.ndarray:
    """Image-plane speed of the static scene caused by the camera's rotation.

    ``v_h = f_x·|ω_yaw|``, ``v_v = f_y·|ω_pitch|`` (small-angle pinhole flow at the image centre;
    roll is ignored because it moves pixels in opposite directions on either side of the centre).

    Args:
        gyro_rad_s: angular rates in the IMU's axes, rad/s, shape ``(N, 3)``.
        fx_px, fy_px: focal lengths in px.
        mapping: IMU-to-camera axis mapping.
        translation_px_s: optional translational term ``f·|T|/Z_ref`` in px/s, shape ``(N, 2)``
            or ``(2,)``, added to the magnitudes.

    Returns:
        ``(N, 2)`` float64 array of ``(v_h, v_v)`` in px/s, non-negative.

    Raises:
        ValueError: on a wrong shape, non-finite rates or a non-positive focal length.
    """
    gyro = np.asarray(gyro_rad_s, dtype=np.float64)
    if gyro.ndim != 2 or gyro.shape[1] != 3:
        raise ValueError(f"gyro must have shape (N, 3) in rad/s; got {gyro.shape}")
    if not np.all(np.isfinite(gyro)):
        raise ValueError("gyro holds non-finite readings")
    if not (fx_px > 0 and fy_px > 0):
        raise ValueError(f"focal lengths must be positive px; got fx={fx_px}, fy={fy_px}")
    omega_cam = gyro @ np.asarray(mapping.rotation).T
    v = np.stack([fx_px * np.abs(omega_cam[:, 1]), fy_px * np.abs(omega_cam[:, 0])], axis=1)
    if translation_px_s is not None:
        v = v + np.abs(np.broadcast_to(np.asarray(translation_px_s, dtype=np.float64), v.shape))
    return v


def self_velocity_series(
    imu: ImuData, intrinsics: CameraIntrinsics, mapping: ImuToCamera = ImuToCamera()
) -> SampleHoldSeries:
    """Self-velocity at each IMU reading, as a sample-and-hold series of ``(v_h, v_v)`` px/s."""
    v = self_velocity_from_gyro(imu.gyro, intrinsics.fx, intrinsics.fy, mapping)
    return SampleHoldSeries(imu.t_us, v, name="self_velocity")
