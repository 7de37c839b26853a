# Faster R-CNN, ResNet-50 FPN (torchvision); full 640×512 frames.
# Use with a configs/data/*.yaml and a configs/trainer/*.yaml.
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: fasterrcnn_resnet50_fpn
    image_min_size: 512
    image_max_size: 640
    optimizer: sgd
    lr: 0.01
