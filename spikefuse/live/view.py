"""Live logging to rerun (``rerun-sdk``, ``pip install spikefuse[live]``): the events, layer 3,
the CNN's box and the fused point, on the stream's clock (timeline ``stream``, seconds).

Entities: ``camera/events`` (points, ON green / OFF red, every ``view_every`` epochs),
``camera/layer3`` (the layer-3 survivors, same cadence), ``camera/snn`` (the filter's peak when
``found``), ``camera/fused`` (the tracker's point), ``camera/cnn`` (the box of each CNN run),
``camera/frame`` (each frame handed to the CNN), and scalars ``latency/e2e_ms`` and
``latency/cnn_ms``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

MAX_POINTS = 20_000
"""The most events logged per view update (a seeded subsample beyond)."""


def import_rerun():
    """rerun, or a ValueError saying how to install it."""
    try:
        import rerun as rr
    except ImportError:
        raise ValueError("--view needs rerun-sdk: pip install rerun-sdk (or spikefuse[live])") \
            from None
    return rr


class RerunView:
    """Logs the live run to a rerun viewer or an ``.rrd`` file.

    Args:
        target: an ``.rrd`` path to save to, or ``None`` to spawn (or connect to) a viewer.
        sensor_size: ``(W, H)`` px.

    Raises:
        ValueError: without rerun-sdk, or for a target that is not an ``.rrd`` file.
    """

    def __init__(self, target: str | Path | None, sensor_size: tuple[int, int]) -> None:
        rr = import_rerun()
        self._rr = rr
        self._rng = np.random.default_rng(0)
        rr.init("spikefuse-run")
        if target is None:
            rr.spawn()
        else:
            p = Path(target)
            if p.suffix.lower() != ".rrd":
                raise ValueError(f"--view {p}: expected a file ending in .rrd")
            rr.save(str(p))
        self.sensor_size = tuple(sensor_size)

    def _time(self, t_us: int) -> None:
        rr = self._rr
        if hasattr(rr, "set_time"):
            rr.set_time("stream", duration=t_us / 1e6)
        else:  # rerun < 0.23
            rr.set_time_seconds("stream", t_us / 1e6)

    def log_epoch(self, t_end_us: int, segments, output, snn_found: bool, row,
                  full: bool) -> None:
        """One epoch: the fused point and latency always; events and layer 3 when ``full``."""
        rr = self._rr
        self._time(t_end_us)
        if row.found:
            rr.log("camera/fused", rr.Points2D([[row.x, row.y]], radii=6.0, colors=[255, 200, 0]))
        else:
            rr.log("camera/fused", rr.Clear(recursive=False))
        if snn_found:
            rr.log("camera/snn", rr.Points2D([[row.snn_x, row.snn_y]], radii=4.0,
                                             colors=[0, 160, 255]))
        if np.isfinite(row.e2e_latency_ms):
            rr.log("latency/e2e_ms", rr.Scalars(row.e2e_latency_ms) if hasattr(rr, "Scalars")
                   else rr.Scalar(row.e2e_latency_ms))
        if not full:
            return
        ev = np.concatenate(segments) if segments else np.zeros(0)
        if ev.size:
            if ev.size > MAX_POINTS:
                ev = ev[np.sort(self._rng.choice(ev.size, MAX_POINTS, replace=False))]
            pos = np.stack([ev["x"], ev["y"]], axis=1).astype(np.float32)
            col = np.where((ev["p"] > 0)[:, None], [[40, 200, 40]], [[220, 40, 40]])
            rr.log("camera/events", rr.Points2D(pos, radii=0.5, colors=col.astype(np.uint8)))
        if output.s3 is not None:
            ys, xs = np.nonzero(np.asarray(output.s3))
            rr.log("camera/layer3", rr.Points2D(np.stack([xs, ys], axis=1).astype(np.float32),
                                                radii=1.0, colors=[255, 255, 255]))

    def log_cnn(self, outcome) -> None:
        """A finished CNN run: its box at its frame's time, and its latency."""
        rr = self._rr
        self._time(outcome.frame_t_us)
        if outcome.found and outcome.box is not None:
            x0, y0, x1, y1 = outcome.box
            rr.log("camera/cnn", rr.Boxes2D(array=[x0, y0, x1, y1],
                                            array_format=rr.Box2DFormat.XYXY,
                                            labels=[f"{outcome.score:.2f}"]))
        else:
            rr.log("camera/cnn", rr.Clear(recursive=False))

    def log_frame(self, frame) -> None:
        """A frame handed to the CNN."""
        rr = self._rr
        self._time(frame.t_us)
        rr.log("camera/frame", rr.Image(frame.rgb))

    def close(self) -> None:
        """Flushes the recording."""
        try:
            self._rr.disconnect()
        except Exception:  # noqa: BLE001 - best effort at shutdown
            pass


__all__ = ["MAX_POINTS", "RerunView", "import_rerun"]
