"""The chase protocol: its chases as picklable jobs, run in worker processes, summarized per
forest.

The paper's protocol (section 3.1): four evasive trajectories × the sparse and the dense forest
× three seeds, each chase flown twice from the same start — steering on the CNN alone and on
the fusion, with the CNN's latency given (:data:`PROTOCOL_CNN_LATENCY_MS`). ``eval/chase.py``
runs it (and resumes it); ``spikefuse demo`` runs a part of it by default and all of it with
``--full``. Both build :class:`ChaseJob` s and call :func:`run_chase_jobs`, so a demo chase and
the same protocol chase are the same computation. Each process flies its chases with one
:class:`ChaseWorker`, which loads the detector and builds each world once.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spikefuse.sim.trajectories import TRAJECTORIES

PROTOCOL_WORLDS = ("sparse-forest", "dense-forest")
"""The protocol's forests, in the order they are run (tables list worlds sorted by name)."""

PROTOCOL_TRAJECTORIES = TRAJECTORIES
"""The protocol's evasive prey trajectories (``straight``, ``sinusoid``, ``zigzag``,
``escape``)."""

PROTOCOL_SEEDS = (0, 1, 2)
"""The protocol's seeds (three per cell, as the paper's)."""

PROTOCOL_SECONDS = 4.0
"""The length of each chase, s (every protocol figure in docs/results.md is for 4 s chases)."""

CHASE_SCORE_THRESHOLD = 0.4
"""The detector's score threshold in the chase (``eval/chase.py`` and ``spikefuse demo``).

The shipped detector's scores on simulated frames run lower than on the real videos it was
tuned on: over every frame of 16 CNN-only chases on seeds 10 and 11 (both forests, four
trajectories, 544 frames) the threshold with the highest F1 (hit: the prey visible, top score
≥ t, box centre within 50 px) was 0.40 (F1 0.875 against 0.821 at 0.50), and a confirmation on
seeds 6–8, run before the change, kept it (docs/results.md, "Earlier figures").
:data:`spikefuse.detect.infer.DEFAULT_SCORE_THRESHOLD` (0.5) stays the detector's own default:
it sets the real-video figures.
"""

PROTOCOL_CNN_LATENCY_MS = 118.0
"""The CNN's latency per inference in the protocol, ms of simulated time (given, not measured).

It is the shipped detector's latency as ``eval/chase.py`` measured it on the project's 2-core
CPU host on 2026-12-14 (320×240 frames), fixed as the protocol's figure then — when the fusion
still lost the chase at it (dense forest, in view 0.715 fused against 0.916 CNN-only). It is
given rather than measured at every run because the simulated predator's CNN does not run on
the machine running the simulation, and because a host measurement moves the result: on that
host it varied from 90 to 142 ms between runs, and the fusion's lead over CNN-only depends on
it (at 63 and 96 ms CNN-only keeps the prey in view as long; docs/results.md, "Earlier figures").
``--cnn-latency-ms measured`` times the detector on the host instead
(:func:`measure_chase_cnn_latency_ms`).
"""

PRE_RECORD_SCORE_THRESHOLD = 0.5
"""The threshold of chase folders written before ``settings.json`` recorded one."""


def chase_fusion(overrides: Mapping[str, Any], miss_resets_suspicion: bool = False,
                 base: Any = None) -> Any:
    """The fusion settings a chase runs with.

    Args:
        overrides: :class:`~spikefuse.fusion.FusionConfig` fields to change.
        miss_resets_suspicion: the CNN-miss reset (its own flag in ``eval/chase.py``).
        base: the settings they apply to; default :class:`~spikefuse.sim.chase.ChaseConfig`'s
            (40 px radii, the SNN-trust check on).

    Returns:
        The :class:`~spikefuse.fusion.FusionConfig`.

    Raises:
        ValueError: for a value FusionConfig rejects; ``TypeError`` for an unknown field.
    """
    from spikefuse.sim.chase import ChaseConfig

    base = ChaseConfig().fusion if base is None else base
    return dataclasses.replace(base, miss_resets_suspicion=miss_resets_suspicion, **overrides)


