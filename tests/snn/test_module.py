"""EgoMotionFilter (the torch module): hand cases, learnable form, gradients, serialization."""

from __future__ import annotations

import dataclasses
import io
import pickle

import numpy as np
import pytest
import torch
from snntorch import surrogate as snn_surrogate

from spikefuse.snn import config as snn_config
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.module import EgoMotionFilter, depth_bins, velocity_bins
from spikefuse.snn.reference import algorithm1
from spikefuse.snn.surrogate import SURROGATES, SurrogateSpike

# With epoch_us = 1 s and Δ_v = 1 px, a speed of v px/s sweeps v px: velocity bin = floor(|v|).
ONE_SECOND_US = 1_000_000


def _vel_for_bin(i: int) -> float:
    return i + 0.5


def _run(module, counts, vel, depth=None):
    c = torch.as_tensor(counts)
    if c.dim() == 2:
        c = c[None, None]
    v = torch.as_tensor(vel, dtype=torch.float64).reshape(-1, 2)
    d = None if depth is None else torch.as_tensor(depth)
    if d is not None and d.dim() == 2:
        d = d[None, None]
    return module(c, v, d)


def _map(t):
    return t[0, 0].detach().numpy().astype(bool)


def _random_case(rng, cfg, batch):
    counts = rng.integers(0, 3, size=(batch, 1, cfg.height, cfg.width))
    counts *= rng.random(counts.shape) < 0.5
    vel = rng.uniform(0, 3000, size=(batch, 2))
    depth = rng.uniform(0, 12, size=(batch, 1, cfg.height, cfg.width))
    depth[rng.random(depth.shape) < 0.2] = np.nan
    return torch.from_numpy(counts), torch.from_numpy(vel), torch.from_numpy(depth)


def _assert_same(a, b):
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        assert torch.equal(x.detach(), y.detach()), name


# ---- the building blocks -----------------------------------------------------------------------


def test_snntorch_heaviside_is_strict_and_surrogates_pickle():
    u = torch.tensor([-1.0, 0.0, 5e-324, 1.0], dtype=torch.float64)
    # snntorch's own forward: (input_ > 0).float() -- an input of exactly 0 does not spike.
    assert snn_surrogate.FastSigmoid.apply(u, 25).tolist() == [0.0, 0.0, 1.0, 1.0]
    assert snn_surrogate.ATan.apply(u, 2.0).tolist() == [0.0, 0.0, 1.0, 1.0]
    with pytest.raises((pickle.PicklingError, AttributeError, TypeError)):
        pickle.dumps(snn_surrogate.fast_sigmoid())  # a closure: why surrogate.py exists
    for kind in SURROGATES:
        spike = pickle.loads(pickle.dumps(SurrogateSpike(kind, 2.0)))
        out = spike(u)
        assert out.dtype == torch.float64
        assert out.tolist() == [0.0, 0.0, 1.0, 1.0]


def test_torch_argmax_returns_first_maximum():
    h = torch.tensor([[0.0, 3.0, 1.0, 3.0, 3.0], [2.0, 2.0, 2.0, 2.0, 2.0]], dtype=torch.float64)
    assert torch.argmax(h, dim=1).tolist() == [1, 0]


def test_surrogate_rejects_bad_settings():
    with pytest.raises(ValueError, match="kind"):
        SurrogateSpike("sigmoid")
    with pytest.raises(ValueError, match="slope"):
        SurrogateSpike("atan", 0.0)


