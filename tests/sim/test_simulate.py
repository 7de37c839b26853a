"""The simulator: determinism, streams, adaptive sub-frame rendering, events, CLI, presets.

Every simulation here is short (≤ 0.5 s simulated at 160×120 or smaller, but for the close-prey
filter test's 320×240) and seeded.
"""

import argparse
import csv
import dataclasses
import json
import math

import h5py
import numpy as np
import pytest

from spikefuse.events.hdf5 import read_hdf5
from spikefuse.events.labels import read_drone_index, read_drone_label_table
from spikefuse.sim.predator import MotionProgram, PredatorLimits, VelocityCommand
from spikefuse.sim.simulate import (
    DepthConfig,
    SimConfig,
    depth_sensor,
    frame_labels,
    image_speed_bound,
    load_sim_config,
    presets_dir,
    sim_config_from_dict,
    simulate,
)
from spikefuse.sim.trajectories import TrajectoryConfig

SMALL = dict(width=160, height=120)
STATIC_LIGHT = {"light_variation": 0.0, "sun_azimuth_rate_deg_s": 0.0}


def small(**kw) -> SimConfig:
    base = dict(SMALL, seconds=0.2)
    base.update(kw)
    return SimConfig(**base)


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()])
                     if isinstance(obj, h5py.Dataset) else None)
        attrs = {k: f["provenance"].attrs[k] for k in f["provenance"].attrs}
    return out, attrs


def test_same_seed_same_hdf5_datasets_and_other_seed_differs(tmp_path):
    """Same seed → every dataset of the file holds the same bytes (arrays compared, not the
    file: HDF5 object headers may carry times and the writer's temporary names), and the
    same provenance; another seed changes the events and the trajectory."""
    cfg = small(seconds=0.15, trajectory=TrajectoryConfig(kind="zigzag", speed_m_s=4.0),
                predator=MotionProgram(kind="sinusoidal-yaw", yaw_rate_rad_s=0.6),
                seed=3)
    for name, c in (("a", cfg), ("b", cfg), ("c", dataclasses.replace(cfg, seed=4))):
        simulate(c, tmp_path / f"{name}.h5", progress=False).close()
    a, attrs_a = _datasets(tmp_path / "a.h5")
    b, attrs_b = _datasets(tmp_path / "b.h5")
    c, _ = _datasets(tmp_path / "c.h5")
    assert set(a) == set(b) and "events/t" in a and "frames/rgb" in a and "depth/values" in a
    for key in a:
        assert a[key].dtype == b[key].dtype
        assert a[key].tobytes() == b[key].tobytes(), key
    assert attrs_a == attrs_b
    assert json.loads(attrs_a["config"])["seed"] == 3
    assert a["events/t"].size > 1000
    assert a["events/t"].size != c["events/t"].size or not np.array_equal(a["events/x"],
                                                                          c["events/x"])
    assert not np.array_equal(a["ground_truth/center"], c["ground_truth/center"])
    assert not np.array_equal(a["imu/gyro"], c["imu/gyro"])


def test_recording_does_not_depend_on_the_render_threads(tmp_path):
    cfg = small(seconds=0.08, trajectory=TrajectoryConfig(kind="zigzag", speed_m_s=4.0),
                predator=MotionProgram(kind="sinusoidal-yaw", yaw_rate_rad_s=0.6), seed=5)
    for n in (1, 2):
        simulate(cfg, tmp_path / f"t{n}.h5", progress=False, render_threads=n).close()
    a, _ = _datasets(tmp_path / "t1.h5")
    b, _ = _datasets(tmp_path / "t2.h5")
    assert set(a) == set(b) and a["events/t"].size > 100
    for key in a:
        assert a[key].tobytes() == b[key].tobytes(), key


