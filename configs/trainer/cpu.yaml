# CPU training: one process, 32-bit, validation every epoch, gradient clipping.
trainer:
  accelerator: cpu
  devices: 1
  precision: 32-true
  max_epochs: 20
  gradient_clip_val: 10.0
  log_every_n_steps: 10
  num_sanity_val_steps: 0