def check_chase_settings(worlds: Sequence[str], trajectories: Sequence[str], *, seconds: float,
                         size: tuple[int, int], prey_speed_m_s: float, prey_distance_m: float,
                         hist_bin: int, cnn_latency_ms: float | None, oracle: bool,
                         detector: str | None, score_threshold: float | None,
                         fusion: Mapping[str, Any] | None = None) -> None:
    """Builds every setting of a set of chases once, so a bad one fails before anything is
    written (``eval/chase.py`` and ``spikefuse demo``; messages name their flags).

    Args:
        worlds: world names or YAML paths (their stems name the figures: two alike are refused).
        trajectories: prey trajectories.
        seconds: chase length, s.
        size: camera ``(W, H)``, px.
        prey_speed_m_s: prey speed, m/s.
        prey_distance_m: prey start distance, m.
        hist_bin: the filter's layer-4 bin width, px.
        cnn_latency_ms: the CNN's latency, ms (``None``: to be measured on this host).
        oracle: the ground truth stands in for the detector.
        detector: a checkpoint path (``None``: the shipped one).
        score_threshold: the detector's threshold (``None``: :data:`CHASE_SCORE_THRESHOLD`).
        fusion: :class:`~spikefuse.fusion.FusionConfig` overrides (:func:`chase_fusion`).

    Raises:
        ValueError: naming the bad setting.
    """
    from pathlib import Path

    from spikefuse.detect.infer import check_score_threshold
    from spikefuse.sim.simulate import SimConfig
    from spikefuse.sim.trajectories import TrajectoryConfig
    from spikefuse.sim.world import load_world
    from spikefuse.snn.config import FilterConfig

    if cnn_latency_ms is not None and not cnn_latency_ms > 0:
        raise ValueError(f"--cnn-latency-ms must be > 0; got {cnn_latency_ms}")
    if oracle and cnn_latency_ms is None:
        raise ValueError("--cnn-latency-ms measured times the detector; the oracle has no "
                         "latency of its own: give one in ms")
    if oracle and detector is not None:
        raise ValueError("--oracle and --detector exclude each other")
    if detector is not None and not Path(detector).is_file():
        raise ValueError(f"--detector {detector}: no such checkpoint file")
    if score_threshold is not None:
        check_score_threshold(score_threshold, "--score-threshold")
        if oracle:
            raise ValueError("--score-threshold is the detector's; the oracle has none")
    for world in worlds:
        load_world(world)
    if len({Path(w).stem for w in worlds}) < len(worlds):
        raise ValueError(f"--worlds {' '.join(worlds)}: two worlds share a name (their figures "
                         "would be named alike)")
    sims = [SimConfig(world=worlds[0], seconds=seconds, width=size[0], height=size[1],
                      trajectory=TrajectoryConfig(kind=traj, speed_m_s=prey_speed_m_s,
                                                  start_distance_m=prey_distance_m))
            for traj in trajectories]
    FilterConfig(width=size[0], height=size[1], epoch_us=sims[0].epoch_us, hist_bin=hist_bin)
    chase_fusion(fusion or {})


def measure_chase_cnn_latency_ms(detector: str | None, verifier: str,
                                 size: tuple[int, int]) -> float:
    """The detector's latency per frame on this host, ms, with one torch thread — as the chase
    workers run it (:func:`run_chase_job`).

    Args:
        detector: a checkpoint path (``None``: the shipped one).
        verifier: its second stage (``"none"``, ``"auto"`` or a file).
        size: frame ``(W, H)``, px.
    """
    from spikefuse.detect.infer import FrameDetector

    return FrameDetector.from_checkpoint(detector, threads=1, verifier=verifier) \
        .measure_latency_ms(size)


