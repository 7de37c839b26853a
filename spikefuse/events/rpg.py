"""The RPG event-camera-dataset folder layout (Mueggler et al., IJRR 2017).

A folder holds (only ``events.txt`` is required; ``events.zip`` holding ``events.txt`` works
too)::

    events.txt        t x y p                    t in s (decimal), x/y px, p 1 = ON, 0 = OFF
    imu.txt           t ax ay az gx gy gz        s, m/s², rad/s
    images.txt        t images/frame_00000000.png   s, path relative to the folder
    calib.txt         fx fy cx cy [k1 k2 p1 p2 k3 …]  px, OpenCV distortion order
    groundtruth.txt   t px py pz qx qy qz qw     camera pose (not loaded; see below)

Times are decimal seconds, converted to integer µs with round-half-to-even on the *exact*
decimal value (what ``np.rint(t * 1e6)`` means, without its float error for Unix times); the
writer prints 9 decimals, so µs times round-trip exactly. Blank lines and lines starting with
``#`` are skipped. Any other malformed line — wrong column count, non-numeric value, a coordinate
outside 0…65535, a polarity other than 0/1 (-1 reads as OFF), a decreasing time — raises
:class:`ValueError` naming the file and the 1-based line number.

``events.txt`` is parsed in chunks of :data:`CHUNK_BYTES` by a compiled (numba) scanner — tens of
millions of lines per second — which hands a chunk to a line-by-line Python parser when it
meets anything it does not handle (exponents, odd whitespace, errors) so messages are exact.

Sensor size: the ``sensor_size`` argument, else the one recorded in ``spikefuse_meta.json`` (the
writer's own file), else the first image's size, else the DAVIS240's 240×180 when every event
fits in it (a :class:`ValueError` asks for ``sensor_size`` otherwise, and for an empty
``events.txt``, whose sensor nothing tells).

``groundtruth.txt`` holds the *camera* pose (motion-capture), not a target's position, so it is
not a :class:`~spikefuse.events.recording.GroundTruth`; the reader records its presence in
``provenance["rpg_groundtruth"]`` and does not parse it.

Frames are an :class:`ImageSequence`: PNG files decoded with OpenCV when indexed.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path

import numba
import numpy as np

from spikefuse.events.numpy_io import (
    build_recording,
    check_output_path,
    checked_events,
    dropped_streams,
    frame_at,
    frame_to_rgb,
    iter_event_windows,
    sensor_size_arg,
)
from spikefuse.events.recording import CameraIntrinsics, ImuData, Recording
from spikefuse.events.series import LazyFrames, SampleHoldSeries
from spikefuse.events.types import EVENT_DTYPE, empty_events

DAVIS240_SIZE = (240, 180)
"""Default sensor size (W, H) of the dataset's DAVIS240C."""

CHUNK_BYTES = 8 << 20
"""Bytes of ``events.txt`` parsed per chunk (memory stays bounded by a few times this)."""

META_FILE = "spikefuse_meta.json"
"""The writer's extra file: sensor size and provenance (not part of the RPG layout)."""

_MAX_LINE = 1 << 20
_INT64_MAX = np.iinfo(np.int64).max
_LAYOUT = ("events.txt", "events.zip", "imu.txt", "images.txt", "calib.txt", "groundtruth.txt",
           META_FILE, "images")


# ---------------------------------------------------------------------------------------------
# Parsing.
# ---------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _scan_coordinate(buf, i, n):  # pragma: no cover - compiled
    """Skips separators, reads an unsigned integer ≤ 65535 that must be followed by a separator.
    Returns ``(value, next index)``, value -1 when there is none."""
    while i < n and (buf[i] == 32 or buf[i] == 9):
        i += 1
    v = 0
    nd = 0
    while i < n and 48 <= buf[i] <= 57:
        v = v * 10 + (buf[i] - 48)
        nd += 1
        if v > 65535:
            return -1, i
        i += 1
    if nd == 0 or i >= n or not (buf[i] == 32 or buf[i] == 9):
        return -1, i
    return v, i


