"""Worlds: configs, deterministic construction, lighting, free space; frames and Euler angles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikefuse.sim import (
    World,
    WorldConfig,
    available_worlds,
    body_rotation,
    camera_rotation,
    load_world,
)
from spikefuse.sim.textures import TEXTURE_NAMES, bake_textures
from spikefuse.sim.world import C_KIND, C_P0, OBJ_BOX, OBJ_CYLINDER

SHIPPED = ("sparse-forest", "dense-forest", "open-field", "indoor-lab")


def test_shipped_worlds_load_with_their_kinds():
    assert set(SHIPPED) <= set(available_worlds())
    kinds = {name: load_world(name).kind for name in SHIPPED}
    assert kinds == {"sparse-forest": "forest", "dense-forest": "forest",
                     "open-field": "field", "indoor-lab": "indoor"}
    for name in SHIPPED:
        assert load_world(name).name == name


def test_load_world_overrides_paths_and_errors(tmp_path):
    cfg = load_world("sparse-forest", tree_density_per_m2=0.03, seed=7)
    assert cfg.tree_density_per_m2 == 0.03 and cfg.seed == 7
    assert isinstance(cfg.trunk_radius_m, tuple)
    path = tmp_path / "mine.yaml"
    path.write_text("kind: field\ntree_line_count: 10\nlight_variation: 0.0\n")
    cfg2 = load_world(path)
    assert cfg2.kind == "field" and cfg2.name == "mine" and cfg2.tree_line_count == 10
    assert load_world(str(path)).tree_line_count == 10
    with pytest.raises(ValueError, match="unknown world"):
        load_world("no-such-world")
    with pytest.raises(ValueError, match="unknown world config keys"):
        load_world("sparse-forest", tree_densty=1.0)
    with pytest.raises(ValueError, match="kind"):
        WorldConfig(kind="ocean")
    with pytest.raises(ValueError, match="range"):
        WorldConfig(trunk_radius_m=(0.5, 0.1))
    with pytest.raises(ValueError, match="colour"):
        WorldConfig(ground_colour=(2.0, 0.0, 0.0))


def test_same_seed_same_world_different_seed_different_world():
    cfg = load_world("sparse-forest")
    a = World.build(cfg, seed=3)
    b = World.build(cfg, seed=3)
    c = World.build(cfg, seed=4)
    assert a.num_objects > 100
    assert np.array_equal(a.objects, b.objects)
    assert a.textures.mips.tobytes() == b.textures.mips.tobytes()
    assert a.objects.shape != c.objects.shape or not np.array_equal(a.objects, c.objects)
    assert a.textures.mips.tobytes() != c.textures.mips.tobytes()
    # the default seed is the config's
    assert np.array_equal(World.build(cfg).objects, World.build(cfg, seed=cfg.seed).objects)


def test_forest_layout_respects_density_clearing_and_spacing():
    sparse = World.build("sparse-forest")
    dense = World.build("dense-forest")
    def trunks(w):
        return w.objects[w.objects[:, C_KIND] == OBJ_CYLINDER]
    ts, td = trunks(sparse), trunks(dense)
    assert len(td) > 2 * len(ts)
    for w, t in ((sparse, ts), (dense, td)):
        xy = t[:, C_P0 : C_P0 + 2]
        assert np.all(np.hypot(xy[:, 0], xy[:, 1]) >= w.config.clearing_radius_m)
        assert np.all(np.abs(xy) <= w.config.extent_m / 2)
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        assert d.min() >= w.config.tree_min_spacing_m - 1e-9
        r = t[:, C_P0 + 4]
        lo, hi = w.config.trunk_radius_m
        assert np.all((r >= lo) & (r <= hi))


def test_indoor_world_has_boxes_inside_the_room():
    w = World.build("indoor-lab")
    boxes = w.objects[w.objects[:, C_KIND] == OBJ_BOX]
    assert len(boxes) >= 20
    x0, x1, y0, y1, z0, z1 = w.room
    assert np.all(w.bbox_min[:, 0] >= x0 - 1e-9) and np.all(w.bbox_max[:, 0] <= x1 + 1e-9)
    assert np.all(w.bbox_min[:, 1] >= y0 - 1e-9) and np.all(w.bbox_max[:, 1] <= y1 + 1e-9)
    assert np.all(w.bbox_min[:, 2] >= z0 - 1e-9) and np.all(w.bbox_max[:, 2] <= z1 + 1e-9)


def test_is_free():
    w = World.build("sparse-forest")
    trunk = w.objects[w.objects[:, C_KIND] == OBJ_CYLINDER][0]
    cx, cy = trunk[C_P0], trunk[C_P0 + 1]
    r = trunk[C_P0 + 4]
    pts = np.array([[0.0, 0.0, 2.0], [cx, cy, 1.0], [cx + r + 0.3, cy, 1.0], [0.0, 0.0, -1.0]])
    free = w.is_free(pts)
    assert free.tolist() == [True, False, True, False]
    assert not w.is_free(pts[2:3], margin_m=0.5)[0]
    room = World.build("indoor-lab")
    assert room.is_free([[0.0, 0.0, 1.5]])[0]
    assert not room.is_free([[0.0, 100.0, 1.5]])[0]


def test_lighting_is_smooth_and_varies():
    w = World.build("sparse-forest")
    t = np.arange(0.0, 20.0, 1e-3)
    gains = np.array([w.lighting(float(s)).gain for s in t[::50]])  # every 50 ms
    fine = np.array([w.lighting(float(s)).gain for s in t[:2000]])  # every ms for 2 s
    assert np.all(gains > 0)
    # bounded per-ms relative change: far below a DVS threshold (0.15 in log units)
    assert np.max(np.abs(np.diff(np.log(fine)))) < 1e-3
    # but it does vary over tens of seconds
    assert gains.max() / gains.min() > 1.01
    sun0 = np.array(w.lighting(0.0).sun_dir)
    sun1 = np.array(w.lighting(100.0).sun_dir)
    assert math.isclose(np.linalg.norm(sun0), 1.0) and not np.allclose(sun0, sun1)
    flat = World.build(load_world("sparse-forest", light_variation=0.0,
                                  sun_azimuth_rate_deg_s=0.0))
    assert flat.lighting(0.0) == flat.lighting(3.3)


def test_textures_are_deterministic_tileable_and_positive():
    a = bake_textures(5)
    b = bake_textures(5)
    assert a.mips.tobytes() == b.mips.tobytes()
    assert a.names == TEXTURE_NAMES
    assert np.all(a.mips > 0) and np.all(np.isfinite(a.mips))
    for name in ("grass", "bark", "leaves", "forest_floor"):
        t = a.level0(name).astype(np.float64)
        assert 0.8 < t.mean() < 1.2
        # tileable: the wrap-around step is no larger than typical neighbour steps
        inner = np.abs(np.diff(t, axis=1)).mean()
        wrap = np.abs(t[:, 0] - t[:, -1]).mean()
        assert wrap < 2.0 * inner


def test_euler_conventions():
    r0 = camera_rotation(0.0, 0.0)
    # level, looking north: camera x = east, y = down, z = north
    np.testing.assert_allclose(r0, [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)
    # yaw +90°: turned left, looking west; camera right is north
    r = camera_rotation(math.pi / 2, 0.0)
    np.testing.assert_allclose(r[:, 2], [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r[:, 0], [0, 1, 0], atol=1e-12)
    # pitch +: nose up
    r = camera_rotation(0.0, 0.3)
    assert r[2, 2] == pytest.approx(math.sin(0.3))
    # roll +: right side down
    r = camera_rotation(0.0, 0.0, 0.2)
    assert r[2, 0] == pytest.approx(-math.sin(0.2))
    for angles in ((0.3, -0.2, 0.1), (2.0, 0.5, -0.4)):
        m = camera_rotation(*angles)
        np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-12)
        assert np.linalg.det(m) == pytest.approx(1.0)
    # the body frame: x right, y forward, z up
    np.testing.assert_allclose(body_rotation(0.0), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(body_rotation(math.pi / 2)[:, 1], [-1, 0, 0], atol=1e-12)
