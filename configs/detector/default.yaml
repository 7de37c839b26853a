# The recipe of the shipped default detector (spikefuse/detect/checkpoints/fcos_tiny_default.pt).
# Self-contained: model, data and trainer. First write the two sim datasets:
#   spikefuse dataset --worlds sparse-forest dense-forest open-field \
#       --trajectories zigzag sinusoid straight --seeds 0-1 --seconds 4 --size 640x512 \
#       --config detector-frames --out data/sim
#   spikefuse dataset --worlds sparse-forest dense-forest open-field indoor-lab \
#       --trajectories zigzag escape sinusoid --seeds 2-3 --seconds 3 --size 640x512 \
#       --config detector-frames --prey-distance 14 --out data/sim-far
# then
#   python train/train.py fit --config configs/detector/default.yaml
# then stages 2 and 3 (default_stage2.yaml, default_stage3.yaml), and export the best checkpoint
# with train/export_detector.py (see train/README.md).
# Training runs on random 256×256 crops (fast on a CPU; the drone or, in bird/airplane/
# helicopter videos, the distractor is inside 70 % of them); validation on whole frames.
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: fcos_tiny
    image_min_size: 512
    image_max_size: 640
    optimizer: adamw
    lr: 0.002
    weight_decay: 0.0001
    warmup_steps: 200
    train_at_input_size: true
data:
  class_path: spikefuse.detect.data.DroneVideoDataModule
  init_args:
    root:
      - ../shared/data/drone-videos
      - data/sim
      - data/sim-far
    batch_size: 8
    num_workers: 1
    val_fraction: 0.2
    split_seed: 0
    frame_stride: 4
    eval_frame_stride: 15
    augment: true
    crop_size: [256, 256]
    crop_object_prob: 0.7
trainer:
  accelerator: cpu
  devices: 1
  precision: 32-true
  max_epochs: 4
  max_time: "00:01:10:00"
  gradient_clip_val: 10.0
  log_every_n_steps: 20
  num_sanity_val_steps: 0
  default_root_dir: runs/detector-default
