"""spikefuse.fusion.overlay: what is drawn, where, and only once it is available."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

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
