"""The prey: a quadrotor made of a few exactly ray-traceable primitives.

The drone's **body frame** is ``x`` right, ``y`` forward, ``z`` up, centred on the body; its
world orientation is :func:`~spikefuse.sim.geometry.body_rotation` of the state's yaw, pitch and
roll (yaw 0 = facing north, positive = turning left; pitch positive = nose up; roll positive =
right side down). The geometry, all in the body frame (X configuration, arms on the diagonals):

- a body ellipsoid (semi-axes right/forward/up);
- two crossing arm boxes along the diagonals (= four arms, centre to motor);
- four motor cylinders (vertical) at the arm tips;
- four rotor discs (thin vertical cylinders) above the motors — a spinning propeller's blur,
  rendered as a flat semi-bright disc (no blade flicker).

``span_m`` is the **motor-to-motor diagonal** (the "wheelbase" of a quadrotor frame: a 450 mm
frame has ``span_m = 0.45``); the rotor discs extend ``rotor_radius_frac·span_m`` beyond it.

Primitive table (:func:`prey_primitives`), one row per primitive, body frame, metres:
``[kind, cx, cy, cz, a, b, c, angle, r, g, b]`` with ``kind`` one of :data:`PRIM_ELLIPSOID`
(semi-axes ``a, b, c``), :data:`PRIM_BOX` (half-extents ``a, b, c`` in a frame rotated by
``angle`` rad about ``z``), :data:`PRIM_CYLINDER` (vertical, radius ``a``, half-height ``c``)
and a linear RGB albedo.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np

from spikefuse.events.recording import CameraIntrinsics
from spikefuse.sim.geometry import Pose, body_rotation

PRIM_ELLIPSOID = 0
PRIM_BOX = 1
PRIM_CYLINDER = 2
PRIM_COLUMNS = 11


def _rgb(value, name: str) -> tuple[float, float, float]:
    t = tuple(float(v) for v in value)
    if len(t) != 3 or not all(0.0 <= v <= 1.0 for v in t):
        raise ValueError(f"DroneShape.{name} must be 3 linear values in [0, 1]; got {value!r}")
    return t


@dataclass(frozen=True)
class DroneShape:
    """Size, proportions and colours of the prey quadrotor.

    All ``*_frac`` sizes are fractions of ``span_m``. Colours are linear RGB albedos in [0, 1].

    Attributes:
        span_m: motor-to-motor diagonal in m (default 0.5).
        body_semi_axes_frac: body ellipsoid semi-axes (right, forward, up).
        arm_width_frac: arm width (horizontal).
        arm_thickness_frac: arm thickness (vertical).
        motor_radius_frac: motor cylinder radius.
        motor_height_frac: motor cylinder height (it stands on the arm).
        rotor_radius_frac: rotor disc radius.
        rotor_thickness_frac: rotor disc thickness.
        body_colour, arm_colour, motor_colour, rotor_colour: albedos.
    """

    span_m: float = 0.5
    body_semi_axes_frac: tuple[float, float, float] = (0.12, 0.18, 0.07)
    arm_width_frac: float = 0.04
    arm_thickness_frac: float = 0.03
    motor_radius_frac: float = 0.045
    motor_height_frac: float = 0.07
    rotor_radius_frac: float = 0.24
    rotor_thickness_frac: float = 0.012
    body_colour: tuple[float, float, float] = (0.06, 0.06, 0.07)
    arm_colour: tuple[float, float, float] = (0.04, 0.04, 0.04)
    motor_colour: tuple[float, float, float] = (0.18, 0.17, 0.16)
    rotor_colour: tuple[float, float, float] = (0.30, 0.30, 0.32)

    def __post_init__(self):
        if not (math.isfinite(self.span_m) and self.span_m > 0):
            raise ValueError(f"DroneShape.span_m must be > 0 m; got {self.span_m}")
        axes = tuple(float(v) for v in self.body_semi_axes_frac)
        if len(axes) != 3 or not all(v > 0 for v in axes):
            raise ValueError("DroneShape.body_semi_axes_frac must be 3 positive fractions")
        object.__setattr__(self, "body_semi_axes_frac", axes)
        for name in (
            "arm_width_frac", "arm_thickness_frac", "motor_radius_frac", "motor_height_frac",
            "rotor_radius_frac", "rotor_thickness_frac",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"DroneShape.{name} must be > 0; got {v}")
        for name in ("body_colour", "arm_colour", "motor_colour", "rotor_colour"):
            object.__setattr__(self, name, _rgb(getattr(self, name), name))

    @property
    def bounding_radius_m(self) -> float:
        """Radius (m) of a sphere about the body centre that holds the whole drone."""
        s = self.span_m
        horiz = s / 2 + self.rotor_radius_frac * s
        top = self.arm_thickness_frac * s / 2 + self.motor_height_frac * s + (
            self.rotor_thickness_frac * s
        )
        vert = max(top, self.body_semi_axes_frac[2] * s)
        return math.hypot(max(horiz, max(self.body_semi_axes_frac) * s), vert) * 1.001


@dataclass(frozen=True, eq=False)
class PreyState:
    """Where the prey is at one instant.

    Attributes:
        position: body centre in the world, m, ``(3,)`` (float64, read-only copy).
        yaw_rad: heading (0 = facing north, positive = turning left), rad.
        visible_in_world: ``False`` removes the prey from the scene (e.g. before it appears).
        pitch_rad: nose-up tilt, rad (a quadrotor tilts nose-down, negative, to accelerate).
        roll_rad: right-side-down tilt, rad.
    """

    position: np.ndarray
    yaw_rad: float = 0.0
    visible_in_world: bool = True
    pitch_rad: float = 0.0
    roll_rad: float = 0.0

    def __post_init__(self):
        pos = np.array(self.position, dtype=np.float64).reshape(-1)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"PreyState.position must be 3 finite numbers; got {self.position!r}")
        pos.flags.writeable = False
        object.__setattr__(self, "position", pos)
        for name in ("yaw_rad", "pitch_rad", "roll_rad"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"PreyState.{name} must be finite; got {v}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "visible_in_world", bool(self.visible_in_world))

    @property
    def rotation(self) -> np.ndarray:
        """World-from-body rotation ``(3, 3)`` (columns: right, forward, up)."""
        return body_rotation(self.yaw_rad, self.pitch_rad, self.roll_rad)

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, PreyState)
            and np.array_equal(self.position, other.position)
            and (self.yaw_rad, self.visible_in_world, self.pitch_rad, self.roll_rad)
            == (other.yaw_rad, other.visible_in_world, other.pitch_rad, other.roll_rad)
        )

    __hash__ = None


DronePose = PreyState
"""Alias: the prey's pose is its state."""


