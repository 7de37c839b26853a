"""``train/train_verifier.py`` end to end on a tiny drone-videos folder: mining (with the
background negatives and their cache), a Lightning fit, the saved verifier."""

from __future__ import annotations

import pytest
import torch

from spikefuse.detect import build_detector, save_detector
from spikefuse.detect.verify import load_verifier
from tests.conftest import load_script
from tests.detect import make_tiny_layout


@pytest.fixture(scope="module")
def script():
    return load_script("train/train_verifier.py")


def test_mines_background_negatives_trains_and_reuses_the_cache(tmp_path, script):
    root = make_tiny_layout(tmp_path / "videos")
    torch.manual_seed(0)
    model = build_detector("fcos_tiny", min_size=64, max_size=96, score_thresh=0.0)
    ckpt = save_detector(model, tmp_path / "det.pt", "fcos_tiny", min_size=64, max_size=96,
                         score_thresh=0.0)
    out = tmp_path / "run"
    argv = ["--root", str(root), "--detector", str(ckpt), "--out", str(out),
            "--frame-stride", "2", "--epochs", "1", "--width", "2", "--crop-size", "16",
            "--min-side", "8", "--background-copies", "1", "--threads", "1",
            "--batch-size", "16"]
    assert script.main(argv) == 0
    bg = torch.load(out / "crops_train_background.pt", weights_only=True)
    n = bg["labels"].numel()
    # one background window per training frame (5 labelled frames at stride 2 per video)
    assert 1 <= n <= 5 * 4
    assert bool((bg["labels"] == 0).all()) and bool((bg["source"] == 4).all())
    assert bg["crops"].shape == (n, 3, 16, 16) and bg["crops"].dtype == torch.uint8
    verifier = load_verifier(out / "verifier.pt")
    assert verifier.crop_size == 16 and verifier.width == 2
    saved = torch.load(out / "verifier.pt", weights_only=True)
    assert saved["meta"]["background_copies"] == 1
    # the same settings read the cache instead of mining again
    stamp = (out / "crops_train_background.pt").stat().st_mtime_ns
    assert script.main(argv) == 0
    assert (out / "crops_train_background.pt").stat().st_mtime_ns == stamp


def test_rejects_negative_background_copies(tmp_path, script, capsys):
    with pytest.raises(SystemExit):
        script.main(["--out", str(tmp_path), "--background-copies", "-1"])
    assert "--background-copies must be ≥ 0" in capsys.readouterr().err
