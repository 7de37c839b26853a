# The paper's dense forest: many trunks and conifer/deciduous crowns at every depth,
# dark forest floor, little sky. Fields: spikefuse.sim.world.WorldConfig.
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
trunk_colour: [0.18, 0.14, 0.10]
leaf_colour: [0.08, 0.16, 0.06]
bush_count: 150
ground_texture: forest_floor
ground_texture_scale_m: 2.5
ground_colour: [0.16, 0.13, 0.08]
sky_horizon_colour: [0.78, 0.83, 0.90]
sky_zenith_colour: [0.35, 0.50, 0.80]
cloud_contrast: 0.4
haze_distance_m: 150.0
light_intensity: 0.9
light_variation: 0.1
light_variation_hz: [0.02, 0.2]
sun_elevation_deg: 55.0
sun_azimuth_deg: 120.0
sun_azimuth_rate_deg_s: 0.05
ambient: 0.4
