"""NumPy event files (``.npy`` / ``.npz``), and the helpers every reader and writer shares.

``.npy``: one structured array with fields ``t`` (µs), ``x``, ``y`` (px) and optionally ``p``
(1 = ON, 0/-1 = OFF, or bool) of any integer widths and in any field order — tonic's arrays,
e.g. ``[('x', '<i2'), ('y', '<i2'), ('t', '<i8'), ('p', '<i1')]``, load as they are.

``.npz`` (what :func:`write_numpy` writes; every key but the events is optional)::

    events                 structured events (:data:`~spikefuse.events.types.EVENT_DTYPE` when
                           written here; any tonic-style structured array when read)
    sensor_size            int64 (2,): (W, H) in px (tonic's (W, H, P) is accepted)
    imu_t_us               int64 (N,) µs       imu_gyro  float64 (N, 3) rad/s
                                               imu_accel float64 (N, 3) m/s² (optional)
    self_velocity_t_us     int64 (N,) µs       self_velocity float64 (N, 2) (v_h, v_v) px/s
    depth_t_us             int64 (N,) µs       depth float32/64 (N, H, W) m
    frames_t_us            int64 (N,) µs       frames uint8 (N, H_f, W_f, 3) RGB
    gt_t_us                int64 (N,) µs       gt_center (N, 2) px, gt_box (N, 4) px (x, y, w, h),
                                               gt_visible (N,) bool, gt_distance_m (N,) m
    gt_labelled_until_us   int64 (1,) µs: end of the labelled span (optional)
    intrinsics             float64 (6,): fx, fy, cx, cy (px), width, height (px)
    intrinsics_distortion  float64 (K,): OpenCV distortion coefficients
    provenance_json        0-d unicode string: JSON object of provenance strings

When an archive has no ``events`` key, the events are its only structured array, or separate 1-D
``t``, ``x``, ``y`` (and ``p``) arrays. Arrays are read with ``allow_pickle=False`` semantics:
object arrays are refused, and every array's header is checked against the bytes actually
present before anything is allocated, so a corrupt or truncated file raises :class:`ValueError`
(naming the file and the problem) instead of allocating what a damaged header claims.

The sensor size is, in order: the ``sensor_size`` argument, the archive's ``sensor_size`` key,
else inferred as ``(max x + 1, max y + 1)`` — a lower bound on the real sensor; pass the
argument when it matters (it does for anything that builds per-pixel maps).

Shared helpers (used by :mod:`~spikefuse.events.aedat` and :mod:`~spikefuse.events.rpg` too):
:func:`frame_to_rgb`, :func:`check_output_path`, :func:`atomic_output`, :func:`checked_events`,
:func:`infer_sensor_size`, :func:`sensor_size_arg`, :func:`iter_event_windows`,
:func:`build_recording` and :func:`dropped_streams`.
"""

from __future__ import annotations

import json
import math
import os
import re
import warnings
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from spikefuse.events.recording import CameraIntrinsics, GroundTruth, ImuData, Recording
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import (
    DEFAULT_EPOCH_US,
    EVENT_DTYPE,
    as_events,
    check_sensor_size,
    empty_events,
    validate_events,
)

EVENT_WINDOW_US = 1_000_000
"""Time window (µs) in which writers pull events from a (possibly on-disk) event source."""

_MAX_NPY_HEADER = 100_000
"""Largest ``.npy`` header accepted (bytes); numpy's own default limit is 10 000."""

# ---------------------------------------------------------------------------------------------
# Helpers shared by the readers and writers of this package.
# ---------------------------------------------------------------------------------------------


