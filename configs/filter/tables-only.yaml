# Add to configs/filter/finetune.yaml: train only the velocity and depth tables and the
# threshold, keeping the span kernels at 1, so the learned filter is a FilterConfig (its
# tables export to the HLS kernel and the streaming filter unchanged).
#   python train/train.py fit --config configs/filter/finetune.yaml \
#       --config configs/filter/tables-only.yaml --config configs/trainer/cpu.yaml
model:
  init_args:
    learn: [velocity_table, depth_table, threshold]
