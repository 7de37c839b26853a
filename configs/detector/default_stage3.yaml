# Stage 3 of the shipped default detector's recipe (stages 1-2: default.yaml, default_stage2.yaml):
# go on from stage 2's last weights with two more simulated datasets in the chase's setting — a
# prey 6 m ahead at 3 m/s and a close fast prey 2 m ahead at 6 m/s, both in the forests, rendered
# at 640x480 (the chase's 320x240 frames reach the detector upscaled 2x by its transform):
#   spikefuse dataset --worlds sparse-forest dense-forest --trajectories zigzag sinusoid \
#       straight escape --seeds 20-21 --seconds 4 --size 640x480 --prey-distance 6 \
#       --prey-speed 3 --config detector-frames --out data/sim-chase
#   spikefuse dataset --worlds sparse-forest dense-forest --trajectories zigzag sinusoid \
#       --seeds 20-21 --seconds 3 --size 640x480 --prey-distance 2 --prey-speed 6 \
#       --config detector-frames --out data/sim-close
#   python train/train.py fit --config configs/detector/default_stage3.yaml \
#       --model.init_args.init_weights runs/detector/version_1/checkpoints/last.ckpt
# (seeds 20-21: the chase protocol and the sweeps use seeds 0-2, other forests). Validation: the
# real held-out videos only, as before.
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: fcos_tiny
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
  max_epochs: 3
  max_time: "00:00:35:00"
  gradient_clip_val: 10.0
  log_every_n_steps: 20
  num_sanity_val_steps: 0
  val_check_interval: 400   # training batches between validations (and at the end)
