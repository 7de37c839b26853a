"""The three output streams drawn on a video frame, for the annotated videos of
``spikefuse track`` and ``spikefuse demo``. OpenCV is imported when drawing."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def draw_streams(img: np.ndarray, t_us: int, snn: Any, cnn_runs: Sequence[Any],
                 fused: Mapping[str, np.ndarray]) -> int:
    """Draws on ``img``, in place, the outputs available at ``t_us``: the SNN's latest output if
    it found the target (yellow circle, radius 6 px), the box of the latest CNN run finished by
    then if it found a drone (green) and the fused stream's latest output if found (red cross).

    Args:
        img: the frame, BGR uint8 ``(H, W, 3)``.
        t_us: the frame's time, µs.
        snn: the SNN stream (:class:`~spikefuse.fusion.timeline.OutputStream`: ``latest_at``,
            ``found``, ``position`` in px).
        cnn_runs: the CNN runs in time order (``available_t_us``, ``found``, ``box`` as
            ``(x0, y0, x1, y1)`` px).
        fused: the fused stream's ``arrays()`` (``t_us``, ``found``, ``position``).

    Returns:
        The index of the fused output available at ``t_us`` (−1 before the first), for
        drawing its suspicion.
    """
    import cv2

    j = snn.latest_at(t_us)
    if j >= 0 and snn.found[j]:
        x, y = snn.position[j]
        cv2.circle(img, (int(x), int(y)), 6, (0, 255, 255), 1)
    done = [r for r in cnn_runs if r.available_t_us <= t_us]
    if done and done[-1].found and done[-1].box is not None:
        x0, y0, x1, y1 = (int(round(v)) for v in done[-1].box)
        cv2.rectangle(img, (x0, y0), (x1, y1), (0, 255, 0), 2)
    f = int(np.searchsorted(fused["t_us"], t_us, side="right") - 1)
    if f >= 0 and fused["found"][f]:
        x, y = fused["position"][f]
        cv2.drawMarker(img, (int(x), int(y)), (0, 0, 255), cv2.MARKER_CROSS, 14, 2)
    return f


__all__ = ["draw_streams"]