@numba.njit(cache=True, nogil=True)
def _scan_events(buf, t_out, x_out, y_out, p_out, t_prev):  # pragma: no cover - compiled
    """Parses ``t x y p`` lines of ``buf`` (uint8). Returns ``(n_events, status, line)``:
    status 0 = done, 1 = a line it cannot parse (re-parse in Python), 2 = a decreasing time at
    0-based ``line`` of the chunk."""
    n = buf.shape[0]
    i = 0
    line = 0
    k = 0
    while i < n:
        while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 13):
            i += 1
        if i >= n:
            break
        c = buf[i]
        if c == 10:
            line += 1
            i += 1
            continue
        if c == 35:
            while i < n and buf[i] != 10:
                i += 1
            continue
        # --- t: [+-]digits[.digits], exact µs with round half to even
        neg = False
        if c == 45 or c == 43:
            neg = c == 45
            i += 1
        ip = 0
        nd = 0
        while i < n and 48 <= buf[i] <= 57:
            if ip > 922337203684:
                return k, 1, line
            ip = ip * 10 + (buf[i] - 48)
            i += 1
            nd += 1
        f6 = 0
        nf = 0
        rd = 0
        sticky = False
        if i < n and buf[i] == 46:
            i += 1
            while i < n and 48 <= buf[i] <= 57:
                d = buf[i] - 48
                if nf < 6:
                    f6 = f6 * 10 + d
                elif nf == 6:
                    rd = d
                elif d != 0:
                    sticky = True
                nf += 1
                i += 1
        if nd + nf == 0:
            return k, 1, line
        for _ in range(nf, 6):
            f6 *= 10
        if i >= n or not (buf[i] == 32 or buf[i] == 9):
            return k, 1, line
        us = ip * 1000000 + f6
        if rd > 5 or (rd == 5 and (sticky or (f6 & 1) == 1)):
            us += 1
        if neg:
            us = -us
        # --- x, y: unsigned integers ≤ 65535, each followed by a separator
        xv, i = _scan_coordinate(buf, i, n)
        if xv < 0:
            return k, 1, line
        yv, i = _scan_coordinate(buf, i, n)
        if yv < 0:
            return k, 1, line
        while i < n and (buf[i] == 32 or buf[i] == 9):
            i += 1
        # --- p: 0, 1 or -1
        pneg = False
        if i < n and buf[i] == 45:
            pneg = True
            i += 1
        if i >= n or not (48 <= buf[i] <= 49):
            return k, 1, line
        pv = buf[i] - 48
        i += 1
        if pneg and pv != 1:
            return k, 1, line
        while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 13):
            i += 1
        if i < n and buf[i] != 10:
            return k, 1, line
        if us < t_prev:
            return k, 2, line
        t_prev = us
        t_out[k] = us
        x_out[k] = xv
        y_out[k] = yv
        p_out[k] = 0 if pneg else pv
        k += 1
    return k, 0, line


def seconds_to_us(token: str | bytes) -> int:
    """Converts a decimal seconds string to integer µs, rounding half to even exactly.

    Raises:
        ValueError: when the token is not a finite decimal number or overflows int64 µs.
    """
    try:
        text = token.decode("ascii") if isinstance(token, bytes) else token
        if not text.isascii():
            raise ValueError
        d = Decimal(text)
    except (InvalidOperation, UnicodeDecodeError, ValueError):
        raise ValueError(f"not a number: {token!r}") from None
    if not d.is_finite():
        raise ValueError(f"not a finite time: {token!r}")
    if d.adjusted() > 13:
        raise ValueError(f"time {token!r} overflows int64 µs")
    us = int(d.scaleb(6).to_integral_value(rounding=ROUND_HALF_EVEN))
    if abs(us) > _INT64_MAX:
        raise ValueError(f"time {token!r} overflows int64 µs")
    return us