def frame_to_rgb(image, *, bgr: bool, source: str) -> np.ndarray:
    """Converts one decoded image to an RGB uint8 frame.

    Args:
        image: ``(H, W)`` or ``(H, W, 1)`` grayscale (replicated to 3 channels), ``(H, W, 3)``
            colour, or ``(H, W, 4)`` colour with alpha (alpha dropped); uint8.
        bgr: the colour channels are in OpenCV's B, G, R order (dv-processing, ``cv2.imread``);
            they are reversed to R, G, B.
        source: what the image is (file, frame number), used in messages.

    Returns:
        ``(H, W, 3)`` uint8 C-contiguous RGB array (a new array).

    Raises:
        ValueError: on another dtype or shape.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"{source}: frames must be 8-bit; got dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or 0 in img.shape:
        raise ValueError(
            f"{source}: frames must be (H, W), (H, W, 3) or (H, W, 4); got shape {img.shape}"
        )
    img = img[:, :, :3]
    if bgr:
        img = img[:, :, ::-1]
    return np.ascontiguousarray(img)


def check_output_path(path: str | Path, overwrite: bool, *, suffixes: tuple[str, ...] = ()) -> Path:
    """Checks that a writer may create ``path``.

    Args:
        path: the output file or folder.
        overwrite: whether an existing ``path`` may be replaced.
        suffixes: accepted lowercase suffixes (e.g. ``(".npz",)``); any when empty.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ValueError: when ``path`` exists and ``overwrite`` is false, has the wrong suffix, or its
            parent folder is missing.
    """
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise ValueError(f"{path}: expected a file ending in {' or '.join(suffixes)}")
    if path.exists() and not overwrite:
        raise ValueError(f"{path} exists; pass overwrite=True to replace it")
    if not path.parent.is_dir():
        raise ValueError(f"{path}: the folder {path.parent} does not exist")
    return path


@contextmanager
def atomic_output(path: Path, *, suffix: str | None = None, overwrite: bool = True
                  ) -> Iterator[Path]:
    """Yields a temporary file path beside ``path`` and moves it onto ``path`` when the block
    succeeds; removes it when the block fails, leaving any old ``path`` untouched. Temporaries a
    killed run left for ``path`` are removed first (:mod:`spikefuse.events.staging`).

    Args:
        path: the final file.
        suffix: the temporary file's suffix (default ``path``'s), for writers that insist on one.
        overwrite: replace a ``path`` that exists when the block ends; when false ``path`` is
            created exclusively (``ValueError`` if another writer made it meanwhile).
    """
    from spikefuse.events.staging import publish, remove_stale_temps, temp_name

    path = Path(path)
    remove_stale_temps(path)
    tmp_path = temp_name(path, suffix)
    os.close(os.open(tmp_path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
    try:
        yield tmp_path
        publish(tmp_path, path, overwrite)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def sensor_size_arg(sensor_size) -> tuple[int, int] | None:
    """Validates an optional sensor-size argument: ``(W, H)``, or tonic's ``(W, H, P)``."""
    if sensor_size is None:
        return None
    try:
        values = tuple(sensor_size)
    except TypeError:
        raise ValueError(f"sensor_size must be (W, H); got {sensor_size!r}") from None
    if len(values) == 3:
        values = values[:2]
    return check_sensor_size(values)


def infer_sensor_size(events: np.ndarray, source: str) -> tuple[int, int]:
    """``(max x + 1, max y + 1)`` of an event array (a lower bound on the sensor, px).

    Raises:
        ValueError: when there are no events to infer it from.
    """
    if events.size == 0:
        raise ValueError(f"{source}: holds no events to infer the sensor size from; "
                         "pass sensor_size=(W, H)")
    return int(events["x"].max()) + 1, int(events["y"].max()) + 1


def checked_events(events, sensor_size: tuple[int, int] | None, source: str) -> np.ndarray:
    """Converts to :data:`~spikefuse.events.types.EVENT_DTYPE` and validates (sorted times,
    polarity, coordinates inside ``sensor_size``), naming ``source`` in any error.

    Returns:
        The event array, shape ``(N,)``.

    Raises:
        ValueError: naming ``source`` and the problem.
    """
    try:
        return validate_events(as_events(events), sensor_size)
    except ValueError as exc:
        hint = ""
        if "outside the sensor" in str(exc):
            hint = f" (sensor {sensor_size[0]}×{sensor_size[1]}; pass sensor_size=(W, H))"
        raise ValueError(f"{source}: {exc}{hint}") from None


