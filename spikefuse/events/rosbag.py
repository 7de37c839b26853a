"""ROS 1 and ROS 2 bags (``.bag``; rosbag2 folders, ``.db3``, ``.mcap``) through ``rosbags``.

Install the optional dependency with ``pip install spikefuse[ros]`` (rosbags, pure Python; no ROS
install). It is imported only when a function here runs.

**Messages read** (found by type, or chosen with ``topics={kind: topic}``; see
:data:`TOPIC_KINDS`):

- events: ``dvs_msgs/EventArray`` (RPG, EED, MVSEC), ``prophesee_event_msgs/EventArray`` and
  ``event_camera_msgs/EventPacket`` (today's ``metavision_driver``/``libcaer_driver``) with the
  encodings ``evt3``, ``libcaer`` and ``mono`` (``libcaer_cmp`` is not decoded: a ValueError
  says so). The three packages are registered from their ``.msg`` definitions
  (:func:`event_message_types`), so bags without embedded definitions read too;
- ``sensor_msgs/Imu``: gyro (rad/s) and accelerometer (m/s²), at ``header.stamp``;
- ``sensor_msgs/CameraInfo``: pinhole intrinsics and distortion (``D`` in OpenCV order for
  ``plumb_bob``/``rational_polynomial``; the model name goes to ``provenance``). Used when its
  size is the event sensor's;
- ``sensor_msgs/Image`` (``mono8/16``, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``8UC1/3``,
  Bayer) and ``sensor_msgs/CompressedImage`` (JPEG/PNG through OpenCV): frames as RGB uint8,
  sample-and-hold, decoded lazily from the bag (:class:`BagFrames`);
- velocity, into ``Recording.linear_velocity`` (m/s) and — when the bag has no IMU topic — into
  ``Recording.imu`` as gyro (rad/s, ``accel=None``): ``geometry_msgs/TwistStamped`` (as
  stamped, in its ``header.frame_id``), ``nav_msgs/Odometry`` (``twist.twist``, in its
  ``child_frame_id``) or ``geometry_msgs/PoseStamped`` by finite differences between
  consecutive poses ``k, k+1``: ``v = R_kᵀ (p_{k+1} − p_k)/Δt`` and ``ω = log(R_kᵀ R_{k+1})/Δt``
  (both in the body frame of pose ``k``), stamped at the midpoint ``(t_k + t_{k+1})/2``; pairs
  with ``Δt ≤ 0`` are skipped. No extrinsic rotation to the camera's axes is applied
  (``provenance["velocity_frame"]`` names the frame);
- ground truth: ``vision_msgs/Detection2DArray`` (per message the highest-scoring detection's
  box; no detection = not visible), when the bag embeds vision_msgs' definition.

**Time.** ROS times (ns) become int64 µs relative to ``origin_ns`` = the earliest stamp of any
stream read, rounded down to a whole µs; ``provenance["ros_time_origin_ns"]`` keeps it (add it
back for absolute ROS time). Event times: each event's own ``ts`` (EventArray); for
``EventPacket``: ``libcaer`` ``time_base + t`` (host time), ``mono`` ``header.stamp + dt``,
``evt3`` the sensor's µs clock shifted so that the first decoded event of the first packet falls
on that packet's ``header.stamp`` (the evt3 ``time_base`` field is undefined).

**EVT 3.0 decoder.** EVT 3.0 is stateful across packets (time high with 24-bit rollovers, the
current row, the vector base), so reading a window from the middle of a bag needs the decoder
state at that packet. The PyPI ``evt3`` decoder (and faery's, which reads files only) decodes a
whole stream correctly but exposes no state to checkpoint, so this module has its own small
compiled decoder (:func:`decode_evt3`, mirroring event_camera_codecs), whose state is saved per
message in the index; the tests check it against a hand-built stream from the format spec and
against faery's encoder/decoder.

**Streaming.** :class:`RosbagEventSource` indexes the event messages once (one sequential pass:
per message its bag time, first and last event time, event count, and for ``evt3`` the decoder
state at its start). ``read_time(t0, t1)`` reads only the messages whose event span meets the
window, by bag-time range, and cuts the events at the window edges (one message's events may
straddle windows); events are sorted by time within a window, so overlapping messages are fine.
``iter_epochs`` reads consecutive windows of about ``block_events`` events. Slow streams (IMU,
velocity, camera info, labels) are read into memory; frames stay in the bag.

**Damaged bags** (truncated, garbage, broken index, undecodable message) give a
:class:`ValueError` of one line naming the file and the problem.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numba
import numpy as np

from spikefuse.events.epochs import Epoch, _check_epoch_us
from spikefuse.events.recording import CameraIntrinsics, GroundTruth, ImuData, Recording
from spikefuse.events.series import LazyFrames, SampleHoldSeries
from spikefuse.events.types import DEFAULT_EPOCH_US, EVENT_DTYPE, check_sensor_size, empty_events

DVS_EVENT_ARRAY = "dvs_msgs/msg/EventArray"
PROPHESEE_EVENT_ARRAY = "prophesee_event_msgs/msg/EventArray"
EVENT_PACKET = "event_camera_msgs/msg/EventPacket"
EVENT_TYPES = (DVS_EVENT_ARRAY, PROPHESEE_EVENT_ARRAY, EVENT_PACKET)

TOPIC_KINDS: dict[str, tuple[str, ...]] = {
    "events": EVENT_TYPES,
    "imu": ("sensor_msgs/msg/Imu",),
    "frames": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "twist": ("geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry",
              "geometry_msgs/msg/PoseStamped"),
    "ground_truth": ("vision_msgs/msg/Detection2DArray",),
}
"""The ``topics`` keys of :func:`read_rosbag` and the message types each accepts."""

ROS2_SUFFIXES = (".db3", ".mcap")
DEFAULT_BLOCK_EVENTS = 1 << 21
"""Events read and held at a time by :meth:`RosbagEventSource.iter_epochs`."""

_INSTALL_HINT = "reading ROS bags needs rosbags: pip install spikefuse[ros]"
_PASS = (KeyboardInterrupt, SystemExit, GeneratorExit, MemoryError)

# The .msg definitions of the event packages (ROS 1 syntax; rosbags maps ``time`` and
# ``std_msgs/Header`` for either ROS version).
_EVENT_MSG = """uint16 x
uint16 y
time ts
bool polarity
"""
_EVENT_ARRAY_MSG = """std_msgs/Header header
uint32 height
uint32 width
{pkg}/Event[] events
"""
_EVENT_PACKET_MSG = """std_msgs/Header header
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
"""


def _rosbags():
    try:
        import rosbags.highlevel  # noqa: F401
        import rosbags.typesys  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"{_INSTALL_HINT} ({exc})") from None
    import rosbags

    return rosbags


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:300]


def event_message_types() -> dict:
    """The rosbags type definitions of ``dvs_msgs``, ``prophesee_event_msgs`` and
    ``event_camera_msgs`` (from their ``.msg`` files), for ``Typestore.register``.

    Returns:
        A rosbags ``Typesdict``.
    """
    _rosbags()
    from rosbags.typesys import get_types_from_msg

    types: dict = {}
    for pkg in ("dvs_msgs", "prophesee_event_msgs"):
        types.update(get_types_from_msg(_EVENT_MSG, f"{pkg}/msg/Event"))
        types.update(get_types_from_msg(_EVENT_ARRAY_MSG.format(pkg=pkg), f"{pkg}/msg/EventArray"))
    types.update(get_types_from_msg(_EVENT_PACKET_MSG, EVENT_PACKET))
    return types


def make_typestore(ros1: bool):
    """A rosbags typestore (ROS 1 Noetic or the latest ROS 2) with the event types registered.

    Args:
        ros1: the ROS 1 store (``seq`` in ``Header``) rather than ROS 2's.
    """
    _rosbags()
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    store.register(event_message_types())
    return store


# ---------------------------------------------------------------------------------------------
# Opening


def is_rosbag_path(path: str | Path) -> bool:
    """Whether ``path`` looks like a bag: a ``.bag``, ``.db3`` or ``.mcap`` file, or a folder
    with a rosbag2 ``metadata.yaml``."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix.lower() in (".bag",) + ROS2_SUFFIXES


