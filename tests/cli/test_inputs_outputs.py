"""The commands' input and output checks: wrong inputs are one-line errors naming the problem,
and nothing the user wrote is replaced or left half-written."""

import argparse
import json
import os
import stat

import numpy as np
import pytest

from spikefuse.cli import main
from spikefuse.cli.filter_cmd import apply_hfov
from spikefuse.cli.inputs import finite_float, latency_ms_or_measured, video_reader_options
from spikefuse.cli.outputs import staged_outputs
from spikefuse.detect.verify import load_verifier
from spikefuse.detect.zoo import load_detector
from spikefuse.events import ImuData, Recording, make_events
from spikefuse.events.numpy_io import write_numpy


@pytest.fixture
def npz_input(tmp_path, rng):
    n = 2000
    ev = make_events(np.sort(rng.integers(0, 1_000_000, n)), rng.integers(0, 64, n),
                     rng.integers(0, 48, n), rng.integers(0, 2, n))
    imu = ImuData(np.arange(0, 1_000_000, 5000), rng.normal(0, 0.5, (200, 3)))
    path = tmp_path / "sample.npz"
    write_numpy(Recording(ev, (64, 48), imu=imu), path)
    return path


def _error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_video_options_only_for_videos():
    assert video_reader_options("a.mp4", max_frames=("--max-frames", 3),
                                mode=("--video-mode", None)) == {"max_frames": 3}
    assert video_reader_options("a.h5", max_frames=("--max-frames", None)) == {}
    with pytest.raises(ValueError, match=r"--max-frames, --video-mode: for video inputs"):
        video_reader_options("a.h5", max_frames=("--max-frames", 3),
                             mode=("--video-mode", "diff"))


def test_video_options_on_a_recording_are_refused(npz_input, tmp_path, capsys):
    assert main(["inspect", str(npz_input), "--max-frames", "5"]) == 1
    assert "--max-frames: for video inputs" in _error(capsys)
    assert main(["convert", str(npz_input), str(tmp_path / "o.h5"), "--video-mode", "diff"]) == 1
    assert "--video-mode: for video inputs" in _error(capsys)
    assert not (tmp_path / "o.h5").exists()
    assert main(["track", str(npz_input), "--event-mode", "diff", "--cnn-latency-ms", "50",
                 "--out", str(tmp_path / "t.csv")]) == 1
    assert "--event-mode: for video inputs" in _error(capsys)


def test_non_finite_numbers_are_refused(npz_input, tmp_path, capsys):
    for value in ("inf", "nan"):
        with pytest.raises(SystemExit) as exc:
            main(["filter", str(npz_input), "--epoch-ms", value,
                  "--out", str(tmp_path / "o.csv")])
        assert exc.value.code == 2
        assert f"argument --epoch-ms: must be a finite number; got '{value}'" in _error(capsys)
    assert finite_float("2.5") == 2.5
    with pytest.raises(argparse.ArgumentTypeError, match="must be a number"):
        finite_float("fast")


def test_a_latency_is_a_number_or_measured():
    assert latency_ms_or_measured("118") == 118.0
    assert latency_ms_or_measured(" Measured ") is None
    for text in ("fast", "inf", "nan"):
        with pytest.raises(argparse.ArgumentTypeError, match="latency in ms or 'measured'"):
            latency_ms_or_measured(text)


def test_convert_names_the_flag_for_an_existing_output(npz_input, tmp_path, capsys):
    out = tmp_path / "o.h5"
    out.write_bytes(b"the user's file")
    assert main(["convert", str(npz_input), str(out)]) == 1
    assert "pass --overwrite" in _error(capsys)
    assert out.read_bytes() == b"the user's file"


def test_simulate_never_writes_its_video_over_the_recording(tmp_path, capsys):
    out = tmp_path / "run.h5"
    out.write_bytes(b"an earlier run")
    base = ["simulate", "--seconds", "0.1", "--size", "64x48", "--no-progress"]
    assert main(base + ["--out", str(out), "--video", str(out), "--overwrite"]) == 1
    assert "run.h5: expected a file ending in .mp4" in _error(capsys)
    assert main(base + ["--out", str(tmp_path / "new.h5"), "--video",
                        str(tmp_path / "v.avi")]) == 1
    assert ".mp4" in _error(capsys)
    assert main(base + ["--out", str(tmp_path / "new.h5"), "--seed", "-1"]) == 1
    assert "--seed must be ≥ 0" in _error(capsys)
    assert out.read_bytes() == b"an earlier run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]


