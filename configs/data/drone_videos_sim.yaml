# The shared real videos plus a sim dataset written by
#   spikefuse dataset --worlds sparse-forest dense-forest open-field --seeds 0-9 --out data/sim
# (same layout). Each root is split by video on its own index rows, all together.
data:
  class_path: spikefuse.detect.data.DroneVideoDataModule
  init_args:
    root:
      - ../shared/data/drone-videos
      - data/sim
    batch_size: 4
    num_workers: 2
    val_fraction: 0.2
    split_seed: 0
    frame_stride: 10
    eval_frame_stride: 15
    augment: true
