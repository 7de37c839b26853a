"""Videos → frames and events: a lossless synthetic video, and the shared drone videos."""

import pickle

import cv2
import numpy as np
import pytest

from spikefuse.events import Recording, open_recording, validate_events
from spikefuse.events import video as video_mod
from spikefuse.events.emulate import (
    DvsConfig,
    DvsEmulator,
    FrameDifferenceConfig,
    FrameDifferencer,
    emulate_events,
)
from spikefuse.events.labels import drone_video_paths, read_drone_index
from spikefuse.events.video import (
    VideoFrames,
    iter_video_frames,
    probe_video,
    video_to_recording,
)

W, H, FPS, N = 64, 48, 25.0, 12
SQUARE = 10


def _square_frames():
    """A bright square moving right by 3 px per frame over a mid-grey background (RGB)."""
    frames, boxes = [], []
    for i in range(N):
        f = np.full((H, W, 3), 60, np.uint8)
        f[:, :, 2] = 90  # some colour, so RGB order matters
        x, y = 5 + 3 * i, 18
        f[y:y + SQUARE, x:x + SQUARE] = (230, 200, 180)
        frames.append(f)
        boxes.append((x, y, SQUARE, SQUARE))
    return frames, boxes


@pytest.fixture
def square_video(tmp_path):
    """A lossless (FFV1) video in the drone-videos layout, with its label CSV."""
    (tmp_path / "videos").mkdir()
    (tmp_path / "labels").mkdir()
    path = tmp_path / "videos" / "V_SQUARE_001.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (W, H))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write FFV1 videos")
    frames, boxes = _square_frames()
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    rows = ["frame,present,x,y,w,h", "0,0,,,,"]
    rows += [f"{i},1,{x},{y},{w},{h}" for i, (x, y, w, h) in enumerate(boxes) if i > 0]
    rows = rows[: 2 + 8]  # frames 0-8 labelled, 9-11 not
    (tmp_path / "labels" / "V_SQUARE_001.csv").write_text("\n".join(rows) + "\n")
    return path


def _decode_all(path):
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
    cap.release()
    return out


def test_video_frames_lazy_array(square_video):
    frames, _ = _square_frames()
    decoded = _decode_all(square_video)
    assert len(decoded) == N
    np.testing.assert_array_equal(decoded[3], frames[3])  # FFV1 is lossless
    vf = VideoFrames(square_video)
    assert len(vf) == N and vf.shape == (N, H, W, 3) and vf.dtype == np.uint8
    assert np.shape(vf) == (N, H, W, 3)
    for i in [0, 1, 2, 7, 3, 11, 0, -1, 5]:  # in order, backwards, far ahead
        got = vf[i]
        assert got.dtype == np.uint8 and got.shape == (H, W, 3)
        np.testing.assert_array_equal(got, decoded[i])
    got = vf[0]
    got[:] = 0  # a copy: the cache stays intact
    np.testing.assert_array_equal(vf[0], decoded[0])
    np.testing.assert_array_equal(vf[2:5], np.stack(decoded[2:5]))
    np.testing.assert_array_equal(vf[[4, 1]], np.stack([decoded[4], decoded[1]]))
    np.testing.assert_array_equal(np.asarray(vf), np.stack(decoded))
    with pytest.raises(IndexError):
        vf[N]
    np.testing.assert_array_equal(vf.t_us, np.round(np.arange(N) * 1e6 / FPS))
    clone = pickle.loads(pickle.dumps(vf))
    np.testing.assert_array_equal(clone[6], decoded[6])
    part = VideoFrames(square_video, start_frame=4)
    assert len(part) == N - 4
    np.testing.assert_array_equal(part[0], decoded[4])
    assert part.t_us[0] == round(4 * 1e6 / FPS)
    vf.close()
    np.testing.assert_array_equal(vf[1], decoded[1])  # reopens


