"""spikefuse.sim.chase_protocol: jobs, their runner and the per-forest summary."""

from __future__ import annotations

import dataclasses
import pickle

import cv2
import numpy as np
import pytest

from spikefuse.sim.chase import CHASE_MODES
from spikefuse.sim.chase_protocol import (
    CHASE_SCORE_THRESHOLD,
    PROTOCOL_CNN_LATENCY_MS,
    PROTOCOL_MODES,
    PROTOCOL_SECONDS,
    PROTOCOL_SEEDS,
    PROTOCOL_TRAJECTORIES,
    PROTOCOL_WORLDS,
    SUMMARY_COLUMNS,
    ChaseJob,
    chase_cnn_latency_ms,
    chase_fusion,
    chase_setup,
    row_key,
    run_chase_job,
    run_chase_jobs,
    summarize_chases,
)
from spikefuse.sim.chase_report import ChaseTrace, protocol_points

TIMED = ("wall_s", "cpu_s", "median_latency_ms", "fused_latency_ms")
"""Row columns with this host's measured SNN latency, wall or CPU time in them."""

TINY = {"seconds": 0.3, "size": (96, 72), "oracle": True, "latency_ms": 30.0}


def _row(world, mode, in_view, escapes=0, accuracy=1.0, in_fov=1.0, **more):
    row = {"world": world, "trajectory": "zigzag", "seed": 0, "mode": mode,
           "in_view": in_view, "in_fov": in_fov, "escapes": escapes, "accuracy": accuracy}
    row.update({c: more.get(c, 0.0) for c in SUMMARY_COLUMNS[8:]})
    return row


def test_summary_hand_computed():
    rows = [_row("sparse", "cnn", 1.0, accuracy=0.5), _row("sparse", "cnn", 0.8, escapes=1,
                                                           accuracy=0.7),
            _row("sparse", "cnn", 0.3, escapes=2, accuracy=float("nan")),
            _row("sparse", "fused", "1.0", in_fov="", accuracy="0.9"),  # as read from a CSV
            _row("dense", "fused", 0.95)]
    table = summarize_chases(rows)
    assert [(t["world"], t["mode"]) for t in table] == [("dense", "fused"), ("sparse", "cnn"),
                                                       ("sparse", "fused")]
    cnn = table[1]
    assert cnn["runs"] == 3
    assert cnn["in_view"] == pytest.approx(0.7)  # mean
    assert cnn["runs_in_view_90"] == 1
    assert cnn["escapes"] == 3
    assert cnn["accuracy"] == pytest.approx(0.6)  # median without the NaN
    assert cnn["in_fov"] == 1.0
    assert np.isnan(table[2]["in_fov"])  # a row without the column: no mean over the others
    assert table[2]["accuracy"] == pytest.approx(0.9)
    assert set(SUMMARY_COLUMNS) <= set(cnn)


def test_chase_fusion_applies_overrides_to_the_chase_default():
    f = chase_fusion({"snn_radius_px": 25.0}, miss_resets_suspicion=True)
    assert (f.snn_radius_px, f.anchor_radius_px, f.trust_window, f.miss_resets_suspicion) == \
        (25.0, 40.0, 4, True)
    base = dataclasses.replace(f, trust_window=0, trust_min_agreements=0)
    assert chase_fusion({}, base=base).trust_window == 0
    with pytest.raises(TypeError):
        chase_fusion({"no_such_field": 1})
    with pytest.raises(ValueError, match="trust_min_agreements"):
        chase_fusion({"trust_min_agreements": 5})


def test_job_key_matches_its_row_and_the_job_pickles():
    job = ChaseJob(world="dense-forest", trajectory="escape", seed=3, mode="fused",
                   latency_ms=100.0)
    assert job.key == row_key({"world": "dense-forest", "trajectory": "escape", "seed": "3",
                               "mode": "fused"})
    assert pickle.loads(pickle.dumps(job)) == job
    assert job.score_threshold == CHASE_SCORE_THRESHOLD == 0.4


def test_workers_and_this_process_fly_the_same_chases(tmp_path):
    jobs = [ChaseJob(world="sparse-forest", trajectory="zigzag", seed=1, mode=mode, **TINY,
                     video_path=str(tmp_path / "fused.mp4") if mode == "fused" else None)
            for mode in ("cnn", "fused")]
    here = {job.key: (row, trace) for job, row, trace in run_chase_jobs(jobs, processes=1)}
    assert [k[3] for k in here] == ["cnn", "fused"]  # in job order with one process
    cap = cv2.VideoCapture(str(tmp_path / "fused.mp4"))
    n_frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    width = cap.get(cv2.CAP_PROP_FRAME_WIDTH)
    cap.release()
    assert n_frames >= 8  # 30 fps × 0.3 s
    assert width >= 960  # three panels and a legend
    (tmp_path / "fused.mp4").unlink()
    pooled = {job.key: (row, trace) for job, row, trace in run_chase_jobs(jobs, processes=2)}
    assert pooled.keys() == here.keys()
    for key, (row, trace) in here.items():
        other_row, other_trace = pooled[key]
        assert {k: v for k, v in row.items() if k not in TIMED and v == v} == \
            {k: v for k, v in other_row.items() if k not in TIMED and v == v}  # NaN left out
        assert {k for k, v in row.items() if v != v} == {k for k, v in other_row.items()
                                                          if v != v}
        np.testing.assert_array_equal(trace.predator_xy, other_trace.predator_xy)
        assert trace.mode == key[3]
        assert trace.in_view_fraction == row["in_view"]
        assert [s["stream"] for s in trace.streams] == ["snn", "cnn", "fused"]
    assert (tmp_path / "fused.mp4").stat().st_size > 0  # the worker wrote it again
    with pytest.raises(ValueError, match="processes"):
        list(run_chase_jobs(jobs, processes=0))


