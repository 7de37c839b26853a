"""ONNX export: onnxruntime against torch (identical for integer weights, within the stated
tolerance for learned ones), dynamic batch, options, detector boxes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spikefuse.export.onnx import (
    DETECTOR_BOX_TOL_PX,
    FILTER_OUTPUTS,
    FLOAT64_MEMBRANE_TOL,
    detector_to_onnx,
    graph_inputs,
    run_detector_session,
    run_filter_session,
    session,
    to_onnx,
)
from spikefuse.snn.config import FilterConfig, depth_bins, velocity_bin
from spikefuse.snn.module import EgoMotionFilter
from tests.export import SMALL, learned_filter, random_inputs


def _torch(module, counts, vel, depth):
    with torch.no_grad():
        return module(torch.from_numpy(counts), torch.from_numpy(vel),
                      None if depth is None else torch.from_numpy(depth))


def _assert_identical(ort_out, torch_out):
    for name in torch_out._fields:
        got, want = getattr(ort_out, name), getattr(torch_out, name).numpy()
        assert got.dtype == want.dtype and got.shape == want.shape, name
        assert np.array_equal(got, want), name


@pytest.fixture(scope="module")
def hard_coded(tmp_path_factory):
    module = EgoMotionFilter(SMALL)
    path = to_onnx(module, tmp_path_factory.mktemp("onnx") / "filter.onnx", (64, 48), batch=2)
    return module, session(path, threads=1), path


def test_graph_interface(hard_coded):
    _, sess, path = hard_coded
    assert graph_inputs(path) == [("counts", ["batch", 1, 48, 64]), ("velocity", ["batch", 2]),
                                  ("depth", ["batch", 1, 48, 64])]
    assert [o.name for o in sess.get_outputs()] == list(FILTER_OUTPUTS)


@pytest.mark.parametrize("batch", [1, 3])
def test_hard_coded_identical_to_torch_any_batch(hard_coded, batch):
    module, sess, _ = hard_coded
    counts, vel, depth = random_inputs(SMALL, batch, seed=batch)
    ref = _torch(module, counts, vel, depth)
    _assert_identical(run_filter_session(sess, counts, vel, depth), ref)
    if batch == 3:
        assert bool(ref.found.any()) and not bool(ref.found.all())


def test_hand_case_through_onnx(hard_coded):
    """A 10-px run on row 20 (x 30…39) and a 3×3 block (rows 5…7, x 2…4), s = 10, β = 10,
    no depth inhibition (bin 0, D[0] = 0), θ = 0, computed by hand."""
    module, sess, _ = hard_coded
    counts = np.zeros((1, 1, 48, 64), np.int32)
    counts[0, 0, 20, 30:40] = 1
    counts[0, 0, 5:8, 2:5] = 2
    depth = np.zeros((1, 1, 48, 64))
    out = run_filter_session(sess, counts, np.zeros((1, 2)), depth)
    # E_h > 0 from the run's first pixel to 9 px past its last; E_v > 0 on the run and the 9
    # rows above it
    assert np.flatnonzero(out.s_h[0, 0, 20]).tolist() == list(range(30, 49))
    assert np.flatnonzero(out.s_v[0, 0, :, 30]).tolist() == list(range(11, 21))
    assert out.s3[0, 0].sum() == 10 + 9
    assert out.row_hist[0].tolist() == [9, 0, 10, 0, 0]
    assert out.col_hist[0].tolist() == [9, 0, 0, 10, 0, 0, 0]
    assert out.position[0].tolist() == [34.5, 24.5] and bool(out.found[0])
    # v_h in bin 2 (2.5 px per epoch): S_h needs E_h ≥ 3 — x 32…46 on the run, x 4…11 in the
    # block; with S_v (x 30…39 and x 2…4) 8 + 3 layer-3 spikes
    vel = np.array([[2.5e6 / 3780, 0.0]])
    out = run_filter_session(sess, counts, vel, depth)
    assert np.flatnonzero(out.s_h[0, 0, 20]).tolist() == list(range(32, 47))
    assert np.flatnonzero(out.s_h[0, 0, 6]).tolist() == list(range(4, 12))
    assert out.s3[0, 0].sum() == 11 and out.col_hist[0].tolist() == [3, 0, 0, 8, 0, 0, 0]
    _assert_identical(out, _torch(module, counts, vel, depth))


def test_options_no_depth_no_maps(tmp_path):
    cfg = FilterConfig(height=17, width=29, span=4, hist_bin=3, min_activity=2)
    module = EgoMotionFilter(cfg)
    path = to_onnx(module, tmp_path / "f.onnx", depth=False, maps=False)
    sess = session(path)
    assert [i.name for i in sess.get_inputs()] == ["counts", "velocity"]
    assert len(sess.get_outputs()) == 4
    counts, vel, _ = random_inputs(cfg, 2, seed=4)
    got = run_filter_session(sess, counts, vel)
    ref = _torch(module, counts, vel, None)
    assert got.s_h is None
    for i in range(4):
        assert np.array_equal(got[i], ref[i].numpy())
    with pytest.raises(ValueError, match="has no depth"):
        run_filter_session(sess, counts, vel, np.zeros((2, 1, 17, 29)))


@pytest.mark.parametrize("excitation", ["shift", "conv"])
def test_float32_identical_for_integer_weights(tmp_path, excitation):
    module = EgoMotionFilter(SMALL, dtype=torch.float32, excitation=excitation)
    sess = session(to_onnx(module, tmp_path / "f32.onnx"))
    counts, vel, depth = random_inputs(SMALL, 2, seed=8)
    out = run_filter_session(sess, counts, vel, depth)
    assert out.s3.dtype == np.float32
    _assert_identical(out, _torch(module, counts, vel, depth))


def test_learned_weights_within_tolerance(tmp_path):
    """Learned, non-integer float64 weights: spikes agree wherever the membrane is further than
    FLOAT64_MEMBRANE_TOL from θ (measured: everywhere, the outputs are identical here)."""
    module = learned_filter(SMALL, seed=1)
    sess = session(to_onnx(module, tmp_path / "learned.onnx"))
    counts, vel, depth = random_inputs(SMALL, 3, seed=21)
    counts = counts.clip(max=1) * 3  # several events per pixel (binarize makes it 1)
    got = run_filter_session(sess, counts, vel, depth)
    ref = _torch(module, counts, vel, depth)
    with torch.no_grad():
        e_h, _ = module._excitation(torch.from_numpy(counts).double().clamp(max=1))
        kv = torch.tensor([velocity_bin(v, SMALL) for v in vel[:, 0]])
        i_d = torch.stack([module.depth_table[torch.from_numpy(depth_bins(d[0], SMALL))]
                           for d in depth])[:, None]
        u_h = e_h - module.velocity_table[kv].view(-1, 1, 1, 1) - i_d - module.threshold
    clear = (u_h.abs() > FLOAT64_MEMBRANE_TOL).numpy()
    assert np.array_equal(got.s_h[clear], ref.s_h.numpy()[clear])
    assert bool(ref.found.any())
    # measured: bit-identical (binarized products are exact; only the additions round, in
    # the same order)
    _assert_identical(got, ref)


def test_bad_exports(tmp_path):
    with pytest.raises(ValueError, match="float64 Conv"):
        to_onnx(EgoMotionFilter(SMALL, excitation="conv"), tmp_path / "x.onnx")
    with pytest.raises(ValueError, match="differs"):
        to_onnx(EgoMotionFilter(SMALL), tmp_path / "x.onnx", (48, 64))
    with pytest.raises(ValueError, match="batch"):
        to_onnx(EgoMotionFilter(SMALL), tmp_path / "x.onnx", batch=0)
    with pytest.raises(ValueError, match="EgoMotionFilter"):
        to_onnx(torch.nn.Identity(), tmp_path / "x.onnx")


def test_detector_boxes_close_to_torch(tmp_path):
    from spikefuse.detect import build_detector

    torch.manual_seed(0)
    model = build_detector("fcos_tiny", min_size=96, max_size=128, score_thresh=0.0,
                           detections_per_img=10)
    model.train()
    path = detector_to_onnx(model, tmp_path / "det.onnx", (128, 96))
    assert model.training  # mode restored
    model.eval()
    sess = session(path)
    for seed in (1, 2):
        image = torch.from_numpy(np.random.default_rng(seed).random((3, 96, 128),
                                                                    dtype=np.float32))
        with torch.no_grad():
            ref = model([image])[0]
        got = run_detector_session(sess, image.numpy())
        assert got["boxes"].shape == tuple(ref["boxes"].shape) and len(got["boxes"]) == 10
        # match each box to torch's nearest of the same label (top-k ties may reorder)
        for box, label in zip(got["boxes"], got["labels"], strict=True):
            same = ref["boxes"][ref["labels"] == int(label)].numpy()
            assert np.abs(same - box).max(axis=1).min() <= DETECTOR_BOX_TOL_PX
        assert np.allclose(np.sort(got["scores"]), np.sort(ref["scores"].numpy()), atol=1e-5)
    with pytest.raises(ValueError, match="opset"):
        detector_to_onnx(model, tmp_path / "d.onnx", (128, 96), opset=10)