def us_to_seconds(t_us: int) -> str:
    """Formats integer µs as seconds with 9 decimals, exactly (``1500001`` → ``1.500001000``)."""
    sign = "-" if t_us < 0 else ""
    s, us = divmod(abs(int(t_us)), 1_000_000)
    return f"{sign}{s}.{us:06d}000"


def _is_int(tok: bytes) -> bool:
    body = tok[1:] if tok[:1] in (b"-", b"+") else tok
    return body.isdigit()


def _parse_event_lines(chunk: bytes, first_line: int, t_prev: int, src: str) -> np.ndarray:
    """Line-by-line parse of a chunk, with exact messages (``first_line`` is 1-based)."""
    lines = chunk.split(b"\n")
    out = empty_events(len(lines))
    k = 0
    for j, raw in enumerate(lines):
        tokens = raw.split()
        if not tokens or tokens[0].startswith(b"#"):
            continue
        where = f"{src} line {first_line + j}"
        if len(tokens) != 4:
            raise ValueError(f"{where}: expected 4 columns (t x y p), found {len(tokens)}: "
                             f"{_show(raw)}")
        try:
            t = seconds_to_us(tokens[0])
        except ValueError as exc:
            raise ValueError(f"{where}: bad time: {exc}") from None
        for name, tok in (("x", tokens[1]), ("y", tokens[2]), ("p", tokens[3])):
            if not _is_int(tok):
                raise ValueError(f"{where}: {name} must be an integer; got {_show(tok)}")
        x, y, p = int(tokens[1]), int(tokens[2]), int(tokens[3])
        for name, v in (("x", x), ("y", y)):
            if not 0 <= v <= 65535:
                raise ValueError(f"{where}: {name}={v} is outside 0…65535")
        if p not in (0, 1, -1):
            raise ValueError(f"{where}: polarity must be 1 (ON) or 0/-1 (OFF); got {p}")
        if t < t_prev:
            raise ValueError(f"{where}: time {tokens[0].decode()} s is earlier than the previous "
                             f"event's ({us_to_seconds(t_prev)} s); times must not decrease")
        t_prev = t
        out[k] = (t, x, y, 1 if p == 1 else 0)
        k += 1
    return out[:k]


def _show(raw: bytes) -> str:
    text = raw.decode("utf-8", "replace").strip()
    return repr(text if len(text) <= 80 else text[:77] + "...")


