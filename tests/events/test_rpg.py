"""RPG event-camera-dataset folders: reader, writer, parser edge cases, malformed files."""

from __future__ import annotations

import io
import time
import zipfile
from decimal import Decimal
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spikefuse.events.readers import open_recording
from spikefuse.events.recording import CameraIntrinsics, ImuData, Recording
from spikefuse.events.rpg import (
    DAVIS240_SIZE,
    META_FILE,
    ImageSequence,
    _read_event_file,
    read_rpg,
    seconds_to_us,
    us_to_seconds,
    write_rpg,
)
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import EVENT_DTYPE, make_events

FUZZ = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


def _recording(rng, n=4000, size=(240, 180), t0=1_468_939_993_000_000, frame_size=(30, 40)):
    t = np.sort(rng.integers(t0, t0 + 3_000_000, n))
    events = make_events(t, rng.integers(0, size[0], n), rng.integers(0, size[1], n),
                         rng.integers(0, 2, n))
    h, w = frame_size
    images = rng.integers(0, 256, (3, h, w, 3), dtype=np.uint8)
    images[1] = images[1, :, :, :1]  # a grey frame
    frames = SampleHoldSeries(t0 + np.array([0, 1000, 2_500_001]), images, name="frames")
    m = 300
    imu = ImuData(t0 + 1000 * np.arange(m) + 1, rng.normal(0, 1, (m, 3)),
                  rng.normal(0, 9.81, (m, 3)))
    intrinsics = CameraIntrinsics(199.092366542, 198.82882047, 132.192071378, 110.712660011,
                                  size[0], size[1], (-0.368436311798, 0.150947243557,
                                                     -0.000296130534385, -0.000759431726241, 0.0))
    return Recording(events, size, imu=imu, frames=frames, intrinsics=intrinsics,
                     provenance={"device": "DAVIS240C", "seed": "3"})


def _write_text(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------


def test_round_trip_every_stream_is_exact(tmp_path, rng):
    rec = _recording(rng)
    out = write_rpg(rec, tmp_path / "seq")
    assert out == tmp_path / "seq"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["events.txt", "imu.txt", "images.txt", "images", "calib.txt", META_FILE])
    back = read_rpg(out)
    np.testing.assert_array_equal(back.events.read_all(), rec.events.read_all())
    assert back.events.read_all().dtype == EVENT_DTYPE
    assert back.sensor_size == rec.sensor_size
    np.testing.assert_array_equal(back.imu.t_us, rec.imu.t_us)
    np.testing.assert_array_equal(back.imu.gyro, rec.imu.gyro)  # repr: exact float64
    np.testing.assert_array_equal(back.imu.accel, rec.imu.accel)
    np.testing.assert_array_equal(back.frames.t_us, rec.frames.t_us)
    assert isinstance(back.frames.values, ImageSequence)
    assert back.frames.values.shape == rec.frames.values.shape
    np.testing.assert_array_equal(np.asarray(back.frames.values), rec.frames.values)
    assert back.intrinsics == rec.intrinsics
    assert back.provenance["device"] == "DAVIS240C" and back.provenance["seed"] == "3"
    assert back.provenance["format"] == "rpg" and back.provenance["source"] == str(out)
    # the first line is in the dataset's style: seconds with 9 decimals
    first = (out / "events.txt").read_text().splitlines()[0].split()
    assert first[0] == us_to_seconds(int(rec.events.read_all()["t"][0]))
    assert len(first[0].split(".")[1]) == 9
    # grey frames are stored as one-channel PNGs, colour ones as three
    assert cv2.imread(str(out / "images" / "frame_00000001.png"), cv2.IMREAD_UNCHANGED).ndim == 2
    assert cv2.imread(str(out / "images" / "frame_00000000.png"), cv2.IMREAD_UNCHANGED).ndim == 3


