"""Pictures of the filter's layers, like the paper's Figs 3 and 9 (pure functions, RGB uint8).

:func:`layers_panel` composes one epoch: the events (ON white, OFF red), layer 2H, layer 2V,
layer 3 with its row histogram on the right, its column histogram below, and the position
(a cross, green when ``found``, grey otherwise).
"""

from __future__ import annotations

import cv2
import numpy as np

from spikefuse.snn.config import FilterConfig, FilterOutput

ON_COLOR = (255, 255, 255)
OFF_COLOR = (255, 70, 70)
S_H_COLOR = (255, 170, 0)
S_V_COLOR = (0, 190, 255)
S3_COLOR = (255, 255, 0)
HIST_COLOR = (120, 220, 120)
FOUND_COLOR = (0, 255, 0)
MISSED_COLOR = (150, 150, 150)


def event_image(events: np.ndarray, sensor_size: tuple[int, int]) -> np.ndarray:
    """Events of an epoch as an image: ON pixels white, OFF red (the last event's polarity
    wins where both occur).

    Args:
        events: structured event array (``x``, ``y``, ``p``).
        sensor_size: ``(W, H)``.

    Returns:
        uint8 ``(H, W, 3)`` RGB.
    """
    w, h = sensor_size
    img = np.zeros((h, w, 3), dtype=np.uint8)
    if events.size:
        on = events["p"] == 1
        img[events["y"][~on], events["x"][~on]] = OFF_COLOR
        img[events["y"][on], events["x"][on]] = ON_COLOR
    return img


def mask_image(mask: np.ndarray | None, color: tuple[int, int, int],
               shape: tuple[int, int] | None = None) -> np.ndarray:
    """A boolean map as an image: ``color`` where true, black elsewhere.

    Args:
        mask: bool ``(H, W)``, or ``None`` (an all-black image of ``shape``).
        color: RGB.
        shape: ``(H, W)`` when ``mask`` is ``None``.

    Returns:
        uint8 ``(H, W, 3)``.
    """
    if mask is None:
        if shape is None:
            raise ValueError("mask_image needs a mask or a shape")
        return np.zeros((*shape, 3), dtype=np.uint8)
    img = np.zeros((*mask.shape, 3), dtype=np.uint8)
    img[np.asarray(mask, dtype=bool)] = color
    return img


def histogram_image(hist: np.ndarray, n_pixels: int, hist_bin: int, depth: int,
                    vertical: bool) -> np.ndarray:
    """A histogram as bars along one image axis, each bar over the pixels its bin covers.

    Args:
        hist: counts per bin ``(n_bins,)``; bin ``j`` covers pixels
            ``[j·hist_bin, min((j+1)·hist_bin, n_pixels) − 1]``.
        n_pixels: length of the axis in px (``H`` for the row histogram, ``W`` for columns).
        hist_bin: bin width ``β`` in px.
        depth: bar length at the maximum count, px.
        vertical: ``True`` for the row histogram (an ``(n_pixels, depth)`` strip, bars to the
            right), ``False`` for the column histogram (``(depth, n_pixels)``, bars downwards).

    Returns:
        uint8 RGB strip.
    """
    hist = np.asarray(hist, dtype=np.float64)
    strip = np.zeros((n_pixels, depth, 3), dtype=np.uint8)
    peak = hist.max() if hist.size else 0.0
    if peak > 0:
        for j in range(hist.size):
            length = int(round(depth * hist[j] / peak))
            if length:
                strip[j * hist_bin:min(n_pixels, (j + 1) * hist_bin), :length] = HIST_COLOR
    return strip if vertical else strip.transpose(1, 0, 2).copy()


