"""Chase results as table rows, figures like the paper's Fig. 6 (paths, distance) and Fig. 7
(accuracy against latency of SNN-only, CNN-only and fused), and an annotated video.

Matplotlib is imported lazily, with the non-interactive ``Agg`` backend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spikefuse.sim.chase import ChaseResult, steering_stream

ROW_COLUMNS = ("world", "trajectory", "seed", "mode", "seconds", "in_view", "in_fov",
               "escapes", "escaped_at_end", "final_distance_m", "min_distance_m", "accuracy",
               "tracking_accuracy", "throughput_hz", "median_latency_ms", "fused_latency_ms",
               "snn_accuracy", "cnn_accuracy", "fused_accuracy", "cnn_recall", "cnn_runs",
               "tracking_error_px", "tracking_error_p90_px", "maneuver_median_error_px",
               "close_median_error_px", "tracking_accuracy_50px", "tracking_accuracy_20px",
               "maneuver_times_s")
"""Columns of :func:`chase_row`."""


def chase_row(result: ChaseResult, **labels: Any) -> dict[str, Any]:
    """One chase as a flat row (:data:`ROW_COLUMNS`).

    ``accuracy``, ``tracking_accuracy``, ``throughput_hz`` and ``median_latency_ms`` are those
    of the stream that steered (``mode``); ``*_accuracy`` are every stream's; ``cnn_recall``
    is the share of the CNN's results that found the prey among those available while it was
    in view (:class:`~spikefuse.metrics.LocalizationScore`).

    Args:
        result: the chase.
        **labels: ``world``, ``trajectory``, ``seed`` (or anything else) to include.
    """
    steer = result.reports[steering_stream(result.mode)].row()
    dist = result.distance_m[np.isfinite(result.distance_m)]
    row = {k: labels.get(k, "") for k in ("world", "trajectory", "seed")}
    row.update({
        "mode": result.mode, "seconds": result.seconds, "in_view": result.in_view_fraction,
        "in_fov": result.in_fov_fraction,
        "escapes": result.escapes, "escaped_at_end": int(result.escaped_at_end),
        "final_distance_m": float(dist[-1]) if dist.size else float("nan"),
        "min_distance_m": float(dist.min()) if dist.size else float("nan"),
        "accuracy": steer["accuracy"], "tracking_accuracy": steer["tracking_accuracy"],
        "throughput_hz": steer["throughput_hz"], "median_latency_ms": steer["median_latency_ms"],
        "fused_latency_ms": result.fused_latency_ms,
        "snn_accuracy": result.reports["snn"].score.accuracy,
        "cnn_accuracy": result.reports["cnn"].score.accuracy,
        "fused_accuracy": result.reports["fused"].score.accuracy,
        "cnn_recall": result.reports["cnn"].score.recall,
        "cnn_runs": result.cnn_runs,
    })
    row.update(steer_error_columns(result))
    row["maneuver_times_s"] = " ".join(f"{t:.3f}" for t in result.maneuver_times_s)
    for k, v in labels.items():
        row.setdefault(k, v)
    return row


def steer_error_columns(result: ChaseResult) -> dict[str, float]:
    """The steering estimate's error over the samples with the prey in view
    (:attr:`~spikefuse.sim.chase.ChaseResult.steer_error_px`): median and 90th percentile
    (``inf`` where more than half / a tenth of them had no estimate), the median over the
    manoeuvre windows and over the close phase (within
    :data:`~spikefuse.sim.chase.CLOSE_DISTANCE_M`; NaN when there is none), and the share
    within 50 and 20 px."""
    from spikefuse.sim.chase import CLOSE_DISTANCE_M

    err = np.asarray(result.steer_error_px, dtype=np.float64)
    seen = ~np.isnan(err)
    nan = float("nan")
    if not seen.any():
        return {"tracking_error_px": nan, "tracking_error_p90_px": nan,
                "maneuver_median_error_px": nan, "close_median_error_px": nan,
                "tracking_accuracy_50px": nan, "tracking_accuracy_20px": nan}
    e = err[seen]
    man = err[seen & np.asarray(result.maneuver_window, dtype=bool)]
    dist = np.asarray(result.distance_m, dtype=np.float64)
    close = err[seen & (dist <= CLOSE_DISTANCE_M)] if dist.shape == err.shape else e[:0]
    return {"tracking_error_px": float(np.median(e)),
            "tracking_error_p90_px": float(np.percentile(e, 90, method="lower")),
            "maneuver_median_error_px": float(np.median(man)) if man.size else nan,
            "close_median_error_px": float(np.median(close)) if close.size else nan,
            "tracking_accuracy_50px": float(np.mean(e <= 50.0)),
            "tracking_accuracy_20px": float(np.mean(e <= 20.0))}


def format_rows(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    """Rows as an aligned text table (floats with 3 decimals)."""
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        return str(v)

    table = [list(columns)] + [[cell(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(columns))]
    return "\n".join("  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True))
                     for r in table)


def sign_test_p(wins: int, losses: int) -> float:
    """Two-sided exact sign test: the chance of a split at least as uneven as ``wins`` :
    ``losses`` when either side is equally likely (ties left out beforehand).

    Args:
        wins: pairs in which one side was larger.
        losses: pairs in which the other side was.

    Returns:
        The p-value in (0, 1]; 1.0 without untied pairs.
    """
    if wins < 0 or losses < 0:
        raise ValueError(f"counts must be ≥ 0; got {wins}, {losses}")
    n, k = wins + losses, min(wins, losses)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return float(min(1.0, 2.0 * tail))


def paired_in_view(baseline: Sequence[dict[str, Any]], other: Sequence[dict[str, Any]],
                   tolerance: float = 1e-9) -> list[dict[str, Any]]:
    """Time in view of two sets of chases compared pair by pair (same world, trajectory and
    seed, so the same prey path), per world.

    Args:
        baseline: rows (:func:`chase_row`, or read back from ``results.csv``), e.g. CNN-only.
        other: rows of the compared chases, e.g. fused.
        tolerance: differences within this are ties.

    Returns:
        Per world (sorted): ``pairs``, ``longer`` / ``shorter`` / ``equal`` (runs in which
        ``other`` kept the prey in view longer, shorter, as long), ``mean_difference``
        (``other − baseline``, share of the run) and ``sign_test_p`` (:func:`sign_test_p` on
        longer against shorter).

    Raises:
        ValueError: when a side holds the same world, trajectory and seed twice.
    """
    def index(rows: Sequence[dict[str, Any]], side: str) -> dict[tuple, float]:
        out: dict[tuple, float] = {}
        for r in rows:
            key = (str(r["world"]), str(r["trajectory"]), str(r["seed"]))
            if key in out:
                raise ValueError(f"the {side} rows hold {key} twice; compare one mode at a time")
            out[key] = float(r["in_view"])
        return out

    a, b = index(baseline, "baseline"), index(other, "compared")
    common = sorted(a.keys() & b.keys())
    table = []
    for world in sorted({k[0] for k in common}):
        diffs = np.array([b[k] - a[k] for k in common if k[0] == world])
        longer, shorter = int((diffs > tolerance).sum()), int((diffs < -tolerance).sum())
        table.append({"world": world, "pairs": int(diffs.size), "longer": longer,
                      "shorter": shorter, "equal": int(diffs.size) - longer - shorter,
                      "mean_difference": float(diffs.mean()),
                      "sign_test_p": sign_test_p(longer, shorter)})
    return table


PAIRED_COLUMNS = ("world", "pairs", "longer", "shorter", "equal", "mean_difference",
                  "sign_test_p")
"""Columns of :func:`paired_in_view`."""


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@dataclass(frozen=True)
class ChaseTrace:
    """What the figures need of one chase, small enough to send back from a worker process.

    The attribute names are :class:`~spikefuse.sim.chase.ChaseResult`'s.

    Attributes:
        mode: the steering stream.
        in_view_fraction: share of the chase with the prey in view.
        escapes: escapes (:func:`~spikefuse.sim.chase.count_escapes`).
        predator_xy: predator positions per tick (m, world, top view), ``(N, 2)``.
        prey_xy: prey positions at the same ticks, ``(N, 2)``.
        distance_t_s: times of the distance samples, s.
        distance_m: predator–prey distance per sample, m.
        points: per stream ``(latency_ms, accuracy)`` (:func:`latency_accuracy_points`).
        streams: per stream the :meth:`~spikefuse.metrics.StreamReport.row` (SNN, CNN, fused).
    """

    mode: str
    in_view_fraction: float
    escapes: int
    predator_xy: np.ndarray
    prey_xy: np.ndarray
    distance_t_s: np.ndarray
    distance_m: np.ndarray
    points: dict[str, tuple[float, float]]
    streams: list[dict[str, Any]]

    @classmethod
    def from_result(cls, result: ChaseResult) -> ChaseTrace:
        return cls(mode=result.mode, in_view_fraction=result.in_view_fraction,
                   escapes=result.escapes, predator_xy=result.predator_xy,
                   prey_xy=result.prey_xy, distance_t_s=result.distance_t_s,
                   distance_m=result.distance_m, points=latency_accuracy_points(result),
                   streams=[r.row() for r in result.reports.values()])


def plot_chase_cell(traces: dict[str, ChaseTrace | ChaseResult], path: str | Path,
                    title: str = "") -> Path:
    """One chase flown in several modes, like the paper's Fig. 6: top view of predator and
    prey paths per mode (start marked) and the distance against time of all of them.

    Args:
        traces: per mode (e.g. ``"cnn"``, ``"fused"``) its :class:`ChaseTrace` or result.
        path: the PNG to write.
        title: the figure's title.

    Returns:
        ``path``.
    """
    plt = _plt()
    n = len(traces)
    fig, axes = plt.subplots(1, n + 1, figsize=(4.3 * (n + 1), 4), squeeze=False)
    for ax, (name, r) in zip(axes[0][:n], traces.items(), strict=True):
        ax.plot(r.prey_xy[:, 0], r.prey_xy[:, 1], color="tab:red", label="prey")
        ax.plot(r.predator_xy[:, 0], r.predator_xy[:, 1], color="tab:blue", label="predator")
        ax.scatter(r.prey_xy[:1, 0], r.prey_xy[:1, 1], color="tab:red", marker="o")
        ax.scatter(r.predator_xy[:1, 0], r.predator_xy[:1, 1], color="tab:blue", marker="o")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_title(f"{name}: in view {r.in_view_fraction:.0%}, escapes {r.escapes}")
        ax.legend(loc="best", fontsize=8)
    ax = axes[0][n]
    for name, r in traces.items():
        ax.plot(r.distance_t_s, r.distance_m, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to prey (m)")
    ax.legend()
    ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def protocol_points(traces: Sequence[ChaseTrace]) -> dict[str, list[tuple[float, float]]]:
    """Fig. 7's points over a set of chases: the SNN's of every chase (it runs in every mode),
    and per steering mode its steering stream's (non-finite points left out).

    Args:
        traces: the chases.

    Returns:
        ``{"snn": [...], "cnn": [...], "fused": [...], ...}`` of ``(latency_ms, accuracy)``
        per mode flown, ready for :func:`plot_accuracy_latency`.
    """
    points: dict[str, list[tuple[float, float]]] = {"snn": []}
    for t in traces:
        points["snn"].append(t.points["snn"])
        if t.mode != "snn":
            points.setdefault(t.mode, []).append(t.points[steering_stream(t.mode)])
    return {k: [p for p in v if all(map(math.isfinite, p))] for k, v in points.items()}


def plot_accuracy_latency(points: dict[str, Sequence[tuple[float, float]]], path: str | Path,
                          title: str = "") -> Path:
    """Accuracy against latency (like Fig. 7): ``points[name]`` = ``(latency_ms, accuracy)``
    pairs (one per run); medians are drawn large. Returns ``path``."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 4))
    colours = {"snn": "tab:orange", "cnn": "tab:green", "fused": "tab:red",
               "cnn-track": "tab:blue", "alg2": "tab:purple", "falanga": "tab:brown"}
    for name, pts in points.items():
        a = np.asarray(pts, dtype=float).reshape(-1, 2)
        ok = np.isfinite(a).all(axis=1)
        a = a[ok]
        if not a.size:
            continue
        c = colours.get(name)
        ax.scatter(a[:, 0], a[:, 1], alpha=0.35, color=c, s=14)
        ax.scatter(np.median(a[:, 0]), np.median(a[:, 1]), color=c, s=90, edgecolor="k",
                   label=f"{name} (median)")
    ax.set_xscale("log")
    ax.set_xlabel("latency per output (ms)")
    ax.set_ylabel("accuracy within radius")
    ax.set_ylim(-0.02, 1.02)
    if title:
        ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def latency_accuracy_points(result: ChaseResult) -> dict[str, tuple[float, float]]:
    """Per stream ``(latency_ms, accuracy)`` of one chase, the paper's Fig. 7 axes: SNN and
    CNN at their median latency, fused at the paper's fused latency."""
    out = {}
    for name in ("snn", "cnn", "fused"):
        rep = result.reports[name]
        lat = result.fused_latency_ms if name == "fused" else rep.median_latency_ms
        out[name] = (lat, rep.score.accuracy)
    return out