def test_sensor_size_is_kept_when_frames_have_another_size(tmp_path, rng):
    rec = _recording(rng, size=(346, 260), frame_size=(48, 64))
    back = read_rpg(write_rpg(rec, tmp_path / "s"))
    assert back.sensor_size == (346, 260)
    (tmp_path / "s" / META_FILE).unlink()  # without the writer's file: the first image's size
    with pytest.raises(ValueError, match="outside the sensor"):
        read_rpg(tmp_path / "s")
    assert read_rpg(tmp_path / "s", sensor_size=(346, 260)).sensor_size == (346, 260)


def test_round_trip_negative_and_unix_times_and_missing_accelerometer(tmp_path):
    t = np.array([-2_000_001, -1, 0, 1, 1_600_000_000_123_457, 9_000_000_000_000_000_001])
    events = make_events(t, [0, 1, 2, 3, 4, 65535], [5, 6, 7, 8, 9, 0], [1, 0, 1, 0, 1, 0])
    imu = ImuData(np.array([5, 6]), np.array([[1e-300, -0.0, 3.5], [np.pi, 1e6, -2.25]]))
    rec = Recording(events, (65536, 10), imu=imu)
    back = read_rpg(write_rpg(rec, tmp_path / "n"))
    np.testing.assert_array_equal(back.events.read_all(), events)
    assert back.imu.accel is None
    np.testing.assert_array_equal(back.imu.gyro, imu.gyro)
    assert back.frames is None and back.intrinsics is None


def test_round_trip_empty_events(tmp_path):
    rec = Recording(np.zeros(0, EVENT_DTYPE), (10, 10))
    back = read_rpg(write_rpg(rec, tmp_path / "e"))
    assert back.num_events == 0 and back.sensor_size == (10, 10)


def test_writer_refuses_a_non_empty_folder_and_overwrites_only_its_layout(tmp_path, rng):
    folder = write_rpg(_recording(rng), tmp_path / "o")
    (folder / "notes.md").write_text("keep me")
    with pytest.raises(ValueError, match="exists; pass overwrite=True"):
        write_rpg(_recording(rng), folder)
    small = Recording(make_events([1, 2], [0, 1], [0, 1], [1, 0]), (240, 180))
    write_rpg(small, folder, overwrite=True)
    assert sorted(p.name for p in folder.iterdir()) == ["events.txt", "notes.md", META_FILE]
    back = read_rpg(folder)
    assert back.num_events == 2 and back.imu is None and back.frames is None
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folder left
    empty = tmp_path / "empty"
    empty.mkdir()
    assert read_rpg(write_rpg(small, empty)).num_events == 2
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        write_rpg(small, tmp_path / "file")


def test_writer_warns_about_streams_it_cannot_hold(tmp_path, rng):
    rec = Recording(make_events([1], [0], [0], [1]), (4, 4),
                    depth=SampleHoldSeries(np.array([0]), np.zeros((1, 4, 4)), name="depth"))
    with pytest.warns(UserWarning, match="depth"):
        write_rpg(rec, tmp_path / "w")


# --------------------------------------------------------------------------------------------
# Folders in the dataset's own style
# --------------------------------------------------------------------------------------------


def _dataset_folder(root: Path) -> Path:
    folder = root / "shapes_rotation"
    _write_text(folder, "events.txt",
                "0.000000000 33 39 1\n0.000011001 158 145 1\n0.000050000 88 143 0\n"
                "0.000055000 174 0 1\n")
    _write_text(folder, "imu.txt",
                "0.003811000 0.418059 0.522574 -9.740236 -0.000870 0.003185 0.005102\n"
                "0.004811000 0.360298 0.522574 -9.736647 0.001343 -0.002213 0.004041\n")
    (folder / "images").mkdir()
    grey = (np.arange(180 * 240) % 251).astype(np.uint8).reshape(180, 240)
    for i in range(2):
        assert cv2.imwrite(str(folder / "images" / f"frame_{i:08d}.png"), grey + i)
    _write_text(folder, "images.txt",
                "0.000000000 images/frame_00000000.png\n0.044553000 images/frame_00000001.png\n")
    _write_text(folder, "calib.txt",
                "199.092366542 198.82882047 132.192071378 110.712660011 -0.368436311798 "
                "0.150947243557 -0.000296130534385 -0.000759431726241 0.0\n")
    _write_text(folder, "groundtruth.txt",
                "0.000000 1.2 0.9 1.3 0.0 0.0 0.0 1.0\n")
    return folder


