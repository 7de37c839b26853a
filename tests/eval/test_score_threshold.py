"""eval/score_threshold.py: CNN-only chase frames scored by the shipped detector, the sweep
checked against the frames it wrote."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from tests.conftest import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("eval/score_threshold.py")


def test_sweep_agrees_with_its_frames_and_keeps_an_earlier_run(tmp_path, script, capsys):
    args = ["--out", str(tmp_path), "--worlds", "dense-forest", "--trajectories", "straight",
            "--seeds", "10", "--seconds", "0.4", "--cnn-latency-ms", "60", "--step", "0.1"]
    assert script.main(args) == 0
    printed = capsys.readouterr().out
    with (tmp_path / "frames.csv").open() as fh:
        frames = list(csv.DictReader(fh))
    with (tmp_path / "sweep.csv").open() as fh:
        sweep = list(csv.DictReader(fh))
    assert len(frames) >= 5  # 0.4 s at one inference per 60 ms
    assert {f["world"] for f in frames} == {"dense-forest"}
    assert [round(float(r["threshold"]), 6) for r in sweep] == \
        [round(0.1 * k, 6) for k in range(1, 10)]
    vis = np.array([int(f["visible"]) for f in frames], dtype=bool)
    score = np.array([float(f["top_score"]) for f in frames])
    err = np.array([float(f["centre_error_px"]) for f in frames])
    assert vis.any()
    for r in sweep:  # recounted here, frame by frame
        t = float(r["threshold"])
        hits = sum(v and s >= t and e <= 50 for v, s, e in zip(vis, score, err, strict=True))
        assert int(r["hits"]) == hits
        assert int(r["wrong_claims"]) == int((score >= t).sum()) - hits
        assert int(r["misses"]) == int(vis.sum()) - hits
    best = max(sweep, key=lambda r: (float(r["f1"]), float(r["threshold"])))
    assert f"at threshold {float(best['threshold']):.2f}" in printed
    before = (tmp_path / "frames.csv").read_bytes()
    with pytest.raises(ValueError, match="--overwrite"):
        script.main(args)
    assert (tmp_path / "frames.csv").read_bytes() == before
    with pytest.raises(ValueError, match="steer-threshold"):
        script.main([*args, "--overwrite", "--steer-threshold", "2"])
