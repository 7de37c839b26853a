"""AEDAT4 reader and writer (dv-processing), the container check and the isolated reader."""

from __future__ import annotations

import math
import os
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spikefuse.events import aedat
from spikefuse.events.aedat import (
    AEDAT4_MAGIC,
    GRAVITY_M_S2,
    check_aedat4_container,
    read_aedat4,
    write_aedat4,
)
from spikefuse.events.readers import open_recording
from spikefuse.events.recording import ImuData, Recording
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import EVENT_DTYPE, make_events, validate_events

dv = pytest.importorskip("dv_processing", reason="dv-processing (the aedat extra) is absent")

FUZZ = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
STALL_S = 5.0  # stall limit for corrupt files: any ValueError passes, so short is safe


def _recording(rng, n=5000, size=(64, 48), frames=True, imu=True, accel=True, t0=1_000_000):
    t = np.sort(rng.integers(t0, t0 + 2_000_000, n))
    events = make_events(t, rng.integers(0, size[0], n), rng.integers(0, size[1], n),
                         rng.integers(0, 2, n))
    frame_series = None
    if frames:
        images = rng.integers(0, 256, (4, 24, 32, 3), dtype=np.uint8)
        images[2] = images[2, :, :, :1]  # a grey frame (equal channels) among colour ones
        frame_series = SampleHoldSeries(t0 + np.array([0, 10_000, 10_000, 500_000]), images,
                                        name="frames")
    imu_data = None
    if imu:
        m = 200
        imu_data = ImuData(t0 + 1250 * np.arange(m), rng.normal(0, 0.5, (m, 3)),
                           rng.normal(0, 9.81, (m, 3)) if accel else None)
    return Recording(events, size, imu=imu_data, frames=frame_series,
                     provenance={"device": "TestCam_1"})


def _assert_same(a: Recording, b: Recording):
    np.testing.assert_array_equal(a.events.read_all(), b.events.read_all())
    assert a.events.read_all().dtype == EVENT_DTYPE
    assert a.sensor_size == b.sensor_size
    if b.frames is None:
        assert a.frames is None
    else:
        np.testing.assert_array_equal(a.frames.t_us, b.frames.t_us)
        np.testing.assert_array_equal(np.asarray(a.frames.values), np.asarray(b.frames.values))
    if b.imu is None:
        assert a.imu is None
    else:
        np.testing.assert_array_equal(a.imu.t_us, b.imu.t_us)
        # stored as float32 deg/s and g
        np.testing.assert_allclose(a.imu.gyro, b.imu.gyro, rtol=1e-6, atol=1e-6)
        if b.imu.accel is None:
            assert a.imu.accel is None
        else:
            np.testing.assert_allclose(a.imu.accel, b.imu.accel, rtol=1e-6, atol=1e-5)


@pytest.fixture(scope="module")
def small_file(tmp_path_factory) -> Path:
    """A small AEDAT4 file with events, frames and IMU, written by write_aedat4."""
    path = tmp_path_factory.mktemp("aedat") / "small.aedat4"
    write_aedat4(_recording(np.random.default_rng(7), n=3000), path)
    return path


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------


def test_round_trip_every_stream(tmp_path, rng):
    rec = _recording(rng)
    path = write_aedat4(rec, tmp_path / "rec.aedat4")
    assert path == tmp_path / "rec.aedat4"
    back = read_aedat4(path)
    _assert_same(back, rec)
    assert back.provenance["device"] == "TestCam_1"
    assert back.provenance["format"] == "aedat4"
    assert back.provenance["source"] == str(path)
    assert back.provenance["aedat4_streams"].split(",") == ["events", "frames", "imu"]
    # the in-process decoder gives the same recording as the isolated one
    _assert_same(read_aedat4(path, isolate=False), rec)
    # nothing left behind: no temporary files beside the output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.aedat4"]


