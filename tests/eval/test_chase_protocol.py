"""eval/chase.py: a two-run protocol end to end, resumed without recomputing."""

from __future__ import annotations

import csv
import json

import pytest

from tests.conftest import load_script


@pytest.fixture(scope="module")
def chase_script():
    return load_script("eval/chase.py")


PRE_TRUST = ["trust_window=0", "trust_min_agreements=0"]
"""``--fusion`` items for the chase's fusion before the SNN-trust check."""


def test_tiny_protocol_runs_and_resumes(tmp_path, chase_script, capsys):
    args = ["--out", str(tmp_path), "--worlds", "sparse-forest", "--trajectories", "straight",
            "--seeds", "0", "--seconds", "0.3", "--size", "96x72", "--oracle",
            "--cnn-latency-ms", "30"]
    assert chase_script.main(args) == 0
    with (tmp_path / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["mode"] for r in rows) == ["alg2", "cnn", "cnn-track", "falanga", "fused"]
    for r in rows:
        assert 0.0 <= float(r["in_view"]) <= 1.0
        assert int(r["cnn_runs"]) >= 1
        assert float(r["throughput_hz"]) > 0
    cnn = next(r for r in rows if r["mode"] == "cnn")
    fused = next(r for r in rows if r["mode"] == "fused")
    assert float(fused["throughput_hz"]) > 5 * float(cnn["throughput_hz"])
    summary = (tmp_path / "summary.md").read_text()
    assert summary.count("sparse-forest") >= 3  # both modes and the run-by-run comparison
    assert "sign_test_p" in summary
    assert (tmp_path / "accuracy_latency.png").stat().st_size > 0
    # the same comparison from the folder, by the two-folder script
    capsys.readouterr()
    compare = load_script("eval/compare_chases.py")
    assert compare.main([str(tmp_path), str(tmp_path), "--base-mode", "cnn"]) == 0
    table = capsys.readouterr().out.splitlines()[-1].split()
    diff = float(fused["in_view"]) - float(cnn["in_view"])
    assert table[0] == "sparse-forest" and table[1] == "1"
    assert [int(v) for v in table[2:5]] == [int(diff > 1e-9), int(diff < -1e-9),
                                            int(abs(diff) <= 1e-9)]
    with pytest.raises(ValueError, match="no 'snn' chases"):
        compare.main([str(tmp_path), str(tmp_path), "--other-mode", "snn"])
    with pytest.raises(ValueError, match="no results.csv"):
        compare.main([str(tmp_path / "missing"), str(tmp_path)])
    assert chase_script.main(args) == 0
    assert "0 chases to run (5 already" in capsys.readouterr().out
    with (tmp_path / "results.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 5
    # resuming into the folder with other settings would mix protocols: refused, nothing lost
    with pytest.raises(ValueError, match="hist_bin"):
        chase_script.main([*args, "--hist-bin", "4"])
    with pytest.raises(ValueError, match="miss_resets_suspicion"):
        chase_script.main([*args, "--miss-resets-suspicion"])
    with (tmp_path / "results.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 5
    # a folder from before the tracker, whose "fused" rows are Algorithm 2's, is refused
    settings_path = tmp_path / "settings.json"
    old = json.loads(settings_path.read_text())
    del old["mode_names"]
    settings_path.write_text(json.dumps(old))
    with pytest.raises(ValueError, match="mode_names"):
        chase_script.main(args)


def test_oracle_latency_cannot_be_measured(tmp_path, chase_script):
    with pytest.raises(ValueError, match="oracle has no latency"):
        chase_script.main(["--out", str(tmp_path), "--oracle", "--cnn-latency-ms", "measured"])
    assert not (tmp_path / "settings.json").exists()


def test_the_protocol_latency_is_the_default_and_a_measured_folder_resumes(
        tmp_path, chase_script, capsys):
    args = ["--out", str(tmp_path), "--worlds", "sparse-forest", "--trajectories", "straight",
            "--seeds", "0", "--seconds", "0.2", "--size", "96x72", "--oracle", "--modes", "cnn"]
    assert chase_script.main(args) == 0
    assert "CNN latency 118.0 ms (given, the protocol's)" in capsys.readouterr().out
    settings_path = tmp_path / "settings.json"
    settings = json.loads(settings_path.read_text())
    assert settings["cnn_latency_ms"] == 118.0
    # a detector folder from before the default: its latency measured here, 97.5 ms
    settings.update(oracle=False, score_threshold=0.4, cnn_latency_ms=None,
                    measured_latency_ms=97.5)
    settings_path.write_text(json.dumps(settings))
    detector_args = [a for a in args if a != "--oracle"]
    with pytest.raises(ValueError, match="--cnn-latency-ms measured"):
        chase_script.main(detector_args)
    # resumed at the latency it measured (nothing left to run, so nothing is timed again)
    assert chase_script.main([*detector_args, "--cnn-latency-ms", "measured"]) == 0
    out = capsys.readouterr().out
    assert "CNN latency 97.5 ms (measured here when settings.json was written)" in out
    assert "0 chases to run (1 already" in out
    assert json.loads(settings_path.read_text())["measured_latency_ms"] == 97.5


def test_miss_reset_is_recorded_and_old_folders_resume(tmp_path, chase_script, capsys):
    args = ["--out", str(tmp_path), "--worlds", "sparse-forest", "--trajectories", "straight",
            "--seeds", "0", "--seconds", "0.2", "--size", "96x72", "--oracle",
            "--cnn-latency-ms", "30", "--modes", "alg2"]
    assert chase_script.main([*args, "--miss-resets-suspicion"]) == 0
    settings = json.loads((tmp_path / "settings.json").read_text())
    assert settings["miss_resets_suspicion"] is True
    # a folder written before the option existed holds chases without the reset
    other = tmp_path / "old"
    other.mkdir()
    old = {k: v for k, v in settings.items() if k not in ("miss_resets_suspicion",
                                                          "fusion_config")}
    (other / "settings.json").write_text(json.dumps(old))
    old_args = [*args[2:], "--out", str(other), "--fusion", *PRE_TRUST]
    capsys.readouterr()
    assert chase_script.main(old_args) == 0
    assert "1 chases to run" in capsys.readouterr().out
    with pytest.raises(ValueError, match="miss_resets_suspicion"):
        chase_script.main([*old_args, "--miss-resets-suspicion"])


def test_parse_fusion_overrides(chase_script):
    assert chase_script.parse_fusion_overrides(
        ["anchor_follows_snn=false", "consistent_output=anchor", "snn_radius_px=25",
         "anchor_max_age_us=null"]) == {"anchor_follows_snn": False,
                                        "consistent_output": "anchor", "snn_radius_px": 25,
                                        "anchor_max_age_us": None}
    assert chase_script.parse_fusion_overrides([]) == {}
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        chase_script.parse_fusion_overrides(["anchor_follows_snn"])
    with pytest.raises(ValueError, match="not a FusionConfig field"):
        chase_script.parse_fusion_overrides(["anchor_radius=3"])
    with pytest.raises(ValueError, match="--miss-resets-suspicion"):
        chase_script.parse_fusion_overrides(["miss_resets_suspicion=true"])
    with pytest.raises(ValueError, match="consistent_output"):
        chase_script.parse_fusion_overrides(["consistent_output=cnn"])
    # checked against the chase's default (trust_window 4), not FusionConfig's (0)
    assert chase_script.parse_fusion_overrides(["trust_min_agreements=4"]) == {
        "trust_min_agreements": 4}
    with pytest.raises(ValueError, match="trust_min_agreements"):
        chase_script.parse_fusion_overrides(["trust_min_agreements=5"])


def test_fusion_overrides_reach_the_chase_and_are_recorded(tmp_path, chase_script):
    args = ["--worlds", "sparse-forest", "--trajectories", "straight", "--seeds", "0",
            "--seconds", "0.3", "--size", "96x72", "--oracle", "--cnn-latency-ms", "30",
            "--modes", "alg2"]
    # with an anchor no SNN output is consistent and nothing replaces it; without one the
    # suspicion never passes its threshold: the fused stream stays silent
    silent = ["--fusion", "anchor_radius_px=0.001", "inconsistent_output=none",
              "suspicion_threshold=100000", "suspicion_max=null"]
    assert chase_script.main(["--out", str(tmp_path / "default"), *args]) == 0
    assert chase_script.main(["--out", str(tmp_path / "silent"), *args, *silent]) == 0

    def row(name):
        with (tmp_path / name / "results.csv").open() as fh:
            return next(csv.DictReader(fh))

    assert float(row("default")["throughput_hz"]) > 50
    assert float(row("silent")["throughput_hz"]) < 5
    settings = json.loads((tmp_path / "silent" / "settings.json").read_text())
    assert settings["fusion"]["inconsistent_output"] == "none"
    with pytest.raises(ValueError, match="fusion"):
        chase_script.main(["--out", str(tmp_path / "silent"), *args])


def test_follow_rotation_is_recorded_and_old_folders_resume_without_it(tmp_path, chase_script,
                                                                        capsys):
    args = ["--worlds", "sparse-forest", "--trajectories", "straight", "--seeds", "0",
            "--seconds", "0.2", "--size", "96x72", "--oracle", "--cnn-latency-ms", "30",
            "--modes", "alg2"]
    assert chase_script.main(["--out", str(tmp_path / "new"), *args]) == 0
    settings = json.loads((tmp_path / "new" / "settings.json").read_text())
    assert settings["follow_rotation"] is True
    with pytest.raises(ValueError, match="follow_rotation"):
        chase_script.main(["--out", str(tmp_path / "new"), *args, "--no-follow-rotation"])
    # a folder written before the option existed holds chases that did not follow it
    old = tmp_path / "old"
    old.mkdir()
    (old / "settings.json").write_text(json.dumps(
        {k: v for k, v in settings.items() if k not in ("follow_rotation", "fusion_config")}))
    capsys.readouterr()
    assert chase_script.main(["--out", str(old), *args, "--no-follow-rotation",
                              "--fusion", *PRE_TRUST]) == 0
    assert "1 chases to run" in capsys.readouterr().out
    with pytest.raises(ValueError, match="follow_rotation"):
        chase_script.main(["--out", str(old), *args, "--fusion", *PRE_TRUST])


def test_fusion_settings_are_recorded_whole_and_old_folders_ran_without_the_trust_check(
        tmp_path, chase_script, capsys):
    args = ["--worlds", "sparse-forest", "--trajectories", "straight", "--seeds", "0",
            "--seconds", "0.2", "--size", "96x72", "--oracle", "--cnn-latency-ms", "30",
            "--modes", "alg2"]
    assert chase_script.main(["--out", str(tmp_path / "new"), *args]) == 0
    settings = json.loads((tmp_path / "new" / "settings.json").read_text())
    assert settings["fusion"] == {}
    assert settings["fusion_config"]["trust_window"] == 4
    assert settings["fusion_config"]["trust_min_agreements"] == 2
    assert settings["fusion_config"]["anchor_radius_px"] == 40.0
    # the same settings spelled out are the same protocol
    capsys.readouterr()
    assert chase_script.main(["--out", str(tmp_path / "new"), *args, "--fusion",
                              "trust_window=4", "trust_min_agreements=2"]) == 0
    assert "0 chases to run" in capsys.readouterr().out
    # a folder written before the check existed ran without it: resumed only without it
    old = tmp_path / "old"
    old.mkdir()
    (old / "settings.json").write_text(json.dumps(
        {k: v for k, v in settings.items() if k != "fusion_config"}))
    with pytest.raises(ValueError, match="fusion_config"):
        chase_script.main(["--out", str(old), *args])
    assert chase_script.main(["--out", str(old), *args, "--fusion", *PRE_TRUST]) == 0


def test_a_folder_from_before_a_column_resumes_with_its_own_header(tmp_path, chase_script):
    args = ["--out", str(tmp_path), "--worlds", "sparse-forest", "--trajectories", "straight",
            "--seeds", "0", "--seconds", "0.2", "--size", "96x72", "--oracle",
            "--cnn-latency-ms", "30"]
    assert chase_script.main([*args, "--modes", "cnn"]) == 0
    path = tmp_path / "results.csv"
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert 0.0 <= float(rows[0]["in_fov"]) <= 1.0
    old_fields = [f for f in rows[0] if f != "in_fov"]  # as written before in_fov existed
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=old_fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    assert chase_script.main([*args, "--modes", "cnn", "fused"]) == 0
    with path.open() as fh:
        reader = csv.DictReader(fh)
        resumed = list(reader)
    assert reader.fieldnames == old_fields
    assert [r["mode"] for r in resumed] == ["cnn", "fused"]
    assert resumed[0] == {k: rows[0][k] for k in old_fields}
    assert all(0.0 <= float(r["in_view"]) <= 1.0 for r in resumed)
    # a CSV that is not this script's is refused and left as it is, nothing written beside it
    path.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a results file"):
        chase_script.main(args)
    assert path.read_text() == "a,b\n1,2\n"
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "results.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a results file"):
        chase_script.main([*args[2:], "--out", str(foreign)])
    assert sorted(p.name for p in foreign.iterdir()) == ["results.csv"]


def test_score_threshold_is_checked_recorded_and_resumed(tmp_path, chase_script, capsys):
    bad = tmp_path / "bad"
    with pytest.raises(ValueError, match="score-threshold must be in"):
        chase_script.main(["--out", str(bad), "--score-threshold", "1.5"])
    with pytest.raises(ValueError, match="the oracle has none"):
        chase_script.main(["--out", str(bad), "--oracle", "--cnn-latency-ms", "30",
                           "--score-threshold", "0.4"])
    assert not bad.exists()
    out = tmp_path / "run"
    args = ["--out", str(out), "--worlds", "sparse-forest", "--trajectories", "straight",
            "--seeds", "0", "--seconds", "0.2", "--size", "96x72", "--modes", "cnn",
            "--cnn-latency-ms", "30"]
    assert chase_script.main(args) == 0
    settings = json.loads((out / "settings.json").read_text())
    assert settings["score_threshold"] == 0.4  # the chase's default, not the detector's 0.5
    with pytest.raises(ValueError, match="score_threshold"):
        chase_script.main([*args, "--score-threshold", "0.5"])
    capsys.readouterr()
    assert chase_script.main([*args, "--score-threshold", "0.4"]) == 0  # the same, spelled out
    assert "0 chases to run (1 already" in capsys.readouterr().out
    # a folder from before the option ran at 0.5: resumed only at 0.5, with a hint
    del settings["score_threshold"]
    (out / "settings.json").write_text(json.dumps(settings))
    with pytest.raises(ValueError, match=r"score_threshold.*0\.5.*the settings it holds"):
        chase_script.main(args)
    assert chase_script.main([*args, "--score-threshold", "0.5"]) == 0
    assert "0 chases to run (1 already" in capsys.readouterr().out
    with (out / "results.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 1
    # the threshold reaches the detector: at 1.0 it never finds the prey, at 0 whenever it
    # has a box
    recalls = {}
    for th in ("1.0", "0.0"):
        folder = tmp_path / f"th{th}"
        assert chase_script.main([*args[2:], "--out", str(folder), "--score-threshold", th]) == 0
        with (folder / "results.csv").open() as fh:
            recalls[th] = float(next(csv.DictReader(fh))["cnn_recall"])
    assert recalls["1.0"] == 0.0 < recalls["0.0"]


def test_oracle_folders_record_no_threshold_and_older_ones_resume(tmp_path, chase_script,
                                                                   capsys):
    args = ["--out", str(tmp_path), "--worlds", "sparse-forest", "--trajectories", "straight",
            "--seeds", "0", "--seconds", "0.2", "--size", "96x72", "--oracle",
            "--cnn-latency-ms", "30", "--modes", "cnn"]
    assert chase_script.main(args) == 0
    settings = json.loads((tmp_path / "settings.json").read_text())
    assert settings["score_threshold"] is None
    # oracle folders of session 12 recorded the detector's 0.5, which the oracle never used
    (tmp_path / "settings.json").write_text(json.dumps({**settings, "score_threshold": 0.5}))
    capsys.readouterr()
    assert chase_script.main(args) == 0
    assert "0 chases to run (1 already" in capsys.readouterr().out


def test_repeated_cells_run_once_and_bad_detector_settings_are_refused_first(
        tmp_path, chase_script, capsys):
    args = ["--out", str(tmp_path / "run"), "--worlds", "sparse-forest", "sparse-forest",
            "--trajectories", "straight", "--seeds", "0", "0", "--seconds", "0.2", "--size",
            "96x72", "--oracle", "--cnn-latency-ms", "30", "--modes", "alg2", "alg2"]
    assert chase_script.main(args) == 0
    assert "1 chases to run" in capsys.readouterr().out
    with (tmp_path / "run" / "results.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 1
    bad = tmp_path / "bad"
    with pytest.raises(ValueError, match="exclude each other"):
        chase_script.main(["--out", str(bad), "--oracle", "--detector", "x.pt",
                           "--cnn-latency-ms", "30"])
    with pytest.raises(ValueError, match="no such checkpoint file"):
        chase_script.main(["--out", str(bad), "--detector", str(tmp_path / "none.pt"),
                           "--cnn-latency-ms", "30"])
    assert not bad.exists()


TIMED = ("wall_s", "cpu_s", "median_latency_ms", "fused_latency_ms")
"""Row columns with this host's measured SNN latency, wall or CPU time in them."""


def _untimed(folder):
    with (folder / "results.csv").open() as fh:
        return [{k: v for k, v in r.items() if k not in TIMED} for r in csv.DictReader(fh)]


def test_a_failing_chase_is_named_and_left_out(tmp_path, chase_script, capsys, monkeypatch):
    from spikefuse.sim import chase_protocol

    real = chase_protocol.ChaseWorker.run

    def run(self, job):
        if job.mode == "alg2":
            raise RuntimeError("simulated crash")
        return real(self, job)

    monkeypatch.setattr(chase_protocol.ChaseWorker, "run", run)
    args = ["--out", str(tmp_path), "--worlds", "sparse-forest", "--trajectories", "straight",
            "--seeds", "0", "--seconds", "0.3", "--size", "96x72", "--oracle",
            "--cnn-latency-ms", "30", "--modes", "cnn", "alg2"]
    assert chase_script.main(args) == 1
    captured = capsys.readouterr()
    assert "alg2: FAILED after 2 attempts: RuntimeError: simulated crash" in captured.out
    assert "1 of 2 chases failed" in captured.err
    assert [r["mode"] for r in _untimed(tmp_path)] == ["cnn"]
    monkeypatch.setattr(chase_protocol.ChaseWorker, "run", real)
    assert chase_script.main(args) == 0
    assert "1 chases to run (1 already" in capsys.readouterr().out


@pytest.mark.slow
def test_ray_flies_the_pools_chases_and_folders_resume_either_way(tmp_path, chase_script,
                                                                   capsys):
    pytest.importorskip("ray", reason="Ray is an extra: pip install -e '.[ray]'")
    base = ["--worlds", "sparse-forest", "--trajectories", "straight", "zigzag", "--seconds",
            "0.3", "--size", "96x72", "--oracle", "--cnn-latency-ms", "30", "--modes", "cnn",
            "fused", "--jobs", "2"]
    assert chase_script.main([*base, "--seeds", "0", "1", "--out", str(tmp_path / "pool")]) == 0
    assert chase_script.main([*base, "--seeds", "0", "1", "--out", str(tmp_path / "ray"),
                              "--ray"]) == 0
    assert _untimed(tmp_path / "ray") == _untimed(tmp_path / "pool")  # row for row, in order
    key = lambda r: (r["world"], r["trajectory"], r["seed"], r["mode"])  # noqa: E731
    for first, then, name in ((["--ray"], [], "r2p"), ([], ["--ray"], "p2r")):
        out = tmp_path / name
        assert chase_script.main([*base, "--seeds", "0", "--out", str(out), *first]) == 0
        capsys.readouterr()
        assert chase_script.main([*base, "--seeds", "0", "1", "--out", str(out), *then]) == 0
        assert "4 chases to run (4 already" in capsys.readouterr().out
        assert sorted(_untimed(out), key=key) == sorted(_untimed(tmp_path / "pool"), key=key)
