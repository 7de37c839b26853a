"""The commands' failures: one line on stderr, a non-zero exit, nothing under a final name.

Each test asserts the message (one line, no traceback), the exit status and that no output (nor
a temporary of it) is left behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from spikefuse.cli import EXIT_INTERRUPTED, main
from spikefuse.events import make_events
from tests.conftest import REPO_ROOT

W, H = 40, 30


def one_line(err: str) -> str:
    """The single line of stderr (asserting there is exactly one, and no traceback)."""
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def leftovers(folder, name: str) -> list[str]:
    """Entries of ``folder`` that are ``name`` or one of its temporaries."""
    return sorted(e for e in os.listdir(folder) if e == name or e.startswith(f".{name}"))


@pytest.fixture
def small_npy(tmp_path):
    rng = np.random.default_rng(3)
    n = 2000
    t = np.sort(rng.integers(0, 60_000, n))
    path = tmp_path / "small.npy"
    np.save(path, make_events(t, rng.integers(0, W, n), rng.integers(0, H, n),
                              rng.integers(0, 2, n)))
    return path


# ---------------------------------------------------------------------------------------------
# malformed YAML, huge --seconds


@pytest.mark.parametrize("flag", ["--config", "--world"])
def test_malformed_yaml_is_one_line(tmp_path, capsys, flag):
    bad = tmp_path / "bad.yaml"
    bad.write_text("seconds: [1, 2\nfps: {\n")
    out = tmp_path / "run.h5"
    rc = main(["--quiet", "simulate", flag, str(bad), "--seconds", "0.1", "--out", str(out)])
    assert rc == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith("spikefuse simulate: error:") and "YAML" in line
    assert leftovers(tmp_path, "run.h5") == [] and leftovers(tmp_path, "run.mp4") == []


def test_huge_seconds_is_one_line(tmp_path, capsys):
    out = tmp_path / "run.h5"
    start = time.perf_counter()
    assert main(["simulate", "--seconds", "1e12", "--out", str(out)]) == 1
    assert time.perf_counter() - start < 30
    line = one_line(capsys.readouterr().err)
    assert line.startswith("spikefuse simulate: error: --seconds 1e+12:") and "memory" in line
    assert leftovers(tmp_path, "run.h5") == [] and leftovers(tmp_path, "run.mp4") == []


def test_memory_error_is_one_line(capsys):
    from spikefuse.cli import script_main

    def boom(argv):
        raise MemoryError("Unable to allocate 218. TiB")

    assert script_main(boom, "prog") == 1
    assert one_line(capsys.readouterr().err) == (
        "prog: error: out of memory (Unable to allocate 218. TiB); ask for less (shorter, "
        "smaller) or free memory")


# ---------------------------------------------------------------------------------------------
# empty RPG folder


def test_empty_rpg_events_file_is_refused(tmp_path, capsys):
    folder = tmp_path / "seq"
    folder.mkdir()
    (folder / "events.txt").write_text("")
    assert main(["inspect", str(folder)]) == 1
    line = one_line(capsys.readouterr().err)
    assert "events.txt: holds no events" in line and "sensor size" in line
    out = tmp_path / "seq.csv"
    assert main(["filter", str(folder), "--out", str(out)]) == 1
    one_line(capsys.readouterr().err)
    assert leftovers(tmp_path, "seq.csv") == []


# ---------------------------------------------------------------------------------------------
# killed runs' temporaries, exclusive create


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_killed_run_temporaries_are_removed_and_nothing_else(small_npy, tmp_path, capsys):
    out = tmp_path / "small.filter.csv"
    from spikefuse.events.staging import host_tag

    dead, live, host = _dead_pid(), os.getppid(), host_tag()
    stale = tmp_path / f".small.filter.csv.tmp-{host}-{dead}-0123abcd.csv"
    kept = [tmp_path / f".small.filter.csv.tmp-{host}-{live}-0123abcd.csv",  # a running writer's
            tmp_path / ".small.filter.csv.tmp-notes.csv",  # a user's files
            tmp_path / f".other.csv.tmp-{host}-{dead}-0123abcd.csv"]  # another output's
    for p in [stale, *kept]:
        p.write_text("x")
    assert main(["--quiet", "filter", str(small_npy), "--out", str(out)]) == 0
    capsys.readouterr()
    assert not stale.exists()
    assert all(p.read_text() == "x" for p in kept)
    assert out.is_file()


def test_second_of_two_runs_writing_the_same_new_output_fails(small_npy, tmp_path, capsys,
                                                              monkeypatch):
    from spikefuse.snn.streaming import StreamingFilter

    out = tmp_path / "small.filter.csv"
    end_epoch = StreamingFilter.end_epoch

    def other_run_finishes_first(self, *a, **k):
        if not out.exists():
            out.write_text("the other run's\n")
        return end_epoch(self, *a, **k)

    monkeypatch.setattr(StreamingFilter, "end_epoch", other_run_finishes_first)
    assert main(["--quiet", "filter", str(small_npy), "--out", str(out)]) == 1
    line = one_line(capsys.readouterr().err)
    assert line == (f"spikefuse filter: error: {out} was created by another run while this one "
                    "was writing; nothing was written (pass --overwrite to replace it)")
    assert out.read_text() == "the other run's\n"
    assert leftovers(tmp_path, "small.filter.csv") == ["small.filter.csv"]


# ---------------------------------------------------------------------------------------------
# a full disk during convert


def test_full_disk_during_convert_is_one_line_without_a_crash(small_npy, tmp_path):
    """ENOSPC from the file system (simulated on the HDF5 writer's file) ends the command with
    one line; libhdf5 used to crash the process afterwards (exit 139)."""
    out = tmp_path / "out.h5"
    code = f"""
import errno, sys
from spikefuse.events import hdf5_writer as hdf5
real_init = hdf5._GuardedFile.__init__

class FullDisk:
    def __init__(self, f, budget):
        self.f, self.budget = f, budget
    def write(self, b):
        n = memoryview(b).nbytes
        if n > self.budget:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.budget -= n
        return self.f.write(b)
    def __getattr__(self, name):
        return getattr(self.f, name)

def init(self, path, final):
    real_init(self, path, final)
    self._f = FullDisk(self._f, 4096)

hdf5._GuardedFile.__init__ = init
from spikefuse.cli import main
sys.exit(main(["--quiet", "convert", {str(small_npy)!r}, {str(out)!r}, "--compression",
               "none"]))
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    line = one_line(proc.stderr)
    assert line == (f"spikefuse convert: error: [Errno 28] cannot write {out}: No space left on "
                    "device; nothing was written")
    assert leftovers(tmp_path, "out.h5") == []


# ---------------------------------------------------------------------------------------------
# Ctrl-C


def test_ctrl_c_exits_130_with_one_line(tmp_path):
    out = tmp_path / "run.h5"
    cmd = [sys.executable, "-m", "spikefuse", "--quiet", "simulate", "--seconds", "60",
           "--size", "64x48", "--no-video", "--out", str(out)]
    # a runner that starts the tests in the background (a non-interactive `cmd &`) has SIGINT
    # ignored, and a child keeps that; Ctrl-C's default is what this test is about
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:  # until it writes its file
            if any(e.startswith(".run.h5.tmp-") for e in os.listdir(tmp_path)):
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == EXIT_INTERRUPTED, err
    assert one_line(err) == "spikefuse simulate: interrupted"
    assert leftovers(tmp_path, "run.h5") == []


# ---------------------------------------------------------------------------------------------
# a damaged AEDAT4 file


def _damaged_aedat4(tmp_path):
    """An AEDAT4 file written by dv-processing whose last 200 bytes (its data table) are zero:
    dv-processing hangs on it."""
    pytest.importorskip("dv_processing", reason="dv-processing (the aedat extra) is absent")
    from spikefuse.events.aedat import write_aedat4
    from spikefuse.events.numpy_io import build_recording

    rng = np.random.default_rng(0)
    n = 40_000
    t = np.sort(rng.integers(0, 80_000_000, n))
    ev = make_events(t, rng.integers(0, 64, n), rng.integers(0, 48, n), rng.integers(0, 2, n))
    path = write_aedat4(build_recording("test", events=ev, sensor_size=(64, 48)),
                        tmp_path / "damaged.aedat4")
    _zero_tail(path)
    return path


def _zero_tail(path, n: int = 200) -> None:
    size = path.stat().st_size
    with open(path, "r+b") as f:
        f.seek(size - n)
        f.write(b"\0" * n)


def test_damaged_aedat4_is_one_line_at_once(tmp_path, capsys):
    path = _damaged_aedat4(tmp_path)
    out = tmp_path / "out.h5"
    start = time.perf_counter()
    assert main(["--quiet", "convert", str(path), str(out), "--stall-timeout-s", "2"]) == 1
    assert time.perf_counter() - start < 10
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"spikefuse convert: error: {path}: the data table at byte ")
    assert line.endswith("the file is corrupt")
    assert leftovers(tmp_path, "out.h5") == []


