"""Moving image positions with the camera's own rotation (the gyro), for the fusion.

A CNN detection describes the frame it ran on, captured one CNN latency (or more) before the
fusion uses it. When the camera rotates in between, every static point — and the target, as
far as the camera's own rotation goes — has moved in the image. :class:`RotationHistory`
integrates the gyro's angular velocity over the fusion's steps; :func:`rotate_pixel` moves a
pixel by the rotation between two of its times. The target's own motion is not predicted.

Conventions (docs/design.md): camera frame x right, y down, z forward; the angular velocity is in
that frame, rad/s. A static direction ``d`` (camera coordinates before the rotation) has the
coordinates ``Rᵀ·d`` after the camera turned by ``R`` (``R``'s columns are the new axes in the
old frame); to first order a point at the image centre moves by ``(−f_x·ω_y, f_y·ω_x)·dt``.
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np


def as_angular_velocity(omega_rad_s, what: str = "the angular velocity") -> np.ndarray:
    """``omega`` as float64 ``(3,)`` rad/s (camera frame).

    Raises:
        ValueError: ``<what> must be three finite numbers …`` for anything else.
    """
    try:
        w = np.asarray(omega_rad_s, dtype=np.float64)
    except (TypeError, ValueError):
        w = None
    if w is None or w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ValueError(f"{what} must be three finite numbers (rad/s, camera frame); got "
                         f"{omega_rad_s!r}")
    return w


def rotation_from_vector(rotvec: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """Rodrigues' formula: the rotation matrix of a rotation vector (axis · angle, rad).

    Args:
        rotvec: ``(3,)``, rad.

    Returns:
        float64 ``(3, 3)``.
    """
    r = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)


def rotate_pixel(point_px: tuple[float, float], rotation: np.ndarray, fx: float, fy: float,
                 cx: float, cy: float) -> tuple[float, float] | None:
    """Where a pixel's direction appears after the camera turned by ``rotation``.

    Args:
        point_px: ``(x, y)`` px before the rotation.
        rotation: the camera's rotation ``R`` from then to now, ``(3, 3)`` (new axes in the
            old camera frame).
        fx, fy, cx, cy: the pinhole intrinsics, px.

    Returns:
        ``(x, y)`` px now (it may lie outside the image), or ``None`` when the direction is now
        behind the camera.
    """
    d = np.array([(float(point_px[0]) - cx) / fx, (float(point_px[1]) - cy) / fy, 1.0])
    e = np.asarray(rotation, dtype=np.float64).T @ d
    if e[2] <= 1e-9:
        return None
    return float(fx * e[0] / e[2] + cx), float(fy * e[1] / e[2] + cy)


class RotationHistory:
    """The camera's integrated rotation over time, from gyro readings held per interval.

    ``add(t_us, omega)`` says the camera turned at ``omega`` (rad/s, camera frame) from the
    previous time to ``t_us``. :meth:`between` gives the rotation from one time to another,
    each taken at the latest entry at or before it (the first entry before any).

    Args:
        start_us: the first time, µs (identity rotation there).
    """

    def __init__(self, start_us: int = 0) -> None:
        self.t_us: list[int] = [int(start_us)]
        self.rotation: list[np.ndarray] = [np.eye(3)]

    def add(self, t_us: int, omega_rad_s: np.ndarray | tuple[float, float, float]) -> None:
        """Integrates ``omega`` (rad/s, camera frame) from the last time to ``t_us``.

        Raises:
            ValueError: when ``t_us`` is before the last time or ``omega`` is not three finite
                numbers.
        """
        t = int(t_us)
        w = as_angular_velocity(omega_rad_s)
        if t < self.t_us[-1]:
            raise ValueError(f"rotation times must not decrease; got {t} after {self.t_us[-1]}")
        dt = (t - self.t_us[-1]) * 1e-6
        r = self.rotation[-1] @ rotation_from_vector(w * dt)
        if t == self.t_us[-1]:
            self.rotation[-1] = r
        else:
            self.t_us.append(t)
            self.rotation.append(r)

    def at(self, t_us: int) -> np.ndarray:
        """The rotation from the start to ``t_us`` (held from the latest entry)."""
        i = max(bisect_right(self.t_us, int(t_us)) - 1, 0)
        return self.rotation[i]

    def between(self, t0_us: int, t1_us: int) -> np.ndarray:
        """The camera's rotation from ``t0_us`` to ``t1_us`` (new axes in the old frame)."""
        return self.at(t0_us).T @ self.at(t1_us)


__all__ = ["RotationHistory", "as_angular_velocity", "rotate_pixel", "rotation_from_vector"]