def test_a_failing_chase_in_a_worker_is_raised_here():
    bad = ChaseJob(world="no-such-world", trajectory="zigzag", seed=0, mode="cnn", **TINY)
    jobs = [bad, *(dataclasses.replace(bad, world="sparse-forest", seed=s) for s in range(3))]
    with pytest.raises(ValueError, match="unknown world"):
        list(run_chase_jobs(jobs, processes=2))


def test_protocol_points_take_each_stream_from_the_chases_it_steered():
    def trace(mode, snn, cnn, fused):
        z = np.zeros((1, 2))
        return ChaseTrace(mode=mode, in_view_fraction=1.0, escapes=0, predator_xy=z,
                          prey_xy=z, distance_t_s=np.zeros(1), distance_m=np.zeros(1),
                          points={"snn": snn, "cnn": cnn, "fused": fused}, streams=[])

    pts = protocol_points([trace("cnn", (1.0, 0.2), (100.0, 1.0), (9.0, 0.0)),
                           trace("fused", (1.5, float("nan")), (120.0, 0.9), (4.0, 0.8))])
    assert pts == {"snn": [(1.0, 0.2)], "cnn": [(100.0, 1.0)], "fused": [(4.0, 0.8)]}


def test_the_demo_spells_the_protocol_as_this_module():
    import argparse

    from spikefuse.cli import demo_cmd

    assert demo_cmd.WORLDS == PROTOCOL_WORLDS
    assert demo_cmd.TRAJECTORIES == PROTOCOL_TRAJECTORIES
    assert demo_cmd.SEEDS == PROTOCOL_SEEDS
    assert demo_cmd.CNN_LATENCY_MS == PROTOCOL_CNN_LATENCY_MS
    assert demo_cmd.MODES == PROTOCOL_MODES
    assert demo_cmd.CHOICES_MODES == CHASE_MODES
    parser = argparse.ArgumentParser()
    demo_cmd.add_arguments(parser)
    defaults = parser.parse_args([])
    assert defaults.seconds == PROTOCOL_SECONDS
    assert set(demo_cmd.DEMO_SEEDS) <= set(PROTOCOL_SEEDS)
    assert set(demo_cmd.DEMO_MODES) <= set(PROTOCOL_MODES)
    assert set(demo_cmd.DEMO_TRAJECTORIES) <= set(PROTOCOL_TRAJECTORIES)
    assert defaults.cnn_latency_ms == PROTOCOL_CNN_LATENCY_MS
    assert parser.parse_args(["--cnn-latency-ms", "measured"]).cnn_latency_ms is None
    assert defaults.worlds == list(PROTOCOL_WORLDS)
    # the default part: both forests, the manoeuvring trajectories, seed 0, three modes
    assert demo_cmd.demo_part(defaults) == (list(PROTOCOL_WORLDS), ["zigzag", "escape"], [0],
                                            ["cnn", "alg2", "fused"])
    assert demo_cmd.DEMO_CHASES == 12
    # --full: the whole protocol, as eval/chase.py flies it
    full = demo_cmd.demo_part(parser.parse_args(["--full"]))
    assert full == (list(PROTOCOL_WORLDS), list(PROTOCOL_TRAJECTORIES), list(PROTOCOL_SEEDS),
                    list(PROTOCOL_MODES))
    assert demo_cmd.FULL_CHASES == len(PROTOCOL_WORLDS) * len(PROTOCOL_TRAJECTORIES) * len(
        PROTOCOL_SEEDS) * len(PROTOCOL_MODES) == 120


def test_the_chase_latency_is_given_or_measured(monkeypatch):
    from spikefuse.sim import chase_protocol

    assert chase_cnn_latency_ms(118.0, None, "none", (320, 240)) == (118.0, "given, the protocol's")
    assert chase_cnn_latency_ms(30, None, "none", (320, 240)) == (30.0, "given")
    with pytest.raises(ValueError, match="must be > 0"):
        chase_cnn_latency_ms(0.0, None, "none", (320, 240))
    monkeypatch.setattr(chase_protocol, "measure_chase_cnn_latency_ms",
                        lambda detector, verifier, size: 97.5 if size == (96, 72) else 0.0)
    assert chase_cnn_latency_ms(None, "d.pt", "none", (96, 72)) == (
        97.5, "measured on this host, 1 thread")