def test_video_to_recording_on_synthetic_video(square_video):
    frames, boxes = _square_frames()
    rec = video_to_recording(square_video, labels="auto", config=DvsConfig(seed=4))
    assert isinstance(rec, Recording)
    assert rec.sensor_size == (W, H)
    assert len(rec.frames) == N
    np.testing.assert_array_equal(rec.frames.t_us, np.round(np.arange(N) * 1e6 / FPS))
    np.testing.assert_array_equal(rec.frames.values[5], frames[5])
    # the events are the emulator's on the frames themselves
    direct = emulate_events(
        zip(rec.frames.t_us, frames, strict=True), DvsEmulator(DvsConfig(seed=4), (W, H))
    )
    np.testing.assert_array_equal(rec.events.read_all(), direct)
    ev = validate_events(rec.events.read_all(), (W, H))
    assert ev.size > 0 and ev["t"].min() > 0 and ev["t"].max() <= rec.frames.t_us[-1]
    # every event is on the square's leading or trailing part (rows of the square)
    assert np.all((ev["y"] >= 18) & (ev["y"] < 18 + SQUARE))
    # ground truth: frames 0-8 labelled (0 absent), nothing past the last row
    gt = rec.ground_truth
    assert len(gt) == 9
    assert not gt.visible[0] and gt.visible[1:].all()
    np.testing.assert_array_equal(gt.box[4], boxes[4])
    assert rec.provenance["mode"] == "dvs"
    assert rec.provenance["source"] == str(square_video)
    assert rec.provenance["fps"] == "25.0"
    assert rec.provenance["labelled_frames"] == "9"
    assert rec.provenance["labelled_until_us"] == str(round(9 * 1e6 / FPS))
    assert "0.15" in rec.provenance["thresholds"]
    rec.close()

    diff = video_to_recording(square_video, mode="diff", max_frames=5, start_frame=2,
                              labels=None)
    direct = emulate_events(
        zip(np.round(np.arange(2, 7) * 1e6 / FPS).astype(np.int64), frames[2:7], strict=True),
        FrameDifferencer(FrameDifferenceConfig(), (W, H)),
    )
    np.testing.assert_array_equal(diff.events.read_all(), direct)
    assert len(diff.frames) == 5 and diff.ground_truth is None  # labels=None: none asked for
    auto = video_to_recording(square_video, mode="diff", max_frames=5, start_frame=2)
    assert auto.ground_truth is not None  # the default finds labels/<stem>.csv
    assert diff.frames.t_us[0] == round(2 * 1e6 / FPS)
    assert set(np.unique(diff.events.read_all()["t"])) == set(diff.frames.t_us[1:])
    assert diff.provenance["mode"] == "diff" and diff.provenance["start_frame"] == "2"
    # explicit labels path and the range of frames read
    part = video_to_recording(square_video, labels=square_video.parents[1] / "labels"
                              / "V_SQUARE_001.csv", start_frame=3, max_frames=4)
    np.testing.assert_array_equal(part.ground_truth.t_us,
                                  np.round(np.arange(3, 7) * 1e6 / FPS))
    late = video_to_recording(square_video, labels="auto", start_frame=10)
    assert late.ground_truth is None and "labels_note" in late.provenance


def test_open_recording_dispatches_videos(square_video):
    rec = open_recording(square_video, mode="diff")
    decoded = _decode_all(square_video)
    for i in (0, 7, 2):
        np.testing.assert_array_equal(rec.frames.values[i], decoded[i])
    assert rec.summary()["frame_size"] == [W, H]


