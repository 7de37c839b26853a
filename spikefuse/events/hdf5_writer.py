"""Writing the project's HDF5 recording format (its layout:
:mod:`spikefuse.events.hdf5`).

:class:`Hdf5RecordingWriter` appends events block by block (chunked, compressed, indexed by
time) and the slow streams as they come, so a simulator or a converter writes a long
recording in bounded memory; :func:`write_hdf5` writes a whole recording and
:func:`convert_to_hdf5` any input :func:`~spikefuse.events.readers.open_recording` reads.
A file appears under its final name only once complete; a failed write (e.g. a full disk)
raises one error and leaves nothing behind.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from spikefuse.events.hdf5 import (
    _COMPRESSIONS,
    _EVENT_FIELD_DTYPES,
    _INDEX_FLUSH_ENTRIES,
    _MAX_INDEX_ENTRIES,
    DEFAULT_CHUNK_EVENTS,
    DEFAULT_COMPRESSION,
    DEFAULT_CONVERT_BLOCK_US,
    DEFAULT_GZIP_LEVEL,
    DEFAULT_INDEX_US,
    FORMAT_NAME,
    FORMAT_VERSION,
    Hdf5EventSource,
    _check_positive_int,
)
from spikefuse.events.recording import (
    ArrayEventSource,
    CameraIntrinsics,
    GroundTruth,
    ImuData,
    Recording,
)
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import (
    as_events,
    check_sensor_size,
    validate_events,
)

# ---------------------------------------------------------------------------------------------
# writing


def _new_group(parent: h5py.Group, name: str) -> h5py.Group:
    """A group without timestamps or creation-order tracking, whatever the h5py version and
    its global configuration: the same recording always gives the same bytes."""
    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    return h5py.Group(h5py.h5g.create(parent.id, name.encode(), gcpl=gcpl))


def _new_dataset(group: h5py.Group, name: str, **kwargs) -> h5py.Dataset:
    """``group.create_dataset`` without timestamps or attribute-order tracking (see
    :func:`_new_group`)."""
    return group.create_dataset(name, track_times=False, track_order=False, **kwargs)


_OTHER_FORMATS = (".npz", ".npy", ".aedat4", ".mp4", ".avi", ".mov", ".mkv", ".csv", ".txt",
                  ".json", ".pt", ".ckpt", ".onnx")
"""Suffixes of other formats: an HDF5 file is never written under them."""


class _GuardedFile(io.RawIOBase):
    """The file libhdf5 writes through (h5py's ``fileobj`` driver), absorbing write errors.

    libhdf5 does not survive a failed write: once a write has failed (a full disk), closing the
    file fails too and releasing its objects afterwards crashes the process (SIGSEGV, seen with
    h5py 3.16 / libhdf5 2.0). So a failing write is recorded here and reported to libhdf5 as
    done; every later write is dropped, libhdf5 closes cleanly, and :meth:`check` raises the
    recorded error for the writer to report (the temporary file is then deleted).

    Args:
        path: the new (temporary) file, created exclusively.
        final: the output it becomes, named in the error.
    """

    def __init__(self, path: Path, final: Path):
        super().__init__()
        self.path = Path(path)
        self.final = Path(final)
        self._f = open(self.path, "x+b", buffering=0)  # noqa: SIM115 - closed by close()
        self.error: OSError | None = None

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        return self._f.readinto(b)

    def write(self, b) -> int:
        n = memoryview(b).nbytes
        if self.error is None:
            try:
                view = memoryview(b).cast("B")
                done = 0
                while done < n:
                    done += self._f.write(view[done:])
            except OSError as exc:
                self.error = exc
        return n

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def truncate(self, size: int | None = None) -> int:
        if self.error is None:
            try:
                return self._f.truncate(size)
            except OSError as exc:
                self.error = exc
        return self._f.tell() if size is None else size

    def flush(self) -> None:
        pass

    def sync(self) -> None:
        """Forces the written bytes to disk (``fsync``); a failure is recorded and raised."""
        try:
            os.fsync(self._f.fileno())
        except OSError as exc:
            self.error = self.error or exc
        self.check()

    def check(self) -> None:
        """Raises the first write error, if any.

        Raises:
            OSError: its errno kept, naming the file.
        """
        if self.error is not None:
            exc = self.error
            raise OSError(exc.errno, f"cannot write {self.final}: {exc.strerror or exc}; "
                                     "nothing was written")

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()
        super().close()


class Hdf5RecordingWriter:
    """Writes a recording to the project's HDF5 format piece by piece, in bounded memory.

    The file is written under a temporary name in the target's folder
    (``.<name>.tmp-<pid>-<random>.h5``, :mod:`spikefuse.events.staging`) and moved onto
    ``path`` only by :meth:`close`, so an interrupted write never leaves a half file under the
    target name; leaving a ``with`` block on an exception (or calling :meth:`abort`) deletes the
    temporary file, and the next writer of ``path`` removes those of killed runs. A new
    ``path`` is created exclusively: of two writers of the same new file the second fails.

    Events are buffered up to ``chunk_events`` and written in whole chunks; the time index is
    built as they arrive. Depth maps and frames can be appended one at a time; the other streams
    are small and set at once.

    Example::

        with Hdf5RecordingWriter("rec.h5", (640, 480)) as w:
            for block in blocks:
                w.append_events(block)
            w.set_imu(imu)

    Args:
        path: target file (``.h5``).
        sensor_size: ``(W, H)`` of the event sensor in px.
        overwrite: replace an existing file at ``path`` (only when :meth:`close` succeeds).
        chunk_events: events per chunk of the event datasets.
        compression: ``"blosc-lz4"`` (default), ``"gzip"``, ``"lzf"`` or ``None``; also used for
            depth and frames.
        compression_opts: gzip level (default 1); ignored otherwise.
        shuffle: apply HDF5's byte-shuffle filter before compressing (default on).
        index_us: time-index bin in µs.
        t_index0_us: time of index entry 0 in µs; the first event's time when ``None`` (it must
            not be later than the first event).
        provenance: initial provenance strings (see :meth:`update_provenance`).
        intrinsics: event-camera intrinsics, or ``None``.

    Raises:
        ValueError: when ``path`` exists and ``overwrite`` is false, is a folder, or its folder
            is missing; or a setting is invalid.
    """

    def __init__(
        self,
        path: str | Path,
        sensor_size: tuple[int, int],
        *,
        overwrite: bool = False,
        chunk_events: int = DEFAULT_CHUNK_EVENTS,
        compression: str | None = DEFAULT_COMPRESSION,
        compression_opts: int | None = None,
        shuffle: bool = True,
        index_us: int = DEFAULT_INDEX_US,
        t_index0_us: int | None = None,
        provenance: Mapping[str, Any] | None = None,
        intrinsics: CameraIntrinsics | None = None,
    ):
        self.path = Path(path)
        if self.path.suffix.lower() in _OTHER_FORMATS:
            raise ValueError(f"{self.path}: a {self.path.suffix} name for an HDF5 file (it could "
                             "not be opened as what its name says); use .h5 or .hdf5")
        self.sensor_size = check_sensor_size(sensor_size)
        self.overwrite = bool(overwrite)
        self._chunk = _check_positive_int(chunk_events, "chunk_events")
        self._index_us = _check_positive_int(index_us, "index_us")
        if compression not in _COMPRESSIONS:
            raise ValueError(f"compression must be one of {_COMPRESSIONS}; got {compression!r}")
        if compression == "gzip":
            level = DEFAULT_GZIP_LEVEL if compression_opts is None else compression_opts
            if isinstance(level, bool) or level not in range(10):
                raise ValueError(f"gzip compression_opts must be a level 0…9; got {level!r}")
        else:
            level = None
        if compression == "blosc-lz4":
            import hdf5plugin

            self._filters = dict(
                hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE)
            )
        else:
            self._filters = {
                "compression": compression,
                "compression_opts": level,
                "shuffle": bool(shuffle) and compression is not None,
            }
        self._t_index0 = None if t_index0_us is None else int(t_index0_us)
        if self.path.is_dir():
            raise ValueError(f"{self.path} is a folder; give a file path for the recording")
        if self.path.exists() and not self.overwrite:
            raise ValueError(f"{self.path} exists; pass overwrite=True to replace it")
        if not self.path.parent.is_dir():
            raise ValueError(f"{self.path}: the folder {self.path.parent} does not exist")
        from spikefuse.events.staging import remove_stale_temps, temp_name

        remove_stale_temps(self.path)
        self._tmp = temp_name(self.path)
        try:
            self._io = _GuardedFile(self._tmp, self.path)
        except OSError as exc:
            raise ValueError(f"{self.path}: cannot create {self._tmp}: {exc}") from exc
        try:
            self._file = h5py.File(self._io, "w", track_order=False)
        except Exception as exc:
            self._io.close()
            self._tmp.unlink(missing_ok=True)
            raise ValueError(f"{self.path}: cannot create {self._tmp}: {exc}") from exc
        self._closed = False
        try:
            self._init_layout()
            if provenance:
                self.update_provenance(provenance)
            if intrinsics is not None:
                self.set_intrinsics(intrinsics)
        except BaseException:
            self.abort()
            raise

    # -- layout ---------------------------------------------------------------------------------

    def _init_layout(self) -> None:
        f = self._file
        f.attrs["format"] = FORMAT_NAME
        f.attrs["version"] = FORMAT_VERSION
        f.attrs["sensor_width"] = self.sensor_size[0]
        f.attrs["sensor_height"] = self.sensor_size[1]
        _new_group(f, "provenance")
        g = _new_group(f, "events")
        self._ev = {}
        for name, dtype in _EVENT_FIELD_DTYPES.items():
            self._ev[name] = _new_dataset(
                g, name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(self._chunk,),
                **self._filters,
            )
        self._index = _new_dataset(
            g, "index", shape=(0,), maxshape=(None,), dtype=np.int64,
            chunks=(_INDEX_FLUSH_ENTRIES,), **self._filters,
        )
        self._pending: list[np.ndarray] = []
        self._pending_n = 0
        self._n_written = 0
        self._n_appended = 0
        self._last_t: int | None = None
        self._next_k = 0
        self._index_pending: list[np.ndarray] = []
        self._index_pending_n = 0
        self._index_written = 0
        self._streams_set: set[str] = set()
        self._appended: dict[str, dict[str, Any]] = {}

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the writer is closed")

    def _create_stream(self, name: str) -> h5py.Group:
        self._check_open()
        self._io.check()
        if name in self._streams_set:
            raise ValueError(f"{self.path}: {name} was already written")
        self._streams_set.add(name)
        return _new_group(self._file, name)

    # -- events ---------------------------------------------------------------------------------

    @property
    def num_events(self) -> int:
        """Events appended so far."""
        return self._n_appended

    def append_events(self, events: np.ndarray) -> None:
        """Appends events; they must continue the stream in time.

        Args:
            events: structured event array (converted with
                :func:`~spikefuse.events.types.as_events`), sorted by ``t`` (µs), coordinates
                inside the sensor, its first timestamp not before the last one appended.

        Raises:
            ValueError: on invalid events or events that go back in time.
        """
        self._check_open()
        try:
            ev = validate_events(as_events(events), self.sensor_size)
        except ValueError as exc:
            raise ValueError(f"{self.path}: append_events: {exc}") from exc
        if ev.size == 0:
            return
        t = ev["t"]
        t_first, t_last = int(t[0]), int(t[-1])
        if self._last_t is not None and t_first < self._last_t:
            raise ValueError(
                f"{self.path}: append_events: events must continue in time; the first new event "
                f"has t={t_first} µs, before the last appended t={self._last_t} µs"
            )
        if self._t_index0 is None:
            self._t_index0 = t_first
        elif self._n_appended == 0 and self._t_index0 > t_first:
            raise ValueError(
                f"{self.path}: t_index0_us={self._t_index0} µs is after the first event "
                f"(t={t_first} µs)"
            )
        self._extend_index(t, t_last)
        self._last_t = t_last
        self._n_appended += ev.size
        self._pending.append(ev.copy())  # the caller may reuse its buffer before the flush
        self._pending_n += ev.size
        if self._pending_n >= self._chunk:
            self._flush_events(final=False)
        self._io.check()

    def _extend_index(self, t: np.ndarray, t_last: int) -> None:
        t0, iu = self._t_index0, self._index_us
        k_end = (t_last - t0) // iu + 1
        if k_end + 1 > _MAX_INDEX_ENTRIES:
            raise ValueError(
                f"{self.path}: the time index would need {k_end + 1} entries of {iu} µs (events "
                f"span {t_last - t0} µs); use a larger index_us"
            )
        for a in range(self._next_k, k_end, _INDEX_FLUSH_ENTRIES):
            b = min(k_end, a + _INDEX_FLUSH_ENTRIES)
            edges = t0 + iu * np.arange(a, b, dtype=np.int64)
            idx = np.searchsorted(t, edges, side="left").astype(np.int64) + self._n_appended
            self._index_pending.append(idx)
            self._index_pending_n += idx.size
            if self._index_pending_n >= _INDEX_FLUSH_ENTRIES:
                self._flush_index()
        self._next_k = max(self._next_k, k_end)

    def _flush_index(self) -> None:
        if not self._index_pending:
            return
        idx = np.concatenate(self._index_pending)
        n0 = self._index_written
        self._index.resize((n0 + idx.size,))
        self._index[n0:] = idx
        self._index_written += idx.size
        self._index_pending, self._index_pending_n = [], 0

    def _flush_events(self, final: bool) -> None:
        if not self._pending:
            return
        n_out = self._pending_n if final else self._pending_n - self._pending_n % self._chunk
        ev = self._pending[0] if len(self._pending) == 1 else np.concatenate(self._pending)
        piece = 8 * self._chunk
        for a in range(0, n_out, piece):
            self._write_events(ev[a : min(n_out, a + piece)])
        rest = ev[n_out:]
        self._pending = [rest.copy()] if rest.size else []
        self._pending_n = rest.size

    def _write_events(self, ev: np.ndarray) -> None:
        n0, n1 = self._n_written, self._n_written + ev.size
        for name, ds in self._ev.items():
            ds.resize((n1,))
            ds[n0:n1] = np.ascontiguousarray(ev[name])
        self._n_written = n1

    # -- slow streams ---------------------------------------------------------------------------

    def set_imu(self, imu: ImuData) -> None:
        """Writes the IMU readings (``t_us`` µs, gyro rad/s, accel m/s²)."""
        if not isinstance(imu, ImuData):
            raise ValueError(f"set_imu expects ImuData; got {type(imu).__name__}")
        g = self._create_stream("imu")
        _new_dataset(g, "t_us", data=imu.t_us.astype(np.int64))
        _new_dataset(g, "gyro", data=imu.gyro.astype(np.float64))
        if imu.accel is not None:
            _new_dataset(g, "accel", data=imu.accel.astype(np.float64))

    def _set_vector_series(self, name: str, series: SampleHoldSeries, width: int,
                           unit: str) -> None:
        """Writes a series of ``(N, width)`` float64 readings as ``/<name>/{t_us, v}``."""
        if not isinstance(series, SampleHoldSeries):
            raise ValueError(f"set_{name} expects a SampleHoldSeries; got "
                             f"{type(series).__name__}")
        v = np.asarray(series.values[:], dtype=np.float64)
        if v.shape != (len(series), width):
            raise ValueError(f"{name} readings must be (N, {width}) {unit}; got {v.shape}")
        g = self._create_stream(name)
        _new_dataset(g, "t_us", data=series.t_us)
        _new_dataset(g, "v", data=v)

    def set_self_velocity(self, series: SampleHoldSeries) -> None:
        """Writes the self-velocity series: ``(v_h, v_v)`` px/s per reading, ``(N, 2)``."""
        self._set_vector_series("self_velocity", series, 2, "px/s")

    def set_linear_velocity(self, series: SampleHoldSeries) -> None:
        """Writes the camera's linear velocity: ``(T_x, T_y, T_z)`` m/s in camera axes per
        reading, ``(N, 3)``, as ``/linear_velocity/{t_us, v}``.

        Raises:
            ValueError: for anything but a :class:`SampleHoldSeries` of ``(N, 3)`` readings,
                or when it was already written.
        """
        self._set_vector_series("linear_velocity", series, 3, "m/s")

    def set_ground_truth(self, gt: GroundTruth) -> None:
        """Writes the target ground truth (centre px, box px, visibility, distance m)."""
        if not isinstance(gt, GroundTruth):
            raise ValueError(f"set_ground_truth expects GroundTruth; got {type(gt).__name__}")
        g = self._create_stream("ground_truth")
        _new_dataset(g, "t_us", data=gt.t_us)
        _new_dataset(g, "center", data=gt.center)
        _new_dataset(g, "box", data=gt.box)
        _new_dataset(g, "visible", data=gt.visible.astype(bool))
        _new_dataset(g, "distance_m", data=gt.distance_m)
        if gt.labelled_until_us is not None:
            g.attrs["labelled_until_us"] = int(gt.labelled_until_us)

    def set_intrinsics(self, intrinsics: CameraIntrinsics) -> None:
        """Writes the event camera's intrinsics as attributes of ``/camera``."""
        if not isinstance(intrinsics, CameraIntrinsics):
            raise ValueError(
                f"set_intrinsics expects CameraIntrinsics; got {type(intrinsics).__name__}"
            )
        g = self._create_stream("camera")
        for name in ("fx", "fy", "cx", "cy"):
            g.attrs[name] = float(getattr(intrinsics, name))
        g.attrs["width"] = int(intrinsics.width)
        g.attrs["height"] = int(intrinsics.height)
        g.attrs["distortion"] = np.asarray(intrinsics.distortion, dtype=np.float64)

    def update_provenance(self, provenance: Mapping[str, Any]) -> None:
        """Adds provenance entries (values are stored as strings; keys must be non-empty)."""
        self._check_open()
        g = self._file["provenance"]
        for key, value in dict(provenance).items():
            if not isinstance(key, str) or not key:
                raise ValueError(f"provenance keys must be non-empty strings; got {key!r}")
            g.attrs[key] = value if isinstance(value, str) else str(value)

    def set_depth(self, series: SampleHoldSeries) -> None:
        """Writes depth maps (m, ``(N, H, W)`` aligned to the sensor) one map at a time, so a
        lazy on-disk series is copied in bounded memory. Stored as float32."""
        if not isinstance(series, SampleHoldSeries):
            raise ValueError(f"set_depth expects a SampleHoldSeries; got {type(series).__name__}")
        if "depth" in self._appended or "depth" in self._streams_set:
            raise ValueError(f"{self.path}: depth was already written")
        for i in range(len(series)):
            self.append_depth(int(series.t_us[i]), series.values[i])

    def append_depth(self, t_us: int, depth: np.ndarray) -> None:
        """Appends one depth map (m, ``(H, W)``) taken at ``t_us`` µs (non-decreasing)."""
        width, height = self.sensor_size
        d = np.asarray(depth, dtype=np.float32)
        if d.shape != (height, width):
            raise ValueError(
                f"depth maps must be (H, W) = {(height, width)} aligned to the sensor; got "
                f"{d.shape}"
            )
        self._append_slow("depth", "values", t_us, d)

    def set_frames(self, series: SampleHoldSeries) -> None:
        """Writes RGB frames (uint8 ``(N, H, W, 3)``) one at a time into ``/frames/rgb``."""
        if not isinstance(series, SampleHoldSeries):
            raise ValueError(f"set_frames expects a SampleHoldSeries; got {type(series).__name__}")
        if "frames" in self._appended or "frames" in self._streams_set:
            raise ValueError(f"{self.path}: frames were already written")
        for i in range(len(series)):
            self.append_frame(int(series.t_us[i]), series.values[i])

    def append_frame(self, t_us: int, rgb: np.ndarray) -> None:
        """Appends one RGB frame (uint8 ``(H, W, 3)``) taken at ``t_us`` µs (non-decreasing)."""
        f = np.asarray(rgb)
        if f.ndim != 3 or f.shape[2] != 3:
            raise ValueError(f"frames must be RGB (H, W, 3); got shape {f.shape}")
        if f.dtype != np.uint8:
            if f.dtype.kind not in "iu" or f.size and (f.min() < 0 or f.max() > 255):
                raise ValueError(f"frames must be uint8 RGB; got dtype {f.dtype}")
            f = f.astype(np.uint8)
        self._append_slow("frames", "rgb", t_us, f)

    def set_frames_video(self, video_path: str | Path, t_us, start_frame: int = 0) -> None:
        """Refers to a sibling video for the frames instead of embedding them.

        Args:
            video_path: the video file; stored relative to the HDF5 file's folder (attribute
                ``frames_video`` of ``/frames``) and, when given as an absolute path, as that
                too (``frames_video_absolute``: read when the relative one is missing, so the
                HDF5 file can move without its video).
            t_us: capture time of each frame in µs, shape ``(N,)``, non-decreasing; frame ``i``
                is video frame ``start_frame + i``.
            start_frame: the video frame of frame 0 (attribute ``frames_video_start``).
        """
        t = np.asarray(t_us)
        SampleHoldSeries(t, t, "frames")  # validates the timestamps
        start_frame = int(start_frame)
        if start_frame < 0:
            raise ValueError(f"start_frame must be ≥ 0; got {start_frame}")
        if "frames" in self._appended:
            raise ValueError(f"{self.path}: frames were already appended")
        video = Path(video_path)
        if video.is_absolute():
            rel = os.path.relpath(video, self.path.parent.resolve())
        else:
            rel = str(video)
        g = self._create_stream("frames")
        g.attrs["frames_video"] = Path(rel).as_posix()
        if video.is_absolute():
            g.attrs["frames_video_absolute"] = video.as_posix()
        g.attrs["frames_video_start"] = start_frame
        _new_dataset(g, "t_us", data=t.astype(np.int64))

    def _append_slow(self, stream: str, name: str, t_us, value: np.ndarray) -> None:
        self._check_open()
        t_us = int(t_us)
        state = self._appended.get(stream)
        if state is None:
            g = self._create_stream(stream)
            ds = _new_dataset(
                g, name, shape=(0,) + value.shape, maxshape=(None,) + value.shape,
                dtype=value.dtype, chunks=(1,) + value.shape, **self._filters,
            )
            state = self._appended[stream] = {"ds": ds, "t": [], "group": g}
        ds = state["ds"]
        if value.shape != ds.shape[1:]:
            raise ValueError(
                f"{stream}: every reading must have shape {ds.shape[1:]}; got {value.shape}"
            )
        if state["t"] and t_us < state["t"][-1]:
            raise ValueError(
                f"{stream}: timestamps must not decrease; got t={t_us} µs after "
                f"t={state['t'][-1]} µs"
            )
        n = ds.shape[0]
        ds.resize((n + 1,) + value.shape)
        ds[n] = value
        state["t"].append(t_us)
        self._io.check()

    # -- finishing ------------------------------------------------------------------------------

    def close(self) -> Path:
        """Finishes the file and renames it onto the target path.

        Returns:
            The target path.

        Raises:
            ValueError: when the target appeared meanwhile and ``overwrite`` is false (another
                run's file is never replaced; this one's is deleted).
            OSError: when the file could not be written (e.g. a full disk); nothing is left.
        """
        if self._closed:
            return self.path
        try:
            self._flush_events(final=True)
            if self._n_appended:
                # the entry after the last event's bin: one past the end
                self._index_pending.append(np.array([self._n_appended], dtype=np.int64))
            self._flush_index()
            self._index.attrs["index_us"] = self._index_us
            self._index.attrs["t_index0_us"] = 0 if self._t_index0 is None else self._t_index0
            for state in self._appended.values():
                _new_dataset(state["group"], "t_us", data=np.asarray(state["t"], np.int64))
            self._file.flush()
            self._file.close()
            self._closed = True
            self._io.check()
            self._io.sync()
            self._io.close()
        except BaseException:
            self.abort()
            raise
        from spikefuse.events.staging import publish

        try:
            publish(self._tmp, self.path, self.overwrite)
        finally:
            self._tmp.unlink(missing_ok=True)
        return self.path

    def abort(self) -> None:
        """Drops the temporary file; the target path is left untouched."""
        if not self._closed:
            self._closed = True
            try:
                self._file.close()
            except Exception:  # closing a broken file must not hide the original error
                pass
        io = getattr(self, "_io", None)
        if io is not None:
            io.close()
        try:
            self._tmp.unlink()
        except FileNotFoundError:
            pass

    def __enter__(self) -> Hdf5RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __del__(self):
        if getattr(self, "_closed", True) is False:
            try:
                self.abort()
            except Exception:
                pass