def _open(path: Path):
    """Opens the bag with rosbags' AnyReader; returns ``(reader, fallback typestore)``."""
    _rosbags()
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise ValueError(f"no such bag: {path}")
    if not is_rosbag_path(path):
        raise ValueError(f"{path}: not a ROS bag (expected .bag, .db3, .mcap or a rosbag2 "
                         "folder with metadata.yaml)")
    if path.is_file() and path.stat().st_size == 0:
        raise ValueError(f"{path}: empty file (0 bytes); not a ROS bag")
    ros1 = path.is_file() and path.suffix.lower() == ".bag"
    store = make_typestore(ros1)
    try:
        reader = AnyReader([path], default_typestore=store)
        reader.open()
    except _PASS:
        raise
    except BaseException as exc:
        raise ValueError(f"{path}: not a readable ROS bag ({_one_line(exc)})") from None
    return reader, store


def list_bag_topics(path: str | Path) -> list[tuple[str, str, int]]:
    """The bag's topics, for ``spikefuse inspect``.

    Args:
        path: ``.bag`` file, rosbag2 folder, ``.db3`` or ``.mcap`` file.

    Returns:
        ``[(topic, message type, message count)]`` sorted by topic; types as rosbags spells
        them (``sensor_msgs/msg/Imu``).

    Raises:
        ValueError: when the bag is missing or damaged.
    """
    path = Path(path)
    reader, _ = _open(path)
    try:
        return sorted((t, info.msgtype or "", int(info.msgcount))
                      for t, info in reader.topics.items())
    finally:
        reader.close()


class _Bag:
    """The open reader plus what every stream needs: deserialisation and ranged reads."""

    def __init__(self, path: Path):
        self.path = path
        self.reader, self.store = _open(path)
        self.ros1 = not self.reader.is2

    def close(self) -> None:
        if self.reader is not None:
            try:
                self.reader.close()
            finally:
                self.reader = None

    def deserialize(self, raw, msgtype: str):
        try:
            if msgtype in self.reader.typestore.fielddefs:
                return self.reader.typestore.deserialize_ros1(raw, msgtype) if self.ros1 else \
                    self.reader.typestore.deserialize_cdr(raw, msgtype)
            if self.ros1:
                return self.store.deserialize_ros1(raw, msgtype)
            return self.store.deserialize_cdr(raw, msgtype)
        except _PASS:
            raise
        except BaseException as exc:
            raise ValueError(f"{self.path}: cannot decode a {msgtype} message "
                             f"({_one_line(exc)})") from None

    def messages(self, conns, start=None, stop=None) -> Iterator[tuple[Any, int, Any]]:
        """``(connection, bag time ns, raw bytes)``; reader errors become ValueError."""
        if self.reader is None:
            raise ValueError(f"{self.path}: the recording is closed")
        gen = self.reader.messages(connections=conns, start=start, stop=stop)
        while True:
            try:
                item = next(gen)
            except StopIteration:
                return
            except _PASS:
                raise
            except BaseException as exc:
                raise ValueError(f"{self.path}: damaged bag ({_one_line(exc)})") from None
            yield item

    def fetch(self, conns, log_ns: np.ndarray, ordinal: np.ndarray, k0: int, k1: int):
        """Messages ``k0 … k1−1`` of the stream whose index is ``(log_ns, ordinal)``; yields
        ``(k, connection, raw)``."""
        if k1 <= k0:
            return
        skip = int(ordinal[k0])
        k = k0
        for conn, _t, raw in self.messages(conns, int(log_ns[k0]), int(log_ns[k1 - 1]) + 1):
            if skip:
                skip -= 1
                continue
            yield k, conn, raw
            k += 1
            if k >= k1:
                return
        raise ValueError(f"{self.path}: the bag returned fewer messages than it indexed "
                         f"(message {k} of the stream is missing)")


def _stamp_ns(msg) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _ordinals(log_ns: np.ndarray) -> np.ndarray:
    """For each message, how many earlier messages share its bag time."""
    n = log_ns.size
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    new = np.r_[True, log_ns[1:] != log_ns[:-1]]
    starts = np.maximum.accumulate(np.where(new, np.arange(n), 0))
    return np.arange(n) - starts


# ---------------------------------------------------------------------------------------------
# Event decoders