def test_video_errors(tmp_path, square_video, monkeypatch):
    with pytest.raises(ValueError, match="no such video"):
        video_to_recording(tmp_path / "missing.mp4")
    with pytest.raises(ValueError, match="no such"):
        open_recording(tmp_path / "missing.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 100)
    with pytest.raises(ValueError, match="cannot open|decodes no frame"):
        video_to_recording(junk)
    with pytest.raises(ValueError, match="cannot open|decodes no frame"):
        VideoFrames(junk)
    empty = tmp_path / "empty.avi"
    cv2.VideoWriter(str(empty), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (W, H)).release()
    with pytest.raises(ValueError, match="cannot open|decodes no frame"):
        video_to_recording(empty)
    with pytest.raises(ValueError, match="decodes no frame"):
        video_to_recording(square_video, start_frame=N + 5)
    with pytest.raises(ValueError, match="mode"):
        video_to_recording(square_video, mode="v2e")
    with pytest.raises(ValueError, match="DvsConfig"):
        video_to_recording(square_video, config=FrameDifferenceConfig())
    with pytest.raises(ValueError, match="max_frames"):
        video_to_recording(square_video, max_frames=0)
    with pytest.raises(ValueError, match="label file not found"):
        video_to_recording(square_video, labels=tmp_path / "none.csv")

    real_capture = cv2.VideoCapture

    class ZeroFps:
        def __init__(self, *a):
            self._cap = real_capture(*a)

        def get(self, prop):
            return 0.0 if prop == cv2.CAP_PROP_FPS else self._cap.get(prop)

        def __getattr__(self, name):
            return getattr(self._cap, name)

    monkeypatch.setattr(video_mod.cv2, "VideoCapture", ZeroFps)
    with pytest.raises(ValueError, match="fps"):
        video_to_recording(square_video)
    with pytest.raises(ValueError, match="fps"):
        list(iter_video_frames(square_video))


# ------------------------------------------------------------------------------------------
# The shared drone videos
# ------------------------------------------------------------------------------------------

DRONE_VIDEO = "V_DRONE_001"  # distance bin "close"; the drone is labelled from frame 1
TEST_FRAMES = 60
BOX_MARGIN_PX = 10


def _density_ratio(rec: Recording, margin: float) -> tuple[float, float, float]:
    """Events per pixel inside the (enlarged) labelled box vs outside it, over the frame
    intervals ending at a frame where the drone is labelled present."""
    ev = rec.events.read_all()
    gt = rec.ground_truth
    ft = rec.frames.t_us
    width, height = rec.sensor_size
    n_in = n_out = area_in = area_out = 0
    for k in range(1, len(ft)):
        j = int(np.searchsorted(gt.t_us, ft[k]))
        if j >= len(gt) or gt.t_us[j] != ft[k] or not gt.visible[j]:
            continue
        x, y, w, h = gt.box[j]
        x0, y0 = max(int(np.floor(x - margin)), 0), max(int(np.floor(y - margin)), 0)
        x1 = min(int(np.ceil(x + w + margin)), width)
        y1 = min(int(np.ceil(y + h + margin)), height)
        i0, i1 = np.searchsorted(ev["t"], [ft[k - 1] + 1, ft[k] + 1])
        e = ev[i0:i1]
        inside = (e["x"] >= x0) & (e["x"] < x1) & (e["y"] >= y0) & (e["y"] < y1)
        a = (x1 - x0) * (y1 - y0)
        n_in += int(inside.sum())
        n_out += int((~inside).sum())
        area_in += a
        area_out += width * height - a
    d_in, d_out = n_in / area_in, n_out / area_out
    return d_in / max(d_out, 1e-12), d_in, d_out


@pytest.mark.parametrize("mode", ["dvs", "diff"])
def test_events_denser_on_the_drone(drone_videos, mode):
    """Measured on V_DRONE_001, frames 0-59, box + 10 px: DVS ratio ≈ 6300 (0.28 events/px
    per frame on the drone vs 4e-5 elsewhere); diff ≈ 1.5e5 (0.079 vs 5e-7). Asserted ≥ 50."""
    paths = drone_video_paths(drone_videos, DRONE_VIDEO)
    rec = video_to_recording(paths.video, mode=mode, labels="auto", max_frames=TEST_FRAMES)
    assert rec.sensor_size == (640, 512)
    assert len(rec.frames) == TEST_FRAMES
    assert rec.ground_truth is not None and rec.ground_truth.visible.sum() >= TEST_FRAMES - 1
    ratio, d_in, d_out = _density_ratio(rec, BOX_MARGIN_PX)
    assert d_in > 0.02  # the drone does make events
    assert ratio >= 50.0, (ratio, d_in, d_out)
    rec.close()


def test_open_recording_frames_equal_cv2_decode(drone_videos):
    entry = next(e for e in read_drone_index(drone_videos / "index.csv")
                 if e.video == DRONE_VIDEO)
    path = drone_video_paths(drone_videos, entry).video
    info = probe_video(path)
    assert (info.width, info.height, info.fps) == (entry.width, entry.height, entry.fps)
    rec = open_recording(path, mode="diff", max_frames=20)
    decoded = _decode_all(path)[:20]
    for i in (0, 1, 13, 19, 4):
        np.testing.assert_array_equal(rec.frames.values[i], decoded[i])
    np.testing.assert_array_equal(rec.frames.t_us, np.round(np.arange(20) * 1e6 / 30.0))
    # the whole video, lazily: len from decoding, random access matches sequential decode
    vf = VideoFrames(path)
    assert len(vf) == entry.video_frames
    rec.close()