def build_recording(source: str, **kwargs) -> Recording:
    """Builds a :class:`~spikefuse.events.recording.Recording`, naming ``source`` in any
    ``ValueError`` its checks raise."""
    try:
        return Recording(**kwargs)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def iter_event_windows(recording: Recording, window_us: int = EVENT_WINDOW_US
                       ) -> Iterator[np.ndarray]:
    """Yields a recording's events in time order, ``window_us`` µs at a time, so writers stream
    an on-disk event source in bounded memory (an in-memory source is yielded whole)."""
    from spikefuse.events.recording import ArrayEventSource

    source = recording.events
    if isinstance(source, ArrayEventSource):
        if source.num_events:
            yield source.read_all()
        return
    t0, t_last = source.t_first_us, source.t_last_us
    if t0 is None or t_last is None:
        return
    while t0 <= t_last:
        chunk = source.read_time(t0, t0 + window_us)
        if chunk.size:
            yield as_events(chunk)
        t0 += window_us


def dropped_streams(recording: Recording, kept: tuple[str, ...], fmt: str) -> None:
    """Warns (``UserWarning``) about the recording's streams a format cannot hold."""
    lost = [s for s in recording.streams() if s != "events" and s not in kept]
    if lost:
        warnings.warn(f"{fmt} cannot hold {', '.join(lost)}; not written", UserWarning,
                      stacklevel=3)


def frame_at(values: Any, i: int, source: str) -> np.ndarray:
    """Frame ``i`` of a frame series' values as a ``(H, W, 3)`` uint8 array."""
    frame = np.asarray(values[i])
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"{source}: frame {i} must be uint8 (H, W, 3) RGB; got {frame.dtype} "
                         f"{frame.shape}")
    return frame


# ---------------------------------------------------------------------------------------------
# Safe .npy decoding (header checked against the bytes present; no pickle).
# ---------------------------------------------------------------------------------------------


def _npy_header(fp, n_bytes: int, source: str) -> tuple[tuple, bool, np.dtype, int]:
    """Reads and checks a ``.npy`` header: ``(shape, fortran_order, dtype, data offset)``.

    Raises:
        ValueError: on a bad magic string, an unreadable header, an object dtype, or fewer data
            bytes than the header announces.
    """
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fp, max_header_size=_MAX_NPY_HEADER)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = fmt.read_array_header_2_0(fp, max_header_size=_MAX_NPY_HEADER)
        else:
            raise ValueError(f"unsupported .npy format version {version}")
        header_end = fp.tell()
    except Exception as exc:  # numpy's header parser raises many types (tokenize errors …)
        raise ValueError(f"{source}: not a valid .npy array ({exc})") from None
    if any(int(d) < 0 for d in shape):
        raise ValueError(f"{source}: corrupt header (negative shape {shape})")
    if dtype.hasobject:
        raise ValueError(f"{source}: holds Python objects (dtype {dtype}); refusing to unpickle")
    if dtype.itemsize == 0 and math.prod(shape) > 0:
        raise ValueError(f"{source}: zero-size dtype {dtype}")
    n_data = math.prod(shape) * dtype.itemsize
    available = n_bytes - header_end
    if n_data > available:
        raise ValueError(
            f"{source}: truncated: the header announces {shape} {dtype} ({n_data} bytes) but only "
            f"{max(available, 0)} bytes follow it"
        )
    return shape, fortran, dtype, header_end


def _read_npy(fp, n_bytes: int, source: str, *, drain: bool = False) -> np.ndarray:
    """Reads one ``.npy`` stream of ``n_bytes`` bytes from ``fp`` (a file or zip member).

    ``drain`` reads ``fp`` to its end afterwards, so a zip member's CRC is verified.

    Raises:
        ValueError: on a bad magic string, an unreadable header, an object dtype, or fewer data
            bytes than the header announces.
    """
    shape, fortran, dtype, header_end = _npy_header(fp, n_bytes, source)
    count = math.prod(shape)
    n_data = count * dtype.itemsize
    buf = bytearray(n_data)
    view = memoryview(buf)
    got = 0
    try:
        while got < n_data:
            n = fp.readinto(view[got:])
            if not n:
                break
            got += n
        if drain:
            fp.read()  # reach the end so a zip member's CRC is checked
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, RuntimeError) as exc:
        raise ValueError(f"{source}: cannot read the array data ({exc})") from None
    if got < n_data:
        raise ValueError(f"{source}: truncated: {got} of {n_data} data bytes present")
    try:
        arr = np.frombuffer(buf, dtype=dtype, count=count)
        return arr.reshape(shape, order="F" if fortran else "C")
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{source}: cannot decode the array ({exc})") from None


