"""Ordinary videos (mp4/avi/mov/mkv via OpenCV) as frames and as emulated events.

- :class:`VideoFrames` — a lazy, read-only array of a video's frames, RGB ``uint8``
  ``(N, H, W, 3)``, decoded on demand with OpenCV (sequential reads are cached, far jumps seek).
- :func:`iter_video_frames` / :func:`iter_video_events` — decode a video once, in order, and (for
  the latter) run an emulator over it frame by frame.
- :func:`video_to_recording` — a :class:`~spikefuse.events.recording.Recording` of a video:
  events emulated from its frames (:mod:`spikefuse.events.emulate`), the frames kept lazily for
  the detector, and the drone-videos labels as ground truth.

Time base: video frame ``i`` (0-based, decode order, counted from the start of the file even
when reading starts later) is at ``round(i·1e6/fps)`` µs, ``fps`` as the container reports it.

OpenCV fails silently on unreadable files (a capture that reads no frame); every function here
checks and raises :class:`ValueError` instead.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections import OrderedDict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from spikefuse.events.emulate import (
    DvsConfig,
    DvsEmulator,
    FrameDifferenceConfig,
    FrameDifferencer,
)
from spikefuse.events.labels import find_label_csv, frame_times_us, read_drone_label_table
from spikefuse.events.recording import Recording
from spikefuse.events.series import SampleHoldSeries
from spikefuse.events.types import empty_events

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
MODES = ("dvs", "diff")

_SEEK_AHEAD = 48
"""Reading forward up to this many frames is preferred to a seek."""


class VideoInfo(NamedTuple):
    """What the container says about a video.

    Attributes:
        width, height: frame size in px.
        fps: frames per second (> 0).
        frame_count: the container's frame count (may differ from the frames that decode).
    """

    width: int
    height: int
    fps: float
    frame_count: int


def _check_path(path) -> Path:
    path = Path(path)
    if not path.exists():
        raise ValueError(f"no such video file: {path}")
    if not path.is_file():
        raise ValueError(f"{path} is not a file")
    return path


def _open_capture(path: Path) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise ValueError(f"OpenCV cannot open {path} as a video (unreadable or corrupt)")
    return cap


def _info(cap: cv2.VideoCapture, path: Path) -> VideoInfo:
    width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"{path}: the video reports fps={fps}; it must be > 0")
    if width <= 0 or height <= 0:
        raise ValueError(f"{path}: the video reports a frame size of {width}×{height}")
    return VideoInfo(width, height, fps, max(count, 0))


def probe_video(path: str | Path) -> VideoInfo:
    """Size, frame rate and container frame count of a video, checking that it decodes.

    Args:
        path: the video file.

    Returns:
        The :class:`VideoInfo`.

    Raises:
        ValueError: when the file is missing, OpenCV cannot open it or decode its first frame,
            or it reports ``fps ≤ 0``.
    """
    path = _check_path(path)
    cap = _open_capture(path)
    try:
        info = _info(cap, path)
        ok, _ = cap.read()
        if not ok:
            raise ValueError(f"{path}: OpenCV decodes no frame from it (unreadable or empty)")
        return info
    finally:
        cap.release()


def _check_start(start_frame, max_frames) -> tuple[int, int | None]:
    if isinstance(start_frame, bool) or int(start_frame) != start_frame or start_frame < 0:
        raise ValueError(f"start_frame must be an integer ≥ 0; got {start_frame!r}")
    if max_frames is not None and (
        isinstance(max_frames, bool) or int(max_frames) != max_frames or max_frames < 1
    ):
        raise ValueError(f"max_frames must be an integer ≥ 1 or None; got {max_frames!r}")
    return int(start_frame), None if max_frames is None else int(max_frames)


def _bgr_to_rgb(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
    if frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)


def iter_video_frames(
    path: str | Path, *, start_frame: int = 0, max_frames: int | None = None
) -> Iterator[tuple[int, np.ndarray]]:
    """Decodes a video in order.

    Args:
        path: the video file.
        start_frame: first frame to yield (0-based; the frames before it are decoded and
            dropped, which is exact where seeking may not be).
        max_frames: at most this many frames; all to the end when ``None``.

    Yields:
        ``(index, frame)``: the frame's 0-based index in the video and the frame, RGB
        ``uint8`` ``(H, W, 3)``.

    Raises:
        ValueError: when the file is missing or unreadable, or ``fps ≤ 0`` (at the first
            ``next``).
    """
    path = _check_path(path)
    start_frame, max_frames = _check_start(start_frame, max_frames)
    cap = _open_capture(path)
    try:
        _info(cap, path)
        for _ in range(start_frame):  # decode and discard: exact where seeking may not be
            if not cap.grab():
                return
        i = start_frame
        while max_frames is None or i - start_frame < max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            yield i, _bgr_to_rgb(frame)
            i += 1
    finally:
        cap.release()


class VideoFrames:
    """A video's frames as a lazy, read-only array: RGB ``uint8``, shape ``(N, H, W, 3)``.

    Indexing with an int (negative counts from the end) decodes one frame and returns a fresh
    ``(H, W, 3)`` array; slices and int arrays return stacked copies. Reading in order is cheap
    (the capture stays open and the last ``cache_size`` frames are cached); a jump backwards or
    far ahead seeks (``CAP_PROP_POS_FRAMES``, frame-exact with OpenCV's FFmpeg backend on the
    project's mp4 and FFV1 files; tests compare it with sequential decoding). The object
    pickles without its open capture, so it can cross to data-loader workers. Index ``i`` is
    video frame ``start_frame + i``.

    Args:
        path: the video file.
        start_frame: the video frame that becomes index 0.
        n_frames: number of frames; when ``None`` they are counted by decoding the video once
            from ``start_frame`` to the end (the container's count is not trusted).
        cache_size: frames kept in the cache (≥ 1).

    Attributes:
        path, start_frame, fps, width, height: as given or as the container says.
        shape: ``(N, H, W, 3)``; ``dtype`` ``uint8``; ``ndim`` 4.

    Raises:
        ValueError: when the file is missing or unreadable, ``fps ≤ 0``, or no frame decodes at
            ``start_frame`` or later.
    """

    dtype = np.dtype(np.uint8)
    ndim = 4

    def __init__(
        self,
        path: str | Path,
        *,
        start_frame: int = 0,
        n_frames: int | None = None,
        cache_size: int = 8,
    ):
        self.path = _check_path(path)
        self.start_frame, _ = _check_start(start_frame, None)
        if int(cache_size) < 1:
            raise ValueError(f"cache_size must be ≥ 1; got {cache_size!r}")
        self.cache_size = int(cache_size)
        cap = _open_capture(self.path)
        try:
            info = _info(cap, self.path)
            if n_frames is None:
                n_frames = -self.start_frame
                while cap.grab():
                    n_frames += 1
                n_frames = max(n_frames, 0)
        finally:
            cap.release()
        if isinstance(n_frames, bool) or int(n_frames) != n_frames or n_frames < 0:
            raise ValueError(f"n_frames must be an integer ≥ 0; got {n_frames!r}")
        if n_frames == 0:
            raise ValueError(
                f"{self.path}: OpenCV decodes no frame at or after frame {self.start_frame} "
                "(unreadable, empty, or start_frame past the end)"
            )
        self.width, self.height, self.fps = info.width, info.height, info.fps
        self._n = int(n_frames)
        self._cap: cv2.VideoCapture | None = None
        self._next = -1  # video index the open capture reads next
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (self._n, self.height, self.width, 3)

    def __len__(self) -> int:
        return self._n

    @property
    def t_us(self) -> np.ndarray:
        """Each frame's time, ``round((start_frame + i)·1e6/fps)`` µs, int64 ``(N,)``."""
        return frame_times_us(np.arange(self.start_frame, self.start_frame + self._n), self.fps)

    def __repr__(self) -> str:
        return (
            f"VideoFrames({str(self.path)!r}, start_frame={self.start_frame}, "
            f"n_frames={self._n}, shape={self.shape})"
        )

    def __getitem__(self, key):
        if isinstance(key, int | np.integer) and not isinstance(key, bool):
            return self._frame(self._index(int(key))).copy()
        if isinstance(key, slice):
            idx = range(*key.indices(self._n))
        elif isinstance(key, tuple):
            raise ValueError("VideoFrames takes one index (int, slice or int array)")
        else:
            arr = np.asarray(key)
            if arr.dtype == bool:
                if arr.shape != (self._n,):
                    raise ValueError(f"a boolean index must have shape ({self._n},)")
                idx = np.flatnonzero(arr)
            elif arr.dtype.kind in "iu" and arr.ndim <= 1:
                idx = np.atleast_1d(arr)
            else:
                raise ValueError(f"VideoFrames cannot be indexed with {key!r}")
            idx = [self._index(int(i)) for i in idx]
        out = np.empty((len(idx), self.height, self.width, 3), dtype=np.uint8)
        for k, i in enumerate(idx):
            out[k] = self._frame(i)
        return out

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(self._n):
            yield self[i]

    def __array__(self, dtype=None, copy=None):
        arr = self[:]
        return arr if dtype is None else arr.astype(dtype)

    def _index(self, i: int) -> int:
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(f"frame {i} out of range for {self._n} frames")
        return i

    def _frame(self, i: int) -> np.ndarray:
        """The cached or freshly decoded frame ``i`` (not a copy)."""
        cached = self._cache.get(i)
        if cached is not None:
            self._cache.move_to_end(i)
            return cached
        v = self.start_frame + i
        if self._cap is None:
            self._cap = _open_capture(self.path)
            self._next = 0
        if not (self._next <= v <= self._next + _SEEK_AHEAD):
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, v)
            self._next = v
        while self._next < v:
            if not self._cap.grab():
                raise ValueError(f"{self.path}: cannot decode frame {self._next}")
            self._next += 1
        ok, frame = self._cap.read()
        if not ok:
            self._next = -(10**9)  # force a fresh seek next time
            raise ValueError(f"{self.path}: cannot decode frame {v}")
        self._next = v + 1
        rgb = _bgr_to_rgb(frame)
        rgb.setflags(write=False)
        self._cache[i] = rgb
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return rgb

    def close(self) -> None:
        """Releases the open capture (it reopens on the next read)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._cache.clear()

    def __enter__(self) -> VideoFrames:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_cap"] = None
        state["_next"] = -1
        state["_cache"] = OrderedDict()
        return state


def make_emulator(mode: str, config, sensor_size) -> DvsEmulator | FrameDifferencer:
    """The emulator for ``mode``: ``"dvs"`` (:class:`DvsEmulator`) or ``"diff"``
    (:class:`FrameDifferencer`), with ``config`` (the mode's default when ``None``).

    Raises:
        ValueError: for an unknown mode or a config of the other mode's type.
    """
    if mode == "dvs":
        if config is not None and not isinstance(config, DvsConfig):
            raise ValueError(f"mode='dvs' takes a DvsConfig; got {type(config).__name__}")
        return DvsEmulator(config, sensor_size)
    if mode == "diff":
        if config is not None and not isinstance(config, FrameDifferenceConfig):
            raise ValueError(
                f"mode='diff' takes a FrameDifferenceConfig; got {type(config).__name__}"
            )
        return FrameDifferencer(config, sensor_size)
    raise ValueError(f"mode must be one of {MODES}; got {mode!r}")


def iter_video_events(
    path: str | Path,
    emulator: DvsEmulator | FrameDifferencer,
    *,
    start_frame: int = 0,
    max_frames: int | None = None,
) -> Iterator[tuple[int, int, np.ndarray]]:
    """Runs an emulator over a video, frame by frame, in bounded memory.

    Args:
        path: the video file.
        emulator: a :class:`DvsEmulator` or :class:`FrameDifferencer` sized like the video;
            the first frame resets it.
        start_frame: first video frame (0-based).
        max_frames: at most this many frames.

    Yields:
        ``(index, t_us, events)`` per decoded frame: its video index, its time
        ``round(index·1e6/fps)`` µs, and the events between the previous frame and it (none
        for the first).

    Raises:
        ValueError: as :func:`iter_video_frames`; when the emulator's sensor size differs from
            the video's.
    """
    path = _check_path(path)
    info = probe_video(path)
    if tuple(emulator.sensor_size) != (info.width, info.height):
        raise ValueError(
            f"emulator sensor {emulator.sensor_size} differs from the video size "
            f"{(info.width, info.height)} of {path}"
        )
    first = True
    for i, rgb in iter_video_frames(path, start_frame=start_frame, max_frames=max_frames):
        t = int(frame_times_us([i], info.fps)[0])
        if first:
            emulator.reset(rgb, t)
            first = False
            yield i, t, empty_events()
        else:
            yield i, t, emulator.step(rgb, t)


def video_to_recording(
    path: str | Path,
    *,
    mode: str = "dvs",
    config: DvsConfig | FrameDifferenceConfig | None = None,
    labels: str | Path | None = "auto",
    max_frames: int | None = None,
    start_frame: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> Recording:
    """Turns a video into a :class:`~spikefuse.events.recording.Recording`.

    The frames are decoded once, in order, and fed to the emulator; the events are kept in
    memory (a 10 s 640×512 clip gives some 10⁶–10⁷ events, 13 bytes each; for long videos use
    :func:`iter_video_events`). The frames stay on disk behind a lazy :class:`VideoFrames`
    (``Recording.frames.values``), at ``round(i·1e6/fps)`` µs for video frame ``i``. Events
    come after the first frame read: none before ``round(start_frame·1e6/fps)`` µs.

    Args:
        path: the video file (``.mp4``, ``.avi``, ``.mov``, ``.mkv`` or anything OpenCV reads).
        mode: ``"dvs"`` — DVS emulation with log-intensity interpolation between frames
            (:class:`~spikefuse.events.emulate.DvsEmulator`); ``"diff"`` — thresholded
            differences of consecutive frames, the paper's real-drone mode
            (:class:`~spikefuse.events.emulate.FrameDifferencer`).
        config: the mode's settings (:class:`~spikefuse.events.emulate.DvsConfig` or
            :class:`~spikefuse.events.emulate.FrameDifferenceConfig`); defaults when ``None``.
        labels: ground truth: ``None`` for none; ``"auto"`` (default) for
            ``<root>/labels/<stem>.csv`` when the video sits in ``<root>/videos/`` (the
            drone-videos layout; none when there is no such file); or the path of a
            drone-videos label CSV. Only labelled frames within the frames read become
            ground-truth samples (see :func:`~spikefuse.events.labels.read_drone_labels`);
            when none falls in range the recording has no ground truth.
        max_frames: read at most this many frames.
        progress: called as ``progress(frames done, frames expected)`` after each frame is
            emulated, and once more with both equal at the end (the expected count is the
            container's, capped by ``max_frames``; it may be off by a few).
        start_frame: first video frame to read (0-based).

    Returns:
        The recording: ``sensor_size`` = the video's ``(W, H)``, ``frames`` a
        :class:`~spikefuse.events.series.SampleHoldSeries` over :class:`VideoFrames`,
        ``ground_truth`` from the labels, ``provenance`` with the source, mode, settings, fps,
        frame range and labels. Close it (or use ``with``) to release the video.

    Raises:
        ValueError: for a missing file, a file OpenCV cannot read or that decodes no frame
            (at ``start_frame`` or later), ``fps ≤ 0``, an unknown mode, a config of the
            wrong type, a missing or malformed label file.
    """
    path = _check_path(path)
    start_frame, max_frames = _check_start(start_frame, max_frames)
    info = probe_video(path)
    sensor_size = (info.width, info.height)
    emulator = make_emulator(mode, config, sensor_size)
    label_path = None
    if isinstance(labels, str) and labels == "auto":
        label_path = find_label_csv(path)
    elif labels is not None:
        label_path = Path(labels)
        if not label_path.is_file():
            raise ValueError(f"label file not found: {label_path}")
    table = None if label_path is None else read_drone_label_table(label_path)

    chunks: list[np.ndarray] = []
    n_frames = 0
    expected = max(0, info.frame_count - start_frame)
    if max_frames is not None:
        expected = min(expected, max_frames)
    for _, _, events in iter_video_events(
        path, emulator, start_frame=start_frame, max_frames=max_frames
    ):
        n_frames += 1
        if events.size:
            chunks.append(events)
        if progress is not None:
            progress(n_frames, max(expected, n_frames))
    if progress is not None:
        progress(n_frames, n_frames)
    if n_frames == 0:
        raise ValueError(
            f"{path}: OpenCV decodes no frame at or after frame {start_frame} (unreadable, "
            "empty, or start_frame past the end)"
        )
    events = np.concatenate(chunks) if chunks else empty_events()
    frames = VideoFrames(path, start_frame=start_frame, n_frames=n_frames)
    frame_series = SampleHoldSeries(frames.t_us, frames, name="frames")

    provenance = {
        "source": str(path),
        "generator": "spikefuse.events.video.video_to_recording",
        "mode": mode,
        "emulator_config": json.dumps(dataclasses.asdict(emulator.config), sort_keys=True),
        "fps": repr(info.fps),
        "start_frame": str(start_frame),
        "n_frames": str(n_frames),
        "video_size": f"{info.width}x{info.height}",
        "events_in_memory": "true",
    }
    if mode == "dvs":
        cfg = emulator.config
        provenance["thresholds"] = (
            f"on={cfg.on_threshold} off={cfg.off_threshold} sigma={cfg.threshold_sigma} (log)"
        )
    else:
        provenance["thresholds"] = f"{emulator.config.threshold} (grey levels, 0-255)"
    ground_truth = None
    if table is not None:
        provenance["labels"] = str(label_path)
        provenance["labelled_frames"] = str(table.labelled_frames)
        provenance["labelled_until_us"] = str(table.labelled_until_us(info.fps))
        try:
            ground_truth = table.to_ground_truth(
                info.fps, start_frame=start_frame, n_frames=n_frames
            )
        except ValueError:
            provenance["labels_note"] = "no labelled frame among the frames read"
    return Recording(
        events,
        sensor_size,
        frames=frame_series,
        ground_truth=ground_truth,
        provenance=provenance,
        closer=frames.close,
    )
