"""ROS 1 / ROS 2 bags written with rosbags' own writers, read back by spikefuse.events.rosbag."""

from __future__ import annotations

import numpy as np
import pytest

rosbags = pytest.importorskip("rosbags", reason="rosbags is not installed (pip install "
                              "spikefuse[ros])")

import cv2  # noqa: E402

from spikefuse.events import rosbag as rb  # noqa: E402
from spikefuse.events.epochs import iter_epochs  # noqa: E402

W, H = 64, 48
T0_NS = 1_700_000_000_123_456_789  # absolute ROS time of the first message
VECTOR_GT = "vision_msgs/msg/Detection2DArray"
_VISION_MSGS = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": "vision_msgs/ObjectHypothesis hypothesis\n"
                                                "geometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/Detection2D": "std_msgs/Header header\n"
                                   "vision_msgs/ObjectHypothesisWithPose[] results\n"
                                   "vision_msgs/BoundingBox2D bbox\nstring id\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\n"
                                        "vision_msgs/Detection2D[] detections\n",
}


def _store(ros1: bool):
    from rosbags.typesys import get_types_from_msg

    store = rb.make_typestore(ros1)
    types = {}
    for name, text in _VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


class _Msgs:
    """Builds messages of one typestore."""

    def __init__(self, store, ros1: bool):
        self.s, self.ros1 = store, ros1
        self.T = store.types

    def time(self, ns: int):
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(self, ns: int, frame: str = "cam"):
        h = self.T["std_msgs/msg/Header"]
        if self.ros1:
            return h(seq=0, stamp=self.time(ns), frame_id=frame)
        return h(stamp=self.time(ns), frame_id=frame)

    def vec(self, v):
        return self.T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def event_array(self, pkg: str, ns: int, t_ns, x, y, p, width=W, height=H):
        ev = self.T[f"{pkg}/msg/Event"]
        events = [ev(x=int(a), y=int(b), ts=self.time(int(t)), polarity=bool(c))
                  for t, a, b, c in zip(t_ns, x, y, p, strict=True)]
        return self.T[f"{pkg}/msg/EventArray"](header=self.header(ns), height=height,
                                                width=width, events=events)

    def packet(self, ns: int, encoding: str, data: bytes, time_base: int = 0):
        return self.T[rb.EVENT_PACKET](header=self.header(ns), height=H, width=W, seq=0,
                                       time_base=time_base, encoding=encoding,
                                       is_bigendian=False,
                                       events=np.frombuffer(data, np.uint8).copy())

    def imu(self, ns, gyro, acc):
        z9 = np.zeros(9)
        q = self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(ns), orientation=q, orientation_covariance=z9,
            angular_velocity=self.vec(gyro), angular_velocity_covariance=z9,
            linear_acceleration=self.vec(acc), linear_acceleration_covariance=z9)

    def camera_info(self, ns, k, d):
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                          width=0, do_rectify=False)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        kw = dict(zip(names, (np.asarray(d, float), np.asarray(k, float), np.eye(3).ravel(),
                              np.zeros(12)), strict=True))
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns), height=H, width=W, distortion_model="plumb_bob",
            binning_x=0, binning_y=0, roi=roi, **kw)

    def image(self, ns, rgb):
        h, w, _ = rgb.shape
        return self.T["sensor_msgs/msg/Image"](header=self.header(ns), height=h, width=w,
                                               encoding="rgb8", is_bigendian=0, step=w * 3,
                                               data=rgb.reshape(-1).copy())

    def mono_image(self, ns, gray):
        h, w = gray.shape
        return self.T["sensor_msgs/msg/Image"](header=self.header(ns), height=h, width=w,
                                               encoding="mono8", is_bigendian=0, step=w,
                                               data=gray.reshape(-1).copy())

    def compressed(self, ns, rgb):
        ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
        assert ok
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(ns), format="png",
                                                         data=png.reshape(-1))

    def twist(self, ns, lin, ang):
        tw = self.T["geometry_msgs/msg/Twist"](linear=self.vec(lin), angular=self.vec(ang))
        return self.T["geometry_msgs/msg/TwistStamped"](header=self.header(ns), twist=tw)

    def odometry(self, ns, lin, ang):
        tw = self.T["geometry_msgs/msg/Twist"](linear=self.vec(lin), angular=self.vec(ang))
        pose = self.pose_obj((0, 0, 0), (0, 0, 0, 1))
        return self.T["nav_msgs/msg/Odometry"](
            header=self.header(ns, "odom"), child_frame_id="body",
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                               covariance=np.zeros(36)),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](twist=tw,
                                                                 covariance=np.zeros(36)))

    def pose_obj(self, pos, q):
        T = self.T
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(pos[0]), y=float(pos[1]),
                                                  z=float(pos[2])),
            orientation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]),
                                                          z=float(q[2]), w=float(q[3])))

    def pose(self, ns, pos, q):
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(ns, "world"),
                                                       pose=self.pose_obj(pos, q))

    def detections(self, ns, boxes):
        T = self.T
        dets = []
        for (cx, cy, w, h), score in boxes:
            hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
                hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id="drone", score=score),
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=self.pose_obj((0, 0, 0), (0, 0, 0, 1)), covariance=np.zeros(36)))
            bbox = T["vision_msgs/msg/BoundingBox2D"](
                center=T["vision_msgs/msg/Pose2D"](
                    position=T["vision_msgs/msg/Point2D"](x=cx, y=cy), theta=0.0),
                size_x=w, size_y=h)
            dets.append(T["vision_msgs/msg/Detection2D"](header=self.header(ns), results=[hyp],
                                                         bbox=bbox, id=""))
        return T[VECTOR_GT](header=self.header(ns), detections=dets)