def test_folder_outputs_refuse_a_file_and_leave_nothing_on_bad_settings(tmp_path, capsys):
    a_file = tmp_path / "notes.h5"
    a_file.write_bytes(b"keep me")
    assert main(["dataset", "--seconds", "0.1", "--size", "64x48", "--out", str(a_file)]) == 1
    assert "is a file" in _error(capsys)
    assert main(["demo", "--seconds", "0.5", "--oracle", "--out", str(a_file)]) == 1
    assert "is a file" in _error(capsys)
    assert a_file.read_bytes() == b"keep me"
    assert main(["dataset", "--world", "moon", "--seconds", "0.1", "--size", "64x48",
                 "--no-progress", "--out", str(tmp_path / "ds")]) == 1
    assert "unknown world 'moon'" in _error(capsys)
    assert main(["dataset", "--seeds", "-1", "--out", str(tmp_path / "ds")]) == 1
    assert "--seeds must be ≥ 0" in _error(capsys)
    assert main(["demo", "--oracle", "--hist-bin", "0", "--out", str(tmp_path / "demo")]) == 1
    assert "hist_bin" in _error(capsys)
    assert main(["demo", "--score-threshold", "1.5", "--out", str(tmp_path / "demo")]) == 1
    assert "--score-threshold must be in [0, 1]" in _error(capsys)
    assert main(["demo", "--oracle", "--score-threshold", "0.4",
                 "--out", str(tmp_path / "demo")]) == 1
    assert "the oracle has none" in _error(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.h5"]


def test_checkpoint_errors_are_one_line_and_never_advise_unsafe_loading(tmp_path):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    text = tmp_path / "notes.pt"
    text.write_text("not a checkpoint\n")
    for load in (lambda p: load_detector(None, p), load_verifier):
        with pytest.raises(ValueError) as exc:
            load(empty)
        assert str(exc.value).endswith("(the file is empty)")
        with pytest.raises(ValueError) as exc:
            load(text)
        assert str(exc.value).endswith("(not a torch file)")
        assert "\n" not in str(exc.value) and "weights_only=False" not in str(exc.value)


def test_staged_outputs_get_the_usual_file_mode(tmp_path):
    final = tmp_path / "out.csv"
    old = os.umask(0o022)
    try:
        with staged_outputs(final) as (tmp,):
            tmp.write_text("x\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(final.stat().st_mode) == 0o644


def test_inspect_json_has_no_nan(tmp_path, capsys):
    path = tmp_path / "one.npz"
    write_numpy(Recording(make_events([5], [1], [2], [1]), (8, 8)), path)  # zero duration
    assert main(["inspect", str(path), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out,
                       parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert facts["event_rate_per_s"] is None and facts["events"] == 1


def test_hfov_gives_a_gyro_its_intrinsics(npz_input, rng):
    imu = ImuData(np.arange(0, 1000, 100), rng.normal(0, 0.5, (10, 3)))
    rec = Recording(make_events([5], [1], [2], [1]), (64, 48), imu=imu)
    note = apply_hfov(argparse.Namespace(hfov=None), rec)
    assert "gyro (10 samples) is not used" in note and "--hfov" in note
    assert apply_hfov(argparse.Namespace(hfov=90.0), rec) is None
    assert rec.intrinsics.fx == pytest.approx(32.0)  # (64 / 2) / tan(45°)
    with pytest.raises(ValueError, match="has intrinsics"):
        apply_hfov(argparse.Namespace(hfov=90.0), rec)
    no_gyro = Recording(make_events([5], [1], [2], [1]), (64, 48))
    assert apply_hfov(argparse.Namespace(hfov=None), no_gyro) is None
    with pytest.raises(ValueError, match="has no gyro"):
        apply_hfov(argparse.Namespace(hfov=90.0), no_gyro)


def test_staged_outputs_leave_no_temporary_when_a_later_one_cannot_be_made(tmp_path):
    with pytest.raises(FileNotFoundError):
        with staged_outputs(tmp_path / "a.csv", tmp_path / "missing" / "b.csv"):
            pass
    assert list(tmp_path.iterdir()) == []
