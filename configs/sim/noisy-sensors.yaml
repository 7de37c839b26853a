# Realistic sensor noise on top of any preset: DVS background activity and hot pixels, a noisy
# depth camera with holes and a 20 m range, and the paper's 10 % self-velocity noise.
dvs:
  noise_rate_hz: 0.5
  hot_pixel_fraction: 0.0005
  hot_pixel_rate_hz: 100.0
depth:
  noise_rel: 0.02
  hole_fraction: 0.05
  hole_size_px: 6
  max_range_m: 20.0
self_velocity_noise_percent: 10.0
self_velocity_noise: uniform