def write_bag(path, kind: str, messages):
    """Writes ``[(topic, msgtype, bag time ns, message)]`` as a ROS 1 bag (``kind="ros1"``) or
    a rosbag2 with the sqlite3 or MCAP storage; returns the path to open."""
    ros1 = kind == "ros1"
    store = _store(ros1)
    conns = {}
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
    with writer:
        for topic, msgtype, ns, msg in sorted(messages, key=lambda m: m[2]):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            raw = store.serialize_ros1(msg, msgtype) if ros1 else store.serialize_cdr(msg,
                                                                                     msgtype)
            writer.write(conns[topic], ns, raw)
    return path


def _random_events(rng, n, t0_ns, span_ns):
    t = np.sort(t0_ns + rng.integers(0, span_ns, n))
    return t, rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n)


K = (50.0, 0, 31.5, 0, 52.0, 23.5, 0, 0, 1)
D = (-0.1, 0.02, 0.001, -0.002, 0.0)


def _full_bag(tmp_path, kind, rng, pkg="dvs_msgs", n_msgs=12, per_msg=300):
    """A bag with every stream; returns (path, expected events (t_ns, x, y, p), expected)."""
    m = _Msgs(_store(kind == "ros1"), kind == "ros1")
    msgs, ev = [], []
    span = 10_000_000  # 10 ms per message
    for i in range(n_msgs):
        t, x, y, p = _random_events(rng, per_msg, T0_NS + i * span, span)
        ev.append((t, x, y, p))
        msgs.append(("/dvs/events", f"{pkg}/msg/EventArray", int(t[-1]),
                     m.event_array(pkg, int(t[-1]), t, x, y, p)))
    imu_t = T0_NS + np.arange(40) * 3_000_000 + 500
    gyro = rng.normal(size=(40, 3))
    acc = rng.normal(size=(40, 3)) + [0, 0, 9.81]
    for t, g, a in zip(imu_t, gyro, acc, strict=True):
        msgs.append(("/dvs/imu", "sensor_msgs/msg/Imu", int(t), m.imu(int(t), g, a)))
    msgs.append(("/dvs/camera_info", "sensor_msgs/msg/CameraInfo", T0_NS,
                 m.camera_info(T0_NS, K, D)))
    frames = rng.integers(0, 256, size=(4, H, W, 3), dtype=np.uint8)
    frame_t = T0_NS + np.arange(4) * 25_000_000 + 1000
    for i, (t, f) in enumerate(zip(frame_t, frames, strict=True)):
        msg = m.image(int(t), f) if i % 2 == 0 else m.compressed(int(t), f)
        topic = "/dvs/image_raw"
        if i % 2:
            # a second topic would be ambiguous; write compressed frames on a separate bag test
            msg = m.image(int(t), f)
        msgs.append((topic, "sensor_msgs/msg/Image", int(t), msg))
    tw_t = T0_NS + np.arange(10) * 10_000_000
    lin = rng.normal(size=(10, 3))
    ang = rng.normal(size=(10, 3))
    for t, a, b in zip(tw_t, lin, ang, strict=True):
        msgs.append(("/vel", "geometry_msgs/msg/TwistStamped", int(t), m.twist(int(t), a, b)))
    gt_t = T0_NS + np.arange(3) * 30_000_000
    boxes = [[((10.0, 12.0, 4.0, 6.0), 0.3), ((20.0, 22.0, 8.0, 10.0), 0.9)],
             [((30.0, 20.0, 6.0, 6.0), 0.5)], []]
    for t, b in zip(gt_t, boxes, strict=True):
        msgs.append(("/detections", VECTOR_GT, int(t), m.detections(int(t), b)))
    suffix = {"ros1": "b.bag", "sqlite3": "b2", "mcap": "b3"}[kind]
    path = write_bag(tmp_path / suffix, kind, msgs)
    expected = dict(events=[np.concatenate(a) for a in zip(*ev, strict=True)], imu_t=imu_t,
                    gyro=gyro, acc=acc, frames=frames, frame_t=frame_t, tw_t=tw_t, lin=lin,
                    ang=ang, gt_t=gt_t)
    return path, expected


