"""The drone-videos layout: per-frame box labels (``labels/<video>.csv``) and ``index.csv``.

The layout (see ``data/drone-videos/README.md``)::

    drone-videos/
        index.csv              video, class, distance_bin, drone_type, labelled_frames,
                               video_frames, label_rows, width, height, fps
        videos/<video>.mp4     640×512, 30 fps
        labels/<video>.csv     frame, present, x, y, w, h

A label CSV has one row per decoded video frame, from frame 0 (decode order) up to
``labelled_frames − 1``; ``present`` is 1 when the labelled object is in the frame, and then
``x, y, w, h`` is its box in px with a 0-based top-left corner; the box cells are empty when it is
absent. Frames past ``labelled_frames`` have **no row**: they are not labelled (neither present
nor absent). :func:`read_drone_labels` therefore returns ground truth for the labelled rows only;
its last sample is the last labelled frame, and whatever a consumer does past
``labelled_until_us`` (see :class:`DroneLabels`) is outside the labels.

In ``index.csv``, ``labelled_frames`` is the number of rows of the label CSV, and equals
``min(label_rows, video_frames)``: ``label_rows`` counts the rows of the dataset's original
MATLAB ground-truth table, which for many videos holds one row more than the video has frames.

Frame ``i`` is at ``round(i·1e6/fps)`` µs (:func:`frame_times_us`), the time base of
:func:`spikefuse.events.video.video_to_recording`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from spikefuse.events.recording import GroundTruth

LABEL_COLUMNS = ("frame", "present", "x", "y", "w", "h")
"""The columns of a drone-videos label CSV, in order."""

INDEX_COLUMNS = (
    "video",
    "class",
    "distance_bin",
    "drone_type",
    "labelled_frames",
    "video_frames",
    "label_rows",
    "width",
    "height",
    "fps",
)
"""The columns of the drone-videos ``index.csv``."""

VIDEO_SUFFIX = ".mp4"


def frame_times_us(frames, fps: float) -> np.ndarray:
    """Timestamps of video frames: frame ``i`` is at ``round(i·1e6/fps)`` µs.

    Args:
        frames: 0-based frame indices (decode order), int array-like of shape ``(N,)``.
        fps: frames per second, > 0.

    Returns:
        int64 array of shape ``(N,)`` in µs (numpy rounding, half to even).

    Raises:
        ValueError: when ``fps`` is not a positive finite number.
    """
    fps = _check_fps(fps, "fps")
    frames = np.asarray(frames, dtype=np.int64)
    return np.round(frames * (1e6 / fps)).astype(np.int64)


def _check_fps(fps, where: str) -> float:
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: fps must be a number; got {fps!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{where}: fps must be positive and finite; got {fps!r}")
    return value


@dataclass(frozen=True, eq=False)
class DroneLabels:
    """The rows of one drone-videos label CSV, as arrays.

    Attributes:
        path: the CSV file.
        frame: frame indices, int64 ``(N,)``, ``0 … N−1`` (one row per labelled frame).
        present: object in the frame, bool ``(N,)``.
        box: ``(x, y, w, h)`` in px, top-left corner, float64 ``(N, 4)``; NaN where absent.
    """

    path: Path
    frame: np.ndarray
    present: np.ndarray
    box: np.ndarray

    def __len__(self) -> int:
        return int(self.frame.size)

    @property
    def labelled_frames(self) -> int:
        """Number of labelled frames (frames ``0 … labelled_frames − 1`` carry a label)."""
        return int(self.frame.size)

    def labelled_until_us(self, fps: float) -> int:
        """Time (µs) of the first frame that carries no label, ``round(N·1e6/fps)``."""
        return int(frame_times_us([self.labelled_frames], fps)[0])

    def to_ground_truth(
        self, fps: float, *, start_frame: int = 0, n_frames: int | None = None
    ) -> GroundTruth:
        """Ground truth for the labelled rows with ``start_frame ≤ frame < start_frame + n_frames``.

        Args:
            fps: video frame rate; frame ``i`` is at ``round(i·1e6/fps)`` µs.
            start_frame: first video frame to keep (0-based).
            n_frames: number of frames to keep from ``start_frame``; all when ``None``.

        Returns:
            A :class:`~spikefuse.events.recording.GroundTruth` with one sample per kept row:
            ``box`` as in the CSV, ``center`` = box centre, ``visible`` = ``present``,
            ``distance_m`` NaN (the dataset gives only a distance bin). Unlabelled frames (past
            the last row) get no sample.

        Raises:
            ValueError: when no labelled row falls in the range.
        """
        keep = _frame_range_mask(self.frame, start_frame, n_frames)
        if not np.any(keep):
            raise ValueError(
                f"{self.path}: no labelled frame in [{start_frame}, "
                f"{'end' if n_frames is None else start_frame + n_frames}) "
                f"(the file labels frames 0 … {self.labelled_frames - 1})"
            )
        return GroundTruth.from_boxes(
            frame_times_us(self.frame[keep], fps), self.box[keep], self.present[keep],
            labelled_until_us=self.labelled_until_us(fps),
        )


def _frame_range_mask(frame: np.ndarray, start_frame: int, n_frames: int | None) -> np.ndarray:
    if int(start_frame) != start_frame or start_frame < 0:
        raise ValueError(f"start_frame must be a non-negative integer; got {start_frame!r}")
    keep = frame >= start_frame
    if n_frames is not None:
        if int(n_frames) != n_frames or n_frames < 0:
            raise ValueError(f"n_frames must be a non-negative integer; got {n_frames!r}")
        keep &= frame < start_frame + n_frames
    return keep


def read_drone_label_table(csv_path: str | Path) -> DroneLabels:
    """Reads and checks a drone-videos label CSV (``frame, present, x, y, w, h``).

    Args:
        csv_path: the CSV file.

    Returns:
        The rows as :class:`DroneLabels`.

    Raises:
        ValueError: naming the file and line, when the file is missing, the header differs from
            :data:`LABEL_COLUMNS`, a row has the wrong number of cells, ``frame`` is not the row's
            0-based index (rows must be one per frame, in order), ``present`` is not 0/1, a
            present row lacks a finite box with ``w, h > 0``, or an absent row has box values.
    """
    path = Path(csv_path)
    if not path.is_file():
        raise ValueError(f"no such label file: {path}")
    frames: list[int] = []
    present: list[bool] = []
    boxes: list[tuple[float, float, float, float]] = []
    nan4 = (math.nan,) * 4
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(c.strip() for c in header) != LABEL_COLUMNS:
            raise ValueError(
                f"{path}, line 1: header must be {','.join(LABEL_COLUMNS)}; got "
                f"{None if header is None else ','.join(header)!r}"
            )
        for row in reader:
            line = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue
            where = f"{path}, line {line}"
            if len(row) != len(LABEL_COLUMNS):
                raise ValueError(f"{where}: expected {len(LABEL_COLUMNS)} cells; got {len(row)}")
            cells = [c.strip() for c in row]
            frame = _parse_int(cells[0], "frame", where)
            if frame != len(frames):
                raise ValueError(
                    f"{where}: frame {frame} where frame {len(frames)} was expected (one row per "
                    "decoded frame, from 0, in order)"
                )
            flag = _parse_int(cells[1], "present", where)
            if flag not in (0, 1):
                raise ValueError(f"{where}: present must be 0 or 1; got {cells[1]!r}")
            if flag:
                box = tuple(
                    _parse_float(c, n, where) for c, n in zip(cells[2:], "xywh", strict=True)
                )
                if not all(math.isfinite(v) for v in box):
                    raise ValueError(f"{where}: box {cells[2:]} is not finite")
                if box[2] <= 0 or box[3] <= 0:
                    raise ValueError(f"{where}: box width and height must be > 0; got {cells[2:]}")
            else:
                if any(cells[2:]):
                    raise ValueError(
                        f"{where}: present is 0 but the box cells hold {cells[2:]}; they must be "
                        "empty when the object is absent"
                    )
                box = nan4
            frames.append(frame)
            present.append(bool(flag))
            boxes.append(box)
    if not frames:
        raise ValueError(f"{path}: the label file holds a header but no rows")
    return DroneLabels(
        path=path,
        frame=np.asarray(frames, dtype=np.int64),
        present=np.asarray(present, dtype=bool),
        box=np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
    )


def read_drone_labels(
    csv_path: str | Path, fps: float, *, n_frames: int | None = None, start_frame: int = 0
) -> GroundTruth:
    """Reads a drone-videos label CSV as ground truth.

    Frame ``i`` becomes a sample at ``round(i·1e6/fps)`` µs with ``box = (x, y, w, h)`` (px,
    0-based top-left corner), ``center`` the box centre, ``visible = present``; absent frames
    have ``visible=False`` and NaN box and centre. Frames past the last row (past
    ``labelled_frames``) are not labelled and get **no** sample: the ground truth ends at the last
    labelled frame, and its ``labelled_until_us`` is ``round(labelled_frames·1e6/fps)`` µs
    (:meth:`DroneLabels.labelled_until_us`): past it, ``GroundTruth.is_labelled`` is false.

    Args:
        csv_path: the label CSV.
        fps: the video's frame rate (frames/s).
        n_frames: keep only frames ``< start_frame + n_frames`` (e.g. the frames decoded);
            all when ``None``.
        start_frame: keep only frames ``≥ start_frame``.

    Returns:
        The :class:`~spikefuse.events.recording.GroundTruth`, one sample per kept labelled frame.

    Raises:
        ValueError: for a missing or malformed file (naming file and line), ``fps ≤ 0``, or when
            no labelled frame falls in the range.
    """
    fps = _check_fps(fps, str(csv_path))
    return read_drone_label_table(csv_path).to_ground_truth(
        fps, start_frame=start_frame, n_frames=n_frames
    )


def _parse_int(cell: str, name: str, where: str) -> int:
    try:
        return int(cell)
    except ValueError:
        raise ValueError(f"{where}: {name} must be an integer; got {cell!r}") from None


def _parse_float(cell: str, name: str, where: str) -> float:
    try:
        return float(cell)
    except ValueError:
        raise ValueError(f"{where}: {name} must be a number; got {cell!r}") from None


TRACK_LABEL_COLUMNS = ("t_us", "x", "y", "w", "h")
"""The columns of a recording's label CSV (:func:`read_track_labels`); ``w, h`` optional."""