def test_bins_match_the_shared_helpers_at_edges():
    cfg = FilterConfig(height=2, width=3, span=7, velocity_step_px=0.7, depth_step_m=0.3)
    per_px = cfg.epoch_us / 1e6 / cfg.velocity_step_px
    edges = np.arange(0, 10) / per_px
    vals = np.concatenate([
        edges, np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf), -edges,
        [0.0, -0.0, np.inf, -np.inf, 1e300, 5e-324],
        np.random.default_rng(3).uniform(-5000, 5000, 500),
    ])
    got = velocity_bins(torch.from_numpy(vals), cfg).tolist()
    assert got == [snn_config.velocity_bin(v, cfg) for v in vals]

    d_edges = np.arange(0, 20) * cfg.depth_step_m
    dvals = np.concatenate([
        d_edges, np.nextafter(d_edges, np.inf), np.nextafter(d_edges, -np.inf),
        [np.nan, np.inf, -np.inf, -1.0, 0.0, 1e300, 5e-324],
        np.random.default_rng(4).uniform(-1, 8, 494),
    ])[:540].reshape(2, 270)
    cfg_d = dataclasses.replace(cfg, height=2, width=270)
    got_d = depth_bins(torch.from_numpy(dvals), cfg_d).numpy()
    np.testing.assert_array_equal(got_d, snn_config.depth_bins(dvals, cfg_d))
    with np.errstate(over="ignore"):
        d32 = dvals.astype(np.float32)  # 1e300 → inf
    got_f32 = depth_bins(torch.from_numpy(d32), cfg_d).numpy()
    np.testing.assert_array_equal(got_f32, snn_config.depth_bins(d32, cfg_d))


# ---- hand micro-cases --------------------------------------------------------------------------


def _row_case(x0, w, width=20):
    c = np.zeros((1, width), dtype=np.int32)
    c[0, x0:x0 + w] = 1
    return c


@pytest.mark.parametrize("learnable", [False, True])
@pytest.mark.parametrize(
    ("inhibition", "survivors"),
    [
        # run at x = 3…8, s = 4: E_h = 1,2,3,4,4,4 on the run, then 3,2,1 at x = 9,10,11.
        (0, list(range(3, 12))),
        (1, list(range(4, 11))),
        (2, [5, 6, 7, 8, 9]),
        (3, [6, 7, 8]),
        (4, []),  # inhibition ≥ span: nothing survives
        (7, []),
    ],
)
def test_horizontal_run_against_velocity_inhibition(learnable, inhibition, survivors):
    cfg = FilterConfig(height=1, width=20, span=4, epoch_us=ONE_SECOND_US,
                       velocity_table=tuple(range(9)))
    m = EgoMotionFilter(cfg, learnable=learnable)
    out = _run(m, _row_case(3, 6), [_vel_for_bin(inhibition), 0.0])
    assert np.flatnonzero(_map(out.s_h)[0]).tolist() == survivors


@pytest.mark.parametrize(
    ("w", "survivors"),
    [
        (1, []),  # a 1-px run never beats 1 unit of inhibition
        (2, [6, 7, 8]),  # E_h at x = 5…9 is 1,2,2,2,1: the 2H map trails the run by s − 1
        (3, [6, 7, 8, 9]),  # E_h at x = 5…10 is 1,2,3,3,2,1
    ],
)
def test_short_runs_against_unit_inhibition(w, survivors):
    cfg = FilterConfig(height=1, width=20, span=4, epoch_us=ONE_SECOND_US)
    out = _run(EgoMotionFilter(cfg), _row_case(5, w), [_vel_for_bin(1), 0.0])
    assert np.flatnonzero(_map(out.s_h)[0]).tolist() == survivors