NPY_BLOCK_EVENTS = 1 << 20
"""Events a memory-mapped ``.npy`` source converts and checks at a time."""


def _map_npy_file(path: Path) -> np.ndarray:
    """A ``.npy`` file memory-mapped read-only (header checked first, no pickle).

    Raises:
        ValueError: naming the file, as :func:`_npy_header` does, or when it cannot be mapped.
    """
    try:
        with open(path, "rb") as f:
            _npy_header(f, os.fstat(f.fileno()).st_size, str(path))
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc})") from None
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: cannot map the array ({exc})") from None
    return arr


class NpyEventSource:
    """The events of a ``.npy`` file, memory-mapped and streamed block by block.

    Nothing is read whole: construction makes one pass in blocks of ``block_events`` (dtype
    conversion, time order, coordinates; the sensor size when it is not given), and epochs are
    cut from blocks converted on demand, so memory holds about one block.

    Args:
        mapped: the structured 1-D event array, memory-mapped (``np.load(mmap_mode="r")``).
        sensor_size: ``(W, H)`` px, or ``None`` to take ``(max x + 1, max y + 1)``.
        source: the file, named in errors.
        block_events: events converted at a time.

    Raises:
        ValueError: naming the file: missing fields, unsorted times, bad polarity, coordinates
            outside the sensor, or no events to infer the sensor size from.
    """

    def __init__(self, mapped: np.ndarray, sensor_size: tuple[int, int] | None, source: str,
                 block_events: int = NPY_BLOCK_EVENTS):
        self._mm = mapped
        self._source = source
        self._block = max(int(block_events), 1)
        self._n = int(mapped.shape[0])
        self.sensor_size = self._scan(sensor_size)
        self._t = mapped["t"]

    def _scan(self, sensor_size) -> tuple[int, int]:
        src = self._source
        last_t = None
        max_x = max_y = -1
        for a in range(0, self._n, self._block):
            try:
                block = checked_events(self._range(a, min(a + self._block, self._n)),
                                       sensor_size, src)
            except ValueError as exc:  # the block's event numbers → the file's
                raise ValueError(re.sub(r"at event (\d+)",
                                        lambda m, a=a: f"at event {int(m.group(1)) + a}",
                                        str(exc), count=1)) from None
            if block.size == 0:
                continue
            if last_t is not None and int(block["t"][0]) < last_t:
                raise ValueError(f"{src}: timestamps decrease at event {a}: "
                                 f"t={int(block['t'][0])} µs after t={last_t} µs")
            last_t = int(block["t"][-1])
            max_x = max(max_x, int(block["x"].max()))
            max_y = max(max_y, int(block["y"].max()))
        if sensor_size is not None:
            return sensor_size
        if self._n == 0:
            infer_sensor_size(empty_events(), src)  # raises, asking for sensor_size
        return check_sensor_size((max_x + 1, max_y + 1))

    @property
    def num_events(self) -> int:
        return self._n

    @property
    def t_first_us(self) -> int | None:
        return int(self._t[0]) if self._n else None

    @property
    def t_last_us(self) -> int | None:
        return int(self._t[-1]) if self._n else None

    def _range(self, i0: int, i1: int) -> np.ndarray:
        try:
            out = as_events(np.array(self._mm[i0:i1]))
        except ValueError as exc:
            raise ValueError(f"{self._source}: {exc}") from None
        self._release(i0, i1)
        return out

    def _release(self, i0: int, i1: int) -> None:
        """Lets the kernel drop the mapped pages of events ``[i0, i1)`` from this process's
        memory (they were copied; best effort, Linux ``madvise``)."""
        import mmap

        m = getattr(self._mm, "_mmap", None)
        advice = getattr(mmap, "MADV_DONTNEED", None)
        if m is None or advice is None or i1 <= i0:
            return
        size = self._mm.dtype.itemsize
        base = int(getattr(self._mm, "offset", 0))
        page = mmap.PAGESIZE
        start = (base + i0 * size) // page * page
        end = min((base + i1 * size) // page * page, len(m))
        if end > start:
            try:
                m.madvise(advice, start, end - start)
            except (OSError, ValueError):
                pass

    def _index_of(self, t_us: int) -> int:
        """Index of the first event with ``t ≥ t_us`` (bisection on the mapped times: numpy's
        ``searchsorted`` would copy the whole strided column)."""
        lo, hi = 0, self._n
        t = self._t
        while lo < hi:
            mid = (lo + hi) // 2
            if int(t[mid]) < t_us:
                lo = mid + 1
            else:
                hi = mid
        return lo

    def read_time(self, t0_us: int, t1_us: int) -> np.ndarray:
        """Events with ``t0_us ≤ t < t1_us`` (a copy in memory)."""
        i0, i1 = self._index_of(int(t0_us)), self._index_of(int(t1_us))
        return self._range(i0, max(i0, i1))

    def read_all(self) -> np.ndarray:
        """Every event, in memory (the whole file: prefer :meth:`iter_epochs`)."""
        return self._range(0, self._n)

    def iter_epochs(self, epoch_us: int = DEFAULT_EPOCH_US, t_start_us: int | None = None,
                    t_end_us: int | None = None) -> Iterator:
        """Consecutive epochs, empty ones included (the epochs of
        :func:`spikefuse.events.epochs.iter_epochs` on the whole array), about
        ``block_events`` events converted at a time."""
        from spikefuse.events.epochs import _check_epoch_us
        from spikefuse.events.epochs import iter_epochs as epochs_of

        epoch_us = _check_epoch_us(epoch_us)
        if t_start_us is None or t_end_us is None:
            if self._n == 0:
                return iter(())
            t_start_us = self.t_first_us if t_start_us is None else t_start_us
            t_end_us = self.t_last_us if t_end_us is None else t_end_us
        t_start_us, t_end_us = int(t_start_us), int(t_end_us)
        if t_end_us < t_start_us:
            return iter(())
        n_epochs = (t_end_us - t_start_us) // epoch_us + 1

        def gen():
            k = 0
            while k < n_epochs:
                e0 = t_start_us + k * epoch_us
                i0 = self._index_of(e0)
                target = i0 + self._block
                if target >= self._n:
                    k2 = n_epochs
                else:  # the epochs before the target event's hold at most a block
                    k2 = min(n_epochs, (int(self._t[target]) - t_start_us) // epoch_us)
                    k2 = max(k2, k + 1)
                e1 = t_start_us + k2 * epoch_us
                i1 = self._index_of(e1)
                block = self._range(i0, i1)
                for ep in epochs_of(block, epoch_us, e0, e1 - 1):
                    yield ep._replace(index=k + ep.index)
                k = k2

        return gen()


class _NpzArchive:
    """The arrays of an ``.npz`` file, each decoded (safely) on first access."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self._zip = zipfile.ZipFile(path)
            infos = self._zip.infolist()
        except Exception as exc:  # zipfile raises many types (struct.error …) on damage
            raise ValueError(f"{path}: not a valid .npz archive ({exc})") from None
        self._infos = {}
        for info in infos:
            if info.filename.endswith(".npy"):
                self._infos[info.filename[:-4]] = info
        self._cache: dict[str, np.ndarray] = {}

    def keys(self) -> list[str]:
        return list(self._infos)

    def __contains__(self, key: str) -> bool:
        return key in self._infos

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._cache:
            info = self._infos[key]
            source = f"{self.path} [{key}]"
            try:
                with self._zip.open(info) as member:
                    self._cache[key] = _read_npy(member, info.file_size, source, drain=True)
            except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, RuntimeError,
                    ValueError) as exc:
                if str(exc).startswith(source):
                    raise
                raise ValueError(f"{source}: cannot read ({exc})") from None
            except Exception as exc:  # zlib.error and friends from a damaged member
                raise ValueError(f"{source}: cannot read ({type(exc).__name__}: {exc})") from None
        return self._cache[key]

    def header_dtype(self, key: str) -> np.dtype | None:
        """The dtype a member's header announces, without reading its data (None if unreadable)."""
        info = self._infos[key]
        try:
            with self._zip.open(info) as member:
                version = np.lib.format.read_magic(member)
                reader = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                          else np.lib.format.read_array_header_2_0)
                return reader(member, max_header_size=_MAX_NPY_HEADER)[2]
        except Exception:  # any damage: report as unknown; reading the member fails later
            return None

    def close(self) -> None:
        self._zip.close()


# ---------------------------------------------------------------------------------------------
# Reader and writer.
# ---------------------------------------------------------------------------------------------


def read_numpy(path: str | Path, *, sensor_size=None, key: str | None = None) -> Recording:
    """Reads a ``.npy`` structured event array or an ``.npz`` archive (layout in the module doc).

    Args:
        path: the ``.npy`` or ``.npz`` file.
        sensor_size: ``(W, H)`` in px (tonic's ``(W, H, P)`` accepted); else the archive's
            ``sensor_size`` key, else ``(max x + 1, max y + 1)``.
        key: ``.npz`` only: the name of the events array (default: ``events``, else the only
            structured array, else separate ``t``/``x``/``y``/``p`` arrays).

    Returns:
        A :class:`~spikefuse.events.recording.Recording` (events converted to
        :data:`~spikefuse.events.types.EVENT_DTYPE`; provenance ``source`` and ``format``):
        a ``.npy`` file's events stay on disk, memory-mapped and streamed epoch by epoch
        (:class:`NpyEventSource`); an ``.npz`` archive's are read into memory.

    Raises:
        ValueError: naming the file and the problem: missing, wrong suffix, not NumPy data,
            truncated, object arrays, no events array, missing fields, unsorted times, coordinates
            outside ``sensor_size``, malformed companion streams.
    """
    path = Path(path)
    size_arg = sensor_size_arg(sensor_size)
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".npz"):
        raise ValueError(f"{path}: expected a .npy or .npz file")
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if suffix == ".npy":
        if key is not None:
            raise ValueError(f"{path}: key={key!r} applies to .npz archives only")
        mapped = _map_npy_file(path)
        _structured_events(mapped[:0], str(path))  # fields and shape, without reading events
        events = NpyEventSource(mapped, size_arg, str(path))
        return build_recording(str(path), events=events, sensor_size=events.sensor_size,
                               provenance={"source": str(path), "format": "npy"})
    archive = _NpzArchive(path)
    try:
        return _read_npz(archive, size_arg, key)
    finally:
        archive.close()


