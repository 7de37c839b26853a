"""NIR export: graph structure, file round trip evaluated by the numpy interpreter against the
reference (exact for the hard-coded filter) and the torch module (learned weights)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from spikefuse.snn.config import FilterConfig
from spikefuse.snn.reference import algorithm1
from tests.export import SMALL, learned_filter, random_inputs

nir = pytest.importorskip("nir", reason="the optional 'nir' package is not installed "
                                        "(pip install nir)")

from spikefuse.export.nir import (  # noqa: E402
    UNMAPPED,
    evaluate_nir,
    nir_inputs,
    read_nir,
    run_nir,
    thermometer,
    to_nir,
)


def _same(a, b):
    for name in a._fields:
        assert np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name))), name


def test_thermometer_hand_case():
    assert thermometer(3, 5).tolist() == [1, 1, 1, 0, 0]
    assert thermometer(0, 2).tolist() == [0, 0]
    t = thermometer(np.array([[0, 2]]), 2)
    assert t.shape == (2, 1, 2) and t[:, 0, 1].tolist() == [1, 1] and t[:, 0, 0].sum() == 0


def test_graph_structure():
    cfg = FilterConfig(height=12, width=20, span=4, hist_bin=4, threshold=0.5,
                       velocity_table=(0, 1, 3, 3, 7))
    g = to_nir(cfg)
    k_h = g.nodes["span_h"].weight[0, 0, 0]
    k_v = g.nodes["span_v"].weight[0, 0, :, 0]
    # 2H: tap s-1-k holds w_h[k] (pixel k to the left); 2V: tap s-1+k (pixel k below)
    assert k_h.tolist() == [1, 1, 1, 1, 0, 0, 0] and k_v.tolist() == [0, 0, 0, 1, 1, 1, 1]
    assert g.nodes["vel_h_inh"].weight.ravel().tolist() == [-1, -2, 0, -4]  # -ΔV
    assert g.nodes["depth_inh"].bias.tolist() == [-0.0]  # -D[0]
    assert float(g.nodes["layer2_h"].v_threshold.max()) == 0.5
    assert isinstance(g.nodes["layer3"], nir.IF) and isinstance(g.nodes["dvs"], nir.Threshold)
    assert json.loads(g.metadata["spikefuse_filter"])["span"] == 4
    assert len(UNMAPPED) >= 5 and any("readout" in u for u in UNMAPPED)
    # no binarize: no DVS threshold node, the counts feed the kernels
    g = to_nir(FilterConfig(height=12, width=20, binarize=False), depth=False)
    assert "dvs" not in g.nodes and "depth" not in g.nodes and ("counts", "span_h") in g.edges


@pytest.mark.parametrize("cfg", [
    SMALL,
    FilterConfig(height=37, width=50, span=7, binarize=False, threshold=2.0, hist_bin=8),
    FilterConfig(height=20, width=31, span=6, hist_bin=1, min_activity=2),
], ids=["64x48", "unbinarized-partial-bins", "beta1"])
def test_round_trip_equals_reference(tmp_path, cfg):
    to_nir(cfg, tmp_path / "f.nir")
    g = read_nir(tmp_path / "f.nir")  # nir.read type-checks the graph
    counts, vel, depth = random_inputs(cfg, 4, seed=cfg.width)
    found = 0
    for i in range(4):
        ref = algorithm1(counts[i, 0], vel[i, 0], vel[i, 1], depth[i, 0], cfg)
        _same(run_nir(g, counts[i, 0], vel[i, 0], vel[i, 1], depth[i, 0], cfg), ref)
        found += ref.found
    assert found >= 1
    g = to_nir(cfg, depth=False)
    ref = algorithm1(counts[0, 0], vel[0, 0], vel[0, 1], None, cfg)
    _same(run_nir(g, counts[0, 0], vel[0, 0], vel[0, 1], None, cfg), ref)


def test_learned_weights_match_the_module(tmp_path):
    """Learned float64 weights: membranes agree to rounding, so spikes agree away from θ (here:
    everywhere — the measured outputs are identical)."""
    m = learned_filter(SMALL, seed=4)
    to_nir(m, tmp_path / "learned.nir")
    g = read_nir(tmp_path / "learned.nir")
    counts, vel, depth = random_inputs(SMALL, 3, seed=5)
    with torch.no_grad():
        ref = m(torch.from_numpy(counts), torch.from_numpy(vel), torch.from_numpy(depth))
    for i in range(3):
        out = run_nir(g, counts[i, 0], vel[i, 0], vel[i, 1], depth[i, 0], SMALL)
        assert np.array_equal(out.s_h, ref.s_h[i, 0].numpy() > 0)
        assert np.array_equal(out.s3, ref.s3[i, 0].numpy() > 0)
        assert np.array_equal(out.row_hist, ref.row_hist[i].numpy())
        assert np.array_equal(out.position, ref.position[i].numpy())


def test_interpreter_errors():
    g = to_nir(FilterConfig(height=6, width=8, span=2))
    inputs = nir_inputs(np.zeros((6, 8), np.int64), 0.0, 0.0, np.zeros((6, 8)),
                        FilterConfig(height=6, width=8, span=2))
    del inputs["depth"]
    with pytest.raises(ValueError, match="missing input 'depth'"):
        evaluate_nir(g, inputs)
    with pytest.raises(ValueError, match="counts must have shape"):
        nir_inputs(np.zeros((5, 8)), 0.0, 0.0, None, FilterConfig(height=6, width=8))
    with pytest.raises(ValueError, match="FilterConfig or an EgoMotionFilter"):
        to_nir(42)
