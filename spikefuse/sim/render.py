"""A fast numba ray caster for the synthetic worlds: intensity, RGB, z-depth and prey mask.

One render is three numba passes over buffers preallocated by the :class:`Renderer` (nothing
large is allocated per render; reuse a :class:`RenderBuffers`). Visibility and shading work
row by row, so the image is cut into bands of :data:`BAND_ROWS` rows shared out, interleaved,
between ``num_threads`` threads (the kernels release the GIL; each thread shades the bands it
did the visibility of, so the passes need no barrier between them); every pixel goes through
the same operations whatever the number of threads, so the images are the same bit for bit:

1. **culling** — a bounding-sphere test against the view frustum, then the exact screen
   rectangle of each remaining object's bounding box (clipped at :data:`Z_NEAR`), and a
   near-to-far sort.
2. **visibility** — every (sub)pixel's nearest hit: the background (ground plane or room) for
   all pixels, then each object, near to far, along the per-row spans of its projected bounding
   box (:func:`_spans`; small objects just use their rectangle); a pixel whose current hit is
   nearer than the object's nearest possible depth skips it, and whole 16-sample row segments
   already nearer (their lazily refreshed maximum depth) are trimmed off the span ends; then
   the prey along the spans of its oriented box. Intersections are exact (quadrics, slabs) and
   rays are scaled so the ray parameter *is* the z-depth.
3. **shading** (deferred, per row) — each sample becomes ``I = A·texture + B`` where the
   texture lookup is mip-mapped (level from the pixel footprint ``distance/f/cos(incidence)``,
   so distant textured surfaces do not alias and shimmer in the DVS) with "brilinear"
   filtering (trilinear in the middle half between two levels, one bilinear lookup near a
   level: continuous in the level, about half the lookups), and ``A``, ``B`` fold the albedo,
   Lambertian sun + ambient shading, haze and the global light gain. The per-row passes are
   written to be branch-free where they can (the samples whose two mip levels are blended are
   listed and blended in a second pass). Cheap smooth stand-ins replace slow maths: a
   polynomial ``atan2`` (< 2e-5 rad), a bit-trick ``log2`` (< 0.01 level) and
   ``1/(1 + x + x²/2 + x³/6 + x⁴/24)`` for the haze's ``exp(−x)``.

Outputs (:class:`RenderBuffers`):

- ``intensity`` float32 ``(H, W)``: linear luminance (BT.601 luma of the linear RGB radiance),
  clipped to ``[min_intensity, 1]`` so ``log`` is finite; the DVS input;
- ``rgb`` uint8 ``(H, W, 3)``: the same radiance per channel, gamma-encoded with ``1/rgb_gamma``
  (default 2.2, like a camera's sRGB-ish output; ``rgb_gamma=1`` stores linear values);
- ``depth`` float32 ``(H, W)``: z-depth in m along the optical axis (what depth cameras
  report), ``inf`` for the sky; with supersampling, the nearest of the pixel's samples;
- ``prey_mask`` bool ``(H, W)``: the pixel's centre ray (any sample, when supersampling) hits
  the prey.

The intensity does not depend on which other outputs are asked for (``need_rgb`` etc.).
Supersampling (``supersample = s``) casts ``s × s`` rays per pixel on a regular grid and box
filters them: edges then move smoothly at sub-pixel steps (what a DVS emulator wants) at about
``s²`` times the cost; an ``s``-supersampled image equals the ``s × s`` box average of an
``s``-times larger image.
"""

from __future__ import annotations

import concurrent.futures
import math
import os
from dataclasses import dataclass

import numba
import numpy as np

from spikefuse.events.recording import CameraIntrinsics
from spikefuse.sim.drone import (
    PRIM_BOX,
    PRIM_CYLINDER,
    PRIM_ELLIPSOID,
    DroneShape,
    PreyState,
    ground_truth_box,
    prey_primitives,
)
from spikefuse.sim.geometry import Pose
from spikefuse.sim.world import BG_ROOM, World

__all__ = ["RenderBuffers", "Renderer", "default_render_threads", "ground_truth_box"]

ID_SKY = -1
ID_BG0 = -2  # background surface k has id ID_BG0 - k (k = 0 ground/floor … 5)
ID_PREY0 = -100  # prey primitive m has id ID_PREY0 - m

_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}  # fastmath without nnan/ninf (sky is inf)


@dataclass(eq=False)
class RenderBuffers:
    """Preallocated outputs of :meth:`Renderer.render` (reuse them across renders).

    Attributes:
        intensity: float32 ``(H, W)`` linear luminance in ``[min_intensity, 1]``.
        rgb: uint8 ``(H, W, 3)`` gamma-encoded colour.
        depth: float32 ``(H, W)`` z-depth in m (``inf`` = sky).
        prey_mask: bool ``(H, W)``.
        has_rgb, has_depth, has_mask: whether the last render filled that buffer (a buffer not
            asked for keeps its previous content).
        t_s: time of the last render, s.
    """

    intensity: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    prey_mask: np.ndarray
    has_rgb: bool = False
    has_depth: bool = False
    has_mask: bool = False
    t_s: float = float("nan")

    @classmethod
    def allocate(cls, width: int, height: int) -> RenderBuffers:
        """Zeroed buffers for a ``width × height`` image."""
        return cls(
            np.zeros((height, width), np.float32),
            np.zeros((height, width, 3), np.uint8),
            np.zeros((height, width), np.float32),
            np.zeros((height, width), bool),
        )

    def copy(self) -> RenderBuffers:
        """A deep copy (e.g. to keep a frame while the buffers are reused)."""
        return RenderBuffers(self.intensity.copy(), self.rgb.copy(), self.depth.copy(),
                             self.prey_mask.copy(), self.has_rgb, self.has_depth,
                             self.has_mask, self.t_s)


# ============================================================================================
# numba kernels
# ============================================================================================


@numba.njit(cache=True, error_model="numpy", inline="always", fastmath=_FM)
def _fast_atan2(y, x):
    """atan2 with |error| < 2e-5 rad (octant reduction + odd polynomial)."""
    ax = abs(x)
    ay = abs(y)
    mx = max(ax, ay)
    if mx == 0.0:
        return 0.0
    a = min(ax, ay) / mx
    s = a * a
    r = ((-0.0464964749 * s + 0.15931422) * s - 0.327622764) * s * a + a
    if ay > ax:
        r = 1.5707963267948966 - r
    if x < 0.0:
        r = 3.141592653589793 - r
    if y < 0.0:
        r = -r
    return r


@numba.njit(cache=True, error_model="numpy", inline="always", fastmath=_FM)
def _hit_vcyl(ox, oy, oz, dx, dy, dz, c, r2, z0, z1):
    """First hit ``t > 0`` of a vertical cylinder (side, top and bottom caps); ``inf`` if none.

    ``o`` is relative to the axis; ``c = ox² + oy² − r²`` (constant per object)."""
    if c > 0.0:
        a = dx * dx + dy * dy
        if a < 1e-18:
            return np.inf
        b = ox * dx + oy * dy
        if b >= 0.0:  # moving away from the axis
            return np.inf
        disc = b * b - a * c
        if disc < 0.0:
            return np.inf
        t = (-b - math.sqrt(disc)) / a
        z = oz + t * dz
        if z0 <= z <= z1:
            return t
        if z > z1:
            if dz >= 0.0:
                return np.inf
            tc = (z1 - oz) / dz
        else:
            if dz <= 0.0:
                return np.inf
            tc = (z0 - oz) / dz
        x = ox + tc * dx
        y = oy + tc * dy
        if x * x + y * y <= r2:
            return tc
        return np.inf
    # camera inside the infinite cylinder: only a cap can be hit (or we are inside: no hit)
    if oz > z1 and dz < 0.0:
        tc = (z1 - oz) / dz
    elif oz < z0 and dz > 0.0:
        tc = (z0 - oz) / dz
    else:
        return np.inf
    x = ox + tc * dx
    y = oy + tc * dy
    if x * x + y * y <= r2:
        return tc
    return np.inf


@numba.njit(cache=True, error_model="numpy", inline="always", fastmath=_FM)
def _hit_spheroid(ox, oy, ozk, dx, dy, dzk, c):
    """First hit of a vertical spheroid, z pre-scaled by ``r/rz``; ``c = |o|² − r²``."""
    b = ox * dx + oy * dy + ozk * dzk
    if c > 0.0 and b >= 0.0:
        return np.inf
    a = dx * dx + dy * dy + dzk * dzk
    disc = b * b - a * c
    if disc < 0.0:
        return np.inf
    sq = math.sqrt(disc)
    if c > 0.0:
        return (-b - sq) / a
    t = (-b + sq) / a  # inside the canopy: its far side
    if t > 0.0:
        return t
    return np.inf


@numba.njit(cache=True, error_model="numpy", inline="always", fastmath=_FM)
def _hit_cone(ox, oy, oz, dx, dy, dz, k2, zb, za, rb2):
    """First hit of a vertical cone (apex ``za``, base ``zb``, base radius² ``rb2``, slope²
    ``k2 = (r_base/(za − zb))²``), its base disc included. ``o`` is relative to the axis."""
    w = oz - za
    a = dx * dx + dy * dy - k2 * dz * dz
    b = ox * dx + oy * dy - k2 * w * dz
    c = ox * ox + oy * oy - k2 * w * w
    best = np.inf
    if abs(a) > 1e-14:
        disc = b * b - a * c
        if disc >= 0.0:
            sq = math.sqrt(disc)
            t1 = (-b - sq) / a
            t2 = (-b + sq) / a
            if t1 > t2:
                t1, t2 = t2, t1
            z = oz + t1 * dz
            if t1 > 0.0 and zb <= z <= za:
                best = t1
            else:
                z = oz + t2 * dz
                if t2 > 0.0 and zb <= z <= za:
                    best = t2
    elif abs(b) > 1e-14:
        t = -c / (2.0 * b)
        z = oz + t * dz
        if t > 0.0 and zb <= z <= za:
            best = t
    if dz != 0.0:
        tc = (zb - oz) / dz
        if 0.0 < tc < best:
            x = ox + tc * dx
            y = oy + tc * dy
            if x * x + y * y <= rb2:
                best = tc
    return best


