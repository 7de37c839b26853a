"""Ego-motion cancellation on synthetic sweeps: background silenced, prey kept and localized.

Tables: *calibrated* (spikefuse.snn.calibrate on prey-free sweeps of other seeds); the default
V[k] = k is one to two px short on these scenes (see test_calibrate).

Position bias: a compact, densely active region loses its first ``I_vh`` columns to the
horizontal inhibition (2H neurons sum the ``s`` pixels on their *left*) and its last ``I_vv``
rows to the vertical one (2V neurons sum the pixels *below*), so the histogram peaks sit about
``(I_vh/2, −I_vv/2)`` px from the region's centre; the test compares with the centre shifted by
that amount.
"""

from __future__ import annotations

import numpy as np
import pytest

from spikefuse.snn.calibrate import calibrate
from spikefuse.snn.config import FilterConfig, velocity_inhibition
from spikefuse.snn.streaming import StreamingFilter
from spikefuse.snn.synthetic import SceneConfig, prey_free_scenes, render_scene

H, W = 96, 128
TRAIN = [(400, 0), (900, 0), (1600, 0), (0, 700), (0, -1300), (-1100, 0)]
SCENE = {"width": W, "height": H, "duration_us": 300_000}


@pytest.fixture(scope="module")
def cfg():
    train = [s.recording for s in prey_free_scenes(TRAIN, seed=500, **SCENE)]
    return calibrate(train, FilterConfig(H, W), quantile=0.99)


@pytest.mark.parametrize("velocity", [(800, 0), (-1300, 0), (0, 600), (0, -1000)])
def test_background_is_silent_with_its_velocity(cfg, velocity):
    rec = prey_free_scenes([velocity], seed=900, **SCENE)[0].recording
    outs = [o for _, o in StreamingFilter(cfg).run(rec)]
    assert len(outs) >= 79
    assert np.mean([not o.found for o in outs]) >= 0.99
    # without the velocity input the same events are not cancelled
    rec.self_velocity = None
    blind = [o for _, o in StreamingFilter(cfg).run(rec)]
    assert np.mean([not o.found for o in blind]) < 0.2


@pytest.mark.parametrize("velocity", [(800, 0), (0, 800)])
@pytest.mark.parametrize("seed", [1, 2])
def test_prey_survives_and_is_localized(cfg, velocity, seed):
    scene = render_scene(SceneConfig(velocity_px_s=velocity, prey=True, prey_radius_px=6,
                                     prey_velocity_px_s=(800, 600), seed=seed, **SCENE))
    bias = np.array([velocity_inhibition(velocity[0], cfg) / 2,
                     -velocity_inhibition(velocity[1], cfg) / 2])
    found, err = [], []
    for t_end, out in StreamingFilter(cfg).run(scene.recording):
        found.append(out.found)
        if out.found:
            centre = scene.prey_mean_center(t_end - cfg.epoch_us, t_end)
            err.append(float(np.hypot(*(out.position - centre - bias))))
    err = np.asarray(err)
    assert np.mean(found) >= 0.95
    assert np.median(err) <= 5.0
    assert np.mean(err <= 5.0) >= 0.75