def _copy_events(source, writer: Hdf5RecordingWriter, block_us: int,
                 progress: Callable[[int, int], None] | None = None) -> None:
    """Appends every event of ``source`` to ``writer`` in bounded memory, calling
    ``progress(events copied, events in all)`` after each block."""
    total = int(source.num_events)

    def done() -> None:
        if progress is not None:
            progress(writer.num_events, total)

    if isinstance(source, ArrayEventSource):
        events = source.read_all()
        step = max(writer._chunk * 8, 1)
        for a in range(0, events.size, step):
            writer.append_events(events[a:a + step])
            done()
        return
    if isinstance(source, Hdf5EventSource):
        for block in source.iter_blocks():
            writer.append_events(block)
            done()
        return
    if source.num_events == 0:
        return
    for ep in source.iter_epochs(block_us, source.t_first_us, source.t_last_us):
        writer.append_events(ep.events)
        done()


def _write_recording(
    recording: Recording, writer: Hdf5RecordingWriter, block_us: int, frames: str,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    _copy_events(recording.events, writer, block_us, progress)
    if recording.imu is not None:
        writer.set_imu(recording.imu)
    if recording.self_velocity is not None:
        writer.set_self_velocity(recording.self_velocity)
    if recording.linear_velocity is not None:
        writer.set_linear_velocity(recording.linear_velocity)
    if recording.depth is not None:
        writer.set_depth(recording.depth)
    if recording.frames is not None and frames != "drop":
        if frames == "reference":
            from spikefuse.events.video import VideoFrames

            values = recording.frames.values
            if not isinstance(values, VideoFrames):
                raise ValueError(
                    "frames='reference' needs frames read from a video file (VideoFrames); "
                    f"these are {type(values).__name__}"
                )
            writer.set_frames_video(values.path.resolve(), recording.frames.t_us,
                                    values.start_frame)
        else:
            writer.set_frames(recording.frames)
    if recording.ground_truth is not None:
        writer.set_ground_truth(recording.ground_truth)
    if recording.intrinsics is not None:
        writer.set_intrinsics(recording.intrinsics)


def write_hdf5(
    recording: Recording,
    path: str | Path,
    *,
    overwrite: bool = False,
    chunk_events: int = DEFAULT_CHUNK_EVENTS,
    compression: str | None = DEFAULT_COMPRESSION,
    compression_opts: int | None = None,
    index_us: int = DEFAULT_INDEX_US,
    frames: str = "embed",
    block_us: int = DEFAULT_CONVERT_BLOCK_US,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Writes a whole recording to the project's HDF5 format.

    Events are copied block by block (in bounded memory when they are file-backed), depth maps
    and frames one at a time. The file appears under ``path`` only once complete.

    Args:
        recording: the recording; every stream, the intrinsics and the provenance are written.
        path: target ``.h5`` file.
        overwrite: replace an existing file.
        chunk_events: events per HDF5 chunk.
        compression: ``"blosc-lz4"`` (default), ``"gzip"`` (level 1 + shuffle), ``"lzf"`` or
            ``None``.
        compression_opts: gzip level.
        index_us: time-index bin (µs).
        frames: ``"embed"`` (copy into ``/frames/rgb``), ``"reference"`` (store the path of
            the video the frames come from, which must be a video-backed series) or ``"drop"``.
        block_us: time window (µs) for copying events from sources that are neither in memory
            nor HDF5.
        progress: called as ``progress(events written, events in all)`` after each block of
            events (e.g. a progress bar's update).

    Returns:
        The written path.

    Raises:
        ValueError: when ``path`` exists and ``overwrite`` is false (also when another writer
            created it meanwhile), or the recording is invalid; no file is left under ``path``
            then.
        OSError: when the file cannot be written (e.g. a full disk); nothing is left.
    """
    if not isinstance(recording, Recording):
        raise ValueError(f"write_hdf5 expects a Recording; got {type(recording).__name__}")
    if frames not in ("embed", "reference", "drop"):
        raise ValueError(f"frames must be 'embed', 'reference' or 'drop'; got {frames!r}")
    block_us = _check_positive_int(block_us, "block_us")
    with Hdf5RecordingWriter(
        path,
        recording.sensor_size,
        overwrite=overwrite,
        chunk_events=chunk_events,
        compression=compression,
        compression_opts=compression_opts,
        index_us=index_us,
        provenance=recording.provenance,
    ) as writer:
        _write_recording(recording, writer, block_us, frames, progress)
    return writer.path


def convert_to_hdf5(
    src_path: str | Path,
    out_path: str | Path,
    *,
    overwrite: bool = False,
    epoch_us: int = DEFAULT_CONVERT_BLOCK_US,
    compression: str | None = DEFAULT_COMPRESSION,
    frames: str = "embed",
    progress: Callable[[int, int], None] | None = None,
    **reader_kwargs,
) -> Path:
    """Converts any supported recording to the project's HDF5 format in bounded memory.

    Opens ``src_path`` with :func:`spikefuse.events.recording.open_recording` and streams it
    into :class:`Hdf5RecordingWriter`: events block by block (``epoch_us`` windows, or the HDF5
    reader's blocks), every other stream, the intrinsics and the ground truth; the provenance is
    kept and gains ``source=<src_path>`` (an earlier ``source`` moves to ``original_source``).
    This is what ``spikefuse convert IN OUT.h5`` calls.

    Args:
        src_path: input recording (any format ``open_recording`` reads).
        out_path: output ``.h5`` file.
        overwrite: replace an existing output file.
        epoch_us: window (µs) in which events are copied from non-HDF5 sources.
        compression: output compression (see :func:`write_hdf5`).
        frames: ``"embed"``, ``"reference"`` or ``"drop"`` (see :func:`write_hdf5`).
        progress: called as ``progress(events written, events in all)`` (see
            :func:`write_hdf5`).
        **reader_kwargs: options for the input's reader (e.g. ``sensor_size`` for DSEC).

    Returns:
        The written path.

    Raises:
        ValueError: when the input cannot be read or the output exists and ``overwrite`` is
            false; no file is left under ``out_path`` then.
    """
    from spikefuse.events.readers import open_recording

    src = Path(src_path)
    out = Path(out_path)
    if out.exists() and not overwrite:
        raise ValueError(f"{out} exists; pass overwrite=True to replace it")
    epoch_us = _check_positive_int(epoch_us, "epoch_us")
    rec = open_recording(src, **reader_kwargs)
    try:
        provenance = dict(rec.provenance)
        previous = provenance.get("source")
        if previous is not None and previous != str(src) and "original_source" not in provenance:
            provenance["original_source"] = previous
        provenance["source"] = str(src)
        recording = Recording(
            rec.events,
            rec.sensor_size,
            imu=rec.imu,
            self_velocity=rec.self_velocity,
            linear_velocity=rec.linear_velocity,
            depth=rec.depth,
            frames=rec.frames,
            ground_truth=rec.ground_truth,
            intrinsics=rec.intrinsics,
            provenance=provenance,
        )
        return write_hdf5(
            recording, out, overwrite=overwrite, compression=compression, frames=frames,
            block_us=epoch_us, progress=progress,
        )
    finally:
        rec.close()


__all__ = ["Hdf5RecordingWriter", "convert_to_hdf5", "write_hdf5"]
