"""spikefuse.fusion.overlay: what is drawn, where, and only once it is available."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from spikefuse.fusion.overlay import draw_streams


class _Snn:
    t_us = np.array([100, 200])
    found = np.array([True, False])
    position = np.array([[20.0, 20.0], [60.0, 60.0]])

    def latest_at(self, t):
        return int(np.searchsorted(self.t_us, t, side="right") - 1)


FUSED = {"t_us": np.array([150, 300]), "found": np.array([True, True]),
         "position": np.array([[70.0, 40.0], [10.0, 70.0]])}
RUNS = [SimpleNamespace(available_t_us=180, found=True, box=(40.0, 5.0, 55.0, 15.0))]


def _draw(t):
    img = np.zeros((80, 100, 3), np.uint8)
    return img, draw_streams(img, t, _Snn(), RUNS, FUSED)


def test_outputs_drawn_at_their_places_in_their_colours():
    img, f = _draw(190)
    assert f == 0
    assert (img[20, 26] == (0, 255, 255)).all()      # SNN circle, radius 6, yellow
    assert (img[5:16, 40] == (0, 255, 0)).all()      # CNN box's left edge, green
    assert (img[40, 70] == (0, 0, 255)).all()        # fused cross centre, red
    assert not img[60, 60].any()


def test_nothing_before_it_is_available_and_no_point_without_a_find():
    img, f = _draw(120)  # the CNN result (180 µs) and the fused output (150 µs) do not exist yet
    assert f == -1
    assert (img[20, 26] == (0, 255, 255)).all()
    assert not img[5:16, 40].any() and not img[40, 70].any()
    img, f = _draw(250)  # the SNN's latest output found nothing: no circle
    assert f == 0
    assert not img[20, 26].any() and not img[60, 66].any()


# ---- compose_panels ----------------------------------------------------------------------------


def _panels(t, **kwargs):
    from spikefuse.events import make_events
    from spikefuse.fusion.overlay import compose_panels

    rgb = np.full((80, 100, 3), 200, np.uint8)
    ev = make_events([10, 20], [30, 31], [50, 50], [1, 0])
    runs = [SimpleNamespace(frame_t_us=60, available_t_us=180, found=True,
                            box=(40.0, 5.0, 55.0, 15.0))]
    fused = {**FUSED, "suspicion": np.array([3, 7])}
    return compose_panels(rgb, ev, np.array([[5, 6]]), t, _Snn(), runs, fused, **kwargs)


def test_panel_scale_hand_cases():
    from spikefuse.fusion.overlay import panel_scale

    assert panel_scale(100) == 4.0 and panel_scale(320) == 1.0 and panel_scale(64) == 5.0
    assert panel_scale(640) == 0.75 and panel_scale(480) == 1.0
    with pytest.raises(ValueError, match="width_px"):
        panel_scale(0)


def test_panels_place_each_stream_in_its_panel():
    from spikefuse.fusion.overlay import (
        CNN_BOX_BGR,
        EVENT_OFF_BGR,
        EVENT_ON_BGR,
        FUSED_BGR,
        MIN_VIDEO_WIDTH_PX,
        S3_BGR,
        SNN_BGR,
        TRUTH_BGR,
    )

    img = _panels(190, truth_box=(60.0, 30.0, 20.0, 20.0), suspicion_threshold=6)
    s, top, pw = 4, 20, 400  # 100 px sensor → ×4 panels of 400 px under a 20 px title bar
    assert img.shape[1] >= MIN_VIDEO_WIDTH_PX and img.shape[0] % 2 == 0
    assert img.shape[1] == 3 * pw + 2 * 2 and img.shape[0] == top + 80 * s + 24
    # panel 1: the CNN box's left edge at x = 40 px
    assert (img[top + 8 * s, 40 * s] == CNN_BOX_BGR).all()
    # panel 2: ON event at (30, 50), OFF at (31, 50), layer 3 at (5, 6), SNN point at (20, 20)
    x2 = pw + 2
    assert (img[top + 50 * s + 1, x2 + 30 * s + 1] == EVENT_ON_BGR).all()
    assert (img[top + 50 * s + 1, x2 + 31 * s + 1] == EVENT_OFF_BGR).all()
    assert (img[top + 6 * s + 1, x2 + 5 * s + 1] == S3_BGR).all()
    assert (np.abs(img[top:top + 80 * s, x2:x2 + pw].astype(int) - SNN_BGR).sum(-1)
            == 0).any()
    # panel 3: the fused cross at (70, 40) and the truth box's top edge at y = 30
    x3 = 2 * (pw + 2)
    cy, cx = top + int(round(40.5 * s)), x3 + int(round(70.5 * s))
    assert (img[cy, cx] == FUSED_BGR).all()
    assert (img[top + 30 * s, x3 + 65 * s] == TRUTH_BGR).all()
    # the legend strip is not empty
    assert img[-24:].any()


def test_panels_show_nothing_before_it_exists():
    from spikefuse.fusion.overlay import CNN_BOX_BGR, FUSED_BGR

    img = _panels(120)  # CNN result available at 180 µs, fused output at 150 µs
    top, s = 20, 4
    assert not (img[top + 8 * s, 40 * s] == CNN_BOX_BGR).all()
    x3 = 2 * (400 + 2)
    assert not (img[top + int(round(40.5 * s)), x3 + int(round(70.5 * s))] == FUSED_BGR).all()


def test_panels_reject_bad_frames():
    from spikefuse.fusion.overlay import compose_panels

    with pytest.raises(ValueError, match="rgb must be uint8"):
        compose_panels(np.zeros((8, 8), np.uint8), np.zeros(0), np.zeros((0, 2)), 0, _Snn(),
                       [], FUSED)
    with pytest.raises(ValueError, match="trace_us"):
        _panels(190, trace_us=0)


def _tracked(duration_us=100_000):
    """0.1 s: a 6×6 patch moving right on a 64×48 sensor, frames every 10 ms, a CNN that boxes
    the patch, tracked by the rules preset."""
    from spikefuse.events import Recording, make_events
    from spikefuse.events.series import SampleHoldSeries
    from spikefuse.fusion.timeline import Detection
    from spikefuse.fusion.track import track_recording
    from spikefuse.snn.defaults import filter_preset

    ts, xs, ys = [], [], []
    for t in range(0, duration_us, 500):
        x0 = 5 + t // 5000
        px, py = np.meshgrid(np.arange(x0, x0 + 6), np.arange(20, 26))
        ts.append(np.full(px.size, t))
        xs.append(px.ravel())
        ys.append(py.ravel())
    ev = make_events(np.concatenate(ts), np.concatenate(xs), np.concatenate(ys))
    frames = SampleHoldSeries(np.arange(0, duration_us, 10_000),
                              np.full((duration_us // 10_000, 48, 64, 3), 90, np.uint8),
                              name="frames")
    rec = Recording(ev, (64, 48), frames=frames)
    preset = filter_preset("rules", 64, 48)

    def detect(rgb):
        return Detection(True, (10.0, 20.0, 16.0, 26.0), 0.9)

    return rec, track_recording(rec, preset, detect, cnn_latency_us=20_000), preset


def test_recording_panels_real_time_and_slow():
    from spikefuse.fusion.overlay import MIN_VIDEO_WIDTH_PX, S3_BGR, recording_panels

    rec, res, preset = _tracked()
    epochs = res.snn.epoch_end_us.size
    fast = list(recording_panels(rec, res, preset, fps=100.0))  # 10 ms per frame
    slow = list(recording_panels(rec, res, preset, fps=100.0, slow=True))
    assert len(slow) == epochs
    assert len(fast) == pytest.approx(epochs * preset.config.epoch_us / 10_000, abs=1)
    assert {f.shape for f in fast} == {fast[0].shape} and fast[0].shape[1] >= MIN_VIDEO_WIDTH_PX
    # the patch's layer-3 survivors show in the events panel of some frame
    pw = fast[0].shape[1] // 3
    def magenta(img):  # S3_BGR, or blended over the events when survivors are many
        b, g, r = (img[..., k].astype(int) for k in range(3))
        return (b > 120) & (r > 120) & (g < 100)

    assert S3_BGR == (255, 0, 255)
    assert any(magenta(f[:, pw:2 * pw]).any() for f in fast)
    with pytest.raises(ValueError, match="fps"):
        next(recording_panels(rec, res, preset, fps=0.0))
