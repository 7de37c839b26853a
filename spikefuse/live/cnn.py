"""The detector in its own process: one inference at a time, on the newest frame.

The live loop must not wait for the CNN (about 170 ms per 640×480 frame on one core of this
project's CPU, against a 3.78 ms epoch), and must not share the interpreter lock with it:
torchvision's detection heads run much Python between their kernels. So the detector runs in a
child process (``multiprocessing`` *spawn*), with its torch threads limited (default 1), fed
over a pipe:

- :meth:`CnnWorker.submit` hands the worker a frame when it is idle (one in flight at most);
- :meth:`CnnWorker.poll` returns a finished :class:`CnnOutcome` without blocking, stamped with
  the wall-clock time it was received — the live loop maps that time to the stream's clock, so
  the latency the fusion sees is the real one (frame capture to result in hand).

The child ignores Ctrl-C (SIGINT reaches the whole process group): the parent stops it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from typing import NamedTuple

import numpy as np


class CnnOutcome(NamedTuple):
    """A finished inference.

    Attributes:
        seq: the frame's sequence number.
        frame_t_us: its capture time, µs (stream clock).
        found, box, score: the :class:`~spikefuse.fusion.timeline.Detection`'s fields (box
            ``(x0, y0, x1, y1)`` px or ``None``).
        compute_ms: the inference's own time in the worker, ms.
        submit_ns: when the frame was handed over (wall clock, ns).
        receive_ns: when the result was received (wall clock, ns).
    """

    seq: int
    frame_t_us: int
    found: bool
    box: tuple[float, float, float, float] | None
    score: float
    compute_ms: float
    submit_ns: int
    receive_ns: int


def _worker_main(conn, checkpoint, score_threshold, verifier, threads, warm_size,
                 nice) -> None:
    """The child: load the detector, warm it up, then answer frames until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if nice:
        try:
            os.nice(int(nice))
        except OSError:
            pass
    try:
        import torch

        torch.set_num_threads(int(threads))
        try:
            torch.set_num_interop_threads(1)
        except RuntimeError:
            pass
        from spikefuse.detect.infer import FrameDetector

        det = FrameDetector.from_checkpoint(checkpoint, score_threshold, threads=int(threads),
                                            verifier=verifier)
        warm_ms = det.measure_latency_ms(warm_size, repeats=1, warmup=1)
    except BaseException as exc:  # noqa: BLE001 - sent to the parent as one line
        conn.send(("error", " ".join(f"{type(exc).__name__}: {exc}".split())))
        return
    conn.send(("ready", warm_ms))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        seq, t_us, rgb = msg
        t0 = time.perf_counter()
        try:
            d = det(rgb)
        except BaseException as exc:  # noqa: BLE001
            conn.send(("error", " ".join(f"{type(exc).__name__}: {exc}".split())))
            return
        ms = (time.perf_counter() - t0) * 1e3
        box = None if d.box is None else tuple(float(v) for v in d.box)
        conn.send(("result", seq, t_us, bool(d.found), box, float(d.score), ms))


class CnnWorker:
    """The detector process (see the module notes).

    Args:
        checkpoint: the detector checkpoint (``None``: the shipped one).
        score_threshold: a drone counts at or above this score.
        verifier: ``"auto"``, ``"none"`` or a verifier file
            (:func:`~spikefuse.detect.infer.resolve_verifier`).
        threads: torch threads of the worker (≥ 1).
        warm_size: ``(W, H)`` px of the warm-up frame.
        start_timeout_s: the most seconds loading and warming up may take.
        nice: the worker's niceness increment (``os.nice``; 10 by default: on a small CPU the
            epoch loop, whose deadline is 3.78 ms, gets the cores first and the CNN the rest —
            its latency is measured either way).

    Raises:
        ValueError: when the worker fails to load the detector or does not get ready in time.
    """

    def __init__(self, checkpoint=None, score_threshold: float = 0.5, verifier="auto",
                 threads: int = 1, warm_size: tuple[int, int] = (640, 480),
                 start_timeout_s: float = 120.0, nice: int = 10) -> None:
        if int(threads) < 1:
            raise ValueError(f"--cnn-threads must be ≥ 1; got {threads}")
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        old = signal.getsignal(signal.SIGINT)
        # the child inherits an ignored SIGINT through exec, so Ctrl-C during its start-up
        # cannot kill it with a traceback either
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            self._proc = ctx.Process(target=_worker_main, name="spikefuse-cnn", daemon=True,
                                     args=(child, None if checkpoint is None else str(checkpoint),
                                           float(score_threshold),
                                           None if verifier is None else str(verifier),
                                           int(threads), tuple(warm_size), int(nice)))
            self._proc.start()
        finally:
            signal.signal(signal.SIGINT, old)
        child.close()
        self.busy: tuple[int, int, int] | None = None  # (seq, frame_t_us, submit_ns)
        self.runs = 0
        self.warm_ms = float("nan")
        try:
            if not self._conn.poll(start_timeout_s):
                raise ValueError(f"the CNN worker was not ready within {start_timeout_s:g} s")
            msg = self._conn.recv()
        except (EOFError, OSError):
            self.close()
            raise ValueError("the CNN worker died while loading the detector") from None
        except BaseException:
            self.close()
            raise
        if msg[0] == "error":
            self.close()
            raise ValueError(f"the CNN worker cannot load the detector: {msg[1]}")
        self.warm_ms = float(msg[1])

    @property
    def idle(self) -> bool:
        """No inference in flight."""
        return self.busy is None

    def submit(self, seq: int, frame_t_us: int, rgb: np.ndarray) -> None:
        """Starts an inference on a frame (``rgb`` uint8 ``(H, W, 3)``, ``frame_t_us`` µs).

        Raises:
            ValueError: when one is already in flight or the worker is gone.
        """
        if self.busy is not None:
            raise ValueError("the CNN worker runs one inference at a time")
        try:
            self._conn.send((int(seq), int(frame_t_us), rgb))
        except (BrokenPipeError, OSError):
            raise ValueError("the CNN worker has stopped") from None
        self.busy = (int(seq), int(frame_t_us), time.monotonic_ns())

    def poll(self) -> CnnOutcome | None:
        """The finished inference, if there is one (never blocks).

        Raises:
            ValueError: when the worker failed or died.
        """
        if self.busy is None:
            return None
        try:
            if not self._conn.poll():
                return None
            msg = self._conn.recv()
        except (EOFError, OSError):
            raise ValueError("the CNN worker died") from None
        now = time.monotonic_ns()
        if msg[0] == "error":
            raise ValueError(f"the CNN worker failed: {msg[1]}")
        _, seq, t_us, found, box, score, ms = msg
        submit_ns = self.busy[2]
        self.busy = None
        self.runs += 1
        return CnnOutcome(int(seq), int(t_us), bool(found), box, float(score), float(ms),
                          submit_ns, now)

    def close(self, timeout_s: float = 3.0) -> None:
        """Stops the worker (asks, then terminates it after ``timeout_s`` s)."""
        proc = getattr(self, "_proc", None)
        try:
            self._conn.send(None)
        except (BrokenPipeError, OSError, ValueError):
            pass
        if proc is not None and proc.pid is not None:
            proc.join(timeout_s)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout_s)
        try:
            self._conn.close()
        except OSError:
            pass


__all__ = ["CnnOutcome", "CnnWorker"]
