# The paper's dense forest: many trunks and conifer/deciduous crowns at every depth, dense
# undergrowth, a textured forest floor, little sky. What makes it cluttered for a DVS is
# contrast, not darkness: sunlit bark beside shaded bark (low ambient), trunks of varied
# colour (birch-pale to near-black) one behind another, bushes everywhere, and a haze long
# enough that trunks 20-60 m away keep their edges. Measured (prey-free, constant yaw
# 0.2-1 rad/s, seeds 0-1): 1.35-1.51x the sparse forest's event rate at 160x120, 1.65x at
# 320x240, 2.2x at 640x480.
# Fields: spikefuse.sim.world.WorldConfig.
kind: forest
seed: 0
extent_m: 120.0
clearing_radius_m: 4.0
tree_density_per_m2: 0.07       # ~1000 trees
tree_min_spacing_m: 1.6
trunk_radius_m: [0.10, 0.40]
trunk_height_m: [10.0, 22.0]
canopy: mixed
canopy_radius_m: [1.5, 3.0]
canopy_aspect: [0.9, 1.4]
trunk_colour: [0.30, 0.24, 0.17]
leaf_colour: [0.08, 0.16, 0.06]
colour_jitter: 0.45             # trunks and crowns of many shades
bush_count: 600               # undergrowth (1200 adds little and costs 1.4x the render time)
ground_texture: forest_floor
ground_texture_scale_m: 2.5
ground_colour: [0.16, 0.13, 0.08]
sky_horizon_colour: [0.78, 0.83, 0.90]
sky_zenith_colour: [0.35, 0.50, 0.80]
cloud_contrast: 0.4
haze_distance_m: 500.0
light_intensity: 1.0
light_variation: 0.1
light_variation_hz: [0.02, 0.2]
sun_elevation_deg: 55.0
sun_azimuth_deg: 120.0
sun_azimuth_rate_deg_s: 0.05
ambient: 0.25                  # strong sun/shade contrast on trunks and bushes
