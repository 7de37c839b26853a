# Fig. 10A-B: span 6-12 in steps of 2, sparse and dense forest and the real drone videos.
# python eval/dse.py --config configs/dse/span.yaml --out out/dse/span --jobs 2
name: span
sources:
  sim: {worlds: [sparse-forest, dense-forest], seeds: [0, 1, 2], seconds: 3.0, size: [320, 240],
        trajectory: zigzag, prey_distance_m: 5.0}
  videos: {root: ../shared/data/drone-videos, classes: [drone], split: val, max_videos: 3,
           max_frames: 150}
grid:
  span: [6, 8, 10, 12]
fixed: {hist_bin: 10, radius_px: 50, fusion: {anchor_radius_px: 40, snn_radius_px: 40}}
