# Stage 4 of the shipped default detector's recipe (stages 1-3: default.yaml, default_stage2.yaml,
# default_stage3.yaml): the distractor classes. The airplane, bird and helicopter videos' boxes
# become boxes of their own classes (DETECTION_CLASSES: 5 classes with the background), so the
# detector learns what is *not* a drone instead of only "background here"; the drone class keeps
# stage 3's head rows (init_grow_classes) and every consumer still reads the drone class only.
# Data: the four sim datasets of stages 1-3 (their configs' headers say how to write them), then
#   python train/train.py fit --config configs/detector/default_stage4.yaml \
#       --model.init_args.init_weights STAGE3.pt
# with STAGE3.pt stage 3's export (in git: `git show dba13db:spikefuse/detect/checkpoints/\
# fcos_tiny_default.pt > STAGE3.pt`). The checkpoint is chosen by val/detection_margin (called
# centre accuracy minus the false-drone rate on the held-out real videos).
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