def chase_cnn_latency_ms(cnn_latency_ms: float | None, detector: str | None, verifier: str,
                         size: tuple[int, int]) -> tuple[float, str]:
    """The CNN latency a set of chases flies with, and how it was had (for the printout).

    Args:
        cnn_latency_ms: the latency given, ms, or ``None`` to measure it
            (:func:`measure_chase_cnn_latency_ms`).
        detector: the checkpoint to measure (``None``: the shipped one).
        verifier: its second stage.
        size: frame ``(W, H)``, px.

    Returns:
        ``(latency_ms, how)``, ``how`` one of ``"given, the protocol's"`` (it is
        :data:`PROTOCOL_CNN_LATENCY_MS`), ``"given"`` and ``"measured on this host, 1 thread"``.

    Raises:
        ValueError: for a given latency ≤ 0.
    """
    if cnn_latency_ms is None:
        return (measure_chase_cnn_latency_ms(detector, verifier, size),
                "measured on this host, 1 thread")
    if not cnn_latency_ms > 0:
        raise ValueError(f"--cnn-latency-ms must be > 0; got {cnn_latency_ms}")
    latency_ms = float(cnn_latency_ms)
    return latency_ms, "given, the protocol's" if latency_ms == PROTOCOL_CNN_LATENCY_MS else "given"


@dataclass(frozen=True)
class ChaseJob:
    """One chase of the protocol: everything a worker process needs to fly and score it.

    Args:
        world: the forest (:func:`~spikefuse.sim.world.load_world` name).
        trajectory: the prey's trajectory (:data:`PROTOCOL_TRAJECTORIES`).
        seed: the world's and trajectory's seed (the same prey path in both modes).
        mode: the steering mode (:data:`~spikefuse.sim.chase.CHASE_MODES`).
        latency_ms: the CNN's latency per inference, ms (simulated time).
        seconds: chase length, s.
        size: camera ``(W, H)``, px.
        prey_speed_m_s: prey speed, m/s.
        prey_distance_m: prey start distance, m.
        oracle: the ground truth stands in for the detector.
        detector: a detector checkpoint (``None``: the shipped one).
        verifier: the detector's second stage (``"none"``, ``"auto"`` or a file).
        score_threshold: the detector's score threshold (ignored with ``oracle``).
        hist_bin: the filter's layer-4 bin width, px.
        miss_resets_suspicion: a CNN miss zeroes the suspicion.
        fusion: :class:`~spikefuse.fusion.FusionConfig` overrides (:func:`chase_fusion`).
        follow_rotation: :attr:`~spikefuse.sim.chase.ChaseConfig.follow_rotation`.
        tracker: :class:`~spikefuse.fusion.kalman.TrackerConfig` overrides (the tracker modes).
        readout: :class:`~spikefuse.fusion.readout.ReadoutConfig` overrides (``fused``,
            ``falanga``).
        video_path: write the chase's annotated frames to this mp4 (``None``: no video).
        video_slow: the video shows one epoch per frame (slow motion) instead of real time.
    """

    world: str
    trajectory: str
    seed: int
    mode: str
    latency_ms: float
    seconds: float = PROTOCOL_SECONDS
    size: tuple[int, int] = (320, 240)
    prey_speed_m_s: float = 3.0
    prey_distance_m: float = 6.0
    oracle: bool = False
    detector: str | None = None
    verifier: str = "none"
    score_threshold: float = CHASE_SCORE_THRESHOLD
    hist_bin: int = 10
    miss_resets_suspicion: bool = False
    fusion: Mapping[str, Any] = field(default_factory=dict)
    follow_rotation: bool = True
    tracker: Mapping[str, Any] = field(default_factory=dict)
    readout: Mapping[str, Any] = field(default_factory=dict)
    video_path: str | None = None
    video_slow: bool = False

    @property
    def key(self) -> tuple[str, str, str, str]:
        """``(world, trajectory, seed, mode)`` as in a results row (:func:`row_key`)."""
        return (self.world, self.trajectory, str(self.seed), self.mode)


def row_key(row: Mapping[str, Any]) -> tuple[str, str, str, str]:
    """``(world, trajectory, seed, mode)`` of a results row (seed as text, as read from CSV)."""
    return (str(row["world"]), str(row["trajectory"]), str(row["seed"]), str(row["mode"]))