def test_reads_a_folder_in_the_dataset_layout(tmp_path):
    folder = _dataset_folder(tmp_path)
    rec = read_rpg(folder)
    assert rec.sensor_size == DAVIS240_SIZE  # from the first image
    ev = rec.events.read_all()
    np.testing.assert_array_equal(ev["t"], [0, 11, 50, 55])
    np.testing.assert_array_equal(ev["x"], [33, 158, 88, 174])
    np.testing.assert_array_equal(ev["p"], [1, 1, 0, 1])
    np.testing.assert_array_equal(rec.imu.t_us, [3811, 4811])
    np.testing.assert_allclose(rec.imu.accel[0], [0.418059, 0.522574, -9.740236])
    np.testing.assert_allclose(rec.imu.gyro[1], [0.001343, -0.002213, 0.004041])
    frames = rec.frames.values
    assert frames.shape == (2, 180, 240, 3)
    f1 = frames[-1]
    assert np.array_equal(f1[..., 0], f1[..., 2]) and int(f1[0, 1, 0]) == 2
    np.testing.assert_array_equal(rec.frames.t_us, [0, 44553])
    assert rec.intrinsics.fx == pytest.approx(199.092366542)
    assert rec.intrinsics.distortion[0] == pytest.approx(-0.368436311798)
    assert (rec.intrinsics.width, rec.intrinsics.height) == DAVIS240_SIZE
    assert "camera pose" in rec.provenance["rpg_groundtruth"]
    # open_recording dispatches a folder, and events.txt itself
    assert open_recording(folder).num_events == 4
    assert open_recording(folder / "events.txt").num_events == 4


def test_default_sensor_size_and_its_limit(tmp_path):
    folder = _write_text(tmp_path / "d", "events.txt", "0.1 239 179 1\n").parent
    assert read_rpg(folder).sensor_size == (240, 180)
    _write_text(folder, "events.txt", "0.1 240 10 1\n")
    with pytest.raises(ValueError, match="pass sensor_size"):
        read_rpg(folder)
    assert read_rpg(folder, sensor_size=(346, 260)).sensor_size == (346, 260)
    assert read_rpg(folder, sensor_size=(346, 260, 2)).sensor_size == (346, 260)  # tonic style


def test_events_zip_is_read(tmp_path):
    folder = tmp_path / "z"
    folder.mkdir()
    with zipfile.ZipFile(folder / "events.zip", "w") as z:
        z.writestr("events.txt", "1.0 1 2 1\n2.0 3 4 0\n")
    rec = open_recording(folder)
    np.testing.assert_array_equal(rec.events.read_all()["t"], [1_000_000, 2_000_000])
    with zipfile.ZipFile(folder / "events.zip", "w") as z:
        z.writestr("other.txt", "")
    with pytest.raises(ValueError, match="events.zip"):
        read_rpg(folder)


def test_parser_accepts_comments_blank_lines_crlf_tabs_exponents_and_signs(tmp_path):
    text = ("# t x y p\n\n0.5 1 2 1\r\n0.5\t3\t4\t0\n   \n1.5e0 5 6 -1\n+2.000000 +7 8 1\n"
            "2.0000005 9 10 0")  # no final newline; .5 µs rounds to even
    folder = _write_text(tmp_path / "c", "events.txt", text).parent
    ev = read_rpg(folder).events.read_all()
    np.testing.assert_array_equal(ev["t"], [500_000, 500_000, 1_500_000, 2_000_000, 2_000_000])
    np.testing.assert_array_equal(ev["x"], [1, 3, 5, 7, 9])
    np.testing.assert_array_equal(ev["p"], [1, 0, 0, 1, 0])