def _us(t_ns, origin_ns):
    return (np.asarray(t_ns, dtype=np.int64) - origin_ns) // 1000


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_full_bag_reads_field_by_field(tmp_path, kind):
    rng = np.random.default_rng(1)
    path, exp = _full_bag(tmp_path, kind, rng)
    if kind == "mcap":
        path = next(path.glob("*.mcap"))  # a bare .mcap file opens too
    with rb.read_rosbag(path) as rec:
        origin = int(rec.provenance["ros_time_origin_ns"])
        assert origin == T0_NS - T0_NS % 1000
        assert rec.sensor_size == (W, H)
        t, x, y, p = exp["events"]
        ev = rec.events.read_all()
        assert rec.num_events == t.size
        np.testing.assert_array_equal(ev["t"], _us(t, origin))
        np.testing.assert_array_equal(ev["x"], x)
        np.testing.assert_array_equal(ev["y"], y)
        np.testing.assert_array_equal(ev["p"], p)
        np.testing.assert_array_equal(rec.imu.t_us, _us(exp["imu_t"], origin))
        np.testing.assert_allclose(rec.imu.gyro, exp["gyro"])
        np.testing.assert_allclose(rec.imu.accel, exp["acc"])
        k = rec.intrinsics
        assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (50.0, 52.0, 31.5, 23.5, W, H)
        assert k.distortion == D
        assert rec.provenance["distortion_model"] == "plumb_bob"
        np.testing.assert_array_equal(rec.frames.t_us, _us(exp["frame_t"], origin))
        for i in range(4):
            np.testing.assert_array_equal(rec.frames.values[i], exp["frames"][i])
        np.testing.assert_array_equal(rec.linear_velocity.t_us, _us(exp["tw_t"], origin))
        np.testing.assert_allclose(rec.linear_velocity.values, exp["lin"])
        gt = rec.ground_truth
        np.testing.assert_array_equal(gt.t_us, _us(exp["gt_t"], origin))
        np.testing.assert_allclose(gt.box[0], [16.0, 17.0, 8.0, 10.0])  # the 0.9 detection
        np.testing.assert_allclose(gt.center[1], [30.0, 20.0])
        assert list(gt.visible) == [True, True, False]
        assert rec.provenance["topic_events"] == "/dvs/events"


