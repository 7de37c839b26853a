# Distributed data parallel: one process per device (every GPU of the machine by default;
# on CPU add --trainer.accelerator=cpu --trainer.devices=N), across --trainer.num_nodes
# machines under torchrun/SLURM (see train/README.md). RecordingDataModule gives every
# rank its own share of the recordings and the same number of batches. On GPUs add
# --trainer.sync_batchnorm=true to share the detector's batch-norm statistics (CPU: unsupported).
trainer:
  strategy: ddp
  accelerator: auto
  devices: auto
  num_nodes: 1
  precision: 32-true
  max_epochs: 20
  gradient_clip_val: 10.0
  log_every_n_steps: 10
  num_sanity_val_steps: 0