def test_round_trip_events_only_and_no_accelerometer(tmp_path, rng):
    rec = _recording(rng, frames=False, accel=False)
    back = read_aedat4(write_aedat4(rec, tmp_path / "a.aedat4", compression="none"))
    _assert_same(back, rec)
    assert back.imu.accel is None and back.frames is None
    rec = _recording(rng, frames=False, imu=False, n=10)
    back = read_aedat4(write_aedat4(rec, tmp_path / "b.aedat4", compression="zstd"))
    _assert_same(back, rec)
    assert back.streams() == ["events"]


def test_round_trip_empty_event_stream(tmp_path, rng):
    rec = Recording(np.zeros(0, EVENT_DTYPE), (20, 10))
    back = read_aedat4(write_aedat4(rec, tmp_path / "e.aedat4"))
    assert back.num_events == 0 and back.sensor_size == (20, 10)


def test_writer_refuses_to_overwrite_and_rejects_bad_arguments(tmp_path, rng):
    rec = _recording(rng, n=100, frames=False, imu=False)
    path = write_aedat4(rec, tmp_path / "x.aedat4")
    before = path.read_bytes()
    with pytest.raises(ValueError, match="exists; pass overwrite=True"):
        write_aedat4(_recording(rng, n=50), path)
    assert path.read_bytes() == before
    write_aedat4(_recording(np.random.default_rng(1), n=50, frames=False, imu=False), path,
                 overwrite=True)
    assert read_aedat4(path).num_events == 50
    with pytest.raises(ValueError, match=r"\.aedat4"):
        write_aedat4(rec, tmp_path / "x.h5")
    with pytest.raises(ValueError, match="compression"):
        write_aedat4(rec, tmp_path / "y.aedat4", compression="gzip")
    with pytest.raises(ValueError, match="does not exist"):
        write_aedat4(rec, tmp_path / "no" / "such" / "z.aedat4")


def test_writer_warns_about_streams_aedat4_cannot_hold(tmp_path, rng):
    rec = _recording(rng, n=100, frames=False)
    rec.self_velocity = SampleHoldSeries(np.array([0]), np.zeros((1, 2)), name="self_velocity")
    with pytest.warns(UserWarning, match="self_velocity"):
        write_aedat4(rec, tmp_path / "w.aedat4")


