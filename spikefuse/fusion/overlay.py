"""The output streams drawn on video frames, for the annotated videos of ``spikefuse track``
and ``spikefuse demo``. OpenCV is imported when drawing.

:func:`compose_panels` lays one video frame out as three panels side by side, with a title over
each and a legend under them: the RGB frame with the CNN's box; the events of the frame period
with layer 3's survivors and the SNN's point; the fused point (and the truth, where known) with
the suspicion trace. :func:`draw_streams` draws all three streams on one frame."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np


def draw_streams(img: np.ndarray, t_us: int, snn: Any, cnn_runs: Sequence[Any],
                 fused: Mapping[str, np.ndarray]) -> int:
    """Draws on ``img``, in place, the outputs available at ``t_us``: the SNN's latest output if
    it found the target (yellow circle, radius 6 px), the box of the latest CNN run finished by
    then if it found a drone (green) and the fused stream's latest output if found (red cross).

    Args:
        img: the frame, BGR uint8 ``(H, W, 3)``.
        t_us: the frame's time, µs.
        snn: the SNN stream (:class:`~spikefuse.fusion.timeline.OutputStream`: ``latest_at``,
            ``found``, ``position`` in px).
        cnn_runs: the CNN runs in time order (``available_t_us``, ``found``, ``box`` as
            ``(x0, y0, x1, y1)`` px).
        fused: the fused stream's ``arrays()`` (``t_us``, ``found``, ``position``).

    Returns:
        The index of the fused output available at ``t_us`` (−1 before the first), for
        drawing its suspicion.
    """
    import cv2

    j = snn.latest_at(t_us)
    if j >= 0 and snn.found[j]:
        x, y = snn.position[j]
        cv2.circle(img, (int(x), int(y)), 6, (0, 255, 255), 1)
    done = [r for r in cnn_runs if r.available_t_us <= t_us]
    if done and done[-1].found and done[-1].box is not None:
        x0, y0, x1, y1 = (int(round(v)) for v in done[-1].box)
        cv2.rectangle(img, (x0, y0), (x1, y1), (0, 255, 0), 2)
    f = int(np.searchsorted(fused["t_us"], t_us, side="right") - 1)
    if f >= 0 and fused["found"][f]:
        x, y = fused["position"][f]
        cv2.drawMarker(img, (int(x), int(y)), (0, 0, 255), cv2.MARKER_CROSS, 14, 2)
    return f




# BGR colours of the panels and their legend
CNN_BOX_BGR = (0, 220, 0)
EVENT_ON_BGR = (170, 170, 170)
EVENT_OFF_BGR = (170, 110, 40)
S3_BGR = (255, 0, 255)
SNN_BGR = (0, 255, 255)
FUSED_BGR = (0, 0, 255)
TRUTH_BGR = (255, 255, 255)
TRACE_BGR = (0, 140, 255)

MIN_VIDEO_WIDTH_PX = 960
"""Width of a composed frame at least (three panels; 320 px each)."""


def panel_scale(width_px: int, min_panel_px: int = MIN_VIDEO_WIDTH_PX // 3,
                max_panel_px: int = 480) -> float:
    """The scale of a sensor ``width_px`` wide in one panel: up to ``min_panel_px`` (whole
    multiples, so event pixels stay sharp), down to ``max_panel_px``, else 1.

    Raises:
        ValueError: on a width below 1.
    """
    if int(width_px) < 1:
        raise ValueError(f"width_px must be ≥ 1; got {width_px!r}")
    w = int(width_px)
    if w < min_panel_px:
        return float(-(-min_panel_px // w))
    if w > max_panel_px:
        return max_panel_px / w
    return 1.0


def _scaled(img: np.ndarray, scale: float) -> np.ndarray:
    import cv2

    if scale == 1.0:
        return img.copy()
    h, w = img.shape[:2]
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST if scale > 1
                      else cv2.INTER_AREA)


def _text(img: np.ndarray, text: str, org: tuple[int, int], color=(255, 255, 255),
          size: float = 0.45) -> None:
    import cv2

    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, size, color, 1, cv2.LINE_AA)


def _point(img, xy, scale, color, kind: str) -> None:
    import cv2

    p = (int(round((xy[0] + 0.5) * scale)), int(round((xy[1] + 0.5) * scale)))
    if kind == "circle":
        cv2.circle(img, p, 8, color, 2, cv2.LINE_AA)
    else:
        cv2.drawMarker(img, p, color, cv2.MARKER_CROSS, 18, 2, cv2.LINE_AA)


def _box(img, box, scale, color, thickness=2) -> None:
    import cv2

    x0, y0, x1, y1 = (int(round(v * scale)) for v in box)
    cv2.rectangle(img, (x0, y0), (x1, y1), color, thickness)


def legend_strip(width_px: int, height_px: int = 24) -> np.ndarray:
    """The legend under the panels: each symbol and what it means (BGR uint8)."""
    import cv2

    img = np.zeros((height_px, int(width_px), 3), np.uint8)
    items = (("box", CNN_BOX_BGR, "CNN box"), ("dot", EVENT_ON_BGR, "ON event"),
             ("dot", EVENT_OFF_BGR, "OFF event"), ("dot", S3_BGR, "layer 3"),
             ("circle", SNN_BGR, "SNN point"), ("cross", FUSED_BGR, "fused point"),
             ("box", TRUTH_BGR, "truth"), ("line", TRACE_BGR, "suspicion"))
    x, y = 6, height_px // 2
    for kind, color, label in items:
        if kind == "box":
            cv2.rectangle(img, (x, y - 5), (x + 12, y + 5), color, 2)
        elif kind == "dot":
            cv2.rectangle(img, (x + 3, y - 3), (x + 9, y + 3), color, -1)
        elif kind == "circle":
            cv2.circle(img, (x + 6, y), 5, color, 2, cv2.LINE_AA)
        elif kind == "cross":
            cv2.drawMarker(img, (x + 6, y), color, cv2.MARKER_CROSS, 12, 2)
        else:
            cv2.line(img, (x, y), (x + 12, y), color, 2)
        _text(img, label, (x + 16, y + 5), size=0.4)
        x += 16 + cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)[0][0] + 14
    return img


def compose_panels(rgb: np.ndarray, events: np.ndarray, s3_xy: np.ndarray, t_us: int,
                   snn: Any, cnn_runs: Sequence[Any], fused: Mapping[str, np.ndarray], *,
                   truth_box: Sequence[float] | None = None,
                   suspicion_threshold: int | None = None, trace_us: int = 2_000_000,
                   title: str = "") -> np.ndarray:
    """One video frame as three panels side by side, titled, with a legend under them.

    1. *camera + CNN*: the RGB frame and the box of the latest CNN run finished by ``t_us``
       (green), with that run's frame age;
    2. *events + SNN*: the events given (grey ON, blue OFF) on black, layer 3's survivors
       (magenta) and the SNN's latest output if it found the target (yellow circle);
    3. *fused*: the dimmed frame, the truth box where known (white), the fused stream's latest
       output (red cross) and the suspicion over the last ``trace_us`` (orange, with the
       threshold as a dashed line).

    Args:
        rgb: the frame, RGB uint8 ``(H, W, 3)`` (the sensor's size).
        events: the events to show (e.g. the frame period's), the project's event dtype.
        s3_xy: layer-3 survivors over the same period, int ``(N, 2)`` as ``(x, y)`` px.
        t_us: the frame's time, µs.
        snn: the SNN stream (``latest_at``, ``found``, ``position`` px).
        cnn_runs: the CNN runs in time order (``frame_t_us``, ``available_t_us``, ``found``,
            ``box`` as ``(x0, y0, x1, y1)`` px).
        fused: the fused stream's ``arrays()`` (``t_us``, ``found``, ``position``, and
            ``suspicion`` for the trace).
        truth_box: the target's true ``(x, y, w, h)`` px, when known and visible.
        suspicion_threshold: drawn on the trace when given.
        trace_us: span of the suspicion trace, µs (> 0).
        title: text for the legend strip's right end (e.g. the clip's name).

    Returns:
        BGR uint8 ``(H', W', 3)``, ``W' ≥`` :data:`MIN_VIDEO_WIDTH_PX`, both even.

    Raises:
        ValueError: when ``rgb`` is not ``(H, W, 3)`` uint8 or ``trace_us`` is not positive.
    """
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 (H, W, 3); got {rgb.dtype} {rgb.shape}")
    if not trace_us > 0:
        raise ValueError(f"trace_us must be > 0; got {trace_us!r}")
    h, w = rgb.shape[:2]
    scale = panel_scale(w)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)

    camera = _scaled(bgr, scale)
    done = [r for r in cnn_runs if r.available_t_us <= t_us]
    cnn_note = "no CNN result yet"
    if done:
        last = done[-1]
        age_ms = (t_us - int(last.frame_t_us)) / 1e3
        if last.found and last.box is not None:
            _box(camera, last.box, scale, CNN_BOX_BGR)
            cnn_note = f"CNN box of a frame {age_ms:.0f} ms old"
        else:
            cnn_note = f"CNN: no target in a frame {age_ms:.0f} ms old"

    ev_img = np.zeros((h, w, 3), np.uint8)
    ev = np.asarray(events)
    if ev.size:
        on = ev["p"] > 0
        ev_img[ev["y"][~on], ev["x"][~on]] = EVENT_OFF_BGR
        ev_img[ev["y"][on], ev["x"][on]] = EVENT_ON_BGR
    s3 = np.asarray(s3_xy, dtype=np.int64).reshape(-1, 2)
    ev_img = _scaled(ev_img, scale)
    if s3.size:
        # a few survivors are drawn as squares at least 3 px wide; many (a scene the filter
        # does not cancel) at their own size, blended so the events stay visible
        ph, pw = ev_img.shape[:2]
        mask = np.zeros((ph, pw), np.uint8)
        mask[np.clip(((s3[:, 1] + 0.5) * scale).astype(np.int64), 0, ph - 1),
             np.clip(((s3[:, 0] + 0.5) * scale).astype(np.int64), 0, pw - 1)] = 1
        sparse = len(np.unique(s3[:, 1] * w + s3[:, 0])) <= 0.01 * w * h
        k = max(3, int(np.ceil(scale)) | 1) if sparse else max(1, int(np.ceil(scale)))
        on = cv2.dilate(mask, np.ones((k, k), np.uint8)) > 0
        if sparse:
            ev_img[on] = S3_BGR
        else:
            ev_img[on] = (0.55 * np.asarray(S3_BGR) + 0.45 * ev_img[on]).astype(np.uint8)
    j = snn.latest_at(t_us)
    snn_found = j >= 0 and bool(snn.found[j])
    if snn_found:
        _point(ev_img, snn.position[j], scale, SNN_BGR, "circle")

    out = _scaled((bgr * 0.45).astype(np.uint8), scale)
    if truth_box is not None:
        x, y, bw, bh = (float(v) for v in truth_box)
        _box(out, (x, y, x + bw, y + bh), scale, TRUTH_BGR, 1)
    f = int(np.searchsorted(fused["t_us"], t_us, side="right") - 1)
    fused_found = f >= 0 and bool(fused["found"][f])
    if fused_found:
        _point(out, fused["position"][f], scale, FUSED_BGR, "cross")
    ph, pw = out.shape[:2]
    if "suspicion" in fused and f >= 0:
        lo = int(np.searchsorted(fused["t_us"], t_us - trace_us))
        trace = np.asarray(fused["suspicion"][lo:f + 1], dtype=np.float64)
        top = max(12.0, float(trace.max()) if trace.size else 0.0,
                  float(suspicion_threshold or 0) + 2)
        band = ph // 5
        base = ph - 6
        if suspicion_threshold is not None:
            yt = int(base - suspicion_threshold / top * band)
            for x0 in range(0, pw, 12):
                cv2.line(out, (x0, yt), (min(x0 + 6, pw - 1), yt), TRACE_BGR, 1)
        if trace.size > 1:
            xs = np.linspace(0, pw - 1, trace.size).astype(np.int32)
            ys = (base - trace / top * band).astype(np.int32)
            cv2.polylines(out, [np.stack([xs, ys], 1)], False, TRACE_BGR, 2)
        _text(out, f"suspicion {int(fused['suspicion'][f])}", (4, ph - band - 12),
              TRACE_BGR, 0.4)

    titles = (f"camera + CNN  {t_us / 1e6:6.2f} s", f"events + layer 3 ({len(s3)})  SNN "
              + ("found" if snn_found else "none"),
              "fused " + ("estimate" if fused_found else "(none)"))
    panels = []
    for img, head, note in ((camera, titles[0], cnn_note), (ev_img, titles[1], ""),
                            (out, titles[2], "")):
        bar = np.zeros((20, img.shape[1], 3), np.uint8)
        _text(bar, head, (4, 14))
        if note:
            _text(img, note, (4, img.shape[0] - 6), CNN_BOX_BGR, 0.4)
        panels.append(np.vstack([bar, img]))
    sep = np.full((panels[0].shape[0], 2, 3), 60, np.uint8)
    row = np.hstack([panels[0], sep, panels[1], sep, panels[2]])
    legend = legend_strip(row.shape[1])
    if title:
        tw = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)[0][0]
        _text(legend, title, (max(4, row.shape[1] - tw - 6), 17), size=0.4)
    frame = np.vstack([row, legend])
    hh, ww = frame.shape[:2]
    if ww < MIN_VIDEO_WIDTH_PX or hh % 2 or ww % 2:
        pad_w = max(MIN_VIDEO_WIDTH_PX, ww + ww % 2) - ww
        frame = cv2.copyMakeBorder(frame, 0, hh % 2, 0, pad_w, cv2.BORDER_CONSTANT, value=0)
    return frame


def recording_panels(recording: Any, result: Any, preset: Any, fps: float, *,
                     slow: bool = False, suspicion_threshold: int | None = None,
                     title: str = "") -> Iterator[np.ndarray]:
    """The panels (:func:`compose_panels`) of a :func:`~spikefuse.fusion.track.track_recording`
    result, frame by frame.

    The filter runs again over the recording with the same settings and inputs (and its layer
    maps kept), so each frame shows the events and layer-3 survivors of the epochs since the
    previous frame. At ``fps`` frames per second of video that is real time (the epochs of
    ``1/fps`` s per frame); ``slow`` shows one epoch per frame instead.

    Args:
        recording: the recording the result came from (with ``frames``).
        result: the :class:`~spikefuse.fusion.track.TrackResult`.
        preset: the :class:`~spikefuse.snn.defaults.FilterPreset` (or ``FilterConfig``) the
            result used.
        fps: frames per second of the video to write (> 0).
        slow: one epoch per frame.
        suspicion_threshold: drawn on the suspicion trace when given.
        title: shown at the legend's right end.

    Yields:
        BGR uint8 frames, all of one size.

    Raises:
        ValueError: on a recording without frames or a non-positive ``fps``.
    """
    from spikefuse.fusion.track import as_preset
    from spikefuse.snn.streaming import StreamingFilter, epoch_inputs

    if not (isinstance(fps, int | float) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a finite number > 0; got {fps!r}")
    if recording.frames is None:
        raise ValueError("the recording has no RGB frames to draw on")
    cfg = as_preset(preset).config
    streams = result.streams()
    snn, fused = streams["snn"], streams["fused"].arrays()
    runs = result.fused_timeline.cnn_runs
    frames = recording.frames
    t_frames = np.asarray(frames.t_us, dtype=np.int64)
    truth = recording.ground_truth
    last_us = int(result.snn.epoch_end_us[-1]) if result.snn.epoch_end_us.size else -1
    period_us = int(cfg.epoch_us) if slow else max(int(cfg.epoch_us), round(1e6 / fps))
    filt = StreamingFilter(cfg, return_maps=True)
    events: list[np.ndarray] = []
    survivors: list[np.ndarray] = []

    def frame(t: int) -> np.ndarray:
        i = max(int(np.searchsorted(t_frames, t, side="right")) - 1, 0)
        box = None
        if truth is not None:
            st = truth.at(t)
            if st.visible and st.box is not None and np.all(np.isfinite(st.box)):
                box = tuple(float(v) for v in st.box)
        return compose_panels(np.asarray(frames.values[i]), np.concatenate(events),
                              np.concatenate(survivors), t, snn, runs, fused, truth_box=box,
                              suspicion_threshold=suspicion_threshold, title=title)

    frame_end = t = None
    for ep, v_h, v_v, depth in epoch_inputs(recording, cfg.epoch_us):
        if ep.t_end_us > last_us:
            break
        filt.push(ep.events)
        out = filt.end_epoch(v_h, v_v, depth)
        if frame_end is None:
            frame_end = ep.t_start_us + period_us
        events.append(ep.events)
        ys, xs = np.nonzero(out.s3)
        survivors.append(np.stack([xs, ys], 1))
        t = int(ep.t_end_us)
        if t < frame_end:
            continue
        yield frame(t)
        events, survivors = [], []
        while frame_end <= t:
            frame_end += period_us
    if events:  # the last, shorter frame period
        yield frame(t)


__all__ = ["MIN_VIDEO_WIDTH_PX", "compose_panels", "draw_streams", "legend_strip",
           "panel_scale", "recording_panels"]
