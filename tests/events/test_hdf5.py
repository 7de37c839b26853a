"""The project's HDF5 recording format: writer, streaming writer, lazy reader, DSEC, converter."""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spikefuse.events import (
    ArrayEventSource,
    CameraIntrinsics,
    Epoch,
    EventSource,
    GroundTruth,
    ImuData,
    Recording,
    SampleHoldSeries,
    hdf5_check,
    hdf5_writer,
    make_events,
    open_recording,
)
from spikefuse.events import hdf5 as hdf5_module
from spikefuse.events.hdf5 import (
    FORMAT_NAME,
    FORMAT_VERSION,
    Hdf5Array,
    Hdf5EventSource,
    read_hdf5,
)
from spikefuse.events.hdf5_writer import Hdf5RecordingWriter, convert_to_hdf5, write_hdf5
from spikefuse.events.staging import host_tag
from spikefuse.events.video import VideoFrames, video_to_recording

REPO_ROOT = Path(__file__).resolve().parents[2]
W, H = 32, 24
HYPOTHESIS = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
VERIFY_TIMEOUT_S = 5.0
"""Time limit of the isolated metadata check in the corruption tests: a file that makes libhdf5
loop costs this long (the default, 30 s, would make the fuzzing tests slow)."""


# ---------------------------------------------------------------------------------------------
# helpers


