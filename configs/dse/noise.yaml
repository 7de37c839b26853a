# Fig. 10C-D: self-velocity noise V·(1 ± n/100), 0-50 %, in sparse and dense forest (the real
# videos come from a static camera: no self-velocity to perturb, so they are left out).
name: noise
sources:
  sim: {worlds: [sparse-forest, dense-forest], seeds: [0, 1, 2], seconds: 3.0, size: [320, 240],
        trajectory: zigzag, prey_distance_m: 5.0}
grid:
  velocity_noise_percent: [0, 10, 20, 30, 40, 50]
fixed: {hist_bin: 10, radius_px: 50, fusion: {anchor_radius_px: 40, snn_radius_px: 40}}
