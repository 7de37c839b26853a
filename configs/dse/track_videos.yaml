# `spikefuse track VIDEO --labels CSV` at its defaults, on the real drone videos held out from
# the detector's training (its val split): the filter's `rules` preset (the default) against
# the `paper` preset, with the track command's fusion settings — a CNN miss resets the
# suspicion (FusionConfig.miss_resets_suspicion, the paper's Fig. 4D), SNN and anchor radii
# 40 px — at the measured latency and at fixed ones. Static camera: zero self-velocity.
# python eval/dse.py --config configs/dse/track_videos.yaml --out out/dse/track_videos
name: track_videos
sources:
  videos: {root: ../shared/data/drone-videos, classes: [drone], split: val, max_videos: 8,
           max_frames: 150}
grid:
  detector: [default]
  cnn_latency_ms: [measured, 126, 225]
fixed: {filter_preset: rules, hist_bin: 10, radius_px: 50,
        fusion: {anchor_radius_px: 40, snn_radius_px: 40, miss_resets_suspicion: true}}
