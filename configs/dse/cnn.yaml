# Fig. 11B-C: the CNN — detector checkpoints (add your trained ones) and latencies. "default" is
# the shipped detector; "measured" its latency on this host.
name: cnn
sources:
  videos: {root: ../shared/data/drone-videos, classes: [drone], split: val, max_videos: 3,
           max_frames: 150}
  sim: {worlds: [sparse-forest, dense-forest], seeds: [0, 1, 2], seconds: 3.0, size: [320, 240],
        trajectory: zigzag, prey_distance_m: 5.0}
grid:
  detector: [default]
  cnn_latency_ms: [measured, 30, 100, 300, 1000]
fixed: {hist_bin: 10, radius_px: 50, fusion: {anchor_radius_px: 40, snn_radius_px: 40}}
