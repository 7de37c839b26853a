"""Progress bars and notes of the long commands, on stderr (``--quiet`` turns them off).

Results stay on stdout; bars and notes go to stderr so they never mix with a command's output
that is piped or parsed.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from types import ModuleType

BAR_DELAY_S = 0.5
"""Seconds before a bar appears (quick commands and early failures show none)."""


def progress_bar(iterable: Iterable | None = None, *, total: float | None = None, desc: str,
                 unit: str = "it", unit_scale: bool = False, quiet: bool = False):
    """A tqdm bar on stderr (disabled when ``quiet``), shown after :data:`BAR_DELAY_S` and
    cleared when closed.

    Args:
        iterable: what to wrap, or ``None`` for a bar advanced with ``update(n)``.
        total: the expected count (``None``: unknown; the bar shows a count and a rate).
        desc: the label, e.g. ``"detect"``.
        unit: what one step is, e.g. ``"frame"``.
        unit_scale: show large counts with k/M prefixes.
        quiet: no bar at all.

    Returns:
        The ``tqdm`` object (iterate over it, or call ``update``/``close``).
    """
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, unit_scale=unit_scale,
                file=sys.stderr, disable=quiet, dynamic_ncols=True, mininterval=0.5,
                delay=BAR_DELAY_S, leave=False)


class FrameProgress:
    """A ``progress(done, total)`` callback (e.g. for
    :func:`~spikefuse.events.video.video_to_recording`'s emulation) drawing one bar, closed
    when ``done`` reaches ``total``.

    Args:
        desc: the bar's label.
        unit: what one step is.
        quiet: no bar.
    """

    def __init__(self, desc: str, unit: str = "frame", quiet: bool = False) -> None:
        self.desc, self.unit, self.quiet = desc, unit, quiet
        self.bar = None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            self.bar = progress_bar(total=total, desc=self.desc, unit=self.unit,
                                    quiet=self.quiet)
        if self.bar.total != total:
            self.bar.total = total
        self.bar.update(done - self.bar.n)
        if done >= total:
            self.bar.close()


def note(message: str, quiet: bool = False) -> None:
    """One line on stderr, unless ``quiet``."""
    if not quiet:
        print(message, file=sys.stderr, flush=True)


def kernels_cached(*modules: ModuleType) -> bool:
    """Whether numba has compiled and cached the ``cache=True`` kernels of ``modules`` before.

    A module counts as cached when one of its kernels has an on-disk cache index (kernels
    inlined into others have none of their own, and a module may hold kernels a run never
    calls); in a fresh environment none has.

    Args:
        *modules: modules holding ``@numba.njit(cache=True)`` functions.

    Returns:
        ``False`` when some module's kernels were never cached (their first call compiles).
    """
    import os

    from numba.core.registry import CPUDispatcher

    for module in modules:
        indexes = []
        for obj in vars(module).values():
            if not isinstance(obj, CPUDispatcher) or obj.targetoptions.get("inline") == "always":
                continue
            cache_file = getattr(getattr(obj, "_cache", None), "_cache_file", None)
            index = getattr(cache_file, "_index_path", None)
            if index is not None:
                indexes.append(index)
        if indexes and not any(os.path.exists(i) for i in indexes):
            return False
    return True


def announce_compile(what: str, *modules: ModuleType, quiet: bool = False) -> bool:
    """Says on stderr that ``what``'s kernels are about to be compiled, when they are not cached.

    Args:
        what: e.g. ``"the filter's"``.
        *modules: the modules of those kernels (see :func:`kernels_cached`).
        quiet: say nothing.

    Returns:
        Whether a compile is expected.
    """
    compiling = not kernels_cached(*modules)
    if compiling:
        note(f"compiling {what} kernels (once; cached afterwards)…", quiet)
    return compiling


__all__ = ["announce_compile", "kernels_cached", "note", "progress_bar"]