def read_track_labels(csv_path: str | Path) -> GroundTruth:
    """Ground truth for any recording from a CSV of ``t_us, x, y[, w, h]``.

    One row per labelled instant, times non-decreasing (µs, the recording's clock); ``x, y``
    is the target's centre in px, ``w, h`` its box size in px (0 when the columns are absent);
    empty ``x`` and ``y`` mean the target is not in view. The labels hold from their first row
    up to the last one (``labelled_until_us`` is one µs past it), sampled and held between rows.

    Args:
        csv_path: the CSV file (a header row naming the columns).

    Returns:
        The :class:`~spikefuse.events.recording.GroundTruth`.

    Raises:
        ValueError: naming the file and line, on a missing file or column, a malformed number,
            decreasing times, or no row.
    """
    path = Path(csv_path)
    if not path.is_file():
        raise ValueError(f"no such label file: {path}")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        cols = [c.strip() for c in (reader.fieldnames or [])]
        if cols[:3] != list(TRACK_LABEL_COLUMNS[:3]) or cols[3:] not in ([], ["w", "h"]):
            raise ValueError(f"{path}: expected the columns t_us, x, y[, w, h]; got "
                             f"{', '.join(cols) or 'none'}")
        t, box, visible = [], [], []
        for k, row in enumerate(reader, start=2):
            where = f"{path}, line {k}"
            row = {key.strip(): (v or "").strip() for key, v in row.items() if key}
            t.append(_parse_int(row["t_us"], "t_us", where))
            if row["x"] == "" and row["y"] == "":
                box.append((math.nan,) * 4)
                visible.append(False)
                continue
            x, y = _parse_float(row["x"], "x", where), _parse_float(row["y"], "y", where)
            w = _parse_float(row.get("w") or "0", "w", where)
            h = _parse_float(row.get("h") or "0", "h", where)
            if not all(math.isfinite(v) for v in (x, y, w, h)) or w < 0 or h < 0:
                raise ValueError(f"{where}: x, y must be finite and w, h finite and ≥ 0")
            box.append((x - w / 2, y - h / 2, w, h))
            visible.append(True)
    if not t:
        raise ValueError(f"{path}: no label row")
    t_us = np.asarray(t, dtype=np.int64)
    if np.any(np.diff(t_us) < 0):
        i = int(np.flatnonzero(np.diff(t_us) < 0)[0])
        raise ValueError(f"{path}, line {i + 3}: t_us decreases ({t_us[i]} → {t_us[i + 1]})")
    return GroundTruth.from_boxes(t_us, np.asarray(box), np.asarray(visible),
                                  labelled_until_us=int(t_us[-1]) + 1)


