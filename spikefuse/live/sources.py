"""Live sources: event batches (and frames and the gyro, where the source has them), each
stamped with the wall-clock time it was received.

``SOURCE`` (:func:`parse_source`) is one of

- ``dv:`` or ``dv:SERIAL`` — a camera through dv-processing (``dv.io.camera.open``), with its
  frames (DAVIS) and IMU when it has them;
- ``tcp://HOST:PORT`` — a dv-processing network stream (``dv.io.NetworkReader``; a
  ``NetworkWriter`` or DV's network output on the other end). One connection carries one
  stream, so a frame stream and an IMU stream are further URLs (``frames_url``, ``imu_url``);
- a recording path (anything :func:`spikefuse.events.open_recording` reads) replayed at its own
  pace (``realtime=True``, ``speed``× its clock) or as fast as the filter takes it.

Every source runs receiver threads (:meth:`LiveSource.start`) that put
:class:`~spikefuse.live.backlog.EventBatch` into a
:class:`~spikefuse.live.backlog.BatchQueue`, the newest frame into a :class:`FrameSlot` and gyro
readings into an :class:`ImuBuffer`; an error in a receiver is kept in
:attr:`LiveSource.error` and ends the stream.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from spikefuse.live.backlog import BatchQueue, EventBatch

POLL_SLEEP_S = 0.0003
"""How long an event receiver sleeps when dv-processing has nothing new (its reads never
block)."""

SLOW_POLL_SLEEP_S = 0.002
"""The same for a receiver of frames or IMU only (slow streams; fewer wake-ups contending for
the interpreter lock)."""

DEG_TO_RAD = math.pi / 180.0


class SourceSpec(NamedTuple):
    """A parsed ``SOURCE``: ``kind`` ``"dv"``, ``"tcp"`` or ``"file"``; ``serial`` (dv),
    ``host``/``port`` (tcp), ``path`` (file)."""

    kind: str
    serial: str | None = None
    host: str | None = None
    port: int | None = None
    path: str | None = None


def parse_source(text: str) -> SourceSpec:
    """Parses ``SOURCE``.

    Args:
        text: ``dv:``, ``dv:SERIAL``, ``tcp://HOST:PORT`` or a recording path.

    Returns:
        The :class:`SourceSpec`.

    Raises:
        ValueError: on a malformed ``tcp://`` address or an empty source.
    """
    s = str(text).strip()
    if not s:
        raise ValueError("SOURCE is empty; give dv:, dv:SERIAL, tcp://HOST:PORT or a recording")
    if s == "dv" or s.startswith("dv:"):
        serial = s[3:].strip() or None
        return SourceSpec("dv", serial=serial)
    if s.startswith("tcp://"):
        host, port = parse_tcp(s)
        return SourceSpec("tcp", host=host, port=port)
    if "://" in s:
        raise ValueError(f"{s}: unknown scheme; a source is dv:, dv:SERIAL, tcp://HOST:PORT or "
                         "a recording path")
    return SourceSpec("file", path=s)


def parse_tcp(url: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` → ``(host, port)``.

    Raises:
        ValueError: without a host or with a port outside 1–65535.
    """
    rest = str(url)[len("tcp://"):] if str(url).startswith("tcp://") else str(url)
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{url}: expected tcp://HOST:PORT with a port in 1–65535")
    return host, int(port)


def parse_host_port(text: str, what: str) -> tuple[str, int]:
    """``HOST:PORT`` (e.g. ``--udp 127.0.0.1:9870``) → ``(host, port)``.

    Raises:
        ValueError: naming ``what`` when malformed.
    """
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{what} {text}: expected HOST:PORT with a port in 1–65535")
    return host.strip("[]"), int(port)


# ---- what receivers fill ----------------------------------------------------------------------


