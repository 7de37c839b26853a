"""Serving events (and frames) as a live dv-processing network stream, for tests and benchmarks.

:class:`StreamServer` opens ``dv.io.NetworkWriter`` servers on localhost — one for events, one
for frames when there are frames (one stream per connection, as dv-processing's network format
has it) — and :meth:`StreamServer.serve` writes prepared batches paced on the wall clock: a
batch whose last event lies at ``t`` goes out at ``wall0 + (t − t_first) / speed``, so the
sender behaves like a camera that delivers a packet when it closes it.

Building ``dv.EventStore`` objects costs about 1.2 µs per event here
(:func:`event_stores`): do it before pacing starts.
"""

from __future__ import annotations

import socket
import time
from typing import NamedTuple

import numpy as np

from spikefuse.live.sources import import_dv


def free_port() -> int:
    """A TCP port on localhost free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Prepared(NamedTuple):
    """Batches ready to send: ``stores`` (``dv.EventStore`` each), ``t_last_us`` (each batch's
    last event time, µs), ``n_events``."""

    stores: list
    t_last_us: np.ndarray
    n_events: int


def event_stores(events: np.ndarray, batch_us: int, t_first_us: int | None = None) -> Prepared:
    """Cuts ``EVENT_DTYPE`` events into ``dv.EventStore`` batches of ``batch_us`` µs.

    Args:
        events: events, times non-decreasing, µs.
        batch_us: batch duration, µs (> 0).
        t_first_us: where the batch grid starts (default: the first event).

    Returns:
        The :class:`Prepared` batches (empty batches left out).
    """
    dv = import_dv()
    t = events["t"]
    if t.size == 0:
        return Prepared([], np.zeros(0, np.int64), 0)
    t0 = int(t[0]) if t_first_us is None else int(t_first_us)
    edges = t0 + np.arange((int(t[-1]) - t0) // batch_us + 2, dtype=np.int64) * batch_us
    cuts = np.searchsorted(t, edges, side="left")
    stores, lasts = [], []
    for a, b in zip(cuts[:-1].tolist(), cuts[1:].tolist(), strict=True):
        if b <= a:
            continue
        part = events[a:b]
        store = dv.EventStore()
        push = store.push_back
        for ti, xi, yi, pi in zip(part["t"].tolist(), part["x"].tolist(), part["y"].tolist(),
                                  (part["p"] > 0).tolist(), strict=True):
            push(ti, xi, yi, pi)
        stores.append(store)
        lasts.append(int(part["t"][-1]))
    return Prepared(stores, np.asarray(lasts, dtype=np.int64), int(t.size))


class StreamServer:
    """dv-processing network servers for an event stream and, optionally, a frame stream.

    Args:
        sensor_size: ``(W, H)`` of the events, px.
        frame_size: ``(W, H)`` of the frames, px, or ``None`` (no frame stream).
        port: the event server's port (``None``: a free one); the frame server takes another.
        camera_name: the stream's source name.
    """

    def __init__(self, sensor_size: tuple[int, int], frame_size: tuple[int, int] | None = None,
                 port: int | None = None, camera_name: str = "spikefuse_bench") -> None:
        dv = import_dv()
        self._dv = dv
        self.port = free_port() if port is None else int(port)
        stream = dv.io.Stream.EventStream(0, "events", camera_name, tuple(sensor_size))
        self.events = dv.io.NetworkWriter("127.0.0.1", self.port, stream)
        self.frames = None
        self.frame_port = None
        if frame_size is not None:
            self.frame_port = free_port()
            fstream = dv.io.Stream.FrameStream(0, "frames", camera_name, tuple(frame_size))
            self.frames = dv.io.NetworkWriter("127.0.0.1", self.frame_port, fstream)

    @property
    def url(self) -> str:
        """``tcp://127.0.0.1:PORT`` of the events."""
        return f"tcp://127.0.0.1:{self.port}"

    @property
    def frames_url(self) -> str | None:
        """``tcp://127.0.0.1:PORT`` of the frames, or ``None``."""
        return None if self.frame_port is None else f"tcp://127.0.0.1:{self.frame_port}"

    def wait_for_clients(self, timeout_s: float, alive=None) -> bool:
        """Waits until every server has a client (``alive()`` false stops early).

        Returns:
            Whether they all connected in time.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.events.getClientCount() > 0 and (
                    self.frames is None or self.frames.getClientCount() > 0):
                return True
            if alive is not None and not alive():
                return False
            time.sleep(0.02)
        return False

    def serve(self, prepared: Prepared, frames: list[tuple[int, np.ndarray]] | None = None,
              speed: float = 1.0, start_delay_s: float = 0.05) -> tuple[int, int]:
        """Writes the batches (and frames, RGB uint8, at their times) paced on the wall clock.

        Args:
            prepared: the batches (:func:`event_stores`).
            frames: ``(t_us, rgb)`` in time order, or ``None``.
            speed: the pace, times the stream's clock.
            start_delay_s: the wall time before the first batch's due time.

        Returns:
            ``(wall0_ns, t_first_us)``: the pacing's origin (``time.monotonic_ns``) and the
            stream time it stands for — the event at ``t`` was due at
            ``wall0_ns + (t − t_first_us)·1000/speed``.
        """
        dv = self._dv
        t_first = int(prepared.t_last_us[0]) if prepared.n_events else 0
        if prepared.stores:
            t_first = int(prepared.stores[0].getLowestTime())
        frames = frames or []
        fi = 0
        wall0 = time.monotonic_ns() + int(start_delay_s * 1e9)
        for store, t_last in zip(prepared.stores, prepared.t_last_us.tolist(), strict=True):
            due = wall0 + int((t_last - t_first) * 1000 / speed)
            left = due - time.monotonic_ns()
            if left > 0:
                time.sleep(left / 1e9)
            self.events.writeEvents(store)
            while fi < len(frames) and frames[fi][0] <= t_last:
                if self.frames is not None:
                    t_f, rgb = frames[fi]
                    self.frames.writeFrame(dv.Frame(int(t_f), np.ascontiguousarray(
                        rgb[:, :, ::-1])))
                fi += 1
        return wall0, t_first

    def close(self) -> None:
        """Closes the servers (clients see the stream end)."""
        self.events = None
        self.frames = None


__all__ = ["Prepared", "StreamServer", "event_stores", "free_port"]
