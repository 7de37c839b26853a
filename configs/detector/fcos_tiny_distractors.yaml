# The distractor classes (an experiment, not the shipped recipe): the airplane, bird and
# helicopter videos' boxes become boxes of their own classes (DETECTION_CLASSES: 5 classes with
# the background), so the detector is told what is *not* a drone instead of only "background
# here"; the drone class keeps its head rows (init_grow_classes) and every consumer reads the
# drone class only. Going on from the shipped detector (stage 3, `git show dba13db:spikefuse/\
# detect/checkpoints/fcos_tiny_default.pt > STAGE3.pt`) with the four sim datasets of stages 1-3:
#   python train/train.py fit --config configs/detector/fcos_tiny_distractors.yaml \
#       --model.init_args.init_weights STAGE3.pt
# Measured on this project's 2-core CPU (2026-12-17), held-out real videos every 30th frame:
# after 400 / 800 / 1200 steps the top box is within 50 px on 79 / 73 / 81 % of the drone
# frames, but the tiny model gives every object class high scores at once (median drone-class
# probability 0.93 at the top box of bird/airplane/helicopter frames, 0.90 for a distractor
# class at the same place), so 97-99 % of those frames are called "drone" at 0.5 (stage 3:
# 53 %); class-agnostic NMS (at 400 steps) still leaves 75 %. More steps (a GPU) or a larger backbone are
# needed before this pays; the checkpoint metric is val/detection_margin (called centre
# accuracy minus the false-drone rate).
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: fcos_tiny
    num_classes: 5
    init_grow_classes: true
    image_min_size: 512
    image_max_size: 640
    optimizer: adamw
    lr: 0.0005
    weight_decay: 0.0001
    warmup_steps: 50
    train_at_input_size: true
data:
  class_path: spikefuse.detect.data.DroneVideoDataModule
  init_args:
    root:
      - ../shared/data/drone-videos
      - data/sim
      - data/sim-far
      - data/sim-chase
      - data/sim-close
    eval_roots:
      - ../shared/data/drone-videos
    distractor_labels: true
    batch_size: 16
    num_workers: 1
    val_fraction: 0.2
    split_seed: 0
    frame_stride: 2
    eval_frame_stride: 30
    augment: true
    crop_size: [128, 128]
    crop_object_prob: 0.75
checkpoint:
  monitor: val/detection_margin
  filename: "step{step:05d}-margin{val/detection_margin:.3f}"
trainer:
  accelerator: cpu
  devices: 1
  precision: 32-true
  max_epochs: 3
  max_time: "00:00:25:00"
  gradient_clip_val: 10.0
  log_every_n_steps: 20
  num_sanity_val_steps: 0
  val_check_interval: 400
