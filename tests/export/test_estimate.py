"""Cycle estimate: IIs read from the kernel source, hand-checked trip counts, the ≥ 4× target,
the estimate script."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from spikefuse.export.estimate import (
    PAPER_CYCLES_PER_EVENT,
    PAPER_EPOCH_CYCLES,
    Assumptions,
    bram18,
    estimate_cycles,
    memory_estimate,
    pipeline_iis,
)
from spikefuse.export.fixed_point import quantize_filter
from spikefuse.export.hls import HLS_DIR, geometry
from spikefuse.snn.config import FilterConfig
from tests.conftest import REPO_ROOT

VGA = FilterConfig(height=480, width=640, hist_bin=10)


def test_iis_come_from_the_kernel_source():
    assert pipeline_iis() == {"SF_EVENTS": 2, "SF_SCAN": 1, "SF_COLS": 1}


def test_iis_follow_an_edited_source(tmp_path):
    src = (HLS_DIR / "src" / "spikefuse_filter.cpp").read_text()
    edited = tmp_path / "k.cpp"
    edited.write_text(src.replace("#pragma HLS PIPELINE II=2", "#pragma HLS PIPELINE II=3"))
    assert pipeline_iis(edited)["SF_EVENTS"] == 3
    edited.write_text(src.replace("SF_COLS:", "COLUMNS:"))
    with pytest.raises(ValueError, match="SF_COLS"):
        pipeline_iis(edited)


def test_640x480_hand_count_and_the_4x_target():
    qf, _ = quantize_filter(VGA, 0)
    g = geometry(qf, 8)
    a = Assumptions()
    e = estimate_cycles(g, assumptions=a)
    # 480 rows x 80 words at II 1, 640 columns at II 1
    assert e.scan_cycles == 480 * 80 - 1 + a.depth_scan
    assert e.cols_cycles == 640 - 1 + a.depth_cols
    assert e.epoch_cycles == e.scan_cycles + e.cols_cycles + a.fusion_cycles + a.overhead_cycles
    assert PAPER_EPOCH_CYCLES == 315_000
    assert PAPER_EPOCH_CYCLES / e.epoch_cycles >= 4.0
    assert e.cycles_per_event == 2 < PAPER_CYCLES_PER_EVENT
    assert e.layer1_cycles(0) == 0 and e.layer1_cycles(1000) == 999 * 2 + a.depth_events
    # one lane is the paper's design point: no gain on the scan
    assert estimate_cycles(geometry(qf, 1)).epoch_cycles > 0.95 * PAPER_EPOCH_CYCLES


def test_memory_estimate():
    assert bram18(512, 36) == 1 and bram18(1024, 36) == 2 and bram18(16384, 1) == 1
    assert bram18(2400, 32) == 5
    qf, _ = quantize_filter(VGA, 0)
    mem = memory_estimate(geometry(qf, 8))
    assert mem["eh (2H potentials)"]["bits"] == 480 * 640 * 4  # 4-bit potentials, no padding
    assert mem["ev (2V potentials)"]["bits"] == 480 * 640 * 4
    assert mem["total"]["bram18"] < 750  # below the paper's 375 BRAM36


def test_estimate_script(tmp_path):
    out = tmp_path / "est.json"
    proc = subprocess.run([sys.executable, str(REPO_ROOT / "eval" / "hls_estimate.py"),
                           "--size", "640x480", "--lanes", "8", "--json", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ESTIMATE" in proc.stdout and "not synthesized" in proc.stdout
    data = json.loads(out.read_text())
    assert data["estimate"] is True and data["designs"][0]["ratio_vs_paper"] >= 4.0