def _read_event_file(f, src: str, chunk_bytes: int = CHUNK_BYTES) -> np.ndarray:
    """Parses a binary ``events.txt`` stream chunk by chunk."""
    parts: list[np.ndarray] = []
    t_prev = np.iinfo(np.int64).min
    carry = b""
    line_no = 1  # 1-based number of the first line of the next chunk
    while True:
        try:
            block = f.read(chunk_bytes)
        except (OSError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{src}: cannot read ({exc})") from None
        data = carry + block
        if not block:
            chunk, carry = data, b""
        else:
            cut = data.rfind(b"\n")
            if cut < 0:
                if len(data) > _MAX_LINE:
                    raise ValueError(f"{src} line {line_no}: longer than {_MAX_LINE} bytes; "
                                     "not a text events file")
                carry = data
                continue
            chunk, carry = data[: cut + 1], data[cut + 1 :]
        if chunk:
            n_newlines = chunk.count(b"\n")
            part, t_prev = _parse_chunk(chunk, n_newlines + 1, line_no, t_prev, src)
            if part.size:
                parts.append(part)
            line_no += n_newlines
        if not block:
            break
    if not parts:
        return empty_events()
    return np.concatenate(parts) if len(parts) > 1 else parts[0]


def _parse_chunk(chunk: bytes, cap: int, line_no: int, t_prev: int, src: str
                 ) -> tuple[np.ndarray, int]:
    """Parses one chunk of at most ``cap`` lines; returns its events and the last time."""
    buf = np.frombuffer(chunk, dtype=np.uint8)
    t = np.empty(cap, np.int64)
    x = np.empty(cap, np.uint16)
    y = np.empty(cap, np.uint16)
    p = np.empty(cap, np.int8)
    k, status, line = _scan_events(buf, t, x, y, p, t_prev)
    if status == 0:
        out = np.empty(k, EVENT_DTYPE)
        out["t"], out["x"], out["y"], out["p"] = t[:k], x[:k], y[:k], p[:k]
        return out, (int(t[k - 1]) if k else t_prev)
    out = _parse_event_lines(chunk, line_no, t_prev, src)
    return out, (int(out["t"][-1]) if out.size else t_prev)


def _read_table(path: Path, n_min: int, n_max: int | None, what: str) -> list[tuple[int, list]]:
    """Reads a small whitespace table: ``[(line_number, tokens), …]`` skipping blank/# lines."""
    rows = []
    try:
        with open(path, "rb") as f:
            for j, raw in enumerate(f, start=1):
                tokens = raw.split()
                if not tokens or tokens[0].startswith(b"#"):
                    continue
                if len(tokens) < n_min or (n_max is not None and len(tokens) > n_max):
                    want = str(n_min) if n_max == n_min else f"{n_min}+"
                    raise ValueError(f"{path} line {j}: expected {want} columns ({what}), found "
                                     f"{len(tokens)}: {_show(raw)}")
                rows.append((j, tokens))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc})") from None
    return rows


def _float(tok: bytes, where: str, name: str) -> float:
    try:
        return float(tok.decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        raise ValueError(f"{where}: {name} is not a number: {_show(tok)}") from None


def _times(rows, path: Path) -> np.ndarray:
    t = np.empty(len(rows), np.int64)
    prev = None
    for i, (j, tokens) in enumerate(rows):
        try:
            t[i] = seconds_to_us(tokens[0])
        except ValueError as exc:
            raise ValueError(f"{path} line {j}: bad time: {exc}") from None
        if prev is not None and t[i] < prev:
            raise ValueError(f"{path} line {j}: time {tokens[0].decode()} s is earlier than the "
                             "previous line's; times must not decrease")
        prev = t[i]
    return t


def _read_imu(path: Path) -> ImuData | None:
    rows = _read_table(path, 7, 7, "t ax ay az gx gy gz")
    if not rows:
        return None
    t = _times(rows, path)
    vals = np.array([[_float(tok, f"{path} line {j}", "a value") for tok in tokens[1:]]
                     for j, tokens in rows], dtype=np.float64)
    accel = vals[:, :3]
    return ImuData(t, vals[:, 3:], None if np.isnan(accel).all() else accel)


def _read_calib(path: Path) -> tuple[float, ...]:
    rows = _read_table(path, 4, None, "fx fy cx cy [distortion]")
    if len(rows) != 1:
        raise ValueError(f"{path}: expected one line 'fx fy cx cy [k1 k2 p1 p2 k3]'; found "
                         f"{len(rows)}")
    j, tokens = rows[0]
    return tuple(_float(tok, f"{path} line {j}", "a value") for tok in tokens)


def _read_images(path: Path, folder: Path) -> tuple[np.ndarray, list[Path]] | None:
    rows = []
    try:
        with open(path, "rb") as f:
            for j, raw in enumerate(f, start=1):
                parts = raw.strip().split(maxsplit=1)
                if not parts or parts[0].startswith(b"#"):
                    continue
                if len(parts) != 2:
                    raise ValueError(f"{path} line {j}: expected 't image_path', found "
                                     f"{_show(raw)}")
                rows.append((j, parts))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc})") from None
    if not rows:
        return None
    t = _times(rows, path)
    files = []
    for j, parts in rows:
        try:
            name = parts[1].decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError(f"{path} line {j}: the image path is not UTF-8") from None
        file = folder / name
        if not file.is_file():
            raise ValueError(f"{path} line {j}: image {name!r} does not exist")
        files.append(file)
    return t, files


