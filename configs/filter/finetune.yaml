# Fine-tune the ego-motion filter with surrogate gradients (spikefuse.lit.FilterModule) on the
# simulated close-prey chase of eval/finetune_filter.py: dense forest, 30 % self-velocity noise,
# 320x240. Write the recordings first (they land in runs/finetune_filter/recordings/):
#   python eval/finetune_filter.py --worlds dense-forest --noise 30 --simulate-only
# then
#   python train/train.py fit --config configs/filter/finetune.yaml --config configs/trainer/cpu.yaml
# The tables start from a calibration on the prey-free runs (99 % of epochs silent); the
# prey-free runs also train (the silence loss). Train on prey seeds 1-3, keep the checkpoint
# with the best val/f1 on seed 4, test (train.py test --ckpt_path ...) on seeds 11-12: the
# split of eval/finetune_filter.py.
model:
  class_path: spikefuse.lit.FilterModule
  init_args:
    height: 240
    width: 320
    span: 10
    velocity_step_px: 0.05     # the scene sweeps < 0.5 px per epoch: bins of 0.05 px
    hist_bin: 10
    calibrate_on:
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_free_*.h5
    calibration_quantile: 0.99
    lr: 0.003
    hist_sigma_px: 10.0
    hist_weight: 1.0
    mask_weight: 0.0
    silence_weight: 1.0
    radius_px: 50.0
data:
  class_path: spikefuse.lit.RecordingDataModule
  init_args:
    recordings:
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_prey_[1-3].h5
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_free_*.h5
    val_recordings:
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_prey_4.h5
    test_recordings:
      - runs/finetune_filter/recordings/dense-forest_320x240_2s_n30_prey_1[1-2].h5
    batch_size: 16
    num_workers: 1
    chunk_epochs: 16
    shuffle_buffer: 128
trainer:
  max_steps: 300            # the validation F1 peaked after 100-150 steps in eval/finetune_filter.py
  val_check_interval: 50
  check_val_every_n_epoch: null
