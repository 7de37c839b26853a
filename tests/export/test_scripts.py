"""The thin export scripts and the ONNX benchmark run end to end on small sensors."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os

import numpy as np
import pytest
import torch

from spikefuse.events import Recording, make_events
from spikefuse.events.numpy_io import write_numpy
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.module import EgoMotionFilter
from tests.conftest import REPO_ROOT
from tests.export import learned_filter


@pytest.fixture
def run(capsys):
    """Runs a script's ``main(argv)`` in this process (the scripts are thin: no import cost of a
    fresh interpreter) and returns its stdout."""

    def _run(script, *args):
        spec = importlib.util.spec_from_file_location(script.stem, script)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        threads = torch.get_num_threads()
        try:
            assert module.main([str(a) for a in args]) == 0
        finally:
            torch.set_num_threads(threads)
        return capsys.readouterr().out

    return _run


def test_to_hls_script_with_learned_state(run, tmp_path):
    cfg = FilterConfig(height=16, width=24, span=4)
    m = learned_filter(cfg, seed=1)
    torch.save({"state_dict": {f"filter.{k}": v for k, v in m.state_dict().items()}},
               tmp_path / "tuned.pt")
    out = run(REPO_ROOT / "export" / "to_hls.py", "--out", tmp_path / "gen", "--size", "24x16",
               "--span", "4", "--preset", "paper", "--state", tmp_path / "tuned.pt",
               "--frac-bits", "6",
               "--vectors", "random", "--epochs", "2", "--no-fusion")
    assert "quantization error" in out and "F = 6" in out
    man = json.loads((tmp_path / "gen" / "manifest.json").read_text())
    assert man["frac_bits"] == 6 and 0 < man["max_abs_error"] <= 2 ** -7
    assert (tmp_path / "gen" / "golden_random.txt").is_file()
    # the default preset's tables (13 velocity entries at span 4) do not fit these weights
    with pytest.raises(ValueError, match="does not fit .*--preset rules"):
        run(REPO_ROOT / "export" / "to_hls.py", "--out", tmp_path / "gen2", "--size", "24x16",
            "--span", "4", "--state", tmp_path / "tuned.pt", "--no-fusion")
    assert not (tmp_path / "gen2").exists()


def test_to_onnx_filter_script(run, tmp_path):
    out = run(REPO_ROOT / "export" / "to_onnx.py", "filter", "--size", "32x24",
               "--hist-bin", "4", "--out", tmp_path / "f.onnx")
    assert "identical" in out and (tmp_path / "f.onnx").is_file()


def test_to_nir_script(run, tmp_path):
    pytest.importorskip("nir", reason="the optional 'nir' package is not installed")
    out = run(REPO_ROOT / "export" / "to_nir.py", "--size", "32x24", "--out",
               tmp_path / "f.nir")
    assert "3 identical" in out and "not mapped" in out


def test_bench_onnx_runs(run):
    out = run(REPO_ROOT / "eval" / "bench_onnx.py", "--size", "32x24", "--repeats", "2",
               "--warmup", "0", "--events", "50")
    assert "onnxruntime ms" in out and out.count("identical") == 3


def test_quantization_error_script(run):
    out = run(REPO_ROOT / "eval" / "quantization_error.py", "--size", "32x24", "--frac-bits",
              "4", "12", "--epochs", "2")
    rows = [ln.split() for ln in out.splitlines() if ln.strip()[:2] in ("4 ", "12")]
    assert len(rows) == 2
    assert float(rows[0][1]) < 2 ** -4 and float(rows[1][1]) < 2 ** -12  # θ: < 2^-F


def _script_main(script):
    spec = importlib.util.spec_from_file_location(script.stem, script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_a_training_checkpoint_exports_with_its_own_settings(run, tmp_path):
    from spikefuse.export._scripts import filter_from_args, load_state
    from spikefuse.lit import FilterModule

    trained = FilterModule(height=16, width=24, span=4, velocity_step_px=0.05, hist_bin=4)
    with torch.no_grad():
        trained.filter.threshold_raw.fill_(0.25)
        trained.filter.span_h_raw[1] = 0.5
    torch.save({"state_dict": {f"filter.{k}": v for k, v in trained.filter.state_dict().items()},
                "hyper_parameters": dict(trained.hparams)}, tmp_path / "last.ckpt")
    state, fields = load_state(tmp_path / "last.ckpt")
    assert fields["velocity_step_px"] == 0.05 and fields["span"] == 4
    args = argparse.Namespace(size=None, state=str(tmp_path / "last.ckpt"), config=None,
                              preset="rules", epoch_ms=None, span=None, threshold=None,
                              hist_bin=None, min_activity=None, polarity=None, no_binarize=False)
    cfg, module = filter_from_args(args)
    assert (cfg.width, cfg.height, cfg.velocity_step_px, cfg.hist_bin) == (24, 16, 0.05, 4)
    for name, value in trained.filter.effective_parameters().items():
        assert torch.equal(module.effective_parameters()[name], value), name
    out = run(REPO_ROOT / "export" / "to_hls.py", "--out", tmp_path / "gen", "--state",
              tmp_path / "last.ckpt", "--vectors", "random", "--epochs", "1", "--no-fusion")
    man = json.loads((tmp_path / "gen" / "manifest.json").read_text())
    assert man["config"]["velocity_step_px"] == 0.05 and "24x16" in out


def test_a_learned_filter_file_exports_and_the_streaming_filter_refuses_its_kernels(
        run, tmp_path, capsys):
    from spikefuse.cli import main
    from spikefuse.lit.filter import filter_state

    m = learned_filter(FilterConfig(height=16, width=24, span=4), seed=2)
    (tmp_path / "learned_filter.json").write_text(json.dumps(filter_state(m)))
    out = run(REPO_ROOT / "export" / "to_onnx.py", "filter", "--config",
              tmp_path / "learned_filter.json", "--out", tmp_path / "f.onnx")
    assert "24x16" in out and "learned weights" in out
    rng = np.random.default_rng(0)
    events = make_events(np.arange(200) * 50, rng.integers(0, 24, 200), rng.integers(0, 16, 200),
                         np.ones(200))
    write_numpy(Recording(events, (24, 16)), tmp_path / "x.npy")
    assert main(["filter", str(tmp_path / "x.npy"), "--config",
                 str(tmp_path / "learned_filter.json"), "--out", str(tmp_path / "a.csv")]) == 1
    assert "not all ones" in capsys.readouterr().err and not (tmp_path / "a.csv").exists()
    tables_only = EgoMotionFilter(FilterConfig(height=16, width=24, span=4, threshold=1.5),
                                  learnable=True)
    (tmp_path / "tables.json").write_text(json.dumps(filter_state(tables_only)))
    assert main(["filter", str(tmp_path / "x.npy"), "--config", str(tmp_path / "tables.json"),
                 "--out", str(tmp_path / "b.csv")]) == 0
    assert "b.csv" in capsys.readouterr().out


def test_exports_never_replace_a_file_without_overwrite(run, tmp_path, capsys):
    keep = tmp_path / "mine.onnx"
    keep.write_bytes(b"the user's model")
    with pytest.raises(ValueError, match="exists; pass --overwrite"):
        _script_main(REPO_ROOT / "export" / "to_onnx.py")(
            ["filter", "--size", "32x24", "--out", str(keep)])
    assert keep.read_bytes() == b"the user's model"
    gen = tmp_path / "gen"
    run(REPO_ROOT / "export" / "to_hls.py", "--out", gen, "--size", "24x16", "--vectors",
        "random", "synthetic", "--epochs", "1", "--no-fusion")
    with pytest.raises(ValueError, match="already holds a generation"):
        _script_main(REPO_ROOT / "export" / "to_hls.py")(["--out", str(gen), "--size", "24x16"])
    run(REPO_ROOT / "export" / "to_hls.py", "--out", gen, "--size", "32x24", "--vectors",
        "random", "--epochs", "1", "--no-fusion", "--overwrite")
    assert sorted(p.name for p in gen.glob("golden_*.txt")) == ["golden_random.txt"]
    with pytest.raises(ValueError, match="nothing to check"):
        _script_main(REPO_ROOT / "export" / "to_hls.py")(
            ["--out", str(tmp_path / "g2"), "--vectors", "--no-fusion"])
    assert not (tmp_path / "g2").exists()


def test_scripts_answer_bad_input_in_one_line(tmp_path, capsys):
    from spikefuse.cli import script_main

    to_onnx = _script_main(REPO_ROOT / "export" / "to_onnx.py")
    assert script_main(to_onnx, "to_onnx.py", ["filter", "--span", "0", "--out",
                                               str(tmp_path / "f.onnx")]) == 1
    assert main_error(capsys) == "to_onnx.py: error: FilterConfig.span must be ≥ 1; got 0"
    assert script_main(to_onnx, "to_onnx.py", ["filter", "--state", str(tmp_path / "no.pt"),
                                               "--out", str(tmp_path / "f.onnx")]) == 1
    assert "--state" in main_error(capsys) and not (tmp_path / "f.onnx").exists()


def main_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


def test_a_failed_onnx_check_leaves_no_file(tmp_path, capsys, monkeypatch):
    """onnxruntime disagreeing with torch (forced here) is exit status 1 with one line, and the
    model that failed is not left under --out (nor under its temporary name)."""
    from spikefuse.cli import script_main
    from spikefuse.export import onnx as sx

    real = sx.run_filter_session

    def disagreeing(*args, **kwargs):
        got = list(real(*args, **kwargs))
        got[0] = got[0] + 1
        return tuple(got)

    monkeypatch.setattr(sx, "run_filter_session", disagreeing)
    out = tmp_path / "f.onnx"
    to_onnx = _script_main(REPO_ROOT / "export" / "to_onnx.py")
    assert script_main(to_onnx, "to_onnx.py", ["filter", "--size", "16x12", "--out",
                                               str(out)]) == 1
    captured = capsys.readouterr()
    assert "DIFFERENT" in captured.out
    err = captured.err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert err == f"to_onnx.py: error: the onnxruntime check failed; {out} was not written"
    assert os.listdir(tmp_path) == []


@pytest.mark.slow
def test_detector_export_of_a_1x1_image_fails_without_a_file(tmp_path, capsys):
    from spikefuse.cli import script_main

    out = tmp_path / "d.onnx"
    to_onnx = _script_main(REPO_ROOT / "export" / "to_onnx.py")
    assert script_main(to_onnx, "to_onnx.py", ["detector", "--image-size", "1x1", "--out",
                                               str(out)]) == 1
    captured = capsys.readouterr()
    assert "FAIL" in captured.out
    err = captured.err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert err == f"to_onnx.py: error: the onnxruntime check failed; {out} was not written"
    assert os.listdir(tmp_path) == []
