"""Local event readouts: the window, the centre–surround peak, Falanga's cluster, compensation."""

from __future__ import annotations

import numpy as np
import pytest

from spikefuse.events.types import make_events
from spikefuse.fusion.motion import Camera, motion_field
from spikefuse.fusion.readout import (
    EventBuffer,
    ReadoutConfig,
    centre_surround_readout,
    falanga_readout,
    window_half_size_px,
)

CAM = Camera(200.0, 200.0, 160.0, 120.0)


def blob_and_edge(rng, centre=(100, 80), n_blob=60, t_end=3780):
    """A compact blob of 7×7 px at ``centre`` and a long vertical edge 12 px to its left."""
    bx = rng.integers(centre[0] - 3, centre[0] + 4, n_blob)
    by = rng.integers(centre[1] - 3, centre[1] + 4, n_blob)
    ey = np.arange(centre[1] - 40, centre[1] + 40)
    ex = np.full(ey.size, centre[0] - 12)
    x = np.concatenate([bx, ex, ex])
    y = np.concatenate([by, ey, ey])
    t = np.sort(rng.integers(0, t_end, x.size))
    return make_events(t, x, y, np.ones(x.size))


def test_window_half_size_follows_the_covariance_and_is_clipped():
    cfg = ReadoutConfig(gate_sigmas=3.0, min_half_size_px=5.0, max_half_size_px=30.0)
    assert window_half_size_px(np.diag([4.0, 1.0]), cfg) == pytest.approx(6.0)
    assert window_half_size_px(np.diag([0.01, 0.01]), cfg) == 5.0
    assert window_half_size_px(np.diag([1e4, 1.0]), cfg) == 30.0


def test_centre_surround_prefers_a_blob_of_the_box_size_to_an_edge():
    rng = np.random.default_rng(0)
    buf = EventBuffer(1)
    buf.add(blob_and_edge(rng), 3780, (0.0, 0.0, 0.0))
    r = centre_surround_readout(buf, CAM, (95.0, 82.0), 20.0, 7.0, ReadoutConfig())
    assert r is not None
    assert np.hypot(r.position[0] - 100, r.position[1] - 80) <= 1.5
    # nothing but the edge in the window: its response stays below the blob's
    edge_only = EventBuffer(1)
    ev = blob_and_edge(rng)
    edge_only.add(ev[ev["x"] == 88], 3780, (0.0, 0.0, 0.0))
    r_edge = centre_surround_readout(edge_only, CAM, (95.0, 82.0), 20.0, 7.0, ReadoutConfig())
    assert r_edge is None or r_edge.strength < r.strength / 2


def test_an_empty_window_gives_no_readout():
    buf = EventBuffer(2)
    buf.add(make_events([10], [300], [200], [1]), 3780, (0.0, 0.0, 0.0))
    assert centre_surround_readout(buf, CAM, (50.0, 50.0), 10.0, 7.0, ReadoutConfig()) is None
    assert falanga_readout(buf, CAM, (50.0, 50.0), 10.0, 7.0, ReadoutConfig()) is None


def test_falanga_takes_the_largest_recent_cluster():
    rng = np.random.default_rng(1)
    old = make_events(np.sort(rng.integers(0, 500, 80)), rng.integers(60, 66, 80),
                      rng.integers(60, 66, 80), np.ones(80))
    new = make_events(np.sort(rng.integers(3000, 3780, 50)), rng.integers(80, 85, 50),
                      rng.integers(70, 75, 50), np.ones(50))
    buf = EventBuffer(1)
    ev = np.concatenate([old, new])
    buf.add(ev[np.argsort(ev["t"], kind="stable")], 3780, (0.0, 0.0, 0.0))
    r = falanga_readout(buf, CAM, (72.0, 68.0), 20.0, 5.0, ReadoutConfig())
    assert r is not None  # the recent cluster wins though the old one has more events
    assert 80 <= r.position[0] <= 84.5 and 70 <= r.position[1] <= 74.5


def test_the_buffer_compensates_each_epoch_with_its_own_rotation():
    """A static point seen over two epochs of different yaw rates lands where the rotation
    has taken it at the newest epoch's end."""
    buf = EventBuffer(2)
    w1, w2 = (0.0, 0.5, 0.0), (0.0, -0.2, 0.0)
    buf.add(make_events([1000], [100], [80], [1]), 3780, w1)
    buf.add(make_events([4000], [100], [80], [1]), 7560, w2)
    x, y, _ = buf.compensated(CAM, (100.0, 80.0), 10.0)
    u1, _ = motion_field(100.0, 80.0, CAM, w1)
    x1 = 100.0 + float(u1) * (3780 - 1000) * 1e-6
    u2, _ = motion_field(x1, 80.0, CAM, w2)
    assert x[0] == pytest.approx(x1 + float(u2) * 3780e-6, abs=1e-3)
    u3, _ = motion_field(100.0, 80.0, CAM, w2)
    assert x[1] == pytest.approx(100.0 + float(u3) * (7560 - 4000) * 1e-6)
    assert y[1] == pytest.approx(80.0, abs=0.05)


@pytest.mark.parametrize("kw", [{"kind": "blob"}, {"epochs": 0}, {"surround_factor": 1.0},
                                {"min_box_px": 0}, {"falanga_threshold": 1.0},
                                {"max_half_size_px": 1.0}])
def test_config_rejects_bad_values(kw):
    with pytest.raises(ValueError):
        ReadoutConfig(**kw)
