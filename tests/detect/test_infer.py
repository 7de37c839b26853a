"""FrameDetector: frames in, the fusion's Detection out."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spikefuse.detect import build_detector, save_detector
from spikefuse.detect.infer import FrameDetector, default_checkpoint, rgb_to_tensor


@pytest.fixture
def tiny_model():
    torch.manual_seed(0)
    return build_detector("fcos_tiny", min_size=64, max_size=96, score_thresh=0.0).eval()


def test_frame_detector_thresholds_and_box(tiny_model):
    rgb = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    with torch.inference_mode():
        raw = tiny_model([rgb_to_tensor(rgb)])[0]
    keep = raw["labels"] == 1
    top = float(raw["scores"][keep].max())
    det = FrameDetector(tiny_model, score_threshold=0.0)(rgb)
    assert det.found and det.score == pytest.approx(top)
    x0, y0, x1, y1 = det.box
    assert 0 <= x0 <= x1 <= 96 and 0 <= y0 <= y1 <= 64
    strict = FrameDetector(tiny_model, score_threshold=1.0)(rgb)
    assert not strict.found and strict.box == pytest.approx(det.box)  # box kept, not claimed


def test_from_checkpoint_round_trip_and_latency(tmp_path, tiny_model):
    path = save_detector(tiny_model, tmp_path / "m.pt", "fcos_tiny", min_size=64, max_size=96,
                         score_thresh=0.0)
    rgb = np.full((64, 96, 3), 128, dtype=np.uint8)
    a = FrameDetector(tiny_model, 0.0)(rgb)
    b = FrameDetector.from_checkpoint(path, 0.0)(rgb)
    assert a == b
    c = FrameDetector.from_checkpoint(path, 0.0, threads=1)(rgb)  # other threads: float noise
    assert c.found and c.box == pytest.approx(a.box, abs=1e-3)
    assert torch.get_num_threads() >= 1
    assert FrameDetector(tiny_model).measure_latency_ms((96, 64), repeats=2) > 0


def test_bad_input():
    with pytest.raises(ValueError, match="uint8"):
        rgb_to_tensor(np.zeros((4, 4, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="score_threshold"):
        FrameDetector(torch.nn.Identity(), score_threshold=2.0)


def test_default_checkpoint_missing_says_how_to_train(tmp_path, monkeypatch):
    from spikefuse.detect import infer

    monkeypatch.setattr(infer, "DEFAULT_CHECKPOINT", tmp_path / "absent.pt")
    with pytest.raises(ValueError, match="configs/detector/default.yaml"):
        default_checkpoint()


def test_resolve_verifier_pairs_the_shipped_verifier_with_the_shipped_detector(tmp_path):
    from spikefuse.detect.infer import DEFAULT_CHECKPOINT, DEFAULT_VERIFIER, resolve_verifier

    assert resolve_verifier("auto", None) == DEFAULT_VERIFIER
    assert resolve_verifier("auto", DEFAULT_CHECKPOINT) == DEFAULT_VERIFIER
    assert resolve_verifier("auto", tmp_path / "mine.pt") is None  # another detector: none
    assert resolve_verifier("none", None) is None and resolve_verifier(None, None) is None
    assert resolve_verifier(DEFAULT_VERIFIER, tmp_path / "mine.pt") == DEFAULT_VERIFIER
    with pytest.raises(ValueError, match="does not exist"):
        resolve_verifier(tmp_path / "missing.pt", None)


def test_shipped_detector_comes_with_its_verifier():
    from spikefuse.detect.verify import VerifierEnsemble

    det = FrameDetector.from_checkpoint()
    assert isinstance(det.verifier, VerifierEnsemble) and not det.verifier.training
    assert len(det.verifier.members) == 2 and det.verifier.flip
    assert FrameDetector.from_checkpoint(verifier="none").verifier is None
