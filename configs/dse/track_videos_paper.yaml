# `spikefuse track VIDEO --labels CSV --preset paper` on the real drone videos held out from
# the detector's training (its val split): the paper's filter tables and the filter's own
# `found`, beside configs/dse/track_videos.yaml (the `rules` preset, the default), with the
# same fusion settings and latencies. Static camera: zero self-velocity.
# python eval/dse.py --config configs/dse/track_videos_paper.yaml --out out/dse/track_videos_paper
name: track_videos_paper
sources:
  videos: {root: ../shared/data/drone-videos, classes: [drone], split: val, max_videos: 8,
           max_frames: 150}
grid:
  detector: [default]
  cnn_latency_ms: [measured, 126, 225]
fixed: {filter_preset: paper, hist_bin: 10, radius_px: 50,
        fusion: {anchor_radius_px: 40, snn_radius_px: 40, miss_resets_suspicion: true}}
