"""Staged outputs: temporary files beside the final name, published exclusively.

Every writer of the project writes under a temporary name in the output's folder,
``.<name>.tmp-<host>-<pid>-<random><suffix>``, and renames (or hard-links) it onto the final
name only when complete. The writer's host and process id in the name let a later run remove the
temporaries a killed run left behind (:func:`remove_stale_temps`: only names of this pattern,
only for the output being written, only from this host and only when that process no longer
runs, so a shared folder's live writers elsewhere are left alone), and :func:`publish` refuses to
replace a file that appeared meanwhile unless asked to, so two runs writing the same new output
cannot both succeed.
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import socket
from pathlib import Path

_TEMP_INFIX = ".tmp-"
_RANDOM_CHARS = 8


def host_tag() -> str:
    """This machine's name as it appears in temporary names (``[A-Za-z0-9_.]``, ≤ 32 chars)."""
    return re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname() or "host")[:32]


def temp_name(path: Path, suffix: str | None = None) -> Path:
    """A fresh temporary path beside ``path`` (not created).

    Args:
        path: the final output path.
        suffix: the temporary's suffix (default ``path``'s), for writers that insist on one.

    Returns:
        ``<folder>/.<name>.tmp-<host>-<pid>-<random><suffix>``.
    """
    path = Path(path)
    sfx = path.suffix if suffix is None else suffix
    rand = secrets.token_hex(_RANDOM_CHARS // 2)
    return path.parent / f".{path.name}{_TEMP_INFIX}{host_tag()}-{os.getpid()}-{rand}{sfx}"


def _temp_pattern(path: Path) -> re.Pattern:
    return re.compile(re.escape(f".{path.name}{_TEMP_INFIX}{host_tag()}-")
                      + r"(\d+)-[0-9a-f]{" + str(_RANDOM_CHARS) + r"}(\.[^/]*)?$")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    except OSError:
        return True
    return True


def remove_stale_temps(path: Path) -> list[Path]:
    """Removes the temporaries of ``path`` that killed runs left (see the module doc).

    Only entries of the project's own pattern for this output's name, made on this host by a
    process that no longer runs, are removed; a user's file never matches.

    Args:
        path: the final output path.

    Returns:
        The removed paths.
    """
    path = Path(path)
    folder = path.parent
    pattern = _temp_pattern(path)
    removed: list[Path] = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        m = pattern.match(name)
        if m is None or _alive(int(m.group(1))):
            continue
        stale = folder / name
        try:
            if stale.is_dir() and not stale.is_symlink():
                import shutil

                shutil.rmtree(stale)
            else:
                stale.unlink()
            removed.append(stale)
        except OSError:
            pass
    return removed


def publish(tmp: Path, final: Path, overwrite: bool) -> None:
    """Moves a finished temporary onto its final name.

    Args:
        tmp: the finished temporary file.
        final: the final path.
        overwrite: replace an existing ``final``; when false the final name is created
            exclusively (a hard link, then the temporary is removed), so a file that appeared
            meanwhile — another run's — is never replaced.

    Raises:
        ValueError: when ``final`` exists and ``overwrite`` is false (``tmp`` is removed).
    """
    tmp, final = Path(tmp), Path(final)
    if overwrite:
        os.replace(tmp, final)
        return
    try:
        os.link(tmp, final)
    except FileExistsError:
        tmp.unlink(missing_ok=True)
        raise ValueError(f"{final} was created by another run while this one was writing; "
                         "nothing was written (pass --overwrite to replace it)") from None
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EXDEV, errno.ENOTSUP, errno.EOPNOTSUPP,
                             errno.EMLINK, errno.ENOSYS):
            raise
        # no hard links on this file system: an exclusive placeholder, then the rename
        try:
            fd = os.open(final, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            tmp.unlink(missing_ok=True)
            raise ValueError(f"{final} was created by another run while this one was writing; "
                             "nothing was written (pass --overwrite to replace it)") from None
        os.close(fd)
        os.replace(tmp, final)
        return
    tmp.unlink(missing_ok=True)


__all__ = ["host_tag", "publish", "remove_stale_temps", "temp_name"]
