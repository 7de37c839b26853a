"""Frames, poses and the pinhole projection of the synthetic world.

Conventions (the renderer, the prey and the simulator all follow them):

- **World frame**: ``x`` east, ``y`` north, ``z`` up, in metres. The ground is the plane
  ``z = 0``.
- **Camera frame** (docs/design.md): ``x`` right, ``y`` down, ``z`` forward (the optical axis).
- A :class:`Pose` holds the camera centre in the world and the rotation **world-from-camera**
  ``R`` (its columns are the camera's ``x``, ``y``, ``z`` axes written in world coordinates), so
  a camera-frame vector ``v_c`` is ``R @ v_c`` in the world and a world point ``p`` is
  ``R.T @ (p − position)`` in the camera frame.
- **Euler angles** (:func:`camera_rotation`), applied as ``R = Rz(yaw) · Rx(pitch) · Ry(roll) ·
  B0`` where ``B0`` is the level camera looking north:

  - ``yaw`` about the world ``z`` axis; 0 = looking north, **positive = turning left**
    (counter-clockwise seen from above: yaw = +π/2 looks west);
  - ``pitch`` about the camera's right axis; **positive = nose up**;
  - ``roll`` about the forward (optical) axis; **positive = right side down** (clockwise as
    seen from behind the camera).

- **Pixels**: pixel ``(x, y)`` (column, row) has its centre at integer coordinates and covers
  ``[x − ½, x + ½] × [y − ½, y + ½]``; the ray through image point ``(u, v)`` has camera-frame
  direction ``((u − cx)/fx, (v − cy)/fy, 1)``. Lens distortion is ignored (the synthetic camera
  is an ideal pinhole).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spikefuse.events.recording import CameraIntrinsics

DEFAULT_WIDTH = 640
DEFAULT_HEIGHT = 480
DEFAULT_HFOV_DEG = 70.0
"""The synthetic camera's default size (px) and horizontal field of view (degrees)."""


def default_intrinsics(width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT,
                       hfov_deg: float = DEFAULT_HFOV_DEG) -> CameraIntrinsics:
    """The synthetic pinhole camera: square pixels, principal point at the image centre
    (``((W − 1)/2, (H − 1)/2)``), 640×480 px and 70° horizontal FoV by default (f ≈ 457 px)."""
    return CameraIntrinsics.from_fov(width, height, hfov_deg)