def _structured_events(raw: np.ndarray, source: str) -> np.ndarray:
    if raw.dtype.names is None:
        hint = ""
        if raw.ndim == 2 and raw.shape[1] == 4:
            hint = ("; a plain (N, 4) array has no field names — save a structured array with "
                    "fields t, x, y, p")
        raise ValueError(
            f"{source}: expected a structured event array with fields t, x, y, p; got dtype "
            f"{raw.dtype} shape {raw.shape}{hint}"
        )
    if raw.ndim != 1:
        raise ValueError(f"{source}: events must be 1-D; got shape {raw.shape}")
    try:
        return as_events(raw)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def _read_npz(archive: _NpzArchive, size_arg, key: str | None) -> Recording:
    path = archive.path
    src = str(path)
    keys = archive.keys()
    if not keys:
        raise ValueError(f"{path}: the archive holds no arrays")
    events = _npz_events(archive, key)
    size = size_arg
    if size is None and "sensor_size" in archive:
        raw = archive["sensor_size"]
        if raw.ndim != 1 or raw.size not in (2, 3) or raw.dtype.kind not in "iuf":
            raise ValueError(f"{path} [sensor_size]: expected (W, H); got {raw.dtype} {raw.shape}")
        try:
            size = sensor_size_arg(raw.tolist())
        except ValueError as exc:
            raise ValueError(f"{path} [sensor_size]: {exc}") from None
    if size is None:
        size = infer_sensor_size(events, src)
    events = checked_events(events, size, src)

    def get(name: str, required_with: str) -> np.ndarray:
        if name not in archive:
            raise ValueError(f"{path}: has {required_with!r} but not {name!r}")
        return archive[name]

    def series(t_key: str, v_key: str, name: str) -> SampleHoldSeries | None:
        if t_key not in archive and v_key not in archive:
            return None
        t = get(t_key, v_key)
        v = get(v_key, t_key)
        try:
            return SampleHoldSeries(_ints(t, f"{path} [{t_key}]"), v, name=name)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    imu = None
    if "imu_t_us" in archive or "imu_gyro" in archive:
        t = _ints(get("imu_t_us", "imu_gyro"), f"{path} [imu_t_us]")
        gyro = get("imu_gyro", "imu_t_us")
        accel = archive["imu_accel"] if "imu_accel" in archive else None
        try:
            imu = ImuData(t, _floats(gyro, f"{path} [imu_gyro]"),
                          None if accel is None else _floats(accel, f"{path} [imu_accel]"))
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    self_velocity = series("self_velocity_t_us", "self_velocity", "self_velocity")
    depth = series("depth_t_us", "depth", "depth")
    frames = series("frames_t_us", "frames", "frames")
    if frames is not None and frames.values.dtype != np.uint8:
        raise ValueError(f"{path} [frames]: must be uint8 RGB; got {frames.values.dtype}")
    ground_truth = None
    if "gt_t_us" in archive:
        t = _ints(archive["gt_t_us"], f"{path} [gt_t_us]")
        try:
            ground_truth = GroundTruth(
                t,
                _floats(get("gt_center", "gt_t_us"), f"{path} [gt_center]"),
                _floats(get("gt_box", "gt_t_us"), f"{path} [gt_box]"),
                get("gt_visible", "gt_t_us"),
                _floats(archive["gt_distance_m"], f"{path} [gt_distance_m]")
                if "gt_distance_m" in archive else None,
                labelled_until_us=_one_int(archive, "gt_labelled_until_us", path),
            )
        except ValueError as exc:
            raise ValueError(f"{path}: ground truth: {exc}") from None
    intrinsics = None
    if "intrinsics" in archive:
        k = _floats(archive["intrinsics"], f"{path} [intrinsics]").reshape(-1)
        if k.size != 6:
            raise ValueError(f"{path} [intrinsics]: expected fx, fy, cx, cy, width, height")
        dist = ()
        if "intrinsics_distortion" in archive:
            dist = tuple(float(v) for v in _floats(archive["intrinsics_distortion"],
                                                   f"{path} [intrinsics_distortion]").ravel())
        try:
            intrinsics = CameraIntrinsics(float(k[0]), float(k[1]), float(k[2]), float(k[3]),
                                          _int_value(k[4]), _int_value(k[5]), dist)
        except ValueError as exc:
            raise ValueError(f"{path} [intrinsics]: {exc}") from None
    provenance = {"source": src, "format": "npz"}
    if "provenance_json" in archive:
        provenance.update(_provenance(archive["provenance_json"], f"{path} [provenance_json]"))
        provenance["source"] = src
    return build_recording(
        src, events=events, sensor_size=size, imu=imu, self_velocity=self_velocity,
        depth=depth, frames=frames, ground_truth=ground_truth, intrinsics=intrinsics,
        provenance=provenance,
    )


