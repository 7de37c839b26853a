"""Localization metrics (DESIGN.md, "Fusion, time and metrics").

Pure functions over output streams: each output has an availability time (µs), a position
``(x, y)`` px and a ``found`` flag; the truth is a :class:`~spikefuse.events.GroundTruth`,
sampled and held at the moment each output is available.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikefuse.events.recording import GroundTruth


@dataclass(frozen=True)
class LocalizationScore:
    """Scores of one output stream.

    Attributes:
        outputs: outputs that claimed the target (``found``).
        accuracy: fraction of those within ``radius_px`` of the true centre at their
            availability time (an output while the target is absent counts as wrong); NaN when
            there are none.
        recall: fraction of labelled instants with the target visible at which the stream
            claimed it.
        false_alarm_rate: fraction of labelled instants with the target absent at which the
            stream claimed it; NaN when the target is never absent.
        median_error_px: median distance of the correct-time claims to the truth while it was
            visible; NaN when there are none.
        throughput_hz: claimed outputs per second of stream duration.
        radius_px: the accuracy radius.
    """

    outputs: int
    accuracy: float
    recall: float
    false_alarm_rate: float
    median_error_px: float
    throughput_hz: float
    radius_px: float


def score_outputs(
    t_us: np.ndarray,
    position: np.ndarray,
    found: np.ndarray,
    truth: GroundTruth,
    radius_px: float = 50.0,
    duration_us: int | None = None,
) -> LocalizationScore:
    """Scores a stream of outputs against the ground truth.

    Args:
        t_us: availability time of each output in µs, shape ``(N,)``.
        position: ``(x, y)`` px per output, shape ``(N, 2)``.
        found: whether each output claims the target, shape ``(N,)``.
        truth: the ground truth; outputs outside its labelled span are ignored.
        radius_px: an output is correct within this distance (px) of the true centre.
        duration_us: stream duration for the throughput; ``t_us[-1] − t_us[0]`` when ``None``.

    Returns:
        The :class:`LocalizationScore`.

    Raises:
        ValueError: on mismatched shapes or a non-positive radius.
    """
    t = np.asarray(t_us, dtype=np.int64)
    pos = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    claimed = np.asarray(found, dtype=bool)
    if not (t.ndim == 1 and pos.shape[0] == t.size and claimed.shape == t.shape):
        raise ValueError(
            f"t_us {t.shape}, position {pos.shape} and found {claimed.shape} must describe the "
            "same N outputs"
        )
    if not radius_px > 0:
        raise ValueError(f"radius_px must be > 0; got {radius_px}")
    keep = np.asarray(truth.is_labelled(t), dtype=bool).reshape(t.shape)
    t, pos, claimed = t[keep], pos[keep], claimed[keep]
    idx = np.maximum(np.searchsorted(truth.t_us, t, side="right") - 1, 0)
    visible = truth.visible[idx]
    err = np.linalg.norm(pos - truth.center[idx], axis=1)
    correct = claimed & visible & (err <= radius_px)
    n_claimed = int(claimed.sum())
    if duration_us is None:
        duration_us = int(t[-1] - t[0]) if t.size > 1 else 0
    seen = claimed & visible
    return LocalizationScore(
        outputs=n_claimed,
        accuracy=float(correct.sum() / n_claimed) if n_claimed else float("nan"),
        recall=float(seen.sum() / visible.sum()) if visible.any() else float("nan"),
        false_alarm_rate=float((claimed & ~visible).sum() / (~visible).sum())
        if (~visible).any() else float("nan"),
        median_error_px=float(np.median(err[seen])) if seen.any() else float("nan"),
        throughput_hz=n_claimed / (duration_us * 1e-6) if duration_us > 0 else float("nan"),
        radius_px=float(radius_px),
    )
