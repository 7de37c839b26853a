# Faster R-CNN on SqueezeNet 1.1 features (stride 16, one map); the paper's family.
# Use with a configs/data/*.yaml and a configs/trainer/*.yaml.
model:
  class_path: spikefuse.lit.DetectorModule
  init_args:
    name: fasterrcnn_squeezenet1_1
    image_min_size: 512
    image_max_size: 640
    optimizer: sgd
    lr: 0.005
