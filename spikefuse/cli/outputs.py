"""Output files of the commands: checked before any work, written beside and renamed into place,
so an interrupted command never leaves a half file under the name the user gave; a new output is
created exclusively (of two runs writing it the second fails) and the temporaries a killed run
left are removed by the next run writing the same output (:mod:`spikefuse.events.staging`)."""

from __future__ import annotations

import os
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
    """A new empty temporary file in ``path``'s folder, with its suffix (publish it with
    :func:`spikefuse.events.staging.publish` when complete). Temporaries that a killed run left
    for the same output are removed first (:func:`~spikefuse.events.staging.remove_stale_temps`).
    """
    from spikefuse.events.staging import remove_stale_temps, temp_name

    path = Path(path)
    remove_stale_temps(path)
    tmp = temp_name(path)
    fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)  # the umask applies
    os.close(fd)
    return tmp


@contextmanager
def staged_outputs(*paths: Path | None, overwrite: bool = True) -> Iterator[list[Path | None]]:
    """Temporary files beside each output (``None`` stays ``None``), moved into place when the
    block ends normally and deleted when it raises, so no half file is left under a final name.

    Args:
        *paths: final output paths, or ``None`` for outputs not asked for.
        overwrite: replace outputs that exist when the block ends; when false each is created
            exclusively, so of two runs writing the same new output the second fails.

    Yields:
        The temporary paths, in the same order.

    Raises:
        ValueError: when ``overwrite`` is false and an output appeared while writing (no output
            of this block is then left behind).
    """
    from spikefuse.events.staging import publish

    temps: list[Path | None] = []
    done: list[Path] = []
    try:  # a later temporary failing to be made must not leave the earlier ones behind
        for p in paths:
            temps.append(None if p is None else temp_beside(Path(p)))
        yield temps
        if not overwrite:
            for final in paths:
                if final is not None and Path(final).exists():
                    raise ValueError(f"{final} was created by another run while this one was "
                                     "writing; nothing was written (pass --overwrite to "
                                     "replace it)")
        for tmp, final in zip(temps, paths, strict=True):
            if tmp is not None:
                publish(tmp, Path(final), overwrite)
                done.append(Path(final))
    except BaseException:
        if not overwrite:
            for final in done:  # this run's own new files: all or none
                Path(final).unlink(missing_ok=True)
        raise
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