def write_chase_video(path: str | Path, frames: Sequence[tuple[int, np.ndarray]],
                      controller: Any, recording: Any, slow: bool = False) -> Path | None:
    """A chase's video in real time (``slow``: one epoch per video frame, the latest rendered
    frame held), one panelled frame per rendered frame
    (:func:`~spikefuse.fusion.overlay.compose_panels`): the camera with the latest CNN box
    available at the frame's time; the events of the last frame period with layer 3's survivors
    (kept by a controller made with ``record_layer3``) and the SNN's point; the fused point, the
    prey's true box and the suspicion trace; a legend.

    Args:
        path: the mp4 to write.
        frames: ``(t_us, rgb)`` per rendered frame (``run_chase``'s ``on_frame``), RGB uint8.
        controller: the chase's :class:`~spikefuse.sim.chase.ChaseController`.
        recording: the chase's recording (its events and ground truth).
        slow: one SNN epoch per video frame (at the rendered frame rate: slow motion).

    Returns:
        ``path``, or ``None`` without frames (nothing written).

    Raises:
        ValueError: when OpenCV cannot write the file.
    """
    from spikefuse.cli.outputs import mp4_writer
    from spikefuse.fusion.overlay import compose_panels

    if not frames:
        return None
    tl = controller.timeline
    snn, fused = tl.streams["snn"], tl.streams["fused"].arrays()
    layer3 = controller.layer3 or []
    l3_t = np.asarray([t for t, _ in layer3], dtype=np.int64)
    period = int(frames[1][0] - frames[0][0]) if len(frames) > 1 else 33_333
    truth = recording.ground_truth
    threshold = int(controller.config.fusion.suspicion_threshold)
    events = recording.events
    writer = None
    frame_t = np.asarray([t for t, _ in frames], dtype=np.int64)
    if slow:  # every epoch the controller saw, on the latest frame rendered by then
        epoch_us = int(controller.filter.cfg.epoch_us)
        ticks = [(int(t), frames[max(int(np.searchsorted(frame_t, t, side="right")) - 1, 0)][1],
                  epoch_us) for t in (l3_t if l3_t.size else
                                      np.asarray(tl.streams["snn"].t_us, dtype=np.int64))]
    else:
        ticks = [(int(t), rgb, period) for t, rgb in frames]
    try:
        for t, rgb, span in ticks:
            lo, hi = np.searchsorted(l3_t, [t - span, t], side="right")
            s3 = np.concatenate([xy for _, xy in layer3[lo:hi]]) if hi > lo else \
                np.zeros((0, 2), np.int64)
            box = None
            if truth is not None:
                st = truth.at(t)
                if st.visible and np.all(np.isfinite(st.box)):
                    box = tuple(float(v) for v in st.box)
            img = compose_panels(rgb, events.read_time(t - span, t), s3, t, snn,
                                 tl.cnn_runs, fused, truth_box=box,
                                 suspicion_threshold=threshold,
                                 title=f"chase, steered by {controller.config.mode}")
            if writer is None:
                writer = mp4_writer(Path(path), 1e6 / period, (img.shape[1], img.shape[0]),
                                    Path(path))
            writer.write(img)
    finally:
        if writer is not None:
            writer.release()
    return Path(path)


__all__ = ["PAIRED_COLUMNS", "ROW_COLUMNS", "ChaseTrace", "chase_row", "format_rows",
           "latency_accuracy_points", "paired_in_view", "plot_accuracy_latency",
           "plot_chase_cell", "protocol_points", "sign_test_p", "write_chase_video"]
