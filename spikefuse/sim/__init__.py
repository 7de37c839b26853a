"""The synthetic predator–prey world: geometry, worlds, the prey drone and the ray caster.

- :mod:`spikefuse.sim.geometry` — frames (world ``x`` east, ``y`` north, ``z`` up; camera ``x``
  right, ``y`` down, ``z`` forward), :class:`Pose`, :func:`camera_rotation`, :func:`project`;
- :mod:`spikefuse.sim.world` — :class:`WorldConfig`, :func:`load_world`, :class:`World`;
- :mod:`spikefuse.sim.drone` — :class:`DroneShape`, :class:`PreyState`,
  :func:`ground_truth_box`;
- :mod:`spikefuse.sim.render` — :class:`Renderer`, :class:`RenderBuffers`.
"""

from spikefuse.sim.drone import (
    DronePose,
    DroneShape,
    PreyState,
    ground_truth_box,
    prey_image_bounds,
    prey_points,
)
from spikefuse.sim.geometry import (
    Pose,
    body_rotation,
    camera_rotation,
    default_intrinsics,
    look_at,
    pixel_ray,
    project,
)
from spikefuse.sim.render import RenderBuffers, Renderer
from spikefuse.sim.world import Lighting, World, WorldConfig, available_worlds, load_world

__all__ = [
    "DronePose",
    "DroneShape",
    "Lighting",
    "Pose",
    "PreyState",
    "RenderBuffers",
    "Renderer",
    "World",
    "WorldConfig",
    "available_worlds",
    "body_rotation",
    "camera_rotation",
    "default_intrinsics",
    "ground_truth_box",
    "load_world",
    "look_at",
    "pixel_ray",
    "prey_image_bounds",
    "prey_points",
    "project",
]
