"""``spikefuse filter``: CSV and video outputs, settings, refusing to overwrite."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from spikefuse.cli import main
from spikefuse.events import Recording, make_events
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.defaults import filter_preset, run_length_velocity_table, snn_found
from spikefuse.snn.streaming import StreamingFilter

W, H = 40, 30
EPOCH_US = 3780


@pytest.fixture
def npy_input(tmp_path):
    """A 40×30 recording: a dense 6×6 patch moving right over sparse noise, 12 epochs."""
    rng = np.random.default_rng(7)
    ts, xs, ys = [], [], []
    for k in range(12):
        t0 = k * EPOCH_US
        x0 = 5 + 2 * k
        px, py = np.meshgrid(np.arange(x0, x0 + 6), np.arange(10, 16))
        ts.append(t0 + rng.integers(0, EPOCH_US, px.size))
        xs.append(px.ravel())
        ys.append(py.ravel())
        ts.append(t0 + rng.integers(0, EPOCH_US, 5))
        xs.append(rng.integers(0, W, 5))
        ys.append(rng.integers(0, H, 5))
    t = np.concatenate(ts)
    order = np.argsort(t, kind="stable")
    ev = make_events(t[order], np.concatenate(xs)[order], np.concatenate(ys)[order])
    ev = np.concatenate([make_events([0], [0], [0]), ev,
                         make_events([11 * EPOCH_US + 3779], [W - 1], [H - 1])])
    path = tmp_path / "blob.npy"
    np.save(path, ev)
    return path, ev


def read_csv(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_writes_csv_and_video(npy_input, tmp_path, capsys):
    path, ev = npy_input
    out, video = tmp_path / "out.csv", tmp_path / "layers.mp4"
    assert main(["filter", str(path), "--out", str(out), "--video", str(video)]) == 0
    rows = read_csv(out)
    assert list(rows[0]) == ["t_end_us", "x", "y", "found", "n_s3", "v_h", "v_v"]
    assert len(rows) == 12
    assert [int(r["t_end_us"]) for r in rows] == [EPOCH_US * (k + 1) for k in range(12)]
    preset = filter_preset("rules", W, H)  # the default
    want = [o for _, o in StreamingFilter(preset.config).run(Recording(ev, (W, H)))]
    for r, o in zip(rows, want, strict=True):
        assert (float(r["x"]), float(r["y"])) == tuple(o.position)
        assert int(r["found"]) == int(preset.found(o))
        assert int(r["n_s3"]) == int(o.row_hist.sum())
        assert float(r["v_h"]) == 0.0 and float(r["v_v"]) == 0.0
    # the compact-spot rule drops the epochs where the noise spreads layer 3 over the sensor
    found = [int(r["found"]) for r in rows]
    assert 0 < sum(found) < 12
    assert found == [int(snn_found(o)) for o in want]
    xs = [float(r["x"]) for r in rows]
    assert xs[-1] > xs[0] + 10  # follows the patch to the right
    cap = cv2.VideoCapture(str(video))
    try:
        assert cap.isOpened()
        # real time: 12 epochs of 3.78 ms are 45.4 ms, two frames at 30 fps
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
        ok, frame = cap.read()
        assert ok and frame.shape[0] >= 2 * H and frame.shape[1] >= 2 * W
    finally:
        cap.release()
    text = capsys.readouterr().out
    assert "12 epochs" in text and "outputs/s" in text
    slow = tmp_path / "slow.mp4"
    assert main(["filter", str(path), "--out", str(tmp_path / "s.csv"), "--video", str(slow),
                 "--slow"]) == 0
    cap = cv2.VideoCapture(str(slow))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12  # one epoch per frame
    cap.release()
    assert f"found in {sum(found) / 12:.1%}" in text
    assert not list(tmp_path.glob(".*tmp*"))


def test_paper_preset_is_the_filter_config_defaults(npy_input, tmp_path, capsys):
    path, ev = npy_input
    out = tmp_path / "paper.csv"
    assert main(["filter", str(path), "--out", str(out), "--preset", "paper",
                 "--hist-bin", "1"]) == 0
    rows = read_csv(out)
    want = [o for _, o in StreamingFilter(FilterConfig(H, W)).run(Recording(ev, (W, H)))]
    assert [(float(r["x"]), float(r["y"])) for r in rows] == [tuple(o.position) for o in want]
    assert [int(r["found"]) for r in rows] == [int(o.found) for o in want] == [1] * 12
    assert "found in 100.0%" in capsys.readouterr().out


def test_preset_span_and_threshold_rebuild_the_run_length_table(npy_input, tmp_path):
    path, ev = npy_input
    out = tmp_path / "s.csv"
    assert main(["filter", str(path), "--out", str(out), "--span", "5", "--threshold", "1",
                 "--max-epochs", "3"]) == 0
    cfg = filter_preset("rules", W, H, span=5, threshold=1.0).config
    assert cfg.velocity_table == run_length_velocity_table(5, 0.25, 1.0)
    want = [o for _, o in StreamingFilter(cfg).run(Recording(ev, (W, H)))][:3]
    assert [int(r["n_s3"]) for r in read_csv(out)] == [int(o.row_hist.sum()) for o in want]
    assert main(["filter", str(path), "--out", str(tmp_path / "t.csv"), "--threshold",
                 "-1"]) == 1


def test_refuses_to_overwrite(npy_input, tmp_path, capsys):
    path, _ = npy_input
    out = tmp_path / "out.csv"
    out.write_text("keep me")
    assert main(["filter", str(path), "--out", str(out)]) == 1
    assert "exists" in capsys.readouterr().err
    assert out.read_text() == "keep me"
    video = tmp_path / "v.mp4"
    video.write_bytes(b"old")
    other = tmp_path / "other.csv"
    assert main(["filter", str(path), "--out", str(other), "--video", str(video)]) == 1
    assert not other.exists() and video.read_bytes() == b"old"
    assert main(["filter", str(path), "--out", str(out), "--overwrite"]) == 0
    assert len(read_csv(out)) == 12


def test_options_and_config(npy_input, tmp_path):
    path, ev = npy_input
    conf = tmp_path / "cfg.json"
    conf.write_text(json.dumps({"span": 4, "velocity_table": [0, 2, 2, 3, 3],
                                "min_activity": 5}))
    out = tmp_path / "o.csv"
    argv = ["filter", str(path), "--out", str(out), "--config", str(conf), "--epoch-ms", "7.56",
            "--hist-bin", "5", "--path", "dense", "--max-epochs", "4"]
    assert main(argv) == 0
    rows = read_csv(out)
    assert len(rows) == 4 and int(rows[0]["t_end_us"]) == 7560
    cfg = FilterConfig(H, W, span=4, velocity_table=(0, 2, 2, 3, 3), min_activity=5,
                       epoch_us=7560, hist_bin=5)
    want = [o for _, o in StreamingFilter(cfg).run(Recording(ev, (W, H)))][:4]
    assert [float(r["x"]) for r in rows] == [o.position[0] for o in want]
    assert [int(r["n_s3"]) for r in rows] == [int(o.row_hist.sum()) for o in want]


def test_bad_arguments(npy_input, tmp_path, capsys):
    path, _ = npy_input
    assert main(["filter", str(path), "--out", str(tmp_path / "o.txt")]) == 1
    assert main(["filter", str(path), "--out", str(tmp_path / "o.csv"), "--span", "0"]) == 1
    assert "span" in capsys.readouterr().err
    assert main(["filter", str(tmp_path / "missing.npy"), "--out", str(tmp_path / "m.csv")]) == 1
    assert main(["filter", str(path), "--out", str(tmp_path / "a.csv"),
                 "--epoch-ms", "0.0001"]) == 1
    assert not (tmp_path / "o.csv").exists()