def _npz_events(archive: _NpzArchive, key: str | None) -> np.ndarray:
    path = archive.path
    keys = archive.keys()
    if key is not None:
        if key not in archive:
            raise ValueError(f"{path}: no array {key!r}; arrays: {sorted(keys)}")
        return _structured_events(archive[key], f"{path} [{key}]")
    if "events" in archive:
        return _structured_events(archive["events"], f"{path} [events]")
    structured = [k for k in keys if (dt := archive.header_dtype(k)) is not None and dt.names]
    if len(structured) == 1:
        return _structured_events(archive[structured[0]], f"{path} [{structured[0]}]")
    if len(structured) > 1:
        raise ValueError(f"{path}: several structured arrays {sorted(structured)}; pass key=")
    if all(k in archive for k in ("t", "x", "y")):
        fields = {k: archive[k] for k in ("t", "x", "y", "p") if k in archive}
        for k, v in fields.items():
            if v.ndim != 1:
                raise ValueError(f"{path} [{k}]: must be 1-D; got shape {v.shape}")
        from spikefuse.events.types import make_events

        try:
            return make_events(fields["t"], fields["x"], fields["y"], fields.get("p"))
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    raise ValueError(
        f"{path}: no events: expected an 'events' structured array (or separate t, x, y, p "
        f"arrays); arrays: {sorted(keys)}"
    )


