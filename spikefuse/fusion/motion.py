"""The motion field of a moving camera: how a static point moves in the image.

One function, :func:`motion_field`, gives the image velocity of the static scene from the
camera's angular velocity, its linear velocity and the depth (Longuet-Higgins & Prazdny, see
``docs/design.md``, "Moving camera"). Everything that moves image positions with the camera's
own motion uses it: the target tracker's prediction (:mod:`spikefuse.fusion.kalman`), event
compensation (:func:`compensate_events`) and the event readouts
(:mod:`spikefuse.fusion.readout`).

Conventions: camera frame x right, y down, z forward; ``ω`` (rad/s) and ``T`` (m/s) are the
camera's own angular and linear velocity in that frame; depth ``Z`` is the coordinate along
the optical axis (m). Pure yaw ``ω_y > 0`` moves the whole image left; forward flight
``T_z > 0`` expands it from the principal point.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np


class Camera(NamedTuple):
    """Pinhole intrinsics, px (anything with ``fx, fy, cx, cy`` converts: :func:`as_camera`)."""

    fx: float
    fy: float
    cx: float
    cy: float


def as_camera(intrinsics: Any) -> Camera:
    """``intrinsics`` (a :class:`~spikefuse.events.recording.CameraIntrinsics` or anything with
    ``fx, fy, cx, cy``) as a :class:`Camera`.

    Raises:
        ValueError: without finite ``fx, fy > 0, cx, cy``.
    """
    try:
        cam = Camera(*(float(getattr(intrinsics, k)) for k in ("fx", "fy", "cx", "cy")))
    except (AttributeError, TypeError, ValueError) as exc:
        raise ValueError(f"intrinsics must have numeric fx, fy, cx, cy (px), e.g. a "
                         f"CameraIntrinsics; got {intrinsics!r}") from exc
    if not all(math.isfinite(v) for v in cam) or min(cam.fx, cam.fy) <= 0:
        raise ValueError(f"intrinsics need finite fx, fy > 0, cx, cy; got {tuple(cam)!r}")
    return cam


def motion_field(x_px, y_px, camera: Camera, omega_rad_s, velocity_m_s=None,
                 depth_m=None) -> tuple[np.ndarray, np.ndarray]:
    """The image velocity of static points, px/s.

    ``u = f_x·[(−T_x + x̄·T_z)/Z + x̄ȳ·ω_x − (1 + x̄²)·ω_y + ȳ·ω_z]``,
    ``v = f_y·[(−T_y + ȳ·T_z)/Z + (1 + ȳ²)·ω_x − x̄ȳ·ω_y − x̄·ω_z]`` with
    ``x̄ = (x − c_x)/f_x``, ``ȳ = (y − c_y)/f_y``, in float64, in this order of operations.

    Args:
        x_px, y_px: image positions (px), scalars or arrays of one shape.
        camera: the intrinsics.
        omega_rad_s: the camera's angular velocity ``(3,)``, rad/s.
        velocity_m_s: the camera's linear velocity ``(3,)``, m/s; ``None``: rotation only.
        depth_m: depth of each point (m), broadcast against ``x_px``; where it is not finite
            or ≤ 0 (unknown) the translational part is left out (rotation only), as it is
            with ``None``.

    Returns:
        ``(u, v)`` px/s, float64 arrays of the positions' shape.
    """
    x = np.asarray(x_px, dtype=np.float64)
    y = np.asarray(y_px, dtype=np.float64)
    w = np.asarray(omega_rad_s, dtype=np.float64).reshape(3)
    xb = (x - camera.cx) / camera.fx
    yb = (y - camera.cy) / camera.fy
    u = xb * yb * w[0] - (1.0 + xb * xb) * w[1] + yb * w[2]
    v = (1.0 + yb * yb) * w[0] - xb * yb * w[1] - xb * w[2]
    if velocity_m_s is not None and depth_m is not None:
        t = np.asarray(velocity_m_s, dtype=np.float64).reshape(3)
        z = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), u.shape)
        known = np.isfinite(z) & (z > 0)
        inv_z = np.where(known, 1.0 / np.where(known, z, 1.0), 0.0)
        u = u + (-t[0] + xb * t[2]) * inv_z
        v = v + (-t[1] + yb * t[2]) * inv_z
    return camera.fx * u, camera.fy * v


def rotational_flow_jacobian(x_px: float, y_px: float, camera: Camera,
                             omega_rad_s) -> np.ndarray:
    """``∂(u, v)/∂(x, y)`` of the rotational motion field at one point, 1/s, ``(2, 2)``."""
    w = np.asarray(omega_rad_s, dtype=np.float64).reshape(3)
    xb = (float(x_px) - camera.cx) / camera.fx
    yb = (float(y_px) - camera.cy) / camera.fy
    du_dxb = yb * w[0] - 2.0 * xb * w[1]
    du_dyb = xb * w[0] + w[2]
    dv_dxb = -yb * w[1] - w[2]
    dv_dyb = 2.0 * yb * w[0] - xb * w[1]
    return np.array([[du_dxb, du_dyb * camera.fx / camera.fy],
                     [dv_dxb * camera.fy / camera.fx, dv_dyb]])


def compensate_events(x_px, y_px, t_us, t_ref_us: int, camera: Camera, omega_rad_s,
                      velocity_m_s=None, depth_m=None) -> tuple[np.ndarray, np.ndarray]:
    """Moves events to where the static scene they saw is at ``t_ref_us``.

    An event at ``(x, y, t)`` goes to ``(x + u·(t_ref − t), y + v·(t_ref − t))`` with the motion
    field ``(u, v)`` at the event (one first-order step: the field is held over the
    interval). Nothing is rounded or dropped here: callers round to pixels and clip to their
    window.

    Args:
        x_px, y_px: event positions (px), ``(N,)``.
        t_us: event times, µs ``(N,)``.
        t_ref_us: the time to move them to, µs.
        camera: the intrinsics.
        omega_rad_s: the camera's angular velocity ``(3,)`` over the interval, rad/s.
        velocity_m_s: its linear velocity ``(3,)``, m/s, or ``None``.
        depth_m: depth per event (m, or a scalar), or ``None`` (rotation only).

    Returns:
        ``(x, y)`` px, float64 ``(N,)``.
    """
    x = np.asarray(x_px, dtype=np.float64)
    y = np.asarray(y_px, dtype=np.float64)
    u, v = motion_field(x, y, camera, omega_rad_s, velocity_m_s, depth_m)
    dt = (int(t_ref_us) - np.asarray(t_us, dtype=np.int64)).astype(np.float64) * 1e-6
    return x + u * dt, y + v * dt


__all__ = ["Camera", "as_camera", "compensate_events", "motion_field",
           "rotational_flow_jacobian"]