@dataclass(frozen=True)
class DroneVideoInfo:
    """One row of the drone-videos ``index.csv``.

    Attributes:
        video: the video's name without suffix, e.g. ``"V_DRONE_001"``.
        object_class: the ``class`` column: ``"drone"``, ``"airplane"``, ``"bird"`` or
            ``"helicopter"`` (the labelled object's class).
        distance_bin: ``"close"``, ``"medium"`` or ``"distant"``.
        drone_type: the drone model(s) (or, for some distractors, a source credit); ``None``
            when the cell is empty.
        labelled_frames: number of labelled frames (rows of the label CSV).
        video_frames: number of decoded video frames.
        label_rows: rows of the dataset's original ground-truth table (see the module notes).
        width, height: frame size in px.
        fps: frame rate (frames/s).
    """

    video: str
    object_class: str
    distance_bin: str
    drone_type: str | None
    labelled_frames: int
    video_frames: int
    label_rows: int
    width: int
    height: int
    fps: float

    @property
    def is_drone(self) -> bool:
        """Whether the labelled object is a drone."""
        return self.object_class == "drone"

    @property
    def duration_s(self) -> float:
        """Video duration in s (``video_frames / fps``)."""
        return self.video_frames / self.fps


def read_drone_index(index_csv: str | Path) -> list[DroneVideoInfo]:
    """Reads the drone-videos ``index.csv``.

    Args:
        index_csv: the index file.

    Returns:
        One :class:`DroneVideoInfo` per row, in file order.

    Raises:
        ValueError: naming the file and line, when the file is missing, a column of
            :data:`INDEX_COLUMNS` is missing, a count is not a non-negative integer, the size is
            not positive, ``fps`` is not positive, ``labelled_frames > video_frames``, a name is
            empty or repeated.
    """
    path = Path(index_csv)
    if not path.is_file():
        raise ValueError(f"no such index file: {path}")
    out: list[DroneVideoInfo] = []
    seen: set[str] = set()
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        fields = [f.strip() for f in (reader.fieldnames or [])]
        missing = [c for c in INDEX_COLUMNS if c not in fields]
        if missing:
            raise ValueError(f"{path}, line 1: missing column(s) {missing}; found {fields}")
        reader.fieldnames = fields
        for row in reader:
            where = f"{path}, line {reader.line_num}"
            if None in row or any(row.get(c) is None for c in INDEX_COLUMNS):
                raise ValueError(f"{where}: expected {len(fields)} cells")
            cells = {k: row[k].strip() for k in INDEX_COLUMNS}
            if not any(cells.values()):
                continue
            ints = {}
            for name in ("labelled_frames", "video_frames", "label_rows", "width", "height"):
                ints[name] = _parse_int(cells[name], name, where)
                if ints[name] < 0:
                    raise ValueError(f"{where}: {name} must be ≥ 0; got {ints[name]}")
            if ints["width"] <= 0 or ints["height"] <= 0:
                raise ValueError(f"{where}: width and height must be > 0")
            fps = _parse_float(cells["fps"], "fps", where)
            if not (math.isfinite(fps) and fps > 0):
                raise ValueError(f"{where}: fps must be positive; got {cells['fps']!r}")
            if ints["labelled_frames"] > ints["video_frames"]:
                raise ValueError(
                    f"{where}: labelled_frames {ints['labelled_frames']} > video_frames "
                    f"{ints['video_frames']}"
                )
            for name in ("video", "class", "distance_bin"):
                if not cells[name]:
                    raise ValueError(f"{where}: {name} is empty")
            if cells["video"] in seen:
                raise ValueError(f"{where}: video {cells['video']!r} is listed twice")
            seen.add(cells["video"])
            out.append(
                DroneVideoInfo(
                    video=cells["video"],
                    object_class=cells["class"],
                    distance_bin=cells["distance_bin"],
                    drone_type=cells["drone_type"] or None,
                    fps=fps,
                    **ints,
                )
            )
    return out


