# This project's small, fast detector for small targets at full resolution: FCOS on a shallow stride-8/16 backbone, 64 channels.
# Use with a configs/data/*.yaml and a configs/trainer/*.yaml.
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: fcos_tiny
    image_min_size: 512
    image_max_size: 640
    optimizer: sgd
    lr: 0.01
