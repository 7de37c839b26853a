"""Golden vectors for the C++ target tracker (``hls/src/spikefuse_tracker.cpp``): seeded
synthetic scenarios run through :func:`spikefuse.fusion.kalman.tracker_step`, the inputs and the
expected outputs of every step written for ``hls/tb/tb_tracker.cpp``.

A scenario (:func:`synthetic_tracker_steps`) is a target in image coordinates that moves at a
constant velocity, manoeuvres (a constant acceleration for a while) and moves on, seen by a
rotating (optionally also translating) camera, so every step moves it by the motion field. A
CNN captures a frame every few steps; each result becomes available some ``latency_epochs``
later (with jitter, so results can arrive together or out of capture order); some find nothing,
a blackout finds nothing for long enough to end the track, a distractor stretch detects another
object far from the track (outside the gate, then a restart by re-acquisition, and back). Event
measurements come at most steps, some far outside the gate. Extra results probe the history's
edges: one older than the history (dropped as stale) and some captured exactly at the history's
first step (applied there, the rest replayed).

Format (``spikefuse-golden-tracker 1``), whitespace-separated tokens, floats as C99 hex floats
(``float.hex()``, read back bit for bit by ``strtod``)::

    spikefuse-golden-tracker 1
    sequences S
    sequence n_steps has_start start_us       (has_start 0: TrackState(), start_us ignored)
    camera fx fy cx cy
    config imm cv_accel_psd ca_jerk_psd mode_sojourn_s init_velocity_std_px_s
           init_accel_std_px_s2 cnn_noise_floor_px cnn_noise_box_frac event_noise_floor_px
           event_noise_box_frac gate_chi2 event_gate_chi2 events_when (0 always,
           1 cnn_missing, 2 never)
           reacquire_after max_misses max_coast_us
           max_position_std_px history_us default_box_px            (one line)
    step t_us n_cnn has_event
    ego wx wy wz has_translation tx ty tz depth
    cnn frame_t_us found x y has_box x0 y0 x1 y1                      (×n_cnn)
    event x y sigma_px                                                (when has_event)
    out found x y vx vy position_std maneuver event_accepted cnn_accepted stale data_t_us
    est x0 … x5 P00 P11 … P55 mu0 mu1     (combined mean, covariance diagonal, model
                                           probabilities; nan without a track, mu1 0 with CV)
    state misses outside_gate last_cnn_t_us box_px n_history history_t0_us

``has_translation`` is 1 when the ego-motion has both a velocity and a depth (the depth may
still be unknown: not finite or ≤ 0).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from spikefuse.fusion.kalman import (
    EVENTS_WHEN,
    EgoMotion,
    Measurement,
    TrackerConfig,
    TrackState,
    combine,
    initial_state,
    tracker_step,
)
from spikefuse.fusion.motion import Camera, motion_field
from spikefuse.fusion.tracker import CnnResult

TRACKER_MAGIC = "spikefuse-golden-tracker 1"
TRACKER_HISTORY = 256
"""``TRACKER_HISTORY`` of ``hls/src/spikefuse_tracker.h``: most history entries."""
TRACKER_MAX_CNN = 4
"""``TRACKER_MAX_CNN``: most CNN results per step and detections per history interval."""


class TrackerStep(NamedTuple):
    """One step of tracker input (the arguments of :func:`tracker_step` after the state).

    Attributes:
        t_us: the step's time, µs.
        ego: the camera's motion over the interval ending at ``t_us``.
        cnn_results: CNN results handed over at this step, in the order they became available.
        event: the event measurement at ``t_us``, or ``None``.
    """

    t_us: int
    ego: EgoMotion
    cnn_results: tuple[CnnResult, ...] = ()
    event: Measurement | None = None


class TrackerSequence(NamedTuple):
    """A run of the tracker from a fresh state.

    Attributes:
        camera: the intrinsics.
        config: the settings.
        start_us: where the history starts (:func:`initial_state`); ``None``: ``TrackState()``
            (the history then starts 1 µs before the first step).
        steps: the inputs.
    """

    camera: Camera
    config: TrackerConfig
    start_us: int | None
    steps: tuple[TrackerStep, ...]


def _hex(v: float) -> str:
    return float(v).hex()


def _omega(t_s: float, amplitude: float) -> tuple[float, float, float]:
    """A smooth gyro reading, rad/s: pitch, yaw and roll sinusoids."""
    return (amplitude * 0.45 * math.sin(2 * math.pi * 0.5 * t_s),
            amplitude * math.sin(2 * math.pi * 0.3 * t_s + 1.0),
            amplitude * 0.7 * math.cos(2 * math.pi * 0.4 * t_s))


def synthetic_tracker_steps(n_steps: int, seed: int, camera: Camera, config: TrackerConfig, *,
                            start_us: int | None = 0, epoch_us: int = 5000,
                            frame_steps: Sequence[int] = (8, 10, 0, 10, 12, 2),
                            latency_epochs: int = 30, p_miss: float = 0.15,
                            p_event: float = 0.7, p_event_outlier: float = 0.12,
                            omega_amplitude: float = 0.12, translation: bool = False,
                            manoeuvre: tuple[float, float] = (0.3, 0.45),
                            distractor: tuple[float, float] | None = (0.6, 0.66),
                            blackout: tuple[float, float] | None = (0.74, 0.83),
                            stale_at: Sequence[float] = (0.47,),
                            first_step_at: Sequence[float] = (0.4, 0.9),
                            first_step_restart_at: Sequence[float] = ()) -> list[TrackerStep]:
    """A seeded synthetic scenario (see the module notes).

    Fractions (``manoeuvre``, ``distractor``, ``blackout``, ``stale_at``, ``first_step_at``)
    are of ``n_steps``; a window ``(a, b)`` covers the steps from ``a·n`` to ``b·n``.

    Args:
        n_steps: number of steps.
        seed: random seed.
        camera: the intrinsics (the motion field).
        config: the tracker's settings (the event measurements' σ, the history's length).
        start_us: where the tracker's history starts (``None``: 1 µs before the first step);
            steps are at ``start + k·epoch_us``, ``k ≥ 1``.
        epoch_us: µs between steps.
        frame_steps: steps between CNN frames, cycled through (0: another, later frame in the
            same interval, whose result becomes available first).
        latency_epochs: CNN latency in steps (plus up to 3 steps of jitter).
        p_miss: the chance a CNN run finds nothing.
        p_event: the chance of an event measurement at a step.
        p_event_outlier: the chance an event measurement lies 35–70 px off the target.
        omega_amplitude: the gyro's yaw amplitude, rad/s.
        translation: the camera also translates (depth 6 m, now and then unknown or ``None``).
        manoeuvre: the window of the target's acceleration.
        distractor: the window of frames in which the CNN detects another object.
        blackout: the window of frames in which the CNN finds nothing.
        stale_at: steps that get an extra detection older than the history.
        first_step_at: steps that get an extra detection captured at the history's first step
            (at 0: the initial entry).
        first_step_restart_at: steps that get two detections of another object captured at
            the history's first step (outside the gate there; with ``reacquire_after`` 2 the
            second restarts the track there and the whole history is replayed).

    Returns:
        The steps.
    """
    rng = np.random.default_rng(seed)
    t0 = 0 if start_us is None else int(start_us)
    times = [t0 + (k + 1) * epoch_us for k in range(n_steps)]
    initial_t = times[0] - 1 if start_us is None else t0

    def window(w, k):
        return w is not None and int(w[0] * n_steps) <= k < int(w[1] * n_steps)

    # the truth: positions at the steps (px), the ego-motion over each interval
    pos = np.array([250.0, 215.0])
    vel = np.array([45.0, -25.0])
    acc = np.array([-220.0, 160.0])
    truth, egos = [], []
    prev_pos = pos.copy()
    for k, t in enumerate(times):
        omega = _omega(t * 1e-6, omega_amplitude)
        if translation:
            r = k % 17
            depth = None if r == 5 else (float("nan") if r == 11 else (-1.0 if r == 13 else 6.0))
            ego = EgoMotion(omega, (0.4, -0.15, 1.5), depth)
        else:
            ego = EgoMotion(omega)
        dt = epoch_us * 1e-6
        u, v = motion_field(pos[0], pos[1], camera, ego.omega_rad_s, ego.velocity_m_s,
                            ego.depth_m)
        prev_pos = pos.copy()
        pos = pos + dt * (vel + np.array([float(u), float(v)]))
        if window(manoeuvre, k):
            vel = vel + dt * acc
        truth.append((prev_pos, pos.copy()))
        egos.append(ego)

    def truth_at(t_us: int) -> np.ndarray:
        """The target's position at ``t_us`` (linear between steps)."""
        k = int(np.searchsorted(times, t_us))
        k = min(max(k, 0), n_steps - 1)
        a, b = truth[k]
        t_prev = times[k] - epoch_us
        f = min(max((t_us - t_prev) / epoch_us, 0.0), 1.0)
        return a + f * (b - a)

    def detection(frame_t: int, found: bool, offset=(0.0, 0.0)) -> CnnResult:
        if not found:
            return CnnResult(frame_t, frame_t, False)
        c = truth_at(frame_t) + np.asarray(offset) + rng.normal(0.0, 1.2, 2)
        side = float(rng.uniform(16.0, 28.0))
        box = None if rng.random() < 0.1 else (float(c[0] - side / 2), float(c[1] - side / 2),
                                                float(c[0] + side / 2), float(c[1] + side / 2))
        return CnnResult(frame_t, frame_t, True, (float(c[0]), float(c[1])), box,
                         float(rng.uniform(0.3, 1.0)))

    # CNN results with their availability times
    pending: list[tuple[int, int, CnnResult]] = []
    k, i, second, avail = 0, 0, False, 0
    while k < n_steps:
        gap = int(frame_steps[i % len(frame_steps)])
        if second:  # the later frame of a pair in one interval, available first
            frame_t = times[k] - int(rng.integers(0, epoch_us // 2))
            avail = avail - epoch_us
        else:
            if gap == 0:
                frame_t = times[k] - int(rng.integers(epoch_us // 2, epoch_us))
            elif rng.random() < 0.25:
                frame_t = times[k]
            else:
                frame_t = times[k] - int(rng.integers(1, epoch_us))
            avail = frame_t + latency_epochs * epoch_us + int(rng.integers(0, 3 * epoch_us))
        if window(blackout, k):
            r = detection(frame_t, False)
        elif window(distractor, k):
            r = detection(frame_t, True, (150.0, -90.0))
        else:
            r = detection(frame_t, bool(rng.random() >= p_miss))
        pending.append((avail, frame_t, r))
        second = gap == 0
        k += gap
        i += 1
    handed: list[list[CnnResult]] = [[] for _ in range(n_steps)]
    for avail, _, r in sorted(pending, key=lambda p: (p[0], p[1])):
        kk = int(np.searchsorted(times, avail))  # the first step at or after it
        if kk < n_steps:
            handed[kk].append(r)

    # the history's first entry at each step's hand-over (after the previous step's pruning)
    def history_start(k: int) -> int:
        if k == 0:
            return initial_t
        cutoff = times[k - 1] - config.history_us
        done = [t for t in times[:k] if t <= cutoff]
        return done[-1] if done else initial_t

    for f in stale_at:
        kk = int(f * n_steps)
        frame_t = history_start(kk) - 1
        handed[kk].insert(0, detection(frame_t, True))
    for f in first_step_at:
        kk = int(f * n_steps)
        handed[kk].append(detection(history_start(kk), True))
    for f in first_step_restart_at:
        kk = int(f * n_steps)
        for _ in range(2):
            handed[kk].append(detection(history_start(kk), True, (-120.0, 80.0)))

    steps = []
    box_nominal = 22.0
    sigma_ev = config.noise_px("event", box_nominal)
    for k, t in enumerate(times):
        event = None
        if rng.random() < p_event:
            p = truth[k][1] + rng.normal(0.0, 0.6 * sigma_ev, 2)
            if rng.random() < p_event_outlier:
                a = rng.uniform(0, 2 * math.pi)
                p = p + rng.uniform(35.0, 70.0) * np.array([math.cos(a), math.sin(a)])
            event = Measurement(t, (float(p[0]), float(p[1])), sigma_ev, "event")
        if len(handed[k]) > TRACKER_MAX_CNN:
            handed[k] = handed[k][:TRACKER_MAX_CNN]
        steps.append(TrackerStep(t, egos[k], tuple(handed[k]), event))
    return steps


def default_tracker_sequences(seed: int = 0) -> list[TrackerSequence]:
    """Three scenarios: the IMM with the default settings (a shorter history), the CV model
    alone with a translating camera and other gates and life rules, the IMM with tight life
    rules (tracks end on their position's uncertainty and on coasting).

    Returns:
        The sequences.
    """
    cam1 = Camera(330.0, 310.0, 320.0, 240.0)
    cfg1 = TrackerConfig(history_us=400_000, events_when="always", event_gate_chi2=9.21)
    cam2 = Camera(420.0, 420.0, 173.0, 130.0)
    cfg2 = TrackerConfig(imm=False, cv_accel_psd=5.0e5, cnn_noise_floor_px=1.5,
                         cnn_noise_box_frac=0.06, event_noise_floor_px=2.5, gate_chi2=6.0,
                         event_gate_chi2=4.0, events_when="always",
                         reacquire_after=3, max_misses=3, history_us=300_000,
                         default_box_px=24.0)
    cfg3 = TrackerConfig(max_position_std_px=10.0, max_coast_us=260_000, mode_sojourn_s=0.3,
                         events_when="cnn_missing",
                         history_us=250_000)
    return [
        TrackerSequence(cam1, cfg1, 0, tuple(synthetic_tracker_steps(
            640, seed, cam1, cfg1, first_step_restart_at=(0.52,)))),
        TrackerSequence(cam2, cfg2, None, tuple(synthetic_tracker_steps(
            500, seed + 1, cam2, cfg2, start_us=None, epoch_us=3780, latency_epochs=40,
            translation=True, omega_amplitude=0.2, distractor=(0.5, 0.6),
            blackout=(0.7, 0.78), first_step_at=(0.0, 0.8), stale_at=(0.45,)))),
        TrackerSequence(cam1, cfg3, 1000, tuple(synthetic_tracker_steps(
            400, seed + 2, cam1, cfg3, start_us=1000, latency_epochs=20,
            frame_steps=(25, 20, 30), p_miss=0.3, p_event=0.3, distractor=None,
            blackout=None, first_step_at=(0.7,), stale_at=(0.5,)))),
    ]


def _config_line(c: TrackerConfig) -> str:
    return " ".join([
        "config", str(int(c.imm)), _hex(c.cv_accel_psd), _hex(c.ca_jerk_psd),
        _hex(c.mode_sojourn_s), _hex(c.init_velocity_std_px_s), _hex(c.init_accel_std_px_s2),
        _hex(c.cnn_noise_floor_px), _hex(c.cnn_noise_box_frac), _hex(c.event_noise_floor_px),
        _hex(c.event_noise_box_frac), _hex(c.gate_chi2), _hex(c.event_gate_chi2),
        str(EVENTS_WHEN.index(c.events_when)), str(int(c.reacquire_after)),
        str(int(c.max_misses)), str(int(c.max_coast_us)), _hex(c.max_position_std_px),
        str(int(c.history_us)), _hex(c.default_box_px)])


def _ego_line(e: EgoMotion) -> str:
    has_t = e.velocity_m_s is not None and e.depth_m is not None
    vel = e.velocity_m_s if has_t else (0.0, 0.0, 0.0)
    depth = e.depth_m if has_t else 0.0
    return " ".join(["ego", *(_hex(w) for w in e.omega_rad_s), str(int(has_t)),
                     *(_hex(v) for v in vel), _hex(depth)])


def _cnn_line(r: CnnResult) -> str:
    box = r.box if r.box is not None else (0.0, 0.0, 0.0, 0.0)
    return " ".join(["cnn", str(int(r.frame_t_us)), str(int(r.found)), _hex(r.position[0]),
                     _hex(r.position[1]), str(int(r.box is not None)), *(_hex(b) for b in box)])


def write_tracker_vectors(path: str | os.PathLike, sequences: Sequence[TrackerSequence]) -> dict:
    """Writes golden tracker vectors: each sequence run through :func:`tracker_step` from its
    fresh state, the inputs, the output and a summary of the state after every step.

    Args:
        path: the file to write.
        sequences: the runs.

    Returns:
        A summary of what the vectors exercise: ``steps``, ``found`` (steps with a track),
        ``starts`` and ``ends`` (tracks begun and ended), ``events`` (offered),
        ``events_accepted``, ``events_rejected`` (offered to a track, outside its gate),
        ``cnn_accepted``, ``cnn_misses``, ``stale``, ``outside`` (detections outside the gate,
        not applied), ``reacquired`` (steps where a track jumped to a detection after some
        outside the gate), ``first_step`` (detections captured at the history's first step),
        ``max_history``, ``max_cnn_per_interval``, ``cv_only`` (sequences with ``imm=False``).

    Raises:
        ValueError: when a run needs more than the C++ port's fixed sizes
            (``TRACKER_HISTORY``, ``TRACKER_MAX_CNN``).
    """
    lines = [TRACKER_MAGIC, f"sequences {len(sequences)}"]
    keys = ("steps", "found", "starts", "ends", "events", "events_accepted", "events_rejected",
            "cnn_accepted", "cnn_misses", "stale", "outside", "reacquired", "first_step",
            "max_history", "max_cnn_per_interval", "cv_only")
    summary = dict.fromkeys(keys, 0)
    nan = float("nan")
    for seq in sequences:
        cam = seq.camera
        lines.append(f"sequence {len(seq.steps)} {int(seq.start_us is not None)} "
                     f"{int(seq.start_us or 0)}")
        lines.append(f"camera {_hex(cam.fx)} {_hex(cam.fy)} {_hex(cam.cx)} {_hex(cam.cy)}")
        lines.append(_config_line(seq.config))
        summary["cv_only"] += int(not seq.config.imm)
        state = TrackState() if seq.start_us is None else initial_state(seq.start_us)
        prev_found, prev_pos = False, (nan, nan)
        for st in seq.steps:
            if len(st.cnn_results) > TRACKER_MAX_CNN:
                raise ValueError(f"step at {st.t_us} µs: more than {TRACKER_MAX_CNN} results")
            hist0 = state.history[0].t_us if state.history else st.t_us - 1
            before = state
            state, out = tracker_step(state, st.t_us, st.ego, cam, seq.config,
                                      st.cnn_results, st.event)
            n_hist = len(state.history)
            max_cnn = max((len(e.cnn) for e in state.history[1:]), default=0)
            if n_hist > TRACKER_HISTORY or max_cnn > TRACKER_MAX_CNN:
                raise ValueError(f"step at {st.t_us} µs: {n_hist} history entries / {max_cnn} "
                                 f"detections in an interval exceed the C++ port's sizes")
            ev = st.event
            lines.append(f"step {int(st.t_us)} {len(st.cnn_results)} {int(ev is not None)}")
            lines.append(_ego_line(st.ego))
            lines.extend(_cnn_line(r) for r in st.cnn_results)
            if ev is not None:
                lines.append(f"event {_hex(ev.position[0])} {_hex(ev.position[1])} "
                             f"{_hex(ev.sigma_px)}")
            lines.append(" ".join([
                "out", str(int(out.found)), _hex(out.position[0]), _hex(out.position[1]),
                _hex(out.velocity[0]), _hex(out.velocity[1]), _hex(out.position_std_px),
                _hex(out.maneuver_probability), str(int(out.event_accepted)),
                str(out.cnn_accepted), str(out.stale_cnn), str(int(out.data_t_us))]))
            if state.estimate is None:
                est = [nan] * 14
            else:
                x, p = combine(state.estimate)
                mu = list(state.estimate.mu) + [0.0] * (2 - state.estimate.mu.size)
                est = [*x, *np.diag(p), *mu]
            lines.append("est " + " ".join(_hex(v) for v in est))
            lines.append(f"state {state.misses} {state.outside_gate} {int(state.last_cnn_t_us)} "
                         f"{_hex(state.box_px)} {n_hist} {int(state.history[0].t_us)}")
            # what the step exercised
            summary["steps"] += 1
            summary["found"] += int(out.found)
            summary["starts"] += int(out.found and not prev_found)
            summary["ends"] += int(prev_found and not out.found)
            summary["events"] += int(ev is not None)
            summary["events_accepted"] += int(out.event_accepted)
            summary["events_rejected"] += int(ev is not None and out.found
                                              and not out.event_accepted)
            summary["cnn_accepted"] += out.cnn_accepted
            summary["cnn_misses"] += sum(not r.found for r in st.cnn_results)
            summary["stale"] += out.stale_cnn
            summary["outside"] += max(0, state.outside_gate - before.outside_gate)
            if (out.found and prev_found and out.cnn_accepted and before.outside_gate > 0
                    and math.dist(out.position, prev_pos) > 50.0):
                summary["reacquired"] += 1
            summary["first_step"] += sum(r.found and r.frame_t_us == hist0
                                         for r in st.cnn_results)
            summary["max_history"] = max(summary["max_history"], n_hist)
            summary["max_cnn_per_interval"] = max(summary["max_cnn_per_interval"], max_cnn)
            prev_found, prev_pos = out.found, out.position
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(lines) + "\n")
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m spikefuse.export.tracker_golden --out FILE [--seed N]``: writes the default
    sequences' vectors and prints their summary (JSON)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="the golden file to write")
    ap.add_argument("--seed", type=int, default=0, help="the scenarios' seed")
    args = ap.parse_args(argv)
    summary = write_tracker_vectors(args.out, default_tracker_sequences(args.seed))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["TRACKER_HISTORY", "TRACKER_MAGIC", "TRACKER_MAX_CNN", "TrackerSequence",
           "TrackerStep", "default_tracker_sequences", "synthetic_tracker_steps",
           "write_tracker_vectors"]
