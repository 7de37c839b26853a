"""``spikefuse track`` end to end on a tiny labelled video."""

from __future__ import annotations

import argparse
import csv

import cv2
import numpy as np
import pytest
import torch

from spikefuse.cli import main, track_cmd
from spikefuse.detect import build_detector, save_detector

W, H, FPS, N = 96, 64, 30.0, 24


@pytest.fixture
def labelled_video(tmp_path):
    root = tmp_path / "videos-root"
    (root / "videos").mkdir(parents=True)
    (root / "labels").mkdir()
    path = root / "videos" / "V_DRONE_001.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (W, H))
    rows = []
    for k in range(N):
        frame = np.full((H, W, 3), 200, np.uint8)
        x = 8 + 3 * k
        frame[24:34, x:x + 10] = 20
        writer.write(frame)
        rows.append([k, 1, x, 24, 10, 10])
    writer.release()
    with (root / "labels" / "V_DRONE_001.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "present", "x", "y", "w", "h"])
        w.writerows(rows)
    return path


@pytest.fixture
def checkpoint(tmp_path):
    torch.manual_seed(0)
    kwargs = {"min_size": 64, "max_size": 96, "score_thresh": 0.0}
    return save_detector(build_detector("fcos_tiny", **kwargs), tmp_path / "tiny.pt",
                         "fcos_tiny", **kwargs)


def test_track_video_writes_three_streams(tmp_path, labelled_video, checkpoint, capsys):
    out = tmp_path / "t.csv"
    video = tmp_path / "t.mp4"
    rc = main(["track", str(labelled_video), "--detector", str(checkpoint),
               "--score-threshold", "0", "--cnn-latency-ms", "40", "--snn-latency-ms", "0.5",
               "--epoch-ms", "5", "--out", str(out), "--video", str(video)])
    assert rc == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    for name in ("snn", "cnn", "fused"):
        assert any(line.split()[:1] == [name] for line in lines), text
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    by = {s: [r for r in rows if r["stream"] == s] for s in ("snn", "cnn", "fused")}
    assert len(by["snn"]) == len(by["fused"]) > 100  # 0.8 s of 5 ms epochs
    assert by["cnn"], "the CNN-only engine ran"
    # the CNN-only system runs at its maximum rate: one result per 40 ms at most
    t_cnn = np.array([int(r["t_us"]) for r in by["cnn"]])
    assert t_cnn[0] >= 40_000 and np.all(np.diff(t_cnn) >= 40_000)
    assert all(int(r["latency_us"]) >= 40_000 for r in by["cnn"])
    assert all(int(r["latency_us"]) == 500 for r in by["snn"])
    assert {r["source"] for r in by["fused"]} <= {"0", "1", "2"}
    assert {r["snn_trusted"] for r in by["fused"]} == {"1"}  # no trust check by default
    assert {r["snn_trusted"] for r in by["snn"] + by["cnn"]} == {""}
    cap = cv2.VideoCapture(str(video))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    assert N - 2 <= frames <= N + 1  # real time: the video's own frame rate
    assert cap.get(cv2.CAP_PROP_FRAME_WIDTH) >= 960  # three panels
    cap.release()
    slow = tmp_path / "slow.mp4"
    assert main(["track", str(labelled_video), "--detector", str(checkpoint),
                 "--score-threshold", "0", "--cnn-latency-ms", "40", "--snn-latency-ms", "0.5",
                 "--epoch-ms", "5", "--out", str(tmp_path / "s.csv"), "--video", str(slow),
                 "--slow"]) == 0
    cap = cv2.VideoCapture(str(slow))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(by["snn"])  # one epoch per frame
    cap.release()


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="spikefuse track")
    track_cmd.add_arguments(parser)
    return track_cmd.run(parser.parse_args(argv))


def test_fusion_settings_from_the_command_line():
    from spikefuse.fusion import FusionConfig

    parser = argparse.ArgumentParser()
    track_cmd.add_arguments(parser)
    video = dict(anchor_radius_px=40.0, snn_radius_px=40.0, miss_resets_suspicion=True)
    assert track_cmd.fusion_config(parser.parse_args(["x.mp4"])) == FusionConfig(**video)
    got = track_cmd.fusion_config(parser.parse_args(
        ["x.mp4", "--no-miss-resets-suspicion", "--anchor-radius-px", "122",
         "--snn-radius-px", "122"]))
    assert got == FusionConfig()  # Algorithm 2 as published
    got = track_cmd.fusion_config(parser.parse_args(
        ["x.mp4", "--snn-trust", "4", "2", "--snn-trust-unchecked", "disagree"]))
    assert got == FusionConfig(**video, trust_window=4, trust_min_agreements=2,
                               trust_unchecked=False)
    for bad, match in ((["40", "2"], "CHECKS must be in 1..32"),
                       (["4", "5"], r"AGREEING must be in 0..CHECKS \(4\)")):
        with pytest.raises(ValueError, match=match):
            track_cmd.fusion_config(parser.parse_args(["x.mp4", "--snn-trust", *bad]))


