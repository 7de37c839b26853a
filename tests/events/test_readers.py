"""spikefuse.events.readers: the table of readers, and no import circle in spikefuse.events."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from spikefuse.events import Recording, make_events
from spikefuse.events.readers import READERS, find_reader, open_recording


@pytest.mark.parametrize("name, reader", [
    ("a.h5", "spikefuse.events.hdf5:read_hdf5"), ("a.HDF5", "spikefuse.events.hdf5:read_hdf5"),
    ("a.aedat4", "spikefuse.events.aedat:read_aedat4"),
    ("a.npy", "spikefuse.events.numpy_io:read_numpy"),
    ("a.npz", "spikefuse.events.numpy_io:read_numpy"),
    ("a.mp4", "spikefuse.events.video:video_to_recording"),
    ("a.bag", "spikefuse.events.rosbag:read_rosbag"),
    ("a.mcap", "spikefuse.events.rosbag:read_rosbag"),
    ("a.db3", "spikefuse.events.rosbag:read_rosbag"),
    ("a.raw", "spikefuse.events.prophesee:read_prophesee"),
    ("a.dat", "spikefuse.events.prophesee:read_prophesee"),
])
def test_files_go_to_their_reader(tmp_path, name, reader):
    (tmp_path / name).write_bytes(b"")
    got, target = find_reader(tmp_path / name)
    assert got.function == reader and target == tmp_path / name
    assert callable(got.load())


def test_folders_and_named_files(tmp_path):
    rpg = tmp_path / "rpg"
    rpg.mkdir()
    (rpg / "events.txt").write_text("")
    assert find_reader(rpg)[0].name.startswith("RPG")
    reader, target = find_reader(rpg / "events.txt")
    assert reader.name.startswith("RPG") and target == rpg
    bag2 = tmp_path / "bag2"
    bag2.mkdir()
    (bag2 / "metadata.yaml").write_text("")
    assert find_reader(bag2)[0].function.endswith("read_rosbag")
    with pytest.raises(ValueError, match="folder without events.txt"):
        find_reader(tmp_path)
    with pytest.raises(ValueError, match="no such file or folder"):
        find_reader(tmp_path / "missing.h5")
    (tmp_path / "a.xyz").write_text("")
    with pytest.raises(ValueError, match=r"unknown recording type '\.xyz'.*\.aedat4"):
        open_recording(tmp_path / "a.xyz")


def test_every_suffix_has_one_reader():
    suffixes = [s for r in READERS for s in r.suffixes]
    assert len(suffixes) == len(set(suffixes))


def test_open_recording_reads_through_the_table(tmp_path):
    from spikefuse.events.numpy_io import write_numpy

    ev = make_events([0, 10, 20], [1, 2, 3], [0, 1, 2], [1, 0, 1])
    write_numpy(Recording(ev, (4, 3)), tmp_path / "e.npz")
    with open_recording(tmp_path / "e.npz") as rec:
        assert np.array_equal(rec.events.read_all(), ev)


def test_no_reader_is_imported_by_the_recording_types():
    """The readers import the types; the types and the package import no reader."""
    code = ("import sys, spikefuse.events, spikefuse.events.recording\n"
            "bad = [m for m in ('spikefuse.events.hdf5', 'spikefuse.events.aedat', "
            "'spikefuse.events.rpg', 'spikefuse.events.rosbag', 'spikefuse.events.prophesee', "
            "'h5py', 'cv2', 'rosbags', 'faery') if m in sys.modules]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True)
    src = (sys.modules["spikefuse.events.recording"].__file__)
    text = open(src).read()
    for reader in READERS:
        module = reader.function.split(":")[0]
        assert f"from {module} import" not in text and f"import {module}" not in text


def test_a_bag_and_a_raw_file_open_through_open_recording(tmp_path):
    pytest.importorskip("rosbags", reason="rosbags is not installed (pip install spikefuse[ros])")
    faery = pytest.importorskip("faery", reason="faery is not installed "
                                                "(pip install spikefuse[prophesee])")
    from tests.events.test_rosbag import _full_bag

    path, expected = _full_bag(tmp_path, "ros1", np.random.default_rng(4))
    with open_recording(path) as rec:
        assert rec.events.num_events == expected["events"][0].size
        assert rec.imu is not None and rec.frames is not None
    from tests.events.test_prophesee import _events, write_file

    ev = _events(np.random.default_rng(5), n=500, span_us=100_000)
    raw = write_file(tmp_path / "a.raw", "evt3", ev)
    with open_recording(raw) as rec:
        assert rec.events.num_events == 500
    assert faery is not None
