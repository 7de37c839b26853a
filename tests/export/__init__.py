"""Shared helpers of the export tests: seeded learned filters and inputs."""

from __future__ import annotations

import numpy as np
import torch

from spikefuse.snn.config import FilterConfig
from spikefuse.snn.module import EgoMotionFilter

SMALL = FilterConfig(height=48, width=64, hist_bin=10)
"""The small sensor of the C-simulation tests (the shipped hls/gen/small)."""


def learned_filter(cfg: FilterConfig, seed: int = 0, theta: float = 0.3137) -> EgoMotionFilter:
    """A learnable filter with seeded, non-integer weights (as after fine-tuning): kernels
    1 ± 0.2, tables raised by up to 0.5 event, θ = ``theta``."""
    m = EgoMotionFilter(cfg, learnable=True)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in (m.span_h_raw, m.span_v_raw):
            p.add_(0.4 * torch.rand(p.shape, generator=g, dtype=torch.float64) - 0.2)
        for p in (m.velocity_table_raw, m.depth_table_raw):
            p.add_(0.5 * torch.rand(p.shape, generator=g, dtype=torch.float64))
        m.threshold_raw.fill_(theta)
    return m


def random_inputs(cfg: FilterConfig, batch: int, seed: int):
    """Seeded counts ``(B,1,H,W)`` int32 with runs that survive inhibition, velocities
    ``(B, 2)`` across the bins (and ±inf), depth ``(B,1,H,W)`` with unknown pixels."""
    rng = np.random.default_rng(seed)
    shape = (batch, 1, cfg.height, cfg.width)
    counts = (rng.integers(0, 4, shape) * (rng.random(shape) < 0.45)).astype(np.int32)
    v_unit = cfg.velocity_step_px * 1e6 / cfg.epoch_us
    vel = rng.uniform(0, 4 * v_unit, (batch, 2))
    vel[0, 0] = -vel[0, 0]
    if batch > 1:
        vel[1, 1] = np.inf
    depth = rng.uniform(0, 4, shape)
    u = rng.random(shape)
    depth[u < 0.1] = np.nan
    depth[(u >= 0.1) & (u < 0.15)] = 0.0
    depth[(u >= 0.15) & (u < 0.2)] = rng.uniform(4, 30, int(((u >= 0.15) & (u < 0.2)).sum()))
    return counts, vel, depth
