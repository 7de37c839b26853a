"""eval/detector_thresholds.py: the metrics (hand-computed) and the shipped detector with its
verifier on held-out real videos (a regression floor under docs/results.md's figures)."""

from __future__ import annotations

import math

import pytest

from tests.conftest import load_script

BINS = ("close", "medium", "distant")


@pytest.fixture(scope="module")
def thresholds_script():
    return load_script("eval/detector_thresholds.py")


def test_called_metrics_hand_computed(thresholds_script):
    inf = float("-inf")
    records = [  # (score, hit, has_drone, negative, bin)
        (0.9, True, True, False, "close"),     # called, right
        (0.4, True, True, False, "distant"),   # right box, below 0.5
        (0.8, False, True, False, "medium"),   # called, wrong place
        (inf, False, True, False, "distant"),  # no box
        (0.7, False, False, True, None),       # false drone
        (0.2, False, False, True, None),
        (inf, False, False, True, None),
        (0.6, False, False, False, None),      # drone video without a label: neither
    ]
    m = thresholds_script.called_metrics(records, 0.5, BINS)
    assert m["drone_frames"] == 4 and m["negative_frames"] == 3
    assert m["centre_top"] == pytest.approx(2 / 4)
    assert m["centre_called"] == pytest.approx(1 / 4)
    assert m["false_drone"] == pytest.approx(1 / 3)
    assert m["called_close"] == 1.0 and m["called_medium"] == 0.0 and m["called_distant"] == 0.0
    low = thresholds_script.called_metrics(records, 0.3, BINS)
    assert low["centre_called"] == pytest.approx(2 / 4)
    assert low["false_drone"] == pytest.approx(1 / 3)
    assert math.isnan(thresholds_script.called_metrics([], 0.5, BINS)["false_drone"])


@pytest.mark.slow
def test_shipped_detector_and_verifier_on_held_out_videos(thresholds_script, drone_videos):
    import torch

    from spikefuse.detect.data import DISTANCE_BINS
    from spikefuse.detect.infer import DEFAULT_CHECKPOINT, DEFAULT_VERIFIER
    from spikefuse.detect.verify import load_verifier
    from spikefuse.detect.zoo import load_detector

    torch.set_num_threads(2)
    model = load_detector(None, DEFAULT_CHECKPOINT).eval()
    verifier = load_verifier(DEFAULT_VERIFIER)
    stride = 90
    alone = thresholds_script.called_metrics(
        thresholds_script.score_frames(model, None, str(drone_videos), stride), 0.5,
        DISTANCE_BINS)
    verified = thresholds_script.called_metrics(
        thresholds_script.score_frames(model, verifier, str(drone_videos), stride), 0.5,
        DISTANCE_BINS)
    assert verified["drone_frames"] == alone["drone_frames"] >= 50
    assert verified["negative_frames"] >= 60
    # measured 2026-12-18 at this stride (51 drone, 76 negative frames): verified by the
    # shipped ensemble with the combined score's w = 0.3, 0.882 centre, 0.053 false drones
    # (w = 0.5: 0.863 / 0.053; its first member alone: 0.863 / 0.079); detector alone
    # 0.647 / 0.539 (docs/results.md: every 30th frame)
    assert verified["centre_called"] >= 0.84
    assert verified["false_drone"] <= 0.08
    assert verified["false_drone"] < alone["false_drone"] - 0.3
    assert verified["centre_called"] > alone["centre_called"] + 0.1


def test_all_scores_every_video_of_a_folder(thresholds_script, tmp_path, capsys):
    """``--all`` scores each video of a layout (4 tiny videos, every 5th of 10 labelled
    frames: 2 drone videos → 2 + 2 drone frames, 2 distractors → 4 negative frames); without
    it only the held-out split is scored."""
    from spikefuse.detect.infer import DEFAULT_CHECKPOINT
    from tests.detect import make_tiny_layout

    root = make_tiny_layout(tmp_path / "layout")
    argv = [str(DEFAULT_CHECKPOINT), "--root", str(root), "--stride", "5", "--verifier",
            "none", "--thresholds", "0.5"]
    assert thresholds_script.main([*argv, "--all"]) == 0
    out = capsys.readouterr().out
    assert "4 frames with a drone, 4 bird/airplane/helicopter frames (every video of" in out
    assert thresholds_script.main(argv) == 0
    held = capsys.readouterr().out
    assert "(held-out videos of" in held
    n_drone = int(held.split(" frames with a drone")[0].rsplit(" ", 1)[-1])
    assert n_drone < 4