def random_events(rng, n, duration_us, sensor=(W, H), t0=0, gaps=True):
    """Sorted random events with repeated timestamps and (optionally) empty stretches."""
    t = np.sort(rng.integers(t0, t0 + duration_us, n))
    if gaps and n:
        # carve two silent stretches so some epochs and index bins are empty
        for _ in range(2):
            a = rng.integers(t0, t0 + duration_us)
            keep = (t < a) | (t >= a + duration_us // 10)
            t = t[keep]
    m = t.size
    return make_events(t, rng.integers(0, sensor[0], m), rng.integers(0, sensor[1], m),
                       rng.integers(0, 2, m))


def full_recording(rng, n=3000, duration_us=50_000):
    ev = random_events(rng, n, duration_us)
    imu = ImuData(np.arange(0, duration_us, 1000), rng.normal(size=(50, 3)),
                  rng.normal(size=(50, 3)))
    sv = SampleHoldSeries(np.arange(0, duration_us, 5000), rng.random((10, 2)) * 100,
                          "self_velocity")
    depth_t = np.array([0, 7000, 7000, 21000, 40000])
    depth = SampleHoldSeries(depth_t, (rng.random((5, H, W)) * 10).astype(np.float32), "depth")
    depth.values[1, 2, 3] = np.nan
    frames = SampleHoldSeries(np.arange(0, duration_us, 12500),
                              rng.integers(0, 256, (4, H, W, 3), dtype=np.uint8), "frames")
    visible = np.array([True, False, True, True, False])
    box = rng.random((5, 4)) * 10
    box[~visible] = np.nan
    gt = GroundTruth.from_boxes(np.arange(0, duration_us, 10000), box, visible,
                                [1.5, np.nan, 3.0, 4.0, np.nan], labelled_until_us=45_000)
    intr = CameraIntrinsics(30.0, 31.5, 15.5, 11.5, W, H, (0.1, -0.01, 0.0, 0.0, 0.002))
    provenance = {"seed": "12345", "generator": "test_hdf5", "unicode ü/key": "välue"}
    return Recording(ev, (W, H), imu=imu, self_velocity=sv, depth=depth, frames=frames,
                     ground_truth=gt, intrinsics=intr, provenance=provenance)


def assert_same_recording(a: Recording, b: Recording):
    assert a.sensor_size == b.sensor_size
    np.testing.assert_array_equal(a.events.read_all(), b.events.read_all())
    assert a.events.read_all().dtype == b.events.read_all().dtype
    for name in ("imu", "self_velocity", "linear_velocity", "depth", "frames", "ground_truth",
                 "intrinsics"):
        assert (getattr(a, name) is None) == (getattr(b, name) is None), name
    if a.imu is not None:
        np.testing.assert_array_equal(a.imu.t_us, b.imu.t_us)
        np.testing.assert_array_equal(a.imu.gyro, b.imu.gyro)
        if a.imu.accel is None:
            assert b.imu.accel is None
        else:
            np.testing.assert_array_equal(a.imu.accel, b.imu.accel)
    for name in ("self_velocity", "linear_velocity", "depth", "frames"):
        sa, sb = getattr(a, name), getattr(b, name)
        if sa is not None:
            np.testing.assert_array_equal(sa.t_us, sb.t_us)
            va, vb = np.asarray(sa.values[:]), np.asarray(sb.values[:])
            assert va.dtype == vb.dtype, name
            np.testing.assert_array_equal(va, vb)
    if a.ground_truth is not None:
        for f in ("t_us", "center", "box", "visible", "distance_m"):
            np.testing.assert_array_equal(getattr(a.ground_truth, f),
                                          getattr(b.ground_truth, f))
        assert a.ground_truth.labelled_until_us == b.ground_truth.labelled_until_us
    assert a.intrinsics == b.intrinsics
    assert a.provenance == b.provenance


def assert_same_epochs(got, want):
    got, want = list(got), list(want)
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert isinstance(g, Epoch)
        assert (g.index, g.t_start_us, g.t_end_us) == (w.index, w.t_start_us, w.t_end_us)
        assert g.events.dtype == w.events.dtype
        np.testing.assert_array_equal(g.events, w.events)


def h5_tree(path):
    """Every dataset's values and every attribute of a file, for file-to-file comparisons."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            out[name + "@attrs"] = {k: np.asarray(v).tolist() for k, v in obj.attrs.items()}
        f.visititems(visit)
        out["@root"] = {k: np.asarray(v).tolist() for k, v in f.attrs.items()}
    return out


def assert_same_tree(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:
            assert a[k] == b[k], k


@pytest.fixture
def small_file(tmp_path, rng):
    path = tmp_path / "small.h5"
    rec = full_recording(rng)
    write_hdf5(rec, path, chunk_events=256)
    return path, rec


# ---------------------------------------------------------------------------------------------
# round trip and layout


def test_round_trip_every_stream(tmp_path, rng):
    rec = full_recording(rng)
    path = write_hdf5(rec, tmp_path / "rec.h5", chunk_events=500)
    assert path == tmp_path / "rec.h5"
    with read_hdf5(path) as back:
        assert isinstance(back.events, Hdf5EventSource)
        assert isinstance(back.events, EventSource)
        assert_same_recording(rec, back)
        assert back.streams() == rec.streams()
        # depth and frames stay on disk
        assert isinstance(back.depth.values, Hdf5Array)
        assert isinstance(back.depth.values.dataset, h5py.Dataset)
        assert isinstance(back.frames.values, Hdf5Array)
        np.testing.assert_array_equal(back.depth.at(7500), rec.depth.values[2])
        np.testing.assert_array_equal(back.frames.at_many([0, 13000]),
                                      rec.frames.values[[0, 1]])
        assert back.ground_truth.at(15000).visible is False
        assert back.events.num_events == rec.num_events
        assert back.events.t_first_us == rec.events.t_first_us
        assert back.events.t_last_us == rec.events.t_last_us
        assert back.summary()["events"] == rec.num_events
    # closed with the recording
    with pytest.raises(ValueError, match="rec.h5"):
        back.depth.values[0]


def test_file_layout(tmp_path, rng):
    rec = full_recording(rng)
    path = write_hdf5(rec, tmp_path / "rec.h5", chunk_events=500, index_us=250)
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == FORMAT_NAME
        assert f.attrs["version"] == FORMAT_VERSION
        assert (f.attrs["sensor_width"], f.attrs["sensor_height"]) == (W, H)
        for name, dtype in (("t", np.int64), ("x", np.uint16), ("y", np.uint16),
                            ("p", np.int8)):
            ds = f["events"][name]
            assert ds.dtype == dtype
            assert ds.chunks == (500,)
            assert "32001" in ds._filters  # Blosc (hdf5plugin), the default
            assert ds.maxshape == (None,)
        assert f["depth/values"].dtype == np.float32
        assert f["depth/values"].chunks == (1, H, W)
        assert f["frames/rgb"].chunks == (1, H, W, 3)
        assert f["imu/gyro"].shape == (50, 3)
        assert f["self_velocity/v"].shape == (10, 2)
        assert f["ground_truth/visible"].dtype == bool
        cam = f["camera"].attrs
        assert (cam["fx"], cam["fy"], cam["width"], cam["height"]) == (30.0, 31.5, W, H)
        assert dict(f["provenance"].attrs) == rec.provenance
        # the time index: first event at or after t_index0 + k·index_us; one past the end
        index = f["events/index"]
        assert index.attrs["index_us"] == 250
        t = f["events/t"][:]
        t0 = int(index.attrs["t_index0_us"])
        assert t0 == t[0]
        k = np.arange(index.shape[0])
        np.testing.assert_array_equal(index[:], np.searchsorted(t, t0 + 250 * k, side="left"))
        assert index[-1] == t.size
        assert t0 + 250 * (index.shape[0] - 1) > t[-1] >= t0 + 250 * (index.shape[0] - 2)


def test_events_only_and_empty_recordings(tmp_path, rng):
    ev = random_events(rng, 100, 10_000)
    rec = Recording(ev, (W, H))
    with read_hdf5(write_hdf5(rec, tmp_path / "a.h5")) as back:
        assert back.streams() == ["events"]
        assert back.provenance == {}
        assert_same_recording(rec, back)
    empty = Recording(ev[:0], (W, H))
    with read_hdf5(write_hdf5(empty, tmp_path / "b.h5")) as back:
        src = back.events
        assert src.num_events == 0 and src.t_first_us is None and src.t_last_us is None
        assert src.read_all().size == 0
        assert src.read_time(-10, 10).size == 0
        assert list(src.iter_epochs(100)) == []
        assert_same_epochs(src.iter_epochs(100, 0, 250),
                           ArrayEventSource(ev[:0]).iter_epochs(100, 0, 250))


def test_imu_without_accel(tmp_path, rng):
    rec = Recording(random_events(rng, 50, 1000), (W, H),
                    imu=ImuData(np.arange(5), rng.normal(size=(5, 3))))
    with read_hdf5(write_hdf5(rec, tmp_path / "a.h5")) as back:
        assert back.imu.accel is None
        assert_same_recording(rec, back)


def _with_linear_velocity(rec: Recording, rng) -> Recording:
    t = np.arange(0, 50_000, 5000)
    v = rng.normal(size=(t.size, 3)) * np.array([1.0, 0.5, 4.0])
    return dataclasses.replace(rec, linear_velocity=SampleHoldSeries(t, v, "linear_velocity"))


def test_linear_velocity_round_trip_and_layout(tmp_path, rng):
    rec = _with_linear_velocity(full_recording(rng), rng)
    assert rec.streams().index("linear_velocity") == rec.streams().index("self_velocity") + 1
    path = write_hdf5(rec, tmp_path / "lv.h5")
    with h5py.File(path, "r") as f:
        assert f["linear_velocity/v"].shape == (10, 3)
        assert f["linear_velocity/v"].dtype == np.float64
        assert f["linear_velocity/t_us"].dtype == np.int64
    with read_hdf5(path) as back:
        lv = back.linear_velocity
        assert lv.name == "linear_velocity" and lv.t_us.dtype == np.int64
        np.testing.assert_array_equal(lv.t_us, rec.linear_velocity.t_us)
        np.testing.assert_array_equal(lv.values, rec.linear_velocity.values)
        assert_same_recording(rec, back)
        assert back.streams() == rec.streams()
        assert back.summary()["linear_velocity_samples"] == 10
    # converting keeps it
    out = convert_to_hdf5(path, tmp_path / "copy.h5")
    with read_hdf5(out) as copy:
        np.testing.assert_array_equal(copy.linear_velocity.values, rec.linear_velocity.values)


def test_files_without_linear_velocity_read_as_none(tmp_path, rng):
    path = write_hdf5(full_recording(rng), tmp_path / "old.h5")
    with h5py.File(path, "r") as f:
        assert "linear_velocity" not in f
    with read_hdf5(path) as back:
        assert back.linear_velocity is None and "linear_velocity" not in back.streams()
        assert back.self_velocity is not None


def test_malformed_linear_velocity_raises_value_error(tmp_path, rng):
    rec = full_recording(rng)
    two = SampleHoldSeries(np.arange(4), np.zeros((4, 2)), "linear_velocity")
    with pytest.raises(ValueError, match=r"linear_velocity.*\(T_x, T_y, T_z\)"):
        dataclasses.replace(rec, linear_velocity=two)
    with pytest.raises(ValueError, match="SampleHoldSeries"):
        dataclasses.replace(rec, linear_velocity=np.zeros((4, 3)))
    with Hdf5RecordingWriter(tmp_path / "w.h5", (W, H)) as w:
        with pytest.raises(ValueError, match=r"\(N, 3\) m/s"):
            w.set_linear_velocity(two)
        with pytest.raises(ValueError, match="SampleHoldSeries"):
            w.set_linear_velocity(np.zeros((4, 3)))
        w.set_linear_velocity(SampleHoldSeries(np.arange(4), np.zeros((4, 3))))
        with pytest.raises(ValueError, match="already written"):
            w.set_linear_velocity(SampleHoldSeries(np.arange(4), np.zeros((4, 3))))
    path = write_hdf5(rec, tmp_path / "bad.h5")
    with h5py.File(path, "r+") as f:
        g = f.create_group("linear_velocity")
        g["t_us"] = np.arange(4, dtype=np.int64)
        g["v"] = np.zeros((4, 2))
    with pytest.raises(ValueError, match=r"bad.h5: /linear_velocity: v must be \(N, 3\)"):
        read_hdf5(path)
    with h5py.File(path, "r+") as f:
        del f["linear_velocity/v"]
        f["linear_velocity/v"] = np.zeros((3, 3))
    with pytest.raises(ValueError, match="/linear_velocity"):
        read_hdf5(path)


# ---------------------------------------------------------------------------------------------
# slicing equals the in-memory source


def _bounds(rng, ev, index_us, t_index0):
    t = ev["t"]
    lo, hi = int(t[0]), int(t[-1])
    picks = [lo - 5, lo, hi, hi + 1, hi + 100]
    picks += [int(v) for v in rng.choice(t, 20)]  # exactly on event times
    picks += [t_index0 + index_us * int(k) for k in rng.integers(-2, (hi - lo) // index_us + 3,
                                                                  20)]  # on index bins
    picks += [int(v) for v in rng.integers(lo - 50, hi + 50, 20)]
    return picks


@pytest.mark.parametrize("index_us", [1, 37, 1000, 10**9])
def test_read_time_matches_memory(tmp_path, rng, index_us):
    ev = random_events(rng, 5000, 80_000)
    path = write_hdf5(Recording(ev, (W, H)), tmp_path / "a.h5", chunk_events=300,
                      index_us=index_us)
    mem = ArrayEventSource(ev)
    with read_hdf5(path, block_events=700) as back:
        src = back.events
        picks = _bounds(rng, ev, index_us, int(ev["t"][0]))
        for a in picks:
            assert src.index_of(a) == np.searchsorted(ev["t"], a, side="left")
        for _ in range(150):
            a, b = (int(v) for v in rng.choice(picks, 2))
            got = src.read_time(a, b)
            want = mem.read_time(a, b)
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
        assert src.read_time(100, 100).size == 0
        assert src.read_time(200, 100).size == 0
        np.testing.assert_array_equal(src.read_all(), ev)
        np.testing.assert_array_equal(src.read_range(17, 1234), ev[17:1234])


@pytest.mark.parametrize("block_events", [1, 7, 333, 1 << 20])
def test_iter_epochs_matches_memory(tmp_path, rng, block_events):
    # one-event blocks are slow to read (four HDF5 calls each): fewer events then
    ev = random_events(rng, 500 if block_events == 1 else 4000, 60_000)
    path = write_hdf5(Recording(ev, (W, H)), tmp_path / "a.h5", chunk_events=128,
                      index_us=500)
    mem = ArrayEventSource(ev)
    t_first, t_last = int(ev["t"][0]), int(ev["t"][-1])
    with read_hdf5(path, block_events=block_events) as back:
        src = back.events
        assert_same_epochs(src.iter_epochs(), mem.iter_epochs())
        cases = [
            (3780, None, None),
            (1, t_first, t_first + 40),
            (500, t_first, None),  # epochs on index bins
            (500, t_first + 1000, t_last - 1000),
            (250, t_first - 1234, t_last + 777),  # starts before, ends after the events
            (60_000, t_first, t_last),  # one epoch larger than any block
            (7, t_last, t_last),
            (100, t_last + 10, t_last + 500),  # no events at all
            (100, t_last, t_first),  # t_end before t_start: nothing
        ]
        for _ in range(6):
            a = int(rng.integers(t_first - 100, t_last))
            cases.append((int(rng.integers(1, 5000)), a, int(rng.integers(a, t_last + 100))))
        for epoch_us, a, b in cases:
            assert_same_epochs(src.iter_epochs(epoch_us, a, b), mem.iter_epochs(epoch_us, a, b))


def test_iter_epochs_checks_epoch_us(small_file):
    with read_hdf5(small_file[0]) as back:
        for bad in (0, -5, 2.5):
            with pytest.raises(ValueError, match="epoch_us"):
                back.events.iter_epochs(bad)


def test_recording_iter_epochs_covers_every_stream(small_file):
    path, rec = small_file
    with read_hdf5(path, block_events=100) as back:
        assert_same_epochs(back.iter_epochs(1000), rec.iter_epochs(1000))


# ---------------------------------------------------------------------------------------------
# streaming writer


def test_streaming_writer_equals_one_shot(tmp_path, rng):
    rec = full_recording(rng, n=6000)
    one = write_hdf5(rec, tmp_path / "one.h5", chunk_events=256, index_us=100)
    ev = rec.events.read_all()
    cuts = np.sort(rng.integers(0, ev.size, 80))
    # also cut inside runs of equal timestamps
    dup = np.flatnonzero(ev["t"][1:] == ev["t"][:-1])[:5] + 1
    cuts = np.unique(np.concatenate([[0], cuts, dup, [ev.size]]))
    with Hdf5RecordingWriter(tmp_path / "many.h5", (W, H), chunk_events=256, index_us=100,
                             provenance=rec.provenance, intrinsics=rec.intrinsics) as w:
        w.append_events(ev[:0])
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            w.append_events(ev[a:b])
            w.append_events(ev[b:b])
        assert w.num_events == ev.size
        w.set_imu(rec.imu)
        w.set_self_velocity(rec.self_velocity)
        for t, d in zip(rec.depth.t_us, rec.depth.values, strict=True):
            w.append_depth(t, d)
        for t, fr in zip(rec.frames.t_us, rec.frames.values, strict=True):
            w.append_frame(t, fr)
        w.set_ground_truth(rec.ground_truth)
        assert not (tmp_path / "many.h5").exists()  # only once closed
    assert_same_tree(h5_tree(one), h5_tree(tmp_path / "many.h5"))


def test_writer_accepts_tonic_style_arrays(tmp_path, rng):
    ev = random_events(rng, 300, 5000)
    tonic = np.zeros(ev.size, dtype=[("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "<i1")])
    for f in "xytp":
        tonic[f] = ev[f]
    with Hdf5RecordingWriter(tmp_path / "a.h5", (W, H)) as w:
        w.append_events(tonic)
    with read_hdf5(tmp_path / "a.h5") as back:
        np.testing.assert_array_equal(back.events.read_all(), ev)


def test_append_out_of_order_raises(tmp_path, rng):
    ev = random_events(rng, 500, 10_000, gaps=False)
    path = tmp_path / "a.h5"
    with Hdf5RecordingWriter(path, (W, H), chunk_events=64) as w:
        w.append_events(ev[:300])
        with pytest.raises(ValueError, match="continue in time"):
            w.append_events(ev[100:200])
        unsorted = ev[300:400].copy()
        unsorted["t"] = unsorted["t"][::-1]
        if unsorted["t"][0] != unsorted["t"][-1]:
            with pytest.raises(ValueError, match="decrease"):
                w.append_events(unsorted)
        outside = ev[300:310].copy()
        outside["x"][3] = W
        with pytest.raises(ValueError, match="outside the sensor"):
            w.append_events(outside)
        w.append_events(ev[300:])  # the writer is still usable
    with read_hdf5(path) as back:
        np.testing.assert_array_equal(back.events.read_all(), ev)
    with Hdf5RecordingWriter(tmp_path / "b.h5", (W, H)) as w:
        w.append_depth(10, np.zeros((H, W)))
        with pytest.raises(ValueError, match="must not decrease"):
            w.append_depth(5, np.zeros((H, W)))
        with pytest.raises(ValueError, match="aligned to the sensor"):
            w.append_depth(20, np.zeros((H + 1, W)))
        with pytest.raises(ValueError, match="already written"):
            w.set_depth(SampleHoldSeries([0], np.zeros((1, H, W)), "depth"))
        w.set_imu(ImuData([0], np.zeros((1, 3))))
        with pytest.raises(ValueError, match="already written"):
            w.set_imu(ImuData([0], np.zeros((1, 3))))


def test_writer_rejects_bad_settings(tmp_path):
    for kwargs, match in (
        ({"compression": "zstd"}, "compression"),
        ({"chunk_events": 0}, "chunk_events"),
        ({"index_us": -1}, "index_us"),
        ({"compression": "gzip", "compression_opts": 11}, "level"),
    ):
        with pytest.raises(ValueError, match=match):
            Hdf5RecordingWriter(tmp_path / "a.h5", (W, H), **kwargs)
    with pytest.raises(ValueError, match="sensor_size"):
        Hdf5RecordingWriter(tmp_path / "a.h5", (0, H))
    with pytest.raises(ValueError, match="folder"):
        Hdf5RecordingWriter(tmp_path, (W, H))
    with pytest.raises(ValueError, match="does not exist"):
        Hdf5RecordingWriter(tmp_path / "missing" / "a.h5", (W, H))
    with Hdf5RecordingWriter(tmp_path / "b.h5", (W, H), t_index0_us=100) as w:
        with pytest.raises(ValueError, match="t_index0_us"):
            w.append_events(make_events([50], [0], [0]))
    assert os.listdir(tmp_path) == ["b.h5"]  # no temporary files left behind


@pytest.mark.parametrize("compression", ["blosc-lz4", "gzip", "lzf", None])
def test_compressions_round_trip(tmp_path, rng, compression):
    rec = full_recording(rng, n=2000)
    path = write_hdf5(rec, tmp_path / "a.h5", compression=compression, chunk_events=100)
    with h5py.File(path, "r") as f:
        if compression == "blosc-lz4":
            assert "32001" in f["events/t"]._filters
        else:
            assert f["events/t"].compression == compression
    with read_hdf5(path) as back:
        assert_same_recording(rec, back)


# ---------------------------------------------------------------------------------------------
# never lose user data


def test_refuses_to_overwrite(tmp_path, rng, small_file):
    target = tmp_path / "keep.h5"
    target.write_bytes(b"precious")
    rec = full_recording(rng, n=100)
    with pytest.raises(ValueError, match="overwrite=True"):
        write_hdf5(rec, target)
    with pytest.raises(ValueError, match="overwrite=True"):
        Hdf5RecordingWriter(target, (W, H))
    with pytest.raises(ValueError, match="overwrite=True"):
        convert_to_hdf5(small_file[0], target)
    assert target.read_bytes() == b"precious"
    write_hdf5(rec, target, overwrite=True)
    with read_hdf5(target) as back:
        assert_same_recording(rec, back)


def test_interrupted_write_leaves_no_file(tmp_path, rng):
    ev = random_events(rng, 2000, 10_000)
    target = tmp_path / "rec.h5"
    with pytest.raises(RuntimeError, match="boom"):
        with Hdf5RecordingWriter(target, (W, H), chunk_events=64) as w:
            w.append_events(ev[:1000])
            raise RuntimeError("boom")
    assert os.listdir(tmp_path) == []
    # an existing file survives a failed overwrite untouched
    target.write_bytes(b"old recording")
    with pytest.raises(KeyboardInterrupt):
        with Hdf5RecordingWriter(target, (W, H), overwrite=True) as w:
            w.append_events(ev)
            raise KeyboardInterrupt
    assert target.read_bytes() == b"old recording"
    assert os.listdir(tmp_path) == ["rec.h5"]
    # a failing stream inside write_hdf5 also leaves nothing
    bad = Recording(ev, (W, H), depth=SampleHoldSeries([0, 1], _Exploding(2, (H, W)), "depth"))
    with pytest.raises(ValueError, match="disk on fire"):
        write_hdf5(bad, tmp_path / "bad.h5")
    assert os.listdir(tmp_path) == ["rec.h5"]
    # a writer dropped without close removes its temporary file
    w = Hdf5RecordingWriter(tmp_path / "dropped.h5", (W, H))
    w.append_events(ev)
    del w
    gc.collect()
    assert os.listdir(tmp_path) == ["rec.h5"]


class _Exploding:
    """Array-like whose second reading fails, to interrupt a write half way."""

    def __init__(self, n, shape):
        self.shape = (n,) + shape
        self._n = n

    def __len__(self):
        return self._n

    def __getitem__(self, i):
        if i == 1:
            raise ValueError("disk on fire")
        return np.zeros(self.shape[1:], dtype=np.float32)


def test_killed_writer_leaves_no_file(tmp_path):
    target = tmp_path / "rec.h5"
    code = textwrap.dedent(
        f"""
        import sys, time
        import numpy as np
        from spikefuse.events import make_events
        from spikefuse.events.hdf5_writer import Hdf5RecordingWriter
        w = Hdf5RecordingWriter({str(target)!r}, (32, 24), chunk_events=64)
        n = 10_000
        w.append_events(make_events(np.arange(n), np.zeros(n), np.zeros(n)))
        print("ready", flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=REPO_ROOT)
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not target.exists()
    left = os.listdir(tmp_path)
    assert len(left) == 1 and left[0].startswith(f".rec.h5.tmp-{host_tag()}-{proc.pid}-")
    assert left[0].endswith(".h5")
    # the next writer of the same output removes the killed run's temporary, nothing else
    (tmp_path / ".rec.h5.tmp-notapid.h5").write_bytes(b"user file")
    with Hdf5RecordingWriter(target, (32, 24)) as w:
        w.append_events(make_events(np.arange(10), np.zeros(10), np.zeros(10)))
    assert sorted(os.listdir(tmp_path)) == [".rec.h5.tmp-notapid.h5", "rec.h5"]


# ---------------------------------------------------------------------------------------------
# frames in a sibling video


def _write_video(path, frames_rgb):
    import cv2

    h, w = frames_rgb.shape[1:3]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30, (w, h))
    if not vw.isOpened():
        pytest.skip("OpenCV cannot write FFV1 (lossless) videos here")
    for fr in frames_rgb:
        vw.write(cv2.cvtColor(fr, cv2.COLOR_RGB2BGR))
    vw.release()