def test_threshold_depth_and_binarize_in_a_row():
    cfg = FilterConfig(height=1, width=20, span=4, epoch_us=ONE_SECOND_US)
    counts = _row_case(3, 6)
    vel = [_vel_for_bin(2), 0.0]
    # θ = 0.5 is the same as θ = 0 for integer excitation; θ = 1 needs E ≥ 4.
    th05 = _run(EgoMotionFilter(dataclasses.replace(cfg, threshold=0.5)), counts, vel)
    assert np.flatnonzero(_map(th05.s_h)[0]).tolist() == [5, 6, 7, 8, 9]
    th1 = _run(EgoMotionFilter(dataclasses.replace(cfg, threshold=1.0)), counts, vel)
    assert np.flatnonzero(_map(th1.s_h)[0]).tolist() == [6, 7, 8]
    # Depth 2.5 m → bin 2 → D[2] = floor(e^0.8) − 1 = 1 more unit at x = 5 (E_h = 3) and 9 (3);
    # NaN / 0 depth is unknown → D[0] = 0.
    depth = np.full((1, 20), np.nan)
    depth[0, [5, 9]] = 2.5
    depth[0, 6] = 0.0
    out = _run(EgoMotionFilter(cfg), counts, vel, depth)
    assert np.flatnonzero(_map(out.s_h)[0]).tolist() == [6, 7, 8]
    # One pixel with 3 events: binarized it is a 1-px run (cancelled), raw it excites 3.
    one = np.zeros((1, 20), dtype=np.int32)
    one[0, 10] = 3
    raw = _run(EgoMotionFilter(dataclasses.replace(cfg, binarize=False)), one, vel)
    assert np.flatnonzero(_map(raw.s_h)[0]).tolist() == [10, 11, 12, 13]
    binar = _run(EgoMotionFilter(cfg), one, vel)
    assert not _map(binar.s_h).any()


@pytest.mark.parametrize(
    ("hist_bin", "position"),
    [(1, [5.0, 4.0]), (3, [7.0, 4.0])],
)
def test_block_through_all_layers(hist_bin, position):
    """A 5×6 block (rows 4…8, cols 3…8), s = 4, inhibition 2 (horizontal) and 1 (vertical).

    2H keeps cols 5…9 of the block's rows; 2V (E_v = 1,2,3,4,4,3,2,1 for y = 1…8) keeps rows
    2…7 of its columns; S3 = rows 4…7 × cols 5…8. With β = 3 the column bins 1 (cols 3–5) and
    2 (6–8) hold 4 and 12, the row bins 1 (3–5) and 2 (6–8) tie at 8 → the lower one.
    """
    cfg = FilterConfig(height=15, width=20, span=4, epoch_us=ONE_SECOND_US, hist_bin=hist_bin)
    counts = np.zeros((15, 20), dtype=np.int32)
    counts[4:9, 3:9] = 1
    out = _run(EgoMotionFilter(cfg), counts, [_vel_for_bin(2), _vel_for_bin(1)])
    want_h = np.zeros((15, 20), dtype=bool)
    want_h[4:9, 5:10] = True
    want_v = np.zeros((15, 20), dtype=bool)
    want_v[2:8, 3:9] = True
    np.testing.assert_array_equal(_map(out.s_h), want_h)
    np.testing.assert_array_equal(_map(out.s_v), want_v)
    np.testing.assert_array_equal(_map(out.s3), want_h & want_v)
    assert out.position[0].tolist() == position
    assert out.found.tolist() == [True]
    assert out.row_hist.sum().item() == 16


def test_nothing_survives_gives_bin_zero_and_not_found():
    cfg = FilterConfig(height=9, width=11, hist_bin=4)
    out = _run(EgoMotionFilter(cfg), np.zeros((9, 11), dtype=np.int32), [0.0, 0.0])
    assert out.found.tolist() == [False]
    assert out.position[0].tolist() == [1.5, 1.5]  # bin 0 covers pixels 0…3
    assert out.row_hist.tolist() == [[0.0, 0.0, 0.0]]


@pytest.mark.parametrize(("min_activity", "found"), [(1, True), (4, True), (5, False)])
def test_min_activity(min_activity, found):
    # A 2×2 block at rows/cols 4–5, span 10, no inhibition: S_h covers cols 4…10 of rows 4–5,
    # S_v rows 0…5 of cols 4–5, so exactly the 4 block pixels reach layer 3.
    cfg = FilterConfig(height=9, width=11, min_activity=min_activity)
    counts = np.zeros((9, 11), dtype=np.int32)
    counts[4:6, 4:6] = 1
    out = _run(EgoMotionFilter(cfg), counts, [0.0, 0.0])
    assert np.argwhere(_map(out.s3)).tolist() == [[4, 4], [4, 5], [5, 4], [5, 5]]
    assert out.found.tolist() == [found]
    assert out.position[0].tolist() == [4.0, 4.0]