def _label(img: np.ndarray, text: str) -> np.ndarray:
    scale = max(0.35, img.shape[1] / 640)
    cv2.putText(img, text, (4, int(14 * scale) + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale,
                (255, 255, 255), 1, cv2.LINE_AA)
    return img


def draw_position(img: np.ndarray, position, found: bool, size: int = 6) -> np.ndarray:
    """Draws a cross at ``position`` ``(x, y)`` px on ``img`` (in place; returned)."""
    x, y = (int(round(v)) for v in position)
    color = FOUND_COLOR if found else MISSED_COLOR
    cv2.line(img, (x - size, y), (x + size, y), color, 1)
    cv2.line(img, (x, y - size), (x, y + size), color, 1)
    return img


def merge_outputs(outputs: list[FilterOutput], found: list[bool] | None = None
                  ) -> FilterOutput:
    """Several epochs' outputs as one picture's: layer maps OR-ed, histograms summed, the last
    epoch's position, ``found`` if any epoch found (for a video frame that spans epochs).

    Args:
        outputs: numpy outputs of consecutive epochs (at least one), maps kept or all ``None``.
        found: each epoch's ``found`` under the rule in use (default: their own ``found``).

    Returns:
        The merged :class:`~spikefuse.snn.config.FilterOutput`.

    Raises:
        ValueError: on an empty list or mismatched lengths.
    """
    if not outputs:
        raise ValueError("merge_outputs needs at least one output")
    flags = [bool(o.found) for o in outputs] if found is None else [bool(f) for f in found]
    if len(flags) != len(outputs):
        raise ValueError(f"{len(flags)} found flags for {len(outputs)} outputs")

    def any_map(name):
        maps = [getattr(o, name) for o in outputs]
        return None if any(m is None for m in maps) else np.logical_or.reduce(maps)

    return FilterOutput(np.asarray(outputs[-1].position), any(flags),
                        np.sum([o.row_hist for o in outputs], axis=0),
                        np.sum([o.col_hist for o in outputs], axis=0),
                        any_map("s_h"), any_map("s_v"), any_map("s3"))


def layers_panel(events: np.ndarray, out: FilterOutput, cfg: FilterConfig,
                 t_end_us: int | None = None, hist_px: int = 48) -> np.ndarray:
    """One epoch's layers side by side (paper Figs 3 and 9).

    Layout: ``[events | layer 2H]`` over ``[layer 2V | layer 3 + row histogram]`` and the
    column histogram under layer 3; the position is marked on the events and on layer 3.

    Args:
        events: the epoch's events.
        out: the filter output; maps ``None`` are drawn black.
        cfg: the filter settings (sensor size, histogram bins).
        t_end_us: epoch end, printed when given.
        hist_px: histogram strip depth in px.

    Returns:
        uint8 ``(2H + hist_px, 2W + hist_px, 3)`` RGB, dimensions rounded up to even.
    """
    h, w = cfg.height, cfg.width
    ev = draw_position(event_image(events, cfg.sensor_size), out.position, bool(out.found))
    sh = mask_image(out.s_h, S_H_COLOR, (h, w))
    sv = mask_image(out.s_v, S_V_COLOR, (h, w))
    s3 = draw_position(mask_image(out.s3, S3_COLOR, (h, w)), out.position, bool(out.found))
    n3 = int(np.asarray(out.row_hist).sum())
    stamp = "" if t_end_us is None else f" t={t_end_us / 1e6:.4f}s"
    _label(ev, f"events ({events.size}){stamp}")
    _label(sh, "layer 2H")
    _label(sv, "layer 2V")
    _label(s3, f"layer 3 ({n3}) {'found' if out.found else 'none'}")
    rows = histogram_image(out.row_hist, h, cfg.hist_bin, hist_px, True)
    cols = histogram_image(out.col_hist, w, cfg.hist_bin, hist_px, False)
    sep = 2
    height = 2 * h + hist_px + 2 * sep
    width = 2 * w + hist_px + 2 * sep
    panel = np.full((height + height % 2, width + width % 2, 3), 40, dtype=np.uint8)
    panel[:h, :w] = ev
    panel[:h, w + sep:2 * w + sep] = sh
    panel[h + sep:2 * h + sep, :w] = sv
    panel[h + sep:2 * h + sep, w + sep:2 * w + sep] = s3
    panel[h + sep:2 * h + sep, 2 * w + 2 * sep:2 * w + 2 * sep + hist_px] = rows
    panel[2 * h + 2 * sep:2 * h + 2 * sep + hist_px, w + sep:2 * w + sep] = cols
    return panel
