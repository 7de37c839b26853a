"""``spikefuse inspect`` and ``spikefuse convert`` end to end through the console entry point."""

import json

import numpy as np
import pytest

from spikefuse.cli import main
from spikefuse.events import ImuData, Recording, make_events, open_recording
from spikefuse.events.numpy_io import write_numpy


def _sample(tmp_path, rng):
    n = 4000
    ev = make_events(np.sort(rng.integers(0, 2_000_000, n)), rng.integers(0, 64, n),
                     rng.integers(0, 48, n), rng.integers(0, 2, n))
    imu = ImuData(np.arange(0, 2_000_000, 5000), rng.normal(0, 0.1, (400, 3)),
                  rng.normal(0, 1.0, (400, 3)))
    rec = Recording(ev, (64, 48), imu=imu, provenance={"generator": "test"})
    path = tmp_path / "sample.npz"
    write_numpy(rec, path)
    return rec, path


def test_inspect_reports_the_facts(tmp_path, rng, capsys):
    rec, path = _sample(tmp_path, rng)
    assert main(["inspect", str(path), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["events"] == 4000
    assert facts["sensor_size"] == [64, 48]
    assert facts["imu_samples"] == 400
    assert facts["streams"] == ["events", "imu"]
    assert abs(facts["duration_s"] - rec.duration_us * 1e-6) < 1e-9
    assert abs(facts["event_rate_per_s"] - 4000 / facts["duration_s"]) < 1e-6
    assert main(["inspect", str(path)]) == 0
    text = capsys.readouterr().out
    assert "events: 4,000" in text and "sensor_size: 64×48" in text


def test_convert_round_trip_and_refusal(tmp_path, rng, capsys):
    rec, path = _sample(tmp_path, rng)
    out = tmp_path / "out.h5"
    assert main(["convert", str(path), str(out)]) == 0
    with open_recording(out) as back:
        assert np.array_equal(back.events.read_all(), rec.events.read_all())
        assert np.array_equal(back.imu.gyro, rec.imu.gyro)
        assert back.provenance["source"] == str(path)
        assert back.provenance["generator"] == "test"
    before = out.read_bytes()
    assert main(["convert", str(path), str(out)]) == 1  # refuses to overwrite
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main(["convert", str(path), str(out), "--overwrite", "--compression", "gzip"]) == 0
    assert main(["convert", str(path), str(tmp_path / "x.txt")]) == 1


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "broken.h5"
    bad.write_bytes(b"not an hdf5 file at all")
    assert main(["inspect", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "broken.h5" in err and "Traceback" not in err


def test_inspect_lists_a_bags_topics_and_topic_selects_them(tmp_path, capsys):
    pytest.importorskip("rosbags", reason="rosbags is not installed (pip install spikefuse[ros])")
    from tests.events.test_rosbag import _full_bag

    bag, expected = _full_bag(tmp_path, "ros1", np.random.default_rng(8))
    assert main(["inspect", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "/dvs/events (dvs_msgs/msg/EventArray, 12)" in out and "/dvs/imu" in out
    assert main(["inspect", str(bag), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert any(t.startswith("/vel (geometry_msgs/msg/TwistStamped") for t in facts["topics"])
    # --topic picks (or skips) a stream
    assert main(["inspect", str(bag), "--json", "--topic", "imu=none", "--topic",
                 "twist=none"]) == 0
    streams = json.loads(capsys.readouterr().out)["streams"]
    assert "imu" not in streams and "linear_velocity" not in streams and "frames" in streams
    assert main(["inspect", str(bag), "--topic", "events=/nope"]) == 1
    assert "/nope" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["inspect", str(bag), "--topic", "events"])
    assert exc.value.code == 2 and "expected KIND=TOPIC" in capsys.readouterr().err
    npz = tmp_path / "e.npz"
    write_numpy(Recording(make_events([0, 1], [0, 1], [0, 1]), (4, 4)), npz)
    assert main(["inspect", str(npz), "--topic", "events=/dvs/events"]) == 1
    assert "--topic is for ROS bag inputs" in capsys.readouterr().err
