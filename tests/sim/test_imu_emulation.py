"""IMU emulation: bias + noise statistics, rates, gravity, self-velocity and its noise."""

import math

import numpy as np
import pytest

from spikefuse.events.imu import self_velocity_from_gyro
from spikefuse.sim.geometry import camera_rotation
from spikefuse.sim.imu_emulation import (
    ImuConfig,
    angular_velocity_camera,
    emulate_imu,
    epoch_self_velocity,
    noisy_linear_velocity,
    noisy_self_velocity,
    rotation_log,
    sample_times_us,
    self_velocity_px_s,
    specific_force_camera,
)
from spikefuse.sim.predator import (
    PredatorLimits,
    PredatorState,
    VelocityCommand,
    step_predator,
)
from spikefuse.sim.simulate import SimConfig, simulate


def test_sample_clocks_at_200_and_62_5_hz():
    g = sample_times_us(200.0, 1_000_000 - 1)
    a = sample_times_us(62.5, 1_000_000 - 1)
    assert g.size == 200 and np.all(np.diff(g) == 5000)
    assert a.size == 63 and np.all(np.diff(a) == 16000)
    f = sample_times_us(30.0, 1_000_000 - 1)
    assert f.size == 30 and f[1] == 33333 and f[2] == 66667
    assert sample_times_us(10.0, -1).size == 0


def test_gyro_is_truth_plus_bias_within_noise():
    n = 4000
    t = sample_times_us(200.0, n * 5000 - 1)
    truth = np.tile([0.1, -0.6, 0.02], (n, 1))
    cfg = ImuConfig(gyro_noise_rad_s=0.01, gyro_bias_sigma_rad_s=0.02, seed=7)
    out = emulate_imu(t, truth, t[::3], np.zeros((t[::3].size, 3)), cfg)
    err = out.imu.gyro - truth
    # the bias is the mean error, to within 5 standard errors of the mean
    np.testing.assert_allclose(err.mean(0), out.gyro_bias, atol=5 * 0.01 / math.sqrt(n))
    np.testing.assert_allclose((err - out.gyro_bias).std(0), 0.01, rtol=0.05)
    assert np.all(np.abs(out.gyro_bias) < 5 * 0.02) and np.any(out.gyro_bias != 0)
    # seeded: same seed, same readings; another seed, others
    again = emulate_imu(t, truth, t[::3], np.zeros((t[::3].size, 3)), cfg)
    np.testing.assert_array_equal(again.imu.gyro, out.imu.gyro)
    other = emulate_imu(t, truth, t[::3], np.zeros((t[::3].size, 3)), ImuConfig(seed=8))
    assert not np.array_equal(other.imu.gyro, out.imu.gyro)


def test_given_bias_and_held_accelerometer():
    g = sample_times_us(200.0, 99_999)
    a = sample_times_us(62.5, 99_999)
    cfg = ImuConfig(gyro_bias_rad_s=(0.01, 0.0, -0.02), accel_bias_m_s2=(0.0, 0.1, 0.0),
                    gyro_noise_rad_s=0.0, accel_noise_m_s2=0.0)
    force = np.arange(a.size * 3, dtype=float).reshape(-1, 3)
    out = emulate_imu(g, np.zeros((g.size, 3)), a, force, cfg)
    np.testing.assert_array_equal(out.imu.gyro, np.tile([0.01, 0.0, -0.02], (g.size, 1)))
    np.testing.assert_array_equal(out.accel, force + [0.0, 0.1, 0.0])
    held = np.searchsorted(a, g, side="right") - 1
    np.testing.assert_array_equal(out.imu.accel, out.accel[held])
    assert out.imu.rate_hz == pytest.approx(200.0)


