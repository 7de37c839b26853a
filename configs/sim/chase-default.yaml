# The default open-loop chase: sparse forest, a zigzagging prey at 3 m/s, the predator sweeping
# its yaw at a moderate rate. Fields: spikefuse.sim.simulate.SimConfig (nested sections update
# their sub-config field by field). Compose presets: later files and CLI flags override.
world: sparse-forest
seconds: 5.0
size: 640x480
hfov_deg: 70.0
trajectory:
  kind: zigzag
  speed_m_s: 3.0
  start_distance_m: 6.0
predator:
  kind: sinusoidal-yaw
  yaw_rate_rad_s: 0.5
  period_s: 2.0