# ---- learnable form ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_learnable_equals_hard_coded_at_init(seed):
    rng = np.random.default_rng(seed)
    cfg = FilterConfig(
        height=int(rng.integers(5, 30)), width=int(rng.integers(5, 30)),
        span=int(rng.integers(1, 13)), binarize=bool(seed % 2),
        threshold=float(rng.choice([0.0, 0.5, -0.25, 1.5])),
        hist_bin=int(rng.choice([1, 3, 10])),
        # a non-integer monotone table: cummax reproduces it bit for bit
        velocity_table=tuple(np.concatenate([[0.0], np.cumsum(rng.uniform(0, 1.3, 8))])),
    )
    hard = EgoMotionFilter(cfg)
    soft = EgoMotionFilter(cfg, learnable=True)
    assert len(list(hard.parameters())) == 0
    assert {n for n, _ in soft.named_parameters()} == {
        "span_h_raw", "span_v_raw", "velocity_table_raw", "depth_table_raw", "threshold_raw"}
    assert torch.equal(soft.velocity_table, torch.tensor(cfg.velocity_table, dtype=torch.float64))
    assert torch.equal(soft.depth_table, torch.tensor(cfg.depth_table, dtype=torch.float64))
    counts, vel, depth = _random_case(rng, cfg, 3)
    for d in (depth, None):
        _assert_same(hard(counts, vel, d), soft(counts, vel, d))
    assert soft.to_config() == cfg


def _grad_case():
    """A dense random epoch whose membranes sit within a few events of θ (velocity bins 2, 3
    and 4, depth bins 0…4), so every kernel tap, indexed table entry and θ gets gradient."""
    cfg = FilterConfig(height=12, width=16, span=5, epoch_us=ONE_SECOND_US, depth_step_m=1.0)
    rng = np.random.default_rng(7)
    counts = torch.from_numpy((rng.random((2, 1, 12, 16)) < 0.7).astype(np.int32))
    vel = torch.tensor([[2.5, 3.5], [4.2, 2.1]], dtype=torch.float64)
    depth = torch.from_numpy(rng.choice([np.nan, 0.0, 1.5, 2.5, 3.5, 4.5], size=(2, 1, 12, 16)))
    return cfg, counts, vel, depth


@pytest.mark.parametrize(("kind", "slope"), [("fast_sigmoid", 1.0), ("fast_sigmoid", 25.0),
                                             ("atan", 2.0), ("straight_through", 1.0)])
def test_gradients_reach_kernels_indexed_table_entries_and_threshold(kind, slope):
    cfg, counts, vel, depth = _grad_case()
    m = EgoMotionFilter(cfg, learnable=True, surrogate=SurrogateSpike(kind, slope))
    out = m(counts, vel, depth)
    loss = out.s3.sum() + 0.1 * (out.s_h.sum() + out.s_v.sum())
    loss.backward()
    grads = {n: p.grad for n, p in m.named_parameters()}
    for name, g in grads.items():
        assert g is not None and torch.isfinite(g).all(), name
    assert (grads["span_h_raw"] != 0).all() and (grads["span_v_raw"] != 0).all()
    assert grads["threshold_raw"] != 0
    # velocity bins used: 2, 3, 4, 2 → raw entries 1, 2, 3 (raw k−1 is V[k]); V[0] is fixed.
    gv = grads["velocity_table_raw"]
    assert (gv[[1, 2, 3]] != 0).all()
    assert (gv[[0, 4]] == 0).all()  # V[1], V[5] unused (span 5 → V[0 … 5])
    # depth bins used: 0 (unknown, fixed), 1, 2, 3, 4 → raw entries 0…3; D[1] = D[0] = 0 is a tie
    # that cummax resolves to the later entry, so D[1] still gets its own gradient.
    gd = grads["depth_table_raw"]
    assert (gd[:4] != 0).all()
    assert (gd[4:] == 0).all()
    # Inhibition lowers the membrane: more inhibition → fewer spikes → dL/dV ≤ 0 … and a
    # higher threshold too.
    assert (gv <= 0).all() and (gd <= 0).all() and grads["threshold_raw"] < 0