@numba.njit(cache=True, nogil=True)
def _decode_event_array(buf, pos, n, cdr, base, t, x, y, p):  # pragma: no cover - jitted
    """Decodes ``n`` dvs/prophesee events (x u16, y u16, sec i32/u32, nsec u32, polarity u8)
    at ``pos``: packed (ROS 1) or CDR-aligned relative to ``base``. Returns the end position,
    or −1 when the buffer is too short."""
    size = buf.shape[0]
    for i in range(n):
        if cdr:
            pos += (-(pos - base)) % 2
        if pos + 4 > size:
            return -1
        x[i] = buf[pos] | (buf[pos + 1] << 8)
        y[i] = buf[pos + 2] | (buf[pos + 3] << 8)
        pos += 4
        if cdr:
            pos += (-(pos - base)) % 4
        if pos + 9 > size:
            return -1
        sec = np.int64(buf[pos]) | (np.int64(buf[pos + 1]) << 8) | \
            (np.int64(buf[pos + 2]) << 16) | (np.int64(buf[pos + 3]) << 24)
        nsec = np.int64(buf[pos + 4]) | (np.int64(buf[pos + 5]) << 8) | \
            (np.int64(buf[pos + 6]) << 16) | (np.int64(buf[pos + 7]) << 24)
        if cdr and sec >= 2**31:
            sec -= 2**32  # builtin_interfaces/Time.sec is int32
        t[i] = sec * 1_000_000_000 + nsec
        p[i] = 1 if buf[pos + 8] else 0
        pos += 9
    return pos


def _fast_event_array(raw, ros1: bool):
    """Parses an EventArray's bytes directly: ``(t_ns, x, y, p, width, height)``, or ``None``
    when the layout is not the expected one (big-endian CDR, short buffer)."""
    buf = np.frombuffer(raw, dtype=np.uint8)
    try:
        if ros1:
            base, pos = 0, 12
            (slen,) = struct.unpack_from("<I", buf, pos)
            pos += 4 + slen
            height, width, n = struct.unpack_from("<III", buf, pos)
            pos += 12
        else:
            if buf.size < 4 or buf[1] != 1:
                return None  # only little-endian CDR here
            base, pos = 4, 4 + 8
            (slen,) = struct.unpack_from("<I", buf, pos)
            pos += 4 + slen
            pos += (-(pos - base)) % 4
            height, width, n = struct.unpack_from("<III", buf, pos)
            pos += 12
    except struct.error:
        return None
    if n > buf.size:
        return None
    t = np.empty(n, np.int64)
    x = np.empty(n, np.uint16)
    y = np.empty(n, np.uint16)
    p = np.empty(n, np.int8)
    end = _decode_event_array(buf, pos, n, not ros1, base, t, x, y, p)
    if end < 0:
        return None
    return t, x, y, p, int(width), int(height)


def _slow_event_array(msg):
    ev = msg.events
    n = len(ev)
    t = np.fromiter((int(e.ts.sec) * 1_000_000_000 + int(e.ts.nanosec) for e in ev), np.int64, n)
    x = np.fromiter((e.x for e in ev), np.uint16, n)
    y = np.fromiter((e.y for e in ev), np.uint16, n)
    p = np.fromiter((1 if e.polarity else 0 for e in ev), np.int8, n)
    return t, x, y, p, int(msg.width), int(msg.height)


# EVT 3.0 decoder state (int64 array): time_high with rollovers (µs, low 12 bits zero), time_low,
# y, vector base x, vector polarity, saw TIME_HIGH, time valid
_EVT3_STATE = 7


