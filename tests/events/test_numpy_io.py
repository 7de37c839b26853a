"""NumPy event files (.npy / .npz) and the helpers the readers share."""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spikefuse.events.numpy_io import (
    _read_npy,
    atomic_output,
    check_output_path,
    frame_to_rgb,
    infer_sensor_size,
    read_numpy,
    sensor_size_arg,
    write_numpy,
)
from spikefuse.events.readers import open_recording
from spikefuse.events.recording import (
    CameraIntrinsics,
    GroundTruth,
    ImuData,
    Recording,
)
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import EVENT_DTYPE, make_events

FUZZ = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
TONIC_DTYPE = np.dtype([("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "<i1")])


def _full_recording(rng, n=3000, size=(64, 48)):
    t = np.sort(rng.integers(0, 5_000_000, n))
    events = make_events(t, rng.integers(0, size[0], n), rng.integers(0, size[1], n),
                         rng.integers(0, 2, n))
    w, h = size
    return Recording(
        events, size,
        imu=ImuData(np.arange(50) * 1000, rng.normal(size=(50, 3)), rng.normal(size=(50, 3))),
        self_velocity=SampleHoldSeries(np.array([0, 10, 20]), rng.random((3, 2)) * 100,
                                       name="self_velocity"),
        depth=SampleHoldSeries(np.array([5, 7]), rng.random((2, h, w)).astype(np.float32),
                               name="depth"),
        frames=SampleHoldSeries(np.array([1, 2]),
                                rng.integers(0, 256, (2, 12, 16, 3), dtype=np.uint8),
                                name="frames"),
        ground_truth=GroundTruth.from_boxes(np.array([0, 100]),
                                            [[1, 2, 3, 4], [np.nan] * 4], [True, False],
                                            [12.5, np.nan]),
        intrinsics=CameraIntrinsics(50.0, 51.0, 31.5, 23.5, w, h, (0.1, -0.01, 0, 0, 0.001)),
        provenance={"generator": "test", "seed": "12345"},
    )


def _tonic_events(rng, n=1000, bool_p=False):
    arr = np.zeros(n, TONIC_DTYPE if not bool_p else
                   np.dtype([("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "?")]))
    arr["t"] = np.sort(rng.integers(0, 10**6, n))
    arr["x"] = rng.integers(0, 34, n)
    arr["y"] = rng.integers(0, 34, n)
    arr["p"] = rng.integers(0, 2, n)
    return arr


def _npz(path: Path, **arrays) -> Path:
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("compress", [False, True])
def test_npz_round_trip_every_stream(tmp_path, rng, compress):
    rec = _full_recording(rng)
    path = write_numpy(rec, tmp_path / "rec.npz", compress=compress)
    back = read_numpy(path)
    np.testing.assert_array_equal(back.events.read_all(), rec.events.read_all())
    assert back.events.read_all().dtype == EVENT_DTYPE
    assert back.sensor_size == rec.sensor_size
    for name in ("t_us", "gyro", "accel"):
        np.testing.assert_array_equal(getattr(back.imu, name), getattr(rec.imu, name))
    for name in ("self_velocity", "depth", "frames"):
        a, b = getattr(back, name), getattr(rec, name)
        np.testing.assert_array_equal(a.t_us, b.t_us)
        np.testing.assert_array_equal(a.values, b.values)
        assert a.values.dtype == b.values.dtype
    for name in ("t_us", "center", "box", "visible", "distance_m"):
        np.testing.assert_array_equal(getattr(back.ground_truth, name),
                                      getattr(rec.ground_truth, name))
    assert back.intrinsics == rec.intrinsics
    assert back.provenance == {**rec.provenance, "source": str(path), "format": "npz"}
    assert back.streams() == rec.streams()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.npz"]  # no temp file left


def test_npz_round_trip_minimal(tmp_path):
    rec = Recording(np.zeros(0, EVENT_DTYPE), (7, 5), imu=ImuData([1, 2], np.ones((2, 3))))
    back = read_numpy(write_numpy(rec, tmp_path / "m.npz"))
    assert back.num_events == 0 and back.sensor_size == (7, 5)
    assert back.imu.accel is None
    assert back.streams() == ["events", "imu"]


def test_npy_round_trip_keeps_events_and_warns_about_the_rest(tmp_path, rng):
    rec = _full_recording(rng)
    with pytest.warns(UserWarning, match="imu"):
        path = write_numpy(rec, tmp_path / "ev.npy")
    raw = np.load(path, allow_pickle=False)
    assert raw.dtype == EVENT_DTYPE
    back = read_numpy(path, sensor_size=rec.sensor_size)
    np.testing.assert_array_equal(back.events.read_all(), rec.events.read_all())
    assert back.streams() == ["events"] and back.provenance["format"] == "npy"


def test_writer_refuses_to_overwrite_and_wrong_suffixes(tmp_path, rng):
    rec = Recording(make_events([1], [0], [0], [1]), (2, 2))
    path = write_numpy(rec, tmp_path / "a.npz")
    with pytest.raises(ValueError, match="exists; pass overwrite=True"):
        write_numpy(rec, path)
    write_numpy(Recording(make_events([1, 2], [0, 1], [0, 1], [1, 0]), (2, 2)), path,
                overwrite=True)
    assert read_numpy(path).num_events == 2
    with pytest.raises(ValueError, match=r"\.npy or \.npz"):
        write_numpy(rec, tmp_path / "a.txt")
    with pytest.raises(ValueError, match=r"\.npy or \.npz"):
        read_numpy(tmp_path / "a.txt")


def test_open_recording_dispatches_npy_and_npz(tmp_path, rng):
    arr = _tonic_events(rng)
    np.save(tmp_path / "t.npy", arr)
    _npz(tmp_path / "t.npz", events=arr, sensor_size=np.array([34, 34, 2]))
    a = open_recording(tmp_path / "t.npy", sensor_size=(34, 34))
    b = open_recording(tmp_path / "t.npz")
    assert a.sensor_size == b.sensor_size == (34, 34)
    np.testing.assert_array_equal(a.events.read_all(), b.events.read_all())


# --------------------------------------------------------------------------------------------
# tonic-style and other layouts
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bool_p", [False, True])
def test_tonic_arrays_load_as_they_are(tmp_path, rng, bool_p):
    arr = _tonic_events(rng, bool_p=bool_p)
    np.save(tmp_path / "tonic.npy", arr)
    rec = read_numpy(tmp_path / "tonic.npy")
    ev = rec.events.read_all()
    assert ev.dtype == EVENT_DTYPE
    for f in ("t", "x", "y"):
        np.testing.assert_array_equal(ev[f], arr[f])
    np.testing.assert_array_equal(ev["p"], arr["p"].astype(np.int8))
    # the sensor size is inferred from the coordinates (a lower bound) …
    assert rec.sensor_size == (int(arr["x"].max()) + 1, int(arr["y"].max()) + 1)
    # … unless given, tonic's (W, H, P) included
    assert read_numpy(tmp_path / "tonic.npy", sensor_size=(34, 34, 2)).sensor_size == (34, 34)


def test_tonic_minus_one_polarity_and_missing_polarity(tmp_path):
    arr = np.zeros(3, [("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("p", "<i1")])
    arr["t"] = [1, 2, 3]
    arr["p"] = [1, -1, 1]
    np.save(tmp_path / "pm.npy", arr)
    np.testing.assert_array_equal(read_numpy(tmp_path / "pm.npy").events.read_all()["p"],
                                  [1, 0, 1])
    no_p = np.zeros(2, [("t", "<u4"), ("x", "<u1"), ("y", "<u1")])
    no_p["t"] = [4, 9]
    np.save(tmp_path / "nop.npy", no_p)
    np.testing.assert_array_equal(read_numpy(tmp_path / "nop.npy").events.read_all()["p"],
                                  [1, 1])


def test_npz_event_key_choices(tmp_path, rng):
    arr = _tonic_events(rng, n=10)
    rec = read_numpy(_npz(tmp_path / "only.npz", dvs=arr, meta=np.arange(3)))
    assert rec.num_events == 10
    path = _npz(tmp_path / "two.npz", a=arr, b=arr[:5])
    with pytest.raises(ValueError, match="several structured arrays.*key="):
        read_numpy(path)
    assert read_numpy(path, key="b").num_events == 5
    with pytest.raises(ValueError, match="no array 'c'"):
        read_numpy(path, key="c")
    split = _npz(tmp_path / "split.npz", t=arr["t"], x=arr["x"], y=arr["y"], p=arr["p"])
    np.testing.assert_array_equal(read_numpy(split).events.read_all()["x"], arr["x"])
    with pytest.raises(ValueError, match="no events"):
        read_numpy(_npz(tmp_path / "none.npz", a=np.arange(4)))
    with pytest.raises(ValueError, match=".npz archives only"):
        np.save(tmp_path / "k.npy", arr)
        read_numpy(tmp_path / "k.npy", key="events")


def test_sensor_size_precedence_and_checks(tmp_path, rng):
    arr = _tonic_events(rng, n=50)
    path = _npz(tmp_path / "s.npz", events=arr, sensor_size=np.array([100, 90]))
    assert read_numpy(path).sensor_size == (100, 90)
    assert read_numpy(path, sensor_size=(200, 100)).sensor_size == (200, 100)
    with pytest.raises(ValueError, match="outside the sensor"):
        read_numpy(path, sensor_size=(5, 5))
    with pytest.raises(ValueError, match=r"\[sensor_size\]"):
        read_numpy(_npz(tmp_path / "b.npz", events=arr, sensor_size=np.array([1.5, 2])))
    with pytest.raises(ValueError, match="no events to infer"):
        read_numpy(_npz(tmp_path / "e.npz", events=np.zeros(0, EVENT_DTYPE)))
    assert infer_sensor_size(make_events([0], [3], [4]), "x") == (4, 5)


# --------------------------------------------------------------------------------------------
# Malformed files → ValueError naming the file
# --------------------------------------------------------------------------------------------


def _value_error(path: Path, **kwargs) -> str:
    with pytest.raises(ValueError) as info:
        read_numpy(path, **kwargs)
    assert str(path) in str(info.value)
    return str(info.value)


def test_wrong_typed_and_malformed_contents(tmp_path, rng):
    np.save(tmp_path / "plain.npy", np.zeros((10, 4)))
    assert "(N, 4)" in _value_error(tmp_path / "plain.npy")
    np.save(tmp_path / "obj.npy", np.array([{"t": 1}], dtype=object), allow_pickle=True)
    assert "refusing to unpickle" in _value_error(tmp_path / "obj.npy")
    np.save(tmp_path / "not.npy", np.zeros(3, [("x", "<i2"), ("y", "<i2")]))
    assert "missing field" in _value_error(tmp_path / "not.npy")
    np.save(tmp_path / "2d.npy", np.zeros((2, 2), EVENT_DTYPE))
    assert "1-D" in _value_error(tmp_path / "2d.npy")
    unsorted = make_events([5, 1], [0, 0], [0, 0])
    np.save(tmp_path / "uns.npy", unsorted)
    assert "decrease" in _value_error(tmp_path / "uns.npy")
    fl = np.zeros(2, [("t", "<f8"), ("x", "<f4"), ("y", "<f4"), ("p", "<f4")])
    fl["t"] = [0.5, 1]
    np.save(tmp_path / "float.npy", fl)
    assert "non-integer" in _value_error(tmp_path / "float.npy")
    arr = _tonic_events(rng, n=5)
    cases = {
        "imu.npz": dict(events=arr, imu_gyro=np.zeros((2, 3))),
        "imu_shape.npz": dict(events=arr, imu_t_us=np.arange(2), imu_gyro=np.zeros((2, 2))),
        "imu_float_t.npz": dict(events=arr, imu_t_us=np.array([0.5, 1]),
                                imu_gyro=np.zeros((2, 3))),
        "frames.npz": dict(events=arr, frames_t_us=np.arange(1),
                           frames=np.zeros((1, 4, 4, 3), np.float32)),
        "depth.npz": dict(events=arr, depth_t_us=np.arange(1), depth=np.zeros((1, 3, 3)),
                          sensor_size=np.array([34, 34])),
        "prov.npz": dict(events=arr, provenance_json=np.array("{nope")),
        "intr.npz": dict(events=arr, intrinsics=np.zeros(3)),
        "gt.npz": dict(events=arr, gt_t_us=np.arange(2), gt_center=np.zeros((2, 2))),
        "obj.npz": dict(events=np.array([1, "a"], dtype=object)),
    }
    for name, arrays in cases.items():
        path = tmp_path / name
        with open(path, "wb") as f:
            np.savez(f, allow_pickle=True, **arrays)
        _value_error(path)


def test_empty_random_truncated_and_huge_header_files(tmp_path, rng):
    (tmp_path / "empty.npy").write_bytes(b"")
    assert "not a valid .npy" in _value_error(tmp_path / "empty.npy")
    (tmp_path / "empty.npz").write_bytes(b"")
    assert "not a valid .npz" in _value_error(tmp_path / "empty.npz")
    (tmp_path / "noise.npy").write_bytes(rng.bytes(1000))
    _value_error(tmp_path / "noise.npy")
    _value_error(tmp_path / "missing.npy")
    buf = io.BytesIO()
    np.save(buf, make_events(np.arange(100), np.zeros(100), np.zeros(100)))
    data = buf.getvalue()
    (tmp_path / "cut.npy").write_bytes(data[:-7])
    assert "truncated" in _value_error(tmp_path / "cut.npy")
    # a header announcing 10¹² events must not make the reader allocate 16 TB
    header = "{'descr': [('t', '<i8'), ('x', '<u2')], 'fortran_order': False, 'shape': (10**12,), }"
    header = header.replace("10**12", str(10**12))
    pad = 64 - (10 + len(header) + 1) % 64
    blob = b"\x93NUMPY\x01\x00" + (len(header) + pad + 1).to_bytes(2, "little")
    blob += header.encode() + b" " * pad + b"\n" + b"\x00" * 100
    (tmp_path / "huge.npy").write_bytes(blob)
    assert "truncated" in _value_error(tmp_path / "huge.npy")


@FUZZ
@given(data=st.data())
def test_fuzzed_npy_files(tmp_path, data):
    buf = io.BytesIO()
    n = data.draw(st.integers(0, 40), label="n")
    np.save(buf, make_events(np.arange(n), np.arange(n) % 7, np.arange(n) % 5))
    raw = bytearray(buf.getvalue())
    kind = data.draw(st.sampled_from(["flip", "truncate", "insert"]), label="kind")
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 6))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    elif kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        at = data.draw(st.integers(0, len(raw)))
        raw[at:at] = data.draw(st.binary(min_size=1, max_size=30))
    path = tmp_path / "f.npy"
    path.write_bytes(bytes(raw))
    try:
        rec = read_numpy(path)
    except ValueError as exc:
        assert str(path) in str(exc)
        return
    assert kind != "truncate"
    assert rec.events.read_all().dtype == EVENT_DTYPE


@FUZZ
@given(data=st.data())
def test_fuzzed_npz_files(tmp_path, data):
    path = tmp_path / "f.npz"
    compress = data.draw(st.booleans(), label="compress")
    write_numpy(_full_recording(np.random.default_rng(3), n=200, size=(16, 12)), path,
                overwrite=True,
                compress=compress)
    raw = bytearray(path.read_bytes())
    kind = data.draw(st.sampled_from(["flip", "truncate", "insert", "random"]), label="kind")
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 6))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    elif kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif kind == "insert":
        at = data.draw(st.integers(0, len(raw)))
        raw[at:at] = data.draw(st.binary(min_size=1, max_size=30))
    else:
        raw = bytearray(data.draw(st.binary(max_size=3000)))
    path.write_bytes(bytes(raw))
    try:
        rec = read_numpy(path)
    except ValueError as exc:
        assert str(path) in str(exc)
        return
    assert kind not in ("truncate", "random")
    assert rec.events.read_all().dtype == EVENT_DTYPE


def test_npz_crc_errors_are_value_errors(tmp_path):
    path = _npz(tmp_path / "crc.npz", events=make_events(np.arange(50), np.zeros(50),
                                                          np.zeros(50)))
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("events.npy")
    # flip a data byte near the end of the stored member (past its local header)
    off = info.header_offset
    start = off + 30 + int.from_bytes(raw[off + 26 : off + 28], "little") + int.from_bytes(
        raw[off + 28 : off + 30], "little")
    raw[start + info.compress_size - 5] ^= 0x01
    path.write_bytes(bytes(raw))
    assert "CRC" in _value_error(path)


# --------------------------------------------------------------------------------------------
# Shared helpers
# --------------------------------------------------------------------------------------------


def test_frame_to_rgb(rng):
    bgr = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    np.testing.assert_array_equal(frame_to_rgb(bgr, bgr=True, source="f"), bgr[:, :, ::-1])
    np.testing.assert_array_equal(frame_to_rgb(bgr, bgr=False, source="f"), bgr)
    grey = rng.integers(0, 256, (4, 5), dtype=np.uint8)
    out = frame_to_rgb(grey[:, :, None], bgr=True, source="f")
    assert out.shape == (4, 5, 3) and out.flags.c_contiguous
    assert all(np.array_equal(out[:, :, c], grey) for c in range(3))
    bgra = np.concatenate([bgr, np.full((4, 5, 1), 255, np.uint8)], axis=2)
    np.testing.assert_array_equal(frame_to_rgb(bgra, bgr=True, source="f"), bgr[:, :, ::-1])
    with pytest.raises(ValueError, match="8-bit"):
        frame_to_rgb(np.zeros((2, 2), np.uint16), bgr=True, source="f")
    with pytest.raises(ValueError, match="shape"):
        frame_to_rgb(np.zeros((2, 2, 2), np.uint8), bgr=True, source="f")


def test_output_path_and_atomic_output(tmp_path):
    target = tmp_path / "out.bin"
    assert check_output_path(target, False, suffixes=(".bin",)) == target
    with atomic_output(target) as tmp:
        assert tmp.parent == tmp_path and tmp != target
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new"
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("writer failed")
    assert target.read_bytes() == b"new"
    assert sorted(os.listdir(tmp_path)) == ["out.bin"]
    with pytest.raises(ValueError, match="exists"):
        check_output_path(target, False)
    with pytest.raises(ValueError, match="ending in .h5"):
        check_output_path(target, True, suffixes=(".h5",))


def test_sensor_size_argument(tmp_path):
    assert sensor_size_arg(None) is None
    assert sensor_size_arg((3, 4)) == (3, 4)
    assert sensor_size_arg([3, 4, 2]) == (3, 4)
    for bad in (5, (0, 4), (1.5, 2), "ab"):
        with pytest.raises(ValueError):
            sensor_size_arg(bad)


def test_read_npy_from_a_stream_checks_the_announced_size():
    buf = io.BytesIO()
    np.save(buf, np.arange(10))
    data = buf.getvalue()
    np.testing.assert_array_equal(_read_npy(io.BytesIO(data), len(data), "s"), np.arange(10))
    with pytest.raises(ValueError, match="truncated"):
        _read_npy(io.BytesIO(data[:-8]), len(data) - 8, "s")


def test_provenance_is_json_in_the_archive(tmp_path):
    rec = Recording(make_events([1], [0], [0], [1]), (2, 2), provenance={"a": "ü", "n": "1"})
    path = write_numpy(rec, tmp_path / "p.npz")
    with np.load(path, allow_pickle=False) as z:
        assert json.loads(str(z["provenance_json"])) == {"a": "ü", "n": "1"}
        assert z["sensor_size"].tolist() == [2, 2]


def test_npz_keeps_the_labelled_span(tmp_path):
    gt = GroundTruth(np.array([0, 1000]), np.zeros((2, 2)), np.ones((2, 4)),
                     np.array([True, True]), labelled_until_us=5000)
    rec = Recording(make_events([0, 10], [1, 2], [1, 2]), (8, 8), ground_truth=gt)
    write_numpy(rec, tmp_path / "a.npz")
    assert read_numpy(tmp_path / "a.npz").ground_truth.labelled_until_us == 5000


def test_npy_events_are_memory_mapped_and_streamed(tmp_path):
    """A .npy file is not read whole: its events stay mapped, epochs are converted a block at
    a time, and they are those of the in-memory array."""
    import tracemalloc

    from spikefuse.events.epochs import iter_epochs
    from spikefuse.events.numpy_io import NpyEventSource

    rng = np.random.default_rng(21)
    n = 400_000
    raw = np.zeros(n, dtype=[("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")])
    raw["t"] = np.sort(rng.integers(0, 4_000_000, n))
    raw["x"], raw["y"], raw["p"] = (rng.integers(0, 64, n), rng.integers(0, 48, n),
                                    rng.integers(0, 2, n))
    path = tmp_path / "ev.npy"
    np.save(path, raw)
    rec = read_numpy(path)
    assert isinstance(rec.events, NpyEventSource) and rec.sensor_size == (64, 48)
    rec.events._block = 20_000  # small blocks, so the bound below is tight
    whole = make_events(raw["t"], raw["x"], raw["y"], raw["p"])
    ref = [(e.index, e.t_start_us, e.t_end_us, e.events.copy())
           for e in iter_epochs(whole, 10_000, 5_000, 3_900_000)]
    del whole
    tracemalloc.start()
    got = []
    for e in rec.events.iter_epochs(10_000, 5_000, 3_900_000):
        got.append((e.index, e.t_start_us, e.t_end_us, e.events.size))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert [(i, a, b, ev.size) for i, a, b, ev in ref] == got
    assert peak < n * raw.dtype.itemsize / 4  # a few blocks, not the file
    i0, i1 = np.searchsorted(raw["t"], [100_000, 200_000])
    expected = make_events(raw["t"][i0:i1], raw["x"][i0:i1], raw["y"][i0:i1], raw["p"][i0:i1])
    assert np.array_equal(rec.events.read_time(100_000, 200_000), expected)
    assert all(np.array_equal(e.events, r[3]) for e, r in
               zip(rec.events.iter_epochs(10_000, 5_000, 3_900_000), ref, strict=True))


def test_npy_errors_are_found_while_streaming_the_check(tmp_path):
    from spikefuse.events.numpy_io import NpyEventSource

    ev = make_events(np.arange(50), np.zeros(50), np.zeros(50))
    ev["t"][30] = 0
    path = tmp_path / "bad.npy"
    np.save(path, ev)
    with pytest.raises(ValueError, match="timestamps decrease at event 30: t=0 µs after t=29"):
        read_numpy(path)
    mapped = np.load(path, mmap_mode="r")
    for block in (7, 10):  # inside a block, and at a block's start
        with pytest.raises(ValueError, match=r"^bad.npy: timestamps decrease at event 30: t=0 µs "
                                             r"after t=29 µs"):
            NpyEventSource(mapped, (4, 4), "bad.npy", block_events=block)
