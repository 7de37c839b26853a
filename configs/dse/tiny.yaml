# A two-cell sweep for tests and smoke runs (oracle CNN, 0.4 s of sim at 96x72).
name: tiny
sources:
  sim: {worlds: [sparse-forest], seeds: [0], seconds: 0.4, size: [96, 72], trajectory: straight,
        prey_distance_m: 4.0}
grid:
  span: [8, 10]
  detector: [oracle]
  cnn_latency_ms: [30]
fixed: {hist_bin: 4, radius_px: 20}