@pytest.mark.parametrize(
    ("token", "us"),
    [("0", 0), ("1", 1_000_000), ("0.0000005", 0), ("0.0000015", 2), ("0.00000050001", 1),
     ("-0.0000015", -2), ("1468939993.067416000", 1_468_939_993_067_416),
     ("1468939993.0674165", 1_468_939_993_067_416), ("1e-6", 1), (".25", 250_000),
     ("9223372036854.775807", 9_223_372_036_854_775_807)],
)
def test_seconds_to_us_rounds_the_exact_decimal_half_to_even(token, us):
    assert seconds_to_us(token) == us


@settings(max_examples=200, deadline=None)
@given(st.integers(-(2**62), 2**62))
def test_us_to_seconds_round_trips_exactly(t):
    text = us_to_seconds(t)
    assert seconds_to_us(text) == t
    assert Decimal(text) * 1_000_000 == t


@pytest.mark.parametrize("token", ["nan", "inf", "1,5", "0x10", "", "1e999999", "١"])
def test_seconds_to_us_rejects(token):
    with pytest.raises(ValueError):
        seconds_to_us(token)


@FUZZ
@given(chunk=st.integers(8, 200), n=st.integers(0, 60), seed=st.integers(0, 2**16))
def test_chunked_parsing_equals_whole_file_parsing(chunk, n, seed):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 10**12, n))
    lines = [f"{us_to_seconds(a)} {b} {c} {d}" for a, b, c, d in
             zip(t.tolist(), rng.integers(0, 65536, n).tolist(),
                 rng.integers(0, 65536, n).tolist(), rng.integers(0, 2, n).tolist(),
                 strict=True)]
    data = ("\n".join(lines) + ("\n" if seed % 2 else "")).encode()
    whole = _read_event_file(io.BytesIO(data), "events.txt")
    parts = _read_event_file(io.BytesIO(data), "events.txt", chunk_bytes=chunk)
    np.testing.assert_array_equal(whole, parts)
    np.testing.assert_array_equal(whole["t"], t)


def test_parsing_speed(tmp_path, rng):
    n = 300_000
    rec = Recording(make_events(np.sort(rng.integers(0, 10**10, n)), rng.integers(0, 240, n),
                                rng.integers(0, 180, n), rng.integers(0, 2, n)), (240, 180))
    folder = write_rpg(rec, tmp_path / "speed")
    read_rpg(folder)  # compile / load the cached scanner
    start = time.perf_counter()
    back = read_rpg(folder)
    elapsed = time.perf_counter() - start
    assert back.num_events == n
    assert elapsed < 3.0, f"{n / elapsed:.0f} lines/s"  # ≥ 100 k lines/s even on a busy machine


# --------------------------------------------------------------------------------------------
# Malformed folders → ValueError naming the file and line
# --------------------------------------------------------------------------------------------

GOOD = ["0.000001 1 2 1", "0.000002 3 4 0", "0.000003 5 6 1", "0.000004 7 8 0"]
BAD_LINES = {
    "0.0000025 1 2": "expected 4 columns",
    "0.0000025 1 2 1 9": "expected 4 columns",
    "abc 1 2 1": "bad time",
    "0.0000025 x 2 1": "x must be an integer",
    "0.0000025 1 2.5 1": "y must be an integer",
    "0.0000025 1 2 2": "polarity",
    "0.0000025 -1 2 1": "outside 0",
    "0.0000025 70000 2 1": "outside 0",
    "0.0000000 1 2 1": "earlier than the previous",
    "nan 1 2 1": "bad time",
    "0.0000025 1 2 on": "p must be an integer",
}


