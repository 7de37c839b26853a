# The filter and the detector side by side (spikefuse.lit.SpikeFuseModule) on synchronized
# event epochs and RGB frames of the same recordings, validated as the fused pipeline
# (Algorithm 2 with a CNN every 50 epochs, every 8 while the box is under 9000 px^2, and on
# demand; results 2 epochs after the frame). Same recordings as configs/filter/finetune.yaml:
#   python eval/finetune_filter.py --worlds dense-forest --noise 30 --simulate-only
#   python train/train.py fit --config configs/joint/default.yaml --config configs/trainer/cpu.yaml
model:
  class_path: spikefuse.lit.SpikeFuseModule
  init_args:
    height: 240
    width: 320
    span: 10
    velocity_step_px: 0.05
    hist_bin: 10
    calibrate_on:
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_free_*.h5
    filter_lr: 0.003
    detector_name: fcos_tiny
    image_min_size: 240
    image_max_size: 320
    detector_optimizer: adamw
    detector_lr: 0.002
    frames_per_step: 4
    score_threshold: 0.5
    cnn_period_epochs: 50
    cnn_close_period_epochs: 8
    cnn_small_box_px2: 9000.0
    cnn_latency_epochs: 2
    cnn_on_demand: true
    fusion:
      snn_radius_px: 122.0
      anchor_radius_px: 122.0
      suspicion_threshold: 6
data:
  class_path: spikefuse.lit.RecordingDataModule
  init_args:
    recordings:
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_prey_[1-3].h5
    val_recordings:
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_prey_4.h5
    test_recordings:
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_prey_1[1-2].h5
    frames: true
    batch_size: 16
    num_workers: 1
    chunk_epochs: 16
    shuffle_buffer: 128
trainer:
  max_epochs: 2