LEVEL_NORTH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""World-from-camera rotation of a level camera looking north (yaw = pitch = roll = 0): camera
``x`` (right) = east, camera ``y`` (down) = −up, camera ``z`` (forward) = north."""


def rot_x(angle_rad: float) -> np.ndarray:
    """Right-handed rotation by ``angle_rad`` about the ``x`` axis, ``(3, 3)``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    """Right-handed rotation by ``angle_rad`` about the ``y`` axis, ``(3, 3)``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    """Right-handed rotation by ``angle_rad`` about the ``z`` axis, ``(3, 3)``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def body_rotation(yaw_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> np.ndarray:
    """World-from-body rotation of a vehicle whose body frame is ``x`` right, ``y`` forward,
    ``z`` up (level and facing north at zero angles).

    Same angle conventions as :func:`camera_rotation`: yaw positive turns left (CCW from above),
    pitch positive raises the nose, roll positive lowers the right side.

    Args:
        yaw_rad, pitch_rad, roll_rad: angles in rad.

    Returns:
        ``(3, 3)`` rotation; its columns are the body's right, forward and up axes in the world.
    """
    return rot_z(yaw_rad) @ rot_x(pitch_rad) @ rot_y(roll_rad)


def camera_rotation(yaw_rad: float, pitch_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """World-from-camera rotation for the given Euler angles (see the module docstring).

    ``yaw`` about world ``z`` (0 = looking north, positive = turning left / counter-clockwise
    seen from above), ``pitch`` positive = nose up, ``roll`` about the optical axis, positive =
    right side down. At ``yaw = pitch = roll = 0`` the camera looks north with its ``x`` axis
    east and its ``y`` axis pointing down.

    Args:
        yaw_rad: heading in rad.
        pitch_rad: elevation of the optical axis in rad.
        roll_rad: rotation about the optical axis in rad.

    Returns:
        ``(3, 3)`` float64 rotation world-from-camera (columns = camera axes in the world).
    """
    return body_rotation(yaw_rad, pitch_rad, roll_rad) @ LEVEL_NORTH


@dataclass(frozen=True, eq=False)
class Pose:
    """A camera pose in the world.

    Attributes:
        position: camera centre in the world, m, shape ``(3,)`` (float64, read-only copy).
        rotation: world-from-camera rotation, shape ``(3, 3)`` (columns = camera ``x`` right,
            ``y`` down, ``z`` forward in world coordinates); must be orthonormal with det +1.
    """

    position: np.ndarray
    rotation: np.ndarray

    def __post_init__(self):
        pos = np.array(self.position, dtype=np.float64).reshape(-1)
        rot = np.array(self.rotation, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"Pose.position must be 3 finite numbers; got {self.position!r}")
        if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
            raise ValueError(f"Pose.rotation must be a finite (3, 3) matrix; got {rot.shape}")
        if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError("Pose.rotation must be a proper rotation (orthonormal, det +1)")
        pos.flags.writeable = False
        rot.flags.writeable = False
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "rotation", rot)

    @classmethod
    def from_euler(
        cls, position, yaw_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0
    ) -> Pose:
        """A pose from a position (m) and Euler angles (rad, see :func:`camera_rotation`)."""
        return cls(position, camera_rotation(yaw_rad, pitch_rad, roll_rad))

    @property
    def forward(self) -> np.ndarray:
        """The optical axis (camera ``z``) in the world, unit ``(3,)``."""
        return self.rotation[:, 2]

    def world_to_camera(self, points_world) -> np.ndarray:
        """World points ``(N, 3)`` (m) in the camera frame ``(N, 3)`` (m)."""
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return (p - self.position) @ self.rotation

    def camera_to_world(self, points_cam) -> np.ndarray:
        """Camera-frame points ``(N, 3)`` (m) in the world ``(N, 3)`` (m)."""
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        return p @ self.rotation.T + self.position

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Pose)
            and np.array_equal(self.position, other.position)
            and np.array_equal(self.rotation, other.rotation)
        )

    __hash__ = None  # mutable-looking array fields: no hashing


def project(points_world, pose: Pose, intrinsics: CameraIntrinsics):
    """Pinhole projection of world points.

    Args:
        points_world: ``(N, 3)`` (or ``(3,)``) points in the world, m.
        pose: the camera pose.
        intrinsics: the camera (``fx``, ``fy``, ``cx``, ``cy`` px; distortion ignored).

    Returns:
        ``(uv, depth_z)``: ``uv`` float64 ``(N, 2)`` image coordinates ``(x, y)`` in px (pixel
        centres at integers), NaN for points with ``depth_z ≤ 0``; ``depth_z`` float64 ``(N,)``
        the coordinate along the optical axis in m (points behind the camera have
        ``depth_z ≤ 0``).
    """
    pc = pose.world_to_camera(points_world)
    z = pc[:, 2]
    uv = np.full((pc.shape[0], 2), np.nan)
    front = z > 0
    zf = z[front]
    uv[front, 0] = intrinsics.fx * pc[front, 0] / zf + intrinsics.cx
    uv[front, 1] = intrinsics.fy * pc[front, 1] / zf + intrinsics.cy
    return uv, z


def pixel_ray(u: float, v: float, pose: Pose, intrinsics: CameraIntrinsics) -> np.ndarray:
    """World-frame direction of the ray through image point ``(u, v)`` (px), scaled so its
    camera-``z`` component is 1 (a point ``position + t·d`` has z-depth ``t``), ``(3,)``."""
    d_cam = np.array(
        [(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0]
    )
    return pose.rotation @ d_cam


def look_at(position, target, roll_rad: float = 0.0) -> Pose:
    """A camera pose at ``position`` (m) looking at ``target`` (m), with the given roll (rad).

    Raises:
        ValueError: when ``target`` coincides with ``position`` or lies straight above/below.
    """
    p = np.asarray(position, dtype=np.float64).reshape(3)
    d = np.asarray(target, dtype=np.float64).reshape(3) - p
    horiz = math.hypot(d[0], d[1])
    if horiz < 1e-12:
        raise ValueError("look_at: target must not be straight above/below or at the camera")
    yaw = math.atan2(-d[0], d[1])
    pitch = math.atan2(d[2], horiz)
    return Pose.from_euler(p, yaw, pitch, roll_rad)