@numba.njit(cache=True, error_model="numpy", inline="always", fastmath=_FM)
def _hit_box(ox, oy, oz, dx, dy, dz, lx, ly, lz, hx, hy, hz):
    """First hit of an axis-aligned box ``[l, h]`` (slabs); the exit when inside."""
    tmin = -np.inf
    tmax = np.inf
    if dx != 0.0:
        inv = 1.0 / dx
        t0 = (lx - ox) * inv
        t1 = (hx - ox) * inv
        if t0 > t1:
            t0, t1 = t1, t0
        tmin = max(tmin, t0)
        tmax = min(tmax, t1)
    elif ox < lx or ox > hx:
        return np.inf
    if dy != 0.0:
        inv = 1.0 / dy
        t0 = (ly - oy) * inv
        t1 = (hy - oy) * inv
        if t0 > t1:
            t0, t1 = t1, t0
        tmin = max(tmin, t0)
        tmax = min(tmax, t1)
    elif oy < ly or oy > hy:
        return np.inf
    if dz != 0.0:
        inv = 1.0 / dz
        t0 = (lz - oz) * inv
        t1 = (hz - oz) * inv
        if t0 > t1:
            t0, t1 = t1, t0
        tmin = max(tmin, t0)
        tmax = min(tmax, t1)
    elif oz < lz or oz > hz:
        return np.inf
    if tmax < tmin or tmax <= 0.0:
        return np.inf
    if tmin > 0.0:
        return tmin
    return tmax


MAX_DEPTH = 1e6
"""Ground hits farther than this (m), at the horizon, are drawn as sky."""

RECT_EPS = 1e-3
"""Slack (in samples) of the screen bounds of an object's projected bounding box."""

Z_NEAR = 0.05
"""Near clipping depth of the object culling (m): parts of an object nearer than this to the
camera plane may be clipped (the camera is then inside or touching it)."""


@numba.njit(cache=True, error_model="numpy", fastmath=_FM)
def _screen_rect(bmin, bmax, rot, cam, fx, fy, cx, cy, wss, hss, ss, rect, scratch):
    """Sub-pixel index rectangle holding the projection of an AABB clipped at :data:`Z_NEAR`.

    Returns:
        The box's nearest z-depth (≥ 0), or ``-1`` when it is outside the view (``rect`` then
        undefined). ``rect`` = ``(x0, x1, y0, y1)`` inclusive sub-pixel indices.
    """
    zmin = np.inf
    umin = np.inf
    umax = -np.inf
    vmin = np.inf
    vmax = -np.inf
    zmax = -np.inf
    xs = scratch[0]
    ys = scratch[1]
    zs = scratch[2]
    for k in range(8):
        px = (bmax[0] if k & 1 else bmin[0]) - cam[0]
        py = (bmax[1] if k & 2 else bmin[1]) - cam[1]
        pz = (bmax[2] if k & 4 else bmin[2]) - cam[2]
        xc = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
        yc = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
        zc = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz
        xs[k] = xc
        ys[k] = yc
        zs[k] = zc
        zmin = min(zmin, zc)
        zmax = max(zmax, zc)
        if zc >= Z_NEAR:
            u = fx * xc / zc + cx
            v = fy * yc / zc + cy
            umin = min(umin, u)
            umax = max(umax, u)
            vmin = min(vmin, v)
            vmax = max(vmax, v)
    if zmax < Z_NEAR:
        return -1.0
    if zmin < Z_NEAR:  # clip the edges crossing the near plane
        for k in range(8):
            for bit in (1, 2, 4):
                if k & bit:
                    continue
                k2 = k | bit
                za = zs[k]
                zb = zs[k2]
                if (za < Z_NEAR) == (zb < Z_NEAR):
                    continue
                f = (Z_NEAR - za) / (zb - za)
                xc = xs[k] + f * (xs[k2] - xs[k])
                yc = ys[k] + f * (ys[k2] - ys[k])
                u = fx * xc / Z_NEAR + cx
                v = fy * yc / Z_NEAR + cy
                umin = min(umin, u)
                umax = max(umax, u)
                vmin = min(vmin, v)
                vmax = max(vmax, v)
    # the samples whose centres lie in [umin, umax] × [vmin, vmax] (plus float slack)
    x0 = math.ceil((umin + 0.5) * ss - 0.5 - RECT_EPS)
    x1 = math.floor((umax + 0.5) * ss - 0.5 + RECT_EPS)
    y0 = math.ceil((vmin + 0.5) * ss - 0.5 - RECT_EPS)
    y1 = math.floor((vmax + 0.5) * ss - 0.5 + RECT_EPS)
    if x1 < 0 or y1 < 0 or x0 > wss - 1 or y0 > hss - 1 or x1 < x0 or y1 < y0:
        return -1.0
    rect[0] = int(max(x0, 0))
    rect[1] = int(min(x1, wss - 1))
    rect[2] = int(max(y0, 0))
    rect[3] = int(min(y1, hss - 1))
    return max(zmin, 0.0)


@numba.njit(cache=True, error_model="numpy", fastmath=_FM)
def _cull(bmin, bmax, rot, cam, fx, fy, cx, cy, wss, hss, ss, rects, nears, order, scratch,
          centres, radii, planes):
    """Frustum culling and near-to-far order of the objects; returns how many are visible
    (their indices in ``order[:count]``, nearest possible z-depths in ``nears[:count]``).

    A bounding-sphere test against the four side planes and the near plane rejects most
    off-screen objects before the exact test on the projected bounding box."""
    n = bmin.shape[0]
    count = 0
    # side planes through the camera centre, inward normals in the world (rows of planes)
    xl = (-0.5 - cx) / fx
    xr = (wss / ss - 0.5 - cx) / fx
    yt = (-0.5 - cy) / fy
    yb = (hss / ss - 0.5 - cy) / fy
    for k in range(4):
        if k == 0:
            a, b, c = 1.0, 0.0, -xl
        elif k == 1:
            a, b, c = -1.0, 0.0, xr
        elif k == 2:
            a, b, c = 0.0, 1.0, -yt
        else:
            a, b, c = 0.0, -1.0, yb
        nrm = math.sqrt(a * a + b * b + c * c)
        for j in range(3):
            planes[k, j] = (rot[j, 0] * a + rot[j, 1] * b + rot[j, 2] * c) / nrm
    for j in range(3):
        planes[4, j] = rot[j, 2]
    for i in range(n):
        px = centres[i, 0] - cam[0]
        py = centres[i, 1] - cam[1]
        pz = centres[i, 2] - cam[2]
        r = radii[i]
        out = False
        for k in range(5):
            lim = -r if k < 4 else Z_NEAR - r
            if planes[k, 0] * px + planes[k, 1] * py + planes[k, 2] * pz < lim:
                out = True
                break
        if out:
            continue
        z = _screen_rect(bmin[i], bmax[i], rot, cam, fx, fy, cx, cy, wss, hss, ss, rects[i],
                         scratch)
        if z >= 0.0:
            nears[count] = z
            order[count] = i
            count += 1
    if count > 1:
        idx = np.argsort(nears[:count])
        tmp_o = order[:count].copy()
        tmp_n = nears[:count].copy()
        for j in range(count):
            order[j] = tmp_o[idx[j]]
            nears[j] = tmp_n[idx[j]]
    return count


@numba.njit(cache=True, error_model="numpy", fastmath=_FM)
def _spans(corners, rot, cam, fx, fy, cx, cy, ss, wss, hss, sx0, sx1, yr, us, vs):
    """Per-row sub-pixel spans covering the projection of a box given by its 8 world corners
    (bit k of the corner index selects the far end along axis k).

    The projection of the box is the convex hull of the projected corners, whose boundary is
    made of projected box edges: each row's span is the min/max over the 12 edges crossing it.
    Writes ``sx0[r] … sx1[r]`` for rows ``yr[0] … yr[1]`` (an empty row has ``sx0 > sx1``).

    Returns:
        False when the box is entirely behind the camera or off-screen.
    """
    behind = 0
    for k in range(8):
        px = corners[k, 0] - cam[0]
        py = corners[k, 1] - cam[1]
        pz = corners[k, 2] - cam[2]
        xc = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
        yc = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
        zc = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz
        if zc < Z_NEAR:
            behind += 1
            continue
        us[k] = (fx * xc / zc + cx + 0.5) * ss - 0.5
        vs[k] = (fy * yc / zc + cy + 0.5) * ss - 0.5
    if behind == 8:
        return False
    if behind > 0:  # crosses the near plane: no spans, the caller scans its rectangle
        yr[0] = -1
        return True
    vmin = np.inf
    vmax = -np.inf
    for k in range(8):
        vmin = min(vmin, vs[k])
        vmax = max(vmax, vs[k])
    ya = max(int(math.ceil(vmin - RECT_EPS)), 0)
    yb = min(int(math.floor(vmax + RECT_EPS)), hss - 1)
    if ya > yb:
        return False
    for r in range(ya, yb + 1):
        sx0[r] = 1 << 30
        sx1[r] = -(1 << 30)
    for k in range(8):
        for bit in (1, 2, 4):
            if k & bit:
                continue
            k2 = k | bit
            va = vs[k]
            vb = vs[k2]
            ua = us[k]
            ub = us[k2]
            if va > vb:
                va, vb = vb, va
                ua, ub = ub, ua
            r0 = max(int(math.ceil(va - RECT_EPS)), ya)
            r1 = min(int(math.floor(vb + RECT_EPS)), yb)
            if r1 < r0:
                continue
            dv = vb - va
            slope = (ub - ua) / dv if dv > 1e-12 else 0.0
            for r in range(r0, r1 + 1):
                if dv > 1e-12:
                    uu = ua + (min(max(r - va, 0.0), dv)) * slope
                    lo = uu
                    hi = uu
                else:
                    lo = min(ua, ub)
                    hi = max(ua, ub)
                xl = int(math.ceil(lo - RECT_EPS))
                xh = int(math.floor(hi + RECT_EPS))
                if xl < sx0[r]:
                    sx0[r] = xl
                if xh > sx1[r]:
                    sx1[r] = xh
    any_row = False
    for r in range(ya, yb + 1):
        if sx0[r] < 0:
            sx0[r] = 0
        if sx1[r] > wss - 1:
            sx1[r] = wss - 1
        if sx0[r] <= sx1[r]:
            any_row = True
    yr[0] = ya
    yr[1] = yb
    return any_row