def _one_int(archive, key: str, path) -> int | None:
    if key not in archive:
        return None
    arr = _ints(archive[key], f"{path} [{key}]")
    if arr.size != 1:
        raise ValueError(f"{path} [{key}]: expected one integer; got {arr.size}")
    return int(arr[0])


def _ints(arr: np.ndarray, source: str) -> np.ndarray:
    if arr.dtype.kind not in "iu" or arr.ndim != 1:
        raise ValueError(f"{source}: expected 1-D integer µs; got {arr.dtype} {arr.shape}")
    return arr.astype(np.int64)


def _floats(arr: np.ndarray, source: str) -> np.ndarray:
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{source}: expected numbers; got dtype {arr.dtype}")
    return arr.astype(np.float64)


def _int_value(v: float) -> int:
    if not (math.isfinite(v) and v == int(v)):
        raise ValueError(f"width/height must be integers; got {v}")
    return int(v)


def _provenance(arr: np.ndarray, source: str) -> dict[str, str]:
    if arr.dtype.kind != "U" or arr.ndim != 0:
        raise ValueError(f"{source}: expected a 0-d string; got {arr.dtype} {arr.shape}")
    try:
        data = json.loads(str(arr[()]))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{source}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a JSON object")
    return {str(k): str(v) for k, v in data.items()}


