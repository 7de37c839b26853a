"""Projection, the ray caster's outputs (determinism, depth, prey mask vs ground truth,
clutter, lighting, supersampling)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikefuse.events.recording import CameraIntrinsics
from spikefuse.sim import (
    DroneShape,
    Pose,
    PreyState,
    Renderer,
    World,
    default_intrinsics,
    ground_truth_box,
    load_world,
    look_at,
    pixel_ray,
    prey_image_bounds,
    prey_points,
    project,
)

SHIPPED = ("sparse-forest", "dense-forest", "open-field", "indoor-lab")


@pytest.fixture(scope="module")
def intr() -> CameraIntrinsics:
    return CameraIntrinsics.from_fov(160, 120, 70.0)


@pytest.fixture(scope="module")
def empty_field() -> World:
    """Ground and sky only (no trees, no bushes, constant light, no haze)."""
    return World.build(load_world("open-field", tree_line_count=0, bush_count=0,
                                  light_variation=0.0, haze_distance_m=float("inf")))


@pytest.fixture(scope="module")
def worlds() -> dict[str, World]:
    return {name: World.build(name) for name in SHIPPED}


# --------------------------------------------------------------------------------------------
# projection
# --------------------------------------------------------------------------------------------


def test_projection_hand_computed(intr):
    pose = Pose.from_euler([1.0, 2.0, 3.0], 0.0, 0.0)  # level, looking north
    # a point 10 m north, 1 m east, 0.5 m below the camera
    uv, z = project(np.array([[2.0, 12.0, 2.5]]), pose, intr)
    assert z[0] == pytest.approx(10.0)
    assert uv[0, 0] == pytest.approx(intr.cx + intr.fx * 0.1)
    assert uv[0, 1] == pytest.approx(intr.cy + intr.fy * 0.05)
    # on the optical axis: the principal point
    uv, z = project([1.0, 7.0, 3.0], pose, intr)
    np.testing.assert_allclose(uv[0], [intr.cx, intr.cy])
    # behind the camera: z ≤ 0 and no pixel
    uv, z = project([1.0, -5.0, 3.0], pose, intr)
    assert z[0] < 0 and np.all(np.isnan(uv[0]))
    # the ray through a pixel comes back to it
    d = pixel_ray(17.3, 80.25, pose, intr)
    uv, z = project(pose.position + 4.0 * d, pose, intr)
    np.testing.assert_allclose(uv[0], [17.3, 80.25], atol=1e-9)
    assert z[0] == pytest.approx(4.0)


def test_default_camera():
    c = default_intrinsics()
    assert (c.width, c.height) == (640, 480)
    assert c.fx == pytest.approx(457.0, abs=0.1) and (c.cx, c.cy) == (319.5, 239.5)


def test_yaw_and_pitch_signs(intr):
    # yaw +90° looks west: a point to the west is on the axis
    pose = Pose.from_euler([0.0, 0.0, 0.0], math.pi / 2, 0.0)
    uv, _ = project([-10.0, 0.0, 0.0], pose, intr)
    np.testing.assert_allclose(uv[0], [intr.cx, intr.cy], atol=1e-9)
    # small left yaw: a point straight north now appears right of centre
    uv, _ = project([0.0, 10.0, 0.0], Pose.from_euler([0, 0, 0], 0.1, 0.0), intr)
    assert uv[0, 0] > intr.cx
    # pitch up: a point straight ahead appears below centre
    uv, _ = project([0.0, 10.0, 0.0], Pose.from_euler([0, 0, 0], 0.0, 0.1), intr)
    assert uv[0, 1] > intr.cy
    # pitch by atan(1/10) centres a point 1 m above, 10 m ahead
    uv, _ = project([0.0, 10.0, 1.0], Pose.from_euler([0, 0, 0], 0.0, math.atan(0.1)), intr)
    np.testing.assert_allclose(uv[0], [intr.cx, intr.cy], atol=1e-9)
    # look_at agrees
    p = look_at([1.0, 2.0, 3.0], [4.0, -5.0, 6.0])
    uv, _ = project([4.0, -5.0, 6.0], p, intr)
    np.testing.assert_allclose(uv[0], [intr.cx, intr.cy], atol=1e-9)
    with pytest.raises(ValueError):
        Pose([0, 0, 0], np.diag([1.0, 1.0, -1.0]))


# --------------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------------


def test_render_is_deterministic_and_seed_dependent(intr):
    cfg = load_world("dense-forest")
    pose = Pose.from_euler([0.5, -1.0, 2.0], 0.4, 0.05)
    prey = PreyState([1.0, 6.0, 2.5], 0.3)
    a = Renderer(World.build(cfg, seed=11), intr).render(pose, prey, 0.25)
    b = Renderer(World.build(cfg, seed=11), intr).render(pose, prey, 0.25)
    c = Renderer(World.build(cfg, seed=12), intr).render(pose, prey, 0.25)
    for name in ("intensity", "rgb", "depth", "prey_mask"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.intensity.tobytes() != c.intensity.tobytes()
    assert a.prey_mask.any() and a.prey_mask.tobytes() == c.prey_mask.tobytes()


@pytest.mark.parametrize("name, size, ss", [("dense-forest", (160, 120), 1),
                                           ("indoor-lab", (96, 72), 2)])
def test_images_do_not_depend_on_the_number_of_threads(worlds, name, size, ss):
    """Rows are shared out between threads; every output is the same bit for bit, for a
    prey in view, one crossing the near plane and a camera among the objects."""
    intr = CameraIntrinsics.from_fov(*size, 70.0)
    cases = [(Pose.from_euler([0.5, -1.0, 2.0], 0.4, 0.05), PreyState([1.0, 6.0, 2.5], 0.3))]
    near = Pose.from_euler([0.0, 0.0, 1.0], 0.3, -0.2)
    cases.append((near, PreyState(near.position + near.rotation @ [0.0, 0.0, 0.15], 0.2)))
    renders = {}
    for n in (1, 2, 3):
        r = Renderer(worlds[name], intr, supersample=ss, num_threads=n)
        renders[n] = [r.render(pose, prey, 0.3).copy() for pose, prey in cases]
        r.close()
    for n in (2, 3):
        for a, b in zip(renders[1], renders[n], strict=True):
            for field in ("intensity", "rgb", "depth", "prey_mask"):
                assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), (n, field)
    assert renders[1][0].prey_mask.any()
    for bad in (0, -1, 1.5, True, 65):
        with pytest.raises(ValueError, match="num_threads"):
            Renderer(worlds[name], intr, num_threads=bad)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_world_renders_valid_images(worlds, intr, name):
    r = Renderer(worlds[name], intr)
    for k, yaw in enumerate((0.0, 1.7, 3.5, 5.0)):
        pose = Pose.from_euler([0.0, 0.0, 1.6], yaw, 0.1 * (k - 1.5))
        out = r.render(pose, PreyState([0.0, 5.0, 1.8]), t_s=0.1 * k)
        i = out.intensity
        assert i.dtype == np.float32 and i.shape == (intr.height, intr.width)
        assert np.all(np.isfinite(i)) and i.min() > 0 and i.max() <= 1
        assert out.rgb.dtype == np.uint8 and out.rgb.shape == (intr.height, intr.width, 3)
        assert np.all(out.depth > 0) and not np.any(np.isnan(out.depth))
        assert i.std() > 0.01  # textured, not flat
    if name == "indoor-lab":
        assert np.all(np.isfinite(out.depth))  # a closed room has no sky


def test_need_rgb_false_skips_rgb_only(worlds, intr):
    r = Renderer(worlds["sparse-forest"], intr)
    pose = Pose.from_euler([0.0, 0.0, 2.0], 0.7, 0.0)
    full = r.render(pose, PreyState([1.0, 5.0, 2.0]), 0.5).copy()
    out = r.new_buffers()
    out.rgb[:] = 7
    assert r.render(pose, PreyState([1.0, 5.0, 2.0]), 0.5, out, need_rgb=False) is out
    assert np.all(out.rgb == 7) and not out.has_rgb and out.has_depth
    assert out.intensity.tobytes() == full.intensity.tobytes()
    assert out.depth.tobytes() == full.depth.tobytes()
    assert out.prey_mask.tobytes() == full.prey_mask.tobytes()
    with pytest.raises(ValueError, match="out buffers"):
        Renderer(worlds["sparse-forest"], CameraIntrinsics.from_fov(80, 60, 70)).render(
            pose, None, 0.0, out)


def test_ground_depth_is_analytic_z_depth_and_sky_is_inf(empty_field, intr):
    h = 1.7
    r = Renderer(empty_field, intr)
    out = r.render(Pose.from_euler([3.0, -2.0, h], 0.8, 0.0), None)
    rows = np.arange(intr.height)
    yn = (rows - intr.cy) / intr.fy
    below = yn > 1e-9
    expect = h / yn[below]  # z-depth of the ground for a level camera: constant per row
    got = out.depth[below]
    np.testing.assert_allclose(got, np.broadcast_to(expect[:, None], got.shape), rtol=1e-5)
    assert np.all(np.isinf(out.depth[~below]))
    assert not out.prey_mask.any()
    # a pitched, rolled camera: compare a few pixels with the ray–plane intersection
    pose = Pose.from_euler([0.0, 0.0, 2.5], -0.4, -0.5, 0.2)
    out = r.render(pose, None)
    for u, v in ((10, 100), (80, 60), (150, 20), (40, 5)):
        d = pixel_ray(u, v, pose, intr)
        t = -pose.position[2] / d[2] if d[2] < 0 else np.inf
        assert out.depth[v, u] == pytest.approx(t, rel=1e-5)


def test_room_wall_depth(intr):
    w = World.build(load_world("indoor-lab", shelf_count=0, poster_count=0, pillar_count=0,
                               clutter_count=0))
    out = Renderer(w, intr).render(Pose.from_euler([0.0, 0.0, 1.5], 0.0, 0.0), None)
    half_north = w.config.room_size_m[1] / 2
    # the north wall is a plane perpendicular to the optical axis: the same depth everywhere
    cy = int(round(intr.cy))
    assert out.depth[cy - 10 : cy + 10, 20:-20] == pytest.approx(half_north, rel=1e-5)
    # the floor below: z-depth h / yn
    v = intr.height - 1
    assert out.depth[v, 80] == pytest.approx(min(1.5 * intr.fy / (v - intr.cy), half_north),
                                             rel=1e-5)


@pytest.mark.parametrize(
    "position, yaw, pitch, roll",
    [
        ([0.0, 8.0, 2.5], 0.0, 0.0, 0.0),
        ([1.0, 4.0, 2.2], 0.7, 0.1, -0.2),
        ([-2.0, 12.0, 3.5], 2.0, -0.3, 0.3),
        ([0.3, 2.5, 2.0], -1.0, 0.0, 0.0),
    ],
)
def test_prey_mask_matches_ground_truth_box(empty_field, position, yaw, pitch, roll):
    intr = CameraIntrinsics.from_fov(320, 240, 70.0)
    shape = DroneShape(span_m=0.5)
    r = Renderer(empty_field, intr, prey_shape=shape)
    pose = Pose.from_euler([0.0, 0.0, 2.0], 0.0, 0.1)
    prey = PreyState(position, yaw, pitch_rad=pitch, roll_rad=roll)
    out = r.render(pose, prey)
    center, box, visible, dist = r.ground_truth(prey, pose, out)
    assert visible
    ys, xs = np.nonzero(out.prey_mask)
    assert xs.size > 10
    x0, y0, w, h = box
    # every prey pixel centre lies in the box, and the box is tight (within ~1 px)
    assert x0 <= xs.min() and xs.max() <= x0 + w and y0 <= ys.min() and ys.max() <= y0 + h
    assert xs.min() - 0.5 - x0 < 1.0 and x0 + w - (xs.max() + 0.5) < 1.0
    assert ys.min() - 0.5 - y0 < 1.0 and y0 + h - (ys.max() + 0.5) < 1.0
    # the centre projects where the prey is, the distance is the camera–prey distance
    uv, _ = project(prey.position, pose, intr)
    np.testing.assert_allclose(center, uv[0], atol=1e-9)
    assert dist == pytest.approx(np.linalg.norm(prey.position - pose.position))
    # the surface samples project inside the exact bounds, and touch them
    b = prey_image_bounds(prey, shape, pose, intr)
    pts, _ = project(prey_points(prey, shape, 2000), pose, intr)
    assert pts[:, 0].min() >= b[0] - 1e-6 and pts[:, 0].max() <= b[1] + 1e-6
    assert pts[:, 1].min() >= b[2] - 1e-6 and pts[:, 1].max() <= b[3] + 1e-6
    assert pts[:, 0].max() - pts[:, 0].min() > 0.97 * (b[1] - b[0])
    # the prey is darker than the sky behind it and its depth is its z-depth
    assert out.intensity[out.prey_mask].mean() < out.intensity[~out.prey_mask].mean()
    z = pose.world_to_camera(prey.position)[0, 2]
    assert np.all(np.abs(out.depth[out.prey_mask] - z) < shape.bounding_radius_m)


def _bisection_bounds(state, shape, pose, intr):
    """Reference image bounds: per primitive and side, bisection (80 steps) on the support
    function of the plane through the camera centre (the renderer's former method)."""
    from spikefuse.sim.drone import PRIM_BOX, PRIM_ELLIPSOID, prey_primitives

    prims = prey_primitives(shape)
    r_cb = pose.rotation.T @ state.rotation
    kind = prims[:, 0].astype(int)
    c = (prims[:, 1:4] @ state.rotation.T + state.position - pose.position) @ pose.rotation
    axes = np.zeros((len(prims), 3, 3))
    for m, row in enumerate(prims):
        ca, sa = math.cos(row[7]), math.sin(row[7])
        local = np.array([[ca, sa, 0.0], [-sa, ca, 0.0], [0.0, 0.0, 1.0]])
        axes[m] = (r_cb @ local.T).T
    half = prims[:, 4:7]

    def support(n):
        proj = np.einsum("mkj,mij->mki", n, axes)
        base = np.einsum("mkj,mj->mk", n, c)
        ell = np.sqrt(np.sum((half[:, None, :] * proj) ** 2, axis=2))
        box = np.sum(half[:, None, :] * np.abs(proj), axis=2)
        nn = np.sum(n * n, axis=2)
        cyl = half[:, None, 0] * np.sqrt(np.maximum(nn - proj[..., 2] ** 2, 0.0)) \
            + half[:, None, 2] * np.abs(proj[..., 2])
        k = kind[:, None]
        return base + np.where(k == PRIM_ELLIPSOID, ell, np.where(k == PRIM_BOX, box, cyl))

    m = len(kind)
    centre_u = np.stack([c[:, 0] / c[:, 2]] * 2 + [c[:, 1] / c[:, 2]] * 2, 1)
    lo = centre_u.copy()
    hi = np.zeros((m, 4))
    hi[:, 0] = hi[:, 2] = 1e6
    hi[:, 1] = hi[:, 3] = -1e6
    sigma = np.array([1.0, -1.0, 1.0, -1.0])
    axis = np.array([0, 0, 1, 1])
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        n = np.zeros((m, 4, 3))
        n[:, np.arange(4), axis] = sigma
        n[:, :, 2] = -sigma * mid
        inside = support(n) > 0
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    u = 0.5 * (lo + hi)
    return (intr.fx * u[:, 1].min() + intr.cx, intr.fx * u[:, 0].max() + intr.cx,
            intr.fy * u[:, 3].min() + intr.cy, intr.fy * u[:, 2].max() + intr.cy)


def test_closed_form_prey_bounds_match_support_function_bisection():
    """The closed-form silhouette bounds equal a bisection on the support functions."""
    intr = CameraIntrinsics.from_fov(640, 480, 70.0)
    rng = np.random.default_rng(7)
    for k in range(40):
        shape = DroneShape(span_m=float(rng.uniform(0.2, 1.2)))
        pose = Pose.from_euler(rng.uniform(-2, 2, 3) + [0, 0, 2], *rng.uniform(-0.5, 0.5, 3))
        dist = rng.uniform(0.8, 30.0)
        target = pose.position + pose.rotation @ np.array([*rng.uniform(-0.5, 0.5, 2), 1.0]) \
            * dist
        prey = PreyState(target, *rng.uniform(-3, 3, 1), pitch_rad=rng.uniform(-0.6, 0.6),
                         roll_rad=rng.uniform(-0.6, 0.6))
        got = prey_image_bounds(prey, shape, pose, intr)
        if got is None:  # part of the drone at or behind the camera plane
            continue
        np.testing.assert_allclose(got, _bisection_bounds(prey, shape, pose, intr),
                                   atol=1e-6, rtol=0, err_msg=f"case {k}")
    # behind the camera plane: no pinhole bounds
    pose = Pose.from_euler([0.0, 0.0, 2.0], 0.0, 0.0)
    assert prey_image_bounds(PreyState([0.0, 0.1, 2.0]), DroneShape(), pose, intr) is None


def test_ground_truth_visibility_out_of_view_clipping_and_occlusion(intr):
    room = World.build(load_world("indoor-lab", shelf_count=0, poster_count=0, pillar_count=0,
                                  clutter_count=0))
    r = Renderer(room, intr)
    pose = Pose.from_euler([0.0, 0.0, 1.5], 0.0, 0.0)
    # in front: visible
    prey = PreyState([0.0, 4.0, 1.5])
    out = r.render(pose, prey)
    assert r.ground_truth(prey, pose, out)[2]
    # behind the north wall (y = 8 m): occluded, hence invisible with the mask ...
    hidden = PreyState([0.0, 9.0, 1.5])
    out = r.render(pose, hidden)
    assert not out.prey_mask.any()
    c, box, vis, dist = r.ground_truth(hidden, pose, out)
    assert not vis and np.all(np.isnan(box)) and np.all(np.isnan(c))
    assert dist == pytest.approx(np.linalg.norm(hidden.position - pose.position))
    # ... and visible geometrically without it
    assert ground_truth_box(hidden, pose, intr, DroneShape())[2]
    # behind the camera, or removed from the world
    assert not ground_truth_box(PreyState([0.0, -4.0, 1.5]), pose, intr)[2]
    gone = PreyState([0.0, 4.0, 1.5], visible_in_world=False)
    assert not r.render(pose, gone).prey_mask.any()
    assert not r.ground_truth(gone, pose)[2]
    assert not ground_truth_box(None, pose, intr)[2]
    # half out of the image: the box is clipped at the image edge
    edge = PreyState([-4.0 * (intr.cx + 0.5) / intr.fx, 4.0, 1.5])
    out = r.render(pose, edge)
    c, box, vis, _ = r.ground_truth(edge, pose, out)
    assert vis and box[0] == pytest.approx(-0.5) and out.prey_mask[:, 0].any()
    assert c[0] == pytest.approx(-0.5, abs=0.01)


def test_dense_forest_is_more_cluttered_than_sparse(worlds, intr):
    """More strong intensity edges and more depth discontinuities (averaged over headings).

    (The mean |gradient| is dominated by fine ground texture and is about the same in both.)"""
    stats = {}
    for name in ("sparse-forest", "dense-forest"):
        r = Renderer(worlds[name], intr)
        edges, jumps = [], []
        for yaw in np.linspace(0, 2 * np.pi, 6, endpoint=False):
            out = r.render(Pose.from_euler([0.0, 0.0, 2.0], yaw, 0.05), None)
            g = np.abs(np.diff(np.log(out.intensity), axis=1))
            edges.append(np.mean(g > 0.15))
            d = np.where(np.isfinite(out.depth), out.depth, 1e4)
            jumps.append(np.mean(np.abs(np.diff(np.log(d), axis=1)) > 0.3))
        stats[name] = (np.mean(edges), np.mean(jumps))
    assert stats["dense-forest"][0] > 1.3 * stats["sparse-forest"][0]
    assert stats["dense-forest"][1] > 1.3 * stats["sparse-forest"][1]


def test_lighting_changes_intensity_smoothly(worlds, intr):
    r = Renderer(worlds["sparse-forest"], intr)
    pose = Pose.from_euler([0.0, 0.0, 2.0], 1.0, 0.0)
    a = np.log(r.render(pose, None, 2.000).intensity.astype(np.float64))
    b = np.log(r.render(pose, None, 2.001).intensity.astype(np.float64))
    c = np.log(r.render(pose, None, 12.0).intensity.astype(np.float64))
    assert np.max(np.abs(b - a)) < 2e-3  # 1 ms: no global flash
    assert np.mean(np.abs(c - a)) > 5e-3  # 10 s: the light has changed


def test_supersampling_is_the_box_filter_of_a_finer_render(worlds):
    w = worlds["sparse-forest"]
    pose = Pose.from_euler([0.0, 0.0, 2.0], 0.5, 0.05)
    prey = PreyState([0.5, 5.0, 2.2], 0.4)
    coarse = Renderer(w, CameraIntrinsics.from_fov(80, 60, 70.0), supersample=2)
    fine = Renderer(w, CameraIntrinsics.from_fov(160, 120, 70.0))
    a = coarse.render(pose, prey)
    b = fine.render(pose, prey)
    pooled = b.intensity.reshape(60, 2, 80, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(a.intensity, pooled, rtol=1e-5, atol=1e-6)
    assert np.array_equal(a.prey_mask, b.prey_mask.reshape(60, 2, 80, 2).any(axis=(1, 3)))
    np.testing.assert_allclose(a.depth, b.depth.reshape(60, 2, 80, 2).min(axis=(1, 3)),
                               rtol=1e-6)


def test_supersampled_edges_move_smoothly(empty_field):
    """With 4×4 supersampling, a quarter-pixel step of the prey changes any pixel by at most
    about a quarter of the prey/sky contrast (coverage), where one ray per pixel flips whole
    pixels."""
    intr = CameraIntrinsics.from_fov(160, 120, 70.0)
    pose = Pose.from_euler([0.0, 0.0, 2.0], 0.0, 0.2)
    step = 0.25 * 5.0 / intr.fx  # a quarter pixel at 5 m
    jumps = {}
    for ss in (1, 4):
        r = Renderer(empty_field, intr, supersample=ss)
        frames = [r.render(pose, PreyState([k * step, 5.0, 3.0])).intensity.astype(np.float64)
                  for k in range(9)]
        jumps[ss] = [float(np.abs(b - a).max()) for a, b in zip(frames, frames[1:], strict=False)]
    sky = 0.6  # the sky here is ~0.65–0.75, the drone ~0.02–0.1
    assert min(jumps[4]) > 0  # every step shows
    assert max(jumps[4]) < 0.3 * sky
    assert max(jumps[1]) > 0.6 * sky


def test_culling_is_conservative(worlds):
    """A small image equals the centre crop of a larger one with the same focal length: no
    object near the small image's border is wrongly culled (ray for ray, bit for bit)."""
    f = 100.0
    small = CameraIntrinsics(f, f, 39.5, 29.5, 80, 60)
    big = CameraIntrinsics(f, f, 79.5, 59.5, 160, 120)
    rng = np.random.default_rng(0)
    for name in ("dense-forest", "indoor-lab"):
        rs, rb = Renderer(worlds[name], small), Renderer(worlds[name], big)
        for _ in range(6):
            pose = Pose.from_euler([*rng.uniform(-3, 3, 2), rng.uniform(0.5, 3.0)],
                                   rng.uniform(0, 2 * np.pi), rng.uniform(-0.6, 0.6),
                                   rng.uniform(-0.3, 0.3))
            fwd = pose.forward
            prey = PreyState(pose.position + 3.0 * fwd + rng.uniform(-0.8, 0.8, 3),
                             rng.uniform(0, 6))
            a = rs.render(pose, prey, 1.0)
            b = rb.render(pose, prey, 1.0)
            crop = (slice(30, 90), slice(40, 120))
            assert a.depth.tobytes() == b.depth[crop].tobytes()
            assert a.prey_mask.tobytes() == b.prey_mask[crop].tobytes()
            np.testing.assert_array_equal(a.intensity, b.intensity[crop])


def test_span_setting_does_not_change_the_image(worlds, intr):
    """Scanning objects along row spans or over their rectangles gives the same image."""
    w = worlds["dense-forest"]
    spans, rects = Renderer(w, intr), Renderer(w, intr)
    spans.span_min_area = 0
    rects.span_min_area = 10**9
    for k in range(4):
        pose = Pose.from_euler([0.0, 0.0, 2.0], 0.9 * k, 0.3 - 0.2 * k, 0.1 * k)
        prey = PreyState(pose.position + 4.0 * pose.forward, 0.3 * k)
        a, b = spans.render(pose, prey), rects.render(pose, prey)
        assert a.intensity.tobytes() == b.intensity.tobytes()
        assert a.prey_mask.tobytes() == b.prey_mask.tobytes() and a.prey_mask.any()
