"""Output files of the commands: checked before any work, written beside and renamed into place,
so an interrupted command never leaves a half file under the name the user gave."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def check_output(path: Path, overwrite: bool, suffixes: tuple[str, ...]) -> Path:
    """Checks an output path before a command starts writing.

    Args:
        path: the output file.
        overwrite: whether an existing file may be replaced (the ``--overwrite`` flag).
        suffixes: accepted lower-case suffixes, e.g. ``(".csv",)`` (empty: any).

    Returns:
        ``path``.

    Raises:
        ValueError: on a wrong suffix, an existing file without ``overwrite``, or a missing
            folder.
    """
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise ValueError(f"{path}: expected a file ending in {' or '.join(suffixes)}")
    if path.exists() and not overwrite:
        raise ValueError(f"{path} exists; pass --overwrite to replace it")
    if not path.parent.is_dir():
        raise ValueError(f"{path}: the folder {path.parent} does not exist")
    return path


def check_output_folder(path: Path, what: str) -> Path:
    """An output folder's path, refused when a file has that name.

    Args:
        path: the folder (it may not exist yet).
        what: the end of the message, e.g. ``"the demo writes a folder"``.

    Raises:
        ValueError: ``--out PATH is a file; <what>``.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path} is a file; {what}")
    return path


def temp_beside(path: Path) -> Path:
    """A new empty temporary file in ``path``'s folder, with its suffix (rename it into place
    with :func:`os.replace` when complete)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; an output gets the usual mode
    return Path(tmp)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def staged_outputs(*paths: Path | None) -> Iterator[list[Path | None]]:
    """Temporary files beside each output (``None`` stays ``None``), renamed into place when the
    block ends normally and deleted when it raises, so no half file is left under a final name.

    Args:
        *paths: final output paths, or ``None`` for outputs not asked for.

    Yields:
        The temporary paths, in the same order.
    """
    temps: list[Path | None] = []
    try:  # a later temporary failing to be made must not leave the earlier ones behind
        for p in paths:
            temps.append(None if p is None else temp_beside(Path(p)))
        yield temps
        for tmp, final in zip(temps, paths, strict=True):
            if tmp is not None:
                os.replace(tmp, final)
    finally:
        for tmp in temps:
            if tmp is not None and tmp.exists():
                tmp.unlink()


def mp4_writer(path: Path, fps: float, size_wh: tuple[int, int], name: Path | None = None):
    """An OpenCV mp4v ``VideoWriter`` for ``path`` (frames BGR uint8 of ``size_wh`` = (W, H) px).

    Raises:
        ValueError: when OpenCV cannot open it (``name`` is the path named in the message).
    """
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                             (int(size_wh[0]), int(size_wh[1])))
    if not writer.isOpened():
        raise ValueError(f"OpenCV cannot write the mp4 video {name or path}")
    return writer
