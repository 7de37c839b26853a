"""Bit-for-bit agreement of every implementation of the ego-motion filter.

``algorithm1`` (numpy reference), ``EgoMotionFilter`` (torch, hard-coded and learnable at init)
and ``StreamingFilter`` (event-driven; paths auto, dense and — for θ ≥ 0 — sparse) run on the
same seeded random epochs. One helper builds each epoch's events; the frame-based
implementations get their counts from those events through ``counts_from_events``, the
streaming filter gets the events themselves.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest
import torch

from spikefuse.events import make_events
from spikefuse.snn.config import FilterConfig, default_depth_table
from spikefuse.snn.module import EgoMotionFilter
from spikefuse.snn.reference import algorithm1, counts_from_events

try:
    from spikefuse.snn.streaming import PATHS, StreamingFilter
except ImportError:  # pragma: no cover - only while the streaming runner is missing
    PATHS, StreamingFilter = (), None

N_CASES = 200
SIZES = [(7, 5), (5, 7), (33, 17), (17, 33), (64, 48), (1, 9), (12, 1), (1, 1), (20, 3)]
"""Sensor sizes ``(W, H)``: odd sizes, single rows/columns, a single pixel."""


class Case(NamedTuple):
    cfg: FilterConfig
    events: list[np.ndarray]  # one event array per sample (one epoch each)
    velocity: np.ndarray  # (B, 2) px/s
    depth: np.ndarray | None  # (B, H, W) m


def _random_table(rng, length: int, first_zero: bool, integer: bool) -> tuple[float, ...]:
    steps = rng.integers(0, 4, size=length) if integer else rng.uniform(0, 2.5, size=length)
    steps = steps * (rng.random(length) < 0.8)  # plateaus
    if first_zero:
        steps[0] = 0
    return tuple(float(v) for v in np.cumsum(steps))


def _edge_velocity(rng, cfg: FilterConfig) -> float:
    """A speed at, just below or just above a velocity-bin edge, or anywhere."""
    per_px = cfg.epoch_us / 1e6 / cfg.velocity_step_px  # bins per px/s
    k = int(rng.integers(0, (cfg.k_v + 3) if rng.random() < 0.5 else (cfg.k_v // 2 + 1)))
    edge = k / per_px
    kind = rng.integers(0, 5)
    sign = -1.0 if rng.random() < 0.3 else 1.0  # the magnitude is used
    if kind == 0:
        v = edge
    elif kind == 1:
        v = float(np.nextafter(edge, np.inf))
    elif kind == 2:
        v = float(np.nextafter(edge, -np.inf)) if edge > 0 else 0.0
    elif kind == 3:
        v = edge * (1 + rng.choice([-1e-12, 1e-12, -1e-6, 1e-6]))
    else:
        v = rng.uniform(0, (cfg.k_v + 2) / per_px)
    return sign * float(v)


def _random_depth(rng, cfg: FilterConfig) -> np.ndarray:
    h, w = cfg.height, cfg.width
    top = cfg.depth_step_m * (cfg.k_d + 2)
    d = rng.uniform(0, top, size=(h, w)) * rng.choice([1.0, 0.2])  # often near: little inhibition
    edges = rng.random((h, w)) < 0.2  # exactly on a bin edge
    d[edges] = rng.integers(0, cfg.k_d + 2, size=int(edges.sum())) * cfg.depth_step_m
    unknown = rng.random((h, w))
    d[unknown < 0.08] = 0.0
    d[(unknown >= 0.08) & (unknown < 0.16)] = np.nan
    d[(unknown >= 0.16) & (unknown < 0.19)] = np.inf
    d[(unknown >= 0.19) & (unknown < 0.22)] = -1.0
    return d.astype(rng.choice([np.float64, np.float32]))


def _random_events(rng, cfg: FilterConfig, epoch_us: int) -> np.ndarray:
    """One epoch of events: empty, or sparse noise plus blobs and lines (so runs survive)."""
    h, w = cfg.height, cfg.width
    if rng.random() < 0.12:
        return make_events(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64))
    xs, ys = [rng.integers(0, w, size=int(rng.integers(0, h * w // 3 + 2)))], []
    ys.append(rng.integers(0, h, size=xs[0].size))
    for _ in range(int(rng.integers(0, 4))):
        bw, bh = int(rng.integers(1, min(w, 14) + 1)), int(rng.integers(1, min(h, 14) + 1))
        x0, y0 = int(rng.integers(0, w - bw + 1)), int(rng.integers(0, h - bh + 1))
        yy, xx = np.mgrid[y0:y0 + bh, x0:x0 + bw]
        keep = rng.random(xx.shape) < rng.uniform(0.6, 1.0)
        reps = int(rng.integers(1, 4))
        xs.append(np.repeat(xx[keep], reps))
        ys.append(np.repeat(yy[keep], reps))
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    order = rng.permutation(x.size)
    x, y = x[order], y[order]
    t = np.sort(rng.integers(0, epoch_us, size=x.size))
    p = rng.integers(0, 2, size=x.size)
    return make_events(t, x, y, p)


def make_case(seed: int) -> Case:
    """The single generator of the agreement cases (settings, events, velocity, depth)."""
    rng = np.random.default_rng([2024, seed])
    width, height = SIZES[seed % len(SIZES)] if seed < 3 * len(SIZES) else (
        int(rng.integers(1, 40)), int(rng.integers(1, 30)))
    span = int(rng.integers(1, 13))
    tables = rng.choice(["default", "integer", "float"], p=[0.4, 0.4, 0.2])
    if tables == "default":
        v_table = d_table = None
    else:
        integer = tables == "integer"
        v_table = _random_table(rng, int(rng.integers(1, 16)), True, integer)
        d_table = _random_table(rng, int(rng.integers(1, 20)), False, integer)
        if rng.random() < 0.3:
            d_table = default_depth_table(int(rng.integers(0, 17)))
    cfg = FilterConfig(
        height=height, width=width, span=span,
        threshold=float(rng.choice([0.0, 0.0, 0.5, 1.0, 2.0, -0.5, -1.0])),
        binarize=bool(rng.random() < 0.6),
        epoch_us=int(rng.choice([3780, 1000, 10_000])),
        velocity_step_px=float(rng.choice([1.0, 0.5, 2.0, 1.3])),
        velocity_table=v_table,
        depth_step_m=float(rng.choice([1.0, 0.5, 2.5])),
        depth_table=d_table,
        hist_bin=int(rng.choice([1, 3, 10])),
        min_activity=int(rng.choice([1, 1, 3])),
        polarity=str(rng.choice(["both", "both", "on", "off"])),
    )
    batch = int(rng.integers(1, 4))
    events = [_random_events(rng, cfg, cfg.epoch_us) for _ in range(batch)]
    velocity = np.array([[_edge_velocity(rng, cfg), _edge_velocity(rng, cfg)]
                         for _ in range(batch)])
    depth = (None if rng.random() < 0.3
             else np.stack([_random_depth(rng, cfg) for _ in range(batch)]))
    return Case(cfg, events, velocity, depth)


def _counts(case: Case) -> np.ndarray:
    return np.stack([counts_from_events(ev, case.cfg) for ev in case.events])


def _check_same(got, ref, where: str) -> None:
    """``got``: one sample of any implementation (numpy or torch); ``ref``: algorithm1's."""
    def np_(a):
        return a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)

    pos = np_(got.position)
    assert pos.dtype == np.float64 and pos.tolist() == ref.position.tolist(), where
    assert bool(np_(got.found)) == ref.found, where
    for name in ("row_hist", "col_hist"):
        h = np_(getattr(got, name))
        assert h.shape == getattr(ref, name).shape, (where, name)
        assert h.tolist() == getattr(ref, name).tolist(), (where, name)
    for name in ("s_h", "s_v", "s3"):
        m = np_(getattr(got, name))
        assert m.shape == getattr(ref, name).shape, (where, name)
        assert np.isin(m, (0, 1)).all(), (where, name)
        np.testing.assert_array_equal(m.astype(bool), getattr(ref, name), err_msg=f"{where} {name}")


