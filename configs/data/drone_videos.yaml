# The shared real drone videos (drone = positives; airplane/bird/helicopter = no-drone frames),
# split by video (20 % validation), every 10th labelled frame, full 640×512 frames.
# root: relative to the working directory or the repository root; ../shared/data/... maps onto
# $SPIKEFUSE_SHARED_DATA when that is set.
data:
  class_path: spikefuse.detect.data.DroneVideoDataModule
  init_args:
    root: ../shared/data/drone-videos
    batch_size: 4
    num_workers: 2
    val_fraction: 0.2
    split_seed: 0
    frame_stride: 10
    eval_frame_stride: 15
    augment: true