def test_stalled_aedat4_decoder_stops_after_the_timeout(tmp_path, capsys, monkeypatch):
    """Past the structural check (switched off here), a hung dv-processing is stopped after
    --stall-timeout-s, and the message names the option."""
    from spikefuse.events import aedat

    path = _damaged_aedat4(tmp_path)
    monkeypatch.setattr(aedat, "check_aedat4_container", lambda p: {})
    start = time.perf_counter()
    assert main(["inspect", str(path), "--stall-timeout-s", "1.5"]) == 1
    assert time.perf_counter() - start < 15
    line = one_line(capsys.readouterr().err)
    assert line == (f"spikefuse inspect: error: {path}: dv-processing made no progress for "
                    "1.5 s and was stopped; the file is probably corrupt (for a huge file "
                    "without a data table raise --stall-timeout-s, stall_timeout_s in Python)")


def test_damaged_real_recording_is_one_line(dvxplorer_file, tmp_path, capsys):
    pytest.importorskip("dv_processing", reason="dv-processing (the aedat extra) is absent")
    path = tmp_path / "person.aedat4"
    path.write_bytes(dvxplorer_file.read_bytes())
    _zero_tail(path)
    start = time.perf_counter()
    assert main(["inspect", str(path)]) == 1
    assert time.perf_counter() - start < 10
    assert "the file is corrupt" in one_line(capsys.readouterr().err)


def test_stall_timeout_must_be_positive(small_npy, capsys):
    assert main(["inspect", str(small_npy), "--stall-timeout-s", "0"]) == 1
    assert one_line(capsys.readouterr().err) == (
        "spikefuse inspect: error: --stall-timeout-s must be > 0; got 0")
