"""The thin export scripts and the ONNX benchmark run end to end on small sensors."""

from __future__ import annotations

import importlib.util
import json

import pytest
import torch

from spikefuse.snn.config import FilterConfig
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
               "--span", "4", "--state", tmp_path / "tuned.pt", "--frac-bits", "6",
               "--vectors", "random", "--epochs", "2", "--no-fusion")
    assert "quantization error" in out and "F = 6" in out
    man = json.loads((tmp_path / "gen" / "manifest.json").read_text())
    assert man["frac_bits"] == 6 and 0 < man["max_abs_error"] <= 2 ** -7
    assert (tmp_path / "gen" / "golden_random.txt").is_file()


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