SEG_SHIFT = 4
"""Occlusion segments are ``2**SEG_SHIFT`` sub-pixels of a row."""


@numba.njit(cache=True, error_model="numpy", inline="always", fastmath=_FM)
def _refresh_segment(zbuf, segmax, segdirty, yy, sg):
    x0 = sg << SEG_SHIFT
    x1 = min(x0 + (1 << SEG_SHIFT), zbuf.shape[1])
    m = zbuf[yy, x0]
    for x in range(x0 + 1, x1):
        m = max(m, zbuf[yy, x])
    segmax[yy, sg] = m
    segdirty[yy, sg] = False


BAND_ROWS = 8
"""Image rows per band: a render is split into bands of this many rows (``BAND_ROWS ×
supersample`` sub-pixel rows), thread ``p`` of ``n`` taking bands ``p, p + n, …`` (interleaved,
so the sky-heavy top and the object-heavy bottom are shared out evenly)."""


@numba.njit(cache=True, error_model="numpy", fastmath=_FM)
def _object_rows(objs, bmin, bmax, rects, order, count, rot, cam, intr, ss, wss, hss,
                 span_min_area, sx0, sx1, yr, us, vs, corners, rows, offs, pool0, pool1):
    """Serial pre-pass of :func:`_visibility`: each visible object's rows and per-row spans.

    Objects whose screen rectangle has at least ``span_min_area`` sub-pixels get the per-row
    spans of their projected bounding box (:func:`_spans`) clipped to the rectangle, the
    others (and those crossing the near plane) their rectangle. Object ``j`` (``order[j]``)
    covers rows ``rows[j, 0] … rows[j, 1]`` (empty when ``rows[j, 0] > rows[j, 1]``); row
    ``yy`` spans sub-pixels ``pool0[k] … pool1[k]``, ``k = offs[j] + yy − rows[j, 0]`` (empty
    when ``pool0[k] > pool1[k]``). ``pool0``/``pool1`` hold at least the sum of the visible
    rectangles' heights."""
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    o = 0
    for j in range(count):
        i = order[j]
        rxa = rects[i, 0]
        rxb = rects[i, 1]
        ya = rects[i, 2]
        yb = rects[i, 3]
        use_spans = (rxb - rxa + 1) * (yb - ya + 1) >= span_min_area
        if use_spans:
            for k in range(8):
                corners[k, 0] = bmax[i, 0] if k & 1 else bmin[i, 0]
                corners[k, 1] = bmax[i, 1] if k & 2 else bmin[i, 1]
                corners[k, 2] = bmax[i, 2] if k & 4 else bmin[i, 2]
            if not _spans(corners, rot, cam, fx, fy, cx, cy, ss, wss, hss, sx0, sx1, yr, us,
                          vs):
                rows[j, 0] = 1
                rows[j, 1] = 0
                offs[j] = o
                continue
            if yr[0] < 0:
                use_spans = False
            else:
                ya = max(ya, yr[0])
                yb = min(yb, yr[1])
        rows[j, 0] = ya
        rows[j, 1] = yb
        offs[j] = o
        for yy in range(ya, yb + 1):
            xa = rxa
            xb = rxb
            if use_spans:
                xa = max(xa, sx0[yy])
                xb = min(xb, sx1[yy])
            pool0[o] = xa
            pool1[o] = xb
            o += 1


