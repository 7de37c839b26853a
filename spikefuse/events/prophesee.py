"""Prophesee recordings: RAW (EVT 2.0, EVT 3.0) and DAT files, through ``faery``.

Install the optional dependency with ``pip install spikefuse[prophesee]``; it is imported only
when a function here runs.

**Why faery.** Three maintained-looking decoders are on PyPI:

- ``faery`` (Rust, neuromorphic-paris; releases through 2026): decodes EVT 2.0, EVT 2.1, EVT 3.0
  and DAT (and AEDAT4, ES, CSV) as a stream of bounded packets, reads the sensor size and format
  version from the header, reports damaged payloads as plain ``RuntimeError`` messages (no Rust
  panic on any damaged file tried: truncated, random bytes, no header), and ships *encoders*
  for the same formats, so the tests write real files with the library itself;
- ``expelliarmus`` (C, open-neuromorphic): DAT, EVT 2.0 and EVT 3.0 with chunked reads, but its
  last release is from February 2023;
- ``evt3`` (Rust): fast and streaming, but EVT 3.0 only (no EVT 2.0, no DAT, no encoder).

faery is the only one that covers every format asked for and is still released, so it is the
one used here.

**Streaming.** :class:`PropheseeEventSource` decodes the file once when opened to index it
(per faery packet: first and last timestamp, event count; a few bytes per ~10 k events) and to
check it (timestamps never decrease, coordinates inside the sensor). ``read_time`` then decodes
from the start of the file, skipping whole packets before the window without converting them,
and stops at the first packet past it; consecutive windows continue the open decoder instead of
restarting, so :meth:`PropheseeEventSource.iter_epochs` (which reads consecutive windows of about
``block_events`` events) is a single pass in bounded memory. A backwards jump restarts decoding
from the file start (faery offers no seek).

**Time.** Event times are the camera's own µs clock as the file stores it (the sensor's time
since the recording started, with EVT's 24/34-bit rollovers already unrolled by faery), so the
origin is the start of the camera's clock; ``provenance["time_origin"]`` says so.

**Damaged files** give a :class:`ValueError` naming the file and the problem in one line: no
readable header, unknown format version, a payload that is not a whole number of words (a
truncated file), coordinates outside the sensor, decreasing timestamps, or any error of faery's.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from spikefuse.events.epochs import Epoch
from spikefuse.events.recording import Recording
from spikefuse.events.types import (
    DEFAULT_EPOCH_US,
    EVENT_DTYPE,
    check_sensor_size,
    empty_events,
)

PROPHESEE_SUFFIXES = (".raw", ".dat")
"""File suffixes :func:`read_prophesee` reads."""

DEFAULT_BLOCK_EVENTS = 1 << 21
"""Events decoded and held at a time by :meth:`PropheseeEventSource.iter_epochs`."""

_INSTALL_HINT = "reading Prophesee RAW/DAT files needs faery: pip install spikefuse[prophesee]"
_MAX_HEADER = 1 << 20  # bytes of text header searched
_WORD_BYTES = {"evt2": 4, "evt2.1": 8, "evt3": 2}
_DAT_EVENT_BYTES = 8
_PASS_THROUGH = (KeyboardInterrupt, SystemExit, GeneratorExit, MemoryError)


def _import_faery():
    try:
        from faery.extension import dat, evt
    except ImportError as exc:
        raise ImportError(f"{_INSTALL_HINT} ({exc})") from None
    return evt, dat


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:300]


# ---------------------------------------------------------------------------------------------
# Header


def read_prophesee_header(path: str | Path) -> dict:
    """Reads the text header of a Prophesee RAW or DAT file (pure Python, no decoder).

    Args:
        path: the ``.raw`` or ``.dat`` file.

    Returns:
        ``{"kind": "evt" | "dat", "version": "evt2" | "evt2.1" | "evt3" | "dat1" | "dat2" | None,
        "sensor_size": (W, H) | None, "header_bytes": int, "payload_bytes": int,
        "fields": {key: value}}``. ``payload_bytes`` excludes DAT's two binary bytes (event type
        and size) after the text.

    Raises:
        ValueError: when the file is missing, empty, of another suffix, or its header is
            malformed (a DAT event size other than 8 bytes, a size that is not ``W×H``).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in PROPHESEE_SUFFIXES:
        raise ValueError(f"{path}: not a Prophesee file (expected .raw or .dat)")
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(min(size, _MAX_HEADER))
    except OSError as exc:
        raise ValueError(f"{path}: cannot open ({_one_line(exc)})") from None
    if size == 0:
        raise ValueError(f"{path}: empty file (0 bytes); not a Prophesee recording")
    pos, lines = 0, []
    while pos < len(head) and head[pos:pos + 1] == b"%":
        end = head.find(b"\n", pos)
        if end < 0:
            raise ValueError(f"{path}: truncated inside the text header")
        lines.append(head[pos + 1:end].decode("latin-1").strip())
        pos = end + 1
    fields: dict[str, str] = {}
    for line in lines:
        key, _, value = line.partition(" ")
        fields[key.lower()] = value.strip()
    kind = "evt" if suffix == ".raw" else "dat"
    width = height = None
    version = None
    if kind == "evt":
        evt_field = fields.get("evt", "")
        fmt = fields.get("format", "")
        name = (fmt.split(";")[0] if fmt else "").upper()
        if evt_field.startswith("3") or name == "EVT3":
            version = "evt3"
        elif evt_field.startswith("2.1") or name == "EVT21":
            version = "evt2.1"
        elif evt_field.startswith("2") or name == "EVT2":
            version = "evt2"
        for item in fmt.split(";")[1:]:
            k, _, v = item.partition("=")
            if k.strip().lower() == "width":
                width = v.strip()
            elif k.strip().lower() == "height":
                height = v.strip()
        if width is None and "geometry" in fields:
            m = re.fullmatch(r"(\d+)\s*[xX]\s*(\d+)", fields["geometry"])
            if not m:
                raise ValueError(f"{path}: malformed header line '% geometry "
                                 f"{fields['geometry']}' (expected WxH)")
            width, height = m.groups()
        payload = size - pos
    else:
        if "version" in fields:
            version = {"1": "dat1", "2": "dat2"}.get(fields["version"].split()[0])
        width, height = fields.get("width"), fields.get("height")
        if size - pos < 2:
            raise ValueError(f"{path}: truncated after the text header (no event type/size "
                             "bytes)")
        ev_size = head[pos + 1]
        if ev_size != _DAT_EVENT_BYTES:
            raise ValueError(f"{path}: DAT event size is {ev_size} bytes; expected "
                             f"{_DAT_EVENT_BYTES} (corrupt header)")
        payload = size - pos - 2
    sensor = None
    if width is not None or height is not None:
        try:
            sensor = check_sensor_size((int(width), int(height)))
        except (TypeError, ValueError):
            raise ValueError(f"{path}: malformed sensor size in the header ({width!r} × "
                             f"{height!r})") from None
    return {"kind": kind, "version": version, "sensor_size": sensor, "header_bytes": pos,
            "payload_bytes": payload, "fields": fields}


