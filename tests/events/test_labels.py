"""The drone-videos label CSVs and index.csv."""

import csv
import math
from collections import Counter

import numpy as np
import pytest

from spikefuse.events.labels import (
    DroneVideoInfo,
    drone_video_paths,
    find_label_csv,
    frame_times_us,
    read_drone_index,
    read_drone_label_table,
    read_drone_labels,
)

GOOD = """frame,present,x,y,w,h
0,0,,,,
1,1,10.5,20.0,30.0,12.5
2,1,11.0,21.5,29.0,12.0
3,0,,,,
4,1,0,0,5,6
"""


def _write(tmp_path, text, name="V_DRONE_999.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_frame_times():
    np.testing.assert_array_equal(frame_times_us([0, 1, 2, 3, 300], 30.0),
                                  [0, 33_333, 66_667, 100_000, 10_000_000])
    with pytest.raises(ValueError, match="fps"):
        frame_times_us([0], 0.0)


def test_synthetic_labels_round_trip(tmp_path):
    path = _write(tmp_path, GOOD)
    gt = read_drone_labels(path, 25.0)
    assert len(gt) == 5
    np.testing.assert_array_equal(gt.t_us, [0, 40_000, 80_000, 120_000, 160_000])
    np.testing.assert_array_equal(gt.visible, [False, True, True, False, True])
    np.testing.assert_array_equal(gt.box[1], [10.5, 20.0, 30.0, 12.5])
    np.testing.assert_array_equal(gt.center[1], [25.5, 26.25])
    assert np.all(np.isnan(gt.box[[0, 3]])) and np.all(np.isnan(gt.center[[0, 3]]))
    assert np.all(np.isnan(gt.distance_m))
    # the range options keep only the labelled frames asked for
    part = read_drone_labels(path, 25.0, start_frame=1, n_frames=2)
    np.testing.assert_array_equal(part.t_us, [40_000, 80_000])
    table = read_drone_label_table(path)
    assert table.labelled_frames == 5 and table.labelled_until_us(25.0) == 200_000
    assert gt.labelled_until_us == 200_000
    assert gt.is_labelled(199_999) and not gt.is_labelled(200_000)
    with pytest.raises(ValueError, match="no labelled frame"):
        read_drone_labels(path, 25.0, start_frame=5)
    with pytest.raises(ValueError, match="fps"):
        read_drone_labels(path, -1.0)


@pytest.mark.parametrize(
    "text, line, what",
    [
        ("frame,present,x,y,w\n0,0,,,\n", 1, "header"),
        ("", 1, "header"),
        ("frame,present,x,y,w,h\n", None, "no rows"),
        (GOOD + "5,1,1,2,3\n", 7, "cells"),
        (GOOD + "five,0,,,,\n", 7, "frame must be an integer"),
        (GOOD + "6,0,,,,\n", 7, "frame 6 where frame 5"),
        (GOOD.replace("3,0,,,,", "2,0,,,,"), 5, "frame 2 where frame 3"),
        (GOOD + "5,2,,,,\n", 7, "present must be 0 or 1"),
        (GOOD + "5,1,,,,\n", 7, "x must be a number"),
        (GOOD + "5,1,1,2,abc,4\n", 7, "w must be a number"),
        (GOOD + "5,1,1,2,0,4\n", 7, "width and height"),
        (GOOD + "5,1,1,2,nan,4\n", 7, "not finite"),
        (GOOD + "5,0,1,2,3,4\n", 7, "must be empty"),
    ],
)
def test_malformed_label_csv_names_file_and_line(tmp_path, text, line, what):
    path = _write(tmp_path, text)
    with pytest.raises(ValueError, match=what) as err:
        read_drone_labels(path, 30.0)
    assert str(path) in str(err.value)
    if line is not None:
        assert f"line {line}" in str(err.value)


def test_missing_label_file(tmp_path):
    with pytest.raises(ValueError, match="no such label file"):
        read_drone_labels(tmp_path / "nope.csv", 30.0)


INDEX_HEAD = ("video,class,distance_bin,drone_type,labelled_frames,video_frames,label_rows,"
              "width,height,fps\n")


def test_synthetic_index(tmp_path):
    path = _write(tmp_path, INDEX_HEAD
                  + 'V_DRONE_001,drone,close,"F450, Hubsan",301,301,302,640,512,30.00\n'
                  + "V_BIRD_003,bird,distant,,283,303,283,640,512,30.00\n", "index.csv")
    entries = read_drone_index(path)
    assert entries == [
        DroneVideoInfo("V_DRONE_001", "drone", "close", "F450, Hubsan", 301, 301, 302, 640,
                       512, 30.0),
        DroneVideoInfo("V_BIRD_003", "bird", "distant", None, 283, 303, 283, 640, 512, 30.0),
    ]
    assert entries[0].is_drone and not entries[1].is_drone
    assert entries[1].duration_s == pytest.approx(10.1)


@pytest.mark.parametrize(
    "row, what",
    [
        ("V_X,drone,close,,10,10,10,640,512,0\n", "fps"),
        ("V_X,drone,close,,ten,10,10,640,512,30\n", "labelled_frames must be an integer"),
        ("V_X,drone,close,,11,10,10,640,512,30\n", "labelled_frames 11 > video_frames"),
        ("V_X,drone,close,,10,10,10,0,512,30\n", "width and height"),
        ("V_X,,close,,10,10,10,640,512,30\n", "class is empty"),
        ("V_X,drone,close,,10,10\n", "cells"),
        ("V_X,drone,close,,10,10,10,640,512,30\nV_X,drone,close,,10,10,10,640,512,30\n",
         "twice"),
    ],
)
def test_malformed_index_names_file_and_line(tmp_path, row, what):
    path = _write(tmp_path, INDEX_HEAD + row, "index.csv")
    with pytest.raises(ValueError, match=what) as err:
        read_drone_index(path)
    assert str(path) in str(err.value) and "line " in str(err.value)


def test_index_missing_column(tmp_path):
    path = _write(tmp_path, "video,class\nV_X,drone\n", "index.csv")
    with pytest.raises(ValueError, match="missing column"):
        read_drone_index(path)


def test_layout_paths(tmp_path):
    (tmp_path / "videos").mkdir()
    (tmp_path / "labels").mkdir()
    video = tmp_path / "videos" / "V_DRONE_999.mp4"
    video.write_bytes(b"")
    assert find_label_csv(video) is None
    (tmp_path / "labels" / "V_DRONE_999.csv").write_text(GOOD)
    assert find_label_csv(video) == tmp_path / "labels" / "V_DRONE_999.csv"
    assert find_label_csv(tmp_path / "V_DRONE_999.mp4") is None  # not in a videos/ folder
    paths = drone_video_paths(tmp_path, "V_DRONE_999")
    assert paths.video == video and paths.labels == tmp_path / "labels" / "V_DRONE_999.csv"
    with pytest.raises(ValueError, match="video for 'V_DRONE_000' not found"):
        drone_video_paths(tmp_path, "V_DRONE_000")
    assert drone_video_paths(tmp_path, "V_DRONE_000", check=False).video.name == "V_DRONE_000.mp4"


# ------------------------------------------------------------------------------------------
# The shared drone videos
# ------------------------------------------------------------------------------------------


def test_shared_index_parses(drone_videos):
    entries = read_drone_index(drone_videos / "index.csv")
    classes = Counter(e.object_class for e in entries)
    # README: DRONE 85, AIRPLANE 44, BIRD 37, HELICOPTER 15
    assert classes == {"drone": 85, "airplane": 44, "bird": 37, "helicopter": 15}
    assert all(e.width == 640 and e.height == 512 and e.fps == 30.0 for e in entries)
    assert {e.distance_bin for e in entries} == {"close", "medium", "distant"}
    assert all(e.labelled_frames == min(e.label_rows, e.video_frames) for e in entries)
    for e in entries:
        paths = drone_video_paths(drone_videos, e)
        assert paths.video.is_file() and paths.labels.is_file()


def test_shared_labels_match_csv_rows(drone_videos):
    entries = {e.video: e for e in read_drone_index(drone_videos / "index.csv")}
    # a drone video, and a bird video whose labels stop before the video does
    for name in ("V_DRONE_001", "V_BIRD_009"):
        entry = entries[name]
        path = drone_video_paths(drone_videos, entry).labels
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        gt = read_drone_labels(path, entry.fps, n_frames=entry.video_frames)
        assert len(gt) == len(rows) == entry.labelled_frames
        assert entry.labelled_frames < entry.video_frames or name == "V_DRONE_001"
        for i, row in enumerate(rows):
            assert int(row["frame"]) == i
            assert gt.t_us[i] == round(i * 1e6 / entry.fps)
            if row["present"] == "1":
                assert gt.visible[i]
                box = [float(row[k]) for k in "xywh"]
                assert gt.box[i].tolist() == box
                assert gt.center[i].tolist() == [box[0] + box[2] / 2, box[1] + box[3] / 2]
            else:
                assert row["present"] == "0" and not gt.visible[i]
                assert all(math.isnan(v) for v in gt.box[i])
        # frames past labelled_frames have no sample: the ground truth ends at the last row
        assert gt.t_us[-1] == round((entry.labelled_frames - 1) * 1e6 / entry.fps)
    assert not read_drone_labels(drone_video_paths(drone_videos, "V_DRONE_001").labels,
                                 30.0).visible[0]


# ---- a recording's labels: t_us, x, y[, w, h] ----------------------------------------------


def test_track_labels_hand_case(tmp_path):
    from spikefuse.events.labels import read_track_labels

    p = tmp_path / "l.csv"
    p.write_text("t_us,x,y,w,h\n0,10,20,4,6\n1000,,,,\n2500,12.5,21,0,0\n")
    gt = read_track_labels(p)
    assert gt.t_us.tolist() == [0, 1000, 2500] and gt.visible.tolist() == [True, False, True]
    assert gt.center[0].tolist() == [10.0, 20.0] and gt.box[0].tolist() == [8.0, 17.0, 4.0, 6.0]
    assert gt.center[2].tolist() == [12.5, 21.0]
    assert gt.labelled_until_us == 2501 and gt.is_labelled(2500) and not gt.is_labelled(2501)
    q = tmp_path / "centres.csv"
    q.write_text("t_us,x,y\n5,1,2\n")
    assert read_track_labels(q).box.tolist() == [[1.0, 2.0, 0.0, 0.0]]


@pytest.mark.parametrize("text, match", [
    ("frame,present,x,y,w,h\n0,1,1,1,1,1\n", "expected the columns t_us, x, y"),
    ("t_us,x,y\n", "no label row"),
    ("t_us,x,y\n10,1,1\n5,1,1\n", r"line 3: t_us decreases \(10 → 5\)"),
    ("t_us,x,y\n10,a,1\n", "line 2: x must be a number"),
    ("t_us,x,y,w,h\n10,1,1,-2,1\n", "w, h finite and ≥ 0"),
    ("t_us,x,y\n1.5,1,1\n", "t_us must be an integer"),
])
def test_track_labels_errors(tmp_path, text, match):
    from spikefuse.events.labels import read_track_labels

    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_track_labels(p)
    with pytest.raises(ValueError, match="no such label file"):
        read_track_labels(tmp_path / "none.csv")