@numba.njit(cache=True, error_model="numpy", fastmath=_FM, nogil=True)
def _visibility(zbuf, idbuf, xn, yn, rot, cam, bg_kind, room, objs, rows, offs, pool0, pool1,
                nears, order, count, prey_on, prey_ok, prey_near, prey_rot, prey_pos, prims,
                psx0, psx1, pyr, segmax, segdirty, ss, part, n_parts):
    """Pass 1: nearest hit (z-depth, id) of every sub-pixel ray.

    Rows are independent: the image is cut into bands of :data:`BAND_ROWS` image rows
    (``BAND_ROWS·ss`` sub-pixel rows) and part ``part`` of ``n_parts`` (one per thread) does
    bands ``part, part + n_parts, …``; in each band
    the background is hit for every sample, then the objects near to far along their rows'
    spans (:func:`_object_rows`), then the prey along its oriented box's spans (``psx0``,
    ``psx1`` for rows ``pyr[0] … pyr[1]``, used when ``prey_ok``). Every sample sees the same
    sequence of tests whatever the number of parts, so the result does not depend on it."""
    hss, wss = zbuf.shape
    ox = cam[0]
    oy = cam[1]
    oz = cam[2]
    r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
    r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
    r20, r21, r22 = rot[2, 0], rot[2, 1], rot[2, 2]
    x0, x1, y0, y1, z0, z1 = room[0], room[1], room[2], room[3], room[4], room[5]
    # the prey's ray frame: o_b = R_b^T (cam - pos); d_b = R_b^T d = (R_b^T R) d_cam
    px = ox - prey_pos[0]
    py = oy - prey_pos[1]
    pz = oz - prey_pos[2]
    obx = prey_rot[0, 0] * px + prey_rot[1, 0] * py + prey_rot[2, 0] * pz
    oby = prey_rot[0, 1] * px + prey_rot[1, 1] * py + prey_rot[2, 1] * pz
    obz = prey_rot[0, 2] * px + prey_rot[1, 2] * py + prey_rot[2, 2] * pz
    m00 = prey_rot[0, 0] * r00 + prey_rot[1, 0] * r10 + prey_rot[2, 0] * r20
    m01 = prey_rot[0, 0] * r01 + prey_rot[1, 0] * r11 + prey_rot[2, 0] * r21
    m02 = prey_rot[0, 0] * r02 + prey_rot[1, 0] * r12 + prey_rot[2, 0] * r22
    m10 = prey_rot[0, 1] * r00 + prey_rot[1, 1] * r10 + prey_rot[2, 1] * r20
    m11 = prey_rot[0, 1] * r01 + prey_rot[1, 1] * r11 + prey_rot[2, 1] * r21
    m12 = prey_rot[0, 1] * r02 + prey_rot[1, 1] * r12 + prey_rot[2, 1] * r22
    m20 = prey_rot[0, 2] * r00 + prey_rot[1, 2] * r10 + prey_rot[2, 2] * r20
    m21 = prey_rot[0, 2] * r01 + prey_rot[1, 2] * r11 + prey_rot[2, 2] * r21
    m22 = prey_rot[0, 2] * r02 + prey_rot[1, 2] * r12 + prey_rot[2, 2] * r22
    n_prim = prims.shape[0]
    band_h = BAND_ROWS * ss
    n_bands = (hss + band_h - 1) // band_h
    for band in range(part, n_bands, n_parts):
        ra = band * band_h
        rb_ = min(ra + band_h, hss)
        # ---- background
        for yy in range(ra, rb_):
            b = yn[yy]
            rx = r01 * b + r02
            ry = r11 * b + r12
            rz = r21 * b + r22
            for sg in range(segdirty.shape[1]):
                segdirty[yy, sg] = True
            if bg_kind == BG_ROOM:
                for xx in range(wss):
                    a = xn[xx]
                    dx = r00 * a + rx
                    dy = r10 * a + ry
                    dz = r20 * a + rz
                    best = np.inf
                    bid = ID_SKY
                    if dz < 0.0:
                        best = (z0 - oz) / dz
                        bid = ID_BG0
                    elif dz > 0.0:
                        best = (z1 - oz) / dz
                        bid = ID_BG0 - 1
                    if dx < 0.0:
                        t = (x0 - ox) / dx
                        if t < best:
                            best = t
                            bid = ID_BG0 - 2
                    elif dx > 0.0:
                        t = (x1 - ox) / dx
                        if t < best:
                            best = t
                            bid = ID_BG0 - 3
                    if dy < 0.0:
                        t = (y0 - oy) / dy
                        if t < best:
                            best = t
                            bid = ID_BG0 - 4
                    elif dy > 0.0:
                        t = (y1 - oy) / dy
                        if t < best:
                            best = t
                            bid = ID_BG0 - 5
                    if best <= 0.0:  # camera outside the room: treat as sky
                        best = np.inf
                        bid = ID_SKY
                    zbuf[yy, xx] = best
                    idbuf[yy, xx] = bid
            else:
                for xx in range(wss):
                    dz = r20 * xn[xx] + rz
                    t = -oz / dz if dz < 0.0 else np.inf
                    if oz > 0.0 and t < MAX_DEPTH:
                        zbuf[yy, xx] = t
                        idbuf[yy, xx] = ID_BG0
                    else:
                        zbuf[yy, xx] = np.inf
                        idbuf[yy, xx] = ID_SKY
        # ---- objects, near to far
        for j in range(count):
            ya = max(rows[j, 0], ra)
            yb = min(rows[j, 1], rb_ - 1)
            if ya > yb:
                continue
            i = order[j]
            near = nears[j]
            kind = int(objs[i, 0])
            qx = ox - objs[i, 8]
            qy = oy - objs[i, 9]
            base = offs[j] - rows[j, 0]
            # per-kind constants
            p10 = objs[i, 10]
            p11 = objs[i, 11]
            p12 = objs[i, 12]
            p13 = objs[i, 13]
            c = 0.0
            r2 = 0.0
            kk = 0.0
            qzk = 0.0
            k2 = 0.0
            if kind == 0:
                r2 = p12 * p12
                c = qx * qx + qy * qy - r2
            elif kind == 1:
                kk = p11 / p12
                qzk = (oz - p10) * kk
                c = qx * qx + qy * qy + qzk * qzk - p11 * p11
            elif kind == 2:
                k2 = (p12 / (p11 - p10)) ** 2
                r2 = p12 * p12
            for yy in range(ya, yb + 1):
                xa = pool0[base + yy]
                xb = pool1[base + yy]
                # occlusion: trim the ends of the span lying in segments already nearer
                # than the object (the segment maxima are upper bounds, refreshed lazily)
                while xa <= xb:
                    sg = xa >> SEG_SHIFT
                    if segdirty[yy, sg]:
                        _refresh_segment(zbuf, segmax, segdirty, yy, sg)
                    if segmax[yy, sg] <= near:
                        xa = (sg + 1) << SEG_SHIFT
                    else:
                        break
                while xb >= xa:
                    sg = xb >> SEG_SHIFT
                    if segdirty[yy, sg]:
                        _refresh_segment(zbuf, segmax, segdirty, yy, sg)
                    if segmax[yy, sg] <= near:
                        xb = (sg << SEG_SHIFT) - 1
                    else:
                        break
                if xa > xb:
                    continue
                for sg in range(xa >> SEG_SHIFT, (xb >> SEG_SHIFT) + 1):
                    segdirty[yy, sg] = True  # (conservatively: the loop below may write)
                b = yn[yy]
                rx = r01 * b + r02
                ry = r11 * b + r12
                rz = r21 * b + r22
                if kind == 0:  # vertical cylinder
                    for xx in range(xa, xb + 1):
                        zc = zbuf[yy, xx]
                        if zc <= near:
                            continue
                        a = xn[xx]
                        t = _hit_vcyl(qx, qy, oz, r00 * a + rx, r10 * a + ry, r20 * a + rz,
                                      c, r2, p10, p11)
                        if t < zc:
                            zbuf[yy, xx] = t
                            idbuf[yy, xx] = i
                elif kind == 1:  # spheroid
                    for xx in range(xa, xb + 1):
                        zc = zbuf[yy, xx]
                        if zc <= near:
                            continue
                        a = xn[xx]
                        t = _hit_spheroid(qx, qy, qzk, r00 * a + rx, r10 * a + ry,
                                          (r20 * a + rz) * kk, c)
                        if t < zc:
                            zbuf[yy, xx] = t
                            idbuf[yy, xx] = i
                elif kind == 2:  # cone
                    for xx in range(xa, xb + 1):
                        zc = zbuf[yy, xx]
                        if zc <= near:
                            continue
                        a = xn[xx]
                        t = _hit_cone(qx, qy, oz, r00 * a + rx, r10 * a + ry, r20 * a + rz,
                                      k2, p10, p11, r2)
                        if t < zc:
                            zbuf[yy, xx] = t
                            idbuf[yy, xx] = i
                else:  # box
                    for xx in range(xa, xb + 1):
                        zc = zbuf[yy, xx]
                        if zc <= near:
                            continue
                        a = xn[xx]
                        t = _hit_box(ox, oy, oz, r00 * a + rx, r10 * a + ry, r20 * a + rz,
                                     objs[i, 8], objs[i, 9], p10, p11, p12, p13)
                        if t < zc:
                            zbuf[yy, xx] = t
                            idbuf[yy, xx] = i
        # ---- prey (body frame)
        if not (prey_on and prey_ok):
            continue
        for yy in range(max(pyr[0], ra), min(pyr[1], rb_ - 1) + 1):
            xa = psx0[yy]
            xb = psx1[yy]
            if xa > xb:
                continue
            b = yn[yy]
            bx = m01 * b + m02
            by = m11 * b + m12
            bz = m21 * b + m22
            for xx in range(xa, xb + 1):
                zc = zbuf[yy, xx]
                if zc <= prey_near:
                    continue
                a = xn[xx]
                dx = m00 * a + bx
                dy = m10 * a + by
                dz = m20 * a + bz
                best = zc
                bid = -1
                for q in range(n_prim):
                    pk = int(prims[q, 0])
                    cxp = obx - prims[q, 1]
                    cyp = oby - prims[q, 2]
                    czp = obz - prims[q, 3]
                    ha = prims[q, 4]
                    hb = prims[q, 5]
                    hc = prims[q, 6]
                    if pk == PRIM_ELLIPSOID:
                        sx = cxp / ha
                        sy = cyp / hb
                        sz = czp / hc
                        ex = dx / ha
                        ey = dy / hb
                        ez = dz / hc
                        aa = ex * ex + ey * ey + ez * ez
                        bb = sx * ex + sy * ey + sz * ez
                        cc = sx * sx + sy * sy + sz * sz - 1.0
                        disc = bb * bb - aa * cc
                        if disc < 0.0:
                            continue
                        t = (-bb - math.sqrt(disc)) / aa
                        if t <= 0.0:
                            continue
                    elif pk == PRIM_BOX:
                        ca = prims[q, 11]
                        sa = prims[q, 12]
                        t = _hit_box(ca * cxp + sa * cyp, -sa * cxp + ca * cyp, czp,
                                     ca * dx + sa * dy, -sa * dx + ca * dy, dz,
                                     -ha, -hb, -hc, ha, hb, hc)
                    else:
                        t = _hit_vcyl(cxp, cyp, czp, dx, dy, dz,
                                      cxp * cxp + cyp * cyp - ha * ha, ha * ha, -hc, hc)
                    if t < best:
                        best = t
                        bid = q
                if bid >= 0:
                    zbuf[yy, xx] = best
                    idbuf[yy, xx] = ID_PREY0 - bid


@numba.njit(cache=True, error_model="numpy", fastmath=_FM)
def _prey_spans(prey_corners, rot, cam, intr, ss, wss, hss, sx0, sx1, yr, us, vs):
    """Per-row spans of the prey's oriented box (:func:`_spans`); the whole image when it
    crosses the near plane. Returns False when the prey is off-screen."""
    if not _spans(prey_corners, rot, cam, intr[0], intr[1], intr[2], intr[3], ss, wss, hss,
                  sx0, sx1, yr, us, vs):
        return False
    if yr[0] < 0:  # the prey crosses the near plane: scan the whole image
        yr[0] = 0
        yr[1] = hss - 1
        for r in range(hss):
            sx0[r] = 0
            sx1[r] = wss - 1
    return True


# row-buffer slots of the deferred shading (see _shade)
RB_U, RB_V, RB_L, RB_A, RB_B, RB_AR, RB_AG, RB_AB, RB_BR, RB_BG, RB_BB, RB_T = range(12)
RB_ROWS = 12


@numba.njit(cache=True, error_model="numpy", inline="always", fastmath=_FM, boundscheck=False)
def _bilinear(mips_flat, base, level, offs, usize0, u, v):
    """Bilinear lookup, wrapping (the textures tile), of mip ``level`` (uint64) of the texture
    starting at ``base`` in ``mips_flat``; ``u``, ``v`` in texture units (1 = one tile)."""
    one = np.uint64(1)
    sz = usize0 >> level
    m = sz - one
    off = base + np.uint64(offs[level])
    x = u * sz - 0.5
    y = v * sz - 0.5
    xf = math.floor(x)
    yf = math.floor(y)
    fx = x - xf
    fy = y - yf
    ix0 = np.uint64(np.int64(xf)) & m
    iy0 = np.uint64(np.int64(yf)) & m
    ix1 = (ix0 + one) & m
    r0 = off + iy0 * sz
    r1 = off + ((iy0 + one) & m) * sz
    a = mips_flat[r0 + ix0]
    b = mips_flat[r0 + ix1]
    c = mips_flat[r1 + ix0]
    d = mips_flat[r1 + ix1]
    top = a + fx * (b - a)
    return top + fy * ((c + fx * (d - c)) - top)


