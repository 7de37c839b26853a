# The paper's sparse forest: scattered deciduous trees over grass, open sky between crowns.
# Fields: spikefuse.sim.world.WorldConfig. Override any of them with load_world(name, **kw).
kind: forest
seed: 0
extent_m: 160.0
clearing_radius_m: 6.0
tree_density_per_m2: 0.006      # ~150 trees
tree_min_spacing_m: 3.0
trunk_radius_m: [0.12, 0.35]
trunk_height_m: [8.0, 16.0]
canopy: sphere
canopy_radius_m: [1.8, 3.2]
canopy_aspect: [0.8, 1.3]
trunk_colour: [0.22, 0.17, 0.12]
leaf_colour: [0.12, 0.22, 0.08]
bush_count: 40
ground_texture: grass
ground_texture_scale_m: 3.0
ground_colour: [0.18, 0.24, 0.10]
sky_horizon_colour: [0.80, 0.85, 0.92]
sky_zenith_colour: [0.35, 0.50, 0.80]
cloud_contrast: 0.5
haze_distance_m: 400.0
light_intensity: 0.9
light_variation: 0.1
light_variation_hz: [0.02, 0.2]
sun_elevation_deg: 50.0
sun_azimuth_deg: 30.0
sun_azimuth_rate_deg_s: 0.05
ambient: 0.45