def prey_primitives(shape: DroneShape) -> np.ndarray:
    """The drone's primitives in its body frame (see the module docstring for the columns).

    Args:
        shape: the drone.

    Returns:
        float64 ``(13, 11)``: 1 ellipsoid, 2 arm boxes, 4 motors, 4 rotors (in that order, so
        the index of a primitive is stable).
    """
    s = shape.span_m
    rows = []
    ax, ay, az = (v * s for v in shape.body_semi_axes_frac)
    rows.append([PRIM_ELLIPSOID, 0, 0, 0, ax, ay, az, 0.0, *shape.body_colour])
    half_arm = s / 2
    w = shape.arm_width_frac * s / 2
    th = shape.arm_thickness_frac * s / 2
    for ang in (math.pi / 4, -math.pi / 4):
        rows.append([PRIM_BOX, 0, 0, 0, half_arm, w, th, ang, *shape.arm_colour])
    mr = shape.motor_radius_frac * s
    mh = shape.motor_height_frac * s
    motor_z = th + mh / 2
    rr = shape.rotor_radius_frac * s
    rt = shape.rotor_thickness_frac * s
    rotor_z = th + mh + rt / 2
    tips = [
        (half_arm * math.cos(a), half_arm * math.sin(a))
        for a in (math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4, 7 * math.pi / 4)
    ]
    for x, y in tips:
        rows.append([PRIM_CYLINDER, x, y, motor_z, mr, mr, mh / 2, 0.0, *shape.motor_colour])
    for x, y in tips:
        rows.append([PRIM_CYLINDER, x, y, rotor_z, rr, rr, rt / 2, 0.0, *shape.rotor_colour])
    return np.asarray(rows, dtype=np.float64)


