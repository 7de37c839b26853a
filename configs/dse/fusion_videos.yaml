# Section 3.3.3 on the real drone videos held out from the detector's training (its val split):
# the fused system against CNN-only with the shipped detector at its measured latency, and
# Algorithm 2's consistency radius. Static camera: zero self-velocity.
# python eval/dse.py --config configs/dse/fusion_videos.yaml --out out/dse/fusion_videos
name: fusion_videos
sources:
  videos: {root: ../shared/data/drone-videos, classes: [drone], split: val, max_videos: 8,
           max_frames: 150}
grid:
  detector: [default]
  cnn_latency_ms: [measured]
  anchor_radius_px: [20, 40, 122]
fixed: {hist_bin: 10, radius_px: 50, fusion: {snn_radius_px: 40}}
