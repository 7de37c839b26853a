# SSDlite320, MobileNetV3-Large: fixed 320×320 input (training needs batch_size ≥ 2).
# Use with a configs/data/*.yaml and a configs/trainer/*.yaml.
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: ssdlite320_mobilenet_v3_large
    image_min_size: 320
    optimizer: sgd
    lr: 0.02
