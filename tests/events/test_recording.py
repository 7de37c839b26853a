"""Recording, ground truth, intrinsics, IMU containers and the reader dispatch."""

import numpy as np
import pytest

from spikefuse.events import (
    CameraIntrinsics,
    GroundTruth,
    ImuData,
    Recording,
    SampleHoldSeries,
    make_events,
    open_recording,
)


def _recording(rng):
    n = 500
    ev = make_events(np.sort(rng.integers(1000, 50_000, n)), rng.integers(0, 16, n),
                     rng.integers(0, 12, n), rng.integers(0, 2, n))
    imu = ImuData(np.arange(0, 60_000, 5000), rng.normal(size=(12, 3)), rng.normal(size=(12, 3)))
    depth = SampleHoldSeries(np.array([0, 30_000]), np.ones((2, 12, 16), np.float32), "depth")
    return Recording(ev, (16, 12), imu=imu, depth=depth,
                     intrinsics=CameraIntrinsics.from_fov(16, 12, 70.0),
                     provenance={"source": "test"})


def test_recording_times_span_every_stream(rng):
    rec = _recording(rng)
    assert rec.t_start_us == 0  # the IMU starts before the first event
    assert rec.t_end_us == 55_000
    assert rec.duration_us == 55_000
    assert rec.streams() == ["events", "imu", "depth", "intrinsics"]
    epochs = list(rec.iter_epochs(3780))
    assert epochs[0].t_start_us == 0
    assert sum(len(e.events) for e in epochs) == rec.num_events
    s = rec.summary()
    assert s["events"] == 500 and s["sensor_size"] == [16, 12]
    assert s["imu_samples"] == 12
    assert abs(s["imu_rate_hz"] - 200.0) < 1e-9


def test_recording_rejects_misaligned_streams(rng):
    ev = make_events([0], [0], [0])
    with pytest.raises(ValueError, match="aligned to the event sensor"):
        Recording(ev, (4, 4), depth=SampleHoldSeries(np.array([0]), np.ones((1, 3, 4))))
    with pytest.raises(ValueError, match=r"\(v_h, v_v\)"):
        Recording(ev, (4, 4), self_velocity=SampleHoldSeries(np.array([0]), np.ones((1, 3))))
    with pytest.raises(ValueError, match="RGB"):
        Recording(ev, (4, 4), frames=SampleHoldSeries(np.array([0]), np.ones((1, 4, 4))))
    with pytest.raises(ValueError, match="outside the sensor"):
        Recording(make_events([0], [4], [0]), (4, 4))
    with pytest.raises(ValueError, match="EventSource"):
        Recording([1, 2], (4, 4))


def test_ground_truth_from_boxes_and_hold():
    gt = GroundTruth.from_boxes([0, 100], [[10, 20, 4, 6], [np.nan] * 4], [True, False])
    assert gt.center[0].tolist() == [12.0, 23.0]
    s = gt.at(50)
    assert s.visible and s.center.tolist() == [12.0, 23.0] and np.isnan(s.distance_m)
    assert not gt.at(100).visible
    with pytest.raises(ValueError, match="decrease"):
        GroundTruth.from_boxes([5, 0], np.zeros((2, 4)), [True, True])


def test_intrinsics_from_fov():
    k = CameraIntrinsics.from_fov(640, 480, 90.0)
    assert k.fx == pytest.approx(320.0) and k.cx == 319.5
    with pytest.raises(ValueError, match="hfov_deg"):
        CameraIntrinsics.from_fov(640, 480, 180.0)
    with pytest.raises(ValueError, match="fx"):
        CameraIntrinsics(0.0, 1.0, 0, 0, 4, 4)


def test_imu_shape_checks():
    with pytest.raises(ValueError, match="gyro must have shape"):
        ImuData(np.arange(3), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="decrease"):
        ImuData(np.array([0, 2, 1]), np.zeros((3, 3)))


def test_open_recording_errors(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        open_recording(tmp_path / "missing.h5")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(ValueError, match="unknown recording type"):
        open_recording(tmp_path / "x.txt")
    with pytest.raises(ValueError, match="without events.txt"):
        open_recording(tmp_path)


def test_ground_truth_labelled_span():
    gt = GroundTruth.from_boxes([0, 100], np.ones((2, 4)), [True, True], labelled_until_us=200)
    assert gt.is_labelled(199) and not gt.is_labelled(200)
    assert gt.is_labelled(np.array([0, 250])).tolist() == [True, False]
    assert GroundTruth.from_boxes([0], np.ones((1, 4)), [True]).is_labelled(10**9)


def test_recording_refuses_intrinsics_of_another_sensor_and_imu_needs_whole_us():
    ev = make_events([0, 10], [1, 2], [1, 2])
    with pytest.raises(ValueError, match="intrinsics are for a 640×480 sensor"):
        Recording(ev, (32, 24), intrinsics=CameraIntrinsics.from_fov(640, 480, 70.0))
    with pytest.raises(ValueError, match="whole µs"):
        ImuData(np.array([0.0, 0.5]), np.zeros((2, 3)))
    assert ImuData(np.array([0.0, 2.0]), np.zeros((2, 3))).t_us.tolist() == [0, 2]