def test_constraints_hold_after_steps_that_push_weights_negative():
    cfg, counts, vel, depth = _grad_case()
    m = EgoMotionFilter(cfg, learnable=True)
    shapes = {n: p.shape for n, p in m.named_parameters()}
    v0 = m.velocity_table_first.clone()
    d0 = m.depth_table_first.clone()
    opt = torch.optim.SGD(m.parameters(), lr=0.9)
    sign = torch.tensor([(-1.0) ** k for k in range(cfg.k_d)], dtype=torch.float64)
    for _ in range(6):
        opt.zero_grad()
        w_h, w_v = m.span_weights
        loss = (w_h.sum() + w_v.sum() + m.velocity_table.sum() + 40.0 * m.threshold
                + (sign * m.depth_table_raw).sum() * 30.0)
        out = m(counts, vel, depth)
        (loss + out.s3.sum()).backward()
        opt.step()
    assert (m.span_h_raw < 0).any() and (m.velocity_table_raw < 0).any()  # pushed negative
    assert {n: p.shape for n, p in m.named_parameters()} == shapes  # support unchanged
    p = m.effective_parameters()
    assert (p["span_h"] >= 0).all() and (p["span_v"] >= 0).all()
    for table in (p["velocity_table"], p["depth_table"]):
        assert (table >= 0).all() and (torch.diff(table) >= 0).all()
    assert p["velocity_table"][0] == v0[0] and p["depth_table"][0] == d0[0]
    assert p["threshold"] < 0  # θ is free
    # The raw depth increments alternate, the effective table is still monotone.
    assert (torch.diff(m.depth_table_raw.detach()) < 0).any()
    out = m(counts, vel, depth)
    assert torch.isfinite(out.position).all()


def test_learned_tables_and_threshold_round_trip_through_to_config():
    cfg, counts, vel, depth = _grad_case()
    m = EgoMotionFilter(cfg, learnable=True)
    m.span_h_raw.requires_grad_(False)
    m.span_v_raw.requires_grad_(False)
    opt = torch.optim.Adam([m.velocity_table_raw, m.depth_table_raw, m.threshold_raw], lr=0.37)
    for _ in range(5):
        opt.zero_grad()
        out = m(counts, vel, depth)
        (out.s3.sum() - 0.5 * out.s_h.sum()).backward()
        opt.step()
    learned = m.to_config()
    assert learned.velocity_table != cfg.velocity_table
    assert learned.velocity_table[1] % 1 != 0  # non-integer values, copied exactly
    assert learned.threshold == m.threshold.item()
    out = m(counts, vel, depth)
    for b in range(2):
        ref = algorithm1(counts[b, 0].numpy(), float(vel[b, 0]), float(vel[b, 1]),
                         depth[b, 0].numpy(), learned)
        assert _map(out.s3[b:b + 1]).tolist() == ref.s3.tolist()
        assert out.row_hist[b].tolist() == ref.row_hist.tolist()
        assert out.position[b].tolist() == ref.position.tolist()
    # A hard-coded module built from the learned config, and a learnable one, match it.
    _assert_same(out, EgoMotionFilter(learned)(counts, vel, depth))
    _assert_same(out, EgoMotionFilter(learned, learnable=True)(counts, vel, depth))


def test_to_config_refuses_non_unit_kernels():
    cfg = FilterConfig(height=4, width=5, span=3)
    m = EgoMotionFilter(cfg, learnable=True, span_weights=([1, 0.5, 1], [1, 1, 1]))
    with pytest.raises(ValueError, match="span_h"):
        m.to_config()
    assert m.to_config(check_kernels=False) == cfg
    assert m.span_weights[0].tolist() == [1.0, 0.5, 1.0]


