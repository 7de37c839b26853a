# A small, quick preset for tests and smoke runs: 160x120, half a second.
size: 160x120
seconds: 0.5