class DroneVideoPaths(NamedTuple):
    """Where one video of the layout and its labels are."""

    video: Path
    labels: Path


def drone_video_paths(
    root: str | Path, entry: DroneVideoInfo | str, *, check: bool = True
) -> DroneVideoPaths:
    """Finds a video and its label CSV in the drone-videos layout.

    Args:
        root: the ``drone-videos`` folder (holding ``index.csv``, ``videos/``, ``labels/``).
        entry: an index entry or a video name (``"V_DRONE_001"``, suffix optional).
        check: raise when either file is missing.

    Returns:
        ``(video, labels)``: ``root/videos/<name>.mp4`` and ``root/labels/<name>.csv``.

    Raises:
        ValueError: when ``check`` and a file is missing.
    """
    root = Path(root)
    name = entry.video if isinstance(entry, DroneVideoInfo) else Path(str(entry)).stem
    paths = DroneVideoPaths(
        root / "videos" / f"{name}{VIDEO_SUFFIX}", root / "labels" / f"{name}.csv"
    )
    if check:
        for kind, p in zip(("video", "label file"), paths, strict=True):
            if not p.is_file():
                raise ValueError(f"{kind} for {name!r} not found: {p}")
    return paths


def find_label_csv(video_path: str | Path) -> Path | None:
    """The label CSV of a video in the drone-videos layout, if there is one.

    A video ``<root>/videos/<stem>.<ext>`` is labelled by ``<root>/labels/<stem>.csv``.

    Args:
        video_path: the video file.

    Returns:
        The CSV path when the video sits in a ``videos/`` folder and the CSV exists; else ``None``.
    """
    video_path = Path(video_path)
    if video_path.parent.name != "videos":
        return None
    candidate = video_path.parent.parent / "labels" / f"{video_path.stem}.csv"
    return candidate if candidate.is_file() else None
