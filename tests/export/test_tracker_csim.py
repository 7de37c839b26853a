"""The target tracker's C++ port (``hls/src/spikefuse_tracker.cpp``) in C-simulation (a real g++
build of ``hls/tb/tb_tracker.cpp`` via ``make -C hls build-tracker``) against
:func:`spikefuse.fusion.kalman.tracker_step` on the seeded synthetic scenarios of
:mod:`spikefuse.export.tracker_golden`; and the testbench's failure modes."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from spikefuse.export.hls import HLS_DIR
from spikefuse.export.tracker_golden import (
    TRACKER_MAGIC,
    default_tracker_sequences,
    write_tracker_vectors,
)


@pytest.fixture(scope="module")
def tb_tracker(tmp_path_factory):
    """The testbench binary, built with g++ into a temporary folder."""
    for tool in ("g++", "make"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed: the tracker's C-simulation builds "
                        f"hls/tb/tb_tracker.cpp with g++ through make")
    build = tmp_path_factory.mktemp("tracker_build")
    proc = subprocess.run(["make", "-s", "-C", str(HLS_DIR), "build-tracker",
                           f"TRACKER_BUILD={build}"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return build / "tb_tracker"


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    """The default scenarios' golden file and its summary."""
    path = tmp_path_factory.mktemp("tracker_golden") / "golden_tracker.txt"
    return path, write_tracker_vectors(path, default_tracker_sequences(seed=0))


def _run(binary, *args):
    return subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def _max_diffs(stdout: str) -> dict[str, tuple[float, float]]:
    """``{quantity: (max abs diff, max rel diff)}`` from the testbench's report."""
    found = re.findall(r"max diff (.+?)\s+abs (\S+)\s+rel (\S+)", stdout)
    return {name.strip(): (float(a), float(r)) for name, a, r in found}


def test_scenarios_exercise_the_tracker(golden):
    """The vectors reach every rule: starts and ends (misses, coasting, uncertainty), gated
    and rejected events, delayed, out-of-order, stale and first-step detections, detections
    outside the gate and re-acquisition, both model sets."""
    path, s = golden
    assert path.read_text().startswith(TRACKER_MAGIC + "\n")
    assert s["steps"] == 640 + 500 + 400
    assert 0.6 * s["steps"] < s["found"] < s["steps"]
    assert s["starts"] >= 5 and s["ends"] >= 4
    assert s["events_accepted"] > 400 and s["events_rejected"] > 50
    assert s["cnn_accepted"] > 80 and s["cnn_misses"] > 20
    assert s["stale"] == 4 and s["first_step"] >= 5  # three detections and a miss
    assert s["outside"] >= 4 and s["reacquired"] >= 2
    assert s["max_cnn_per_interval"] == 2  # two detections in one interval (sorted in)
    assert 50 < s["max_history"] < 256 and s["cv_only"] == 1


@pytest.mark.parametrize("seed", [0, 1])
def test_cpp_agrees_with_python(tb_tracker, golden, tmp_path, seed):
    if seed == 0:
        path = golden[0]
    else:
        path = tmp_path / "golden_tracker.txt"
        write_tracker_vectors(path, default_tracker_sequences(seed=seed))
    proc = _run(tb_tracker, path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert re.search(r"PASS: \d+ checks within tolerance", proc.stdout), proc.stdout
    assert "3 tracker sequences, 1540 steps" in proc.stdout
    d = _max_diffs(proc.stdout)
    assert len(d) == 8, proc.stdout
    assert d["position (px)"][0] <= 1e-6
    assert all(rel <= 1e-9 for _, rel in d.values()), d
    assert d["box_px"] == (0.0, 0.0)  # no matrix maths: bit for bit


def test_self_test(tb_tracker):
    """Error codes leave the state as it was; a full history drops its oldest entry."""
    proc = _run(tb_tracker, "--self-test")
    assert proc.returncode == 0 and "PASS: self-test" in proc.stdout, proc.stdout


def _perturbed(text: str, kind: str) -> str:
    """``text`` with the first ``out`` line of a track changed (``kind``)."""
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines)
             if line.startswith("out 1 ") and (kind != "cnn_accepted" or line.split()[9] == "1"))
    parts = lines[i].split()
    if kind == "position":
        parts[2] = (float.fromhex(parts[2]) + 1e-5).hex()  # 10x the tolerance
    elif kind == "tiny":
        parts[2] = (float.fromhex(parts[2]) + 1e-9).hex()  # well inside it
    elif kind == "found":
        parts[1] = "0"
    elif kind == "cnn_accepted":
        parts[9] = "2"
    lines[i] = " ".join(parts)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("kind,what", [("position", "position"), ("found", "found"),
                                       ("cnn_accepted", "cnn_accepted")])
def test_a_perturbed_golden_file_fails(tb_tracker, golden, tmp_path, kind, what):
    bad = tmp_path / "golden_bad.txt"
    bad.write_text(_perturbed(golden[0].read_text(), kind))
    proc = _run(tb_tracker, bad)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "MISMATCH" in proc.stdout and what in proc.stdout and "FAIL:" in proc.stdout
    assert re.search(r"FAIL: 1 of 1540 steps mismatched", proc.stdout), proc.stdout


def test_tolerances(tb_tracker, golden, tmp_path):
    """A difference inside the position tolerance passes; a tighter one catches it."""
    near = tmp_path / "golden_near.txt"
    near.write_text(_perturbed(golden[0].read_text(), "tiny"))
    assert _run(tb_tracker, near).returncode == 0
    proc = _run(tb_tracker, "--pos-tol", "1e-10", near)
    assert proc.returncode == 1 and "position" in proc.stdout


def test_format_errors(tb_tracker, golden, tmp_path):
    cut = tmp_path / "golden_cut.txt"
    cut.write_text(golden[0].read_text()[:5000])
    proc = _run(tb_tracker, cut)
    assert proc.returncode == 2 and "ERROR" in proc.stderr
    other = tmp_path / "golden_other.txt"
    other.write_text("spikefuse-golden-fusion 2\nsequences 0\n")
    proc = _run(tb_tracker, other)
    assert proc.returncode == 2 and "not a spikefuse golden tracker file" in proc.stderr
    assert _run(tb_tracker, tmp_path / "missing.txt").returncode == 2