@pytest.mark.parametrize("learnable", [False, True])
def test_span_weights_are_the_taps(learnable):
    """w_h[k] weighs the pixel k px to the left, w_v[k] the pixel k px below: one event at
    (3, 3) gives E_h[3, 3 + k] = w_h[k] and E_v[3 − k, 3] = w_v[k]; thresholds just below each
    weight reveal which neuron got which tap."""
    counts = np.zeros((7, 7), dtype=np.int32)
    counts[3, 3] = 1
    weights = ([2.0, 3.0, 5.0], [7.0, 11.0, 13.0])
    for theta, cols, rows in [(1.5, [3, 4, 5], [1, 2, 3]), (2.5, [4, 5], [1, 2, 3]),
                              (4.5, [5], [1, 2, 3]), (6.5, [], [1, 2, 3]),
                              (10.5, [], [1, 2]), (12.5, [], [1]), (13.0, [], [])]:
        cfg = FilterConfig(height=7, width=7, span=3, threshold=theta)
        m = EgoMotionFilter(cfg, learnable=learnable, span_weights=weights)
        out = _run(m, counts, [0.0, 0.0])
        s_h, s_v = _map(out.s_h), _map(out.s_v)
        assert np.argwhere(s_h).tolist() == [[3, c] for c in cols], theta
        assert np.argwhere(s_v).tolist() == [[r, 3] for r in rows], theta


# ---- batching, serialization, validation -------------------------------------------------------


@pytest.mark.parametrize("learnable", [False, True])
def test_batch_equals_single_calls(learnable):
    rng = np.random.default_rng(11)
    cfg = FilterConfig(height=13, width=21, span=6, hist_bin=3)
    m = EgoMotionFilter(cfg, learnable=learnable)
    counts, vel, depth = _random_case(rng, cfg, 5)
    batch = m(counts, vel, depth)
    for b in range(5):
        one = m(counts[b:b + 1], vel[b:b + 1], depth[b:b + 1])
        for name in batch._fields:
            assert torch.equal(getattr(batch, name)[b:b + 1].detach(),
                               getattr(one, name).detach()), name


def _trained(cfg, counts, vel, depth):
    m = EgoMotionFilter(cfg, learnable=True, surrogate=SurrogateSpike("atan", 2.0))
    opt = torch.optim.SGD(m.parameters(), lr=0.3)
    for _ in range(3):
        opt.zero_grad()
        out = m(counts, vel, depth)
        (out.s3.sum() - out.s_h.sum()).backward()
        opt.step()
    return m


def test_state_dict_and_torch_save_round_trips(tmp_path):
    cfg, counts, vel, depth = _grad_case()
    m = _trained(cfg, counts, vel, depth)
    want = m(counts, vel, depth)
    assert not torch.equal(m.span_h_raw.detach(), torch.ones(cfg.span, dtype=torch.float64))

    fresh = EgoMotionFilter(cfg, learnable=True)
    fresh.load_state_dict(m.state_dict())
    _assert_same(want, fresh(counts, vel, depth))

    path = tmp_path / "filter_state.pt"
    torch.save(m.state_dict(), path)
    state = torch.load(path, weights_only=True)
    fresh = EgoMotionFilter(cfg, learnable=True)
    fresh.load_state_dict(state)
    _assert_same(want, fresh(counts, vel, depth))
    # The keys are the same in both modes: the learned state loads into a hard-coded filter.
    hard = EgoMotionFilter(cfg)
    hard.load_state_dict(state)
    _assert_same(want, hard(counts, vel, depth))

    # The whole module pickles (no closures inside); full-object loading needs weights_only=False.
    whole = tmp_path / "filter.pt"
    torch.save(m, whole)
    loaded = torch.load(whole, weights_only=False)
    assert loaded.learnable and loaded.spike.kind == "atan"
    _assert_same(want, loaded(counts, vel, depth))
    buf = io.BytesIO()
    pickle.dump(m, buf)
    _assert_same(want, pickle.loads(buf.getvalue())(counts, vel, depth))


