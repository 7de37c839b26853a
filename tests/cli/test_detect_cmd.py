"""``spikefuse detect``: CSV rows and columns, annotated video, refusals, no random weights."""

from __future__ import annotations

import argparse
import csv

import cv2
import numpy as np
import pytest
import torch

from spikefuse.cli import detect_cmd
from spikefuse.detect import build_detector, save_detector

W, H, N_FRAMES, FPS = 64, 48, 6, 10.0


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="spikefuse detect")
    detect_cmd.add_arguments(parser)
    return detect_cmd.run(parser.parse_args(argv))


@pytest.fixture
def video(tmp_path):
    """A 64×48, 6-frame mp4: a dark square moving right over a light sky."""
    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (W, H))
    assert writer.isOpened()
    for k in range(N_FRAMES):
        frame = np.full((H, W, 3), 200, np.uint8)
        frame[20:28, 8 + 6 * k:16 + 6 * k] = 30
        writer.write(frame)
    writer.release()
    return path


@pytest.fixture
def checkpoint(tmp_path):
    """An untrained fcos_tiny (small input size, for speed) saved with save_detector."""
    torch.manual_seed(0)
    kwargs = {"min_size": 48, "max_size": 64}
    model = build_detector("fcos_tiny", **kwargs)
    return save_detector(model, tmp_path / "tiny.pt", "fcos_tiny", **kwargs)


def _frame_count(path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.grab():
        n += 1
    cap.release()
    return n


def test_csv_and_video(tmp_path, video, checkpoint, capsys):
    out, ann = tmp_path / "boxes.csv", tmp_path / "annotated.mp4"
    # threshold 0 so the untrained model's best drone box (if any) is written as present
    assert _run([str(video), "--checkpoint", str(checkpoint), "--out", str(out),
                 "--video", str(ann), "--score-threshold", "0"]) == 0
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == detect_cmd.CSV_COLUMNS
    body = rows[1:]
    assert len(body) == N_FRAMES
    assert [int(r[0]) for r in body] == list(range(N_FRAMES))
    assert [int(r[1]) for r in body] == [round(i * 1e6 / FPS) for i in range(N_FRAMES)]
    for r in body:
        assert len(r) == len(detect_cmd.CSV_COLUMNS)
        present = int(r[2])
        assert present in (0, 1)
        if present:
            x, y, w, h, score = (float(v) for v in r[3:8])
            assert w >= 0 and h >= 0 and 0.0 <= score <= 1.0
        else:
            assert r[3:7] == ["", "", "", ""]
    assert _frame_count(ann) == N_FRAMES
    cap = cv2.VideoCapture(str(ann))
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    assert size == (W, H)
    cap.release()
    assert "6 frames" in capsys.readouterr().out
    assert not list(tmp_path.glob(".*tmp-*"))  # no temporary file left behind


def test_threshold_one_max_frames_no_video(tmp_path, video, checkpoint):
    out = tmp_path / "boxes.csv"
    assert _run([str(video), "--checkpoint", str(checkpoint), "--out", str(out), "--no-video",
                 "--max-frames", "3", "--score-threshold", "1"]) == 0
    with out.open() as fh:
        body = list(csv.DictReader(fh))
    assert len(body) == 3
    # an untrained model's sigmoid scores are < 1: nothing is present, boxes empty
    assert all(r["present"] == "0" and r["x"] == "" and r["h"] == "" for r in body)
    assert not list(tmp_path.glob("*.mp4"))[1:]  # only the input clip


def test_refuses_to_overwrite(tmp_path, video, checkpoint):
    out, ann = tmp_path / "boxes.csv", tmp_path / "annotated.mp4"
    out.write_text("keep me\n")
    args = [str(video), "--checkpoint", str(checkpoint), "--out", str(out), "--video", str(ann),
            "--max-frames", "2"]
    with pytest.raises(ValueError, match="--overwrite"):
        _run(args)
    assert out.read_text() == "keep me\n"
    assert not ann.exists()
    assert _run(args + ["--overwrite"]) == 0
    assert out.read_text().startswith("frame,t_us,present")
    with pytest.raises(ValueError, match="--overwrite"):  # the video is now there too
        _run(args[:4] + [str(tmp_path / "other.csv"), *args[5:]])


def test_no_checkpoint_is_a_clear_error(tmp_path, video, monkeypatch):
    from spikefuse.detect import infer

    monkeypatch.setattr(infer, "DEFAULT_CHECKPOINT", tmp_path / "nothing-here.pt")
    out = tmp_path / "boxes.csv"
    with pytest.raises(ValueError, match="default detector checkpoint .* is missing") as info:
        _run([str(video), "--out", str(out)])
    assert "train/train.py fit --config configs/detector/default.yaml" in str(info.value)
    assert not out.exists()
    with pytest.raises(ValueError, match="no such checkpoint"):
        _run([str(video), "--checkpoint", str(tmp_path / "missing.pt"), "--out", str(out)])


def test_wrong_model_name_and_bad_options(tmp_path, video, checkpoint):
    out = tmp_path / "boxes.csv"
    with pytest.raises(ValueError, match="not 'ssdlite320_mobilenet_v3_large'"):
        _run([str(video), "--checkpoint", str(checkpoint), "--model",
              "ssdlite320_mobilenet_v3_large", "--out", str(out), "--no-video"])
    with pytest.raises(ValueError, match="score-threshold"):
        _run([str(video), "--checkpoint", str(checkpoint), "--out", str(out),
              "--score-threshold", "1.5"])
    with pytest.raises(ValueError, match=r"\.csv"):
        _run([str(video), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "b.txt")])
    assert not out.exists()


