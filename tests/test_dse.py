"""The DSE: a two-cell sweep end to end, resumed without recomputing; sharding; configs."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from spikefuse import dse
from tests.conftest import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dse_script():
    return load_script("eval/dse.py")


def test_tiny_sweep_runs_resumes_and_reports(tmp_path, dse_script, capsys, monkeypatch):
    args = ["--config", str(ROOT / "configs" / "dse" / "tiny.yaml"), "--out", str(tmp_path),
            "--no-progress"]
    assert dse_script.main(args) == 0
    with (tmp_path / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and sorted(r["span"] for r in rows) == ["10", "8"]
    assert set(dse.RESULT_COLUMNS) <= set(rows[0])
    for r in rows:
        for col in ("snn_accuracy", "cnn_accuracy", "fused_accuracy", "fused_tracking"):
            assert 0.0 <= float(r[col]) <= 1.0
        assert float(r["cnn_accuracy"]) == 1.0  # the oracle CNN is exact
        # CNN-only at 30 ms per inference: at most ~33 outputs/s; fused: one per epoch
        assert float(r["cnn_throughput_hz"]) <= 1e3 / 30 + 1
        assert float(r["fused_throughput_hz"]) > 5 * float(r["cnn_throughput_hz"])
        assert int(r["epochs"]) > 50
    assert (tmp_path / "span.png").stat().st_size > 0
    assert "Accuracy against `span`" in (tmp_path / "report.md").read_text()
    capsys.readouterr()

    def boom(*a, **k):
        raise AssertionError("a finished cell was recomputed")

    monkeypatch.setattr(dse, "run_cell", boom)
    assert dse_script.main(args) == 0
    assert "2 done, 0 to run" in capsys.readouterr().out
    # the same folder with other settings: refused, the rows kept as they were
    other = tmp_path / "other.yaml"
    text = yaml.safe_load((ROOT / "configs" / "dse" / "tiny.yaml").read_text())
    text["fixed"]["radius_px"] = 80
    other.write_text(yaml.safe_dump(text))
    before = (tmp_path / "results.csv").read_bytes()
    with pytest.raises(ValueError, match="holds a sweep with other settings"):
        dse_script.main(["--config", str(other), "--out", str(tmp_path), "--no-progress"])
    assert (tmp_path / "results.csv").read_bytes() == before


def test_shards_partition_the_cells():
    sweep = dse.load_sweep(ROOT / "configs" / "dse" / "span.yaml")
    sweep["sources"].pop("videos")
    cells = dse.expand_cells(sweep, dse.list_sequences(sweep))
    assert len(cells) == 4 * 2 * 3  # spans × worlds × seeds
    parts = [dse.shard(cells, f"{k}/3") for k in (1, 2, 3)]
    ids = [c.cell_id for p in parts for c in p]
    assert sorted(ids) == sorted(c.cell_id for c in cells) and len(set(ids)) == len(ids)
    with pytest.raises(ValueError, match="k/n"):
        dse.shard(cells, "4/3")
    with pytest.raises(ValueError, match="k/n"):
        dse.shard(cells, "one")


@pytest.mark.parametrize("name", ["span", "noise", "epoch", "cnn", "fusion_videos", "tiny"])
def test_shipped_sweeps_parse(name):
    sweep = dse.load_sweep(ROOT / "configs" / "dse" / f"{name}.yaml")
    assert sweep["name"] == name and sweep["grid"]


def test_bad_sweeps(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nsources: {sim: {}}\ngrid: {spam: [1]}\n")
    with pytest.raises(ValueError, match="unknown grid keys"):
        dse.load_sweep(bad)
    bad.write_text("name: x\nsources: {sim: {}}\ngrid: {span: []}\n")
    with pytest.raises(ValueError, match="non-empty list"):
        dse.load_sweep(bad)
    with pytest.raises(ValueError, match="no such sweep"):
        dse.load_sweep(tmp_path / "missing.yaml")
    bad.write_text("name: x\nsources: {sim: {}}\ngrid: {span: [8]}\nfixed: {hist_bins: 4}\n")
    with pytest.raises(ValueError, match="unknown fixed keys"):
        dse.load_sweep(bad)
    bad.write_text("name: x\nsources: {sim: {}}\ngrid: {span: [8]}\n"
                   "fixed: {velocity_step_px: 0.1, velocity_bin_px_s: 10}\n")
    with pytest.raises(ValueError, match="not both"):
        dse.load_sweep(bad)


def test_velocity_bins_in_px_per_second_scale_with_the_epoch():
    assert dse.velocity_step_px({"velocity_bin_px_s": 13.2}, 3780) == pytest.approx(0.049896)
    assert dse.velocity_step_px({"velocity_bin_px_s": 13.2}, 40000) == pytest.approx(0.528)
    assert dse.velocity_step_px({"velocity_step_px": 0.05}, 40000) == 0.05
    assert dse.velocity_step_px({}, 3780) == 1.0


def test_caches_and_ids_follow_every_setting(tmp_path):
    """A changed scenario gets its own sequence file; changed fixed settings a new cell id (so
    a resumed sweep never reuses results or recordings made with other settings)."""
    sweep = dse.load_sweep(ROOT / "configs" / "dse" / "tiny.yaml")
    seq = dse.list_sequences(sweep)[0]
    other = dict(sweep, sources={"sim": dict(sweep["sources"]["sim"], seconds=0.5)})
    seq2 = dse.list_sequences(other)[0]
    assert seq.name == seq2.name
    assert dse.sequence_path(tmp_path, seq) != dse.sequence_path(tmp_path, seq2)
    a = dse.expand_cells(sweep, [seq])[0]
    b = dse.expand_cells(dict(sweep, fixed={**sweep["fixed"], "hist_bin": 8}), [seq])[0]
    assert a.setting == b.setting and a.cell_id != b.cell_id


def test_a_bad_trajectory_field_is_named(tmp_path):
    sweep = dse.load_sweep(ROOT / "configs" / "dse" / "tiny.yaml")
    sweep["sources"]["sim"]["trajectory"] = {"kind": "zigzag", "speed": 3.0}
    seq = dse.list_sequences(sweep)[0]
    with pytest.raises(ValueError, match="trajectory"):
        dse.ensure_sim_sequence(tmp_path, seq)


def test_detector_label_follows_the_checkpoint_bytes(tmp_path):
    ckpt = tmp_path / "mine.pt"
    ckpt.write_bytes(b"one")
    a = dse.detector_label(str(ckpt), ckpt)
    ckpt.write_bytes(b"two")
    b = dse.detector_label(str(ckpt), ckpt)
    assert a.startswith("mine-") and b.startswith("mine-") and a != b


def _tiny_fixed_latency(tmp_path, seeds=(0, 1)):
    text = yaml.safe_load((ROOT / "configs" / "dse" / "tiny.yaml").read_text())
    text["sources"]["sim"]["seeds"] = list(seeds)
    text["fixed"]["snn_latency_ms"] = 0.2  # measured latencies would move the fused timing
    path = tmp_path / "tiny_fixed.yaml"
    path.write_text(yaml.safe_dump(text))
    return path


def _rows(folder):
    with (folder / "results.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_pool_rows_equal_in_process_rows_in_order(tmp_path, dse_script):
    cfg = _tiny_fixed_latency(tmp_path)
    for name, jobs in (("one", "1"), ("pool", "2")):
        assert dse_script.main(["--config", str(cfg), "--out", str(tmp_path / name),
                                "--no-progress", "--jobs", jobs]) == 0
    one, pool = _rows(tmp_path / "one"), _rows(tmp_path / "pool")
    assert len(one) == 4 and one == pool


def test_a_failing_cell_is_named_and_its_row_left_out(tmp_path, dse_script, capsys,
                                                      monkeypatch):
    real = dse.run_cell

    def flaky(cell, out):
        if cell.sequence.name.endswith("seed1") and dict(cell.setting)["span"] == 8:
            raise RuntimeError("simulated worker failure")
        return real(cell, out)

    monkeypatch.setattr(dse, "run_cell", flaky)
    cfg = _tiny_fixed_latency(tmp_path)
    args = ["--config", str(cfg), "--out", str(tmp_path / "f"), "--no-progress"]
    assert dse_script.main(args) == 1
    err = capsys.readouterr().err
    assert "1 of 4 cells failed" in err and "seed1" in err and "simulated worker failure" in err
    assert len(_rows(tmp_path / "f")) == 3
    monkeypatch.setattr(dse, "run_cell", real)
    assert dse_script.main(args) == 0  # run again: only the failed cell runs
    assert "3 done, 1 to run" in capsys.readouterr().out
    cells = dse.expand_cells(dse.load_sweep(cfg), dse.list_sequences(dse.load_sweep(cfg)))
    assert sorted(r["cell_id"] for r in _rows(tmp_path / "f")) == sorted(c.cell_id
                                                                         for c in cells)


@pytest.mark.slow
def test_ray_rows_equal_the_pools_and_resume_either_way(tmp_path, dse_script, capsys):
    pytest.importorskip("ray", reason="Ray is an extra: pip install -e '.[ray]'")
    cfg = _tiny_fixed_latency(tmp_path)
    base = ["--config", str(cfg), "--no-progress", "--jobs", "2"]
    assert dse_script.main([*base, "--out", str(tmp_path / "pool")]) == 0
    assert dse_script.main([*base, "--out", str(tmp_path / "ray"), "--ray"]) == 0
    assert _rows(tmp_path / "ray") == _rows(tmp_path / "pool")
    # a Ray-started folder resumed by the pool, and a pool-started one by Ray
    key = lambda r: r["cell_id"]  # noqa: E731
    for first, then, name in ((["--ray"], [], "r2p"), ([], ["--ray"], "p2r")):
        out = tmp_path / name
        assert dse_script.main([*base, "--out", str(out), "--shard", "1/2", *first]) == 0
        n = len(_rows(out))
        capsys.readouterr()
        assert dse_script.main([*base, "--out", str(out), *then]) == 0
        assert f"{n} done, {4 - n} to run" in capsys.readouterr().out
        assert sorted(_rows(out), key=key) == sorted(_rows(tmp_path / "pool"), key=key)


def test_setting_cells_are_the_grids_cells():
    sweep = dse.load_sweep(ROOT / "configs" / "dse" / "tiny.yaml")
    seqs = dse.list_sequences(sweep)
    grid_ids = [c.cell_id for c in dse.expand_cells(sweep, seqs)]
    assert [c.cell_id for c in dse.setting_cells(sweep, seqs, {"span": 10})] == grid_ids[1:]
    assert dse.tune_search_space(sweep) == {"span": [8, 10]}
    with pytest.raises(ValueError, match="unknown setting keys"):
        dse.setting_cells(sweep, seqs, {"spam": 1})


@pytest.mark.slow
def test_a_ray_tune_search_writes_the_grids_rows(tmp_path, dse_script, capsys):
    pytest.importorskip("ray", reason="Ray is an extra: pip install -e '.[ray]'")
    cfg = _tiny_fixed_latency(tmp_path, seeds=(0,))
    base = ["--config", str(cfg), "--no-progress", "--jobs", "2"]
    assert dse_script.main([*base, "--out", str(tmp_path / "grid")]) == 0
    assert dse_script.main([*base, "--out", str(tmp_path / "tune"), "--tune", "4"]) == 0
    out = capsys.readouterr().out
    assert "Ray Tune: 4 settings, mean fused_tracking" in out and "span=" in out
    grid = {r["cell_id"]: r for r in _rows(tmp_path / "grid")}
    tuned = _rows(tmp_path / "tune")
    assert tuned and len({r["cell_id"] for r in tuned}) == len(tuned)  # each cell once
    for r in tuned:
        assert r == grid[r["cell_id"]]
    assert (tmp_path / "tune" / "report.md").is_file()