def evt3_initial_state() -> np.ndarray:
    """A fresh EVT 3.0 decoder state for :func:`decode_evt3`."""
    return np.zeros(_EVT3_STATE, dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def _evt3(words, state, width, height, t, x, y, p, write):  # pragma: no cover - jitted
    th, tl, ey, bx, bp, saw_high, valid = (state[0], state[1], state[2], state[3], state[4],
                                           state[5], state[6])
    n = 0
    for i in range(words.shape[0]):
        w = np.int64(words[i])
        code = w >> 12
        if code == 0x8:  # TIME_HIGH
            v = w & 0xFFF
            last = (th >> 12) & 0xFFF
            if v < last and last - v > 10:
                th += 1 << 24
            th = (th & ~np.int64((1 << 24) - 1)) | (v << 12)
            saw_high = 1
        elif code == 0x6:  # TIME_LOW
            tl = w & 0xFFF
            if saw_high:
                valid = 1
        elif not valid:
            if code in (0x1, 0x9, 0xB, 0xC, 0xD):
                return -(i + 1)
            continue
        elif code == 0x0:  # ADDR_Y
            ey = w & 0x7FF
        elif code == 0x2:  # ADDR_X: one event
            ex = w & 0x7FF
            if ex < width and ey < height:
                if write:
                    t[n] = th | tl
                    x[n] = ex
                    y[n] = ey
                    p[n] = (w >> 11) & 1
                n += 1
        elif code == 0x3:  # VECT_BASE_X
            bx = w & 0x7FF
            bp = (w >> 11) & 1
        elif code == 0x4 or code == 0x5:  # VECT_12 / VECT_8
            nbits = 12 if code == 0x4 else 8
            for b in range(nbits):
                if (w >> b) & 1:
                    ex = bx + b
                    if ex < width and ey < height:
                        if write:
                            t[n] = th | tl
                            x[n] = ex
                            y[n] = ey
                            p[n] = bp
                        n += 1
            bx += nbits
        elif code in (0x1, 0x9, 0xB, 0xC, 0xD):
            return -(i + 1)
        # 0x7 CONTINUED_4, 0xA EXT_TRIGGER, 0xE OTHERS, 0xF CONTINUED_12: skipped
    if write:
        state[0], state[1], state[2], state[3], state[4], state[5], state[6] = (
            th, tl, ey, bx, bp, saw_high, valid)
    return n


def decode_evt3(data, state: np.ndarray, sensor_size: tuple[int, int]):
    """Decodes an EVT 3.0 byte stream (Prophesee's 16-bit words, little-endian), resumably.

    Mirrors event_camera_codecs' decoder: words before the first TIME_HIGH + TIME_LOW pair are
    skipped, a TIME_HIGH more than 10 steps below the previous one counts a 24-bit rollover,
    events outside the sensor are dropped, triggers and OTHERS words are ignored.

    Args:
        data: bytes (even length) or a uint8/uint16 array.
        state: decoder state from :func:`evt3_initial_state`, updated in place (copy it to keep
            a checkpoint).
        sensor_size: ``(W, H)`` px.

    Returns:
        ``(t_us, x, y, p)``: sensor times (µs, int64, rollovers unrolled), uint16 columns/rows,
        int8 polarity.

    Raises:
        ValueError: on an odd byte count or a word of an unknown type (damaged data).
    """
    words = np.frombuffer(data, dtype="<u2") if not isinstance(data, np.ndarray) or \
        data.dtype != np.uint16 else data
    if isinstance(data, np.ndarray) and data.dtype == np.uint8:
        if data.size % 2:
            raise ValueError(f"EVT 3.0 data of {data.size} bytes is not a whole number of words")
        words = data.view("<u2")
    width, height = sensor_size
    z16 = np.empty(0, np.uint16)
    n = _evt3(words, state.copy(), width, height, np.empty(0, np.int64), z16, z16,
              np.empty(0, np.int8), False)
    if n < 0:
        w = int(words[-n - 1])
        raise ValueError(f"EVT 3.0 word {-n - 1} (0x{w:04x}) has unknown type 0x{w >> 12:x}")
    t = np.empty(n, np.int64)
    x = np.empty(n, np.uint16)
    y = np.empty(n, np.uint16)
    p = np.empty(n, np.int8)
    _evt3(words, state, width, height, t, x, y, p, True)
    return t, x, y, p


def _decode_libcaer(data: np.ndarray, time_base: int, bigendian: bool):
    if data.size % 8:
        raise ValueError(f"libcaer packet of {data.size} bytes is not a whole number of events")
    e = "<>"[bool(bigendian)]
    rec = data.view(np.dtype([("d", e + "u4"), ("ts", e + "i4")]))
    d = rec["d"].astype(np.int64)
    ts = rec["ts"].astype(np.int64)
    wraps = np.concatenate([[0], np.cumsum(ts[1:] < ts[:-1])]) if ts.size else ts
    t = int(time_base) + (ts + wraps * (1 << 31)) * 1000
    return (t, ((d >> 17) & 0x7FFF).astype(np.uint16), ((d >> 2) & 0x7FFF).astype(np.uint16),
            ((d >> 1) & 1).astype(np.int8))


def _decode_mono(data: np.ndarray, stamp_ns: int, bigendian: bool):
    if data.size % 8:
        raise ValueError(f"mono packet of {data.size} bytes is not a whole number of events")
    w = data.view(("<>"[bool(bigendian)]) + "u8").astype(np.uint64)
    t = int(stamp_ns) + (w & np.uint64(0xFFFFFFFF)).astype(np.int64)
    return (t, ((w >> np.uint64(32)) & np.uint64(0xFFFF)).astype(np.uint16),
            ((w >> np.uint64(48)) & np.uint64(0x7FFF)).astype(np.uint16),
            (w >> np.uint64(63)).astype(np.int8))


class _EventDecoder:
    """Turns one event message into ``(t_ns, x, y, p)``; remembers per-stream facts (sensor
    size, fast-path check, the evt3 time offset)."""

    def __init__(self, bag: _Bag, msgtype: str, sensor_size):
        self.bag, self.msgtype = bag, msgtype
        self.sensor_size = sensor_size  # (W, H) or None until known
        self.fast: bool | None = None  # EventArray fast path verified on the first message
        self.encoding: str | None = None
        self.evt3_offset_ns: int | None = None
        self.width = self.height = 0

    def decode(self, raw, state: np.ndarray | None, log_ns: int):
        bag = self.bag
        if self.msgtype != EVENT_PACKET:
            if self.fast is not False:
                out = _fast_event_array(raw, bag.ros1)
                if self.fast is None:
                    slow = _slow_event_array(bag.deserialize(raw, self.msgtype))
                    self.fast = out is not None and all(
                        np.array_equal(a, b) for a, b in zip(out[:4], slow[:4], strict=True))
                    out = slow
                elif out is None:
                    out = _slow_event_array(bag.deserialize(raw, self.msgtype))
            else:
                out = _slow_event_array(bag.deserialize(raw, self.msgtype))
            self.width, self.height = out[4], out[5]
            return out[:4]
        msg = bag.deserialize(raw, self.msgtype)
        self.width, self.height = int(msg.width), int(msg.height)
        enc = str(msg.encoding)
        if self.encoding is None:
            self.encoding = enc
        elif enc != self.encoding:
            raise ValueError(f"{bag.path}: EventPacket encoding changes from {self.encoding!r} "
                             f"to {enc!r}")
        data = np.asarray(msg.events, dtype=np.uint8)
        try:
            if enc == "evt3":
                size = self.sensor_size or (msg.width or 65535, msg.height or 65535)
                t, x, y, p = decode_evt3(data, state, size)
                if self.evt3_offset_ns is None and t.size:
                    self.evt3_offset_ns = _stamp_ns(msg) - int(t[0]) * 1000
                return t * 1000 + (self.evt3_offset_ns or 0), x, y, p
            if enc == "libcaer":
                return _decode_libcaer(data, int(msg.time_base), bool(msg.is_bigendian))
            if enc == "mono":
                return _decode_mono(data, _stamp_ns(msg), bool(msg.is_bigendian))
        except ValueError as exc:
            raise ValueError(f"{bag.path}: damaged {enc} EventPacket at bag time {log_ns} ns "
                             f"({exc})") from None
        raise ValueError(f"{bag.path}: EventPacket encoding {enc!r} is not supported (supported: "
                         "evt3, libcaer, mono)")


# ---------------------------------------------------------------------------------------------
# The event source


def iter_epochs_in_windows(source, count_before: Callable[[int], int], epoch_us: int,
                           t_start_us: int | None, t_end_us: int | None,
                           block_events: int) -> Iterator[Epoch]:
    """Epochs of an event source read as consecutive ``read_time`` windows of about
    ``block_events`` events (bounded memory); the same epochs as
    :func:`spikefuse.events.epochs.iter_epochs` on the whole array.

    Args:
        source: anything with ``read_time(t0_us, t1_us)``, ``t_first_us``, ``t_last_us``.
        count_before: an estimate (non-decreasing) of the number of events before a time (µs),
            used to size the windows.
        epoch_us: epoch duration (µs).
        t_start_us: start of epoch 0 (µs); the first event's time when ``None``.
        t_end_us: last µs covered (inclusive); the last event's time when ``None``.
        block_events: target events per window.

    Yields:
        :class:`~spikefuse.events.epochs.Epoch` tuples (events are views into the window).
    """
    epoch_us = _check_epoch_us(epoch_us)
    if t_start_us is None or t_end_us is None:
        if source.t_first_us is None:
            return
        t_start_us = source.t_first_us if t_start_us is None else t_start_us
        t_end_us = source.t_last_us if t_end_us is None else t_end_us
    t_start_us, t_end_us = int(t_start_us), int(t_end_us)
    if t_end_us < t_start_us:
        return
    n_epochs = (t_end_us - t_start_us) // epoch_us + 1
    k = 0
    while k < n_epochs:
        c0 = count_before(t_start_us + k * epoch_us)
        lo, hi = k + 1, n_epochs
        while lo < hi:  # the most epochs whose events fit in a block (at least one)
            mid = (lo + hi + 1) // 2
            if count_before(t_start_us + mid * epoch_us) - c0 <= block_events:
                lo = mid
            else:
                hi = mid - 1
        b = lo
        edges = t_start_us + epoch_us * np.arange(k, b + 1, dtype=np.int64)
        events = source.read_time(int(edges[0]), int(edges[-1]))
        idx = np.searchsorted(events["t"], edges, side="left")
        for j in range(b - k):
            yield Epoch(k + j, int(edges[j]), int(edges[j + 1]), events[idx[j]:idx[j + 1]])
        k = b


class RosbagEventSource:
    """Events of one bag topic, read by time windows: an
    :class:`~spikefuse.events.recording.EventSource`. Made by :func:`read_rosbag`.

    Attributes:
        num_events, t_first_us, t_last_us: from the index (µs relative to ``origin_ns``).
        topic, msgtype: the event topic and its message type.
        sensor_size: ``(W, H)`` px.
        origin_ns: the ROS time (ns) of ``t = 0``.
    """

    def __init__(self, bag: _Bag, conns, decoder: _EventDecoder, index: dict, origin_ns: int,
                 sensor_size: tuple[int, int], block_events: int = DEFAULT_BLOCK_EVENTS):
        self._bag, self._conns, self._decoder = bag, conns, decoder
        self.topic = conns[0].topic
        self.msgtype = decoder.msgtype
        self.sensor_size = sensor_size
        self.origin_ns = int(origin_ns)
        self.block_events = int(block_events)
        self._log = index["log_ns"]
        self._ord = _ordinals(self._log)
        self._count = index["count"]
        self._states = index["states"]
        has = self._count > 0
        self._tmin = np.where(has, (index["t_min_ns"] - self.origin_ns) // 1000, 0)
        self._tmax = np.where(has, (index["t_max_ns"] - self.origin_ns) // 1000, -1)
        self._has = has
        self._n = int(self._count.sum())
        order = np.argsort(np.where(has, self._tmin, np.iinfo(np.int64).max), kind="stable")
        self._tmin_sorted = self._tmin[order][has[order]]
        self._cum_sorted = np.concatenate([[0], np.cumsum(self._count[order][has[order]])])

    @property
    def num_events(self) -> int:
        return self._n

    @property
    def t_first_us(self) -> int | None:
        return int(self._tmin[self._has].min()) if self._n else None

    @property
    def t_last_us(self) -> int | None:
        return int(self._tmax[self._has].max()) if self._n else None

    def read_time(self, t0_us: int, t1_us: int) -> np.ndarray:
        """Events with ``t0_us ≤ t < t1_us`` (µs), sorted by time.

        Returns:
            A new :data:`~spikefuse.events.types.EVENT_DTYPE` array.

        Raises:
            ValueError: when the bag is damaged in the part read.
        """
        t0_us, t1_us = int(t0_us), int(t1_us)
        if t1_us <= t0_us or self._n == 0:
            return empty_events(0)
        sel = self._has & (self._tmax >= t0_us) & (self._tmin < t1_us)
        ks = np.flatnonzero(sel)
        if ks.size == 0:
            return empty_events(0)
        pieces = []
        for k, _conn, raw in self._bag.fetch(self._conns, self._log, self._ord, int(ks[0]),
                                             int(ks[-1]) + 1):
            if not sel[k]:
                continue
            state = None if self._states is None else self._states[k].copy()
            t, x, y, p = self._decoder.decode(raw, state, int(self._log[k]))
            t = (t - self.origin_ns) // 1000
            keep = (t >= t0_us) & (t < t1_us)
            if not keep.all():
                t, x, y, p = t[keep], x[keep], y[keep], p[keep]
            if t.size:
                pieces.append((t, x, y, p))
        if not pieces:
            return empty_events(0)
        t, x, y, p = (np.concatenate([pc[i] for pc in pieces]) for i in range(4))
        out = np.empty(t.size, dtype=EVENT_DTYPE)
        if t.size > 1 and np.any(t[1:] < t[:-1]):
            order = np.argsort(t, kind="stable")
            t, x, y, p = t[order], x[order], y[order], p[order]
        out["t"], out["x"], out["y"], out["p"] = t, x, y, p
        width, height = self.sensor_size
        if out.size and (int(out["x"].max()) >= width or int(out["y"].max()) >= height):
            raise ValueError(f"{self._bag.path}: an event on {self.topic} lies outside the "
                             f"sensor {self.sensor_size}")
        return out

    def read_all(self) -> np.ndarray:
        """Every event, in memory (13 bytes each)."""
        if self._n == 0:
            return empty_events(0)
        return self.read_time(self.t_first_us, self.t_last_us + 1)

    def iter_epochs(self, epoch_us: int = DEFAULT_EPOCH_US, t_start_us: int | None = None,
                    t_end_us: int | None = None) -> Iterator[Epoch]:
        """Consecutive epochs (empty ones included) read in windows of about ``block_events``
        events; same epochs as :func:`spikefuse.events.epochs.iter_epochs`."""

        def count_before(t_us: int) -> int:
            return int(self._cum_sorted[np.searchsorted(self._tmin_sorted, t_us, side="left")])

        return iter_epochs_in_windows(self, count_before, epoch_us, t_start_us, t_end_us,
                                      self.block_events)

    def __repr__(self) -> str:
        return (f"RosbagEventSource({str(self._bag.path)!r}, topic={self.topic!r}, "
                f"events={self._n}, sensor_size={self.sensor_size})")


def _index_events(bag: _Bag, conns, decoder: _EventDecoder) -> dict:
    """One pass over the event messages: per message bag time, event span (ns), count and the
    evt3 state before it; also the largest coordinates seen."""
    log, tmin, tmax, count, states = [], [], [], [], []
    evt3_state = evt3_initial_state() if decoder.msgtype == EVENT_PACKET else None
    xmax = ymax = -1
    prev_log = None
    for _conn, log_ns, raw in bag.messages(conns):
        if prev_log is not None and log_ns < prev_log:
            raise ValueError(f"{bag.path}: bag times decrease on {conns[0].topic}")
        prev_log = log_ns
        if evt3_state is not None:
            states.append(evt3_state.copy())
        t, x, y, _p = decoder.decode(raw, evt3_state, log_ns)
        if decoder.encoding not in (None, "evt3"):
            evt3_state = None
            states = []
        log.append(log_ns)
        count.append(t.size)
        if t.size:
            tmin.append(int(t.min()))
            tmax.append(int(t.max()))
            xmax = max(xmax, int(x.max()))
            ymax = max(ymax, int(y.max()))
        else:
            tmin.append(0)
            tmax.append(0)
    return {
        "log_ns": np.asarray(log, dtype=np.int64),
        "t_min_ns": np.asarray(tmin, dtype=np.int64),
        "t_max_ns": np.asarray(tmax, dtype=np.int64),
        "count": np.asarray(count, dtype=np.int64),
        "states": np.asarray(states, dtype=np.int64).reshape(-1, _EVT3_STATE)
        if evt3_state is not None else None,
        "xy_max": (xmax, ymax),
        "size": (decoder.width, decoder.height),
    }


# ---------------------------------------------------------------------------------------------
# Frames


def image_to_rgb(msg, msgtype: str, source: str) -> np.ndarray:
    """Decodes a ``sensor_msgs/Image`` or ``CompressedImage`` message to RGB uint8.

    Args:
        msg: the deserialised message.
        msgtype: its type (``sensor_msgs/msg/Image`` or ``.../CompressedImage``).
        source: for messages (bag and topic).

    Returns:
        ``(H, W, 3)`` uint8 RGB.

    Raises:
        ValueError: on an unsupported encoding or undecodable data.
    """
    import cv2

    from spikefuse.events.numpy_io import frame_to_rgb

    data = np.asarray(msg.data, dtype=np.uint8)
    if msgtype.endswith("CompressedImage"):
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if img is None:
            raise ValueError(f"{source}: a CompressedImage ({msg.format!r}) does not decode")
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        return frame_to_rgb(img, bgr=True, source=source)
    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    chans = {"mono8": 1, "8uc1": 1, "rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4,
             "8uc4": 4, "mono16": 1, "16uc1": 1}
    bayer = {"bayer_rggb8": cv2.COLOR_BayerRG2RGB, "bayer_bggr8": cv2.COLOR_BayerBG2RGB,
             "bayer_gbrg8": cv2.COLOR_BayerGB2RGB, "bayer_grbg8": cv2.COLOR_BayerGR2RGB}
    c = 1 if enc in bayer else chans.get(enc)
    if c is None:
        raise ValueError(f"{source}: image encoding {msg.encoding!r} is not supported")
    depth = 2 if enc in ("mono16", "16uc1") else 1
    if h <= 0 or w <= 0 or step < w * c * depth or data.size < h * step:
        raise ValueError(f"{source}: image of {data.size} bytes does not hold {h}×{w} "
                         f"{msg.encoding} rows of {step} bytes")
    rows = data[: h * step].reshape(h, step)[:, : w * c * depth]
    if depth == 2:
        img = rows.copy().view(">u2" if msg.is_bigendian else "<u2").reshape(h, w)
        return frame_to_rgb((img >> 8).astype(np.uint8), bgr=False, source=source)
    img = rows.reshape(h, w, c) if c > 1 else rows.reshape(h, w)
    if enc in bayer:
        return np.ascontiguousarray(cv2.cvtColor(np.ascontiguousarray(img), bayer[enc]))
    return frame_to_rgb(img, bgr=enc in ("bgr8", "bgra8", "8uc3", "8uc4"), source=source)


class BagFrames(LazyFrames):
    """A bag's image topic as a lazy, read-only array: RGB ``uint8``, shape ``(N, H, W, 3)``
    (:class:`~spikefuse.events.series.LazyFrames`).

    An int index reads and decodes one message (the last one decoded is kept); ``H, W`` are
    the first frame's, and a frame of another size raises :class:`ValueError` when read.
    """

    def __init__(self, bag: _Bag, conns, log_ns: np.ndarray, order: np.ndarray):
        self._bag, self._conns = bag, conns
        self._log_all = log_ns  # in bag order
        self._ord_all = _ordinals(log_ns)
        self._order = order  # frame i = message order[i] (sorted by header stamp)
        self.topic = conns[0].topic
        self._cache: tuple[int, np.ndarray] | None = None
        self._init_shape()

    def __len__(self) -> int:
        return int(self._order.size)

    def _decode(self, i: int) -> np.ndarray:
        if self._cache is not None and self._cache[0] == i:
            return self._cache[1]
        k = int(self._order[i])
        source = f"{self._bag.path}:{self.topic} frame {i}"
        for _k, conn, raw in self._bag.fetch(self._conns, self._log_all, self._ord_all, k, k + 1):
            rgb = image_to_rgb(self._bag.deserialize(raw, conn.msgtype), conn.msgtype, source)
        self._cache = (i, self._check_size(rgb, source))
        return rgb

    def __repr__(self) -> str:
        return f"BagFrames({str(self._bag.path)!r}, topic={self.topic!r}, shape={self.shape})"


# ---------------------------------------------------------------------------------------------
# Topic selection


def _select_topics(topics_info: dict, topics: dict | None, path: Path) -> dict[str, str | None]:
    """Chooses one topic per kind: the caller's, else the only one of a matching type, else the
    one sharing the longest namespace with the event topic; ValueError on a missing or
    ambiguous choice."""
    topics = dict(topics or {})
    unknown = sorted(set(topics) - set(TOPIC_KINDS))
    if unknown:
        raise ValueError(f"unknown topics key(s) {unknown}; expected some of {list(TOPIC_KINDS)}")
    listing = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(topics_info.items())) or "none"
    chosen: dict[str, str | None] = {}
    for kind in TOPIC_KINDS:
        types = TOPIC_KINDS[kind]
        if kind in topics:
            name = topics[kind]
            if name is None:
                chosen[kind] = None
                continue
            if name not in topics_info:
                raise ValueError(f"{path}: no topic {name!r} (for {kind}); the bag has: "
                                 f"{listing}")
            if topics_info[name].msgtype not in types:
                raise ValueError(f"{path}: topic {name!r} is {topics_info[name].msgtype}, not "
                                 f"one of {list(types)} (for {kind})")
            chosen[kind] = name
            continue
        cands = sorted(t for t, i in topics_info.items() if i.msgtype in types)
        if kind == "twist" and cands:  # prefer twists over odometry over poses
            best = min(types.index(topics_info[t].msgtype) for t in cands)
            cands = [t for t in cands if types.index(topics_info[t].msgtype) == best]
        if len(cands) > 1 and kind != "events" and chosen.get("events"):
            ns = chosen["events"].rsplit("/", 1)[0]
            near = [t for t in cands if t.rsplit("/", 1)[0] == ns]
            if len(near) == 1:
                cands = near
        if len(cands) > 1:
            raise ValueError(f"{path}: several {kind} topics: {cands}; choose one with "
                             f"topics={{{kind!r}: ...}} (or None to skip it)")
        chosen[kind] = cands[0] if cands else None
    if chosen["events"] is None:
        raise ValueError(f"{path}: no event topic (types {list(EVENT_TYPES)}); the bag has: "
                         f"{listing}")
    return chosen


# ---------------------------------------------------------------------------------------------
# Slow streams


def _vec(v) -> tuple[float, float, float]:
    return float(v.x), float(v.y), float(v.z)


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` from unit quaternions ``(N, 4)`` as ``(x, y, z, w)``."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def _rotation_log(r: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(N, 3)`` (axis × angle, rad) of rotation matrices ``(N, 3, 3)``."""
    cos = np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]],
                    -1)
    sin = np.sin(angle)
    small = sin < 1e-9
    scale = np.where(small, 0.5, angle / (2 * np.where(small, 1.0, sin)))
    return axis * scale[:, None]


def velocity_from_poses(t_ns: np.ndarray, position: np.ndarray, quaternion: np.ndarray):
    """Body-frame linear and angular velocity from consecutive poses, by finite differences.

    Args:
        t_ns: pose times (ns), shape ``(N,)``, sorted.
        position: positions in m, ``(N, 3)``, world frame.
        quaternion: orientations (body → world) ``(x, y, z, w)``, ``(N, 4)``.

    Returns:
        ``(t_mid_ns, v, omega)``: midpoint times (ns, ``(M,)``), linear velocity (m/s) and
        angular velocity (rad/s), ``(M, 3)`` each, in the body frame of the earlier pose;
        ``M ≤ N − 1`` (pairs with ``Δt ≤ 0`` dropped).
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    dt = np.diff(t_ns) * 1e-9
    ok = dt > 0
    r = _quat_to_matrix(np.asarray(quaternion, dtype=np.float64))
    pos = np.asarray(position, dtype=np.float64)
    rt = np.transpose(r[:-1], (0, 2, 1))
    v = np.einsum("nij,nj->ni", rt, pos[1:] - pos[:-1]) / np.where(ok, dt, 1.0)[:, None]
    omega = _rotation_log(rt @ r[1:]) / np.where(ok, dt, 1.0)[:, None]
    t_mid = t_ns[:-1] + (t_ns[1:] - t_ns[:-1]) // 2
    return t_mid[ok], v[ok], omega[ok]


def _detection_box(msg) -> tuple[np.ndarray, bool]:
    best, best_score = None, -math.inf
    for det in msg.detections:
        score = 0.0
        for res in getattr(det, "results", []):
            s = getattr(getattr(res, "hypothesis", res), "score", 0.0)
            score = max(score, float(s))
        if best is None or score > best_score:
            best, best_score = det, score
    if best is None:
        return np.full(4, np.nan), False
    c = best.bbox.center
    cx, cy = (float(c.position.x), float(c.position.y)) if hasattr(c, "position") else \
        (float(c.x), float(c.y))
    w, h = float(best.bbox.size_x), float(best.bbox.size_y)
    return np.array([cx - w / 2, cy - h / 2, w, h]), True


def _sorted(t: list[int]) -> np.ndarray:
    return np.argsort(np.asarray(t, dtype=np.int64), kind="stable")


def _read_slow(bag: _Bag, conns_by_kind: dict[str, list]) -> dict[str, Any]:
    """One pass over the slow topics: IMU, camera info, twist/odometry/pose, frames' times,
    detections."""
    out: dict[str, Any] = {"imu": ([], [], []), "twist": ([], [], [], []), "pose": ([], [], []),
                           "frames": ([], []), "gt": ([], [], []), "camera_info": None,
                           "twist_type": None, "twist_frame": ""}
    kind_of = {c.id: k for k, cs in conns_by_kind.items() for c in cs if k != "events"}
    conns = [c for k, cs in conns_by_kind.items() if k != "events" for c in cs]
    if not conns:
        return out
    for conn, log_ns, raw in bag.messages(conns):
        kind = kind_of[conn.id]
        if kind == "frames":
            out["frames"][0].append(log_ns)
            msg = bag.deserialize(raw, conn.msgtype)
            out["frames"][1].append(_stamp_ns(msg) or log_ns)
            continue
        msg = bag.deserialize(raw, conn.msgtype)
        if kind == "imu":
            out["imu"][0].append(_stamp_ns(msg) or log_ns)
            out["imu"][1].append(_vec(msg.angular_velocity))
            out["imu"][2].append(_vec(msg.linear_acceleration))
        elif kind == "camera_info":
            if out["camera_info"] is None:
                out["camera_info"] = msg
        elif kind == "twist":
            t = _stamp_ns(msg) or log_ns
            out["twist_type"] = conn.msgtype
            if conn.msgtype.endswith("PoseStamped"):
                pose = msg.pose
                out["pose"][0].append(t)
                out["pose"][1].append(_vec(pose.position))
                o = pose.orientation
                out["pose"][2].append((float(o.x), float(o.y), float(o.z), float(o.w)))
                out["twist_frame"] = str(msg.header.frame_id)
            else:
                tw = msg.twist.twist if conn.msgtype.endswith("Odometry") else msg.twist
                out["twist"][0].append(t)
                out["twist"][1].append(_vec(tw.linear))
                out["twist"][2].append(_vec(tw.angular))
                out["twist_frame"] = str(msg.child_frame_id if conn.msgtype.endswith("Odometry")
                                         else msg.header.frame_id)
        elif kind == "ground_truth":
            box, visible = _detection_box(msg)
            out["gt"][0].append(_stamp_ns(msg) or log_ns)
            out["gt"][1].append(box)
            out["gt"][2].append(visible)
    return out


def _intrinsics(info, sensor_size) -> tuple[CameraIntrinsics | None, dict[str, str]]:
    notes: dict[str, str] = {}
    if info is None:
        return None, notes
    k = np.asarray(getattr(info, "k", None) if hasattr(info, "k") else info.K, dtype=np.float64)
    d = getattr(info, "d", None) if hasattr(info, "d") else info.D
    model = str(info.distortion_model)
    notes["distortion_model"] = model
    size = (int(info.width), int(info.height))
    if size != tuple(sensor_size):
        notes["camera_info"] = (f"CameraInfo is for {size[0]}×{size[1]}, not the event sensor's "
                                f"{sensor_size[0]}×{sensor_size[1]}; intrinsics not used")
        return None, notes
    if k.size != 9 or not k[0] > 0 or not k[4] > 0:
        notes["camera_info"] = "CameraInfo has no focal length (K is empty); intrinsics not used"
        return None, notes
    dist = tuple(float(v) for v in np.asarray(d, dtype=np.float64).reshape(-1))
    return CameraIntrinsics(float(k[0]), float(k[4]), float(k[2]), float(k[5]), size[0], size[1],
                            dist), notes


# ---------------------------------------------------------------------------------------------
# The reader


def read_rosbag(path: str | Path, *, topics: dict[str, str | None] | None = None,
                sensor_size=None, block_events: int = DEFAULT_BLOCK_EVENTS) -> Recording:
    """Opens a ROS 1 or ROS 2 bag as a streaming :class:`~spikefuse.events.recording.Recording`.

    Args:
        path: a ``.bag`` file, a rosbag2 folder (``metadata.yaml``), or a ``.db3``/``.mcap``
            file.
        topics: ``{kind: topic}`` for any of :data:`TOPIC_KINDS` (``"events"``, ``"imu"``,
            ``"frames"``, ``"camera_info"``, ``"twist"``, ``"ground_truth"``); ``None`` as a
            topic skips that stream. Kinds left out are found by message type.
        sensor_size: ``(W, H)`` px; else the event messages' ``width``/``height``, else the
            CameraInfo's.
        block_events: events held at a time when streaming epochs.

    Returns:
        The recording (close it, or use ``with``: the bag stays open for the events and
        frames). ``provenance``: ``source``, ``format`` (``"rosbag1"``/``"rosbag2"``),
        ``ros_time_origin_ns`` (the ROS time of ``t = 0``), the topics used
        (``topic_events`` …), ``event_encoding`` for EventPackets, and notes on what was not
        used.

    Raises:
        ValueError: one line naming the bag and the problem: damaged bag, no or ambiguous event
            topic, a chosen topic missing (the available ones listed), unknown sensor size,
            events outside the sensor, undecodable messages.
        ImportError: when rosbags is not installed.
    """
    path = Path(path)
    bag = _Bag(path)
    try:
        return _read(bag, topics, sensor_size, block_events)
    except BaseException:
        bag.close()
        raise


def _read(bag: _Bag, topics, sensor_size, block_events) -> Recording:
    path = bag.path
    chosen = _select_topics(bag.reader.topics, topics, path)
    conns_by_kind = {k: [c for c in bag.reader.connections if c.topic == t]
                     for k, t in chosen.items() if t is not None}
    ev_conns = conns_by_kind["events"]
    msgtype = ev_conns[0].msgtype
    size_arg = None if sensor_size is None else check_sensor_size(sensor_size)
    slow = _read_slow(bag, conns_by_kind)
    info = slow["camera_info"]
    decoder = _EventDecoder(bag, msgtype, size_arg)
    if size_arg is None and info is not None and int(info.width) and int(info.height):
        decoder.sensor_size = (int(info.width), int(info.height))
    index = _index_events(bag, ev_conns, decoder)
    w, h = index["size"]
    if size_arg is not None:
        size = size_arg
    elif w and h:
        size = (int(w), int(h))
    elif info is not None and int(info.width) and int(info.height):
        size = (int(info.width), int(info.height))
    else:
        raise ValueError(f"{path}: neither the event messages nor a CameraInfo give the sensor "
                         "size; pass sensor_size=(W, H)")
    size = check_sensor_size(size)
    xmax, ymax = index["xy_max"]
    if xmax >= size[0] or ymax >= size[1]:
        raise ValueError(f"{path}: events on {chosen['events']} reach (x={xmax}, y={ymax}), "
                         f"outside the sensor {size}; pass the right sensor_size")
    if decoder.encoding == "evt3" and decoder.sensor_size is None:
        decoder.sensor_size = size
    has = index["count"] > 0
    starts = []
    if has.any():
        starts.append(int(index["t_min_ns"][has].min()))
    for key in ("imu", "twist", "pose", "gt"):
        if slow[key][0]:
            starts.append(min(slow[key][0]))
    if slow["frames"][1]:
        starts.append(min(slow["frames"][1]))
    origin_ns = min(starts) if starts else 0
    origin_ns -= origin_ns % 1000

    def us(t_ns) -> np.ndarray:
        return (np.asarray(t_ns, dtype=np.int64) - origin_ns) // 1000

    provenance = {"source": str(path), "format": "rosbag1" if bag.ros1 else "rosbag2",
                  "ros_time_origin_ns": str(origin_ns),
                  "time_origin": "ROS time ros_time_origin_ns (ns) is t = 0"}
    for kind, topic in chosen.items():
        if topic is not None:
            provenance[f"topic_{kind}"] = topic
    provenance["event_msgtype"] = msgtype
    if decoder.encoding:
        provenance["event_encoding"] = decoder.encoding
    kwargs: dict[str, Any] = {}
    t, gyro, acc = slow["imu"]
    if t:
        o = _sorted(t)
        kwargs["imu"] = ImuData(us(t)[o], np.asarray(gyro)[o], np.asarray(acc)[o])
    velocity = None
    if slow["twist"][0]:
        t, lin, ang = (np.asarray(a) for a in slow["twist"][:3])
        o = _sorted(list(t))
        velocity = (us(t)[o], np.asarray(lin, dtype=np.float64)[o],
                    np.asarray(ang, dtype=np.float64)[o])
    elif len(slow["pose"][0]) >= 2:
        t, pos, q = (np.asarray(a) for a in slow["pose"])
        o = _sorted(list(t))
        tm, v, om = velocity_from_poses(t[o], pos[o], q[o])
        if tm.size:
            velocity = (us(tm), v, om)
            provenance["velocity_method"] = ("finite differences of consecutive poses, body "
                                             "frame, at midpoints")
    if velocity is not None:
        kwargs["linear_velocity"] = SampleHoldSeries(velocity[0], velocity[1], "linear_velocity")
        provenance["velocity_frame"] = slow["twist_frame"] or "(unnamed)"
        provenance["velocity_msgtype"] = slow["twist_type"]
        if "imu" not in kwargs:
            kwargs["imu"] = ImuData(velocity[0], velocity[2], None)
            provenance["imu_source"] = f"angular velocity of {chosen['twist']}"
    intr, notes = _intrinsics(info, size)
    provenance.update(notes)
    if intr is not None:
        kwargs["intrinsics"] = intr
    if slow["frames"][0]:
        log, stamps = slow["frames"]
        o = _sorted(stamps)
        frames = BagFrames(bag, conns_by_kind["frames"], np.asarray(log, dtype=np.int64), o)
        kwargs["frames"] = SampleHoldSeries(us(stamps)[o], frames, "frames")
    if slow["gt"][0]:
        t, box, vis = slow["gt"]
        o = _sorted(t)
        kwargs["ground_truth"] = GroundTruth.from_boxes(us(t)[o], np.asarray(box)[o],
                                                        np.asarray(vis)[o])
    source = RosbagEventSource(bag, ev_conns, decoder, index, origin_ns, size, block_events)
    try:
        return Recording(source, size, provenance=provenance, closer=bag.close, **kwargs)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