def test_accelerometer_reads_plus_g_up_when_hovering():
    # level: camera y points down, so "up" is -y and the reading is -9.81 on y
    r = camera_rotation(0.7, 0.0)[None]
    f = specific_force_camera(r, np.zeros((1, 3)))
    np.testing.assert_allclose(f[0], [0.0, -9.81, 0.0], atol=1e-12)
    up_cam = r[0].T @ np.array([0.0, 0.0, 1.0])
    assert float(f[0] @ up_cam) == pytest.approx(9.81)
    # pitched up by 30°: gravity splits between -y and -z... still +9.81 along world up
    r = camera_rotation(0.0, math.radians(30))[None]
    f = specific_force_camera(r, np.zeros((1, 3)))
    assert np.linalg.norm(f[0]) == pytest.approx(9.81)
    assert f[0][2] == pytest.approx(9.81 * math.sin(math.radians(30)))
    # accelerating north at 2 m/s² while level: +2 along the optical axis (z)
    f = specific_force_camera(camera_rotation(0.0, 0.0)[None], np.array([[0.0, 2.0, 0.0]]))
    np.testing.assert_allclose(f[0], [0.0, -9.81, 2.0], atol=1e-12)


def test_rotation_log_and_angular_velocity():
    w = np.array([0.3, -0.2, 0.5])
    dt = 0.01
    # R1 = R0 exp([w]x dt)
    theta = np.linalg.norm(w) * dt
    k = w / np.linalg.norm(w)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    exp = np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * kx @ kx
    r0 = camera_rotation(0.4, 0.1)
    np.testing.assert_allclose(angular_velocity_camera(r0, r0 @ exp, dt), w, atol=1e-12)
    np.testing.assert_allclose(rotation_log(np.eye(3)), 0.0, atol=1e-15)


def test_self_velocity_from_rates_and_translation():
    v = self_velocity_px_s(np.array([[0.1, -0.5, 0.3]]), np.zeros((1, 3)), 400.0, 300.0, 5.0)
    np.testing.assert_allclose(v, [[200.0, 30.0]])
    # matches the gyro-based estimate used on real data (rotation only)
    np.testing.assert_allclose(v, self_velocity_from_gyro(np.array([[0.1, -0.5, 0.3]]),
                                                          400.0, 300.0))
    # moving right at 1 m/s while turning left at 0.2 rad/s: the centre flow cancels at 5 m
    v = self_velocity_px_s(np.array([[0.0, -0.2, 0.0]]), np.array([[1.0, 0.0, 0.0]]),
                           400.0, 400.0, 5.0)
    np.testing.assert_allclose(v, [[0.0, 0.0]], atol=1e-12)
    # unknown reference depth: rotation only
    v = self_velocity_px_s(np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 2.0, 0.0]]),
                           400.0, 400.0, np.inf)
    np.testing.assert_allclose(v, 0.0)


def test_epoch_self_velocity_is_the_mean_over_the_epoch():
    lim = PredatorLimits(max_accel_m_s2=math.inf)
    cmd = VelocityCommand(yaw_rate=0.5, lateral=2.0)
    s = PredatorState()
    rots, poss, ts = [], [], []
    for k in range(6):
        st = step_predator(s, cmd, k * 0.00378, lim)
        rots.append(st.rotation)
        poss.append(st.position)
        ts.append(k * 3780)
    v = epoch_self_velocity(np.array(rots), np.array(poss), np.array(ts), 300.0, 300.0, 10.0)
    # |ω_y + T_x/Z| = |−0.5 + 2/10| = 0.3 rad/s → 90 px/s
    np.testing.assert_allclose(v[:, 0], 90.0, rtol=1e-4)
    np.testing.assert_allclose(v[:, 1], 0.0, atol=1e-9)


@pytest.mark.parametrize("dist", ["uniform", "normal"])
def test_self_velocity_noise_model(dist):
    rng = np.random.default_rng(0)
    v = np.full((20000, 2), 100.0)
    noisy = noisy_self_velocity(v, 10.0, rng, dist)
    rel = noisy / 100.0 - 1.0
    if dist == "uniform":
        assert rel.min() >= -0.1 and rel.max() <= 0.1
        assert rel.std() == pytest.approx(0.1 / math.sqrt(3), rel=0.03)
    else:
        assert rel.std() == pytest.approx(0.1, rel=0.03)
    assert abs(rel.mean()) < 0.003
    np.testing.assert_array_equal(noisy_self_velocity(v, 0.0, rng, dist), v)
    with pytest.raises(ValueError):
        noisy_self_velocity(v, 10.0, rng, "laplace")