def test_frames_from_sibling_video(tmp_path, rng):
    frames = rng.integers(0, 256, (9, 20, 28, 3), dtype=np.uint8)
    _write_video(tmp_path / "cam.avi", frames)
    t = np.arange(6) * 33_333
    ev = random_events(rng, 100, 200_000)
    with Hdf5RecordingWriter(tmp_path / "rec.h5", (W, H)) as w:
        w.append_events(ev)
        w.set_frames_video(tmp_path / "cam.avi", t, start_frame=2)  # absolute: made relative
    with h5py.File(tmp_path / "rec.h5", "r") as f:
        assert f["frames"].attrs["frames_video"] == "cam.avi"
        assert f["frames"].attrs["frames_video_start"] == 2
        assert "rgb" not in f["frames"]
    with read_hdf5(tmp_path / "rec.h5") as back:
        values = back.frames.values
        assert isinstance(values, VideoFrames)
        assert len(values) == 6 and values.shape == (6, 20, 28, 3)
        for i in (0, 1, 2, 5, 3, -1, 0):  # sequential, then seeking
            np.testing.assert_array_equal(values[i], frames[2 + i % 6])
        np.testing.assert_array_equal(back.frames.at(70_000), frames[4])
        np.testing.assert_array_equal(back.frames.to_memory().values, frames[2:8])
        with pytest.raises(IndexError):
            values[6]
        # converting keeps the reference (no re-encoding) or embeds the frames
        convert_to_hdf5(tmp_path / "rec.h5", tmp_path / "ref.h5", frames="reference")
        convert_to_hdf5(tmp_path / "rec.h5", tmp_path / "emb.h5")
        convert_to_hdf5(tmp_path / "rec.h5", tmp_path / "drop.h5", frames="drop")
    with read_hdf5(tmp_path / "ref.h5") as ref, read_hdf5(tmp_path / "emb.h5") as emb:
        assert isinstance(ref.frames.values, VideoFrames)
        np.testing.assert_array_equal(ref.frames.values[:], frames[2:8])
        assert isinstance(emb.frames.values, Hdf5Array)
        np.testing.assert_array_equal(emb.frames.values[:], frames[2:8])
        np.testing.assert_array_equal(emb.frames.t_us, t)
    with read_hdf5(tmp_path / "drop.h5") as drop:
        assert drop.frames is None
    with read_hdf5(tmp_path / "emb.h5") as emb, pytest.raises(ValueError, match="reference"):
        write_hdf5(emb, tmp_path / "x.h5", frames="reference")
    assert not (tmp_path / "x.h5").exists()
    # the file moved without its video: the absolute path finds it
    (tmp_path / "moved").mkdir()
    os.replace(tmp_path / "ref.h5", tmp_path / "moved" / "ref.h5")
    with read_hdf5(tmp_path / "moved" / "ref.h5") as moved:
        np.testing.assert_array_equal(moved.frames.values[:], frames[2:8])
    (tmp_path / "cam.avi").unlink()
    with pytest.warns(UserWarning, match="missing"):
        back = read_hdf5(tmp_path / "rec.h5")
    with back:
        assert back.frames is None
        np.testing.assert_array_equal(back.events.read_all(), ev)
    with pytest.warns(UserWarning, match=r"moved.*cam\.avi or .*cam\.avi is missing"):
        read_hdf5(tmp_path / "moved" / "ref.h5").close()