@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_streaming_windows_equal_the_whole_read(tmp_path, kind):
    rng = np.random.default_rng(2)
    m = _Msgs(_store(kind == "ros1"), kind == "ros1")
    msgs, all_t = [], []
    # overlapping messages, stamped at their last event, written out of event order
    for i in range(30):
        t, x, y, p = _random_events(rng, 200, T0_NS + i * 2_000_000, 5_000_000)
        all_t.append(t)
        msgs.append(("/ev", "prophesee_event_msgs/msg/EventArray", T0_NS + (i * 7919 % 30) * 10,
                     m.event_array("prophesee_event_msgs", int(t[-1]), t, x, y, p)))
    path = write_bag(tmp_path / ("s.bag" if kind == "ros1" else "s2"), kind, msgs)
    with rb.read_rosbag(path, block_events=500) as rec:
        whole = rec.events.read_all()
        assert whole.size == 6000
        assert np.all(np.diff(whole["t"]) >= 0)
        src = rec.events
        a, b = src.t_first_us, src.t_last_us + 1
        edges = np.linspace(a, b, 17).astype(np.int64)
        parts = [src.read_time(int(u), int(v)) for u, v in zip(edges[:-1], edges[1:],
                                                               strict=True)]
        joined = np.concatenate(parts)
        np.testing.assert_array_equal(joined["t"], whole["t"])
        np.testing.assert_array_equal(np.sort(joined, order=["t", "x", "y", "p"]),
                                      np.sort(whole, order=["t", "x", "y", "p"]))
        streamed = list(src.iter_epochs(1000))
        ref = list(iter_epochs(whole, 1000))
        assert len(streamed) == len(ref)
        for e1, e2 in zip(streamed, ref, strict=True):
            assert (e1.index, e1.t_start_us, e1.t_end_us) == (e2.index, e2.t_start_us,
                                                              e2.t_end_us)
            np.testing.assert_array_equal(np.sort(e1.events, order=["t", "x", "y", "p"]),
                                          np.sort(e2.events, order=["t", "x", "y", "p"]))


def _evt3_stream(t_us, x, y, p) -> bytes:
    """A hand-built EVT 3.0 stream (format spec): TIME_HIGH/TIME_LOW, ADDR_Y, ADDR_X per event,
    with one VECT_BASE_X + VECT_12 group."""
    words = []
    last_high = last_low = last_y = None
    for t, a, b, c in zip(t_us, x, y, p, strict=True):
        high, low = (int(t) >> 12) & 0xFFF, int(t) & 0xFFF
        if high != last_high:
            words.append(0x8000 | high)
            last_high = None
        if high != last_high or low != last_low:
            words.append(0x6000 | low)
        last_high, last_low = high, low
        if b != last_y:
            words.append(0x0000 | int(b))
            last_y = b
        words.append(0x2000 | (int(c) << 11) | int(a))
    return np.asarray(words, dtype="<u2").tobytes()


