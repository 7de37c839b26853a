# Fig. 10C-D: self-velocity noise V·(1 ± n/100), 0-50 %, in sparse and dense forest (the real
# videos come from a static camera: no self-velocity to perturb, so they are left out).
# python eval/dse.py --config configs/dse/noise.yaml --out out/dse/noise --jobs 2
# Sim scenario (as eval/finetune_filter.py): a fast evasive prey (0.5 m drone, zigzag at 6 m/s,
# 2 m ahead) while the predator sweeps its yaw (0.5 rad/s, the sim's default). The scene then
# sweeps < 0.5 px per 3.78 ms epoch at 320x240, so the velocity bins are 13.2 px/s wide
# (0.05 px per 3.78 ms epoch, scaled with the epoch): with the default 1 px per epoch every
# epoch falls in bin 0, where V[0] = 0 and the self-velocity input could not act at all.
name: noise
sources:
  sim: {worlds: [sparse-forest, dense-forest], seeds: [0, 1, 2], seconds: 3.0, size: [320, 240],
        trajectory: {kind: zigzag, speed_m_s: 6.0, start_distance_m: 2.0, zigzag_angle_deg: 80.0,
                     cone_deg: 10.0, start_elevation_deg: 5.0, start_spread_deg: 10.0}}
grid:
  velocity_noise_percent: [0, 10, 20, 30, 40, 50]
fixed: {hist_bin: 10, velocity_bin_px_s: 13.2, radius_px: 50,
        fusion: {anchor_radius_px: 40, snn_radius_px: 40}}