def test_convert_video(tmp_path, rng):
    """``spikefuse convert clip.avi out.h5``: the emulated events and the frames, embedded."""
    frames = np.zeros((6, 24, 32, 3), dtype=np.uint8)
    for i in range(6):  # a bright square moving right
        frames[i, 8:16, 4 + 3 * i : 12 + 3 * i] = 255
    _write_video(tmp_path / "clip.avi", frames)
    out = convert_to_hdf5(tmp_path / "clip.avi", tmp_path / "clip.h5", epoch_us=10_000)
    with video_to_recording(tmp_path / "clip.avi") as want, read_hdf5(out) as got:
        assert got.num_events > 0
        assert got.sensor_size == want.sensor_size == (32, 24)
        np.testing.assert_array_equal(got.events.read_all(), want.events.read_all())
        np.testing.assert_array_equal(got.frames.t_us, want.frames.t_us)
        np.testing.assert_array_equal(got.frames.values[:], want.frames.values[:])
        assert got.provenance == dict(want.provenance, source=str(tmp_path / "clip.avi"))


# ---------------------------------------------------------------------------------------------
# DSEC-style files


def write_dsec(path, ev, t_offset, *, ms_to_idx=True, attrs=None, p_dtype=np.uint8):
    """A DSEC events.h5: events/{x,y,t,p} with t uint32 µs after t_offset, ms_to_idx."""
    t_rel = (ev["t"] - t_offset).astype(np.uint32)
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g.create_dataset("x", data=ev["x"], chunks=True, compression="gzip")
        g.create_dataset("y", data=ev["y"], chunks=True, compression="gzip")
        g.create_dataset("t", data=t_rel, chunks=True, compression="gzip")
        g.create_dataset("p", data=ev["p"].astype(p_dtype), chunks=True, compression="gzip")
        if ms_to_idx:
            ms = np.arange(int(t_rel[-1]) // 1000 + 1) * 1000
            f.create_dataset("ms_to_idx",
                             data=np.searchsorted(t_rel, ms, side="left").astype(np.uint64))
        f.create_dataset("t_offset", data=np.int64(t_offset))
        for k, v in (attrs or {}).items():
            f.attrs[k] = v


@pytest.mark.parametrize("ms_to_idx", [True, False])
def test_dsec_file_reads(tmp_path, rng, ms_to_idx):
    t_offset = 5_000_000_000
    ev = random_events(rng, 6000, 90_000, sensor=(640, 480), t0=t_offset + 17)
    path = tmp_path / "events.h5"
    write_dsec(path, ev, t_offset, ms_to_idx=ms_to_idx)
    mem = ArrayEventSource(ev)
    with open_recording(path, block_events=500) as rec:
        assert rec.sensor_size == (640, 480)
        assert rec.provenance["source_format"] == "dsec-hdf5"
        src = rec.events
        assert isinstance(src, Hdf5EventSource)
        assert src.t_first_us == ev["t"][0] and src.t_last_us == ev["t"][-1]
        np.testing.assert_array_equal(src.read_all(), ev)
        picks = _bounds(rng, ev, 1000, t_offset)
        for _ in range(60):
            a, b = (int(v) for v in rng.choice(picks, 2))
            np.testing.assert_array_equal(src.read_time(a, b), mem.read_time(a, b))
        assert_same_epochs(src.iter_epochs(3780), mem.iter_epochs(3780))
        assert_same_epochs(src.iter_epochs(1000, t_offset, t_offset + 20_000),
                           mem.iter_epochs(1000, t_offset, t_offset + 20_000))


def test_dsec_sensor_size_and_polarity(tmp_path, rng):
    ev = random_events(rng, 500, 10_000, sensor=(100, 50))
    path = tmp_path / "a.h5"
    write_dsec(path, ev, 0, attrs={"width": 100, "height": 50})
    with read_hdf5(path) as rec:
        assert rec.sensor_size == (100, 50)
    with read_hdf5(path, sensor_size=(100, 40)) as rec:
        with pytest.raises(ValueError, match="outside the sensor"):
            rec.events.read_all()
    write_dsec(path, ev, 0, p_dtype=np.int8)
    with h5py.File(path, "r+") as f:  # polarity as -1/1
        f["events/p"][...] = np.where(ev["p"] > 0, 1, -1)
    with read_hdf5(path) as rec:
        assert rec.sensor_size == (640, 480)
        np.testing.assert_array_equal(rec.events.read_all(), ev)
    with pytest.warns(UserWarning, match="inferred"):
        rec = read_hdf5(path, sensor_size="infer")
    with rec:
        assert rec.sensor_size == (int(ev["x"].max()) + 1, int(ev["y"].max()) + 1)
    big = random_events(rng, 50, 1000, sensor=(1280, 720))
    write_dsec(path, big, 0)
    with read_hdf5(path) as rec, pytest.raises(ValueError, match="outside the sensor"):
        rec.events.read_all()
    with read_hdf5(path, sensor_size=(1280, 720)) as rec:
        np.testing.assert_array_equal(rec.events.read_all(), big)


def test_convert_dsec_and_hdf5(tmp_path, rng, small_file):
    ev = random_events(rng, 3000, 30_000, sensor=(640, 480), t0=1000)
    dsec = tmp_path / "events.h5"
    write_dsec(dsec, ev, 1000)
    out = convert_to_hdf5(dsec, tmp_path / "out.h5", epoch_us=1000, block_events=256)
    with read_hdf5(out) as rec:
        assert rec.sensor_size == (640, 480)
        np.testing.assert_array_equal(rec.events.read_all(), ev)
        assert rec.provenance == {"source": str(dsec), "source_format": "dsec-hdf5"}
    src, orig = small_file
    out2 = convert_to_hdf5(src, tmp_path / "out2.h5", block_events=100)
    with read_hdf5(out2) as rec:
        want = Recording(orig.events.read_all(), orig.sensor_size, imu=orig.imu,
                         self_velocity=orig.self_velocity, depth=orig.depth, frames=orig.frames,
                         ground_truth=orig.ground_truth, intrinsics=orig.intrinsics,
                         provenance=dict(orig.provenance, source=str(src)))
        assert_same_recording(want, rec)
    # a converted file converted again keeps the first source
    out3 = convert_to_hdf5(out2, tmp_path / "out3.h5", compression="lzf")
    with read_hdf5(out3) as rec:
        assert rec.provenance["source"] == str(out2)
        assert rec.provenance["original_source"] == str(src)
    with pytest.raises(ValueError, match="no such file"):
        convert_to_hdf5(tmp_path / "nope.h5", tmp_path / "x.h5")
    assert not (tmp_path / "x.h5").exists()


def test_convert_from_generic_event_source(tmp_path, rng):
    """Sources that are neither arrays nor HDF5 are copied epoch window by epoch window."""

    class Source:
        def __init__(self, ev):
            self._mem = ArrayEventSource(ev)
            self.num_events = self._mem.num_events
            self.t_first_us = self._mem.t_first_us
            self.t_last_us = self._mem.t_last_us
            self.windows = 0

        def read_time(self, a, b):
            return self._mem.read_time(a, b)

        def read_all(self):
            raise AssertionError("read_all must not be used for streaming")

        def iter_epochs(self, epoch_us=3780, t_start_us=None, t_end_us=None):
            for ep in self._mem.iter_epochs(epoch_us, t_start_us, t_end_us):
                self.windows += 1
                yield ep

    ev = random_events(rng, 3000, 50_000)
    source = Source(ev)
    write_hdf5(Recording(source, (W, H)), tmp_path / "a.h5", block_us=1000)
    assert source.windows >= 40
    with read_hdf5(tmp_path / "a.h5") as rec:
        np.testing.assert_array_equal(rec.events.read_all(), ev)


# ---------------------------------------------------------------------------------------------
# malformed files: always a ValueError naming the file


def _full_read(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with read_hdf5(path, block_events=300, verify_timeout_s=VERIFY_TIMEOUT_S) as rec:
            ev = rec.events.read_all()
            n = sum(ep.events.size for ep in rec.events.iter_epochs(1000))
            assert n == ev.size
            for s in (rec.depth, rec.frames):
                if s is not None:
                    s.to_memory()
            return rec


def test_missing_empty_and_folder(tmp_path):
    for path, match in ((tmp_path / "nope.h5", "no such file"), (tmp_path, "folder")):
        with pytest.raises(ValueError, match=match):
            read_hdf5(path)
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="not a readable HDF5 file") as exc:
        read_hdf5(empty)
    assert str(empty) in str(exc.value)
    with h5py.File(tmp_path / "blank.h5", "w"):
        pass
    with pytest.raises(ValueError, match="neither a spikefuse recording"):
        read_hdf5(tmp_path / "blank.h5")


@HYPOTHESIS
@given(data=st.binary(max_size=3000), signature=st.booleans())
def test_random_bytes_raise_value_error(tmp_path, data, signature):
    path = tmp_path / "random.h5"
    path.write_bytes((b"\x89HDF\r\n\x1a\n" if signature else b"") + data)
    with pytest.raises(ValueError) as exc:
        _full_read(path)
    assert str(path) in str(exc.value)


def _valid_file(path):
    """The corruption tests' file: every stream, 1500 events in chunks of 200, Blosc-LZ4."""
    write_hdf5(full_recording(np.random.default_rng(7), n=1500), path, chunk_events=200)
    return path.read_bytes()


@pytest.fixture(scope="module")
def valid_bytes(tmp_path_factory):
    # byte-identical on every run (no timestamps in the file, see the test below), so the
    # hypothesis tests corrupt the same bytes in every run: with CI=true (derandomized) their
    # examples are fixed and a failure found there reproduces anywhere
    return _valid_file(tmp_path_factory.mktemp("valid") / "valid.h5")


def test_writer_output_is_byte_deterministic(tmp_path, valid_bytes):
    (tmp_path / "other").mkdir()
    again = _valid_file(tmp_path / "other" / "again.h5")
    assert again == valid_bytes
    with h5py.File(tmp_path / "other" / "again.h5", "r") as f:
        times = []
        f.visititems(lambda name, obj: times.append(h5py.h5o.get_info(obj.id).mtime))
        times.append(h5py.h5o.get_info(f.id).mtime)  # the root group
    assert set(times) == {0}, "objects carry timestamps"


def _global_heap_loop(valid_bytes) -> bytes:
    """A file on which libhdf5 (2.0) loops forever: the first object of the global heap (where
    the variable-length string attributes live) made a free-space entry of size 0, so the heap
    parser (H5HG__cache_heap_deserialize) never advances. The hypothesis test below hit the same
    loop in CI (a heap object's size overwritten), hanging at the ``format`` attribute."""
    data = bytearray(valid_bytes)
    heap = data.find(b"GCOL")
    assert heap > 0
    data[heap + 16 : heap + 32] = bytes(16)  # object 0: index 0, no references, size 0
    return bytes(data)


def _blosc_without_parameters(valid_bytes) -> bytes:
    """A file that crashes the process reading it (SIGSEGV in hdf5plugin's Blosc filter, which
    uses its parameters without checking their count): the first dataset's filter pipeline
    message keeps the Blosc filter but lists 0 parameters."""
    data = bytearray(valid_bytes)
    name = data.find(b"blosc\x00")
    assert name > 0 and data[name - 2 : name] == b"\x07\x00"  # 7 parameters
    data[name - 2 : name] = b"\x00\x00"
    return bytes(data)


def _blosc_chunk_out_of_bounds(valid_bytes, tmp_path) -> bytes:
    """A file that crashes the process reading it (SIGSEGV in c-blosc's ``blosc_d``): a chunk
    in the middle of ``/events/p`` whose Blosc header claims 1 GiB of compressed bytes and puts
    its first block 16 MiB in (c-blosc checks the offset against the claimed size only)."""
    path = tmp_path / "probe.h5"
    path.write_bytes(valid_bytes)
    with h5py.File(path, "r") as f:
        ds = f["events/p"]
        info = ds.id.get_chunk_info(ds.id.get_num_chunks() // 2)
    path.unlink()
    data = bytearray(valid_bytes)
    at = info.byte_offset
    assert data[at] == 2  # Blosc format version 2
    data[at + 12 : at + 16] = (1 << 30).to_bytes(4, "little")  # compressed size
    data[at + 16 : at + 20] = (1 << 24).to_bytes(4, "little")  # where block 0 starts
    return bytes(data)


def test_file_that_makes_libhdf5_loop_raises_value_error(tmp_path, valid_bytes):
    path = tmp_path / "loop.h5"
    path.write_bytes(_global_heap_loop(valid_bytes))
    start = time.monotonic()
    with pytest.raises(ValueError, match="made no progress for 2 s") as exc:
        read_hdf5(path, verify_timeout_s=2)
    assert time.monotonic() - start < 20
    assert str(path) in str(exc.value)
    assert "attribute 'format'" in str(exc.value)
    good = tmp_path / "good.h5"
    good.write_bytes(valid_bytes)
    with read_hdf5(good) as rec:  # a fresh checking process takes over
        assert rec.num_events > 0


@pytest.mark.parametrize("damage", ["filter without parameters", "chunk out of bounds"])
def test_file_that_crashes_libhdf5_raises_value_error(tmp_path, valid_bytes, damage):
    if damage == "filter without parameters":
        data = _blosc_without_parameters(valid_bytes)
    else:
        data = _blosc_chunk_out_of_bounds(valid_bytes, tmp_path)
    path = tmp_path / "crash.h5"
    path.write_bytes(data)
    with pytest.raises(ValueError, match="corrupt") as exc:
        _full_read(path)
    assert str(path) in str(exc.value)
    good = tmp_path / "good.h5"
    good.write_bytes(valid_bytes)
    _full_read(good)


def test_unchanged_files_are_checked_once(tmp_path, valid_bytes, monkeypatch):
    checked = []
    monkeypatch.setattr(hdf5_module._VERIFIER, "_check", lambda path, t: checked.append(path))
    path = tmp_path / "good.h5"
    path.write_bytes(valid_bytes)
    read_hdf5(path).close()
    read_hdf5(path).close()
    assert len(checked) == 2  # just written: a rewrite might keep its signature
    monkeypatch.setattr(hdf5_check, "_VERIFY_SETTLED_S", 0.0)
    read_hdf5(path).close()
    read_hdf5(path).close()
    assert len(checked) == 3
    os.utime(path, ns=(10**18, 10**18))  # changed: checked again
    read_hdf5(path).close()
    read_hdf5(path).close()
    assert len(checked) == 4


def test_verify_false_skips_the_check(tmp_path, valid_bytes, monkeypatch):
    path = tmp_path / "good.h5"
    path.write_bytes(valid_bytes)

    def no_check(*args):
        raise AssertionError("checked")

    monkeypatch.setattr(hdf5_module._VERIFIER, "check", no_check)
    with read_hdf5(path, verify=False) as rec:
        assert rec.num_events > 0
    with pytest.raises(AssertionError, match="checked"):
        read_hdf5(path)
    for bad in (0, -1.0, float("nan"), float("inf"), True, "5"):
        with pytest.raises(ValueError, match="verify_timeout_s"):
            read_hdf5(path, verify=False, verify_timeout_s=bad)


@pytest.mark.parametrize(
    "worker, match",
    [
        ("import sys; sys.exit(3)", "did not start"),
        ("import json, os, signal, sys\n"
         "print(json.dumps({'ready': 1}), flush=True)\n"
         "sys.stdin.readline()\n"
         "os.kill(os.getpid(), signal.SIGSEGV)\n", "crashed \\(SIGSEGV\\)"),
        ("import json, sys, time\n"
         "print(json.dumps({'ready': 1}), flush=True)\n"
         "sys.stdin.readline()\n"
         "time.sleep(60)\n", "made no progress for 0.5 s"),
    ],
    ids=["no start", "crash", "hang"],
)
def test_checking_process_failures(tmp_path, valid_bytes, monkeypatch, worker, match):
    """The parent's side of the protocol, with stand-ins for the checking process."""
    path = tmp_path / "good.h5"
    path.write_bytes(valid_bytes)
    verifier = hdf5_check._Verifier()
    monkeypatch.setattr(hdf5_module, "_VERIFIER", verifier)
    monkeypatch.setattr(hdf5_check, "_VERIFY_WORKER", worker)
    monkeypatch.setattr(hdf5_check, "_VERIFY_START_TIMEOUT_S", 30.0)
    error = RuntimeError if match == "did not start" else ValueError
    with pytest.raises(error, match=match) as exc:
        read_hdf5(path, verify_timeout_s=0.5)
    if error is ValueError:
        assert str(path) in str(exc.value)
    assert verifier._proc is None  # stopped, to be replaced on the next call


@HYPOTHESIS
@given(cut=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_files_raise_value_error(tmp_path, valid_bytes, cut):
    path = tmp_path / "truncated.h5"
    path.write_bytes(valid_bytes[: int(cut * len(valid_bytes))])
    with pytest.raises(ValueError) as exc:
        _full_read(path)
    assert str(path) in str(exc.value)


@HYPOTHESIS
@given(
    edits=st.lists(
        st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.binary(min_size=1, max_size=32)),
        min_size=1, max_size=4,
    )
)
def test_corrupted_files_raise_value_error_or_read(tmp_path, valid_bytes, edits):
    """Overwritten bytes anywhere: the reader either reads everything or raises ValueError."""
    data = bytearray(valid_bytes)
    for where, patch in edits:
        i = int(where * len(data))
        data[i : i + len(patch)] = patch[: len(data) - i]
    path = tmp_path / "corrupt.h5"
    path.write_bytes(bytes(data))
    try:
        _full_read(path)
    except ValueError as exc:
        assert str(path) in str(exc)


def _mutate(path, action):
    with h5py.File(path, "r+") as f:
        action(f)


def _replace(f, name, data):
    attrs = dict(f[name].attrs)
    del f[name]
    f.create_dataset(name, data=data)
    f[name].attrs.update(attrs)


STRUCTURAL = {
    "no events": (lambda f: f.__delitem__("events"), "missing group /events"),
    "events is a dataset": (
        lambda f: (f.__delitem__("events"), f.create_dataset("events", data=[1])),
        "/events must be a group",
    ),
    "missing x": (lambda f: f.__delitem__("events/x"), "missing dataset /events/x"),
    "float t": (lambda f: _replace(f, "events/t", f["events/t"][:].astype(float)), "dtype"),
    "int32 x": (lambda f: _replace(f, "events/x", f["events/x"][:].astype(np.int32)), "dtype"),
    "short y": (lambda f: _replace(f, "events/y", f["events/y"][:-3]), "differ in length"),
    "2-D p": (lambda f: _replace(f, "events/p", f["events/p"][:].reshape(-1, 1)), "1-D"),
    "wrong format": (lambda f: f.attrs.__setitem__("format", "other"), "unknown format"),
    "newer version": (lambda f: f.attrs.__setitem__("version", 99), "version 99"),
    "no sensor": (lambda f: f.attrs.__delitem__("sensor_width"), "sensor_width"),
    "bad sensor": (lambda f: f.attrs.__setitem__("sensor_height", 0), "sensor"),
    "sensor string": (lambda f: f.attrs.__setitem__("sensor_width", "wide"), "integer"),
    "index attrs": (lambda f: f["events/index"].attrs.__delitem__("index_us"), "index_us"),
    "float index": (
        lambda f: _replace(f, "events/index", f["events/index"][:].astype(float)),
        "time index has dtype float64",
    ),
    "2-D index": (
        lambda f: _replace(f, "events/index", f["events/index"][:].reshape(1, -1)),
        "time index must be a 1-D",
    ),
    "decreasing first/last": (
        lambda f: f["events/t"].__setitem__(-1, -1), "timestamps decrease"
    ),
    "gyro shape": (
        lambda f: _replace(f, "imu/gyro", f["imu/gyro"][:, :2]), "/imu"
    ),
    "imu t string": (
        lambda f: _replace(f, "imu/t_us", np.array([b"a"] * 50)), "/imu/t_us has dtype"
    ),
    "velocity shape": (
        lambda f: _replace(f, "self_velocity/v", f["self_velocity/v"][:, :1]), "self_velocity"
    ),
    "depth size": (
        lambda f: _replace(f, "depth/values", f["depth/values"][:, :-1]), "/depth"
    ),
    "depth count": (
        lambda f: _replace(f, "depth/t_us", f["depth/t_us"][:-1]), "/depth"
    ),
    "frames grey": (
        lambda f: _replace(f, "frames/rgb", f["frames/rgb"][..., 0]), "/frames"
    ),
    "gt box shape": (
        lambda f: _replace(f, "ground_truth/box", f["ground_truth/box"][:, :3]), "ground_truth"
    ),
    "gt time decreasing": (
        lambda f: _replace(f, "ground_truth/t_us", f["ground_truth/t_us"][:][::-1]),
        "ground_truth",
    ),
    "camera focal": (lambda f: f["camera"].attrs.__setitem__("fx", -1.0), "/camera"),
    "camera missing": (lambda f: f["camera"].attrs.__delitem__("cy"), "/camera"),
}


@pytest.mark.parametrize("name", sorted(STRUCTURAL))
def test_malformed_structure_raises_value_error(tmp_path, valid_bytes, name):
    action, match = STRUCTURAL[name]
    path = tmp_path / "bad.h5"
    path.write_bytes(valid_bytes)
    _mutate(path, action)
    with pytest.raises(ValueError, match=match) as exc:
        _full_read(path)
    assert str(path) in str(exc.value)


@HYPOTHESIS
@given(
    field=st.sampled_from(["t", "x", "y", "p"]),
    dtype=st.sampled_from(["f4", "f8", "i1", "u1", "i2", "u2", "i4", "u4", "i8", "u8", "S4",
                           "?"]),
)
def test_wrong_event_dtypes_raise_value_error(tmp_path, valid_bytes, field, dtype):
    want = {"t": "i8", "x": "u2", "y": "u2", "p": "i1"}[field]
    path = tmp_path / "typed.h5"
    path.write_bytes(valid_bytes)
    with h5py.File(path, "r+") as f:
        data = f["events"][field][:]
        _replace(f, f"events/{field}", data.astype(dtype))
    if dtype == want:
        _full_read(path)
        return
    with pytest.raises(ValueError, match="dtype") as exc:
        _full_read(path)
    assert str(path) in str(exc.value)


@pytest.mark.parametrize("where", ["inside a block", "across blocks"])
def test_decreasing_timestamps_in_a_later_block(tmp_path, rng, where):
    ev = random_events(rng, 2000, 20_000, gaps=False)
    path = write_hdf5(Recording(ev, (W, H)), tmp_path / "a.h5", chunk_events=100)
    i = 1503 if where == "inside a block" else 1500  # blocks of 100 events
    with h5py.File(path, "r+") as f:
        f["events/t"][i] = f["events/t"][i - 1] - 1
    with read_hdf5(path, block_events=100) as rec:
        epochs = rec.events.iter_epochs(100)
        first = next(epochs)  # the early blocks are fine
        assert first.index == 0
        with pytest.raises(ValueError, match=f"timestamps decrease at event {i}") as exc:
            for _ in epochs:
                pass
        assert str(path) in str(exc.value)
        with pytest.raises(ValueError, match="decrease"):
            rec.events.read_all()


def test_coordinates_outside_sensor_and_bad_polarity(tmp_path, rng):
    ev = random_events(rng, 500, 5000)
    path = write_hdf5(Recording(ev, (W, H)), tmp_path / "a.h5", chunk_events=100)
    with h5py.File(path, "r+") as f:
        f["events/y"][321] = H
    with read_hdf5(path) as rec, pytest.raises(ValueError, match="event 321 has y=24 outside"):
        rec.events.read_all()
    with h5py.File(path, "r+") as f:
        f["events/y"][321] = 0
        f["events/p"][42] = 3
    with read_hdf5(path) as rec, pytest.raises(ValueError, match="event 42 has polarity 3"):
        rec.events.read_time(0, 10**9)


@pytest.mark.parametrize("corruption", ["zeros", "too large", "shuffled", "reversed"])
def test_corrupt_time_index_is_detected(tmp_path, rng, corruption):
    ev = random_events(rng, 3000, 30_000, gaps=False)
    path = write_hdf5(Recording(ev, (W, H)), tmp_path / "a.h5")
    with h5py.File(path, "r+") as f:
        index = f["events/index"][:]
        bad = {"zeros": np.zeros_like(index), "too large": index + 10**6,
               "shuffled": rng.permutation(index), "reversed": index[::-1]}[corruption]
        f["events/index"][...] = bad
    mem = ArrayEventSource(ev)
    with read_hdf5(path) as rec:
        for a in rng.integers(int(ev["t"][0]) - 100, int(ev["t"][-1]) + 100, 80):
            b = int(a) + int(rng.integers(1, 3000))
            try:
                got = rec.events.read_time(int(a), b)
            except ValueError as exc:
                assert str(path) in str(exc)
                continue
            np.testing.assert_array_equal(got, mem.read_time(int(a), b))
        for a in rng.integers(int(ev["t"][0]) - 100, int(ev["t"][-1]) + 100, 20):
            try:
                assert rec.events.index_of(int(a)) == np.searchsorted(ev["t"], a)
            except ValueError as exc:
                assert str(path) in str(exc)


@pytest.fixture(scope="module")
def indexed_file(tmp_path_factory):
    rng = np.random.default_rng(11)
    ev = random_events(rng, 2000, 30_000)
    path = tmp_path_factory.mktemp("indexed") / "indexed.h5"
    write_hdf5(Recording(ev, (W, H)), path, chunk_events=128)
    with h5py.File(path, "r") as f:
        n_index = f["events/index"].shape[0]
    return path.read_bytes(), ev, n_index


@HYPOTHESIS
@given(data=st.data())
def test_arbitrary_index_contents_never_give_wrong_events(tmp_path, indexed_file, data):
    """Whatever the index holds, lookups return the right events or raise ValueError."""
    raw, ev, n_index = indexed_file
    index = data.draw(st.lists(st.integers(-3, ev.size + 3), min_size=n_index,
                               max_size=n_index))
    path = tmp_path / "index.h5"
    path.write_bytes(raw)
    with h5py.File(path, "r+") as f:
        f["events/index"][...] = index
    mem = ArrayEventSource(ev)
    bounds = data.draw(st.lists(st.tuples(st.integers(-100, 31_000), st.integers(0, 5000)),
                                min_size=1, max_size=8))
    with read_hdf5(path, block_events=300) as rec:
        for a, span in bounds:
            try:
                got = rec.events.read_time(a, a + span)
            except ValueError as exc:
                assert str(path) in str(exc)
            else:
                np.testing.assert_array_equal(got, mem.read_time(a, a + span))
            try:
                epochs = list(rec.events.iter_epochs(700, a, a + span))
            except ValueError as exc:
                assert str(path) in str(exc)
            else:
                assert_same_epochs(epochs, mem.iter_epochs(700, a, a + span))


# ---------------------------------------------------------------------------------------------
# bounded memory


def test_streaming_read_keeps_memory_bounded(tmp_path):
    """~24 M events (312 MB decompressed) read epoch by epoch: peak RSS grows < 25 % of that."""
    path = tmp_path / "big.h5"
    n_total, block = 24 << 20, 1 << 20
    rng = np.random.default_rng(3)
    with Hdf5RecordingWriter(path, (640, 480), compression="lzf", chunk_events=1 << 18) as w:
        for k in range(n_total // block):
            t = k * 100_000 + np.sort(rng.integers(0, 100_000, block))
            w.append_events(make_events(t, rng.integers(0, 640, block),
                                        rng.integers(0, 480, block), rng.integers(0, 2, block)))
    decompressed = n_total * 13
    code = textwrap.dedent(
        f"""
        import json, threading, psutil
        from spikefuse.events.hdf5 import read_hdf5

        def status(key):
            with open("/proc/self/status") as fh:
                return next(int(l.split()[1]) * 1024 for l in fh if l.startswith(key))

        rec = read_hdf5({str(path)!r})
        rec.events.read_range(0, 10)  # load the JIT-compiled packing kernel: a one-time cost
        proc = psutil.Process()
        before = proc.memory_info().rss
        try:  # reset the kernel's peak-RSS mark (Linux), so imports do not hide the peak
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
            hwm = True
        except OSError:
            hwm = False
        peak = [before]
        done = threading.Event()

        def sample():  # fallback and cross-check: sample the RSS every 2 ms
            while not done.wait(0.002):
                peak[0] = max(peak[0], proc.memory_info().rss)

        sampler = threading.Thread(target=sample)
        sampler.start()
        n = epochs = 0
        for ep in rec.events.iter_epochs(3780):
            n += ep.events.size
            epochs += 1
        done.set()
        sampler.join()
        top = max(peak[0], status("VmHWM") if hwm else 0)
        span = rec.events.t_last_us - rec.events.t_first_us
        print(json.dumps({{"n": n, "epochs": epochs, "span": span, "growth": top - before}}))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=REPO_ROOT, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["n"] == n_total
    assert result["epochs"] == result["span"] // 3780 + 1
    assert 0 <= result["growth"] < 0.25 * decompressed, (result["growth"], decompressed)


def test_writer_copies_appended_events(tmp_path, rng):
    buf = random_events(rng, 50, 10_000)
    first = buf.copy()
    with Hdf5RecordingWriter(tmp_path / "r.h5", (W, H)) as w:
        w.append_events(buf)
        buf["t"] += 20_000  # the caller reuses its buffer for the next block
        w.append_events(buf)
    with read_hdf5(tmp_path / "r.h5") as back:
        np.testing.assert_array_equal(back.events.read_all(), np.concatenate([first, buf]))


def test_writer_refuses_another_format_s_name(tmp_path):
    with pytest.raises(ValueError, match=r"a \.npz name for an HDF5 file"):
        Hdf5RecordingWriter(tmp_path / "r.npz", (W, H))
    assert not (tmp_path / "r.npz").exists()


def test_second_writer_of_the_same_new_file_fails_and_keeps_the_first(tmp_path):
    target = tmp_path / "rec.h5"
    ev = make_events(np.arange(10), np.zeros(10), np.zeros(10))
    a = Hdf5RecordingWriter(target, (32, 24))
    b = Hdf5RecordingWriter(target, (32, 24))
    a.append_events(ev)
    b.append_events(ev[:3])
    a.close()
    with pytest.raises(ValueError, match="created by another run while this one was writing"):
        b.close()
    assert read_hdf5(target, verify=False).num_events == 10
    assert os.listdir(tmp_path) == ["rec.h5"]


def test_a_full_disk_is_an_oserror_and_leaves_nothing(tmp_path, monkeypatch):
    """ENOSPC (simulated on the writer's file) is absorbed below libhdf5 — which does not
    survive a failed write — and raised by the writer; no file remains."""
    import errno

    real_write = hdf5_writer._GuardedFile.write
    budget = {"left": 8192}

    def write(self, b):
        n = memoryview(b).nbytes
        if n > budget["left"]:
            self.error = self.error or OSError(errno.ENOSPC, "No space left on device")
        budget["left"] -= n
        return real_write(self, b)

    monkeypatch.setattr(hdf5_writer._GuardedFile, "write", write)
    target = tmp_path / "rec.h5"
    n = 200_000
    with pytest.raises(OSError, match=r"cannot write .*rec\.h5: No space left on device; "
                                      r"nothing was written") as info:
        with Hdf5RecordingWriter(target, (32, 24), compression=None, chunk_events=1000) as w:
            w.append_events(make_events(np.arange(n), np.zeros(n), np.zeros(n)))
    assert info.value.errno == errno.ENOSPC
    assert os.listdir(tmp_path) == []
    gc.collect()  # releasing the writer's objects must not crash the process
