"""The filter on real DVXplorer data: static camera, a person moving (no ground truth).

With zero self-velocity nothing is inhibited, so the output should follow the densest recent
activity. References per epoch, from the binarized count frames of the last three epochs:

- the *marginal peak*: argmax of the Gaussian-blurred (σ = 8 px) column sums and row sums — the
  quantity the filter's histograms estimate;
- the *blurred density* at the filter's position relative to the frame's maximum.

Measured on this file (157 epochs of 3.78 ms, ~700 events each; 2-core CPU, any load):
default settings — marginal distance median 10.4 px, ≤ 30 px in 71 % of epochs; density ≥ 30 %
of the maximum in 79 % (uniformly random points: ~10 %). θ = 1 (a layer-2 neuron needs two
active pixels, which removes isolated noise and hot pixels): density ≥ 50 % of the maximum in
81 %. The assertions keep a margin of about 15 points.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from spikefuse.events import open_recording
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.reference import algorithm1, counts_from_events
from spikefuse.snn.streaming import StreamingFilter

SIGMA = 8.0


@pytest.fixture
def recording(dvxplorer_file):
    rec = open_recording(dvxplorer_file)
    yield rec
    rec.close()


def run_zero_velocity(rec, cfg):
    """Yields ``(output, recent binarized counts)`` per epoch with v = 0."""
    f = StreamingFilter(cfg)
    recent = []
    for ep in rec.iter_epochs(cfg.epoch_us):
        out = f.process_epoch(ep.events, 0.0, 0.0)
        recent = (recent + [np.minimum(counts_from_events(ep.events, cfg), 1)])[-3:]
        yield ep, out, np.sum(recent, axis=0).astype(np.float32)


def marginal_peak(acc):
    cols = cv2.GaussianBlur(acc.sum(axis=0)[None, :], (0, 0), SIGMA).ravel()
    rows = cv2.GaussianBlur(acc.sum(axis=1)[:, None], (0, 0), SIGMA).ravel()
    return np.array([np.argmax(cols), np.argmax(rows)], dtype=np.float64)


def relative_density(acc, xy):
    blur = cv2.GaussianBlur(acc, (0, 0), SIGMA)
    x, y = (int(round(v)) for v in xy)
    return float(blur[y, x] / blur.max())


def test_recording_shape(recording):
    assert recording.sensor_size == (320, 240)
    assert recording.num_events > 100_000


def test_follows_densest_activity_default_settings(recording):
    w, h = recording.sensor_size
    cfg = FilterConfig(h, w)
    rng = np.random.default_rng(0)
    found, dist, dens, dens_random = [], [], [], []
    for _, out, acc in run_zero_velocity(recording, cfg):
        found.append(out.found)
        if out.found:
            dist.append(float(np.hypot(*(out.position - marginal_peak(acc)))))
            dens.append(relative_density(acc, out.position))
            dens_random.append(relative_density(acc, (rng.integers(w), rng.integers(h))))
    dist, dens = np.asarray(dist), np.asarray(dens)
    assert len(found) >= 150 and np.mean(found) >= 0.95
    assert np.median(dist) <= 20.0
    assert np.mean(dist <= 30.0) >= 0.55
    assert np.mean(dens >= 0.3) >= 0.65
    assert np.mean(np.asarray(dens_random) >= 0.3) < 0.25


def test_threshold_one_sits_on_dense_activity(recording):
    w, h = recording.sensor_size
    cfg = FilterConfig(h, w, threshold=1.0, hist_bin=10)
    dens = [relative_density(acc, out.position)
            for _, out, acc in run_zero_velocity(recording, cfg) if out.found]
    assert len(dens) >= 140
    assert np.mean(np.asarray(dens) >= 0.5) >= 0.65


def test_real_epochs_equal_reference(recording):
    w, h = recording.sensor_size
    cfg = FilterConfig(h, w, threshold=1.0)
    for path in ("sparse", "bitset", "dense"):
        f = StreamingFilter(cfg, path=path)
        for k, ep in enumerate(recording.iter_epochs(cfg.epoch_us)):
            if k % 10:
                continue
            out = f.process_epoch(ep.events, 0.0, 0.0)
            ref = algorithm1(counts_from_events(ep.events, cfg), 0.0, 0.0, None, cfg)
            assert np.array_equal(out.position, ref.position) and out.found == ref.found
            assert np.array_equal(out.row_hist, ref.row_hist)
            assert np.array_equal(out.col_hist, ref.col_hist)
