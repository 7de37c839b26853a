"""Fixed point: quantization (hand cases, error bound), the integer reference against the float
implementations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from spikefuse.export.fixed_point import (
    MAX_FRAC_BITS,
    choose_frac_bits,
    fixed_point_epoch,
    membrane_error_bound,
    quantize_filter,
)
from spikefuse.snn.config import FilterConfig, depth_bins, velocity_bin
from spikefuse.snn.reference import algorithm1
from tests.export import SMALL, learned_filter, random_inputs


def _same(a, b):
    for name in a._fields:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert np.array_equal(x, y), name


def _torch_out(module, counts, vel, depth):
    with torch.no_grad():
        out = module(torch.from_numpy(counts), torch.from_numpy(vel),
                     None if depth is None else torch.from_numpy(depth))
    return out


def test_hard_coded_filter_is_lossless_at_every_format():
    cfg = FilterConfig(height=8, width=9)
    for f in (0, 3, 8, MAX_FRAC_BITS):
        qf, err = quantize_filter(cfg, f)
        assert err == 0.0 and qf.max_abs_error == 0.0
        assert qf.span_h == qf.span_v == (1 << f,) * cfg.span
        assert qf.velocity_table == tuple(k << f for k in range(cfg.span + 1))
        assert qf.depth_table[-1] == 600 << f  # floor(exp(6.4)) - 1
        assert qf.threshold == 0 and qf.unit_kernels
        assert qf.cfg == cfg  # dequantized = the original
    assert choose_frac_bits(cfg) == 0


def test_hand_quantization():
    cfg = FilterConfig(height=4, width=4, span=2, velocity_table=(0.0, 0.3, 1.2),
                       depth_table=(0.25, 0.25, 2.0), threshold=-0.4)
    qf, err = quantize_filter(cfg, 2, span_weights=([0.9, 0.125], [1.0, 0.4]))
    # x4: 0.3 -> 1.2 -> 1, 1.2 -> 4.8 -> 5; 0.9 -> 3.6 -> 4; 0.125 -> 0.5 -> 0 (ties to even);
    # 0.4 -> 1.6 -> 2; theta: floor(-1.6) = -2
    assert qf.velocity_table == (0, 1, 5)
    assert qf.depth_table == (1, 1, 8)
    assert qf.span_h == (4, 0) and qf.span_v == (4, 2)
    assert qf.threshold == -2
    assert qf.cfg.velocity_table == (0.0, 0.25, 1.25) and qf.cfg.threshold == -0.5
    assert qf.errors["velocity_table"] == pytest.approx(0.05)
    assert qf.errors["span"] == pytest.approx(0.125)
    assert qf.errors["threshold"] == pytest.approx(0.1)
    assert err == pytest.approx(0.125)
    assert not qf.unit_kernels
    # 0.125 needs 3 fractional bits, 0.3 none up to 16: the default
    assert choose_frac_bits(cfg, span_weights=([0.9, 0.125], [1.0, 0.4])) == 8
    assert choose_frac_bits(dataclasses.replace(cfg, velocity_table=(0, 0.5, 1.25)),
                            span_weights=([1.0, 0.125], [1.0, 0.5])) == 3


def test_potential_saturation_value():
    cfg = FilterConfig(height=3, width=3, span=3, velocity_table=(0, 1), depth_table=(0, 2))
    qf, _ = quantize_filter(cfg, 0)
    assert qf.potential_max() == 3  # binarize: the kernel sum (3) < T_max + 1 = 1 + 2 + 0 + 1
    qf, _ = quantize_filter(dataclasses.replace(cfg, binarize=False), 0)
    assert qf.potential_max() == 4
    qf, _ = quantize_filter(dataclasses.replace(cfg, binarize=False, threshold=-9.0), 0)
    assert qf.potential_max() == 1  # every neuron spikes anyway


@pytest.mark.parametrize("frac_bits", [4, 8, 12])
def test_learned_quantization_error_is_bounded(frac_bits):
    m = learned_filter(SMALL, seed=frac_bits)
    qf, err = quantize_filter(m, frac_bits)
    half = 2.0 ** -(frac_bits + 1)
    for group in ("span", "velocity_table", "depth_table"):
        assert 0 < qf.errors[group] <= half, group
    assert 0 <= qf.errors["threshold"] < 2.0 ** -frac_bits
    assert err == max(qf.errors.values())
    # the dequantized values are on the grid, monotone, V[0] = 0
    v = np.asarray(qf.cfg.velocity_table)
    assert v[0] == 0 and np.all(np.diff(v) >= 0) and np.all(v * (1 << frac_bits) % 1 == 0)
    p = m.effective_parameters()
    w_h, _ = qf.span_weights()
    assert np.abs(w_h - p["span_h"].numpy()).max() <= half


def test_quantized_decisions_match_learned_away_from_the_margin():
    """Spikes of the quantized filter equal the learned float filter's wherever the learned
    membrane is further from θ than the propagated quantization bound."""
    m = learned_filter(SMALL, seed=3)
    qf, _ = quantize_filter(m, 6)
    q = qf.module()
    counts, vel, depth = random_inputs(SMALL, 4, seed=11)
    a = _torch_out(m, counts, vel, depth)
    b = _torch_out(q, counts, vel, depth)
    # the learned membranes, recomputed from the module's own pieces
    with torch.no_grad():
        e_h, e_v = m._excitation(torch.from_numpy(counts).double().clamp(max=1))
        kv = torch.tensor([[velocity_bin(v, SMALL) for v in row] for row in vel])
        vt, dt = m.velocity_table, m.depth_table
        i_d = torch.stack([dt[torch.from_numpy(depth_bins(d[0], SMALL))] for d in depth])[:, None]
        u_h = e_h - vt[kv[:, 0]].view(-1, 1, 1, 1) - i_d - m.threshold
        u_v = e_v - vt[kv[:, 1]].view(-1, 1, 1, 1) - i_d - m.threshold
    bound = membrane_error_bound(qf) + 2.0 ** -qf.frac_bits
    for name, u in (("s_h", u_h), ("s_v", u_v)):
        clear = u.abs() > bound
        assert torch.equal(getattr(a, name)[clear], getattr(b, name)[clear]), name
        differ = int((getattr(a, name) != getattr(b, name)).sum())
        assert differ <= int((~clear).sum())
    assert int(clear.sum()) > 0.9 * clear.numel()  # the margin is thin


def test_threshold_floor_is_decision_exact():
    """With integer tables, θ = 0.37 at F = 0 (θ_q = 0) decides exactly as the float filter."""
    cfg = FilterConfig(height=20, width=30, span=4, threshold=0.37, hist_bin=3)
    qf, _ = quantize_filter(cfg, 0)
    assert qf.threshold == 0 and qf.errors["threshold"] == pytest.approx(0.37)
    counts, vel, depth = random_inputs(cfg, 5, seed=2)
    for i in range(5):
        _same(algorithm1(counts[i, 0], vel[i, 0], vel[i, 1], depth[i, 0], cfg),
              algorithm1(counts[i, 0], vel[i, 0], vel[i, 1], depth[i, 0], qf.cfg))


@pytest.mark.parametrize("binarize", [True, False])
def test_integer_reference_equals_algorithm1(binarize):
    cfg = FilterConfig(height=23, width=37, span=6, binarize=binarize, hist_bin=4,
                       threshold=1.0 if binarize else 3.0)
    qf, _ = quantize_filter(cfg, 0)
    counts, vel, depth = random_inputs(cfg, 6, seed=5)
    counts[0, 0, 3, 4] = 1000  # saturates without binarize
    for i in range(6):
        d = None if i == 1 else depth[i, 0]
        kv = (velocity_bin(vel[i, 0], cfg), velocity_bin(vel[i, 1], cfg))
        got = fixed_point_epoch(counts[i, 0], kv, None if d is None else depth_bins(d, cfg), qf)
        _same(got, algorithm1(counts[i, 0], vel[i, 0], vel[i, 1], d, cfg))


def test_integer_reference_equals_the_dequantized_module():
    m = learned_filter(SMALL, seed=7)
    qf, _ = quantize_filter(m, 8)
    counts, vel, depth = random_inputs(SMALL, 4, seed=9)
    ref = _torch_out(qf.module(), counts, vel, depth)
    n_s3 = 0
    for i in range(4):
        kv = (velocity_bin(vel[i, 0], SMALL), velocity_bin(vel[i, 1], SMALL))
        got = fixed_point_epoch(counts[i, 0], kv, depth_bins(depth[i, 0], SMALL), qf)
        assert np.array_equal(got.s_h, ref.s_h[i, 0].numpy() > 0)
        assert np.array_equal(got.s3, ref.s3[i, 0].numpy() > 0)
        assert np.array_equal(got.col_hist, ref.col_hist[i].numpy())
        assert np.array_equal(got.position, ref.position[i].numpy())
        n_s3 += int(got.s3.sum())
    assert n_s3 > 0


def test_bad_arguments():
    with pytest.raises(ValueError, match="frac_bits"):
        quantize_filter(SMALL, MAX_FRAC_BITS + 1)
    with pytest.raises(ValueError, match="frac_bits"):
        quantize_filter(SMALL, True)
    with pytest.raises(ValueError, match="FilterConfig or an EgoMotionFilter"):
        quantize_filter("filter")
    with pytest.raises(ValueError, match="span_weights w_h"):
        quantize_filter(SMALL, span_weights=([1.0], [1.0]))
    with pytest.raises(ValueError, match="read from the module"):
        quantize_filter(learned_filter(SMALL), span_weights=([1.0] * 10, [1.0] * 10))
    qf, _ = quantize_filter(SMALL, 0)
    with pytest.raises(ValueError, match="velocity bins"):
        fixed_point_epoch(np.zeros((48, 64), np.int32), (11, 0), None, qf)