def chase_setup(job: ChaseJob) -> tuple[Any, Any, Any]:
    """The simulator's, the filter's and the controller's settings of a job.

    Returns:
        ``(SimConfig, FilterConfig, ChaseConfig)`` for :func:`~spikefuse.sim.chase.run_chase`.
    """
    from spikefuse.sim.chase import ChaseConfig
    from spikefuse.sim.simulate import SimConfig
    from spikefuse.sim.trajectories import TrajectoryConfig
    from spikefuse.snn.defaults import chase_filter_config

    sim = SimConfig(world=job.world, seconds=job.seconds, width=job.size[0],
                    height=job.size[1], seed=job.seed,
                    trajectory=TrajectoryConfig(kind=job.trajectory,
                                                speed_m_s=job.prey_speed_m_s,
                                                start_distance_m=job.prey_distance_m))
    fcfg = chase_filter_config(sim.width, sim.height, sim.epoch_us, job.hist_bin)
    base = ChaseConfig()
    chase = ChaseConfig(mode=job.mode, cnn_latency_ms=job.latency_ms, seed=job.seed,
                        fusion=chase_fusion(job.fusion, job.miss_resets_suspicion),
                        follow_rotation=job.follow_rotation,
                        tracker=dataclasses.replace(base.tracker, **job.tracker),
                        readout=dataclasses.replace(base.readout, **job.readout))
    return sim, fcfg, chase


class ChaseWorker:
    """Flies chases in one process, keeping what they share: each detector loaded once (per
    checkpoint, score threshold and verifier; torch on one thread) and each world built once (per
    world and seed, the last ``max_worlds``). A chase it flies is the chase a fresh process
    flies: the same row and trace but for the columns measured on the host (``wall_s``,
    ``cpu_s``, the SNN's latency in ``median_latency_ms`` and ``fused_latency_ms``).

    Args:
        render_threads: threads of each render (``None``: the CPUs this process may run on);
            the chases do not depend on it.
        max_worlds: built worlds kept (≥ 1; about 5 MB each).

    Raises:
        ValueError: for ``render_threads`` or ``max_worlds`` < 1.
    """

    def __init__(self, render_threads: int | None = None, max_worlds: int = 6) -> None:
        if render_threads is not None and int(render_threads) < 1:
            raise ValueError(f"render_threads must be ≥ 1 (or None); got {render_threads!r}")
        if int(max_worlds) < 1:
            raise ValueError(f"max_worlds must be ≥ 1; got {max_worlds!r}")
        self.render_threads = None if render_threads is None else int(render_threads)
        self.max_worlds = int(max_worlds)
        self._detectors: dict[tuple[str | None, float, str], Any] = {}
        self._worlds: dict[tuple[Any, int], Any] = {}

    def detector(self, job: ChaseJob) -> Any:
        """The job's CNN: a fresh :func:`~spikefuse.sim.chase.oracle_detector` (it draws from
        its own generator) or the job's :class:`~spikefuse.detect.infer.FrameDetector`,
        loaded on first use (it keeps no state between frames), torch set to one thread
        (torch is imported only for a detector)."""
        if job.oracle:
            from spikefuse.sim.chase import oracle_detector

            return oracle_detector(seed=job.seed)
        import torch

        torch.set_num_threads(1)
        key = (job.detector, float(job.score_threshold), str(job.verifier))
        if key not in self._detectors:
            from spikefuse.detect.infer import FrameDetector

            self._detectors[key] = FrameDetector.from_checkpoint(
                job.detector, score_threshold=job.score_threshold, verifier=job.verifier)
        return self._detectors[key]

    def world(self, sim: Any) -> Any:
        """The :class:`~spikefuse.sim.world.World` of a
        :class:`~spikefuse.sim.simulate.SimConfig`, built on first use (the oldest kept one
        dropped beyond ``max_worlds``); worlds are read-only."""
        from spikefuse.sim.world import World, load_world

        config = load_world(sim.world, **dict(sim.world_overrides))
        seed = sim.seed if sim.world_seed is None else sim.world_seed
        key = (config, int(seed))
        if key not in self._worlds:
            while len(self._worlds) >= self.max_worlds:
                del self._worlds[next(iter(self._worlds))]
            self._worlds[key] = World.build(config, seed)
        return self._worlds[key]

    def __call__(self, job: ChaseJob) -> tuple[dict[str, Any], Any]:
        """:meth:`run` (a worker of :func:`spikefuse.parallel.run_tasks`)."""
        return self.run(job)

    def run(self, job: ChaseJob) -> tuple[dict[str, Any], Any]:
        """Flies and scores one chase here (see :func:`run_chase_job`)."""
        from spikefuse.sim.chase import run_chase
        from spikefuse.sim.chase_report import ChaseTrace, chase_row, write_chase_video

        detect = self.detector(job)
        sim, fcfg, chase = chase_setup(job)
        frames: list[tuple[int, np.ndarray]] = []
        on_frame = (lambda t, rgb: frames.append((t, rgb.copy()))) if job.video_path else None
        t0, cpu0 = time.perf_counter(), time.process_time()
        res, controller, recording = run_chase(sim, chase, detect, oracle=job.oracle,
                                               filter_config=fcfg, on_frame=on_frame,
                                               world=self.world(sim),
                                               render_threads=self.render_threads,
                                               record_layer3=bool(job.video_path))
        row = chase_row(res, world=job.world, trajectory=job.trajectory, seed=job.seed)
        row["wall_s"] = time.perf_counter() - t0
        row["cpu_s"] = time.process_time() - cpu0
        if job.video_path:
            write_chase_video(job.video_path, frames, controller, recording,
                              slow=job.video_slow)
        return row, ChaseTrace.from_result(res)