def write_numpy(recording: Recording, path: str | Path, *, overwrite: bool = False,
                compress: bool = False) -> Path:
    """Writes a recording as ``.npz`` (every stream, layout in the module doc) or ``.npy``
    (events only; other streams are dropped with a ``UserWarning``).

    The whole recording is gathered in memory (lazy frames and on-disk events are read). The
    file is written to a temporary name beside ``path`` and renamed when complete.

    Args:
        recording: what to write.
        path: output file ending in ``.npz`` or ``.npy``.
        overwrite: replace an existing file.
        compress: deflate the ``.npz`` members (smaller, slower).

    Returns:
        ``path``.

    Raises:
        ValueError: when ``path`` exists and ``overwrite`` is false, or has another suffix.
    """
    path = check_output_path(path, overwrite, suffixes=(".npy", ".npz"))
    chunks = list(iter_event_windows(recording))
    events = np.concatenate(chunks) if chunks else empty_events()
    events = events.astype(EVENT_DTYPE, copy=False)
    if path.suffix.lower() == ".npy":
        dropped_streams(recording, (), ".npy")
        with atomic_output(path, overwrite=overwrite) as tmp, open(tmp, "wb") as f:
            np.save(f, events, allow_pickle=False)
        return path
    arrays: dict[str, np.ndarray] = {
        "events": events,
        "sensor_size": np.asarray(recording.sensor_size, dtype=np.int64),
    }
    if recording.imu is not None:
        arrays["imu_t_us"] = recording.imu.t_us
        arrays["imu_gyro"] = recording.imu.gyro
        if recording.imu.accel is not None:
            arrays["imu_accel"] = recording.imu.accel
    for name in ("self_velocity", "depth", "frames"):
        s = getattr(recording, name)
        if s is not None:
            arrays[f"{name}_t_us"] = s.t_us
            arrays[name] = np.asarray(s.values[:])
    gt = recording.ground_truth
    if gt is not None:
        arrays.update(gt_t_us=gt.t_us, gt_center=gt.center, gt_box=gt.box,
                      gt_visible=gt.visible, gt_distance_m=gt.distance_m)
        if gt.labelled_until_us is not None:
            arrays["gt_labelled_until_us"] = np.array([gt.labelled_until_us], np.int64)
    k = recording.intrinsics
    if k is not None:
        arrays["intrinsics"] = np.array([k.fx, k.fy, k.cx, k.cy, k.width, k.height], np.float64)
        arrays["intrinsics_distortion"] = np.asarray(k.distortion, dtype=np.float64)
    if recording.provenance:
        arrays["provenance_json"] = np.array(
            json.dumps({str(a): str(b) for a, b in recording.provenance.items()}, sort_keys=True)
        )
    save = np.savez_compressed if compress else np.savez
    with atomic_output(path, overwrite=overwrite) as tmp, open(tmp, "wb") as f:
        save(f, **arrays)
    return path


__all__ = [
    "EVENT_WINDOW_US",
    "atomic_output",
    "build_recording",
    "check_output_path",
    "checked_events",
    "dropped_streams",
    "frame_at",
    "frame_to_rgb",
    "infer_sensor_size",
    "iter_event_windows",
    "read_numpy",
    "sensor_size_arg",
    "write_numpy",
]