@pytest.mark.parametrize("seed", range(N_CASES))
def test_all_implementations_agree(seed):
    case = make_case(seed)
    cfg = case.cfg
    counts = _counts(case)
    refs = [algorithm1(counts[b], float(case.velocity[b, 0]), float(case.velocity[b, 1]),
                       None if case.depth is None else case.depth[b], cfg)
            for b in range(len(case.events))]

    c = torch.from_numpy(counts)[:, None]
    v = torch.from_numpy(case.velocity)
    d = None if case.depth is None else torch.from_numpy(case.depth)[:, None]
    for learnable in (False, True):
        out = EgoMotionFilter(cfg, learnable=learnable)(c, v, d)
        for b, ref in enumerate(refs):
            sample = type(out)(*(t[b] if name not in ("s_h", "s_v", "s3") else t[b, 0]
                                 for name, t in zip(out._fields, out, strict=True)))
            _check_same(sample, ref, f"module learnable={learnable} sample {b}")

    if StreamingFilter is None:
        pytest.skip("spikefuse.snn.streaming is not there yet")
    ran = []
    for path in PATHS:
        # one filter per path, reused across the samples: end_epoch must reset the state
        try:
            sf = StreamingFilter(cfg, path=path, return_maps=True)
        except ValueError:  # a path whose precondition fails (sparse: θ ≥ 0, bitset: binarize)
            continue
        ran.append(path)
        for b, ref in enumerate(refs):
            ev = case.events[b]
            half = ev.size // 2  # two pushes per epoch
            sf.push(ev[:half])
            sf.push(ev[half:])
            depth_b = None if case.depth is None else case.depth[b]
            out = sf.end_epoch(float(case.velocity[b, 0]), float(case.velocity[b, 1]), depth_b)
            _check_same(out, ref, f"streaming path={path} sample {b}")
    assert {"auto", "dense"} <= set(ran)