def run_chase_job(job: ChaseJob, render_threads: int | None = None
                  ) -> tuple[dict[str, Any], Any]:
    """Flies and scores one chase (in this process, one torch thread).

    Args:
        job: the chase.
        render_threads: threads of each render (``None``: the CPUs this process may run on).

    Returns:
        ``(row, trace)``: its :func:`~spikefuse.sim.chase_report.chase_row` (with ``wall_s``
        and ``cpu_s``, the seconds it took here, on the clock and of this process's CPU time)
        and its :class:`~spikefuse.sim.chase_report.ChaseTrace`.
    """
    return ChaseWorker(render_threads).run(job)


def worker_render_threads(processes: int) -> int:
    """Threads of each render in ``processes`` chase processes: this process's CPUs shared
    out between them, at least 1 (on 2 CPUs with 2 processes, 1: more only adds hand-overs
    between threads that compete for the same cores)."""
    from spikefuse.sim.render import default_render_threads

    return max(1, default_render_threads() // max(1, int(processes)))


def run_chase_jobs(jobs: Sequence[ChaseJob], processes: int = 1, *, ray: bool | str = False,
                   retries: int = 0, failures: str = "raise"
                   ) -> Iterator[tuple[ChaseJob, Any, Any]]:
    """Runs chases here (``processes == 1``), in worker processes, or on Ray
    (:func:`spikefuse.parallel.run_tasks`), and yields them in ``jobs`` order.

    Each worker — a process of the pool, or a Ray actor — flies its chases with one
    :class:`ChaseWorker` (the detector loaded and the worlds built once per worker, each render
    on :func:`worker_render_threads` threads); the rows and traces are those of chases flown
    one per fresh process, whichever engine flew them.

    Args:
        jobs: the chases.
        processes: workers: parallel processes, or Ray actors (≥ 1).
        ray: ``False``, ``True`` (a local Ray instance) or a Ray address.
        retries: extra attempts of a chase that raised (≥ 0).
        failures: ``"raise"`` — a chase that failed every attempt raises :class:`ValueError`
            (naming it) when its turn comes; ``"yield"`` — it is yielded as
            ``(job, TaskFailure, None)``.

    Yields:
        ``(job, row, trace)`` per chase, in ``jobs`` order.

    Raises:
        ValueError: for ``processes`` < 1, an unknown ``failures``, or a failed chase.
    """
    import functools

    from spikefuse.parallel import TaskFailure, run_tasks

    if isinstance(processes, bool) or not isinstance(processes, int) or processes < 1:
        raise ValueError(f"processes must be ≥ 1; got {processes}")
    if failures not in ("raise", "yield"):
        raise ValueError(f"failures must be 'raise' or 'yield'; got {failures!r}")
    parallel = processes > 1 or (ray is not False and ray is not None)
    factory = functools.partial(ChaseWorker, worker_render_threads(processes)) if parallel \
        else ChaseWorker
    for i, out in run_tasks(list(jobs), factory, jobs=processes, ray=ray, retries=retries,
                            desc="chases", quiet=True):
        if isinstance(out, TaskFailure):
            if failures == "raise":
                raise ValueError(f"chase {jobs[i].world}, {jobs[i].trajectory}, seed "
                                 f"{jobs[i].seed}, {jobs[i].mode} failed: {out.error}")
            yield jobs[i], out, None
        else:
            yield (jobs[i], *out)


SUMMARY_COLUMNS = ("world", "mode", "runs", "in_view", "in_fov", "runs_in_view_90", "escapes",
                   "accuracy", "tracking_accuracy", "tracking_accuracy_20px",
                   "tracking_error_px", "tracking_error_p90_px", "maneuver_median_error_px",
                   "close_median_error_px", "throughput_hz", "median_latency_ms",
                   "fused_latency_ms", "min_distance_m")
"""Columns of :func:`summarize_chases`."""


SUMMARY_MODE_ORDER = ("cnn", "cnn-track", "alg2", "falanga", "fused", "snn")
"""The order of the modes in the protocol's table (baselines first)."""

PROTOCOL_MODES = ("cnn", "cnn-track", "alg2", "fused", "falanga")
"""The modes ``eval/chase.py`` flies by default (``spikefuse demo --full`` too): the paper's
CNN-only, the strong baseline (CNN + tracker), Algorithm 2, the tracker with events where they
help, and the tracker with Falanga et al.'s event baseline in the same gate."""


PAIRED_MODES = (("cnn-track", "fused"), ("cnn", "cnn-track"), ("cnn", "fused"),
                ("cnn-track", "falanga"), ("cnn", "alg2"))
"""The run-by-run comparisons of a protocol's summary, ``(baseline, compared)``: the events
against the strong baseline first."""


def summarize_chases(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per forest and steering mode (CNN-only first): the protocol's table.

    Args:
        rows: results rows (:func:`~spikefuse.sim.chase_report.chase_row`, or read back from
            ``results.csv``, values as text).

    Returns:
        One dict per (world, mode) with :data:`SUMMARY_COLUMNS`: ``in_view`` and ``in_fov``
        are means over the runs (``in_fov`` NaN when a row lacks it: written before the
        column), ``runs_in_view_90`` and ``escapes`` counts, the others medians over runs
        (NaNs left out, ``inf`` kept: a run without an estimate for long).
    """
    rows = list(rows)
    out = []
    for world in sorted({str(r["world"]) for r in rows}):
        for mode in SUMMARY_MODE_ORDER:
            sel = [r for r in rows if str(r["world"]) == world and r["mode"] == mode]
            if not sel:
                continue

            def med(col: str, sel=sel) -> float:
                v = np.array([float(r[col]) if r.get(col) not in (None, "") else np.nan
                              for r in sel], dtype=float)
                v = v[~np.isnan(v)]
                return float(np.median(v)) if v.size else float("nan")

            fov = [float(r["in_fov"]) for r in sel if r.get("in_fov") not in (None, "")]
            out.append({"world": world, "mode": mode, "runs": len(sel),
                        "in_view": float(np.mean([float(r["in_view"]) for r in sel])),
                        "in_fov": float(np.mean(fov)) if len(fov) == len(sel) else float("nan"),
                        "runs_in_view_90": sum(float(r["in_view"]) >= 0.9 for r in sel),
                        "escapes": sum(int(float(r["escapes"])) for r in sel),
                        **{c: med(c) for c in SUMMARY_COLUMNS[7:]}})
    return out


__all__ = ["CHASE_SCORE_THRESHOLD", "PRE_RECORD_SCORE_THRESHOLD", "PROTOCOL_CNN_LATENCY_MS",
           "PROTOCOL_SECONDS", "PROTOCOL_SEEDS", "PROTOCOL_TRAJECTORIES", "PROTOCOL_WORLDS",
           "PAIRED_MODES", "PROTOCOL_MODES", "SUMMARY_COLUMNS", "SUMMARY_MODE_ORDER", "ChaseJob",
           "ChaseWorker", "chase_cnn_latency_ms", "chase_fusion", "chase_setup",
           "check_chase_settings", "measure_chase_cnn_latency_ms", "row_key", "run_chase_job",
           "run_chase_jobs", "summarize_chases", "worker_render_threads"]