# ---------------------------------------------------------------------------------------------
# The event source


class PropheseeEventSource:
    """Events of a Prophesee RAW/DAT file, decoded by faery on demand: an
    :class:`~spikefuse.events.recording.EventSource`.

    Opening decodes the whole file once (bounded memory) to index and validate it. Not
    thread-safe.

    Args:
        path: the ``.raw`` or ``.dat`` file.
        sensor_size: ``(W, H)`` px; when ``None`` the header's (a :class:`ValueError` when the
            header has none).
        block_events: events held at a time when streaming epochs.

    Raises:
        ValueError: on a damaged file (see the module docstring) or a missing sensor size.
    """

    def __init__(self, path: str | Path, *, sensor_size=None,
                 block_events: int = DEFAULT_BLOCK_EVENTS):
        self.path = Path(path)
        self.header = read_prophesee_header(self.path)
        kind, version = self.header["kind"], self.header["version"]
        if kind == "evt" and version is None:
            raise ValueError(f"{self.path}: the header names no EVT version ('% evt 3.0' or "
                             "'% format EVT3;…'); not a Prophesee RAW file or a damaged one")
        if kind == "dat" and version is None:
            version = "dat2"
        self.version = version
        word = _WORD_BYTES.get(version, _DAT_EVENT_BYTES)
        if self.header["payload_bytes"] % word:
            raise ValueError(
                f"{self.path}: truncated: the {version} payload is {self.header['payload_bytes']}"
                f" bytes, not a whole number of {word}-byte words")
        size = sensor_size if sensor_size is not None else self.header["sensor_size"]
        if size is None:
            raise ValueError(f"{self.path}: the header has no sensor size; pass sensor_size=(W, "
                             "H)")
        self.sensor_size = check_sensor_size(size)
        if int(block_events) < 1:
            raise ValueError(f"block_events must be ≥ 1; got {block_events!r}")
        self.block_events = int(block_events)
        self._it = None  # (packet generator, index of the packet it yields next)
        self._last = None  # (k, packet k) of the packet read last
        t_first, t_last, counts = [], [], []
        prev = None
        for _k, t, x, y, _p in self._packets(convert=True, validate=True):
            t_first.append(int(t[0]))
            t_last.append(int(t[-1]))
            counts.append(t.size)
            if prev is not None and t[0] < prev:
                raise ValueError(f"{self.path}: timestamps decrease at event {sum(counts[:-1])}: "
                                 f"t={int(t[0])} µs after t={prev} µs")
            prev = int(t[-1])
            del x, y
        self._t_first_pk = np.asarray(t_first, dtype=np.int64)
        self._t_last_pk = np.asarray(t_last, dtype=np.int64)
        self._cum = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])

    # -- decoding ------------------------------------------------------------------------------

    def _raw_packets(self) -> Iterator[np.ndarray]:
        evt, dat = _import_faery()
        size = self.sensor_size
        try:
            if self.header["kind"] == "evt":
                decoder = evt.Decoder(self.path, size, self.version)
            else:
                decoder = dat.Decoder(self.path, size, self.version)
        except _PASS_THROUGH:
            raise
        except BaseException as exc:
            raise ValueError(f"{self.path}: cannot decode ({_one_line(exc)})") from None
        with decoder:
            while True:
                try:
                    packet = next(decoder)
                except StopIteration:
                    return
                except _PASS_THROUGH:
                    raise
                except BaseException as exc:
                    raise ValueError(f"{self.path}: damaged {self.version} data "
                                     f"({_one_line(exc)})") from None
                events = packet.get("events") if isinstance(packet, dict) else packet
                if events is not None and len(events):
                    yield events

    def _packets(self, convert: bool, validate: bool = False):
        """Yields ``(k, t, x, y, p)`` per non-empty packet ``k`` (``None`` fields when not
        converted)."""
        width, height = self.sensor_size
        for k, ev in enumerate(self._raw_packets()):
            if not convert:
                yield k, None, None, None, None
                continue
            t = ev["t"]
            if t.size and int(t.max()) > np.iinfo(np.int64).max:
                raise ValueError(f"{self.path}: a timestamp overflows int64 µs")
            t = t.astype(np.int64)
            x, y = ev["x"], ev["y"]
            p = ev["payload"] if "payload" in ev.dtype.names else ev["on"]
            if validate:
                if np.any(t[1:] < t[:-1]):
                    i = int(np.flatnonzero(t[1:] < t[:-1])[0]) + 1
                    raise ValueError(f"{self.path}: timestamps decrease inside packet {k} "
                                     f"(t={int(t[i])} µs after t={int(t[i - 1])} µs)")
                if int(x.max()) >= width or int(y.max()) >= height:
                    raise ValueError(f"{self.path}: an event lies outside the sensor "
                                     f"{self.sensor_size} (x≤{int(x.max())}, y≤{int(y.max())})")
            yield k, t, x, y, p

    def _events(self, t, x, y, p) -> np.ndarray:
        out = np.empty(t.size, dtype=EVENT_DTYPE)
        out["t"] = t
        out["x"] = x
        out["y"] = y
        out["p"] = (np.asarray(p) > 0).astype(np.int8)
        return out

    # -- EventSource ---------------------------------------------------------------------------

    @property
    def num_events(self) -> int:
        return int(self._cum[-1])

    @property
    def t_first_us(self) -> int | None:
        return int(self._t_first_pk[0]) if self._t_first_pk.size else None

    @property
    def t_last_us(self) -> int | None:
        return int(self._t_last_pk[-1]) if self._t_last_pk.size else None

    def read_time(self, t0_us: int, t1_us: int) -> np.ndarray:
        """Events with ``t0_us ≤ t < t1_us`` (µs), decoded from the file.

        Returns:
            A new :data:`~spikefuse.events.types.EVENT_DTYPE` array.

        Raises:
            ValueError: when the file changed or is damaged in the part read.
        """
        t0_us, t1_us = int(t0_us), int(t1_us)
        if t1_us <= t0_us or self.num_events == 0:
            return empty_events(0)
        k0 = int(np.searchsorted(self._t_last_pk, t0_us, side="left"))
        k1 = int(np.searchsorted(self._t_first_pk, t1_us, side="left"))
        if k1 <= k0:
            return empty_events(0)
        pieces = []
        for k in range(k0, k1):
            t, x, y, p = self._packet(k)
            i0, i1 = np.searchsorted(t, [t0_us, t1_us], side="left")
            if i1 > i0:
                pieces.append(self._events(t[i0:i1], x[i0:i1], y[i0:i1], p[i0:i1]))
        if not pieces:
            return empty_events(0)
        return pieces[0] if len(pieces) == 1 else np.concatenate(pieces)

    def _packet(self, k: int):
        """Packet ``k`` as ``(t, x, y, p)``: the last one read again (cached), the next ones
        from the open decoder, earlier ones by decoding again from the file start."""
        if self._last is not None and self._last[0] == k:
            return self._last[1]
        if self._it is None or self._it[1] > k:
            self._it = (self._packets(convert=True), 0)
        gen, j = self._it
        try:
            while True:
                _, t, x, y, p = next(gen)
                j += 1
                if j > k:
                    break
        except StopIteration:
            self._it = self._last = None
            raise ValueError(f"{self.path}: the file holds fewer packets than when it was "
                             "opened (changed on disk?)") from None
        self._it = (gen, j)
        self._last = (k, (t, x, y, p))
        return t, x, y, p

    def read_all(self) -> np.ndarray:
        """Every event, in memory (13 bytes each)."""
        if self.num_events == 0:
            return empty_events(0)
        return self.read_time(self.t_first_us, self.t_last_us + 1)

    def iter_epochs(self, epoch_us: int = DEFAULT_EPOCH_US, t_start_us: int | None = None,
                    t_end_us: int | None = None) -> Iterator[Epoch]:
        """Consecutive epochs (empty ones included), decoded in one pass of about
        ``block_events`` events at a time; same epochs as
        :func:`spikefuse.events.epochs.iter_epochs` on the whole array."""
        from spikefuse.events.rosbag import iter_epochs_in_windows

        def count_before(t_us: int) -> int:
            return int(self._cum[np.searchsorted(self._t_first_pk, t_us, side="left")])

        return iter_epochs_in_windows(self, count_before, epoch_us, t_start_us, t_end_us,
                                      self.block_events)

    def __repr__(self) -> str:
        return (f"PropheseeEventSource({str(self.path)!r}, {self.version}, "
                f"events={self.num_events}, sensor_size={self.sensor_size})")