@pytest.mark.skipif(StreamingFilter is None, reason="spikefuse.snn.streaming is not there yet")
@pytest.mark.parametrize("path", ["auto", "dense"])
def test_fresh_streaming_filter_evaluates_an_empty_first_epoch(path):
    """Regression: a fresh filter whose sparse path is disabled (θ < 0) must evaluate its first
    epoch densely even when no event was pushed (every neuron spikes without input)."""
    cfg = FilterConfig(height=5, width=7, threshold=-0.5, velocity_table=(0.0,),
                       depth_table=(0.0,))
    ref = algorithm1(np.zeros((5, 7), dtype=np.int32), 0.0, 0.0, None, cfg)
    assert ref.found and ref.row_hist.tolist() == [7] * 5  # every neuron spikes: 0 > −0.5
    out = StreamingFilter(cfg, path=path, return_maps=True).end_epoch(0.0, 0.0, None)
    _check_same(out, ref, f"fresh streaming path={path}")


def test_the_cases_cover_what_they_claim():
    cases = [make_case(s) for s in range(N_CASES)]
    cfgs = [c.cfg for c in cases]
    assert {c.span for c in cfgs} == set(range(1, 13))
    assert {c.hist_bin for c in cfgs} == {1, 3, 10}
    assert {c.binarize for c in cfgs} == {True, False}
    assert {(c.width, c.height) for c in cfgs} >= set(SIZES)
    assert any(c.threshold < 0 for c in cfgs) and any(c.threshold > 0 for c in cfgs)
    n_events = [ev.size for c in cases for ev in c.events]
    assert sum(n == 0 for n in n_events) >= 20  # empty epochs
    assert sum(c.depth is None for c in cases) >= 30
    assert all(np.isnan(c.depth).any() for c in cases if c.depth is not None and c.depth.size > 20)
    tables = {c.velocity_table == tuple(float(k) for k in range(c.span + 1)) for c in cfgs}
    assert tables == {True, False}
    assert any(any(v % 1 for v in c.velocity_table) for c in cfgs)  # float tables too
    # velocities exactly on a bin edge (|v|·τ/Δ_v an integer after float64 rounding)
    on_edge = 0
    for c in cases:
        d = np.abs(c.velocity) * float(c.cfg.epoch_us) / 1e6 / c.cfg.velocity_step_px
        on_edge += int(np.sum((d == np.floor(d)) & (d > 0)))
    assert on_edge >= 30
    # the outputs are not all trivial: many samples find something, many do not
    found = []
    for c in cases:
        counts = _counts(c)
        for b in range(len(c.events)):
            depth = None if c.depth is None else c.depth[b]
            found.append(algorithm1(counts[b], *map(float, c.velocity[b]), depth, c.cfg).found)
    assert 0.3 < np.mean(found) < 0.9
    assert math.isfinite(float(np.mean(n_events)))
    if StreamingFilter is not None:  # "auto" meets both of its paths
        last_paths = set()
        for c in cases:
            if c.cfg.threshold >= 0:
                sf = StreamingFilter(c.cfg, path="auto")
                for ev in c.events:
                    sf.push(ev)
                    sf.end_epoch()
                    last_paths.add(sf.last_path)
        assert last_paths >= {"sparse", "dense"}
