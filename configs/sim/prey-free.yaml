# Prey-free runs for calibrating the ego-motion filter's tables (spikefuse.snn.calibrate):
# only the predator's own motion makes events.
prey: false
predator:
  kind: yaw-sweep
  yaw_rate_rad_s: 0.6
  period_s: 2.0
