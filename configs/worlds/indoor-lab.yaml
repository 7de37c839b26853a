# Indoor lab: a brick-walled hall with shelves, posters, pillars and boxes at many depths,
# lit from above. Fields: spikefuse.sim.world.WorldConfig.
kind: indoor
seed: 0
room_size_m: [24.0, 16.0, 5.0]
clearing_radius_m: 3.0
ground_texture: tiles
ground_texture_scale_m: 2.4
ground_colour: [0.45, 0.45, 0.43]
wall_texture: bricks
wall_texture_scale_m: 3.0
wall_colour: [0.55, 0.42, 0.35]
ceiling_colour: [0.75, 0.75, 0.75]
shelf_count: 10
poster_count: 12
pillar_count: 4
clutter_count: 25
clutter_size_m: [0.4, 1.4]
haze_distance_m: .inf
cloud_contrast: 0.0
sky_horizon_colour: [0.5, 0.5, 0.5]
sky_zenith_colour: [0.5, 0.5, 0.5]
light_intensity: 1.0
light_variation: 0.05
light_variation_hz: [0.02, 0.1]
sun_elevation_deg: 70.0      # the key light from the ceiling
sun_azimuth_deg: 20.0
sun_azimuth_rate_deg_s: 0.0
ambient: 0.6
flicker_hz: 0.0              # set e.g. 100 Hz with flicker_depth 0.1 for mains flicker
flicker_depth: 0.0