def prey_points(state: PreyState, shape: DroneShape, n_per_primitive: int = 400) -> np.ndarray:
    """Points sampled on the drone's surface, in the world (for tests and bounds).

    Deterministic (a fixed spherical/cylindrical grid per primitive, no randomness).

    Args:
        state: where the drone is.
        shape: the drone.
        n_per_primitive: about how many points per primitive.

    Returns:
        float64 ``(N, 3)`` world points, m.
    """
    prims = prey_primitives(shape)
    k = max(int(math.sqrt(n_per_primitive)), 4)
    uu, vv = np.meshgrid(np.linspace(0, 2 * np.pi, k, endpoint=False), np.linspace(0, 1, k))
    uu = uu.ravel()
    vv = vv.ravel()
    pts = []
    for row in prims:
        kind = int(row[0])
        c = row[1:4]
        a, b, cc, ang = row[4], row[5], row[6], row[7]
        if kind == PRIM_ELLIPSOID:
            th = np.pi * vv
            p = np.stack(
                [a * np.sin(th) * np.cos(uu), b * np.sin(th) * np.sin(uu), cc * np.cos(th)], 1
            )
        elif kind == PRIM_BOX:
            # the 8 corners plus points on the 12 edges
            t = np.linspace(-1, 1, k)
            corners = []
            for sx in (-1, 1):
                for sy in (-1, 1):
                    corners.append(np.stack([t, np.full(k, sx), np.full(k, sy)], 1))
                    corners.append(np.stack([np.full(k, sx), t, np.full(k, sy)], 1))
                    corners.append(np.stack([np.full(k, sx), np.full(k, sy), t], 1))
            p = np.concatenate(corners) * np.array([a, b, cc])
            ca, sa = math.cos(ang), math.sin(ang)
            p = p @ np.array([[ca, sa, 0], [-sa, ca, 0], [0, 0, 1]])
        else:
            z = cc * (2 * vv - 1)
            p = np.stack([a * np.cos(uu), a * np.sin(uu), z], 1)
            rim = np.stack([a * np.cos(uu), a * np.sin(uu), np.sign(z + 1e-12) * cc], 1)
            p = np.concatenate([p, rim])
        pts.append(p + c)
    body = np.concatenate(pts)
    return body @ state.rotation.T + state.position