def test_best_drone_box_ignores_background_label():
    from spikefuse.detect.infer import best_drone_box

    output = {"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0], [5.0, 6.0, 9.0, 16.0],
                                     [1.0, 1.0, 2.0, 2.0]]),
              "scores": torch.tensor([0.9, 0.7, 0.6]),
              "labels": torch.tensor([0, 1, 1])}
    score, box = best_drone_box(output)
    assert score == pytest.approx(0.7)
    assert box == pytest.approx((5.0, 6.0, 9.0, 16.0))
    empty = {"boxes": torch.zeros((0, 4)), "scores": torch.zeros(0),
             "labels": torch.zeros(0, dtype=torch.int64)}
    score, box = best_drone_box(empty)
    assert box is None and np.isnan(score)


def test_verifier_file_rescores_the_boxes(tmp_path, video, checkpoint, capsys):
    from spikefuse.detect.verify import BoxVerifier, save_verifier

    v = BoxVerifier(crop_size=16, width=2)
    with torch.no_grad():
        for p in v.parameters():
            p.zero_()
        v.head.bias.fill_(float(np.log(0.25 / 0.75)))  # every crop: probability 0.25
    vfile = save_verifier(v, tmp_path / "v.pt")
    plain, verified = tmp_path / "plain.csv", tmp_path / "verified.csv"
    for out, extra in ((plain, ["--verifier", "none"]), (verified, ["--verifier", str(vfile)])):
        assert _run([str(video), "--checkpoint", str(checkpoint), "--out", str(out),
                     "--no-video", "--score-threshold", "0", *extra]) == 0
    with plain.open() as a, verified.open() as b:
        rows_a, rows_b = list(csv.reader(a))[1:], list(csv.reader(b))[1:]
    scored = [(float(ra[7]), float(rb[7])) for ra, rb in zip(rows_a, rows_b, strict=True)
              if ra[7] and float(ra[7]) >= 0.05]  # the verifier's candidates
    assert scored
    for s, sv in scored:  # equal probabilities: the top box, score s^0.3 · 0.25^0.7
        assert sv == pytest.approx(s ** 0.3 * 0.25 ** 0.7, abs=2e-4)
    assert "verified by v.pt" in capsys.readouterr().out
    with pytest.raises(ValueError, match="does not exist"):
        _run([str(video), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "x.csv"),
              "--no-video", "--verifier", str(tmp_path / "missing.pt")])
