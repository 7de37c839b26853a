"""AEDAT4 recordings (iniVation DV): events, frames and IMU, through dv-processing.

Install the optional dependency with ``pip install spikefuse[aedat]`` (dv-processing); it is
imported only when a function here runs.

Units on the way in: dv timestamps are µs (kept); polarity ``True``/``False`` becomes 1/0; dv
frames (grayscale, or colour in OpenCV's B, G, R order) become RGB uint8 ``(N, H, W, 3)``; the IMU
stores the gyroscope in deg/s and the accelerometer in g, converted here to rad/s and m/s² with
g = :data:`GRAVITY_M_S2` (9.81, the factor dv-processing's own ``IMU.getAccelerations()`` uses,
so the numbers agree with dv's).

**Corrupt files.** dv-processing's C++ reader does not verify packet contents: on damaged files
it can hang (seen on files with a few inserted bytes) or crash the process (segmentation fault).
Two defences:

1. a pure-Python structural check runs first: the version line, the IOHeader flatbuffer (bounds,
   identifier), the stream list (XML), every packet header (known stream, size inside the packet
   area, packets ending exactly at the data table) and the compression framing of every packet
   (LZ4 frame magic and block chain, ZSTD magic, or the flatbuffer identifier when uncompressed);
2. by default (``isolate=True``) dv-processing then runs in a child Python process that streams
   the decoded batches to temporary files. A crash becomes a :class:`ValueError`, and a child
   that makes no progress for ``stall_timeout_s`` seconds is killed (also a ``ValueError``).
   ``isolate=False`` reads in this process: faster for many small trusted files.

For the child to start quickly (without importing numba through the package), this module
imports only the standard library and numpy at its top; everything from spikefuse is imported
inside the functions that run in the calling process.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from collections import deque
from pathlib import Path

import numpy as np

GRAVITY_M_S2 = 9.81
"""m/s² per g for the accelerometer (dv-processing's own conversion factor)."""

DEFAULT_STALL_TIMEOUT_S = 120.0
"""Seconds without progress after which an isolated read is declared hung."""

AEDAT4_MAGIC = b"#!AER-DAT4.0\r\n"
"""The version line every AEDAT 4.0 file starts with."""

_DEG_TO_RAD = math.pi / 180.0
_CHILD_MEMORY_LIMIT = 8 << 30  # address-space cap of the isolated reader (bytes, Linux only)
_WRITE_BATCH = 100_000  # events per dv.EventStore handed to the writer
_LZ4_MAGIC = b"\x04\x22\x4d\x18"
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_LZ4_BLOCK_MAX = {4: 1 << 16, 5: 1 << 18, 6: 1 << 20, 7: 1 << 22}
_MAX_TABLE_DECODE = 8 << 20  # the data table is decoded in the check up to this size (bytes)
_COMPRESSIONS = {"none": 0, "lz4": 1, "lz4_high": 2, "zstd": 3, "zstd_high": 4}
_RAW_EVENT = np.dtype([("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("p", "i1")])
_RAW_IMU = np.dtype([("t", "<i8"), ("acc", "<f4", (3,)), ("gyro", "<f4", (3,))])
_INSTALL_HINT = "reading and writing AEDAT4 needs dv-processing: pip install spikefuse[aedat]"
_BOOTSTRAP = (
    "import importlib.util, sys\n"
    "spec = importlib.util.spec_from_file_location('_spikefuse_aedat_child', sys.argv[1])\n"
    "mod = importlib.util.module_from_spec(spec)\n"
    "sys.modules[spec.name] = mod\n"
    "spec.loader.exec_module(mod)\n"
    "mod._child_main(sys.argv[2:])\n"
)


def _import_dv():
    try:
        import dv_processing
    except ImportError as exc:
        raise ImportError(f"{_INSTALL_HINT} ({exc})") from None
    return dv_processing


def _dv_message(exc: BaseException) -> str:
    """The useful part of a dv-processing exception (no C++ source location or stack trace)."""
    text = str(exc).split("Stacktrace:")[0]
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    kept = [line for line in lines if not re.search(r"\.(hpp|cpp|h)\(\d+\)", line)]
    msg = " ".join(kept or lines) or type(exc).__name__
    return msg[:500]


# ---------------------------------------------------------------------------------------------
# Structural check of the container, before dv-processing sees the file.
# ---------------------------------------------------------------------------------------------


def check_aedat4_container(path: str | Path) -> dict:
    """Checks the structure of an AEDAT 4.0 file without dv-processing (pure Python, reads only
    headers: one seek per packet and per LZ4 block).

    Args:
        path: the ``.aedat4`` file.

    Returns:
        ``{"compression": int, "data_table_position": int, "streams": {id: type identifier},
        "packets": int}``.

    Raises:
        ValueError: naming the file and the first structural problem found (empty, not AEDAT4,
            truncated, corrupt header, unknown stream, packet overrunning the file, broken
            compression framing).
    """
    path = Path(path)
    src = str(path)
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise ValueError(f"{src}: cannot open ({exc})") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise ValueError(f"{src}: empty file (0 bytes); not an AEDAT4 recording")
        head = f.read(len(AEDAT4_MAGIC) + 4)
        if len(head) < len(AEDAT4_MAGIC) and AEDAT4_MAGIC.startswith(head):
            raise ValueError(f"{src}: truncated inside the version line ({size} bytes)")
        if head[: len(AEDAT4_MAGIC)] != AEDAT4_MAGIC:
            raise ValueError(f"{src}: not an AEDAT 4.0 file (no '#!AER-DAT4.0' version line)")
        if len(head) < len(AEDAT4_MAGIC) + 4:
            raise ValueError(f"{src}: truncated inside the file header ({size} bytes)")
        (header_size,) = struct.unpack("<I", head[len(AEDAT4_MAGIC):])
        first = len(head) + header_size
        if first > size:
            raise ValueError(f"{src}: truncated: the header announces {header_size} bytes but the "
                             f"file has {size}")
        compression, table_pos, info = _parse_io_header(f.read(header_size), src)
        streams = _parse_info_node(info, src)
        if table_pos >= 0 and not first <= table_pos < size:
            raise ValueError(f"{src}: the data table position {table_pos} lies outside the file's "
                             f"packet area [{first}, {size}); the file is truncated or corrupt")
        end = table_pos if table_pos >= 0 else size
        pos, n_packets = first, 0
        while pos < end:
            if pos + 8 > end:
                if table_pos < 0:
                    break  # unfinished recording: a partial last packet, which dv skips too
                raise ValueError(f"{src}: a packet header at byte {pos} overruns the data table")
            f.seek(pos)
            stream_id, n = struct.unpack("<ii", f.read(8))
            if stream_id not in streams:
                raise ValueError(f"{src}: the packet at byte {pos} names unknown stream "
                                 f"{stream_id} (streams {sorted(streams)}); the file is corrupt")
            if n <= 0 or pos + 8 + n > end:
                if table_pos < 0 and n > 0:
                    break
                raise ValueError(f"{src}: the packet at byte {pos} claims {n} bytes, beyond the "
                                 f"packet area's end at byte {end}; truncated or corrupt")
            _check_payload(f, pos + 8, n, compression, streams[stream_id],
                           f"{src}: packet at byte {pos}")
            pos += 8 + n
            n_packets += 1
        if table_pos >= 0:
            what = f"{src}: the data table at byte {table_pos}"
            _check_payload(f, table_pos, size - table_pos, compression, "FTAB", what)
            if compression in (1, 2) and size - table_pos <= _MAX_TABLE_DECODE:
                f.seek(table_pos)
                table = _lz4_frames_decode(f.read(size - table_pos), what)
                if len(table) < 12 or table[8:12] != b"FTAB":  # size-prefixed flatbuffer
                    raise ValueError(f"{what}: does not decode to a data table; the file is "
                                     "corrupt")
    return {"compression": compression, "data_table_position": table_pos, "streams": streams,
            "packets": n_packets}


def _parse_io_header(buf: bytes, src: str) -> tuple[int, int, str]:
    """Reads the IOHeader flatbuffer: (compression, data table position, info XML)."""

    def read(fmt: str, off: int):
        if off < 0 or off + struct.calcsize(fmt) > len(buf):
            raise ValueError(f"{src}: corrupt file header (IOHeader offset {off} out of bounds)")
        return struct.unpack_from(fmt, buf, off)[0]

    root = read("<I", 0)
    if buf[4:8] != b"IOHE":
        raise ValueError(f"{src}: corrupt file header (no IOHE identifier)")
    vtable = root - read("<i", root)
    vsize = read("<H", vtable)
    if vsize < 4 or vsize % 2:
        raise ValueError(f"{src}: corrupt file header (vtable size {vsize})")
    n_fields = (vsize - 4) // 2

    def field(i: int) -> int:
        return read("<H", vtable + 4 + 2 * i) if i < n_fields else 0

    off_comp, off_table, off_info = field(0), field(1), field(2)
    compression = read("<i", root + off_comp) if off_comp else 0
    table_pos = read("<q", root + off_table) if off_table else -1
    if compression not in _COMPRESSIONS.values():
        raise ValueError(f"{src}: corrupt file header (unknown compression {compression})")
    if not off_info:
        raise ValueError(f"{src}: corrupt file header (no stream description)")
    at = root + off_info
    start = at + read("<I", at)
    length = read("<I", start)
    if start + 4 + length > len(buf):
        raise ValueError(f"{src}: corrupt file header (stream description out of bounds)")
    try:
        info = buf[start + 4 : start + 4 + length].decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{src}: corrupt file header (stream description not UTF-8)") from None
    return compression, table_pos, info


def _parse_info_node(info: str, src: str) -> dict[int, str]:
    """Stream ids → type identifiers (``EVTS``, ``FRME``, ``IMUS`` …) from the header's XML."""
    try:
        root = ET.fromstring(info)
    except ET.ParseError as exc:
        raise ValueError(f"{src}: corrupt stream description in the header ({exc})") from None
    streams: dict[int, str] = {}
    for out_info in root.iter("node"):
        if out_info.get("name") != "outInfo":
            continue
        for node in out_info.findall("node"):
            name = node.get("name", "")
            attrs = {a.get("key"): (a.text or "") for a in node.findall("attr")}
            if name.isdigit() and "typeIdentifier" in attrs and "originalOutputName" in attrs:
                streams[int(name)] = attrs["typeIdentifier"]
    return streams


def _check_payload(f, start: int, n: int, compression: int, ident: str, what: str) -> None:
    if compression in (1, 2):
        _check_lz4(f, start, n, what)
    elif compression in (3, 4):
        f.seek(start)
        if f.read(4) != _ZSTD_MAGIC:
            raise ValueError(f"{what}: not a ZSTD frame; the file is corrupt")
    else:
        f.seek(start)
        head = f.read(12)
        if len(head) < 12 or head[8:12] != ident.encode("ascii", "replace")[:4]:
            raise ValueError(f"{what}: not a {ident!r} flatbuffer; the file is corrupt")


def _lz4_frames_decode(data: bytes, what: str, limit: int = 64 << 20) -> bytes:
    """Decompresses LZ4 frame(s) (pure Python; for the small data table, which dv-processing
    reads first and on whose damaged content it hangs).

    Args:
        data: the frames.
        what: the start of an error message.
        limit: the most bytes to produce.

    Returns:
        The decompressed bytes.

    Raises:
        ValueError: on broken framing or a block that does not decode (the file is corrupt).
    """
    bad = ValueError(f"{what}: its LZ4 data does not decode; the file is corrupt")
    out = bytearray()
    pos, end = 0, len(data)
    while pos < end:
        if data[pos:pos + 4] != _LZ4_MAGIC or pos + 7 > end:
            raise bad
        flags = data[pos + 4]
        pos += 7 + (8 if flags & 0x08 else 0) + (4 if flags & 0x01 else 0)
        block_crc = 4 if flags & 0x10 else 0
        while True:
            if pos + 4 > end:
                raise bad
            (block,) = struct.unpack_from("<I", data, pos)
            pos += 4
            if block == 0:
                pos += 4 if flags & 0x04 else 0
                break
            n = block & 0x7FFFFFFF
            if pos + n > end:
                raise bad
            if block & 0x80000000:
                out += data[pos:pos + n]
            else:
                _lz4_block_decode(data, pos, pos + n, out, limit, bad)
            if len(out) > limit:
                raise bad
            pos += n + block_crc
    return bytes(out)


def _lz4_length(nibble: int, data: bytes, i: int, end: int, bad: ValueError
                ) -> tuple[int, int]:
    """An LZ4 length: the token's ``nibble``, extended by the bytes at ``i`` while it is 15
    (each byte adds itself; 255 means another follows). Returns ``(length, next i)``."""
    n = nibble
    if nibble == 15:
        while True:
            if i >= end:
                raise bad
            b = data[i]
            i += 1
            n += b
            if b != 255:
                break
    return n, i


def _lz4_block_decode(data: bytes, i: int, end: int, out: bytearray, limit: int,
                      bad: ValueError) -> None:
    """Appends one LZ4 block's output to ``out`` (matches may reach into earlier blocks)."""
    while True:
        if i >= end:
            raise bad
        token = data[i]
        i += 1
        n_lit, i = _lz4_length(token >> 4, data, i, end, bad)
        if i + n_lit > end:
            raise bad
        out += data[i:i + n_lit]
        i += n_lit
        if i == end:
            return  # the last sequence has literals only
        if i + 2 > end:
            raise bad
        offset = data[i] | (data[i + 1] << 8)
        i += 2
        if offset == 0 or offset > len(out):
            raise bad
        n_match, i = _lz4_length(token & 15, data, i, end, bad)
        n_match += 4
        if len(out) + n_match > limit:
            raise bad
        start = len(out) - offset
        if offset >= n_match:
            out += out[start:start + n_match]
        else:  # overlapping copy: the pattern repeats
            for k in range(n_match):
                out.append(out[start + k])


def _check_lz4(f, start: int, n: int, what: str) -> None:
    """Walks the LZ4 frame(s) of a payload: magic, descriptor, block sizes, end mark."""
    end = start + n
    pos = start
    while pos < end:
        f.seek(pos)
        head = f.read(7)
        if len(head) < 7 or head[:4] != _LZ4_MAGIC:
            raise ValueError(f"{what}: not an LZ4 frame; the file is corrupt")
        flags, bd = head[4], head[5]
        block_max = _LZ4_BLOCK_MAX.get((bd >> 4) & 7)
        if flags >> 6 != 1 or block_max is None:
            raise ValueError(f"{what}: invalid LZ4 frame descriptor; the file is corrupt")
        pos += 7 + (8 if flags & 0x08 else 0) + (4 if flags & 0x01 else 0)
        block_crc = 4 if flags & 0x10 else 0
        content_crc = 4 if flags & 0x04 else 0
        while True:
            if pos + 4 > end:
                raise ValueError(f"{what}: LZ4 frame cut short; the file is truncated or corrupt")
            f.seek(pos)
            (block,) = struct.unpack("<I", f.read(4))
            pos += 4
            if block == 0:
                pos += content_crc
                break
            size = block & 0x7FFFFFFF
            if size > block_max:
                raise ValueError(f"{what}: LZ4 block of {size} bytes exceeds the frame's "
                                 f"{block_max}; the file is corrupt")
            pos += size + block_crc
        if pos > end:
            raise ValueError(f"{what}: LZ4 frame overruns its packet; the file is corrupt")


# ---------------------------------------------------------------------------------------------
# Decoding with dv-processing (in this process or in the isolated child).
# ---------------------------------------------------------------------------------------------


class _MemorySink:
    """Collects decoded batches in memory (``isolate=False``)."""

    def __init__(self):
        self.events: list[np.ndarray] = []
        self.frames: list[tuple[int, np.ndarray]] = []
        self.imu: list[np.ndarray] = []

    def add_events(self, raw: np.ndarray) -> None:
        self.events.append(raw)

    def add_frame(self, t_us: int, image: np.ndarray) -> None:
        self.frames.append((int(t_us), image))

    def add_imu(self, raw: np.ndarray) -> None:
        self.imu.append(raw)

    def beat(self) -> None:
        pass


class _FileSink:
    """Streams decoded batches to files in ``folder`` (the isolated child), with heartbeats."""

    def __init__(self, folder: Path):
        self.folder = folder
        self._events = open(folder / "events.bin", "wb")
        self._imu = open(folder / "imu.bin", "wb")
        self._frames = open(folder / "frames.bin", "wb")
        self.frame_index: list[list] = []
        self._last_beat = 0.0

    def add_events(self, raw: np.ndarray) -> None:
        raw.tofile(self._events)

    def add_frame(self, t_us: int, image: np.ndarray) -> None:
        img = np.ascontiguousarray(image)
        self.frame_index.append([int(t_us), list(img.shape), img.dtype.str])
        img.tofile(self._frames)

    def add_imu(self, raw: np.ndarray) -> None:
        raw.tofile(self._imu)

    def beat(self) -> None:
        now = time.monotonic()
        if now - self._last_beat > 0.2:
            self._last_beat = now
            sys.stdout.write(".\n")
            sys.stdout.flush()

    def close(self) -> None:
        for f in (self._events, self._imu, self._frames):
            f.close()


def _decode(dv_path: str, stream: str | None, sink) -> dict:
    """Reads every event, frame and IMU batch of ``dv_path`` into ``sink``.

    Returns:
        Metadata: ``device``, ``streams``, ``event_stream``, ``resolution`` ``[W, H]`` or
        ``None``, ``frame_stream``, ``frame_resolution``, ``imu_stream``.

    Raises:
        ValueError: dv-processing's complaint (C++ location and stack trace removed), or a
            missing/wrongly typed ``stream``.
        ImportError: without dv-processing.
    """
    dv = _import_dv()
    sink.beat()
    try:
        rec = dv.io.MonoCameraRecording(dv_path)
        names = list(rec.getStreamNames())
        event_streams = [n for n in names if rec.isStreamOfEventType(n)]
        frame_streams = [n for n in names if rec.isStreamOfFrameType(n)]
        imu_streams = [n for n in names if rec.isStreamOfImuType(n)]
        device = str(rec.getCameraName())
    except RuntimeError as exc:
        raise ValueError(_dv_message(exc)) from None
    sink.beat()

    def pick(candidates: list[str], preferred: str) -> str | None:
        if preferred in candidates:
            return preferred
        return candidates[0] if candidates else None

    if stream is not None:
        if stream not in names:
            raise ValueError(f"has no stream {stream!r}; streams: {names}")
        if stream not in event_streams:
            raise ValueError(f"stream {stream!r} is not an event stream; event streams: "
                             f"{event_streams}")
        event_stream = stream
    else:
        event_stream = pick(event_streams, "events")
    frame_stream = pick(frame_streams, "frames")
    imu_stream = pick(imu_streams, "imu")
    try:
        resolution = rec.getEventResolution(event_stream) if event_stream else None
        frame_resolution = rec.getFrameResolution(frame_stream) if frame_stream else None
        if event_stream:
            while (batch := rec.getNextEventBatch(event_stream)) is not None:
                if batch.size():
                    a = batch.numpy()
                    raw = np.empty(a.shape[0], _RAW_EVENT)
                    raw["t"] = a["timestamp"]
                    raw["x"] = a["x"]
                    raw["y"] = a["y"]
                    raw["p"] = a["polarity"]
                    sink.add_events(raw)
                sink.beat()
        if frame_stream:
            while (frame := rec.getNextFrame(frame_stream)) is not None:
                sink.add_frame(frame.timestamp, frame.image)
                sink.beat()
        if imu_stream:
            while (batch := rec.getNextImuBatch(imu_stream)) is not None:
                raw = np.empty(len(batch), _RAW_IMU)
                for i, m in enumerate(batch):
                    raw[i] = (m.timestamp, (m.accelerometerX, m.accelerometerY, m.accelerometerZ),
                              (m.gyroscopeX, m.gyroscopeY, m.gyroscopeZ))
                sink.add_imu(raw)
                sink.beat()
    except RuntimeError as exc:
        raise ValueError(_dv_message(exc)) from None
    return {
        "device": device,
        "streams": names,
        "event_stream": event_stream,
        "resolution": list(resolution) if resolution is not None else None,
        "frame_stream": frame_stream,
        "frame_resolution": list(frame_resolution) if frame_resolution is not None else None,
        "imu_stream": imu_stream,
    }


def _child_main(argv: list[str]) -> None:
    """Entry point of the isolated reader: ``dv_path stream_or_empty out_folder``."""
    dv_path, stream, out = argv[0], argv[1] or None, Path(argv[2])
    try:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (_CHILD_MEMORY_LIMIT, _CHILD_MEMORY_LIMIT))
    except (ImportError, ValueError, OSError):
        pass
    try:
        sink = _FileSink(out)
        try:
            meta = _decode(dv_path, stream, sink)
        finally:
            sink.close()
        meta["frames"] = sink.frame_index
        (out / "meta.json").write_text(json.dumps(meta))
        reply = {"ok": True}
    except ImportError as exc:
        reply = {"error": str(exc), "kind": "import"}
    except MemoryError:
        reply = {"error": "ran out of memory decoding the file (corrupt sizes?)", "kind": "value"}
    except Exception as exc:  # every failure goes back to the parent as a message
        reply = {"error": _dv_message(exc), "kind": "value"}
    sys.stdout.write(json.dumps(reply) + "\n")
    sys.stdout.flush()


def _run_isolated(path: Path, dv_path: str, stream: str | None, out: Path,
                  stall_timeout_s: float) -> tuple[dict, np.ndarray, list, np.ndarray]:
    """Runs :func:`_child_main` in a child interpreter and loads what it wrote to ``out``."""
    cmd = [sys.executable, "-c", _BOOTSTRAP, str(Path(__file__).resolve()), dv_path,
           stream or "", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env)
    state = {"last": time.monotonic(), "reply": None}
    err_tail: deque[bytes] = deque(maxlen=20)

    def pump_stdout():
        for line in proc.stdout:
            state["last"] = time.monotonic()
            if line.startswith(b"{"):
                try:
                    state["reply"] = json.loads(line)
                except ValueError:
                    pass

    def pump_stderr():
        for line in proc.stderr:
            err_tail.append(line)

    threads = [threading.Thread(target=pump_stdout, daemon=True),
               threading.Thread(target=pump_stderr, daemon=True)]
    for th in threads:
        th.start()
    try:
        while True:
            try:
                proc.wait(timeout=0.05)
                break
            except subprocess.TimeoutExpired:
                pass
            if time.monotonic() - state["last"] > stall_timeout_s:
                proc.kill()
                proc.wait()
                raise ValueError(
                    f"{path}: dv-processing made no progress for {stall_timeout_s:g} s and was "
                    "stopped; the file is probably corrupt (for a huge file without a data "
                    "table raise --stall-timeout-s, stall_timeout_s in Python)"
                )
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for th in threads:
            th.join(timeout=5)
        proc.stdout.close()
        proc.stderr.close()
    reply, rc = state["reply"], proc.returncode
    if reply is None:
        if rc < 0:
            try:
                name = signal.Signals(-rc).name
            except ValueError:
                name = f"signal {-rc}"
            raise ValueError(f"{path}: dv-processing crashed ({name}) while decoding the file; "
                             "it is corrupt")
        tail = b"".join(err_tail).decode("utf-8", "replace").strip()[-800:]
        raise ValueError(f"{path}: the AEDAT4 reader process failed (exit status {rc}): {tail}")
    if "error" in reply:
        if reply.get("kind") == "import":
            raise ImportError(reply["error"])
        raise ValueError(f"{path}: {reply['error']}")
    meta = json.loads((out / "meta.json").read_text())
    events = np.fromfile(out / "events.bin", dtype=_RAW_EVENT)
    imu = np.fromfile(out / "imu.bin", dtype=_RAW_IMU)
    blob = np.fromfile(out / "frames.bin", dtype=np.uint8)
    frames, at = [], 0
    for t_us, shape, dtype in meta.pop("frames"):
        dt = np.dtype(dtype)
        n = math.prod(shape) * dt.itemsize
        frames.append((t_us, blob[at : at + n].view(dt).reshape(shape)))
        at += n
    return meta, events, frames, imu


def _dv_path(path: Path, tmp: Path) -> str:
    """A path dv-processing accepts (it insists on the exact suffix ``.aedat4``)."""
    if path.suffix == ".aedat4":
        return str(path.resolve())
    link = tmp / "recording.aedat4"
    try:
        os.symlink(path.resolve(), link)
    except OSError as exc:
        raise ValueError(f"{path}: dv-processing needs the suffix '.aedat4' and a link could not "
                         f"be made ({exc}); rename the file") from None
    return str(link)


# ---------------------------------------------------------------------------------------------
# Public API.
# ---------------------------------------------------------------------------------------------


def read_aedat4(path: str | Path, *, stream: str | None = None, isolate: bool = True,
                stall_timeout_s: float = DEFAULT_STALL_TIMEOUT_S):
    """Reads an AEDAT4 file: events, frames and IMU.

    Events are read batch by batch (one dv packet at a time) and concatenated; frames and IMU
    are held in memory too.

    Args:
        path: the ``.aedat4`` file.
        stream: name of the event stream to read; ``"events"`` if present, else the first
            event stream. Frames come from ``"frames"`` (else the first frame stream), the IMU
            from ``"imu"`` (else the first IMU stream).
        isolate: decode in a child process so a file that crashes or hangs dv-processing raises
            :class:`ValueError` instead (about 1 s of start-up, and temporary disk space in the
            system temp folder of 13 bytes per event plus the raw frames); ``False`` decodes in
            this process (only for trusted files).
        stall_timeout_s: ``isolate`` only: seconds without progress before the child is
            stopped.

    Returns:
        An in-memory :class:`~spikefuse.events.recording.Recording`: events
        (:data:`~spikefuse.events.types.EVENT_DTYPE`, µs), ``sensor_size`` from the event
        stream's resolution (the frame stream's without events), ``frames`` (RGB uint8
        ``(N, H, W, 3)``, µs), ``imu`` (rad/s, m/s²; ``accel`` ``None`` when every reading is
        NaN, as :func:`write_aedat4` writes a recording without one), and ``provenance``:
        ``source``, ``format`` (``"aedat4"``), ``device`` (the camera name), ``aedat4_streams``
        and ``aedat4_event_stream``.

    Raises:
        ValueError: naming the file and the problem: missing, empty, not AEDAT4, truncated,
            corrupt (including a crash or stall of dv-processing), no such event stream,
            decreasing timestamps, coordinates outside the resolution.
        ImportError: when dv-processing is not installed (``pip install spikefuse[aedat]``).
    """
    import importlib.util

    from spikefuse.events.numpy_io import build_recording, checked_events, frame_to_rgb
    from spikefuse.events.recording import ImuData
    from spikefuse.events.series import SampleHoldSeries
    from spikefuse.events.types import check_sensor_size, empty_events, make_events

    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise ValueError(f"{src}: no such file")
    if stall_timeout_s is None or not stall_timeout_s > 0:
        raise ValueError(f"stall_timeout_s must be positive; got {stall_timeout_s!r}")
    if importlib.util.find_spec("dv_processing") is None:
        raise ImportError(_INSTALL_HINT)
    check_aedat4_container(path)
    with tempfile.TemporaryDirectory(prefix="spikefuse-aedat-") as tmp_name:
        tmp = Path(tmp_name)
        dv_path = _dv_path(path, tmp)
        if isolate:
            out = tmp / "out"
            out.mkdir()
            meta, raw, frame_list, imu_raw = _run_isolated(path, dv_path, stream, out,
                                                           float(stall_timeout_s))
        else:
            sink = _MemorySink()
            try:
                meta = _decode(dv_path, stream, sink)
            except ValueError as exc:
                raise ValueError(f"{src}: {exc}") from None
            raw = np.concatenate(sink.events) if sink.events else np.empty(0, _RAW_EVENT)
            frame_list = sink.frames
            imu_raw = np.concatenate(sink.imu) if sink.imu else np.empty(0, _RAW_IMU)

        resolution = meta["resolution"] or meta["frame_resolution"]
        if resolution is None:
            raise ValueError(f"{src}: no event or frame stream with a resolution "
                             f"(streams: {meta['streams']})")
        try:
            sensor_size = check_sensor_size(resolution)
        except ValueError as exc:
            raise ValueError(f"{src}: bad resolution: {exc}") from None
        if raw.size:
            try:
                events = make_events(raw["t"], raw["x"], raw["y"], raw["p"])
            except ValueError as exc:
                raise ValueError(f"{src}: {exc}") from None
        else:
            events = empty_events()
        events = checked_events(events, sensor_size, src)

        frames = None
        if frame_list:
            images = [frame_to_rgb(img, bgr=True, source=f"{src} frame {i}")
                      for i, (_, img) in enumerate(frame_list)]
            shapes = {im.shape for im in images}
            if len(shapes) > 1:
                raise ValueError(f"{src}: frames of different sizes {sorted(shapes)}")
            try:
                frames = SampleHoldSeries(np.array([t for t, _ in frame_list], np.int64),
                                          np.stack(images), name="frames")
            except ValueError as exc:
                raise ValueError(f"{src}: {exc}") from None
    imu = None
    if imu_raw.size:
        accel = imu_raw["acc"].astype(np.float64) * GRAVITY_M_S2
        try:
            imu = ImuData(imu_raw["t"].astype(np.int64),
                          imu_raw["gyro"].astype(np.float64) * _DEG_TO_RAD,
                          None if np.isnan(accel).all() else accel)
        except ValueError as exc:
            raise ValueError(f"{src}: {exc}") from None
    provenance = {
        "source": src,
        "format": "aedat4",
        "device": meta["device"],
        "aedat4_streams": ",".join(meta["streams"]),
        "aedat4_event_stream": meta["event_stream"] or "",
    }
    return build_recording(src, events=events, sensor_size=sensor_size, imu=imu, frames=frames,
                           provenance=provenance)


def write_aedat4(recording, path: str | Path, *, overwrite: bool = False,
                 camera_name: str | None = None, compression: str = "lz4") -> Path:
    """Writes a recording's events, frames and IMU as AEDAT4 with dv-processing's
    ``MonoCameraWriter``, so :func:`read_aedat4` (and DV) read it back.

    Streams: ``events`` at the recording's sensor size (events are pulled in 1 s windows, so an
    on-disk source streams in bounded memory), ``frames`` (RGB → B, G, R; frames whose three
    channels are equal are stored as grayscale) and ``imu`` (rad/s → deg/s, m/s² → g, stored as
    float32; a missing accelerometer is written as NaN). Self-velocity, depth, ground truth and
    intrinsics have no AEDAT4 stream and are dropped with a ``UserWarning``. The file is written
    under a temporary name beside ``path`` and renamed when complete.

    Args:
        recording: what to write.
        path: output file, suffix ``.aedat4``.
        overwrite: replace an existing file.
        camera_name: the camera name stored in the file; ``provenance["device"]`` or
            ``"spikefuse"`` when ``None``.
        compression: ``"lz4"`` (default), ``"lz4_high"``, ``"zstd"``, ``"zstd_high"`` or
            ``"none"``.

    Returns:
        ``path``.

    Raises:
        ValueError: when ``path`` exists and ``overwrite`` is false, has another suffix, or on an
            unknown compression or a frame that is not uint8 RGB.
        ImportError: when dv-processing is not installed.
    """
    from spikefuse.events.numpy_io import atomic_output, check_output_path, dropped_streams

    dv = _import_dv()
    path = check_output_path(path, overwrite, suffixes=(".aedat4",))
    key = str(compression).lower()
    if key not in _COMPRESSIONS:
        raise ValueError(f"compression must be one of {sorted(_COMPRESSIONS)}; got {compression!r}")
    comp = dv.CompressionType(_COMPRESSIONS[key])
    name = camera_name or recording.provenance.get("device") or "spikefuse"
    dropped_streams(recording, ("imu", "frames"), "AEDAT4")
    with atomic_output(path, suffix=".aedat4", overwrite=overwrite) as tmp:
        _write_with_dv(dv, recording, tmp, str(name), comp)
    return path


def _write_with_dv(dv, recording, tmp: Path, name: str, comp) -> None:
    from spikefuse.events.numpy_io import frame_at, iter_event_windows

    cfg = dv.io.MonoCameraWriter.Config(name, comp)
    cfg.addEventStream(tuple(int(v) for v in recording.sensor_size))
    frames = recording.frames
    if frames is not None:
        height, width = (int(v) for v in np.shape(frames.values)[1:3])
        cfg.addFrameStream((width, height))
    if recording.imu is not None:
        cfg.addImuStream()
    try:
        writer = dv.io.MonoCameraWriter(str(tmp), cfg)
    except RuntimeError as exc:
        raise ValueError(f"{tmp}: dv-processing cannot write: {_dv_message(exc)}") from None
    try:
        for chunk in iter_event_windows(recording):
            for i0 in range(0, chunk.size, _WRITE_BATCH):
                part = chunk[i0 : i0 + _WRITE_BATCH]
                store = dv.EventStore()
                for t, x, y, p in zip(part["t"].tolist(), part["x"].tolist(), part["y"].tolist(),
                                      (part["p"] > 0).tolist(), strict=True):
                    store.push_back(t, x, y, p)
                writer.writeEvents(store)
        if frames is not None:
            for i, t in enumerate(frames.t_us.tolist()):
                rgb = frame_at(frames.values, i, "frames")
                if np.array_equal(rgb[:, :, 0], rgb[:, :, 1]) and np.array_equal(
                        rgb[:, :, 0], rgb[:, :, 2]):
                    image = np.ascontiguousarray(rgb[:, :, 0])
                else:
                    image = np.ascontiguousarray(rgb[:, :, ::-1])
                writer.writeFrame(dv.Frame(int(t), image))
        imu = recording.imu
        if imu is not None:
            accel = (np.full((len(imu), 3), np.nan) if imu.accel is None
                     else imu.accel / GRAVITY_M_S2)
            gyro = imu.gyro / _DEG_TO_RAD
            vec = dv.IMUPacket.ImuVector(
                [dv.IMU(t, 0.0, *a, *g, 0.0, 0.0, 0.0)
                 for t, a, g in zip(imu.t_us.tolist(), accel.tolist(), gyro.tolist(),
                                    strict=True)]
            )
            writer.writeImuPacket(dv.IMUPacket(vec))
    except RuntimeError as exc:
        raise ValueError(f"{tmp}: dv-processing failed writing: {_dv_message(exc)}") from None
    finally:
        del writer  # the destructor flushes and closes the file


__all__ = [
    "AEDAT4_MAGIC",
    "DEFAULT_STALL_TIMEOUT_S",
    "GRAVITY_M_S2",
    "check_aedat4_container",
    "read_aedat4",
    "write_aedat4",
]