@numba.njit(cache=True, error_model="numpy", fastmath=_FM, boundscheck=False)
def _row_textures(rb, tx, lbits, tix, mips_flat, stride, offs, size0, n):
    """Mip level (log2 of the footprint, via the float's exponent bits and a quadratic in its
    mantissa: continuous and monotone) and filtered lookup of ``n`` samples; the texture values
    land in ``rb[RB_T]`` (``lbits`` and ``tix`` (2, ≥ n) are scratch).

    "Brilinear" filtering: within a quarter level of an integer level the bilinear lookup of
    that level, in between a blend of two levels whose weight ramps 0 → 1 over the middle
    half: continuous in the level like trilinear filtering, about half the lookups. Branch-free:
    one pass looks every sample up at its nearer level, the samples to blend are listed
    (compacted) on the way and a second pass blends the next level in for them only."""
    n_lev = offs.shape[0]
    lx = rb[RB_L]
    for i in range(n):
        lbits[i] = lx[i]
    bits = lbits.view(np.int64)
    for i in range(n):
        b = bits[i]
        e = ((b >> 52) & 0x7FF) - 1023
        z = (b & 0xFFFFFFFFFFFFF) * (1.0 / 4503599627370496.0)
        lg = e + z * (1.3466 - 0.3466 * z)
        lg = min(max(lg, 0.0), n_lev - 1.0)
        lx[i] = lg
    u_row = rb[RB_U]
    v_row = rb[RB_V]
    t_row = rb[RB_T]
    one = np.uint64(1)
    top_level = np.uint64(n_lev - 2)
    ustride = np.uint64(stride)
    usize0 = np.uint64(size0)
    lev = tix[0]
    blend = tix[1]
    wbs = lbits  # (the bits are consumed)
    # unsigned indices: no negative-index wraparound branches in the loads
    nb = 0
    for i in range(n):
        lg = lx[i]
        l0 = min(np.uint64(lg), top_level)
        wb = min(max((lg - l0 - 0.25) * 2.0, 0.0), 1.0)
        lev[i] = np.int64(l0 + one) if wb >= 1.0 else np.int64(l0)
        wbs[i] = wb
        blend[nb] = i
        nb += np.int64((wb > 0.0) & (wb < 1.0))
    for i in range(n):
        u = min(max(u_row[i], -1e9), 1e9)  # keeps the integer conversions defined
        v = min(max(v_row[i], -1e9), 1e9)
        t_row[i] = _bilinear(mips_flat, np.uint64(tx[i]) * ustride, np.uint64(lev[i]), offs,
                             usize0, u, v)
    for k in range(nb):
        i = blend[k]
        u = min(max(u_row[i], -1e9), 1e9)
        v = min(max(v_row[i], -1e9), 1e9)
        q = _bilinear(mips_flat, np.uint64(tx[i]) * ustride, np.uint64(lev[i]) + one, offs,
                      usize0, u, v)
        p = t_row[i]
        t_row[i] = p + wbs[i] * (q - p)


