"""Opening any supported recording: one table of readers, chosen from the path.

Each reader module imports the recording types from :mod:`spikefuse.events.recording`; this
module names them in :data:`READERS` and imports the one a path needs when it is opened (their
libraries — h5py, dv-processing, OpenCV, rosbags, faery — load only then).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from spikefuse.events.recording import Recording


def _is_rosbag2_folder(path: Path) -> bool:
    return (path / "metadata.yaml").is_file()


def _is_rpg_folder(path: Path) -> bool:
    return (path / "events.txt").exists() or (path / "events.zip").exists()


@dataclass(frozen=True)
class Reader:
    """One input format.

    Attributes:
        name: what the format is, for messages (e.g. ``"AEDAT4"``).
        function: ``"module:function"`` that opens it: ``function(path, **kwargs) ->
            Recording``.
        suffixes: file suffixes it reads (lower case, with the dot).
        folder: for a format stored as a folder, the test a folder must pass.
        file_names: exact file names it reads (the reader gets the file's folder).
    """

    name: str
    function: str
    suffixes: tuple[str, ...] = ()
    folder: Callable[[Path], bool] | None = None
    file_names: tuple[str, ...] = ()

    def load(self) -> Callable[..., Recording]:
        """The reader function (its module imported now)."""
        module, name = self.function.split(":")
        return getattr(importlib.import_module(module), name)


READERS: tuple[Reader, ...] = (
    Reader("HDF5 (the project's, DSEC-style)", "spikefuse.events.hdf5:read_hdf5",
           (".h5", ".hdf5")),
    Reader("AEDAT4", "spikefuse.events.aedat:read_aedat4", (".aedat4",)),
    Reader("NumPy event array", "spikefuse.events.numpy_io:read_numpy", (".npy", ".npz")),
    Reader("video (events emulated from its frames)", "spikefuse.events.video:video_to_recording",
           (".mp4", ".avi", ".mov", ".mkv")),
    Reader("ROS bag", "spikefuse.events.rosbag:read_rosbag", (".bag", ".db3", ".mcap"),
           folder=_is_rosbag2_folder),
    Reader("Prophesee RAW / DAT", "spikefuse.events.prophesee:read_prophesee",
           (".raw", ".dat")),
    Reader("RPG event-camera dataset", "spikefuse.events.rpg:read_rpg", folder=_is_rpg_folder,
           file_names=("events.txt",)),
)
"""The formats :func:`open_recording` reads, in the order folders are tested."""


def find_reader(path: str | Path) -> tuple[Reader, Path]:
    """The reader for ``path`` and the path to give it.

    Args:
        path: a file or folder.

    Returns:
        ``(reader, path)`` — the path is the folder for a format named by a file inside it
        (an RPG ``events.txt``).

    Raises:
        ValueError: when the path is missing or of no supported kind (naming the kinds).
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"no such file or folder: {path}")
    if path.is_dir():
        for reader in READERS:
            if reader.folder is not None and reader.folder(path):
                return reader, path
        raise ValueError(f"{path} is a folder without events.txt (an RPG folder) or "
                         "metadata.yaml (a ROS 2 bag)")
    suffix = path.suffix.lower()
    for reader in READERS:
        if suffix in reader.suffixes:
            return reader, path
        if path.name in reader.file_names:
            return reader, path.parent
    known = ", ".join(s for r in READERS for s in r.suffixes)
    raise ValueError(f"unknown recording type {suffix!r} for {path}; expected one of {known}, "
                     "a ROS 2 bag folder or an RPG folder with events.txt")


def open_recording(path: str | Path, **kwargs) -> Recording:
    """Opens any supported recording, choosing the reader from the path (:data:`READERS`).

    Supported: the project's HDF5 format and DSEC-style HDF5 (``.h5``/``.hdf5``), AEDAT4
    (``.aedat4``), ``.npy``/``.npz`` structured event arrays, videos
    (``.mp4``/``.avi``/``.mov``/``.mkv``, turned into events), ROS 1 and ROS 2 bags
    (``.bag``, ``.db3``, ``.mcap`` or a ROS 2 bag folder), Prophesee RAW and DAT files, and an
    RPG event-camera-dataset folder (``events.txt``).

    Args:
        path: file or folder.
        **kwargs: reader options (see each reader).

    Returns:
        The :class:`~spikefuse.events.recording.Recording`; close it (or use ``with``) when it
        is file-backed.

    Raises:
        ValueError: when the path is missing or of an unknown or corrupt kind.
    """
    reader, target = find_reader(path)
    return reader.load()(target, **kwargs)


__all__ = ["READERS", "Reader", "find_reader", "open_recording"]
