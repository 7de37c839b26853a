# Faster R-CNN, MobileNetV3-Large FPN at low resolution (short side 320), torchvision's default size.
# Use with a configs/data/*.yaml and a configs/trainer/*.yaml.
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: fasterrcnn_mobilenet_v3_large_320_fpn
    image_min_size: 320
    image_max_size: 640
    optimizer: sgd
    lr: 0.01