def test_streams_rates_and_layout():
    cfg = small(seconds=0.3, trajectory=TrajectoryConfig(kind="straight", speed_m_s=2.0),
                predator=MotionProgram(kind="constant-yaw", yaw_rate_rad_s=0.3),
                depth=DepthConfig(noise_rel=0.05, hole_fraction=0.1))
    stats = {}
    rec = simulate(cfg, progress=False, stats=stats)
    assert rec.sensor_size == (160, 120)
    assert rec.intrinsics.fx == pytest.approx(80 / np.tan(np.radians(35)))
    # frames at 30 fps, depth at 90 fps, µs clocks without drift
    np.testing.assert_array_equal(rec.frames.t_us, [0, 33333, 66667, 100000, 133333, 166667,
                                                    200000, 233333, 266667])
    assert rec.frames.values.shape == (9, 120, 160, 3) and rec.frames.values.dtype == np.uint8
    assert len(rec.depth) == 27 and rec.depth.t_us[1] == 11111
    d = rec.depth.values
    assert d.dtype == np.float32 and np.all(np.isfinite(d)) and np.all(d >= 0)
    assert 0.05 < np.mean(d == 0) < 0.5  # holes (10 %) plus the sky
    # ground truth per epoch start and per frame, merged
    gt = rec.ground_truth
    epochs = 3780 * np.arange(-(-300000 // 3780))
    assert set(epochs.tolist()) <= set(gt.t_us.tolist())
    assert set(rec.frames.t_us.tolist()) <= set(gt.t_us.tolist())
    assert gt.visible.all() and np.all(gt.distance_m > 5.0)
    # the per-epoch (surface points) and per-frame (exact) boxes agree where both exist nearby
    t, present, boxes = frame_labels(rec)
    assert present.all() and boxes.shape == (9, 4)
    i = np.searchsorted(gt.t_us, 3780 * 9)  # epoch 9 starts at 34020 µs, frame 1 at 33333
    np.testing.assert_allclose(gt.box[i], boxes[1], atol=1.5)
    # self-velocity per epoch; IMU at 200 Hz
    assert len(rec.self_velocity) == epochs.size
    np.testing.assert_allclose(rec.self_velocity.values[:, 0], rec.intrinsics.fx * 0.3,
                               rtol=1e-6)
    assert len(rec.imu) == 60
    prov = rec.provenance
    assert prov["generator"] == "spikefuse.sim.simulate" and prov["seed"] == "0"
    assert json.loads(prov["config"])["trajectory"]["kind"] == "straight"
    assert int(prov["renders"]) == stats["renders"] and int(prov["events"]) == rec.num_events


@pytest.mark.parametrize("program", [
    MotionProgram(kind="constant-yaw", yaw_rate_rad_s=1.0),
    MotionProgram(kind="orbit", speed_m_s=3.0, radius_m=5.0),
    MotionProgram(kind="forward", speed_m_s=4.0),
])
def test_adaptive_render_step_keeps_every_pixel_under_a_pixel(program):
    cfg = small(seconds=0.15, predator=program,
                trajectory=TrajectoryConfig(kind="zigzag", speed_m_s=8.0,
                                            start_distance_m=3.0))
    steps = []
    simulate(cfg, progress=False, diagnostics=steps)
    bound = np.array([s.bound_px for s in steps])
    static = np.array([s.static_px for s in steps])
    prey = np.array([s.prey_px for s in steps])
    assert bound.max() <= cfg.max_px_per_render * (1 + 1e-9)
    # measured displacements never exceed the bound (and so ~1 px), and the bound is tight
    # enough that the steps are really ~1 px (not wastefully small)
    assert static.max() <= cfg.max_px_per_render * 1.02
    assert prey.max() <= cfg.max_px_per_render * 1.02
    assert np.maximum(static, prey).max() > 0.5
    assert all(s.t1_us > s.t0_us for s in steps)
    assert steps[-1].t1_us == 150000


def test_speed_bound_hand_case():
    from spikefuse.events.recording import CameraIntrinsics

    k = CameraIntrinsics.from_fov(200, 100, 90.0)  # fx = 100; pixel edges at x = ±1, y = ±½
    # pure yaw at 1 rad/s: fastest at the corners, fx·(1 + x², x·y) = (200, 50) px/s, ×1.02
    s = image_speed_bound(np.array([0.0, 1.0, 0.0]), np.zeros(3), np.inf, k)
    assert s == pytest.approx(1.02 * np.hypot(200.0, 50.0), rel=1e-12)
    # pure sideways translation at 1 m/s over 2 m: f·T/Z = 50 px/s everywhere
    s = image_speed_bound(np.zeros(3), np.array([1.0, 0.0, 0.0]), 2.0, k)
    assert s == pytest.approx(1.02 * 50.0)


def test_events_only_where_the_log_intensity_changed():
    """A hovering predator in a world with constant light: nothing but the prey changes, so
    without prey there is no event at all, and with one every event lies on the prey's path."""
    still = small(seconds=0.2, prey=False, predator=MotionProgram(kind="hover"),
                  world_overrides=STATIC_LIGHT)
    rec = simulate(still, progress=False)
    assert rec.num_events == 0
    moving = dataclasses.replace(still, prey=True,
                                 trajectory=TrajectoryConfig(kind="straight", speed_m_s=6.0,
                                                             start_distance_m=4.0))
    rec = simulate(moving, progress=False)
    ev = rec.events.read_all()
    assert ev.size > 200
    gt = rec.ground_truth
    i = np.maximum(np.searchsorted(gt.t_us, ev["t"], side="right") - 1, 0)
    b = gt.box[i]
    # within the prey's box of the epoch the event falls in (±3 px: the box is held over an
    # epoch while the prey moves ~1 px per 4 ms, and a pixel also fires once it is uncovered)
    pad = 3.0
    inside = ((ev["x"] >= b[:, 0] - pad) & (ev["x"] <= b[:, 0] + b[:, 2] + pad)
              & (ev["y"] >= b[:, 1] - pad) & (ev["y"] <= b[:, 1] + b[:, 3] + pad))
    assert inside.all(), f"{(~inside).sum()} of {ev.size} events away from the prey"


def _rate(**kw) -> float:
    cfg = small(seconds=0.1, prey=False, **kw)
    rec = simulate(cfg, progress=False)
    return rec.num_events / cfg.seconds


def test_event_rate_grows_with_ego_motion_speed():
    slow = _rate(predator=MotionProgram(kind="constant-yaw", yaw_rate_rad_s=0.2))
    fast = _rate(predator=MotionProgram(kind="constant-yaw", yaw_rate_rad_s=1.0))
    # 5× the angular rate sweeps 5× the edges per second; measured ≈ 4.6× at 160×120
    assert fast > 3.0 * slow > 0


def test_event_rate_grows_with_clutter_trees_versus_none():
    yaw = MotionProgram(kind="constant-yaw", yaw_rate_rad_s=0.5)
    bare = _rate(predator=yaw, world_overrides={"tree_density_per_m2": 0.0, "bush_count": 0})
    trees = _rate(predator=yaw)
    assert trees > 2.0 * bare > 0


def test_event_rate_dense_forest_above_sparse_forest():
    """Scene clutter: the dense forest (≈1000 trunks of many shades at every depth, 600
    bushes, low ambient light so sunlit and shaded bark contrast) makes more events than the
    sparse forest for the same ego-motion. Measured (prey-free, 0.1 s, constant yaw 0.2 /
    0.5 / 1 rad/s, seeds 0 and 1): 1.35–1.51× at 160×120 (0.79 against 0.58 M ev/s at
    0.5 rad/s, seed 0), 1.65× at 320×240, 2.2× at 640×480; asserted with a margin at 1.2×."""
    yaw = MotionProgram(kind="constant-yaw", yaw_rate_rad_s=0.5)
    assert _rate(predator=yaw, world="dense-forest") > 1.2 * _rate(predator=yaw,
                                                                   world="sparse-forest")


def test_depth_sensor_model():
    rng = np.random.default_rng(0)
    z = np.full((40, 60), 5.0, np.float32)
    z[:10] = np.inf
    out = depth_sensor(z, DepthConfig(), rng)
    assert np.all(out[:10] == 0) and np.all(out[10:] == 5.0)
    out = depth_sensor(z, DepthConfig(noise_rel=0.02, max_range_m=20.0), rng)
    assert np.std(out[10:]) == pytest.approx(0.1, rel=0.1)
    out = depth_sensor(z, DepthConfig(hole_fraction=0.3, hole_size_px=5), rng)
    assert 0.1 < np.mean(out[10:] == 0) < 0.5
    out = depth_sensor(z, DepthConfig(max_range_m=4.0), rng)
    assert np.all(out == 0)


def test_closed_loop_controller_is_called_every_tick():
    calls = []

    def controller(t_s, obs):
        calls.append((t_s, obs.t_us, obs.events.size, obs.frame is not None, obs.truth.visible))
        return VelocityCommand(yaw_rate=0.5 if obs.truth.center[0] > 80 else -0.5)

    cfg = small(seconds=0.2, trajectory=TrajectoryConfig(kind="zigzag", speed_m_s=3.0))
    rec = simulate(cfg, controller=controller, progress=False)
    assert [c[1] for c in calls] == [0, 33333, 66667, 100000, 133333, 166667]
    assert calls[0][2] == 0 and all(c[2] > 0 for c in calls[1:])
    assert all(c[3] for c in calls[1:]) and all(c[4] for c in calls)
    assert rec.provenance["predator"] == "controller"
    gyro_y = rec.imu.gyro[:, 1]
    assert np.abs(np.abs(gyro_y) - 0.5).max() < 0.05  # ±0.5 rad/s (+ bias and noise)


def _flying(**kw) -> SimConfig:
    """A tiny frames-only run (no prey, events or depth) at a 10° camera pitch whose velocity
    holds from the first instant (infinite acceleration)."""
    base = dict(width=48, height=32, seconds=0.1, prey=False, events=False,
                depth=DepthConfig(fps=0.0), predator_pitch_deg=10.0,
                limits=PredatorLimits(max_accel_m_s2=math.inf), seed=7)
    base.update(kw)
    return SimConfig(**base)


def _fly(t_s, obs):
    return VelocityCommand(forward=2.0, lateral=1.0, vertical=-0.5, yaw_rate=0.4)


def _fly_truth_m_s(pitch_rad: float) -> np.ndarray:
    """``_fly``'s velocity in camera axes: lateral is camera x; the level forward and vertical
    speeds split over camera y (down) and z (forward) by the pitch; the yaw turns both the
    velocity and the camera, so it stays put in camera axes."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    fwd, lat, up = 2.0, 1.0, -0.5
    return np.array([lat, fwd * s - up * c, fwd * c + up * s])


def test_linear_velocity_is_the_camera_frame_truth_with_noise_and_bias():
    truth = _fly_truth_m_s(math.radians(10.0))
    rec = simulate(_flying(), controller=_fly, progress=False)
    lv = rec.linear_velocity
    # the camera's own velocity, m/s in camera axes, on the gyro's 200 Hz clock
    assert lv.name == "linear_velocity" and "linear_velocity" in rec.streams()
    np.testing.assert_array_equal(lv.t_us, rec.imu.t_us)
    assert len(lv) == 20 and lv.values.dtype == np.float64 and lv.values.shape == (20, 3)
    # noise off → the truth
    np.testing.assert_allclose(lv.values, np.tile(truth, (20, 1)), rtol=1e-9, atol=1e-12)
    assert "m/s" in rec.provenance["linear_velocity"]
    assert "noise" not in rec.provenance["linear_velocity"]
    # the bias is added as it is
    bias = (0.1, -0.2, 0.3)
    biased = simulate(_flying(linear_velocity_bias_m_s=bias), controller=_fly, progress=False)
    np.testing.assert_allclose(biased.linear_velocity.values, lv.values + np.array(bias),
                               rtol=0, atol=1e-12)
    assert "bias" in biased.provenance["linear_velocity"]
    # 10 % uniform noise: each signed component scaled by a factor within [0.9, 1.1], from its
    # own seed stream (nothing else of the recording changes)
    noisy = simulate(_flying(linear_velocity_noise_percent=10.0), controller=_fly,
                     progress=False)
    factor = noisy.linear_velocity.values / lv.values
    assert np.all((factor >= 0.9) & (factor <= 1.1))
    assert np.unique(factor).size == factor.size and np.std(factor) > 0.03
    np.testing.assert_array_equal(noisy.imu.gyro, rec.imu.gyro)
    np.testing.assert_array_equal(noisy.self_velocity.values, rec.self_velocity.values)
    assert "uniform noise 10.0%" in noisy.provenance["linear_velocity"]


def test_linear_velocity_is_written_and_read_back(tmp_path):
    cfg = _flying(linear_velocity_noise_percent=5.0, linear_velocity_noise="normal",
                  linear_velocity_bias_m_s=(0.05, 0.0, -0.1))
    mem = simulate(cfg, controller=_fly, progress=False)
    with simulate(cfg, tmp_path / "lv.h5", controller=_fly, progress=False) as back:
        a, b = mem.linear_velocity, back.linear_velocity
        assert b.name == a.name == "linear_velocity"
        np.testing.assert_array_equal(b.t_us, a.t_us)
        assert b.t_us.dtype == np.int64 and np.asarray(b.values).dtype == np.float64
        np.testing.assert_array_equal(np.asarray(b.values), a.values)
        assert back.streams() == mem.streams()
        assert back.provenance["linear_velocity"] == mem.provenance["linear_velocity"]
    with h5py.File(tmp_path / "lv.h5", "r") as f:
        assert f["linear_velocity/v"].shape == (20, 3)
        assert f["linear_velocity/t_us"].dtype == np.int64


def test_linear_velocity_settings_are_checked_and_round_trip():
    cfg = sim_config_from_dict({"linear_velocity_bias_m_s": [0.1, 0, -0.2],
                                "linear_velocity_noise_percent": 10,
                                "linear_velocity_noise": "normal"})
    assert cfg.linear_velocity_bias_m_s == (0.1, 0.0, -0.2)
    assert sim_config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert SimConfig().linear_velocity_bias_m_s == (0.0, 0.0, 0.0)
    assert SimConfig().linear_velocity_noise_percent == 0.0
    for bad in ({"linear_velocity_noise_percent": -1.0},
                {"linear_velocity_noise_percent": math.nan},
                {"linear_velocity_noise": "laplace"},
                {"linear_velocity_bias_m_s": (0.1, 0.2)},
                {"linear_velocity_bias_m_s": (0.1, math.inf, 0.0)},
                {"linear_velocity_bias_m_s": "123"}, {"linear_velocity_bias_m_s": None}):
        with pytest.raises(ValueError, match="linear_velocity"):
            SimConfig(**bad)


def test_presets_compose_and_every_shipped_preset_runs():
    names = sorted(p.stem for p in presets_dir().glob("*.yaml"))
    assert {"chase-default", "noisy-sensors", "prey-free", "small-fast",
            "detector-frames"} <= set(names)
    cfg = load_sim_config(["chase-default", "noisy-sensors"], seed=5)
    assert cfg.trajectory.kind == "zigzag" and cfg.depth.hole_fraction == 0.05
    assert cfg.dvs.noise_rate_hz == 0.5 and cfg.seed == 5 and (cfg.width, cfg.height) == (640,
                                                                                           480)
    # the provenance's JSON rebuilds the config exactly (inf, tuples and nested sections)
    roundtrip = sim_config_from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert roundtrip == cfg and hash(roundtrip) == hash(cfg)
    with pytest.raises(ValueError, match="unknown"):
        sim_config_from_dict({"trajectroy": {}})
    with pytest.raises(ValueError, match="unknown trajectory settings"):
        sim_config_from_dict({"trajectory": {"sped": 3}})
    for name in names:
        c = load_sim_config([name], width=64, height=48, seconds=0.05)
        rec = simulate(c, progress=False)
        assert rec.frames is not None and len(rec.frames) == 2


def _parse(module, argv):
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(argv)


def test_simulate_command_writes_h5_and_mp4_and_refuses_to_overwrite(tmp_path, capsys):
    import cv2

    from spikefuse.cli import simulate_cmd

    out = tmp_path / "run.h5"
    argv = ["--world", "sparse-forest", "--trajectory", "escape", "--seconds", "0.1",
            "--size", "96x72", "--out", str(out), "--seed", "2", "--no-progress",
            "--prey-speed", "5"]
    assert simulate_cmd.run(_parse(simulate_cmd, argv)) == 0
    assert "wrote" in capsys.readouterr().out
    with read_hdf5(out) as rec:
        assert rec.sensor_size == (96, 72) and rec.num_events > 0
        cfg = json.loads(rec.provenance["config"])
        assert cfg["trajectory"]["kind"] == "escape" and cfg["trajectory"]["speed_m_s"] == 5.0
        n_frames = len(rec.frames)
    cap = cv2.VideoCapture(str(tmp_path / "run.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == n_frames == 3
    cap.release()
    with pytest.raises(ValueError, match="exists"):
        simulate_cmd.run(_parse(simulate_cmd, argv))
    assert simulate_cmd.run(_parse(simulate_cmd, argv + ["--overwrite", "--no-video"])) == 0
    assert not list(tmp_path.glob(".*tmp*"))


def test_dataset_command_writes_the_drone_videos_layout(tmp_path):
    import cv2

    from spikefuse.cli import dataset_cmd

    assert dataset_cmd.parse_seeds("0-2,7") == [0, 1, 2, 7]
    out = tmp_path / "ds"
    argv = ["--worlds", "sparse-forest", "--trajectories", "straight", "escape",
            "--seeds", "0-1", "--seconds", "0.2", "--size", "80x60", "--out", str(out),
            "--no-progress"]
    assert dataset_cmd.run(_parse(dataset_cmd, argv)) == 0
    index = read_drone_index(out / "index.csv")
    assert [e.video for e in index] == ["S_sparse-forest_straight_000",
                                        "S_sparse-forest_straight_001",
                                        "S_sparse-forest_escape_000",
                                        "S_sparse-forest_escape_001"]
    with (out / "index.csv").open() as fh:
        extra = list(csv.DictReader(fh))
    for entry, row in zip(index, extra, strict=True):
        assert entry.object_class == "drone" and entry.fps == 30.0
        assert (entry.width, entry.height, entry.video_frames) == (80, 60, 6)
        labels = read_drone_label_table(out / "labels" / f"{entry.video}.csv")
        assert labels.labelled_frames == 6 == entry.labelled_frames
        assert int(row["visible_frames"]) == int(labels.present.sum())
        assert np.all(np.isnan(labels.box[~labels.present]))
        b = labels.box[labels.present]
        assert np.all((b[:, 0] >= -0.5) & (b[:, 0] + b[:, 2] <= 79.5 + 1e-6))
        cap = cv2.VideoCapture(str(out / "videos" / f"{entry.video}.mp4"))
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
        cap.release()
    with pytest.raises(ValueError, match="already holds"):
        dataset_cmd.run(_parse(dataset_cmd, argv))


# ---- the ego-motion filter on simulated runs ------------------------------------------------

FILTER_YAWS = (0.3, 0.6)
"""Moderate constant yaw rates (rad/s) of the filter tests: 34 and 69 px/s at 160×120."""


def _filter_runs():
    """Prey-free training runs (seeds 1, 2 at both rates) and prey-free test runs (seed 3)."""
    def run(seed, yaw):
        return simulate(small(seconds=0.3, seed=seed, prey=False,
                              predator=MotionProgram(kind="constant-yaw",
                                                     yaw_rate_rad_s=yaw)), progress=False)

    train = [run(s, yaw) for s in (1, 2) for yaw in FILTER_YAWS]
    free = {yaw: run(3, yaw) for yaw in FILTER_YAWS}
    return train, free


@pytest.fixture(scope="module")
def filter_setup():
    snn = pytest.importorskip("spikefuse.snn")
    streaming = pytest.importorskip("spikefuse.snn.streaming")
    calibrate = pytest.importorskip("spikefuse.snn.calibrate")
    train, free = _filter_runs()
    # Δv = 0.05 px: at these speeds an epoch sweeps 0.13–0.26 px, all in velocity bin 0 with the
    # default Δv = 1 px, where the calibration cannot act (V[0] = 0 is fixed)
    base = snn.FilterConfig(height=120, width=160, velocity_step_px=0.05)
    cfg = calibrate.calibrate(train, base, quantile=0.99)
    return streaming.StreamingFilter, cfg, free


@pytest.mark.parametrize("yaw", FILTER_YAWS)
def test_filter_silent_without_prey(filter_setup, yaw):
    streaming_filter, cfg, free = filter_setup
    outs = [o for _, o in streaming_filter(cfg).run(free[yaw])]
    silent = np.mean([not o.found for o in outs])
    assert silent >= 0.95, f"layer 3 silent in {silent:.1%} of epochs at {yaw} rad/s"


CLOSE_PREY_YAW = 0.3
"""The close-prey scenario's constant predator yaw (rad/s): 69 px/s at 320×240 (0.26 px per
3.78 ms epoch at the image centre)."""


def _close_prey_run(seed: int, prey: bool):
    """One 0.5 s run of the close-prey scenario (see :func:`test_filter_localizes_a_close_prey`)."""
    traj = TrajectoryConfig(kind="zigzag", speed_m_s=6.0, start_distance_m=2.0,
                            zigzag_angle_deg=80.0, cone_deg=10.0, start_elevation_deg=5.0)
    return simulate(SimConfig(width=320, height=240, seconds=0.5, seed=seed, prey=prey,
                              trajectory=traj,
                              predator=MotionProgram(kind="constant-yaw",
                                                     yaw_rate_rad_s=CLOSE_PREY_YAW)),
                    progress=False)


@pytest.fixture(scope="module")
def close_prey_setup():
    snn = pytest.importorskip("spikefuse.snn")
    streaming = pytest.importorskip("spikefuse.snn.streaming")
    calibrate = pytest.importorskip("spikefuse.snn.calibrate")
    train = [_close_prey_run(s, False) for s in (1, 2)]
    # Δv = 0.05 px, as above: the background sweeps 0.26–0.4 px per epoch
    base = snn.FilterConfig(height=240, width=320, velocity_step_px=0.05)
    cfg = calibrate.calibrate(train, base, quantile=0.99)
    free = [_close_prey_run(s, False) for s in (3, 4)]
    prey = [_close_prey_run(s, True) for s in (3, 4)]
    return streaming.StreamingFilter, cfg, free, prey


def test_filter_localizes_a_close_prey(close_prey_setup):
    """A close prey crossing the view fast while the predator turns slowly — the paper's
    setting, where the prey's image motion per epoch is several times the background's.

    Scenario (honest about what it is): 320×240, 70° field of view, the default 3.78 ms epoch;
    sparse-forest; the predator at 2 m height yaws at a constant 0.3 rad/s (the static scene
    sweeps 0.26 px per epoch at the centre, ≈0.4 px at the corners); the prey (0.5 m span,
    box ≈60 px) starts 2 m ahead, 5° up, and zigzags at 6 m/s on legs ±80° off a forward
    mean direction (so it mostly crosses the view laterally, turning back before leaving it):
    ≈690 px/s, ≈2.6 px per epoch, relative to the camera. The tables are calibrated on two
    prey-free runs of the same world and motion (seeds 1–2, 0.5 s, Δv = 0.05 px, 99 %
    quantile); the test runs are seeds 3 and 4 (0.5 s each), pooled.

    Measured: layer 3 silent in 99.2 % of prey-free epochs (seeds 3, 4); with the prey,
    found within 50 px in 88.4 % and 89.2 % of visible epochs (pooled 88.7 %; seeds 5, 6:
    79.8 %, 90.9 %). Every miss is an epoch where the filter finds nothing; when it finds
    something it is the prey. Farther or slower prey (3 m at 3 m/s: ≈1.3 px per epoch) or a
    faster turn (0.4 rad/s) drop to 20–40 %: at 160×120 (the test above) the prey sweeps
    under a pixel per epoch, like the background, and no table separates them.
    """
    streaming_filter, cfg, free, prey = close_prey_setup
    silent = np.mean([not o.found for rec in free for _, o in streaming_filter(cfg).run(rec)])
    assert silent >= 0.95, f"layer 3 silent in {silent:.1%} of prey-free epochs"
    hits = []
    for rec in prey:
        gt = rec.ground_truth
        for t_end, out in streaming_filter(cfg).run(rec):
            i = np.searchsorted(gt.t_us, t_end, side="right") - 1
            if gt.visible[i]:
                hits.append(bool(out.found) and float(
                    np.linalg.norm(np.asarray(out.position) - gt.center[i])) <= 50)
    assert len(hits) > 150
    assert np.mean(hits) >= 0.8, f"within 50 px in {np.mean(hits):.1%} of visible epochs"


def _dataset_files(out):
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.suffix in (".csv", ".json")}


def test_dataset_in_a_pool_equals_in_process(tmp_path):
    from spikefuse.cli import dataset_cmd

    argv = ["--worlds", "sparse-forest", "--trajectories", "straight", "--seeds", "0-2",
            "--seconds", "0.2", "--size", "64x48", "--no-progress"]
    for name, jobs in (("one", "1"), ("pool", "2")):
        assert dataset_cmd.run(_parse(dataset_cmd, [*argv, "--jobs", jobs, "--out",
                                                    str(tmp_path / name)])) == 0
    one, pool = _dataset_files(tmp_path / "one"), _dataset_files(tmp_path / "pool")
    assert len(one) == 5 and one == pool  # index.csv, dataset.json, 3 label CSVs


@pytest.mark.slow
def test_dataset_on_ray_equals_the_pool(tmp_path):
    pytest.importorskip("ray", reason="Ray is an extra: pip install -e '.[ray]'")
    from spikefuse.cli import dataset_cmd

    argv = ["--worlds", "sparse-forest", "--trajectories", "straight", "--seeds", "0-2",
            "--seconds", "0.2", "--size", "64x48", "--no-progress", "--jobs", "2"]
    assert dataset_cmd.run(_parse(dataset_cmd, [*argv, "--out", str(tmp_path / "pool")])) == 0
    assert dataset_cmd.run(_parse(dataset_cmd, [*argv, "--ray", "--out",
                                                str(tmp_path / "ray")])) == 0
    assert _dataset_files(tmp_path / "ray") == _dataset_files(tmp_path / "pool")
