"""Static synthetic worlds: configuration, deterministic construction, lighting.

A world is a flat ground (``z = 0``) or a room, plus static textured primitives the ray caster
intersects exactly: vertical cylinders (trunks, pillars), vertical spheroids (round canopies,
bushes), vertical cones (conifer canopies) and axis-aligned boxes (clutter, shelves, posters).
World frame: ``x`` east, ``y`` north, ``z`` up, metres (see :mod:`spikefuse.sim.geometry`).

Kinds:

- ``forest`` — trees scattered uniformly (with a minimum spacing) over a square of side
  ``extent_m`` centred on the origin, none within ``clearing_radius_m`` of the origin so a
  predator can start there; trunks with spheroid or cone canopies (or none: tall poles).
- ``field`` — open ground under the sky with a tree line on a ring ``tree_line_radius_m`` away
  (what a camera filming a drone from the ground sees) and a few bushes.
- ``indoor`` — a room (floor, ceiling, four textured walls) with shelves along the walls,
  posters, pillars and boxes at many depths.

Lighting (:meth:`World.lighting`) is a smooth function of time: a global gain
``light_intensity·(1 + light_variation·s(t))`` with ``s`` a sum of a few slow sinusoids
(frequencies in ``light_variation_hz``, seeded phases, ``|s| ≤ 1``) — passing clouds —, and a
sun whose azimuth drifts at ``sun_azimuth_rate_deg_s``. Optional mains flicker
(``flicker_hz``, ``flicker_depth``) models artificial light (off by default). Shading is
Lambertian: ``albedo·texture·(ambient + (1 − ambient)·max(0, n·sun))·gain``, then a haze that
fades distant surfaces towards the horizon colour (``haze_distance_m``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from spikefuse.sim.textures import TextureBank, bake_textures, texture_index

# ---- object table layout (float64 rows) ------------------------------------------------------
OBJ_CYLINDER = 0
OBJ_SPHEROID = 1
OBJ_CONE = 2
OBJ_BOX = 3
OBJ_KIND_NAMES = ("cylinder", "spheroid", "cone", "box")

C_KIND, C_TEX, C_R, C_G, C_B, C_LUMA, C_SU, C_SV = range(8)
"""Columns: kind, texture index, linear RGB albedo, its luma, texture repeat (m) along u, v."""
C_P0 = 8
"""Geometry columns from ``C_P0``: cylinder ``cx, cy, z0, z1, r``; spheroid ``cx, cy, cz, r,
rz``; cone ``cx, cy, z_base, z_apex, r_base``; box ``x0, y0, z0, x1, y1, z1``."""
OBJ_COLUMNS = 16

# ---- background surfaces (float64 rows) -------------------------------------------------------
BG_GROUND, BG_CEILING, BG_WEST, BG_EAST, BG_SOUTH, BG_NORTH = range(6)
S_TEX, S_R, S_G, S_B, S_LUMA, S_SCALE = range(6)
BG_OUTDOOR = 0
BG_ROOM = 1

LUMA = np.array([0.299, 0.587, 0.114])
"""RGB → luminance weights (BT.601, as :func:`spikefuse.events.emulate.to_gray`)."""

WORLD_KINDS = ("forest", "field", "indoor")
CANOPIES = ("sphere", "cone", "mixed", "none")


def _pair(v, name) -> tuple[float, float]:
    t = tuple(float(x) for x in (v if isinstance(v, list | tuple) else (v, v)))
    if len(t) != 2 or not all(math.isfinite(x) for x in t) or t[0] > t[1]:
        raise ValueError(f"WorldConfig.{name} must be a range (min, max) with min ≤ max; got {v!r}")
    return t


def _rgb(v, name) -> tuple[float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 3 or not all(0.0 <= x <= 1.0 for x in t):
        raise ValueError(f"WorldConfig.{name} must be 3 linear values in [0, 1]; got {v!r}")
    return t


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines a world; :meth:`World.build` turns it into geometry.

    Ranges ``(min, max)`` are drawn uniformly per object. Colours are linear RGB albedos.

    Attributes:
        name: a label (the YAML file's stem when loaded).
        kind: ``"forest"``, ``"field"`` or ``"indoor"``.
        seed: default seed of :meth:`World.build`.
        extent_m: side of the square (centred on the origin) trees/boxes are scattered over.
        clearing_radius_m: no obstacle within this horizontal radius of the origin.
        tree_density_per_m2: trees per m² over the square (forest), minus the clearing.
        tree_min_spacing_m: minimum distance between trunk axes.
        trunk_radius_m, trunk_height_m: trunk ranges, m.
        canopy: ``"sphere"`` (spheroids), ``"cone"`` (conifers), ``"mixed"`` or ``"none"``.
        canopy_radius_m: canopy horizontal radius range, m.
        canopy_aspect: canopy vertical/horizontal size ratio range.
        trunk_colour, leaf_colour: base albedos (varied ±``colour_jitter`` per object).
        colour_jitter: relative per-object colour variation.
        tree_line_radius_m: (field) ring of the tree line, m.
        tree_line_count: (field) trees in the tree line.
        bush_count: (field, forest) bushes (small spheroids) scattered over the square.
        ground_texture: texture name of the ground (or floor).
        ground_texture_scale_m: one repeat of the ground (or floor) texture, m.
        ground_colour: ground albedo.
        sky_horizon_colour, sky_zenith_colour: sky radiance (linear, before the light gain).
        cloud_contrast: relative contrast of the cloud texture (0 = clear sky).
        cloud_height_m, cloud_scale_m: cloud layer height and texture repeat, m.
        haze_distance_m: e-folding distance of the haze, m (``inf`` = none).
        room_size_m: (indoor) room size east, north, up, m (centred on the origin in x, y).
        wall_texture, wall_texture_scale_m, wall_colour: (indoor) walls.
        ceiling_colour: (indoor) ceiling albedo.
        clutter_count: (indoor) boxes on the floor.
        clutter_size_m: (indoor) box side range, m.
        shelf_count: (indoor) shelves against the walls.
        pillar_count: (indoor) cylindrical pillars.
        poster_count: (indoor) posters on the walls.
        light_intensity: global gain (1 = albedo 1 under full sun is white).
        light_variation: relative amplitude of the slow gain variation (0 = constant).
        light_variation_hz: frequency range of its sinusoids, Hz.
        sun_elevation_deg, sun_azimuth_deg: sun direction at t = 0 (azimuth from north towards
            west, counter-clockwise like the yaw).
        sun_azimuth_rate_deg_s: drift of the sun azimuth, °/s.
        ambient: ambient fraction of the light in [0, 1].
        flicker_hz, flicker_depth: artificial-light flicker (relative depth; 0 = none).
    """

    name: str = "custom"
    kind: str = "forest"
    seed: int = 0
    extent_m: float = 140.0
    clearing_radius_m: float = 5.0
    tree_density_per_m2: float = 0.02
    tree_min_spacing_m: float = 1.5
    trunk_radius_m: tuple[float, float] = (0.12, 0.35)
    trunk_height_m: tuple[float, float] = (8.0, 16.0)
    canopy: str = "sphere"
    canopy_radius_m: tuple[float, float] = (1.5, 3.0)
    canopy_aspect: tuple[float, float] = (0.8, 1.3)
    trunk_colour: tuple[float, float, float] = (0.22, 0.17, 0.12)
    leaf_colour: tuple[float, float, float] = (0.12, 0.22, 0.08)
    colour_jitter: float = 0.2
    tree_line_radius_m: tuple[float, float] = (70.0, 110.0)
    tree_line_count: int = 0
    bush_count: int = 0
    ground_texture: str = "grass"
    ground_texture_scale_m: float = 3.0
    ground_colour: tuple[float, float, float] = (0.18, 0.24, 0.10)
    sky_horizon_colour: tuple[float, float, float] = (0.80, 0.85, 0.92)
    sky_zenith_colour: tuple[float, float, float] = (0.35, 0.50, 0.80)
    cloud_contrast: float = 0.5
    cloud_height_m: float = 800.0
    cloud_scale_m: float = 1500.0
    haze_distance_m: float = 400.0
    room_size_m: tuple[float, float, float] = (24.0, 16.0, 5.0)
    wall_texture: str = "bricks"
    wall_texture_scale_m: float = 3.0
    wall_colour: tuple[float, float, float] = (0.55, 0.50, 0.45)
    ceiling_colour: tuple[float, float, float] = (0.7, 0.7, 0.7)
    clutter_count: int = 0
    clutter_size_m: tuple[float, float] = (0.3, 1.2)
    shelf_count: int = 0
    pillar_count: int = 0
    poster_count: int = 0
    light_intensity: float = 0.9
    light_variation: float = 0.1
    light_variation_hz: tuple[float, float] = (0.02, 0.2)
    sun_elevation_deg: float = 45.0
    sun_azimuth_deg: float = 30.0
    sun_azimuth_rate_deg_s: float = 0.05
    ambient: float = 0.45
    flicker_hz: float = 0.0
    flicker_depth: float = 0.0

    def __post_init__(self):
        if self.kind not in WORLD_KINDS:
            raise ValueError(f"WorldConfig.kind must be one of {WORLD_KINDS}; got {self.kind!r}")
        if self.canopy not in CANOPIES:
            raise ValueError(f"WorldConfig.canopy must be one of {CANOPIES}; got {self.canopy!r}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type == "tuple[float, float]":
                object.__setattr__(self, f.name, _pair(v, f.name))
            elif f.type == "tuple[float, float, float]":
                if f.name.endswith("colour"):
                    object.__setattr__(self, f.name, _rgb(v, f.name))
                else:
                    t = tuple(float(x) for x in v)
                    if len(t) != 3 or not all(x > 0 for x in t):
                        raise ValueError(f"WorldConfig.{f.name} must be 3 positive numbers")
                    object.__setattr__(self, f.name, t)
            elif f.type == "float":
                v = float(v)
                if math.isnan(v):
                    raise ValueError(f"WorldConfig.{f.name} is NaN")
                object.__setattr__(self, f.name, v)
            elif f.type == "int":
                if int(v) != v or int(v) < 0:
                    raise ValueError(f"WorldConfig.{f.name} must be a non-negative integer")
                object.__setattr__(self, f.name, int(v))
        for name in ("extent_m", "ground_texture_scale_m", "wall_texture_scale_m",
                     "cloud_height_m", "cloud_scale_m", "haze_distance_m", "light_intensity"):
            if not getattr(self, name) > 0:
                raise ValueError(f"WorldConfig.{name} must be > 0; got {getattr(self, name)}")
        if not 0 <= self.ambient <= 1:
            raise ValueError(f"WorldConfig.ambient must be in [0, 1]; got {self.ambient}")
        if not 0 <= self.light_variation < 1 or not 0 <= self.flicker_depth < 1:
            raise ValueError("light_variation and flicker_depth must be in [0, 1)")
        if self.tree_density_per_m2 < 0 or self.clearing_radius_m < 0:
            raise ValueError("tree_density_per_m2 and clearing_radius_m must be ≥ 0")
        texture_index(self.ground_texture)
        texture_index(self.wall_texture)


def worlds_dir() -> Path:
    """The folder of the shipped world configs (``configs/worlds``), found from this file."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        cand = parent / "configs" / "worlds"
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"no configs/worlds folder above {here}")


def available_worlds() -> list[str]:
    """Names of the shipped worlds."""
    try:
        return sorted(p.stem for p in worlds_dir().glob("*.yaml"))
    except FileNotFoundError:
        return []


def load_world(name_or_path: str | Path, **overrides: Any) -> WorldConfig:
    """Loads a world config by name (``configs/worlds/<name>.yaml``) or from a YAML file.

    Args:
        name_or_path: a shipped world's name (see :func:`available_worlds`) or a path.
        **overrides: fields to replace (e.g. ``tree_density_per_m2=0.05``).

    Returns:
        The :class:`WorldConfig`.

    Raises:
        ValueError: on an unknown world, unknown keys or invalid values.
    """
    path = Path(name_or_path)
    if not (path.suffix in (".yaml", ".yml") or path.is_file()):
        try:
            path = worlds_dir() / f"{name_or_path}.yaml"
        except FileNotFoundError as e:
            raise ValueError(str(e)) from None
        if not path.is_file():
            raise ValueError(
                f"unknown world {name_or_path!r}; known: {', '.join(available_worlds())}"
            )
    if not path.is_file():
        raise ValueError(f"world config {path} does not exist")
    with open(path) as fh:
        data = yaml.safe_load(fh) or {}
    if not isinstance(data, dict):
        raise ValueError(f"world config {path} must be a mapping")
    data.setdefault("name", path.stem)
    data.update(overrides)
    known = {f.name for f in dataclasses.fields(WorldConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown world config keys {unknown} (in {path} or overrides)")
    return WorldConfig(**data)


@dataclass(frozen=True)
class Lighting:
    """The light at one instant.

    Attributes:
        gain: global light gain (multiplies every radiance).
        sun_dir: unit vector towards the sun (world frame), ``(3,)``.
        ambient: ambient fraction.
    """

    gain: float
    sun_dir: tuple[float, float, float]
    ambient: float


@dataclass(frozen=True, eq=False)
class World:
    """A built world: geometry tables, textures and lighting parameters (treat as read-only).

    Attributes:
        config: what it was built from.
        seed: the seed used.
        objects: float64 ``(N, OBJ_COLUMNS)`` object table (layout: the ``C_*`` constants).
        bbox_min, bbox_max: float64 ``(N, 3)`` world AABBs of the objects, m.
        background: float64 ``(6, 6)`` ground/floor, ceiling and wall surfaces (``S_*`` columns).
        background_kind: :data:`BG_OUTDOOR` or :data:`BG_ROOM`.
        room: float64 ``(6,)`` room bounds ``x0, x1, y0, y1, z0, z1`` (m; unused outdoors).
        sky: float64 ``(10,)``: horizon RGB, zenith RGB, cloud contrast, height m, repeat m,
            cloud texture index.
        textures: the baked :class:`~spikefuse.sim.textures.TextureBank`.
        light_freqs_hz, light_phases, light_weights: the gain variation's sinusoids ``(K,)``.
    """

    config: WorldConfig
    seed: int
    objects: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    background: np.ndarray
    background_kind: int
    room: np.ndarray
    sky: np.ndarray
    textures: TextureBank
    light_freqs_hz: np.ndarray
    light_phases: np.ndarray
    light_weights: np.ndarray

    @classmethod
    def build(cls, config: WorldConfig | str, seed: int | None = None) -> World:
        """Builds the static geometry deterministically from ``seed``.

        Args:
            config: a :class:`WorldConfig` or a world name/path for :func:`load_world`.
            seed: the seed (default ``config.seed``); the same seed gives the same world.

        Returns:
            The :class:`World`.
        """
        if not isinstance(config, WorldConfig):
            config = load_world(config)
        seed = config.seed if seed is None else int(seed)
        ss = np.random.SeedSequence([seed, 0x5EED])
        s_layout, s_tex, s_light = ss.spawn(3)
        rng = np.random.default_rng(s_layout)
        objects: list[list[float]] = []
        if config.kind == "forest":
            _forest(config, rng, objects)
        elif config.kind == "field":
            _field(config, rng, objects)
        else:
            _indoor(config, rng, objects)
        if config.kind in ("forest", "field") and config.bush_count:
            _bushes(config, rng, objects)
        table = np.zeros((len(objects), OBJ_COLUMNS))
        for i, row in enumerate(objects):
            table[i, : len(row)] = row
        table[:, C_LUMA] = table[:, C_R : C_B + 1] @ LUMA
        bmin, bmax = _aabbs(table)
        background, kind, room = _background(config)
        sky = np.array([*config.sky_horizon_colour, *config.sky_zenith_colour,
                        config.cloud_contrast, config.cloud_height_m, config.cloud_scale_m,
                        texture_index("clouds")], dtype=np.float64)
        lrng = np.random.default_rng(s_light)
        k = 3
        lo, hi = config.light_variation_hz
        freqs = np.exp(lrng.uniform(math.log(max(lo, 1e-6)), math.log(max(hi, 1e-6)), size=k))
        phases = lrng.uniform(0, 2 * math.pi, size=k)
        weights = lrng.uniform(0.5, 1.0, size=k)
        weights /= weights.sum()
        bank = bake_textures(int(s_tex.generate_state(1)[0]))
        for arr in (table, bmin, bmax, background, room, sky, freqs, phases, weights):
            arr.flags.writeable = False
        return cls(config, seed, table, bmin, bmax, background, kind, room, sky, bank, freqs,
                   phases, weights)

    @property
    def num_objects(self) -> int:
        return int(self.objects.shape[0])

    def lighting(self, t_s: float) -> Lighting:
        """The light at time ``t_s`` (s): gain, sun direction, ambient (see the module doc).

        The relative gain changes at most ``light_variation·2π·max(f)`` per second (plus the
        flicker when enabled), so slow variations never make a global flash of events.
        """
        c = self.config
        s = float(np.sum(self.light_weights * np.sin(
            2 * np.pi * self.light_freqs_hz * t_s + self.light_phases)))
        gain = c.light_intensity * (1.0 + c.light_variation * s)
        if c.flicker_depth > 0 and c.flicker_hz > 0:
            gain *= 1.0 + c.flicker_depth * math.sin(2 * math.pi * c.flicker_hz * t_s)
        az = math.radians(c.sun_azimuth_deg + c.sun_azimuth_rate_deg_s * t_s)
        el = math.radians(c.sun_elevation_deg)
        sun = (-math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el))
        return Lighting(gain, sun, c.ambient)

    def is_free(self, points, margin_m: float = 0.0) -> np.ndarray:
        """Whether points are in free space (not within ``margin_m`` of any obstacle, above the
        ground, inside the room indoors).

        Args:
            points: ``(N, 3)`` world points, m.
            margin_m: clearance, m.

        Returns:
            bool ``(N,)``.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        m = float(margin_m)
        free = p[:, 2] > m
        if self.background_kind == BG_ROOM:
            x0, x1, y0, y1, _, z1 = self.room
            free &= (p[:, 0] > x0 + m) & (p[:, 0] < x1 - m) & (p[:, 1] > y0 + m)
            free &= (p[:, 1] < y1 - m) & (p[:, 2] < z1 - m)
        inflated_min = self.bbox_min - m
        inflated_max = self.bbox_max + m
        cand = np.nonzero(
            np.all((p[:, None, :] >= inflated_min[None]) & (p[:, None, :] <= inflated_max[None]),
                   axis=2)
        )
        for i, j in zip(*cand, strict=True):
            if free[i] and _inside(self.objects[j], p[i], m):
                free[i] = False
        return free


def _inside(row, p, m) -> bool:
    kind = int(row[C_KIND])
    g = row[C_P0:]
    if kind == OBJ_CYLINDER:
        return math.hypot(p[0] - g[0], p[1] - g[1]) <= g[4] + m and g[2] - m <= p[2] <= g[3] + m
    if kind == OBJ_SPHEROID:
        d = np.array([p[0] - g[0], p[1] - g[1], p[2] - g[2]])
        return (d[0] ** 2 + d[1] ** 2) / (g[3] + m) ** 2 + d[2] ** 2 / (g[4] + m) ** 2 <= 1
    if kind == OBJ_CONE:
        if not g[2] - m <= p[2] <= g[3] + m:
            return False
        r = g[4] * (g[3] - min(max(p[2], g[2]), g[3])) / max(g[3] - g[2], 1e-9)
        return math.hypot(p[0] - g[0], p[1] - g[1]) <= r + m
    return bool(np.all(p >= g[0:3] - m) and np.all(p <= g[3:6] + m))


def _jitter(rng, colour, amount):
    c = np.asarray(colour) * rng.uniform(1 - amount, 1 + amount) * rng.uniform(
        1 - amount / 2, 1 + amount / 2, size=3)
    return list(np.clip(c, 0.005, 1.0))


def _place(rng, n, half, clearing, spacing, max_tries=30):
    """Dart throwing in ``[-half, half]²`` outside the clearing with a minimum spacing."""
    cell = max(spacing, 1e-3)
    grid: dict[tuple[int, int], list[int]] = {}
    pts: list[tuple[float, float]] = []
    for _ in range(n):
        for _try in range(max_tries):
            x, y = rng.uniform(-half, half, size=2)
            if x * x + y * y < clearing * clearing:
                continue
            gx, gy = int(math.floor(x / cell)), int(math.floor(y / cell))
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for k in grid.get((gx + dx, gy + dy), ()):
                        if (pts[k][0] - x) ** 2 + (pts[k][1] - y) ** 2 < spacing * spacing:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                grid.setdefault((gx, gy), []).append(len(pts))
                pts.append((float(x), float(y)))
                break
    return pts


def _tree(config, rng, x, y, objects, height_scale=1.0):
    tex_bark = texture_index("bark")
    r = rng.uniform(*config.trunk_radius_m)
    h = rng.uniform(*config.trunk_height_m) * height_scale
    canopy = config.canopy
    if canopy == "mixed":
        canopy = "sphere" if rng.random() < 0.5 else "cone"
    circumference = 2 * math.pi * r
    # bark: about one texture repeat per 0.8 m around (whole repeats so it tiles)
    repeats_u = max(1, round(circumference / 0.8))
    su = circumference / repeats_u
    trunk_top = h
    if canopy == "sphere":
        cr = rng.uniform(*config.canopy_radius_m)
        rz = cr * rng.uniform(*config.canopy_aspect)
        cz = h - 0.3 * rz
        trunk_top = cz  # trunk ends inside the canopy
        objects.append([OBJ_CYLINDER, tex_bark, *_jitter(rng, config.trunk_colour,
                        config.colour_jitter), 0, su, 2.0, x, y, 0.0, trunk_top, r])
        objects.append([OBJ_SPHEROID, texture_index("leaves"), *_jitter(
            rng, config.leaf_colour, config.colour_jitter), 0, 2.5, 2.5, x, y, cz, cr, rz])
    elif canopy == "cone":
        cr = rng.uniform(*config.canopy_radius_m)
        height = 2 * cr * rng.uniform(*config.canopy_aspect) * 1.4
        z_base = max(h - height, 0.25 * h)
        z_apex = z_base + height
        trunk_top = z_base + 0.5 * (z_apex - z_base)
        objects.append([OBJ_CYLINDER, tex_bark, *_jitter(rng, config.trunk_colour,
                        config.colour_jitter), 0, su, 2.0, x, y, 0.0, trunk_top, r])
        objects.append([OBJ_CONE, texture_index("needles"), *_jitter(
            rng, config.leaf_colour, config.colour_jitter), 0, 2.0, 2.0, x, y, z_base, z_apex,
            cr])
    else:
        objects.append([OBJ_CYLINDER, tex_bark, *_jitter(rng, config.trunk_colour,
                        config.colour_jitter), 0, su, 2.0, x, y, 0.0, trunk_top, r])


def _forest(config, rng, objects):
    half = config.extent_m / 2
    area = config.extent_m**2 - math.pi * config.clearing_radius_m**2
    n = int(round(config.tree_density_per_m2 * max(area, 0.0)))
    for x, y in _place(rng, n, half, config.clearing_radius_m, config.tree_min_spacing_m):
        _tree(config, rng, x, y, objects)


def _field(config, rng, objects):
    r0, r1 = config.tree_line_radius_m
    pts = []
    for _ in range(config.tree_line_count):
        az = rng.uniform(0, 2 * math.pi)
        rad = math.sqrt(rng.uniform(r0 * r0, r1 * r1))
        pts.append((-math.sin(az) * rad, math.cos(az) * rad))
    for x, y in pts:
        _tree(config, rng, x, y, objects)
    if config.tree_density_per_m2 > 0:
        _forest(config, rng, objects)


def _bushes(config, rng, objects):
    half = config.extent_m / 2
    for x, y in _place(rng, config.bush_count, half, config.clearing_radius_m, 1.0):
        r = rng.uniform(0.4, 1.2)
        rz = r * rng.uniform(0.5, 0.9)
        objects.append([OBJ_SPHEROID, texture_index("leaves"), *_jitter(
            rng, config.leaf_colour, config.colour_jitter), 0, 1.5, 1.5, x, y, 0.3 * rz, r, rz])


def _box(objects, tex, colour, lo, hi, su=1.0, sv=1.0):
    objects.append([OBJ_BOX, tex, *colour, 0, su, sv, *lo, *hi])


def _indoor(config, rng, objects):
    sx, sy, sz = config.room_size_m
    x0, x1, y0, y1 = -sx / 2, sx / 2, -sy / 2, sy / 2
    clear = config.clearing_radius_m
    # shelves along the walls: tall thin boxes with planks, stuffed with boxes on them
    for _ in range(config.shelf_count):
        wall = rng.integers(4)
        length = rng.uniform(1.5, 4.0)
        depth = rng.uniform(0.4, 0.7)
        height = rng.uniform(1.6, min(2.6, sz - 0.2))
        if wall < 2:  # west/east walls: shelf runs north–south
            yc = rng.uniform(y0 + length / 2, y1 - length / 2)
            xa = x0 if wall == 0 else x1 - depth
            lo, hi = (xa, yc - length / 2, 0.0), (xa + depth, yc + length / 2, height)
        else:
            xc = rng.uniform(x0 + length / 2, x1 - length / 2)
            ya = y0 if wall == 2 else y1 - depth
            lo, hi = (xc - length / 2, ya, 0.0), (xc + length / 2, ya + depth, height)
        _box(objects, texture_index("planks"), _jitter(rng, (0.45, 0.33, 0.2), 0.2), lo, hi,
             1.2, 1.2)
        # stuff on the shelf front: a few small boxes just proud of it
        n_items = rng.integers(2, 6)
        for _k in range(n_items):
            w = rng.uniform(0.2, 0.5)
            hh = rng.uniform(0.15, 0.4)
            z = rng.choice([0.05, 0.6, 1.2])
            if z + hh > height:
                continue
            if wall < 2:
                c = rng.uniform(lo[1] + w / 2, hi[1] - w / 2)
                xa2 = hi[0] if wall == 0 else lo[0] - 0.12
                ilo, ihi = (xa2, c - w / 2, z), (xa2 + 0.12, c + w / 2, z + hh)
            else:
                c = rng.uniform(lo[0] + w / 2, hi[0] - w / 2)
                ya2 = hi[1] if wall == 2 else lo[1] - 0.12
                ilo, ihi = (c - w / 2, ya2, z), (c + w / 2, ya2 + 0.12, z + hh)
            _box(objects, texture_index("cardboard"), _jitter(rng, (0.5, 0.38, 0.25), 0.4),
                 ilo, ihi, 0.5, 0.5)
    # posters: thin boxes on the walls
    for _ in range(config.poster_count):
        wall = rng.integers(4)
        w = rng.uniform(0.6, 1.6)
        h = rng.uniform(0.6, 1.2)
        z = rng.uniform(0.8, max(sz - h - 0.3, 0.9))
        colour = _jitter(rng, (0.7, 0.7, 0.7), 0.3)
        t = 0.02
        if wall < 2:
            c = rng.uniform(y0 + w, y1 - w)
            xa = x0 if wall == 0 else x1 - t
            _box(objects, texture_index("poster"), colour, (xa, c - w / 2, z),
                 (xa + t, c + w / 2, z + h), w, h)
        else:
            c = rng.uniform(x0 + w, x1 - w)
            ya = y0 if wall == 2 else y1 - t
            _box(objects, texture_index("poster"), colour, (c - w / 2, ya, z),
                 (c + w / 2, ya + t, z + h), w, h)
    for x, y in _place(rng, config.pillar_count, min(sx, sy) / 2 - 1.0, clear, 3.0):
        r = rng.uniform(0.15, 0.35)
        objects.append([OBJ_CYLINDER, texture_index("concrete"), *_jitter(
            rng, (0.6, 0.6, 0.58), 0.1), 0, 2 * math.pi * r, 1.5, x, y, 0.0, sz, r])
    for x, y in _place(rng, config.clutter_count, min(sx, sy) / 2 - 0.8, clear,
                       config.clutter_size_m[1] * 1.2):
        s = rng.uniform(*config.clutter_size_m, size=3)
        s[2] = min(s[2], sz - 0.5)
        tex = texture_index(rng.choice(["cardboard", "planks", "concrete"]))
        lo = (x - s[0] / 2, y - s[1] / 2, 0.0)
        hi = (x + s[0] / 2, y + s[1] / 2, s[2])
        _box(objects, tex, _jitter(rng, (0.45, 0.37, 0.28), 0.4), lo, hi, 0.8, 0.8)
        if rng.random() < 0.35:  # a second box stacked on top
            s2 = s * rng.uniform(0.5, 0.9, size=3)
            if hi[2] + s2[2] < sz - 0.3:
                _box(objects, tex, _jitter(rng, (0.45, 0.37, 0.28), 0.4),
                     (x - s2[0] / 2, y - s2[1] / 2, hi[2]),
                     (x + s2[0] / 2, y + s2[1] / 2, hi[2] + s2[2]), 0.8, 0.8)


def _aabbs(table):
    n = table.shape[0]
    bmin = np.zeros((n, 3))
    bmax = np.zeros((n, 3))
    for i in range(n):
        g = table[i, C_P0:]
        kind = int(table[i, C_KIND])
        if kind == OBJ_CYLINDER:
            bmin[i] = (g[0] - g[4], g[1] - g[4], g[2])
            bmax[i] = (g[0] + g[4], g[1] + g[4], g[3])
        elif kind == OBJ_SPHEROID:
            bmin[i] = (g[0] - g[3], g[1] - g[3], g[2] - g[4])
            bmax[i] = (g[0] + g[3], g[1] + g[3], g[2] + g[4])
        elif kind == OBJ_CONE:
            bmin[i] = (g[0] - g[4], g[1] - g[4], g[2])
            bmax[i] = (g[0] + g[4], g[1] + g[4], g[3])
        else:
            bmin[i] = g[0:3]
            bmax[i] = g[3:6]
    return bmin, bmax


def _background(config):
    bg = np.zeros((6, 6))
    g = config.ground_colour
    bg[BG_GROUND] = (texture_index(config.ground_texture), *g, 0, config.ground_texture_scale_m)
    room = np.zeros(6)
    if config.kind == "indoor":
        sx, sy, sz = config.room_size_m
        room[:] = (-sx / 2, sx / 2, -sy / 2, sy / 2, 0.0, sz)
        bg[BG_CEILING] = (texture_index("tiles"), *config.ceiling_colour, 0, 1.2)
        wt = texture_index(config.wall_texture)
        for k, tint in zip((BG_WEST, BG_EAST, BG_SOUTH, BG_NORTH), (1.0, 0.92, 0.85, 1.08),
                           strict=True):
            c = np.clip(np.asarray(config.wall_colour) * tint, 0, 1)
            bg[k] = (wt, *c, 0, config.wall_texture_scale_m)
        kind = BG_ROOM
    else:
        kind = BG_OUTDOOR
    bg[:, S_LUMA] = bg[:, S_R : S_B + 1] @ LUMA
    return bg, kind, room
