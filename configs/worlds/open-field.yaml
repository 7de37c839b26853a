# Open field: grass under a wide sky, a tree line 70–110 m away on every side — what a camera
# filming a drone from the ground sees. Fields: spikefuse.sim.world.WorldConfig.
kind: field
seed: 0
extent_m: 100.0
clearing_radius_m: 10.0
tree_density_per_m2: 0.0
tree_line_radius_m: [70.0, 110.0]
tree_line_count: 700
tree_min_spacing_m: 2.0
trunk_radius_m: [0.2, 0.5]
trunk_height_m: [10.0, 20.0]
canopy: mixed
canopy_radius_m: [2.5, 4.5]
canopy_aspect: [0.8, 1.2]
trunk_colour: [0.22, 0.17, 0.12]
leaf_colour: [0.10, 0.20, 0.07]
bush_count: 25
ground_texture: grass
ground_texture_scale_m: 3.0
ground_colour: [0.20, 0.27, 0.10]
sky_horizon_colour: [0.82, 0.86, 0.92]
sky_zenith_colour: [0.38, 0.52, 0.82]
cloud_contrast: 0.6
haze_distance_m: 600.0
light_intensity: 0.9
light_variation: 0.12
light_variation_hz: [0.02, 0.2]
sun_elevation_deg: 40.0
sun_azimuth_deg: 200.0
sun_azimuth_rate_deg_s: 0.05
ambient: 0.45