def _pinned_snn_latency(monkeypatch):
    """The SNN's latency fixed (it is measured per chase; a CNN result's hand-over epoch can
    depend on it), so rows compare in full."""
    from spikefuse.sim import chase

    monkeypatch.setattr(chase, "measure_filter_latency_ms", lambda cfg: 0.08)


def _same_row(a, b):
    def values(row):
        return {k: ("nan" if v != v else v) for k, v in row.items()
                if k not in ("wall_s", "cpu_s")}

    return values(a) == values(b)


def test_a_worker_reused_flies_the_chases_of_fresh_processes(monkeypatch):
    from spikefuse.sim.chase_protocol import ChaseWorker

    _pinned_snn_latency(monkeypatch)
    jobs = [ChaseJob(world=world, trajectory="zigzag", seed=seed, mode=mode, **TINY)
            for world, seed, mode in (("sparse-forest", 0, "cnn"), ("dense-forest", 0, "alg2"),
                                      ("sparse-forest", 0, "fused"),
                                      ("sparse-forest", 1, "cnn"))]
    fresh = [run_chase_job(job) for job in jobs]
    worker = ChaseWorker(render_threads=1, max_worlds=2)
    reused = [worker.run(job) for job in jobs]
    for (row, trace), (other_row, other_trace) in zip(fresh, reused, strict=True):
        assert _same_row(row, other_row)
        np.testing.assert_array_equal(trace.predator_xy, other_trace.predator_xy)
    # the worlds kept: the last two built (sparse seed 0 built once, then dense, sparse seed 1)
    assert [(k[0].name, k[1]) for k in worker._worlds] == [("dense-forest", 0),
                                                           ("sparse-forest", 1)]
    with pytest.raises(ValueError, match="render_threads"):
        ChaseWorker(render_threads=0)
    with pytest.raises(ValueError, match="max_worlds"):
        ChaseWorker(max_worlds=0)


def test_a_world_built_for_other_settings_is_refused():
    from spikefuse.sim.chase import ChaseConfig, oracle_detector, run_chase
    from spikefuse.sim.world import World

    sim, fcfg, _ = chase_setup(ChaseJob(world="sparse-forest", trajectory="zigzag", seed=2,
                                        mode="cnn", **TINY))
    chase = ChaseConfig(mode="cnn", cnn_latency_ms=30.0, snn_latency_ms=0.08)
    for world in (World.build("sparse-forest", 3), World.build("dense-forest", 2)):
        with pytest.raises(ValueError, match="world given was built"):
            run_chase(sim, chase, oracle_detector(), oracle=True, filter_config=fcfg,
                      world=world)


def test_fused_is_cnn_track_while_the_tracker_is_offered_no_events(monkeypatch):
    from spikefuse.sim.chase import ChaseConfig, fused_steers_as_cnn_track

    assert fused_steers_as_cnn_track(ChaseConfig())
    offered = ChaseConfig(tracker=dataclasses.replace(ChaseConfig().tracker,
                                                      events_when="cnn_missing"))
    assert not fused_steers_as_cnn_track(offered)
    assert not fused_steers_as_cnn_track(ChaseConfig(readout_applies=False))
    _pinned_snn_latency(monkeypatch)
    rows = {job.mode: row for job, row, _ in run_chase_jobs(
        [ChaseJob(world="dense-forest", trajectory="escape", seed=0, mode=mode, **TINY)
         for mode in ("cnn-track", "fused")])}
    assert _same_row({**rows["fused"], "mode": ""}, {**rows["cnn-track"], "mode": ""})


def test_workers_render_on_their_share_of_the_cpus(monkeypatch):
    from spikefuse.sim import render
    from spikefuse.sim.chase_protocol import worker_render_threads

    monkeypatch.setattr(render, "default_render_threads", lambda: 2)
    assert [worker_render_threads(n) for n in (1, 2, 3)] == [2, 1, 1]
    monkeypatch.setattr(render, "default_render_threads", lambda: 8)
    assert [worker_render_threads(n) for n in (1, 2, 3)] == [8, 4, 2]


def test_the_video_does_not_change_the_chase(tmp_path):
    """The filmed chase keeps the filter's layer maps; its row is the plain chase's."""
    job = ChaseJob(world="sparse-forest", trajectory="zigzag", seed=2, mode="alg2", **TINY)
    (_, plain, _), = run_chase_jobs([job])
    (_, filmed, _), = run_chase_jobs([dataclasses.replace(
        job, video_path=str(tmp_path / "v.mp4"))])
    keep = lambda row: {k: v for k, v in row.items() if k not in TIMED and v == v}  # noqa: E731
    assert keep(plain) == keep(filmed)
    assert (tmp_path / "v.mp4").stat().st_size > 0


def test_a_slow_chase_video_shows_every_epoch(tmp_path):
    job = ChaseJob(world="sparse-forest", trajectory="zigzag", seed=2, mode="fused", **TINY,
                   video_path=str(tmp_path / "slow.mp4"), video_slow=True)
    list(run_chase_jobs([job]))
    cap = cv2.VideoCapture(str(tmp_path / "slow.mp4"))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert 0.3e6 / 3780 - 3 <= n <= 0.3e6 / 3780 + 1  # one frame per 3.78 ms epoch of 0.3 s