def test_evt3_decoder_matches_hand_built_stream_and_rollover():
    rng = np.random.default_rng(3)
    n = 2000
    t = np.sort(rng.integers(0, 40_000_000, n))  # crosses two 24-bit (16.7 s) rollovers
    x, y, p = rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n)
    data = _evt3_stream(t, x, y, p)
    state = rb.evt3_initial_state()
    half = (len(data) // 4) * 2
    a = rb.decode_evt3(data[:half], state, (W, H))
    b = rb.decode_evt3(data[half:], state, (W, H))  # resumes across the split
    got = [np.concatenate(f) for f in zip(a, b, strict=True)]
    np.testing.assert_array_equal(got[0], t)
    np.testing.assert_array_equal(got[1], x)
    np.testing.assert_array_equal(got[2], y)
    np.testing.assert_array_equal(got[3], p)
    # a vector group: base x 5 polarity 1, bits 0, 3, 11
    words = np.array([0x8001, 0x6002, 0x0007, 0x3000 | (1 << 11) | 5, 0x4000 | 0x809],
                     dtype="<u2")
    t2, x2, y2, p2 = rb.decode_evt3(words.tobytes(), rb.evt3_initial_state(), (W, H))
    assert list(x2) == [5, 8, 16] and list(y2) == [7] * 3 and list(p2) == [1] * 3
    assert list(t2) == [(1 << 12) | 2] * 3
    with pytest.raises(ValueError, match="unknown type"):
        rb.decode_evt3(np.array([0x8001, 0x6000, 0x9000], "<u2").tobytes(),
                       rb.evt3_initial_state(), (W, H))


def test_evt3_decoder_agrees_with_faery():
    faery = pytest.importorskip("faery", reason="faery is not installed (the cross-check)")
    from faery.extension import evt

    rng = np.random.default_rng(4)
    n = 5000
    ev = np.zeros(n, dtype=faery.events_stream.EVENTS_DTYPE)
    ev["t"] = np.sort(rng.integers(0, 20_000_000, n))
    ev["x"], ev["y"] = rng.integers(0, 640, n), rng.integers(0, 480, n)
    ev["on"] = rng.integers(0, 2, n).astype(bool)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "a.raw"
        with evt.Encoder(f, "evt3", False, (640, 480), True) as enc:
            enc.write({"events": ev})
        raw = f.read_bytes()
    body = raw[raw.index(b"\n", raw.index(b"% geometry")) + 1:]
    t, x, y, p = rb.decode_evt3(body, rb.evt3_initial_state(), (640, 480))
    np.testing.assert_array_equal(t, ev["t"].astype(np.int64))
    np.testing.assert_array_equal(x, ev["x"])
    np.testing.assert_array_equal(y, ev["y"])
    np.testing.assert_array_equal(p, ev["on"].astype(np.int8))


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_event_packets_evt3_libcaer_mono(tmp_path, kind):
    rng = np.random.default_rng(5)
    m = _Msgs(_store(kind == "ros1"), kind == "ros1")
    n = 3000
    t = np.sort(rng.integers(1000, 50_000, n))  # sensor µs
    x, y, p = rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n)
    stream = _evt3_stream(t, x, y, p)
    cuts = [0, 1000, 2200, 4000, len(stream) // 2 * 2]
    cuts = sorted({c - c % 2 for c in cuts})
    stamp0 = T0_NS + 5_000_000
    msgs = [("/evt3", rb.EVENT_PACKET, stamp0 + i, m.packet(stamp0 + i * 1000, "evt3",
                                                            stream[a:b]))
            for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:], strict=True))]
    path = write_bag(tmp_path / ("e.bag" if kind == "ros1" else "e2"), kind, msgs)
    with rb.read_rosbag(path) as rec:
        ev = rec.events.read_all()
        assert rec.provenance["event_encoding"] == "evt3"
        origin = int(rec.provenance["ros_time_origin_ns"])
        # the first event lands on the first packet's stamp
        np.testing.assert_array_equal(ev["t"], _us((t - t[0]) * 1000 + stamp0, origin))
        np.testing.assert_array_equal(ev["x"], x)
        np.testing.assert_array_equal(ev["p"], p)
        mid = int(ev["t"][n // 2])
        parts = np.concatenate([rec.events.read_time(ev["t"][0], mid),
                                rec.events.read_time(mid, ev["t"][-1] + 1)])
        np.testing.assert_array_equal(parts, ev)
    # libcaer: u32 data (x << 17 | y << 2 | p << 1 | valid), i32 µs; time_base ns
    d = (x.astype(np.uint32) << 17) | (y.astype(np.uint32) << 2) | \
        (p.astype(np.uint32) << 1) | 1
    rec_caer = np.zeros(n, dtype=[("d", "<u4"), ("ts", "<i4")])
    rec_caer["d"], rec_caer["ts"] = d, t
    mono = (p.astype(np.uint64) << np.uint64(63)) | (y.astype(np.uint64) << np.uint64(48)) | \
        (x.astype(np.uint64) << np.uint64(32)) | (t * 1000).astype(np.uint64)
    msgs = [("/caer", rb.EVENT_PACKET, T0_NS, m.packet(T0_NS, "libcaer", rec_caer.tobytes(),
                                                       time_base=T0_NS)),
            ("/mono", rb.EVENT_PACKET, T0_NS, m.packet(T0_NS, "mono", mono.tobytes()))]
    path = write_bag(tmp_path / ("c.bag" if kind == "ros1" else "c2"), kind, msgs)
    for topic in ("/caer", "/mono"):
        with rb.read_rosbag(path, topics={"events": topic}) as rec:
            ev = rec.events.read_all()
            origin = int(rec.provenance["ros_time_origin_ns"])
            np.testing.assert_array_equal(ev["t"], _us(T0_NS + t * 1000, origin))
            np.testing.assert_array_equal(ev["x"], x)
            np.testing.assert_array_equal(ev["y"], y)
            np.testing.assert_array_equal(ev["p"], p)


@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_compressed_frames_odometry_and_pose_velocity(tmp_path, kind):
    rng = np.random.default_rng(6)
    m = _Msgs(_store(kind == "ros1"), kind == "ros1")
    t, x, y, p = _random_events(rng, 100, T0_NS, 50_000_000)
    msgs = [("/cam/events", rb.DVS_EVENT_ARRAY, T0_NS, m.event_array("dvs_msgs", T0_NS, t, x, y,
                                                                     p))]
    frames = rng.integers(0, 256, size=(3, 20, 30, 3), dtype=np.uint8)
    for i, f in enumerate(frames):
        ns = T0_NS + i * 10_000_000
        msgs.append(("/cam/compressed", "sensor_msgs/msg/CompressedImage", ns,
                     m.compressed(ns, f)))
        msgs.append(("/cam/mono", "sensor_msgs/msg/Image", ns, m.mono_image(ns, f[:, :, 0])))
    lin, ang = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    for i in range(5):
        ns = T0_NS + i * 1_000_000
        msgs.append(("/odom", "nav_msgs/msg/Odometry", ns, m.odometry(ns, lin[i], ang[i])))
    # poses: constant body-frame velocity (1, 0, 0) m/s while yawing at 0.5 rad/s about z
    for i in range(6):
        ns = T0_NS + i * 100_000_000
        yaw = 0.5 * i * 0.1
        pos = (np.sin(yaw) / 0.5, (1 - np.cos(yaw)) / 0.5, 0.0)
        msgs.append(("/pose", "geometry_msgs/msg/PoseStamped", ns,
                     m.pose(ns, pos, (0, 0, np.sin(yaw / 2), np.cos(yaw / 2)))))
    path = write_bag(tmp_path / ("f.bag" if kind == "ros1" else "f2"), kind, msgs)
    with pytest.raises(ValueError, match="several frames topics"):
        rb.read_rosbag(path, sensor_size=(W, H))
    with rb.read_rosbag(path, sensor_size=(W, H),
                        topics={"frames": "/cam/compressed"}) as rec:
        for i in range(3):
            np.testing.assert_array_equal(rec.frames.values[i], frames[i])
        np.testing.assert_allclose(rec.linear_velocity.values, lin)
        np.testing.assert_allclose(rec.imu.gyro, ang)  # no IMU topic: the twist's angular rate
        assert rec.provenance["velocity_frame"] == "body"
    with rb.read_rosbag(path, sensor_size=(W, H),
                        topics={"frames": "/cam/mono", "twist": "/pose"}) as rec:
        np.testing.assert_array_equal(rec.frames.values[1], np.repeat(frames[1][:, :, :1], 3, 2))
        v = rec.linear_velocity.values
        np.testing.assert_allclose(v[:, 0], np.sinc(0.05 / np.pi / 2) * 0 + v[0, 0])
        assert len(rec.linear_velocity) == 5
        # chord of an arc: |v| = 2 sin(θ/2)/(ωΔt) ≈ 1, rotated by θ/2 in the body frame
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 2 * np.sin(0.025) / 0.05,
                                   rtol=1e-9)
        np.testing.assert_allclose(rec.imu.gyro, [[0, 0, 0.5]] * 5, atol=1e-9)


def test_topic_selection_errors_and_listing(tmp_path):
    rng = np.random.default_rng(7)
    m = _Msgs(_store(True), True)
    t, x, y, p = _random_events(rng, 10, T0_NS, 1_000_000)
    msgs = [(f"/{side}/events", rb.DVS_EVENT_ARRAY, T0_NS,
             m.event_array("dvs_msgs", T0_NS, t, x, y, p)) for side in ("left", "right")]
    path = write_bag(tmp_path / "two.bag", "ros1", msgs)
    assert rb.list_bag_topics(path) == [("/left/events", rb.DVS_EVENT_ARRAY, 1),
                                        ("/right/events", rb.DVS_EVENT_ARRAY, 1)]
    with pytest.raises(ValueError, match=r"several events topics: \['/left/events', "):
        rb.read_rosbag(path)
    with pytest.raises(ValueError, match=r"no topic '/dvs/events'.*/left/events"):
        rb.read_rosbag(path, topics={"events": "/dvs/events"})
    with pytest.raises(ValueError, match="unknown topics key"):
        rb.read_rosbag(path, topics={"event": "/left/events"})
    with rb.read_rosbag(path, topics={"events": "/right/events"}) as rec:
        assert rec.num_events == 10


def _damage_message(exc: pytest.ExceptionInfo, path) -> None:
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg


@pytest.mark.parametrize("kind", ["ros1", "mcap", "sqlite3"])
def test_damaged_bags_give_one_line_errors(tmp_path, kind):
    rng = np.random.default_rng(8)
    path, _ = _full_bag(tmp_path, kind, rng, n_msgs=4, per_msg=50)
    if kind == "ros1":
        files = [path]
    else:
        files = [next(path.glob("*.mcap" if kind == "mcap" else "*.db3"))]
    data = files[0].read_bytes()
    cases = {
        "truncated": data[: len(data) // 2],
        "garbage": rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(),
        "header_only": data[:13],
    }
    mangled = bytearray(data)
    i = len(data) // 3
    mangled[i:i + 64] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
    cases["mangled"] = bytes(mangled)
    suffix = files[0].suffix
    for name, blob in cases.items():
        bad = tmp_path / f"bad_{kind}_{name}{suffix}"
        bad.write_bytes(blob)
        try:
            with rb.read_rosbag(bad) as rec:
                rec.events.read_all()
                if rec.frames is not None:
                    rec.frames.values[0]
        except ValueError as exc:
            msg = str(exc)
            assert "\n" not in msg and str(bad) in msg, msg
        else:
            # mangled bytes may land in payload nothing checks (pixel data); the rest must fail
            assert name == "mangled", f"{name} {kind} bag read without an error"
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty file") as exc:
        rb.read_rosbag(empty)
    _damage_message(exc, empty)
    with pytest.raises(ValueError, match="not a readable ROS bag") as exc:
        rb.list_bag_topics(tmp_path / f"bad_{kind}_garbage{suffix}")


def test_sensor_size_from_camera_info_and_missing(tmp_path):
    rng = np.random.default_rng(9)
    m = _Msgs(_store(False), False)
    t, x, y, p = _random_events(rng, 20, T0_NS, 1_000_000)
    ev = ("/dvs/events", rb.DVS_EVENT_ARRAY, T0_NS,
          m.event_array("dvs_msgs", T0_NS, t, x, y, p, width=0, height=0))
    path = write_bag(tmp_path / "nosize", "sqlite3", [ev])
    with pytest.raises(ValueError, match="pass sensor_size"):
        rb.read_rosbag(path)
    path = write_bag(tmp_path / "ci", "sqlite3",
                     [ev, ("/dvs/camera_info", "sensor_msgs/msg/CameraInfo", T0_NS,
                           m.camera_info(T0_NS, K, D))])
    with rb.read_rosbag(path) as rec:
        assert rec.sensor_size == (W, H) and rec.intrinsics.fx == 50.0
    with pytest.raises(ValueError, match="outside the sensor"):
        rb.read_rosbag(path, sensor_size=(8, 8))


def test_velocity_from_poses_pure_translation():
    t = np.array([0, 1_000_000_000, 2_000_000_000])
    pos = np.array([[0, 0, 0], [1, 2, 3], [2, 4, 6]], float)
    q = np.array([[0, 0, 0, 1]] * 3, float)
    tm, v, w = rb.velocity_from_poses(t, pos, q)
    np.testing.assert_array_equal(tm, [500_000_000, 1_500_000_000])
    np.testing.assert_allclose(v, [[1, 2, 3]] * 2)
    np.testing.assert_allclose(w, 0, atol=1e-12)


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_a_bag_converted_to_the_projects_hdf5_reads_back_the_same(tmp_path, kind):
    """``spikefuse convert`` of a bag: every stream of the HDF5 file equals the bag's."""
    from spikefuse.cli import main
    from spikefuse.events.hdf5 import read_hdf5

    path, _ = _full_bag(tmp_path, kind, np.random.default_rng(3))
    out = tmp_path / "bag.h5"
    assert main(["--quiet", "convert", str(path), str(out)]) == 0
    with rb.read_rosbag(path) as bag, read_hdf5(out) as h5:
        assert h5.sensor_size == bag.sensor_size
        np.testing.assert_array_equal(h5.events.read_all(), bag.events.read_all())
        np.testing.assert_array_equal(h5.imu.t_us, bag.imu.t_us)
        np.testing.assert_array_equal(h5.imu.gyro, bag.imu.gyro)
        np.testing.assert_array_equal(h5.imu.accel, bag.imu.accel)
        assert h5.intrinsics == bag.intrinsics
        np.testing.assert_array_equal(h5.frames.t_us, bag.frames.t_us)
        np.testing.assert_array_equal(np.asarray(h5.frames.values[:]), bag.frames.values[:])
        np.testing.assert_array_equal(h5.linear_velocity.values[:], bag.linear_velocity.values)
        np.testing.assert_array_equal(h5.ground_truth.box, bag.ground_truth.box)
        np.testing.assert_array_equal(h5.ground_truth.visible, bag.ground_truth.visible)