class ImageSequence(LazyFrames):
    """Frames stored as image files (PNG …), decoded with OpenCV when indexed
    (:class:`~spikefuse.events.series.LazyFrames`). Grayscale images are replicated to three
    channels.

    Args:
        files: the image files, in frame order (at least one).

    Raises:
        ValueError: when there are no files or the first cannot be decoded; indexing raises it
            for a file that cannot be decoded or whose size differs from the first.
    """

    def __init__(self, files):
        self.files = tuple(Path(f) for f in files)
        if not self.files:
            raise ValueError("ImageSequence needs at least one image file")
        self._init_shape()

    def __len__(self) -> int:
        return len(self.files)

    def _decode(self, i: int) -> np.ndarray:
        import cv2

        file = self.files[i]
        image = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"{file}: cannot be decoded as an image (corrupt or not an image)")
        return self._check_size(frame_to_rgb(image, bgr=True, source=str(file)), str(file))

    def __repr__(self) -> str:
        return f"ImageSequence({len(self)} files, shape={self.shape})"


def _read_meta(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != "spikefuse-rpg":
        raise ValueError(f"{path}: not a spikefuse RPG metadata file")
    return data


def read_rpg(folder: str | Path, *, sensor_size=None) -> Recording:
    """Reads an RPG event-camera-dataset folder (layout in the module doc).

    Args:
        folder: the folder holding ``events.txt`` (or ``events.zip``).
        sensor_size: ``(W, H)`` in px; see the module doc for the fallbacks.

    Returns:
        A :class:`~spikefuse.events.recording.Recording`: events in memory (µs), ``imu``
        (rad/s, m/s²), ``frames`` (an :class:`ImageSequence`, RGB uint8), ``intrinsics`` from
        ``calib.txt`` and ``provenance`` (``source``, ``format`` = ``"rpg"``, plus what the
        writer's metadata file recorded, and ``rpg_groundtruth`` when that file exists).

    Raises:
        ValueError: naming the file and line: no such folder, no events file, malformed lines,
            decreasing times, events outside the sensor, missing or undecodable images.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such folder")
    size = sensor_size_arg(sensor_size)
    meta = _read_meta(folder / META_FILE) if (folder / META_FILE).is_file() else {}
    events_txt, events_zip = folder / "events.txt", folder / "events.zip"
    if events_txt.is_file():
        src = str(events_txt)
        try:
            with open(events_txt, "rb") as f:
                events = _read_event_file(f, src)
        except OSError as exc:
            raise ValueError(f"{src}: cannot read ({exc})") from None
    elif events_zip.is_file():
        src = f"{events_zip} [events.txt]"
        try:
            with zipfile.ZipFile(events_zip) as z, z.open("events.txt") as f:
                events = _read_event_file(f, src)
        except (zipfile.BadZipFile, KeyError, OSError, EOFError, NotImplementedError) as exc:
            raise ValueError(f"{events_zip}: cannot read events.txt from it ({exc})") from None
    else:
        raise ValueError(f"{folder}: no events.txt (or events.zip) — not an RPG dataset folder")

    frames = None
    if (folder / "images.txt").is_file():
        table = _read_images(folder / "images.txt", folder)
        if table is not None:
            seq = ImageSequence(table[1])
            frames = SampleHoldSeries(table[0], seq, name="frames")
    if size is None and "sensor_size" in meta:
        try:
            size = sensor_size_arg(meta["sensor_size"])
        except ValueError as exc:
            raise ValueError(f"{folder / META_FILE}: {exc}") from None
    if size is None and frames is not None:
        size = (frames.values.shape[2], frames.values.shape[1])
    if size is None:
        if events.size == 0:
            raise ValueError(
                f"{src}: holds no events, and the folder gives no sensor size (no images, no "
                f"{META_FILE}); not a usable recording (pass sensor_size=(W, H) to read it empty)"
            )
        size = DAVIS240_SIZE
        if events.size and (events["x"].max() >= size[0] or events["y"].max() >= size[1]):
            raise ValueError(
                f"{src}: events reach x={int(events['x'].max())}, y={int(events['y'].max())}, "
                f"beyond the default DAVIS240 sensor {size[0]}×{size[1]}; pass sensor_size=(W, H)"
            )
    events = checked_events(events, size, src)

    imu = _read_imu(folder / "imu.txt") if (folder / "imu.txt").is_file() else None
    intrinsics = None
    if (folder / "calib.txt").is_file():
        k = _read_calib(folder / "calib.txt")
        try:
            intrinsics = CameraIntrinsics(k[0], k[1], k[2], k[3], size[0], size[1], k[4:])
        except ValueError as exc:
            raise ValueError(f"{folder / 'calib.txt'}: {exc}") from None
    provenance = {str(a): str(b) for a, b in meta.get("provenance", {}).items()}
    provenance.update(source=str(folder), format="rpg")
    if (folder / "groundtruth.txt").is_file():
        provenance["rpg_groundtruth"] = "groundtruth.txt (camera pose; not loaded)"
    return build_recording(str(folder), events=events, sensor_size=size, imu=imu, frames=frames,
                           intrinsics=intrinsics, provenance=provenance)


# ---------------------------------------------------------------------------------------------
# Writing.
# ---------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _format_events(t, x, y, p, out):  # pragma: no cover - compiled
    """Writes ``t x y p`` lines (t as seconds with 9 decimals) into ``out`` (uint8, at least
    40 bytes per event). Returns the number of bytes written."""
    digits = np.empty(20, np.uint8)
    j = 0
    for k in range(t.shape[0]):
        v = t[k]
        if v < 0:
            out[j] = 45
            j += 1
            v = -v
        sec = v // 1000000
        frac = v % 1000000
        nd = 0
        while True:
            digits[nd] = 48 + sec % 10
            nd += 1
            sec //= 10
            if sec == 0:
                break
        for m in range(nd - 1, -1, -1):
            out[j] = digits[m]
            j += 1
        out[j] = 46
        j += 1
        div = 100000
        for _ in range(6):
            out[j] = 48 + (frac // div) % 10
            j += 1
            div //= 10
        for _ in range(3):
            out[j] = 48
            j += 1
        for v2 in (np.int64(x[k]), np.int64(y[k])):
            out[j] = 32
            j += 1
            nd = 0
            while True:
                digits[nd] = 48 + v2 % 10
                nd += 1
                v2 //= 10
                if v2 == 0:
                    break
            for m in range(nd - 1, -1, -1):
                out[j] = digits[m]
                j += 1
        out[j] = 32
        out[j + 1] = 49 if p[k] > 0 else 48
        out[j + 2] = 10
        j += 3
    return j


def _write_events(recording: Recording, path: Path, batch: int = 1 << 20) -> None:
    buf = np.empty(40 * batch, np.uint8)
    with open(path, "wb") as f:
        for chunk in iter_event_windows(recording):
            for i0 in range(0, chunk.size, batch):
                part = chunk[i0 : i0 + batch]
                n = _format_events(np.ascontiguousarray(part["t"]),
                                   np.ascontiguousarray(part["x"]),
                                   np.ascontiguousarray(part["y"]),
                                   np.ascontiguousarray(part["p"]), buf)
                f.write(buf[:n].data)


def write_rpg(recording: Recording, folder: str | Path, *, overwrite: bool = False) -> Path:
    """Writes a recording in the RPG layout: ``events.txt``, ``imu.txt`` (a missing
    accelerometer as ``nan``), ``images.txt`` + ``images/frame_%08d.png`` (grayscale PNG when a
    frame's channels are equal, else colour), ``calib.txt`` (``fx fy cx cy`` + the distortion
    coefficients) and ``spikefuse_meta.json`` (sensor size, provenance).

    Times are printed with 9 decimals (exact µs); floats with ``repr`` (exact float64), so the
    round trip through :func:`read_rpg` is exact. Self-velocity, depth and target ground truth
    have no place in the layout and are dropped with a ``UserWarning``.

    Everything is written to a temporary folder beside ``folder`` first. A new ``folder`` is then
    renamed into place; with ``overwrite``, an existing folder's layout entries (the files above,
    ``events.zip``, ``groundtruth.txt`` and ``images/``) are replaced and other files left alone.

    Args:
        recording: what to write.
        folder: the output folder.
        overwrite: replace the layout files of an existing, non-empty folder.

    Returns:
        ``folder``.

    Raises:
        ValueError: when ``folder`` is a file, or exists non-empty and ``overwrite`` is false.
    """
    import cv2

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{folder} exists and is not a folder")
    if folder.is_dir() and any(folder.iterdir()) and not overwrite:
        raise ValueError(f"{folder} exists; pass overwrite=True to replace it")
    if not folder.is_dir():
        check_output_path(folder, overwrite)
    dropped_streams(recording, ("imu", "frames", "intrinsics"), "the RPG layout")
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.tmp-", dir=folder.parent))
    try:
        _write_events(recording, tmp / "events.txt")
        imu = recording.imu
        if imu is not None:
            accel = np.full((len(imu), 3), np.nan) if imu.accel is None else imu.accel
            with open(tmp / "imu.txt", "w", encoding="ascii", newline="\n") as f:
                for t, a, g in zip(imu.t_us.tolist(), accel.tolist(), imu.gyro.tolist(),
                                   strict=True):
                    f.write(" ".join([us_to_seconds(t), *map(repr, a), *map(repr, g)]) + "\n")
        frames = recording.frames
        if frames is not None:
            (tmp / "images").mkdir()
            with open(tmp / "images.txt", "w", encoding="utf-8", newline="\n") as f:
                for i, t in enumerate(frames.t_us.tolist()):
                    rgb = frame_at(frames.values, i, "frames")
                    if np.array_equal(rgb[:, :, 0], rgb[:, :, 1]) and np.array_equal(
                            rgb[:, :, 0], rgb[:, :, 2]):
                        image = rgb[:, :, 0]
                    else:
                        image = rgb[:, :, ::-1]
                    name = f"images/frame_{i:08d}.png"
                    if not cv2.imwrite(str(tmp / name), np.ascontiguousarray(image)):
                        raise ValueError(f"{tmp / name}: OpenCV could not write the PNG")
                    f.write(f"{us_to_seconds(t)} {name}\n")
        k = recording.intrinsics
        if k is not None:
            values = [k.fx, k.fy, k.cx, k.cy, *k.distortion]
            (tmp / "calib.txt").write_text(" ".join(repr(float(v)) for v in values) + "\n",
                                           encoding="ascii")
        meta = {"format": "spikefuse-rpg", "version": 1,
                "sensor_size": list(recording.sensor_size),
                "provenance": {str(a): str(b) for a, b in recording.provenance.items()}}
        (tmp / META_FILE).write_text(json.dumps(meta, indent=1, sort_keys=True),
                                     encoding="utf-8")
        if not folder.exists():
            os.replace(tmp, folder)
            return folder
        for name in _LAYOUT:
            old = folder / name
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old)
            elif old.exists() or old.is_symlink():
                old.unlink()
        for entry in tmp.iterdir():
            os.replace(entry, folder / entry.name)
        return folder
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


__all__ = [
    "CHUNK_BYTES",
    "DAVIS240_SIZE",
    "META_FILE",
    "ImageSequence",
    "read_rpg",
    "seconds_to_us",
    "us_to_seconds",
    "write_rpg",
]