def test_track_refuses_bad_options(tmp_path, labelled_video, checkpoint, capsys):
    with pytest.raises(ValueError, match="cnn-latency-ms"):
        _run([str(labelled_video), "--detector", str(checkpoint),
              "--cnn-latency-ms", "-1", "--out", str(tmp_path / "x.csv"), "--no-video"])
    with pytest.raises(ValueError, match="no such checkpoint"):
        _run([str(labelled_video), "--detector", str(tmp_path / "none.pt"),
              "--out", str(tmp_path / "x.csv"), "--no-video"])
    assert main(["track", str(labelled_video), "--detector", str(checkpoint), "--labels",
                 str(tmp_path / "missing.csv"), "--out", str(tmp_path / "x.csv"),
                 "--no-video"]) != 0
    assert "missing.csv" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
    # a video has no gyro: following the camera's rotation is refused, nothing written
    with pytest.raises(ValueError, match="--follow-rotation needs a gyro.*a video has neither"):
        _run([str(labelled_video), "--detector", str(tmp_path / "none.pt"), "--follow-rotation",
              "--cnn-latency-ms", "50", "--out", str(tmp_path / "x.csv"), "--no-video"])
    assert not (tmp_path / "x.csv").exists()


def test_a_turning_camera_gets_a_follow_rotation_hint():
    from spikefuse.events import Recording, make_events
    from spikefuse.events.recording import CameraIntrinsics, ImuData

    ev = make_events(np.arange(5), np.arange(5), np.arange(5))
    intr = CameraIntrinsics.from_fov(32, 24, 70.0)
    t = np.arange(0, 10_000, 1000)

    def rec(rate, intrinsics=intr):
        gyro = np.zeros((t.size, 3))
        gyro[3, 1] = rate
        return Recording(ev, (32, 24), imu=ImuData(t, gyro), intrinsics=intrinsics)

    note = track_cmd.turning_note(rec(-0.8))
    assert "0.80 rad/s" in note and "--follow-rotation" in note
    assert track_cmd.turning_note(rec(0.05)) is None  # barely turning
    assert track_cmd.turning_note(rec(0.8, None)) is None  # the gyro cannot be used
    assert track_cmd.turning_note(Recording(ev, (32, 24))) is None


def test_track_scores_a_recording_against_a_label_csv(tmp_path, checkpoint, capsys):
    """An HDF5 recording (events and frames of a moving square) with a t_us, x, y, w, h CSV."""
    from spikefuse.events import Recording, make_events
    from spikefuse.events.hdf5_writer import write_hdf5
    from spikefuse.events.series import SampleHoldSeries

    ts, xs, ys, rgb, rows = [], [], [], [], []
    for k in range(N):
        x = 8 + 3 * k
        t0 = int(k * 1e6 / FPS)
        frame = np.full((H, W, 3), 200, np.uint8)
        frame[24:34, x:x + 10] = 20
        rgb.append(frame)
        px, py = np.meshgrid(np.arange(x, x + 10), np.arange(24, 34))
        ts.append(np.full(px.size, t0) + np.arange(px.size) % 1000)
        xs.append(px.ravel())
        ys.append(py.ravel())
        rows.append(f"{t0},{x + 5},{29},10,10")
    order = np.argsort(np.concatenate(ts), kind="stable")
    ev = make_events(np.concatenate(ts)[order], np.concatenate(xs)[order],
                     np.concatenate(ys)[order])
    frames = SampleHoldSeries((np.arange(N) * 1e6 / FPS).astype(np.int64), np.stack(rgb),
                              name="frames")
    path = write_hdf5(Recording(ev, (W, H), frames=frames), tmp_path / "r.h5")
    labels = tmp_path / "r.labels.csv"
    labels.write_text("t_us,x,y,w,h\n" + "\n".join(rows) + "\n")
    argv = ["track", str(path), "--detector", str(checkpoint), "--score-threshold", "0",
            "--cnn-latency-ms", "40", "--epoch-ms", "5", "--out", str(tmp_path / "t.csv"),
            "--no-video"]
    assert main([*argv, "--labels", str(labels)]) == 0
    out = capsys.readouterr().out
    assert "no ground truth" not in out
    assert {line.split()[0] for line in out.splitlines() if line.split()} >= {"snn", "cnn",
                                                                              "fused"}
    assert main([*argv, "--overwrite"]) == 0  # the file itself has no ground truth
    assert "no ground truth" in capsys.readouterr().out
    bad = tmp_path / "frames.csv"
    bad.write_text("frame,present,x,y,w,h\n0,1,1,1,1,1\n")
    assert main([*argv, "--overwrite", "--labels", str(bad)]) == 1
    assert "t_us, x, y[, w, h]" in capsys.readouterr().err