def test_file_written_by_dv_processing_directly(tmp_path):
    path = tmp_path / "dv.aedat4"
    cfg = dv.io.MonoCameraWriter.Config("DVXplorer_TEST")
    cfg.addEventStream((32, 24))
    cfg.addFrameStream((8, 6))
    cfg.addImuStream()
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    store = dv.EventStore()
    expected = []
    for i in range(500):
        t, x, y, p = 10_000 + 3 * i, i % 32, (7 * i) % 24, bool(i % 3)
        store.push_back(t, x, y, p)
        expected.append((t, x, y, int(p)))
    writer.writeEvents(store)
    bgr = np.zeros((6, 8, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10, 20, 30  # B, G, R
    writer.writeFrame(dv.Frame(10_000, bgr))
    grey = np.arange(48, dtype=np.uint8).reshape(6, 8)
    writer.writeFrame(dv.Frame(11_000, grey))
    # level camera: -1 g on y; 90 deg/s about z
    writer.writeImu(dv.IMU(10_500, 25.0, 0.0, -1.0, 0.0, 0.0, 0.0, 90.0, 0.0, 0.0, 0.0))
    writer.writeImu(dv.IMU(11_500, 25.0, 0.5, 0.0, 0.0, -45.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    del writer

    rec = read_aedat4(path)
    assert rec.sensor_size == (32, 24)
    assert rec.provenance["device"] == "DVXplorer_TEST"
    np.testing.assert_array_equal(rec.events.read_all(),
                                  np.array(expected, dtype=EVENT_DTYPE))
    frames = np.asarray(rec.frames.values)
    assert frames.shape == (2, 6, 8, 3) and frames.dtype == np.uint8
    assert frames[0, 0, 0].tolist() == [30, 20, 10]  # BGR → RGB
    np.testing.assert_array_equal(frames[1], np.repeat(grey[:, :, None], 3, axis=2))
    np.testing.assert_array_equal(rec.frames.t_us, [10_000, 11_000])
    np.testing.assert_array_equal(rec.imu.t_us, [10_500, 11_500])
    np.testing.assert_allclose(rec.imu.accel, [[0, -GRAVITY_M_S2, 0], [GRAVITY_M_S2 / 2, 0, 0]],
                               rtol=1e-6)
    np.testing.assert_allclose(rec.imu.gyro, [[0, 0, math.pi / 2], [-math.pi / 4, 0, 0]],
                               rtol=1e-6)


def test_uppercase_suffix_is_read_through_a_link(tmp_path, small_file):
    upper = tmp_path / "SMALL.AEDAT4"
    upper.write_bytes(small_file.read_bytes())
    assert read_aedat4(upper).num_events == 3000
    assert open_recording(upper).num_events == 3000


# --------------------------------------------------------------------------------------------
# The real DVXplorer recording
# --------------------------------------------------------------------------------------------


def test_dvxplorer_recording_facts(dvxplorer_file):
    rec = read_aedat4(dvxplorer_file)
    events = rec.events.read_all()
    assert rec.sensor_size == (320, 240)
    assert events.size == 111_954
    validate_events(events, rec.sensor_size)
    assert np.all(np.diff(events["t"]) >= 0)
    assert set(np.unique(events["p"]).tolist()) == {0, 1}
    assert rec.frames is None
    assert rec.provenance["device"].startswith("DVXplorer")
    assert rec.provenance["aedat4_streams"] == "events,imu,triggers"
    imu = rec.imu
    assert len(imu) == 475
    assert 700 < imu.rate_hz < 900
    assert np.all(np.diff(imu.t_us) >= 0)
    # units: the camera stands still, so |ω| is tiny (rad/s) and |a| is about 1 g (m/s²)
    assert np.linalg.norm(imu.gyro, axis=1).max() < 0.02
    accel_norm = np.linalg.norm(imu.accel, axis=1)
    assert 9.0 < accel_norm.mean() < 11.5, accel_norm.mean()
    assert accel_norm.std() < 0.2
    # the IMU runs alongside the events
    assert abs(int(imu.t_us[0]) - int(events["t"][0])) < 10_000
    assert 0.58 < rec.duration_us * 1e-6 < 0.60


def test_open_recording_dispatches_to_the_aedat4_reader(dvxplorer_file):
    rec = open_recording(dvxplorer_file, isolate=False)
    assert rec.provenance["format"] == "aedat4"
    assert rec.num_events == 111_954
    assert rec.sensor_size == (320, 240)


def test_container_check_of_the_real_file(dvxplorer_file):
    info = check_aedat4_container(dvxplorer_file)
    assert set(info["streams"].values()) == {"EVTS", "IMUS", "TRIG"}
    assert info["compression"] == 1 and info["packets"] > 0


# --------------------------------------------------------------------------------------------
# Streams and arguments
# --------------------------------------------------------------------------------------------


def test_stream_selection(small_file):
    assert read_aedat4(small_file, stream="events").num_events == 3000
    with pytest.raises(ValueError, match="no stream 'nope'.*events"):
        read_aedat4(small_file, stream="nope")
    with pytest.raises(ValueError, match="not an event stream"):
        read_aedat4(small_file, stream="imu", isolate=False)


def test_missing_paths_and_bad_arguments(tmp_path, small_file):
    with pytest.raises(ValueError, match="no such file"):
        read_aedat4(tmp_path / "none.aedat4")
    with pytest.raises(ValueError, match="no such file"):
        read_aedat4(tmp_path)
    with pytest.raises(ValueError, match="stall_timeout_s"):
        read_aedat4(small_file, stall_timeout_s=0)


def test_without_dv_processing_the_error_names_the_extra(monkeypatch, tmp_path, small_file):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "dv_processing" else real(name, *a))
    with pytest.raises(ImportError, match=r"spikefuse\[aedat\]"):
        read_aedat4(small_file)
    monkeypatch.setitem(sys.modules, "dv_processing", None)
    with pytest.raises(ImportError, match=r"spikefuse\[aedat\]"):
        write_aedat4(Recording(np.zeros(0, EVENT_DTYPE), (4, 4)), tmp_path / "n.aedat4")


# --------------------------------------------------------------------------------------------
# Corrupt files → ValueError naming the file, never another exception, never a hang
# --------------------------------------------------------------------------------------------


def _expect_value_error(path: Path, **kwargs) -> str:
    with pytest.raises(ValueError) as info:
        read_aedat4(path, stall_timeout_s=STALL_S, **kwargs)
    message = str(info.value)
    assert str(path) in message
    return message


def test_empty_random_text_and_wrong_typed_files(tmp_path, rng):
    empty = tmp_path / "empty.aedat4"
    empty.write_bytes(b"")
    assert "empty" in _expect_value_error(empty)
    noise = tmp_path / "noise.aedat4"
    noise.write_bytes(rng.bytes(4096))
    assert "not an AEDAT 4.0 file" in _expect_value_error(noise)
    text = tmp_path / "text.aedat4"
    text.write_text("t x y p\n0.1 1 2 1\n")
    assert "not an AEDAT 4.0 file" in _expect_value_error(text)
    npz = tmp_path / "npz.aedat4"
    with open(npz, "wb") as f:
        np.savez(f, events=np.zeros(3, EVENT_DTYPE))
    _expect_value_error(npz)
    magic_only = tmp_path / "magic.aedat4"
    magic_only.write_bytes(AEDAT4_MAGIC)
    assert "truncated" in _expect_value_error(magic_only)
    bad_header = tmp_path / "hdr.aedat4"
    bad_header.write_bytes(AEDAT4_MAGIC + struct.pack("<I", 64) + rng.bytes(64))
    assert "header" in _expect_value_error(bad_header)


def test_truncated_files(tmp_path, small_file):
    data = small_file.read_bytes()
    for cut in (10, 100, 1000, len(data) // 2, len(data) - 1):
        path = tmp_path / f"cut{cut}.aedat4"
        path.write_bytes(data[:cut])
        message = _expect_value_error(path)
        assert "truncated" in message or "corrupt" in message, message


def test_inserted_bytes_are_caught_by_the_container_check(tmp_path, small_file):
    data = small_file.read_bytes()
    info = check_aedat4_container(small_file)
    first_packet = len(AEDAT4_MAGIC) + 4 + struct.unpack_from("<I", data, 14)[0]
    at = first_packet + 20
    path = tmp_path / "inserted.aedat4"
    path.write_bytes(data[:at] + b"\x00" * 7 + data[at:])
    with pytest.raises(ValueError, match="corrupt"):
        check_aedat4_container(path)
    assert info["packets"] >= 3


def test_a_crashing_decoder_becomes_a_value_error(monkeypatch, small_file):
    monkeypatch.setattr(aedat, "_BOOTSTRAP",
                        "import os, signal\nos.kill(os.getpid(), signal.SIGSEGV)\n")
    with pytest.raises(ValueError, match="crashed.*SIGSEGV"):
        read_aedat4(small_file)


def test_a_hanging_decoder_is_stopped(monkeypatch, small_file):
    monkeypatch.setattr(aedat, "_BOOTSTRAP", "import time\ntime.sleep(60)\n")
    with pytest.raises(ValueError, match="no progress"):
        read_aedat4(small_file, stall_timeout_s=1.0)


def test_a_failing_decoder_reports_its_error(monkeypatch, small_file):
    monkeypatch.setattr(aedat, "_BOOTSTRAP", "import sys\nsys.exit('boom')\n")
    with pytest.raises(ValueError, match="exit status 1.*boom"):
        read_aedat4(small_file)


@FUZZ
@given(data=st.data())
def test_fuzzed_files_raise_value_error_or_read_valid(tmp_path, small_file, data):
    raw = bytearray(small_file.read_bytes())
    kind = data.draw(st.sampled_from(["flip", "insert", "zero", "truncate"]), label="kind")
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 8), label="n_flips")):
            raw[data.draw(st.integers(0, len(raw) - 1))] ^= data.draw(st.integers(1, 255))
    elif kind == "insert":
        at = data.draw(st.integers(0, len(raw)), label="at")
        raw[at:at] = data.draw(st.binary(min_size=1, max_size=40), label="bytes")
    elif kind == "zero":
        at = data.draw(st.integers(0, len(raw) - 1), label="at")
        n = data.draw(st.integers(1, 300), label="n")
        raw[at : at + n] = bytes(len(raw[at : at + n]))
    else:
        raw = raw[: data.draw(st.integers(0, len(raw) - 1), label="cut")]
    path = tmp_path / "fuzz.aedat4"
    path.write_bytes(bytes(raw))
    try:
        rec = read_aedat4(path, stall_timeout_s=STALL_S)
    except ValueError as exc:
        assert str(path) in str(exc)
        return
    assert kind != "truncate"
    validate_events(rec.events.read_all(), rec.sensor_size)


@FUZZ
@given(blob=st.binary(max_size=2000), keep_magic=st.booleans())
def test_random_bytes_raise_value_error(tmp_path, blob, keep_magic):
    path = tmp_path / "random.aedat4"
    path.write_bytes((AEDAT4_MAGIC if keep_magic else b"") + blob)
    _expect_value_error(path)


def test_no_temporary_files_are_left_after_a_failed_read(tmp_path):
    bad = tmp_path / "bad.aedat4"
    bad.write_bytes(AEDAT4_MAGIC + b"\x00" * 10)
    before = set(os.listdir(tmp_path))
    _expect_value_error(bad)
    assert set(os.listdir(tmp_path)) == before


def _many_packet_file(tmp_path, name="table.aedat4"):
    rng = np.random.default_rng(5)
    n = 40_000
    t = np.sort(rng.integers(0, 80_000_000, n))
    rec = Recording(make_events(t, rng.integers(0, 64, n), rng.integers(0, 48, n),
                                rng.integers(0, 2, n)), (64, 48))
    return write_aedat4(rec, tmp_path / name)


def test_a_zeroed_data_table_is_found_by_the_check_before_dv_hangs(tmp_path):
    """dv-processing hangs on a file whose last 200 bytes (in its LZ4-compressed data table)
    are zero; the structural check decodes the table and refuses the file at once."""
    path = _many_packet_file(tmp_path)
    info = check_aedat4_container(path)
    size = path.stat().st_size
    assert size - info["data_table_position"] > 200  # the zeros fall inside the table
    with open(path, "r+b") as f:
        f.seek(size - 200)
        f.write(b"\0" * 200)
    with pytest.raises(ValueError, match=r"the data table at byte \d+: its LZ4 data does not "
                                         r"decode; the file is corrupt"):
        check_aedat4_container(path)
    with pytest.raises(ValueError, match="does not decode"):
        read_aedat4(path, stall_timeout_s=STALL_S)


def test_lz4_decoder_reads_dv_processing_tables(tmp_path, dvxplorer_file):
    for path in (_many_packet_file(tmp_path), dvxplorer_file):
        info = check_aedat4_container(path)
        data = path.read_bytes()[info["data_table_position"]:]
        table = aedat._lz4_frames_decode(data, "table")
        assert table[8:12] == b"FTAB"


def test_lz4_decoder_refuses_broken_blocks():
    frame = aedat._LZ4_MAGIC + bytes([0x60, 0x40, 0x82])
    literal_then_bad_offset = bytes([0x14]) + b"a" + b"\x00\x00" + bytes([0x00])
    body = struct.pack("<I", len(literal_then_bad_offset)) + literal_then_bad_offset
    with pytest.raises(ValueError, match="does not decode"):
        aedat._lz4_frames_decode(frame + body + b"\0\0\0\0", "x")
    good = bytes([0x10]) + b"a" + b"\x01\x00" + bytes([0x30]) + b"bcd"  # 'a', copy ×4, 'bcd'
    out = aedat._lz4_frames_decode(frame + struct.pack("<I", len(good)) + good + b"\0" * 4, "x")
    assert out == b"aaaaabcd"