@numba.njit(cache=True, error_model="numpy", fastmath=_FM, nogil=True)
def _shade(zbuf, idbuf, xn, yn, ss, rot, cam, objs, oaux, bg, sky, mips_flat, stride, offs,
           size0, inv_f, light, haze_inv, prims, prey_rot, prey_pos, prey_l, out_i, out_rgb, out_d,
           out_m, need_rgb, need_depth, need_mask, i_min, lut, rbs, txs, lbitss, tixs, accs,
           part, n_parts):
    """Pass 2: deferred shading, one sub-pixel row at a time.

    Each sample becomes ``I = A·texture(tex, u, v, footprint) + B`` with the haze, the light
    gain and the Lambert shading folded into ``A`` and ``B`` (luma, and per RGB channel when
    asked). A vectorizable loop fills the row as if every sample were ground; one loop per
    other kind of surface (sky, objects, room walls, prey) redoes its samples; one vectorizable
    loop does every texture lookup (:func:`_row_textures`); the affine maps, clipping and
    supersample averaging follow. (The loops are written out by hand: numba's inlining of one
    big per-sample function made this pass several times slower.)

    Output rows are independent: part ``part`` of ``n_parts`` (one per thread, with its own
    scratch ``rbs[part]``, ``txs[part]``, ``lbitss[part]``, ``tixs[part]``, ``accs[part]``)
    shades the bands of :data:`BAND_ROWS` rows ``part, part + n_parts, …`` — the bands whose
    visibility the same part computed (:func:`_visibility`), so a thread needs no other
    thread's rows. The result does not depend on the number of parts."""
    h, w = out_i.shape
    wss = zbuf.shape[1]
    ox, oy, oz = cam[0], cam[1], cam[2]
    r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
    r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
    r20, r21, r22 = rot[2, 0], rot[2, 1], rot[2, 2]
    gain = light[0]
    lx, ly, lz = light[1], light[2], light[3]
    amb = light[4]
    hz_r = sky[0] * gain
    hz_g = sky[1] * gain
    hz_b = sky[2] * gain
    hz_l = 0.299 * hz_r + 0.587 * hz_g + 0.114 * hz_b
    g_tex = int(bg[0, 0])
    g_si = 1.0 / bg[0, 5]
    g_tpm_f = size0 * g_si * inv_f
    g_lam = (amb + (1.0 - amb) * max(lz, 0.0)) * gain
    g_l = bg[0, 4] * g_lam
    g_r = bg[0, 1] * g_lam
    g_g = bg[0, 2] * g_lam
    g_b = bg[0, 3] * g_lam
    s_hr, s_hg, s_hb = sky[0] * gain, sky[1] * gain, sky[2] * gain
    s_dr, s_dg, s_db = sky[3] * gain - s_hr, sky[4] * gain - s_hg, sky[5] * gain - s_hb
    s_contrast = sky[6]
    s_height = sky[7]
    s_si = 1.0 / sky[8]
    s_tpm_f = size0 * s_si * inv_f
    s_tex = int(sky[9])
    inv_n = 1.0 / (ss * ss)
    n_lut = lut.shape[0] - 1
    rb = rbs[part]
    tx = txs[part]
    lbits = lbitss[part]
    tix = tixs[part]
    acc = accs[part]
    u_row = rb[RB_U]
    v_row = rb[RB_V]
    l_row = rb[RB_L]
    a_row = rb[RB_A]
    b_row = rb[RB_B]
    t_row = rb[RB_T]
    ar_row = rb[RB_AR]
    ag_row = rb[RB_AG]
    ab_row = rb[RB_AB]
    br_row = rb[RB_BR]
    bg_row = rb[RB_BG]
    bb_row = rb[RB_BB]
    n_bands = (h + BAND_ROWS - 1) // BAND_ROWS
    for band in range(part, n_bands, n_parts):
        for y in range(band * BAND_ROWS, min(band * BAND_ROWS + BAND_ROWS, h)):
            for k in range(acc.shape[1]):
                acc[0, k] = 0.0
                acc[1, k] = 0.0
                acc[2, k] = 0.0
                acc[3, k] = 0.0
            for sy in range(ss):
                yy = y * ss + sy
                bq = yn[yy]
                rx = r01 * bq + r02
                ry = r11 * bq + r12
                rz = r21 * bq + r22
                zrow = zbuf[yy]
                irow = idbuf[yy]
                n_other = 0
                for xx in range(wss):
                    if irow[xx] != ID_BG0:
                        n_other += 1
                # 1) every sample as ground (vectorizable; the others are redone below)
                for xx in range(wss if n_other < wss else 0):
                    a = xn[xx]
                    dx = r00 * a + rx
                    dy = r10 * a + ry
                    dz = r20 * a + rz
                    dlen = math.sqrt(dx * dx + dy * dy + dz * dz)
                    t = min(zrow[xx], 1e30)
                    dist = t * dlen
                    u_row[xx] = (ox + t * dx) * g_si
                    v_row[xx] = (oy + t * dy) * g_si
                    l_row[xx] = max(dist * g_tpm_f * dlen / max(abs(dz), 0.02 * dlen), 1.0)
                    hq = dist * haze_inv
                    hf = 1.0 / (1.0 + hq * (1.0 + hq * (0.5 + hq * (0.16666667
                                                                 + hq * 0.041666667))))
                    a_row[xx] = g_l * hf
                    b_row[xx] = hz_l * (1.0 - hf)
                    tx[xx] = g_tex
                if need_rgb and n_other < wss:
                    for xx in range(wss):
                        hf = a_row[xx] / g_l if g_l > 0.0 else 1.0
                        ar_row[xx] = g_r * hf
                        ag_row[xx] = g_g * hf
                        ab_row[xx] = g_b * hf
                        br_row[xx] = hz_r * (1.0 - hf)
                        bg_row[xx] = hz_g * (1.0 - hf)
                        bb_row[xx] = hz_b * (1.0 - hf)
                if n_other:
                    # 2) sky: I = base·(1 − cw) + base·cw·clouds
                    for xx in range(wss):
                        if irow[xx] != ID_SKY:
                            continue
                        a = xn[xx]
                        dx = r00 * a + rx
                        dy = r10 * a + ry
                        dz = r20 * a + rz
                        dlen = math.sqrt(dx * dx + dy * dy + dz * dz)
                        e = dz / dlen
                        wz = math.sqrt(max(e, 0.0))
                        cr = s_hr + wz * s_dr
                        cg = s_hg + wz * s_dg
                        cb = s_hb + wz * s_db
                        cw = 0.0
                        tx[xx] = 0
                        u_row[xx] = 0.0
                        v_row[xx] = 0.0
                        l_row[xx] = 1.0
                        if e > 0.0 and s_contrast > 0.0:
                            tp = min((s_height - oz) / dz, 1e7)
                            if tp > 0.0:
                                cw = s_contrast * min(e * 6.0, 1.0)
                                tx[xx] = s_tex
                                u_row[xx] = (ox + tp * dx) * s_si
                                v_row[xx] = (oy + tp * dy) * s_si
                                l_row[xx] = tp * dlen * s_tpm_f / max(e, 0.02)
                        li = 0.299 * cr + 0.587 * cg + 0.114 * cb
                        a_row[xx] = li * cw
                        b_row[xx] = li * (1.0 - cw)
                        if need_rgb:
                            ar_row[xx] = cr * cw
                            ag_row[xx] = cg * cw
                            ab_row[xx] = cb * cw
                            br_row[xx] = cr * (1.0 - cw)
                            bg_row[xx] = cg * (1.0 - cw)
                            bb_row[xx] = cb * (1.0 - cw)
                    # 3) objects (per-object constants precomputed in ``oaux``, see _object_aux)
                    for xx in range(wss):
                        sid = irow[xx]
                        if sid < 0:
                            continue
                        a = xn[xx]
                        dx = r00 * a + rx
                        dy = r10 * a + ry
                        dz = r20 * a + rz
                        d2 = dx * dx + dy * dy + dz * dz
                        dlen = math.sqrt(d2)
                        t = zrow[xx]
                        hz = oz + t * dz
                        qx = ox + t * dx - objs[sid, 8]
                        qy = oy + t * dy - objs[sid, 9]
                        kind = int(objs[sid, 0])
                        inv_su = oaux[sid, 0]
                        inv_sv = oaux[sid, 1]
                        if kind == 0:  # cylinder: side or cap
                            if qx * qx + qy * qy < oaux[sid, 6]:
                                nx = 0.0
                                ny = 0.0
                                nz = 1.0 if hz > oaux[sid, 7] else -1.0
                                u = qx * inv_su
                                v = qy * inv_sv
                            else:
                                nx = qx * oaux[sid, 3]
                                ny = qy * oaux[sid, 3]
                                nz = 0.0
                                u = _fast_atan2(qy, qx) * oaux[sid, 4]
                                v = hz * inv_sv
                        elif kind == 1:  # spheroid
                            nx = qx
                            ny = qy
                            nz = (hz - objs[sid, 10]) * oaux[sid, 6]  # (r/rz)²
                            inl = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
                            nx *= inl
                            ny *= inl
                            nz *= inl
                            u = _fast_atan2(qy, qx) * oaux[sid, 4]
                            v = hz * inv_sv
                        elif kind == 2:  # cone: side or base
                            rho = math.sqrt(qx * qx + qy * qy)
                            if hz - objs[sid, 10] < 1e-6 * (1.0 + t) and rho < oaux[sid, 7]:
                                nx = 0.0
                                ny = 0.0
                                nz = -1.0
                                u = qx * inv_su
                                v = qy * inv_sv
                            else:
                                inl = oaux[sid, 3] / (rho + 1e-12)  # 1/(ρ·√(1 + k²))
                                nx = qx * inl
                                ny = qy * inl
                                nz = oaux[sid, 6]  # k/√(1 + k²)
                                u = _fast_atan2(qy, qx) * oaux[sid, 4]
                                v = hz * inv_sv
                        else:  # box: the face nearest to the hit point
                            hx = qx + objs[sid, 8]
                            hy = qy + objs[sid, 9]
                            best = abs(hx - objs[sid, 8])
                            nx = -1.0
                            ny = 0.0
                            nz = 0.0
                            u = hy * inv_su
                            v = hz * inv_sv
                            dd = abs(hx - objs[sid, 11])
                            if dd < best:
                                best = dd
                                nx = 1.0
                            dd = abs(hy - objs[sid, 9])
                            if dd < best:
                                best = dd
                                nx = 0.0
                                ny = -1.0
                                u = hx * inv_su
                            dd = abs(hy - objs[sid, 12])
                            if dd < best:
                                best = dd
                                nx = 0.0
                                ny = 1.0
                                u = hx * inv_su
                            dd = abs(hz - objs[sid, 10])
                            if dd < best:
                                best = dd
                                nx = 0.0
                                ny = 0.0
                                nz = -1.0
                                u = hx * inv_su
                                v = hy * inv_sv
                            dd = abs(hz - objs[sid, 13])
                            if dd < best:
                                nx = 0.0
                                ny = 0.0
                                nz = 1.0
                                u = hx * inv_su
                                v = hy * inv_sv
                        tx[xx] = int(objs[sid, 1])
                        u_row[xx] = u
                        v_row[xx] = v
                        # footprint t·|d|/f / cos, cos = |n·d|/|d|
                        l_row[xx] = t * d2 * oaux[sid, 2] / max(abs(nx * dx + ny * dy + nz * dz),
                                                                0.02 * dlen)
                        f = (amb + (1.0 - amb) * max(nx * lx + ny * ly + nz * lz, 0.0)) * gain
                        hq = t * dlen * haze_inv
                        hf = 1.0 / (1.0 + hq * (1.0 + hq * (0.5 + hq * (0.16666667 + hq
                                                                         * 0.041666667))))
                        fh = f * hf
                        a_row[xx] = objs[sid, 5] * fh
                        b_row[xx] = hz_l * (1.0 - hf)
                        if need_rgb:
                            ar_row[xx] = objs[sid, 2] * fh
                            ag_row[xx] = objs[sid, 3] * fh
                            ab_row[xx] = objs[sid, 4] * fh
                            br_row[xx] = hz_r * (1.0 - hf)
                            bg_row[xx] = hz_g * (1.0 - hf)
                            bb_row[xx] = hz_b * (1.0 - hf)
                    # 4) room walls and ceiling
                    for xx in range(wss):
                        sid = irow[xx]
                        if sid >= 0 or sid == ID_BG0 or sid == ID_SKY or sid <= ID_PREY0:
                            continue
                        k = ID_BG0 - sid
                        a = xn[xx]
                        dx = r00 * a + rx
                        dy = r10 * a + ry
                        dz = r20 * a + rz
                        dlen = math.sqrt(dx * dx + dy * dy + dz * dz)
                        t = zrow[xx]
                        hx = ox + t * dx
                        hy = oy + t * dy
                        hz = oz + t * dz
                        if k == 1:
                            nx, ny, nz = 0.0, 0.0, -1.0
                            u = hx
                            v = hy
                        elif k == 2:
                            nx, ny, nz = 1.0, 0.0, 0.0
                            u = hy
                            v = hz
                        elif k == 3:
                            nx, ny, nz = -1.0, 0.0, 0.0
                            u = hy
                            v = hz
                        elif k == 4:
                            nx, ny, nz = 0.0, 1.0, 0.0
                            u = hx
                            v = hz
                        else:
                            nx, ny, nz = 0.0, -1.0, 0.0
                            u = hx
                            v = hz
                        scale = bg[k, 5]
                        cos_inc = abs(nx * dx + ny * dy + nz * dz) / dlen
                        tx[xx] = int(bg[k, 0])
                        u_row[xx] = u / scale
                        v_row[xx] = v / scale
                        l_row[xx] = t * dlen * inv_f * size0 / scale / max(cos_inc, 0.02)
                        f = (amb + (1.0 - amb) * max(nx * lx + ny * ly + nz * lz, 0.0)) * gain
                        hq = t * dlen * haze_inv
                        hf = 1.0 / (1.0 + hq * (1.0 + hq * (0.5 + hq * (0.16666667 + hq
                                                                         * 0.041666667))))
                        fh = f * hf
                        a_row[xx] = bg[k, 4] * fh
                        b_row[xx] = hz_l * (1.0 - hf)
                        if need_rgb:
                            ar_row[xx] = bg[k, 1] * fh
                            ag_row[xx] = bg[k, 2] * fh
                            ab_row[xx] = bg[k, 3] * fh
                            br_row[xx] = hz_r * (1.0 - hf)
                            bg_row[xx] = hz_g * (1.0 - hf)
                            bb_row[xx] = hz_b * (1.0 - hf)
                    # 5) the prey: flat colours, Lambert in its body frame
                    for xx in range(wss):
                        sid = irow[xx]
                        if sid > ID_PREY0:
                            continue
                        q = ID_PREY0 - sid
                        a = xn[xx]
                        dx = r00 * a + rx
                        dy = r10 * a + ry
                        dz = r20 * a + rz
                        dlen = math.sqrt(dx * dx + dy * dy + dz * dz)
                        t = zrow[xx]
                        px = ox + t * dx - prey_pos[0]
                        py = oy + t * dy - prey_pos[1]
                        pz = oz + t * dz - prey_pos[2]
                        bx = (prey_rot[0, 0] * px + prey_rot[1, 0] * py + prey_rot[2, 0] * pz
                              - prims[q, 1])
                        by = (prey_rot[0, 1] * px + prey_rot[1, 1] * py + prey_rot[2, 1] * pz
                              - prims[q, 2])
                        bz = (prey_rot[0, 2] * px + prey_rot[1, 2] * py + prey_rot[2, 2] * pz
                              - prims[q, 3])
                        kind = int(prims[q, 0])
                        ha = prims[q, 4]
                        hb = prims[q, 5]
                        hc = prims[q, 6]
                        if kind == PRIM_ELLIPSOID:
                            nx = bx / (ha * ha)
                            ny = by / (hb * hb)
                            nz = bz / (hc * hc)
                        elif kind == PRIM_BOX:
                            ca = prims[q, 11]
                            sa = prims[q, 12]
                            uu = (ca * bx + sa * by) / ha
                            vv = (-sa * bx + ca * by) / hb
                            ww = bz / hc
                            au = abs(uu)
                            av = abs(vv)
                            aw = abs(ww)
                            if au >= av and au >= aw:
                                sg = 1.0 if uu > 0.0 else -1.0
                                nx = sg * ca
                                ny = sg * sa
                                nz = 0.0
                            elif av >= aw:
                                sg = 1.0 if vv > 0.0 else -1.0
                                nx = -sg * sa
                                ny = sg * ca
                                nz = 0.0
                            else:
                                nx = 0.0
                                ny = 0.0
                                nz = 1.0 if ww > 0.0 else -1.0
                        else:
                            if bx * bx + by * by < ha * ha * 0.998:
                                nx = 0.0
                                ny = 0.0
                                nz = 1.0 if bz > 0.0 else -1.0
                            else:
                                nx = bx
                                ny = by
                                nz = 0.0
                        nl = math.sqrt(nx * nx + ny * ny + nz * nz)
                        lam = amb + (1.0 - amb) * max(
                            (nx * prey_l[0] + ny * prey_l[1] + nz * prey_l[2]) / nl, 0.0)
                        hq = t * dlen * haze_inv
                        hf = 1.0 / (1.0 + hq * (1.0 + hq * (0.5 + hq * (0.16666667 + hq
                                                                         * 0.041666667))))
                        fh = lam * gain * hf
                        tx[xx] = 0
                        u_row[xx] = 0.0
                        v_row[xx] = 0.0
                        l_row[xx] = 1.0
                        a_row[xx] = prims[q, 10] * fh
                        b_row[xx] = hz_l * (1.0 - hf)
                        if need_rgb:
                            ar_row[xx] = prims[q, 7] * fh
                            ag_row[xx] = prims[q, 8] * fh
                            ab_row[xx] = prims[q, 9] * fh
                            br_row[xx] = hz_r * (1.0 - hf)
                            bg_row[xx] = hz_g * (1.0 - hf)
                            bb_row[xx] = hz_b * (1.0 - hf)
                # 6) texture lookups (vectorizable)
                _row_textures(rb, tx, lbits, tix, mips_flat, stride, offs, size0, wss)
                # 7) affine maps, clipping, accumulation
                if ss == 1:
                    for xx in range(wss):
                        li = a_row[xx] * t_row[xx] + b_row[xx]
                        acc[0, xx] += min(max(li, i_min), 1.0)
                else:
                    for xx in range(wss):
                        li = a_row[xx] * t_row[xx] + b_row[xx]
                        acc[0, xx // ss] += min(max(li, i_min), 1.0)
                if need_rgb:
                    for xx in range(wss):
                        tv = t_row[xx]
                        acc[1, xx // ss] += min(ar_row[xx] * tv + br_row[xx], 1.0)
                        acc[2, xx // ss] += min(ag_row[xx] * tv + bg_row[xx], 1.0)
                        acc[3, xx // ss] += min(ab_row[xx] * tv + bb_row[xx], 1.0)
            orow = out_i[y]
            for x in range(w):
                orow[x] = acc[0, x] * inv_n
            if need_rgb:
                for x in range(w):
                    out_rgb[y, x, 0] = lut[int(acc[1, x] * inv_n * n_lut + 0.5)]
                    out_rgb[y, x, 1] = lut[int(acc[2, x] * inv_n * n_lut + 0.5)]
                    out_rgb[y, x, 2] = lut[int(acc[3, x] * inv_n * n_lut + 0.5)]
            if need_depth:
                if ss == 1:
                    zr = zbuf[y]
                    dr = out_d[y]
                    for x in range(w):
                        dr[x] = zr[x]
                else:
                    for x in range(w):
                        dmin = np.inf
                        for sy in range(ss):
                            for sx in range(ss):
                                dmin = min(dmin, zbuf[y * ss + sy, x * ss + sx])
                        out_d[y, x] = dmin
            if need_mask:
                for x in range(w):
                    pm = False
                    for sy in range(ss):
                        for sx in range(ss):
                            if idbuf[y * ss + sy, x * ss + sx] <= ID_PREY0:
                                pm = True
                    out_m[y, x] = pm


def _object_aux(objs: np.ndarray, size0: int, inv_f: float) -> np.ndarray:
    """Per-object shading constants of :func:`_shade` (inverses instead of per-pixel
    divisions): ``[1/su, 1/sv, size0·inv_f/min(su, sv), a, b, c, d, e]`` with, per kind,
    cylinder ``a = 1/r, b = r/su, c = 0.998·r², e = mid-height`` (cap test), spheroid
    ``b = r/su, c = (r/rz)²``, cone ``a = 1/√(1 + k²), b = r_base/su, c = k/√(1 + k²),
    d = 0.999·r_base`` (k = r_base/height)."""
    from spikefuse.sim.world import C_P0, C_SU, C_SV, OBJ_CONE, OBJ_CYLINDER, OBJ_SPHEROID

    aux = np.zeros((max(objs.shape[0], 1), 8))
    for i, row in enumerate(objs):
        su, sv = row[C_SU], row[C_SV]
        g = row[C_P0:]
        aux[i, 0] = 1.0 / su
        aux[i, 1] = 1.0 / sv
        aux[i, 2] = size0 * inv_f / min(su, sv)
        kind = int(row[0])
        if kind == OBJ_CYLINDER:
            aux[i, 3] = 1.0 / g[4]
            aux[i, 4] = g[4] / su
            aux[i, 6] = 0.998 * g[4] ** 2
            aux[i, 7] = 0.5 * (g[2] + g[3])
        elif kind == OBJ_SPHEROID:
            aux[i, 4] = g[3] / su
            aux[i, 6] = (g[3] / g[4]) ** 2
        elif kind == OBJ_CONE:
            k = g[4] / (g[3] - g[2])
            aux[i, 3] = 1.0 / math.sqrt(1.0 + k * k)
            aux[i, 4] = g[4] / su
            aux[i, 6] = k / math.sqrt(1.0 + k * k)
            aux[i, 7] = 0.999 * g[4]
    return aux


def _prey_table(shape: DroneShape) -> tuple[np.ndarray, np.ndarray]:
    """Kernel table of the prey primitives: ``[kind, cx, cy, cz, a, b, c, r, g, b, luma, cos,
    sin]`` and the body-frame half extents of the whole drone."""
    prims = prey_primitives(shape)
    table = np.zeros((prims.shape[0], 13))
    table[:, 0:7] = prims[:, 0:7]
    table[:, 7:10] = prims[:, 8:11]
    table[:, 10] = prims[:, 8:11] @ np.array([0.299, 0.587, 0.114])
    table[:, 11] = np.cos(prims[:, 7])
    table[:, 12] = np.sin(prims[:, 7])
    half = np.zeros(3)
    for row in prims:
        c = np.abs(row[1:4])
        a, b, cc, ang = row[4], row[5], row[6], row[7]
        if int(row[0]) == PRIM_BOX:
            ca, sa = abs(math.cos(ang)), abs(math.sin(ang))
            ext = np.array([ca * a + sa * b, sa * a + ca * b, cc])
        elif int(row[0]) == PRIM_CYLINDER:
            ext = np.array([a, a, cc])
        else:
            ext = np.array([a, b, cc])
        half = np.maximum(half, c + ext)
    return table, half * 1.001 + 1e-4


def _render_part(vis_args: tuple, shade_args: tuple, part: int, n_parts: int) -> None:
    """Visibility then shading of the bands of rows ``part, part + n_parts, …`` (the GIL is
    released in both kernels, so parts run in parallel threads)."""
    _visibility(*vis_args, part, n_parts)
    _shade(*shade_args, part, n_parts)


def default_render_threads() -> int:
    """Threads a :class:`Renderer` uses by default: the CPUs this process may run on
    (``os.sched_getaffinity``, so ``taskset`` is honoured), at most 8."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(n, 8))


class Renderer:
    """Renders a :class:`~spikefuse.sim.world.World` (and the prey) from camera poses.

    Args:
        world: the static world.
        intrinsics: the camera (pinhole; distortion ignored).
        prey_shape: the prey drone's shape.
        supersample: rays per pixel side (1 = one ray through each pixel centre; 2 = 2×2).
        rgb_gamma: display gamma of the RGB output (``rgb = 255·linear^(1/rgb_gamma)``).
        min_intensity: lower clip of the linear intensity (> 0 so ``log`` is finite).
        num_threads: threads a render uses (its bands of rows are shared out between the
            calling thread and ``num_threads − 1`` worker threads; the numba kernels release
            the GIL); ``None`` = :func:`default_render_threads` (the CPUs the process may run
            on). The images do not depend on it, bit for bit.

    A renderer owns its scratch buffers: use one renderer per thread. Build cost: the world's
    tables are copied once; the numba kernels compile on first use (cached on disk).

    Attributes:
        width, height: image size in px.
        span_min_area: objects whose screen rectangle has at least this many samples are
            scanned along per-row spans of their projected box instead of the rectangle (a
            speed setting; the image does not depend on it).
    """

    def __init__(self, world: World, intrinsics: CameraIntrinsics, *,
                 prey_shape: DroneShape | None = None, supersample: int = 1,
                 rgb_gamma: float = 2.2, min_intensity: float = 1e-3,
                 num_threads: int | None = None):
        if int(supersample) != supersample or supersample < 1:
            raise ValueError(f"supersample must be a positive integer; got {supersample}")
        if not 0 < min_intensity < 1:
            raise ValueError(f"min_intensity must be in (0, 1); got {min_intensity}")
        if not rgb_gamma > 0:
            raise ValueError(f"rgb_gamma must be > 0; got {rgb_gamma}")
        if num_threads is None:
            num_threads = default_render_threads()
        if isinstance(num_threads, bool) or not isinstance(num_threads, int | np.integer) \
                or not 1 <= num_threads <= 64:
            raise ValueError(f"num_threads must be an integer in [1, 64]; got {num_threads!r}")
        self.num_threads = int(num_threads)
        self._pool = None  # worker threads (num_threads − 1), started on the first render
        self._pool_pid = None
        self.world = world
        self.intrinsics = intrinsics
        self.prey_shape = DroneShape() if prey_shape is None else prey_shape
        self.supersample = int(supersample)
        self.min_intensity = float(min_intensity)
        self.rgb_gamma = float(rgb_gamma)
        self.width = int(intrinsics.width)
        self.height = int(intrinsics.height)
        ss = self.supersample
        wss, hss = self.width * ss, self.height * ss
        k = np.arange(wss)
        self._xn = (((k + 0.5) / ss - 0.5) - intrinsics.cx) / intrinsics.fx
        k = np.arange(hss)
        self._yn = (((k + 0.5) / ss - 0.5) - intrinsics.cy) / intrinsics.fy
        self._zbuf = np.empty((hss, wss), np.float32)
        self._idbuf = np.empty((hss, wss), np.int32)
        n = world.num_objects
        self._rects = np.zeros((max(n, 1), 4), np.int64)
        self._nears = np.zeros(max(n, 1), np.float64)
        self._order = np.zeros(max(n, 1), np.int64)
        self._sx0 = np.zeros(hss, np.int64)
        self._sx1 = np.zeros(hss, np.int64)
        self._yr = np.zeros(2, np.int64)
        self._us = np.zeros(8)
        self._vs = np.zeros(8)
        self._corners = np.zeros((8, 3))
        n_seg = (wss + (1 << SEG_SHIFT) - 1) >> SEG_SHIFT
        self._segmax = np.zeros((hss, n_seg), np.float32)
        self._segdirty = np.ones((hss, n_seg), np.bool_)
        self._scratch = np.zeros((3, 8))
        self._intr = np.array([intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy])
        self.span_min_area = 1024
        signs = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], float) * 2 - 1
        self._signs = signs
        self._prims, self._prey_half = _prey_table(self.prey_shape)
        nt = self.num_threads
        self._rb = np.zeros((nt, RB_ROWS, wss), np.float64)  # per-thread shading scratch
        self._tx = np.zeros((nt, wss), np.int64)
        self._lbits = np.zeros((nt, wss), np.float64)
        self._tix = np.zeros((nt, 2, wss), np.int64)
        self._acc = np.zeros((nt, 4, self.width), np.float64)
        self._obj_rows = np.zeros((max(n, 1), 2), np.int64)  # see _object_rows
        self._obj_offs = np.zeros(max(n, 1), np.int64)
        self._pool0 = np.zeros(hss, np.int64)
        self._pool1 = np.zeros(hss, np.int64)
        self._psx0 = np.zeros(hss, np.int64)  # the prey's spans
        self._psx1 = np.zeros(hss, np.int64)
        self._pyr = np.zeros(2, np.int64)
        self._mips_flat = np.ascontiguousarray(world.textures.mips).reshape(-1)
        self._light = np.zeros(5, np.float64)
        levels = np.linspace(0.0, 1.0, 4097)
        self._lut = np.round(255.0 * levels ** (1.0 / self.rgb_gamma)).astype(np.uint8)
        self._inv_f = 1.0 / (math.sqrt(intrinsics.fx * intrinsics.fy) * ss)
        self._objs = np.ascontiguousarray(world.objects)
        if n == 0:
            self._objs = np.zeros((1, world.objects.shape[1]))
        self._oaux = _object_aux(world.objects, world.textures.size, self._inv_f)
        self._bmin = np.ascontiguousarray(world.bbox_min)
        self._bmax = np.ascontiguousarray(world.bbox_max)
        self._bcen = 0.5 * (self._bmin + self._bmax)
        self._brad = 0.5 * np.linalg.norm(self._bmax - self._bmin, axis=1) * 1.0001 + 1e-9
        self._planes = np.zeros((5, 3))
        haze = world.config.haze_distance_m
        self._haze_inv = 0.0 if math.isinf(haze) else 1.0 / haze
        self._eye3 = np.eye(3)
        self._zero3 = np.zeros(3)

    def _thread_pool(self) -> concurrent.futures.ThreadPoolExecutor:
        """The worker threads (re-created in a forked child, which has none)."""
        if self._pool is None or self._pool_pid != os.getpid():
            self._pool = concurrent.futures.ThreadPoolExecutor(
                self.num_threads - 1, thread_name_prefix="spikefuse-render")
            self._pool_pid = os.getpid()
        return self._pool

    def close(self) -> None:
        """Stops the worker threads (a later render starts them again)."""
        if self._pool is not None and self._pool_pid == os.getpid():
            self._pool.shutdown(wait=True)
        self._pool = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()  # (threads are not pickled: a copy starts its own)
        state["_pool"] = None
        state["_pool_pid"] = None
        return state

    def new_buffers(self) -> RenderBuffers:
        """Fresh output buffers of this renderer's size."""
        return RenderBuffers.allocate(self.width, self.height)

    def render(self, pose: Pose, prey: PreyState | None = None, t_s: float = 0.0,
               out: RenderBuffers | None = None, *, need_rgb: bool = True,
               need_depth: bool = True, need_mask: bool = True) -> RenderBuffers:
        """Renders one image.

        Args:
            pose: the camera pose.
            prey: the prey, or ``None`` (also skipped when ``visible_in_world`` is false).
            t_s: time in s (for the lighting).
            out: buffers to render into (allocated when ``None``); reuse them on the hot path.
            need_rgb, need_depth, need_mask: which outputs to fill besides ``intensity`` (the
                others keep their previous content; see ``out.has_*``).

        Returns:
            ``out`` (or the new buffers), filled.
        """
        if out is None:
            out = self.new_buffers()
        elif out.intensity.shape != (self.height, self.width):
            raise ValueError(
                f"out buffers are {out.intensity.shape}; this renderer is "
                f"{(self.height, self.width)}"
            )
        intr = self.intrinsics
        ss = self.supersample
        wss, hss = self.width * ss, self.height * ss
        rot = pose.rotation
        cam = pose.position
        world = self.world
        count = 0
        if world.num_objects:
            count = _cull(self._bmin, self._bmax, rot, cam, intr.fx, intr.fy, intr.cx, intr.cy,
                          wss, hss, ss, self._rects, self._nears, self._order, self._scratch,
                          self._bcen, self._brad, self._planes)
        light = world.lighting(float(t_s))
        lv = self._light
        lv[0] = light.gain
        lv[1:4] = light.sun_dir
        lv[4] = light.ambient
        prey_on = prey is not None and prey.visible_in_world
        prey_near = -1.0
        if prey_on:
            prot = prey.rotation
            ppos = prey.position
            prey_corners = ppos + (self._signs * self._prey_half) @ prot.T
            zs = (prey_corners - cam) @ rot[:, 2]
            prey_on = bool(zs.max() > 1e-6)
            prey_near = max(float(zs.min()), 0.0)
            prey_l = prot.T @ np.asarray(light.sun_dir)
        if not prey_on:
            prot = self._eye3
            ppos = self._zero3
            prey_l = self._zero3
            prey_corners = self._corners
        if count:
            need = int((self._rects[self._order[:count], 3]
                        - self._rects[self._order[:count], 2]).sum()) + count
            if need > self._pool0.size:
                self._pool0 = np.zeros(need + need // 4, np.int64)
                self._pool1 = np.zeros(need + need // 4, np.int64)
            _object_rows(self._objs, self._bmin, self._bmax, self._rects, self._order, count,
                         rot, cam, self._intr, ss, wss, hss, self.span_min_area, self._sx0,
                         self._sx1, self._yr, self._us, self._vs, self._corners,
                         self._obj_rows, self._obj_offs, self._pool0, self._pool1)
        prey_ok = prey_on and _prey_spans(prey_corners, rot, cam, self._intr, ss, wss, hss,
                                          self._psx0, self._psx1, self._pyr, self._us, self._vs)
        vis_args = (self._zbuf, self._idbuf, self._xn, self._yn, rot, cam,
                    world.background_kind, world.room, self._objs, self._obj_rows,
                    self._obj_offs, self._pool0, self._pool1, self._nears, self._order, count,
                    prey_on, prey_ok, prey_near, prot, ppos, self._prims, self._psx0,
                    self._psx1, self._pyr, self._segmax, self._segdirty, ss)
        tb = world.textures
        shade_args = (self._zbuf, self._idbuf, self._xn, self._yn, ss, rot, cam, self._objs,
                      self._oaux, world.background, world.sky, self._mips_flat,
                      tb.mips.shape[1], tb.offsets, tb.size, self._inv_f, lv, self._haze_inv,
                      self._prims, prot, ppos, prey_l, out.intensity, out.rgb, out.depth,
                      out.prey_mask, need_rgb, need_depth, need_mask, self.min_intensity,
                      self._lut, self._rb, self._tx, self._lbits, self._tix, self._acc)
        nt = self.num_threads
        if nt == 1:
            _render_part(vis_args, shade_args, 0, 1)
        else:
            pool = self._thread_pool()
            futures = [pool.submit(_render_part, vis_args, shade_args, p, nt)
                       for p in range(1, nt)]
            try:
                _render_part(vis_args, shade_args, 0, nt)
            finally:
                for f in futures:  # (their rows must be done before the buffers are reused)
                    f.result()
        out.has_rgb = bool(need_rgb)
        out.has_depth = bool(need_depth)
        out.has_mask = bool(need_mask)
        out.t_s = float(t_s)
        return out

    def ground_truth(self, prey: PreyState | None, pose: Pose,
                     buffers: RenderBuffers | None = None):
        """:func:`ground_truth_box` for this renderer's camera and prey shape, using the
        rendered prey mask for occlusion when ``buffers`` (with a mask) is given."""
        mask = buffers.prey_mask if buffers is not None and buffers.has_mask else None
        return ground_truth_box(prey, pose, self.intrinsics, self.prey_shape, mask)