def read_prophesee(path: str | Path, *, sensor_size=None,
                   block_events: int = DEFAULT_BLOCK_EVENTS) -> Recording:
    """Opens a Prophesee RAW (EVT 2.0 / 3.0) or DAT file as a streaming
    :class:`~spikefuse.events.recording.Recording`.

    Args:
        path: the ``.raw`` or ``.dat`` file.
        sensor_size: ``(W, H)`` px, overriding the header's (needed when the header has none).
        block_events: events decoded and held at a time when streaming epochs.

    Returns:
        A recording with events only (RAW/DAT hold no IMU or frames) and ``provenance``:
        ``source``, ``format`` (``"prophesee-evt3"``, ``"prophesee-evt2"``,
        ``"prophesee-dat2"`` …), ``decoder`` (``"faery <version>"``), ``time_origin`` and the
        header's ``serial_number``/``camera_integrator_name``/``date`` when present.

    Raises:
        ValueError: one line naming the file and the problem, for damaged files (see the module
            docstring).
        ImportError: when faery is not installed.
    """
    source = PropheseeEventSource(path, sensor_size=sensor_size, block_events=block_events)
    try:
        from importlib.metadata import version

        faery_version = version("faery")
    except Exception:  # pragma: no cover - metadata missing
        faery_version = "unknown"
    provenance = {
        "source": str(source.path),
        "format": f"prophesee-{source.version}",
        "decoder": f"faery {faery_version}",
        "time_origin": "camera clock start (the file's own µs timestamps)",
    }
    fields = source.header["fields"]
    for key in ("serial_number", "camera_integrator_name", "date", "plugin_name"):
        if fields.get(key):
            provenance[key] = fields[key]
    return Recording(source, source.sensor_size, provenance=provenance)