@pytest.mark.parametrize("dist", ["uniform", "normal"])
def test_linear_velocity_noise_model_keeps_signs_and_adds_the_bias(dist):
    rng = np.random.default_rng(1)
    v = np.tile([2.0, -3.0, 0.0], (20000, 1))
    noisy = noisy_linear_velocity(v, 10.0, rng, dist)
    rel = noisy[:, :2] / v[:, :2] - 1.0  # the factor 1 + u of each signed component
    if dist == "uniform":
        assert rel.min() >= -0.1 and rel.max() <= 0.1
        assert rel.std() == pytest.approx(0.1 / math.sqrt(3), rel=0.03)
    else:
        assert rel.std() == pytest.approx(0.1, rel=0.03)
    assert abs(rel.mean()) < 0.003
    assert np.all(noisy[:, 1] < 0)  # signed: nothing clipped at 0
    np.testing.assert_array_equal(noisy[:, 2], 0.0)  # multiplicative: zero stays zero
    # no noise: the truth (a copy, and nothing drawn); the bias is added as it is
    state = rng.bit_generator.state
    same = noisy_linear_velocity(v, 0.0, rng, dist)
    np.testing.assert_array_equal(same, v)
    assert same is not v and rng.bit_generator.state == state
    np.testing.assert_array_equal(noisy_linear_velocity(v, 0.0, rng, dist, (0.1, -0.2, 0.3)),
                                  v + np.array([0.1, -0.2, 0.3]))
    # the same seed gives the same readings
    a = noisy_linear_velocity(v[:5], 10.0, np.random.default_rng(4), dist, (0.0, 0.0, 1.0))
    b = noisy_linear_velocity(v[:5], 10.0, np.random.default_rng(4), dist, (0.0, 0.0, 1.0))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:, 2], 1.0)


def test_linear_velocity_noise_rejects_bad_input():
    rng = np.random.default_rng(0)
    v = np.zeros((4, 3))
    for args, match in (((np.zeros((4, 2)), 1.0), "v_m_s"), ((np.zeros(3), 1.0), "v_m_s"),
                        ((v, -1.0), "noise_percent"), ((v, math.nan), "noise_percent"),
                        ((v, True), "noise_percent")):
        with pytest.raises(ValueError, match=match):
            noisy_linear_velocity(*args, rng)
    with pytest.raises(ValueError, match="distribution"):
        noisy_linear_velocity(v, 1.0, rng, "laplace")
    for bias in ((0.1, 0.2), (0.0, math.nan, 0.0), "abc", None):
        with pytest.raises(ValueError, match="bias_m_s"):
            noisy_linear_velocity(v, 1.0, rng, "uniform", bias)


def test_simulated_imu_follows_the_commanded_rates():
    from spikefuse.sim.predator import MotionProgram

    bias = (0.004, -0.003, 0.002)
    cfg = SimConfig(width=64, height=48, seconds=0.4, prey=False, events=False,
                    depth=SimConfig().depth.__class__(fps=0.0),
                    predator=MotionProgram(kind="constant-yaw", yaw_rate_rad_s=0.8),
                    imu=ImuConfig(gyro_bias_rad_s=bias, gyro_noise_rad_s=0.01, seed=0),
                    seed=11)
    rec = simulate(cfg, progress=False)
    imu = rec.imu
    assert len(imu) == 80 and imu.rate_hz == pytest.approx(200.0)
    # level camera turning left at 0.8 rad/s: ω_cam = (0, −0.8, 0)
    err = imu.gyro - np.array([0.0, -0.8, 0.0]) - np.array(bias)
    assert np.all(np.abs(err.mean(0)) < 5 * 0.01 / math.sqrt(80))
    # hovering level: specific force +9.81 up = −9.81 on camera y (bias and noise aside)
    np.testing.assert_allclose(imu.accel.mean(0), [0.0, -9.81, 0.0], atol=0.3)
    assert np.unique(imu.accel[:, 1]).size == 25  # 62.5 Hz samples held on the 200 Hz clock
    # the recorded self-velocity is f·|ω_y| per epoch
    np.testing.assert_allclose(rec.self_velocity.values, [[rec.intrinsics.fx * 0.8, 0.0]] *
                               len(rec.self_velocity), rtol=1e-6, atol=1e-6)