class Frame(NamedTuple):
    """A frame as the CNN sees it: ``seq`` (count from 1), capture time ``t_us`` (stream clock),
    RGB uint8 ``(H, W, 3)`` ``rgb``, and ``receive_ns`` (wall clock)."""

    seq: int
    t_us: int
    rgb: np.ndarray
    receive_ns: int


class FrameSlot:
    """The newest frame only (older ones are overwritten: the CNN takes the newest when idle);
    thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self.received = 0

    def put(self, t_us: int, rgb: np.ndarray, receive_ns: int) -> None:
        """Stores a frame (``rgb`` uint8 ``(H, W, 3)``, ``t_us`` µs, ``receive_ns`` ns)."""
        with self._lock:
            self.received += 1
            self._frame = Frame(self.received, int(t_us), rgb, int(receive_ns))

    def newest(self) -> Frame | None:
        """The newest frame, or ``None`` before the first."""
        with self._lock:
            return self._frame


class ImuBuffer:
    """Recent gyro readings (rad/s, IMU axes) with their times; thread-safe and bounded.

    Args:
        maxlen: readings kept.
    """

    def __init__(self, maxlen: int = 20_000) -> None:
        self._lock = threading.Lock()
        self._t: deque[int] = deque(maxlen=maxlen)
        self._g: deque[tuple[float, float, float]] = deque(maxlen=maxlen)
        self.received = 0

    def add(self, t_us, gyro_rad_s) -> None:
        """Appends readings: ``t_us`` ``(N,)`` µs, ``gyro_rad_s`` ``(N, 3)`` rad/s."""
        t = np.asarray(t_us, dtype=np.int64).reshape(-1)
        g = np.asarray(gyro_rad_s, dtype=np.float64).reshape(-1, 3)
        with self._lock:
            for ti, gi in zip(t.tolist(), g.tolist(), strict=True):
                if self._t and ti < self._t[-1]:
                    continue  # out of order: keep the stream non-decreasing
                self._t.append(ti)
                self._g.append((gi[0], gi[1], gi[2]))
            self.received += int(t.size)

    def held(self, t_us: int) -> tuple[float, float, float] | None:
        """The reading held at ``t_us`` (the latest at or before it, else the oldest kept), or
        ``None`` before any reading."""
        with self._lock:
            if not self._t:
                return None
            ts = self._t
            if ts[-1] <= t_us:
                return self._g[-1]
            i = int(np.searchsorted(np.fromiter(ts, dtype=np.int64, count=len(ts)), t_us,
                                    side="right")) - 1
            return self._g[max(i, 0)]


@dataclass
class SourceInfo:
    """What a source offers.

    Attributes:
        name: for messages (the URL, the camera's name, the file).
        sensor_size: ``(W, H)`` of the event sensor, px.
        has_frames: frames will come.
        has_imu: gyro readings will come.
        intrinsics: the event camera's intrinsics, or ``None`` (unknown).
        lossless: the source may be slowed (a recording replayed as fast as possible): the
            queue then waits instead of dropping.
    """

    name: str
    sensor_size: tuple[int, int]
    has_frames: bool
    has_imu: bool
    intrinsics: Any = None
    lossless: bool = False


class LiveSource:
    """Base of the sources: receiver threads started by :meth:`start`, stopped by
    :meth:`stop`; :attr:`error` holds a receiver's failure (it also ends the stream)."""

    info: SourceInfo

    def __init__(self) -> None:
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._running = 0
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self._queue: BatchQueue | None = None

    def start(self, queue: BatchQueue, frames: FrameSlot, imu: ImuBuffer) -> None:
        """Starts the receivers."""
        self._queue = queue
        self._start(queue, frames, imu)

    def _start(self, queue: BatchQueue, frames: FrameSlot, imu: ImuBuffer) -> None:
        raise NotImplementedError

    def _spawn(self, target, *args, events: bool = True) -> None:
        def body():
            try:
                target(*args)
            except BaseException as exc:  # noqa: BLE001 - reported by the runtime
                if self.error is None and not self._stop.is_set():
                    self.error = exc
                if self._queue is not None:
                    self._queue.close()
            finally:
                if events and self._queue is not None:
                    self._queue.close()

        t = threading.Thread(target=body, daemon=True, name=f"spikefuse-recv-{len(self._threads)}")
        self._threads.append(t)
        t.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stops the receivers (waits up to ``timeout_s`` s for them)."""
        self._stop.set()
        if self._queue is not None:
            self._queue.close()
        for t in self._threads:
            t.join(timeout_s)
        self._close()

    def _close(self) -> None:
        pass


# ---- dv-processing inputs ---------------------------------------------------------------------


def import_dv():
    """dv-processing, or a ValueError saying how to install it."""
    try:
        import dv_processing as dv
    except ImportError:
        raise ValueError("live sources need dv-processing: pip install dv-processing "
                         "(or spikefuse[aedat])") from None
    return dv


def dv_events(store) -> np.ndarray:
    """A ``dv.EventStore`` as an ``EVENT_DTYPE`` array (polarity ``True`` → 1)."""
    from spikefuse.events.types import EVENT_DTYPE

    raw = store.numpy()
    out = np.empty(raw.size, dtype=EVENT_DTYPE)
    out["t"] = raw["timestamp"]
    out["x"] = raw["x"]
    out["y"] = raw["y"]
    out["p"] = raw["polarity"]
    return out


def dv_frame_rgb(image: np.ndarray) -> np.ndarray:
    """A dv frame image (grayscale, or B, G, R[, A]) as RGB uint8 ``(H, W, 3)``."""
    a = np.asarray(image)
    if a.dtype != np.uint8:
        a = np.clip(a / 256.0 if a.dtype == np.uint16 else a, 0, 255).astype(np.uint8)
    if a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 1):
        g = a.reshape(a.shape[0], a.shape[1])
        return np.repeat(g[:, :, None], 3, axis=2)
    return np.ascontiguousarray(a[:, :, 2::-1])


def dv_gyro(imu_vector) -> tuple[np.ndarray, np.ndarray]:
    """dv IMU readings → ``(t_us (N,), gyro (N, 3) rad/s)`` (dv stores deg/s)."""
    t = np.array([m.timestamp for m in imu_vector], dtype=np.int64)
    g = np.array([(m.gyroscopeX, m.gyroscopeY, m.gyroscopeZ) for m in imu_vector],
                 dtype=np.float64).reshape(-1, 3) * DEG_TO_RAD
    return t, g


def poll_dv_input(reader, stop: threading.Event, queue: BatchQueue | None,
                  frames: FrameSlot | None, imu: ImuBuffer | None) -> None:
    """Drains a dv-processing input (camera or network reader) until it stops or ``stop`` is
    set: event batches to ``queue``, frames to ``frames``, gyro readings to ``imu`` (each
    ``None`` to skip that stream)."""
    while not stop.is_set():
        got = False
        if queue is not None:
            store = reader.getNextEventBatch()
            if store is not None and store.size() > 0:
                now = time.monotonic_ns()
                queue.put(EventBatch(dv_events(store), now))
                got = True
        if frames is not None:
            fr = reader.getNextFrame()
            if fr is not None:
                frames.put(int(fr.timestamp), dv_frame_rgb(fr.image), time.monotonic_ns())
                got = True
        if imu is not None:
            vec = reader.getNextImuBatch()
            if vec is not None and len(vec):
                imu.add(*dv_gyro(vec))
                got = True
        if not got:
            if not reader.isRunning():
                return
            time.sleep(POLL_SLEEP_S if queue is not None else SLOW_POLL_SLEEP_S)


def probe_tcp(host: str, port: int, timeout_s: float, what: str = "") -> None:
    """Checks that something listens at ``host:port`` within ``timeout_s`` seconds.

    Raises:
        ValueError: ``nothing listening at tcp://host:port`` (refused, unreachable, timed out).
    """
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except TimeoutError:
        raise ValueError(f"{what}tcp://{host}:{port}: no connection within {timeout_s:g} s "
                         "(--connect-timeout)") from None
    except OSError as exc:
        raise ValueError(f"{what}nothing listening at tcp://{host}:{port} "
                         f"({exc.strerror or exc})") from None


def open_network_reader(host: str, port: int, timeout_s: float, what: str = ""):
    """A ``dv.io.NetworkReader`` connected to ``host:port``, within ``timeout_s`` seconds.

    Raises:
        ValueError: when nothing listens there, the connection or the stream's header does not
            come within the timeout, or dv-processing refuses it.
    """
    dv = import_dv()
    probe_tcp(host, port, timeout_s, what)
    box: dict = {}

    def connect():
        try:
            box["reader"] = dv.io.NetworkReader(host, int(port))
        except Exception as exc:  # noqa: BLE001 - turned into a ValueError below
            box["error"] = exc

    t = threading.Thread(target=connect, daemon=True, name="spikefuse-connect")
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise ValueError(f"{what}tcp://{host}:{port}: no dv-processing stream header within "
                         f"{timeout_s:g} s (--connect-timeout); is it a NetworkWriter?")
    if "error" in box:
        msg = " ".join(str(box["error"]).split("[")[0].split())
        raise ValueError(f"{what}tcp://{host}:{port}: dv-processing cannot read the stream: "
                         f"{msg}")
    return box["reader"]


class NetworkSource(LiveSource):
    """A dv-processing network event stream, with optional frame and IMU streams.

    Args:
        host, port: the event stream's server.
        frames_url: ``tcp://HOST:PORT`` of a frame stream, or ``None``.
        imu_url: ``tcp://HOST:PORT`` of an IMU stream, or ``None``.
        connect_timeout_s: the most seconds each connection may take.

    Raises:
        ValueError: when a connection fails or a stream is not what it should be.
    """

    def __init__(self, host: str, port: int, frames_url: str | None = None,
                 imu_url: str | None = None, connect_timeout_s: float = 5.0) -> None:
        super().__init__()
        self._readers = []
        url = f"tcp://{host}:{port}"
        ev = open_network_reader(host, port, connect_timeout_s)
        self._readers.append(ev)
        if not ev.isEventStreamAvailable():
            raise ValueError(f"{url}: the stream carries no events (frames and IMU streams are "
                             "--frames / --imu)")
        res = ev.getEventResolution()
        if res is None:
            raise ValueError(f"{url}: the event stream states no resolution")
        self._events = ev
        self._frames = self._side_stream(frames_url, "--frames", "frames",
                                         connect_timeout_s)
        self._imu = self._side_stream(imu_url, "--imu", "IMU data", connect_timeout_s)
        self.info = SourceInfo(url, (int(res[0]), int(res[1])),
                               has_frames=self._frames is not None, has_imu=self._imu is not None)

    def _side_stream(self, url: str | None, option: str, what: str, timeout_s: float):
        """The reader of a ``--frames`` / ``--imu`` stream (``None`` without one), checked to
        carry ``what``."""
        if url is None:
            return None
        host, port = parse_tcp(url)
        reader = open_network_reader(host, port, timeout_s, f"{option} ")
        available = (reader.isFrameStreamAvailable() if option == "--frames"
                     else reader.isImuStreamAvailable())
        if not available:
            raise ValueError(f"{option} {url}: the stream carries no {what}")
        self._readers.append(reader)
        return reader

    def _start(self, queue, frames, imu):
        self._spawn(poll_dv_input, self._events, self._stop, queue, None, None)
        if self._frames is not None:
            self._spawn(poll_dv_input, self._frames, self._stop, None, frames, None, events=False)
        if self._imu is not None:
            self._spawn(poll_dv_input, self._imu, self._stop, None, None, imu, events=False)

    def _close(self):
        self._readers.clear()


class CameraSource(LiveSource):
    """A camera through dv-processing (its events, and frames and IMU when it has them).

    Args:
        serial: the camera's serial number, or ``None`` for the first found.

    Raises:
        ValueError: when no camera (or none with that serial number) is connected, or it cannot
            be opened.
    """

    def __init__(self, serial: str | None = None) -> None:
        super().__init__()
        dv = import_dv()
        try:
            found = list(dv.io.camera.discover())
        except Exception as exc:  # noqa: BLE001 - libusb errors
            raise ValueError(f"dv: cannot list cameras: {' '.join(str(exc).split())}") from None
        if not found:
            raise ValueError("dv: no camera connected (dv-processing found none)")
        serials = [str(getattr(d, "serialNumber", "")) for d in found]
        if serial is not None and serial not in serials:
            raise ValueError(f"dv:{serial}: no camera with that serial number; connected: "
                             f"{', '.join(s for s in serials if s) or 'none readable'}")
        try:
            cam = dv.io.camera.open(serial) if serial is not None else dv.io.camera.open()
        except Exception as exc:  # noqa: BLE001 - libusb errors
            raise ValueError(f"dv:{serial or ''}: cannot open the camera: "
                             f"{' '.join(str(exc).split())}") from None
        res = cam.getEventResolution()
        if res is None or not cam.isEventStreamAvailable():
            raise ValueError(f"{cam.getCameraName()}: the camera has no event stream")
        self._cam = cam
        self.info = SourceInfo(str(cam.getCameraName()), (int(res[0]), int(res[1])),
                               has_frames=bool(cam.isFrameStreamAvailable()),
                               has_imu=bool(cam.isImuStreamAvailable()))

    def _start(self, queue, frames, imu):
        self._spawn(poll_dv_input, self._cam, self._stop, queue,
                    frames if self.info.has_frames else None, imu if self.info.has_imu else None)

    def _close(self):
        self._cam = None


# ---- recordings -------------------------------------------------------------------------------


def replay_schedule(t_first_us: int, t_last_us: int, batch_us: int) -> np.ndarray:
    """Batch boundaries of a replay: ``t_first, t_first + batch_us, …`` past ``t_last`` (µs)."""
    n = (int(t_last_us) - int(t_first_us)) // int(batch_us) + 1
    return int(t_first_us) + np.arange(n + 1, dtype=np.int64) * int(batch_us)


class ReplaySource(LiveSource):
    """A recording replayed as a live stream, in batches of ``batch_us`` of its clock.

    With ``realtime`` a batch is released when the wall clock reaches its end on the replay's
    clock (``speed``× the recording's; frames and gyro readings likewise at their times);
    without it batches go as fast as the filter takes them (the queue then waits, nothing is
    dropped).

    Args:
        path: the recording (any input of :func:`spikefuse.events.open_recording`).
        realtime: replay at the recording's pace.
        speed: with ``realtime``, how many times faster than the recording (> 0).
        batch_us: the replay's batch duration, µs (> 0).
        reader_kwargs: passed to :func:`~spikefuse.events.open_recording`.

    Raises:
        ValueError: when the recording cannot be read or has no events.
    """

    def __init__(self, path: str | Path, realtime: bool = True, speed: float = 1.0,
                 batch_us: int = 1000, **reader_kwargs) -> None:
        super().__init__()
        from spikefuse.events import open_recording

        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"--speed must be > 0; got {speed}")
        if int(batch_us) < 1:
            raise ValueError(f"--batch-us must be ≥ 1; got {batch_us}")
        self._rec = open_recording(path, **reader_kwargs)
        rec = self._rec
        if rec.events.t_first_us is None:
            rec.close()
            raise ValueError(f"{path}: the recording has no events")
        self.realtime = bool(realtime)
        self.speed = float(speed)
        self.batch_us = int(batch_us)
        self.info = SourceInfo(Path(path).name, tuple(rec.sensor_size),
                               has_frames=rec.frames is not None,
                               has_imu=rec.imu is not None and rec.self_velocity is None,
                               intrinsics=rec.intrinsics, lossless=not self.realtime)

    @property
    def recording(self):
        """The open recording."""
        return self._rec

    def _start(self, queue, frames, imu):
        self._spawn(self._replay, queue, frames, imu)

    def _wait_until(self, wall_ns: int) -> bool:
        while True:
            left = wall_ns - time.monotonic_ns()
            if left <= 0:
                return not self._stop.is_set()
            if self._stop.wait(min(left, 50_000_000) / 1e9):
                return False

    def _replay(self, queue: BatchQueue, frames: FrameSlot, imu: ImuBuffer) -> None:
        rec = self._rec
        t_first = int(rec.events.t_first_us)
        bounds = replay_schedule(t_first, int(rec.events.t_last_us), self.batch_us)
        f_t = np.asarray(rec.frames.t_us) if rec.frames is not None else np.zeros(0, np.int64)
        g_t = np.asarray(rec.imu.t_us) if self.info.has_imu else np.zeros(0, np.int64)
        fi = gi = 0
        wall0 = time.monotonic_ns()
        for b0, b1 in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
            if self.realtime and not self._wait_until(
                    wall0 + int(round((b1 - t_first) * 1000 / self.speed))):
                return
            if self._stop.is_set():
                return
            if self.info.has_imu:
                gj = int(np.searchsorted(g_t, b1, side="left"))
                if gj > gi:
                    imu.add(g_t[gi:gj], rec.imu.gyro[gi:gj])
                    gi = gj
            if f_t.size:
                fj = int(np.searchsorted(f_t, b1, side="left"))
                if fj > fi:  # the newest frame captured in this batch (older ones are skipped)
                    from spikefuse.events.numpy_io import frame_at

                    frames.put(int(f_t[fj - 1]), frame_at(rec.frames.values, fj - 1, "frames"),
                               time.monotonic_ns())
                    fi = fj
            ev = rec.events.read_time(b0, b1)
            if ev.size:
                queue.put(EventBatch(np.ascontiguousarray(ev), time.monotonic_ns()))

    def _close(self):
        self._rec.close()


def open_source(spec: SourceSpec, *, frames_url: str | None = None, imu_url: str | None = None,
                connect_timeout_s: float = 5.0, realtime: bool = False, speed: float = 1.0,
                batch_us: int = 1000, reader_kwargs: dict | None = None) -> LiveSource:
    """Opens the source a :class:`SourceSpec` names.

    Raises:
        ValueError: on options that do not fit the source, or when it cannot be opened.
    """
    if spec.kind != "tcp" and (frames_url is not None or imu_url is not None):
        raise ValueError("--frames and --imu are extra streams of a tcp:// source")
    if spec.kind != "file" and (realtime or speed != 1.0):
        raise ValueError("--realtime and --speed are for a recording (a live source has its "
                         "own pace)")
    if spec.kind == "tcp":
        return NetworkSource(spec.host, spec.port, frames_url, imu_url, connect_timeout_s)
    if spec.kind == "dv":
        return CameraSource(spec.serial)
    if not Path(spec.path).exists():
        raise ValueError(f"{spec.path} does not exist (a source is dv:, dv:SERIAL, "
                         "tcp://HOST:PORT or a recording)")
    return ReplaySource(spec.path, realtime, speed, batch_us, **(reader_kwargs or {}))


__all__ = ["CameraSource", "EventBatch", "Frame", "FrameSlot", "ImuBuffer", "LiveSource",
           "NetworkSource", "ReplaySource", "SourceInfo", "SourceSpec", "dv_events",
           "dv_frame_rgb", "dv_gyro", "open_network_reader", "open_source", "parse_host_port",
           "parse_source", "parse_tcp", "poll_dv_input", "probe_tcp", "replay_schedule"]