@pytest.mark.parametrize("learnable", [False, True])
def test_conv_and_shift_excitation_agree(learnable):
    rng = np.random.default_rng(9)
    for span in (1, 4, 12, 40):  # 40 > the sensor: taps outside see zero padding
        cfg = FilterConfig(height=17, width=33, span=span, binarize=False, hist_bin=3)
        counts, vel, depth = _random_case(rng, cfg, 2)
        a = EgoMotionFilter(cfg, learnable=learnable, excitation="shift")(counts, vel, depth)
        b = EgoMotionFilter(cfg, learnable=learnable, excitation="conv")(counts, vel, depth)
        _assert_same(a, b)
        ref = algorithm1(counts[1, 0].numpy(), *map(float, vel[1]), depth[1, 0].numpy(), cfg)
        assert _map(a.s3[1:]).tolist() == ref.s3.tolist()


def test_float32_is_exact_for_integer_weights():
    rng = np.random.default_rng(5)
    cfg = FilterConfig(height=20, width=25, span=7, binarize=False, hist_bin=3)
    counts, vel, depth = _random_case(rng, cfg, 3)
    m64 = EgoMotionFilter(cfg)
    m32 = EgoMotionFilter(cfg, dtype=torch.float32)
    a, b = m64(counts, vel, depth), m32(counts, vel, depth)
    assert b.s3.dtype == torch.float32
    for name in a._fields:
        assert torch.equal(getattr(a, name).double() if name != "found" else a.found,
                           getattr(b, name).double() if name != "found" else b.found), name
    _assert_same(m64.float()(counts, vel, depth), b)


def test_bad_inputs_raise_value_error():
    cfg = FilterConfig(height=6, width=8, span=3)
    m = EgoMotionFilter(cfg)
    good = torch.zeros(2, 1, 6, 8, dtype=torch.int32)
    vel = torch.zeros(2, 2)
    m(good, vel)  # fine
    with pytest.raises(ValueError, match=r"\(B, 1, 6, 8\)"):
        m(torch.zeros(2, 1, 8, 6), vel)  # H/W swapped
    with pytest.raises(ValueError, match="counts must have shape"):
        m(torch.zeros(2, 2, 6, 8), vel)
    with pytest.raises(ValueError, match="counts must have shape"):
        m(torch.zeros(6, 8), vel)
    with pytest.raises(ValueError, match="velocity must have shape"):
        m(good, torch.zeros(2, 3))
    with pytest.raises(ValueError, match="velocity must have shape"):
        m(good, torch.zeros(2))
    with pytest.raises(ValueError, match="velocity must have shape"):
        m(good, torch.zeros(3, 2))  # batch mismatch
    with pytest.raises(ValueError, match="NaN"):
        m(good, torch.tensor([[0.0, float("nan")], [0.0, 0.0]]))
    neg = good.clone()
    neg[1, 0, 2, 3] = -1
    with pytest.raises(ValueError, match="non-negative"):
        m(neg, vel)
    with pytest.raises(ValueError, match="non-finite"):
        m(torch.full((2, 1, 6, 8), float("inf")), vel)
    with pytest.raises(ValueError, match="depth must have shape"):
        m(good, vel, torch.zeros(2, 6, 8))
    with pytest.raises(ValueError, match="counts must be a tensor"):
        m([[0]], vel)
    with pytest.raises(ValueError, match="FilterConfig"):
        EgoMotionFilter({"height": 6, "width": 8})
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        EgoMotionFilter(cfg, span_weights=([1, 1], [1, 1, 1]))
    with pytest.raises(ValueError, match="≥ 0"):
        EgoMotionFilter(cfg, learnable=True, span_weights=([1, -1, 1], [1, 1, 1]))
    with pytest.raises(ValueError, match="dtype"):
        EgoMotionFilter(cfg, dtype=torch.int32)
    with pytest.raises(ValueError, match="excitation"):
        EgoMotionFilter(cfg, excitation="fft")
