"""Output files of the commands: checked before any work, written beside and renamed into place,
so an interrupted command never leaves a half file under the name the user gave."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def check_output(path: Path, overwrite: bool, suffixes: tuple[str, ...]) -> Path:
    """Checks an output path before a command starts writing.

    Args:
        path: the output file.
        overwrite: whether an existing file may be replaced (the ``--overwrite`` flag).
        suffixes: accepted lower-case suffixes, e.g. ``(".csv",)``.

    Returns:
        ``path``.

    Raises:
        ValueError: on a wrong suffix, an existing file without ``overwrite``, or a missing
            folder.
    """
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise ValueError(f"{path}: expected a file ending in {' or '.join(suffixes)}")
    if path.exists() and not overwrite:
        raise ValueError(f"{path} exists; pass --overwrite to replace it")
    if not path.parent.is_dir():
        raise ValueError(f"{path}: the folder {path.parent} does not exist")
    return path


def temp_beside(path: Path) -> Path:
    """A new empty temporary file in ``path``'s folder, with its suffix (rename it into place
    with :func:`os.replace` when complete)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    return Path(tmp)
