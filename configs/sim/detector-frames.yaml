# Frames and labels only (no event emulation, no depth): fast generation of detector datasets.
events: false
depth:
  fps: 0.0
