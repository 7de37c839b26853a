# Stage 2 of the shipped default detector's recipe (stage 1: configs/detector/default.yaml):
# go on from stage 1's last weights on cheaper 128×128 crops (4× the steps per CPU hour), with
# the real held-out videos as the only validation set.
#   python train/train.py fit --config configs/detector/default_stage2.yaml \
#       --model.init_args.init_weights runs/detector/version_0/checkpoints/last.ckpt
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: fcos_tiny
    image_min_size: 512
    image_max_size: 640
    optimizer: adamw
    lr: 0.001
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
    eval_roots:
      - ../shared/data/drone-videos
    batch_size: 16
    num_workers: 1
    val_fraction: 0.2
    split_seed: 0
    frame_stride: 2
    eval_frame_stride: 30
    augment: true
    crop_size: [128, 128]
    crop_object_prob: 0.75
trainer:
  accelerator: cpu
  devices: 1
  precision: 32-true
  max_epochs: 2
  max_time: "00:00:38:00"
  gradient_clip_val: 10.0
  log_every_n_steps: 20
  num_sanity_val_steps: 0
