# Fig. 11A: epoch duration 1-40 ms.
name: epoch
sources:
  sim: {worlds: [sparse-forest, dense-forest], seeds: [0, 1, 2], seconds: 3.0, size: [320, 240],
        trajectory: zigzag, prey_distance_m: 5.0}
  videos: {root: ../shared/data/drone-videos, classes: [drone], split: val, max_videos: 3,
           max_frames: 150}
grid:
  epoch_ms: [1, 2, 3.78, 5, 10, 20, 40]
fixed: {hist_bin: 10, radius_px: 50, fusion: {anchor_radius_px: 40, snn_radius_px: 40}}