@pytest.mark.parametrize(("bad", "message"), list(BAD_LINES.items()))
def test_malformed_event_lines_name_file_and_line(tmp_path, bad, message):
    lines = [GOOD[0], GOOD[1], bad, GOOD[2], GOOD[3]]
    path = _write_text(tmp_path / "m", "events.txt", "\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=message) as info:
        read_rpg(path.parent)
    assert f"{path} line 3" in str(info.value)


@FUZZ
@given(at=st.integers(1, 40), bad=st.sampled_from(sorted(BAD_LINES)), blank=st.booleans(),
       chunk=st.sampled_from([16, 64, 1 << 20]))
def test_malformed_line_numbers_are_exact_across_chunks(at, bad, blank, chunk):
    # events i = 1 … 40 at 10·i µs; the bad line goes after the first `at` of them, with a time
    # between its neighbours (the "0.0000000" line keeps its time: it goes backwards)
    lines = [f"{us_to_seconds(10 * i)} {i % 200} {i % 100} {i % 2}" for i in range(1, 41)]
    lines.insert(at, bad.replace("0.0000025", us_to_seconds(10 * at + 5)))
    if blank:
        lines.insert(0, "")
    data = "\n".join(lines).encode()
    with pytest.raises(ValueError, match=f"events.txt line {at + 1 + blank}:"):
        _read_event_file(io.BytesIO(data), "events.txt", chunk_bytes=chunk)


@FUZZ
@given(blob=st.binary(max_size=3000))
def test_random_bytes_in_events_txt_raise_value_error(tmp_path, blob):
    path = _write_text(tmp_path / "r", "events.txt", "")
    path.write_bytes(b"\xff" + blob)
    with pytest.raises(ValueError, match=r"events\.txt line"):
        read_rpg(path.parent)


@FUZZ
@given(data=st.data())
def test_corrupted_written_folders_raise_value_error_or_read_valid(tmp_path, data):
    rng = np.random.default_rng(data.draw(st.integers(0, 100), label="seed"))
    folder = tmp_path / "cf"
    write_rpg(_recording(rng, n=200), folder, overwrite=True)
    name = data.draw(st.sampled_from(["events.txt", "imu.txt", "images.txt", "calib.txt",
                                      META_FILE, "images/frame_00000000.png"]), label="file")
    raw = bytearray((folder / name).read_bytes())
    kind = data.draw(st.sampled_from(["flip", "truncate", "empty", "insert"]), label="kind")
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 5))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    elif kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif kind == "empty":
        raw = bytearray()
    else:
        at = data.draw(st.integers(0, len(raw)))
        raw[at:at] = data.draw(st.binary(min_size=1, max_size=20))
    (folder / name).write_bytes(bytes(raw))
    try:
        rec = read_rpg(folder)
        if rec.frames is not None:
            np.asarray(rec.frames.values)  # decode every image
    except ValueError as exc:
        assert str(folder) in str(exc)


