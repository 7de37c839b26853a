# Section 3.3.3 on the real drone videos held out from the detector's training (its val split):
# the fused system against CNN-only with the shipped detector at its measured latency and at
# fixed latencies (the host's varies: 126 ms on 2026-12-14, 175-225 ms on 2026-12-17), and
# Algorithm 2's consistency radius. Static camera: zero self-velocity. A CNN run that finds no
# drone resets the suspicion (FusionConfig.miss_resets_suspicion, the paper's Fig. 4D); with
# `miss_resets_suspicion: false` (the pseudo-code, FusionConfig's default) the SNN's own
# consistency keeps releasing it between CNN results.
# python eval/dse.py --config configs/dse/fusion_videos.yaml --out out/dse/fusion_videos
name: fusion_videos
sources:
  videos: {root: ../shared/data/drone-videos, classes: [drone], split: val, max_videos: 8,
           max_frames: 150}
grid:
  detector: [default]
  cnn_latency_ms: [measured, 126, 175, 225]   # this host's, and three fixed latencies (ms)
  anchor_radius_px: [40, 122]
fixed: {hist_bin: 10, radius_px: 50, fusion: {snn_radius_px: 40, miss_resets_suspicion: true}}
