"""Localization metrics (docs/design.md, "Metrics").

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


def as_positions(position) -> np.ndarray:
    """``(N, 2)`` float64 ``(x, y)`` px positions (an empty input is ``(0, 2)``).

    Raises:
        ValueError: for any other shape (a ``(2, N)`` array of x and y rows included).
    """
    pos = np.asarray(position, dtype=np.float64)
    if pos.size == 0:
        return pos.reshape(0, 2)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"positions must be (N, 2) (x, y) px; got shape {pos.shape}")
    return pos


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
    pos = as_positions(position)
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


def tracking_accuracy(
    t_us: np.ndarray,
    position: np.ndarray,
    found: np.ndarray,
    truth: GroundTruth,
    radius_px: float = 50.0,
    tick_us: int = 1000,
    start_us: int | None = None,
    end_us: int | None = None,
) -> float:
    """Fraction of time ticks, while the target is visible, at which the latest available output
    claims the target within ``radius_px`` of its true centre (what a controller feels).

    Ticks are ``start_us, start_us + tick_us, …`` below ``end_us`` (default: the truth's
    labelled span); a tick before any output, or whose latest output does not claim the target,
    is a miss.

    Args:
        t_us: availability times, non-decreasing, µs, ``(N,)``.
        position: ``(x, y)`` px per output, ``(N, 2)``.
        found: per output, ``(N,)``.
        truth: the ground truth (sampled and held at each tick).
        radius_px: hit radius, px.
        tick_us: tick spacing, µs.
        start_us: first tick; default the truth's first time.
        end_us: end of the ticks (exclusive); default the truth's labelled end (its last time
            plus one tick when it has no explicit end).

    Returns:
        The fraction, or NaN when the target is never visible at a tick.

    Raises:
        ValueError: on mismatched shapes, decreasing times or non-positive tick/radius.
    """
    t = np.asarray(t_us, dtype=np.int64)
    pos = as_positions(position)
    claimed = np.asarray(found, dtype=bool)
    if not (t.ndim == 1 and pos.shape[0] == t.size and claimed.shape == t.shape):
        raise ValueError(f"t_us {t.shape}, position {pos.shape} and found {claimed.shape} must "
                         "describe the same N outputs")
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise ValueError("output times must not decrease")
    if not (tick_us >= 1 and int(tick_us) == tick_us and radius_px > 0):
        raise ValueError(f"tick_us must be a whole number of µs ≥ 1 and radius_px > 0; got "
                         f"{tick_us}, {radius_px}")
    if len(truth) == 0:
        return float("nan")
    start = int(truth.t_us[0]) if start_us is None else int(start_us)
    if end_us is None:
        end_us = truth.labelled_until_us if truth.labelled_until_us is not None else \
            int(truth.t_us[-1]) + int(tick_us)
    ticks = np.arange(start, int(end_us), int(tick_us), dtype=np.int64)
    ticks = ticks[np.asarray(truth.is_labelled(ticks), dtype=bool).reshape(ticks.shape)]
    gi = np.maximum(np.searchsorted(truth.t_us, ticks, side="right") - 1, 0)
    visible = truth.visible[gi]
    if not visible.any():
        return float("nan")
    ticks, gi = ticks[visible], gi[visible]
    oi = np.searchsorted(t, ticks, side="right") - 1
    have = oi >= 0
    hit = np.zeros(ticks.size, dtype=bool)
    o = oi[have]
    err = np.linalg.norm(pos[o] - truth.center[gi[have]], axis=1)
    hit[have] = claimed[o] & (err <= radius_px)
    return float(hit.mean())


def f_beta(accuracy: float, hit_rate: float, beta: float = 1.0) -> float:
    """The F-beta score of accuracy (outputs within the radius / outputs, the precision side)
    and hit rate (visible instants with an output within the radius, the recall side).

    Args:
        accuracy: in [0, 1], NaN when there were no outputs.
        hit_rate: in [0, 1], NaN when the target was never visible.
        beta: ``1`` for F1; below 1 weighs accuracy more, above 1 the hit rate.

    Returns:
        NaN when ``hit_rate`` is NaN, 0 when it is 0 (nothing was right), else
        ``(1 + β²)·accuracy·hit / (β²·accuracy + hit)``.
    """
    if hit_rate != hit_rate:
        return float("nan")
    if hit_rate == 0:
        return 0.0
    b2 = float(beta) ** 2
    return (1 + b2) * accuracy * hit_rate / (b2 * accuracy + hit_rate)


def fused_latency_us(total_latency_us: float, n_outputs: int) -> float:
    """The paper's fused latency: total processing latency over the number of outputs.

    Args:
        total_latency_us: the sum of the latencies of every SNN epoch and CNN inference run, µs.
        n_outputs: the outputs the system gave (SNN and CNN together).

    Returns:
        µs per output; NaN without outputs.
    """
    if n_outputs < 0 or total_latency_us < 0:
        raise ValueError("total_latency_us and n_outputs must be ≥ 0")
    return float(total_latency_us) / n_outputs if n_outputs else float("nan")


def threshold_sweep(visible: np.ndarray, top_score: np.ndarray, centre_error_px: np.ndarray,
                    thresholds: np.ndarray, radius_px: float = 50.0) -> list[dict[str, float]]:
    """A detector's frame-level hits, wrong claims and misses at each score threshold.

    A frame is a hit at threshold ``t`` when the target is visible, the top score is ≥ ``t``
    and the top box's centre is within ``radius_px`` of the true centre; a wrong claim when the
    top score is ≥ ``t`` and it is not a hit (target absent, or the box elsewhere); a miss when
    the target is visible and it is not a hit.

    Args:
        visible: per frame, the target visible, bool ``(N,)``.
        top_score: per frame, the detector's top drone score (0 without a box), ``(N,)``.
        centre_error_px: per frame, the top box centre's distance to the true centre, px
            (NaN when either is missing), ``(N,)``.
        thresholds: the thresholds to try, ``(K,)``.
        radius_px: the hit radius, px.

    Returns:
        Per threshold, ascending: ``threshold``, ``hits``, ``wrong_claims``, ``misses``,
        ``recall`` (hits / visible frames, NaN without any) and ``f1``
        (``2·hits / (2·hits + wrong_claims + misses)``, NaN when all three are 0).

    Raises:
        ValueError: for arrays of different lengths or a threshold outside [0, 1].
    """
    vis = np.asarray(visible, dtype=bool)
    score = np.asarray(top_score, dtype=np.float64)
    err = np.asarray(centre_error_px, dtype=np.float64)
    if not vis.shape == score.shape == err.shape or vis.ndim != 1:
        raise ValueError(f"visible {vis.shape}, top_score {score.shape} and centre_error_px "
                         f"{err.shape} must be (N,) arrays of one length")
    ts = np.sort(np.asarray(thresholds, dtype=np.float64).ravel())
    if ts.size and not (np.all(np.isfinite(ts)) and ts[0] >= 0 and ts[-1] <= 1):
        raise ValueError(f"thresholds must be in [0, 1]; got {ts.tolist()}")
    near = vis & (np.nan_to_num(err, nan=np.inf) <= radius_px)
    rows = []
    for t in ts:
        claimed = score >= t
        hits = int((claimed & near).sum())
        wrong = int(claimed.sum()) - hits
        misses = int(vis.sum()) - hits
        denom = 2 * hits + wrong + misses
        rows.append({"threshold": float(t), "hits": hits, "wrong_claims": wrong,
                     "misses": misses,
                     "recall": hits / int(vis.sum()) if vis.any() else float("nan"),
                     "f1": 2 * hits / denom if denom else float("nan")})
    return rows


def best_threshold(sweep: list[dict[str, float]]) -> dict[str, float]:
    """The row of :func:`threshold_sweep` with the highest F1; of equal ones the highest
    threshold (the fewest claims).

    Raises:
        ValueError: when no row has a finite F1.
    """
    rows = [r for r in sweep if np.isfinite(r["f1"])]
    if not rows:
        raise ValueError("no threshold has a finite F1 (no visible target and no claims)")
    return max(rows, key=lambda r: (r["f1"], r["threshold"]))


@dataclass(frozen=True)
class StreamReport:
    """All metrics of one output stream (one row of the comparison tables).

    Attributes:
        name: the stream.
        score: accuracy, recall, false alarms, throughput (:class:`LocalizationScore`).
        tracking_accuracy: see :func:`tracking_accuracy`.
        median_latency_ms: median latency of the claimed outputs, ms.
    """

    name: str
    score: LocalizationScore
    tracking_accuracy: float
    median_latency_ms: float

    def row(self) -> dict[str, float | str | int]:
        """A flat dict (for CSV rows and tables)."""
        s = self.score
        return {"stream": self.name, "outputs": s.outputs, "accuracy": s.accuracy,
                "tracking_accuracy": self.tracking_accuracy, "recall": s.recall,
                "false_alarm_rate": s.false_alarm_rate, "median_error_px": s.median_error_px,
                "throughput_hz": s.throughput_hz, "median_latency_ms": self.median_latency_ms}


def report_stream(
    name: str,
    t_us: np.ndarray,
    position: np.ndarray,
    found: np.ndarray,
    latency_us: np.ndarray,
    truth: GroundTruth,
    radius_px: float = 50.0,
    duration_us: int | None = None,
    tick_us: int = 1000,
) -> StreamReport:
    """Scores one stream: :func:`score_outputs`, :func:`tracking_accuracy`, median latency.

    Args:
        name: the stream's name.
        t_us: availability times, µs ``(N,)``.
        position: ``(N, 2)`` px.
        found: ``(N,)``.
        latency_us: per output, µs ``(N,)``.
        truth: the ground truth.
        radius_px: hit radius, px.
        duration_us: duration for the throughput (default: the outputs' span).
        tick_us: tracking-accuracy tick, µs.

    Returns:
        The :class:`StreamReport`.
    """
    found = np.asarray(found, dtype=bool)
    lat = np.asarray(latency_us, dtype=np.float64)
    if lat.shape != found.shape:
        raise ValueError(f"latency_us {lat.shape} and found {found.shape} differ in shape")
    score = score_outputs(t_us, position, found, truth, radius_px, duration_us)
    track = tracking_accuracy(t_us, position, found, truth, radius_px, tick_us)
    med = float(np.median(lat[found])) / 1000.0 if found.any() else float("nan")
    return StreamReport(name, score, track, med)