def test_missing_folder_events_and_malformed_companions(tmp_path):
    with pytest.raises(ValueError, match="no such folder"):
        read_rpg(tmp_path / "none")
    (tmp_path / "nofiles").mkdir()
    with pytest.raises(ValueError, match="no events.txt"):
        read_rpg(tmp_path / "nofiles")
    with pytest.raises(ValueError, match="without events.txt"):
        open_recording(tmp_path / "nofiles")
    folder = _write_text(tmp_path / "f", "events.txt", "0.1 1 2 1\n").parent
    _write_text(folder, "imu.txt", "0.1 1 2 3 4 5 6\n0.2 1 2 3 4 5\n")
    with pytest.raises(ValueError, match=r"imu\.txt line 2: expected 7 columns"):
        read_rpg(folder)
    _write_text(folder, "imu.txt", "0.1 1 2 3 4 5 six\n")
    with pytest.raises(ValueError, match=r"imu\.txt line 1: a value is not a number"):
        read_rpg(folder)
    _write_text(folder, "imu.txt", "0.2 1 2 3 4 5 6\n0.1 1 2 3 4 5 6\n")
    with pytest.raises(ValueError, match=r"imu\.txt line 2: .*earlier"):
        read_rpg(folder)
    (folder / "imu.txt").unlink()
    _write_text(folder, "images.txt", "0.1 images/missing.png\n")
    with pytest.raises(ValueError, match=r"images\.txt line 1: image .* does not exist"):
        read_rpg(folder)
    _write_text(folder, "images.txt", "0.1\n")
    with pytest.raises(ValueError, match=r"images\.txt line 1"):
        read_rpg(folder)
    (folder / "images").mkdir()
    (folder / "images" / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    _write_text(folder, "images.txt", "0.1 images/bad.png\n")
    with pytest.raises(ValueError, match="cannot be decoded"):
        read_rpg(folder)
    (folder / "images.txt").unlink()
    _write_text(folder, "calib.txt", "199.0 198.0 132.0\n")
    with pytest.raises(ValueError, match=r"calib\.txt line 1: expected 4\+ columns"):
        read_rpg(folder)
    _write_text(folder, "calib.txt", "-1 198.0 132.0 110\n")
    with pytest.raises(ValueError, match=r"calib\.txt.*focal"):
        read_rpg(folder)
    (folder / "calib.txt").unlink()
    _write_text(folder, META_FILE, "{not json")
    with pytest.raises(ValueError, match="JSON"):
        read_rpg(folder)
    _write_text(folder, META_FILE, "[]")
    with pytest.raises(ValueError, match="metadata"):
        read_rpg(folder)
    (folder / META_FILE).unlink()
    _write_text(folder, "events.txt", "0.1 " + "1" * (2 << 20))
    with pytest.raises(ValueError, match="longer than"):
        read_rpg(folder)


def test_image_sequence_indexing(tmp_path, rng):
    files = []
    images = rng.integers(0, 256, (3, 5, 7, 3), dtype=np.uint8)
    for i, img in enumerate(images):
        files.append(tmp_path / f"{i}.png")
        cv2.imwrite(str(files[-1]), img[:, :, ::-1])
    seq = ImageSequence(files)
    assert len(seq) == 3 and seq.shape == (3, 5, 7, 3) and seq.dtype == np.uint8
    np.testing.assert_array_equal(seq[0], images[0])
    np.testing.assert_array_equal(seq[-1], images[2])
    np.testing.assert_array_equal(seq[np.int64(1)], images[1])
    np.testing.assert_array_equal(seq[1:], images[1:])
    np.testing.assert_array_equal(seq[[2, 0]], images[[2, 0]])
    np.testing.assert_array_equal(np.asarray(seq), images)
    assert seq[5:].shape == (0, 5, 7, 3)
    with pytest.raises(IndexError):
        seq[3]
    cv2.imwrite(str(files[1]), np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="differs from the first"):
        seq[1]
    with pytest.raises(ValueError, match="at least one"):
        ImageSequence([])
    series = SampleHoldSeries(np.array([0, 5, 9]), seq, name="frames")
    np.testing.assert_array_equal(series.at(-3), images[0])
    np.testing.assert_array_equal(series.at(9), images[2])


def test_an_empty_events_file_without_a_sensor_size_is_refused(tmp_path):
    folder = tmp_path / "empty"
    folder.mkdir()
    (folder / "events.txt").write_text("")
    with pytest.raises(ValueError, match=r"events.txt: holds no events, and the folder gives no "
                                         r"sensor size"):
        read_rpg(folder)
    rec = read_rpg(folder, sensor_size=(346, 260))  # asked for explicitly: an empty recording
    assert rec.num_events == 0 and rec.sensor_size == (346, 260)
