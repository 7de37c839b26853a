"""Where the live outputs go: one row per epoch to stdout, a CSV and UDP.

Every row is written the moment its epoch is done: stdout and UDP as one JSON line (for a
controller), the CSV as one line flushed at once, so an interrupted run leaves a complete file
(each line is one ``write`` call; Ctrl-C lands between lines, never inside one).
"""

from __future__ import annotations

import json
import math
import socket
import sys
from pathlib import Path
from typing import NamedTuple

CSV_COLUMNS = ("t_us", "found", "x", "y", "source", "cnn_latency_ms", "e2e_latency_ms",
               "event_latency_ms", "last_event_t_us", "events", "dropped", "snn_found",
               "snn_x", "snn_y")
"""The output columns (:class:`OutputRow`'s fields)."""


class OutputRow(NamedTuple):
    """One epoch's output.

    Attributes:
        t_us: the epoch's end (exclusive), µs, stream clock.
        found: the tracker has the target.
        x, y: the fused (tracker's) position, px (NaN without a track).
        source: ``"cnn"`` (a CNN detection applied at this step), ``"event"`` (the SNN's point
            applied), ``"track"`` (the tracker's prediction) or ``"none"``.
        cnn_latency_ms: the real latency of the newest CNN result handed over so far: its
            receipt minus its frame's capture on the wall clock, ms (NaN before any).
        e2e_latency_ms: this output's wall time minus the receipt of the newest batch that
            brought events into the epoch (or closed it when it had none), ms.
        event_latency_ms: this output's wall time minus the epoch's newest event's timestamp
            on the wall clock (:class:`~spikefuse.live.clock.StreamClock`), ms.
        last_event_t_us: the epoch's newest event's timestamp, µs (-1 when it had none).
        events: events the filter took in this epoch.
        dropped: events dropped so far (the backlog's policy, and late events).
        snn_found: the filter's ``found`` (the preset's rule).
        snn_x, snn_y: the filter's histogram peak, px.
    """

    t_us: int
    found: bool
    x: float
    y: float
    source: str
    cnn_latency_ms: float
    e2e_latency_ms: float
    event_latency_ms: float
    last_event_t_us: int
    events: int
    dropped: int
    snn_found: bool
    snn_x: float
    snn_y: float


def _num(v: float, digits: int) -> float | None:
    return None if not math.isfinite(v) else round(float(v), digits)


def row_json(row: OutputRow) -> str:
    """The row as one JSON object (NaN → ``null``), no newline."""
    d = {"t_us": row.t_us, "found": bool(row.found), "x": _num(row.x, 2), "y": _num(row.y, 2),
         "source": row.source, "cnn_latency_ms": _num(row.cnn_latency_ms, 3),
         "e2e_latency_ms": _num(row.e2e_latency_ms, 3),
         "event_latency_ms": _num(row.event_latency_ms, 3),
         "last_event_t_us": row.last_event_t_us, "events": row.events, "dropped": row.dropped,
         "snn_found": bool(row.snn_found), "snn_x": _num(row.snn_x, 2),
         "snn_y": _num(row.snn_y, 2)}
    return json.dumps(d, separators=(",", ":"))


def _cell(v) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.3f}"
    return str(v)


def row_csv(row: OutputRow) -> str:
    """The row as one CSV line (NaN → empty), newline included."""
    return ",".join(_cell(v) for v in row) + "\n"


class Sinks:
    """The outputs of a run.

    Args:
        stdout: print JSON lines to stdout.
        csv_path: the CSV file (created; replaced only with ``overwrite``), or ``None``.
        udp: ``(host, port)`` to send each JSON line to as one datagram, or ``None``.
        overwrite: allow replacing an existing CSV.

    Raises:
        ValueError: when the CSV exists without ``overwrite`` or the UDP address does not
            resolve.
    """

    def __init__(self, stdout: bool = True, csv_path: Path | None = None,
                 udp: tuple[str, int] | None = None, overwrite: bool = False) -> None:
        self.stdout = bool(stdout)
        self._csv = None
        self._sock = None
        self.udp_errors = 0
        self.rows = 0
        self.csv_path = None if csv_path is None else Path(csv_path)
        if udp is not None:
            try:
                info = socket.getaddrinfo(udp[0], udp[1], type=socket.SOCK_DGRAM)[0]
            except OSError as exc:
                raise ValueError(f"--udp {udp[0]}:{udp[1]}: {exc}") from None
            self._sock = socket.socket(info[0], socket.SOCK_DGRAM)
            self._sock.setblocking(False)
            self._addr = info[4]
        if self.csv_path is not None:
            mode = "w" if overwrite else "x"
            try:
                self._csv = self.csv_path.open(mode, newline="", encoding="utf-8")
            except FileExistsError:
                self.close()
                raise ValueError(f"{self.csv_path} exists; pass --overwrite to replace it") \
                    from None
            self._csv.write(",".join(CSV_COLUMNS) + "\n")
            self._csv.flush()

    def write(self, row: OutputRow) -> None:
        """Writes one row everywhere (the CSV line flushed at once)."""
        line = row_json(row)
        if self._sock is not None:
            try:
                self._sock.sendto(line.encode(), self._addr)
            except OSError:  # nobody listening, or the socket buffer full: the row is lost
                self.udp_errors += 1
        if self._csv is not None:
            self._csv.write(row_csv(row))
            self._csv.flush()
        if self.stdout:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()
        self.rows += 1

    def close(self) -> None:
        """Closes the CSV and the socket."""
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None


__all__ = ["CSV_COLUMNS", "OutputRow", "Sinks", "row_csv", "row_json"]
