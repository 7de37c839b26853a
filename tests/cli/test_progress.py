"""Progress bars and compile notes on stderr (``--quiet`` turns them off)."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from spikefuse.cli import main, progress
from spikefuse.events import make_events


@pytest.fixture
def long_npy(tmp_path):
    """A 64×48 recording of 400 epochs (1.5 s)."""
    rng = np.random.default_rng(11)
    n = 40_000
    t = np.sort(rng.integers(0, 1_512_000, n))
    path = tmp_path / "long.npy"
    np.save(path, make_events(t, rng.integers(0, 64, n), rng.integers(0, 48, n),
                              rng.integers(0, 2, n)))
    return path


@pytest.fixture
def no_delay(monkeypatch):
    """Bars appear at once (they wait BAR_DELAY_S, longer than these small runs)."""
    monkeypatch.setattr(progress, "BAR_DELAY_S", 0.0)


@pytest.mark.parametrize("command", ["filter", "convert"])
def test_bars_on_stderr_and_none_with_quiet(long_npy, tmp_path, capsys, no_delay, command):
    def argv(out):
        return ([command, str(long_npy), "--out", str(out)] if command == "filter" else
                [command, str(long_npy), str(out)])

    suffix = ".csv" if command == "filter" else ".h5"
    assert main(argv(tmp_path / f"a{suffix}")) == 0
    captured = capsys.readouterr()
    unit = "epoch" if command == "filter" else "ev"
    assert f"{command}:" in captured.err and unit in captured.err
    assert unit + "/s" not in captured.out  # results only on stdout
    for quiet in (["--quiet"], ["-q"]):
        assert main([*quiet, *argv(tmp_path / f"{quiet[0].strip('-')}{suffix}")]) == 0
        assert capsys.readouterr().err == ""
    assert main([*argv(tmp_path / f"after{suffix}"), "--quiet"]) == 0  # after the command
    assert capsys.readouterr().err == ""


def test_filter_bar_knows_the_epoch_count(long_npy, tmp_path, capsys, no_delay):
    assert main(["filter", str(long_npy), "--out", str(tmp_path / "a.csv")]) == 0
    captured = capsys.readouterr()
    assert "0/400 [" in captured.err  # 400 epochs of 3780 µs
    assert "400 epochs" in captured.out and "[" not in captured.out


def test_bar_waits_before_appearing(capsys):
    bar = progress.progress_bar(total=10, desc="quick", unit="step")
    bar.update(10)
    bar.close()
    assert capsys.readouterr().err == ""  # done within BAR_DELAY_S: no bar at all


def test_compile_is_announced_once(tmp_path, capsys):
    """A kernel never compiled is announced; once cached on disk, it is not."""
    source = tmp_path / "fresh_kernels.py"
    source.write_text("import numba\n\n\n@numba.njit(cache=True)\ndef twice(x):\n"
                      "    return 2 * x\n")

    def load():
        spec = importlib.util.spec_from_file_location("fresh_kernels", source)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    module = load()
    assert progress.announce_compile("the test's", module) is True
    assert capsys.readouterr().err == "compiling the test's kernels (once; cached afterwards)…\n"
    assert module.twice(2) == 4
    again = load()
    assert progress.announce_compile("the test's", again, quiet=True) is False
    assert progress.announce_compile("the test's", again) is False
    assert capsys.readouterr().err == ""
    sys.modules.pop("fresh_kernels", None)


def test_video_emulation_shows_a_bar(tmp_path, capsys, no_delay):
    import cv2

    video = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    rng = np.random.default_rng(3)
    for _ in range(10):
        writer.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    writer.release()
    assert main(["inspect", str(video)]) == 0
    err = capsys.readouterr().err
    assert "emulate events" in err and "/10 [" in err  # the frame count is known
    assert main(["--quiet", "inspect", str(video)]) == 0
    assert capsys.readouterr().err == ""