# --------------------------------------------------------------------------------------------
# Exact image bounds in closed form
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _silhouette_parts(shape: DroneShape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The drone as pieces with closed-form silhouettes, in its body frame (cached per shape).

    Returns:
        ``(centres (Q, 3), diag (Q, 3), corners (K, 3))``: Q quadrics ``{c + M^½·s : |s| ≤ 1}``
        with body-frame matrix ``M = diag(diag)`` — the body ellipsoid (semi-axes²) and both
        end discs of every cylinder (``(r², r², 0)``, a cylinder being the convex hull of its
        two end discs) — and the corners of the arm boxes (a box's silhouette is the hull of
        its projected corners). Read-only.
    """
    centres, diag, corners = [], [], []
    for row in prey_primitives(shape):
        kind = int(row[0])
        c = row[1:4]
        a, b, cc, ang = row[4], row[5], row[6], row[7]
        if kind == PRIM_ELLIPSOID:
            centres.append(c)
            diag.append([a * a, b * b, cc * cc])
        elif kind == PRIM_BOX:
            ca, sa = math.cos(ang), math.sin(ang)
            for k in range(8):
                x = a if k & 1 else -a
                y = b if k & 2 else -b
                z = cc if k & 4 else -cc
                corners.append([c[0] + ca * x - sa * y, c[1] + sa * x + ca * y, c[2] + z])
        else:
            for sz in (-1.0, 1.0):
                centres.append(c + [0.0, 0.0, sz * cc])
                diag.append([a * a, a * a, 0.0])
    out = tuple(np.array(v, dtype=np.float64).reshape(-1, 3) for v in (centres, diag, corners))
    for v in out:
        v.flags.writeable = False
    return out


def prey_image_bounds(state: PreyState, shape: DroneShape, pose: Pose,
                      intrinsics: CameraIntrinsics):
    """Exact (unclipped) image bounding box of the drone's silhouette, in closed form.

    The silhouette is the union of its primitives' (each convex). A box's image extent is that
    of its 8 projected corners; an ellipsoid ``{c + M^½ s : |s| ≤ 1}`` (camera frame) and each
    end disc of a cylinder (a degenerate ellipsoid; the cylinder is the convex hull of its two
    discs) touch the plane ``x = u·z`` through the camera centre where
    ``(c_x − u c_z)² = (e_x − u e_z)ᵀ M (e_x − u e_z)``, a quadratic in ``u`` whose two roots
    are the quadric's left and right bounds (likewise for ``y``). Exact to rounding (~1e-12 of
    the normalized image coordinate); a few tens of µs (a numba kernel).

    Args:
        state: the prey.
        shape: its shape.
        pose: the camera.
        intrinsics: the camera's intrinsics.

    Returns:
        ``(x_min, x_max, y_min, y_max)`` in px (continuous image coordinates, pixel centres at
        integers), or ``None`` when part of the drone is at or behind the camera plane
        (``z ≤ 1 mm``), where a pinhole projection is unbounded.
    """
    centres_b, diag_b, corners_b = _silhouette_parts(shape)
    r_cb = pose.rotation.T @ state.rotation  # camera-from-body
    t_cb = pose.rotation.T @ (state.position - pose.position)
    out = np.empty(4)
    if not _bounds_kernel(centres_b, diag_b, corners_b, r_cb, t_cb, out):
        return None
    fx, fy = intrinsics.fx, intrinsics.fy
    return (fx * float(out[0]) + intrinsics.cx, fx * float(out[1]) + intrinsics.cx,
            fy * float(out[2]) + intrinsics.cy, fy * float(out[3]) + intrinsics.cy)


@numba.njit(cache=True)
def _bounds_kernel(centres_b, diag_b, corners_b, r_cb, t_cb, out):
    """:func:`prey_image_bounds` in normalized coordinates: ``out = (u_min, u_max, v_min,
    v_max)``; returns False when a piece reaches ``z ≤ 1 mm``."""
    u0 = np.inf
    u1 = -np.inf
    v0 = np.inf
    v1 = -np.inf
    for q in range(centres_b.shape[0]):
        # centre and M = R diag(D) Rᵀ (the entries against z and the diagonal), camera frame
        c0 = t_cb[0]
        c1 = t_cb[1]
        c2 = t_cb[2]
        mxx = 0.0
        myy = 0.0
        mzz = 0.0
        mxz = 0.0
        myz = 0.0
        for i in range(3):
            bi = centres_b[q, i]
            c0 += r_cb[0, i] * bi
            c1 += r_cb[1, i] * bi
            c2 += r_cb[2, i] * bi
            d = diag_b[q, i]
            mxx += d * r_cb[0, i] * r_cb[0, i]
            myy += d * r_cb[1, i] * r_cb[1, i]
            mzz += d * r_cb[2, i] * r_cb[2, i]
            mxz += d * r_cb[0, i] * r_cb[2, i]
            myz += d * r_cb[1, i] * r_cb[2, i]
        if c2 - math.sqrt(mzz) <= 1e-3:
            return False
        a = c2 * c2 - mzz  # > 0: in front of the camera
        for j in range(2):
            cj = c0 if j == 0 else c1
            mjj = mxx if j == 0 else myy
            mjz = mxz if j == 0 else myz
            b = cj * c2 - mjz
            # b² − a·(c_j² − M_jj), expanded so that no large terms cancel
            disc = cj * cj * mzz - 2.0 * cj * c2 * mjz + c2 * c2 * mjj - (mjj * mzz - mjz * mjz)
            sq = math.sqrt(max(disc, 0.0))
            lo = (b - sq) / a
            hi = (b + sq) / a
            if j == 0:
                u0 = min(u0, lo)
                u1 = max(u1, hi)
            else:
                v0 = min(v0, lo)
                v1 = max(v1, hi)
    for k in range(corners_b.shape[0]):
        p0 = t_cb[0]
        p1 = t_cb[1]
        p2 = t_cb[2]
        for i in range(3):
            bi = corners_b[k, i]
            p0 += r_cb[0, i] * bi
            p1 += r_cb[1, i] * bi
            p2 += r_cb[2, i] * bi
        if p2 <= 1e-3:
            return False
        u = p0 / p2
        v = p1 / p2
        u0 = min(u0, u)
        u1 = max(u1, u)
        v0 = min(v0, v)
        v1 = max(v1, v)
    out[0] = u0
    out[1] = u1
    out[2] = v0
    out[3] = v1
    return True


def ground_truth_box(
    prey: PreyState | None,
    pose: Pose,
    intrinsics: CameraIntrinsics,
    shape: DroneShape | None = None,
    prey_mask: np.ndarray | None = None,
):
    """Ground truth of the prey in one image, computed geometrically.

    The box is the drone's exact silhouette bounding box (all primitives, whether occluded or
    not — an *amodal* box), clipped to the image ``[−½, W − ½] × [−½, H − ½]`` (pixel edges).
    The centre is the projection of the body centre (it may lie outside the image when only part
    of the drone is in view). Visibility: the prey exists (``visible_in_world``), is in front of
    the camera and its box overlaps the image; when ``prey_mask`` (the renderer's) is given, it
    must also hold at least one prey pixel — that is how occlusion by the scene is handled
    (without a mask, occlusion is not checked). When part of the drone is behind the camera
    plane the box comes from the surface points in front of it (approximate).

    Args:
        prey: the prey, or ``None`` for no prey.
        pose: the camera.
        intrinsics: the camera.
        shape: the drone (default :class:`DroneShape`).
        prey_mask: the rendered ``(H, W)`` bool prey mask, or ``None``.

    Returns:
        ``(center, box, visible, distance_m)``: ``center`` float64 ``(2,)`` px ``(x, y)``,
        ``box`` float64 ``(4,)`` ``(x, y, w, h)`` px (top-left corner); both NaN when not
        visible; ``visible`` bool; ``distance_m`` the camera–body-centre distance in m (NaN
        without prey).
    """
    shape = DroneShape() if shape is None else shape
    nan2 = np.full(2, np.nan)
    nan4 = np.full(4, np.nan)
    if prey is None or not prey.visible_in_world:
        return nan2, nan4, False, float("nan")
    distance = float(np.linalg.norm(prey.position - pose.position))
    bounds = prey_image_bounds(prey, shape, pose, intrinsics)
    if bounds is None:
        pts = prey_points(prey, shape, 900)
        uv, z = _project_front(pts, pose, intrinsics)
        if uv.shape[0] == 0:
            return nan2, nan4, False, distance
        bounds = (uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max())
    x0, x1, y0, y1 = bounds
    w, h = intrinsics.width, intrinsics.height
    x0, x1 = max(x0, -0.5), min(x1, w - 0.5)
    y0, y1 = max(y0, -0.5), min(y1, h - 0.5)
    if x1 <= x0 or y1 <= y0:
        return nan2, nan4, False, distance
    if prey_mask is not None and not np.any(prey_mask):
        return nan2, nan4, False, distance
    c_cam = pose.world_to_camera(prey.position)[0]
    if c_cam[2] > 0:
        center = np.array([intrinsics.fx * c_cam[0] / c_cam[2] + intrinsics.cx,
                           intrinsics.fy * c_cam[1] / c_cam[2] + intrinsics.cy])
    else:
        center = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    return center, np.array([x0, y0, x1 - x0, y1 - y0]), True, distance


def _project_front(pts, pose, intrinsics):
    pc = pose.world_to_camera(pts)
    keep = pc[:, 2] > 1e-3
    pc = pc[keep]
    uv = np.stack([intrinsics.fx * pc[:, 0] / pc[:, 2] + intrinsics.cx,
                   intrinsics.fy * pc[:, 1] / pc[:, 2] + intrinsics.cy], 1)
    return uv, pc[:, 2]
