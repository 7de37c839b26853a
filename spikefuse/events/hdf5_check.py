"""The isolated check of an HDF5 file before :func:`~spikefuse.events.hdf5.read_hdf5` opens it.

**Corrupt files and libhdf5.** libhdf5 and its filters do not survive every damaged file:
fuzzing the project's own files (a few overwritten bytes, ``tests/events/test_hdf5.py``) found
files on which libhdf5 2.0 loops forever parsing the global heap that holds the string
attributes (``H5HG__cache_heap_deserialize``, reached from ``f.attrs["format"]``), and files
that crash the process (SIGSEGV) in the Blosc filter — a filter message without parameters, or a
chunk whose block offsets point outside it — each in roughly 1 of 3000 files with a few random
bytes overwritten (libhdf5 2.0, hdf5plugin 7.1). So by default :func:`read_hdf5` first has a
separate Python process (h5py, numpy and hdf5plugin only) open the file and read every group,
link, attribute and dataset description and decode every stored chunk; a file that makes it
crash, hang (no progress for ``verify_timeout_s``) or fail raises :class:`ValueError`, and only
then does this process open the file. Measured on the project's 2-core machine: ≈0.2 s to start
the checking process on the first call, then ≈20 ms per small file (70 kB) and ≈0.13 s per 10 M
events (Blosc-LZ4, 39 MB), against ≈8 ms to open without the check; an unchanged file checked
before (and last changed more than a few seconds before that) is not checked again.
``verify=False`` skips the check for trusted files. The file is read twice — by the check, then
by the reader — so a file changed between the two (or while a recording is open) is not covered.
"""

from __future__ import annotations

import atexit
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import OrderedDict
from pathlib import Path

# ---------------------------------------------------------------------------------------------
# verification in a child process

DEFAULT_VERIFY_TIMEOUT_S = 30.0
"""Seconds the isolated check of :func:`read_hdf5` may go without progress before the file is
declared corrupt (libhdf5 loops forever on some damaged files)."""
_VERIFY_SLAB_BYTES = 16 << 20
"""Decoded bytes the checking process reads at a time."""
_VERIFY_START_TIMEOUT_S = 120.0
_VERIFY_IDLE_S = 120.0
_VERIFY_MAX_REQUESTS = 1000
_VERIFY_MEMORY_LIMIT = 8 << 30  # address-space cap of the checking process (bytes, Linux only)
_VERIFIED_CACHE = 4096  # files remembered as checked (by their stat signature)
_VERIFY_SETTLED_S = 5.0  # ... when last changed longer ago than this

# The checking process runs this source in a bare interpreter (``python -c``), so it imports
# only h5py, numpy and hdf5plugin (≈0.2 s to start), not numba or the rest of spikefuse. It serves
# one file per request line (JSON ``{"seq", "path", "slab"}`` on stdin; progress notes
# ``{"seq", "at"}`` and one reply ``{"seq", "ok" | "error", "where"}`` per line on the original
# stdout) and exits when stdin closes or after ``idle_s`` without requests.
_VERIFY_WORKER = r"""
import json, os, sys, time


def check_dataset(ds, name, file_size, slab, at, h5py):
    shape, dtype, chunks = ds.shape, ds.dtype, ds.chunks
    ds.maxshape
    dcpl = ds.id.get_create_plist()
    # data behind a filter this installation lacks are left to the reader's own message
    decodable = all(
        h5py.h5z.filter_avail(dcpl.get_filter(k)[0]) for k in range(dcpl.get_nfilters())
    )
    try:
        ds.fillvalue
    except TypeError:
        pass
    layout = dcpl.get_layout()
    offsets = []
    stored = True
    if layout == h5py.h5d.CHUNKED:
        def check_chunk(info):
            if info.byte_offset is not None and info.byte_offset + info.size > file_size:
                raise ValueError(
                    f"a chunk of {info.size} bytes at offset {info.byte_offset} lies past the "
                    f"end of the file ({file_size} bytes)"
                )
            offsets.append(info.chunk_offset)
        if hasattr(ds.id, "chunk_iter"):
            ds.id.chunk_iter(check_chunk)
        else:
            for i in range(ds.id.get_num_chunks()):
                check_chunk(ds.id.get_chunk_info(i))
    elif layout == h5py.h5d.CONTIGUOUS:
        offset = ds.id.get_offset()
        stored = offset is not None  # else never written (or stored outside the file)
        if stored and offset + ds.id.get_storage_size() > file_size:
            raise ValueError(f"its data lie past the end of the file ({file_size} bytes)")
    if shape is None or not decodable or not stored or layout == h5py.h5d.VIRTUAL:
        return
    if not shape:
        ds[()]
        return
    # decode everything stored (unallocated chunks hold only the fill value), so libhdf5 and
    # the filters have run on every byte the reader may decode later
    row = dtype.itemsize
    for d in shape[1:]:
        row *= d
    if layout != h5py.h5d.CHUNKED:
        step = max(1, slab // max(row, 1))
        for a in range(0, shape[0], step):
            ds[a : a + step]
            at(f"{name}[{a}:{a + step}]", True)
    elif tuple(chunks[1:]) == tuple(shape[1:]):  # chunked along the first axis only
        per = max(1, slab // max(row * chunks[0], 1)) * chunks[0]
        starts = sorted(o[0] for o in offsets)
        i = 0
        while i < len(starts):
            a = b = starts[i]
            while i < len(starts) and starts[i] == b and b - a < per:
                b += chunks[0]
                i += 1
            ds[a:b]
            at(f"{name}[{a}:{b}]", True)
    else:
        for o in offsets:
            ds[tuple(slice(x, x + c) for x, c in zip(o, chunks))]
            at(f"{name}[{o}]", True)


def check(path, slab, at):
    import h5py

    file_size = os.path.getsize(path)
    n = 0
    with h5py.File(path, "r") as f:
        seen = set()
        stack = [("/", f)]
        while stack:
            name, obj = stack.pop()
            at(name)
            info = h5py.h5o.get_info(obj.id)
            if (info.fileno, info.addr) in seen:
                continue
            seen.add((info.fileno, info.addr))
            n += 1
            for attr in obj.attrs:
                at(f"attribute {attr!r} of {name}")
                try:
                    obj.attrs[attr]
                except TypeError:  # a type numpy cannot hold: h5py never reads it either
                    pass
            at(name)
            if isinstance(obj, h5py.Dataset):
                try:
                    check_dataset(obj, name, file_size, slab, at, h5py)
                except TypeError:  # a type numpy cannot hold: h5py never reads it either
                    pass
            elif isinstance(obj, h5py.Group):
                for link in obj:
                    at(name.rstrip("/") + "/" + link)
                    obj.get(link, getlink=True)
                    child = obj.get(link)  # follows soft and external links; None if dangling
                    if child is not None:
                        stack.append((name.rstrip("/") + "/" + link, child))
    return n


def read_line(buf, idle_s):
    import select

    while b"\n" not in buf:
        if idle_s > 0 and os.name == "posix" and not select.select([0], [], [], idle_s)[0]:
            return None, buf
        chunk = os.read(0, 1 << 16)
        if not chunk:
            return None, buf
        buf += chunk
    line, _, rest = buf.partition(b"\n")
    return line, rest


def main(memory_limit, idle_s):
    out = os.fdopen(os.dup(1), "w", encoding="utf-8")
    os.dup2(2, 1)  # stray prints of C libraries must not mix with the replies
    try:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (memory_limit, memory_limit))
    except (ImportError, ValueError, OSError):
        pass
    import h5py  # noqa: F401
    try:
        import hdf5plugin  # noqa: F401
    except ImportError:
        pass
    out.write(json.dumps({"ready": os.getpid()}) + "\n")
    out.flush()
    buf = b""
    while True:
        line, buf = read_line(buf, idle_s)
        if line is None:
            return
        req = json.loads(line)
        where = [None]
        last = [0.0]

        def at(what, data=False):
            # progress notes name what is read when the process hangs or crashes, and keep
            # the parent waiting while a large file is decoded (data notes: ≤ 5 a second)
            if data:
                now = time.monotonic()
                if now - last[0] < 0.2:
                    return
                last[0] = now
            else:
                where[0] = what
            out.write(json.dumps({"at": what, "seq": req["seq"]}) + "\n")
            out.flush()

        try:
            reply = {"ok": check(req["path"], req["slab"], at)}
        except MemoryError:
            reply = {"error": "ran out of memory (corrupt sizes?)", "restart": 1}
        except Exception as exc:
            reply = {"error": f"{type(exc).__name__}: {exc}"}
        reply["where"] = where[0]
        reply["seq"] = req["seq"]
        out.write(json.dumps(reply) + "\n")
        out.flush()


main(int(sys.argv[1]), float(sys.argv[2]))
"""


def _signal_name(rc: int | None) -> str:
    if rc is None or rc >= 0:
        return f"exit status {rc}"
    try:
        return signal.Signals(-rc).name
    except ValueError:
        return f"signal {-rc}"


def _stat_key(path: Path) -> tuple[int, ...] | None:
    """What identifies one version of a file: device, inode, size, modification and change
    times (ns); ``None`` when it cannot be read."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


class _Verifier:
    """The long-lived checking process of :func:`read_hdf5` (one per parent process, started
    on first use, replaced after a timeout, a crash or :data:`_VERIFY_MAX_REQUESTS` files, and
    exiting by itself after :data:`_VERIFY_IDLE_S` idle seconds), and the files found good,
    remembered by their :func:`_stat_key` so that reopening an unchanged file costs one
    ``stat``. Only files last changed more than :data:`_VERIFY_SETTLED_S` before their check
    are remembered: a file rewritten in place within one tick of the file system's clock
    (milliseconds, or 2 s on FAT) keeps its signature, so a fresh file is checked each time."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._replies: queue.Queue | None = None
        self._stderr = None
        self._served = 0
        self._seq = 0
        self._verified: OrderedDict[tuple[int, ...], None] = OrderedDict()

    def _remember(self, key: tuple[int, ...]) -> None:
        self._verified[key] = None
        self._verified.move_to_end(key)
        while len(self._verified) > _VERIFIED_CACHE:
            self._verified.popitem(last=False)

    def check(self, path: Path, timeout_s: float) -> None:
        """Raises ValueError naming ``path`` unless the checking process reads every object,
        attribute, dataset description and stored chunk of the file, going no longer than
        ``timeout_s`` seconds without progress."""
        key = _stat_key(path)
        with self._lock:
            if key is not None and key in self._verified:
                self._verified.move_to_end(key)
                return
            self._check(path, timeout_s)
            settled = key is not None and (
                time.time_ns() - max(key[3], key[4]) > _VERIFY_SETTLED_S * 1e9
            )
            if settled and _stat_key(path) == key:
                self._remember(key)

    def _check(self, path: Path, timeout_s: float) -> None:
        for attempt in (0, 1):
            self._ensure_started()
            proc, replies = self._proc, self._replies
            self._seq += 1
            req = {"seq": self._seq, "path": os.fsdecode(os.path.abspath(path)),
                   "slab": _VERIFY_SLAB_BYTES}
            try:
                proc.stdin.write((json.dumps(req) + "\n").encode())
                proc.stdin.flush()
            except OSError:  # it died between requests (idle exit, killed): start anew
                self._stop()
                continue
            progress: list[str] = []
            try:
                reply = self._wait(replies, self._seq, timeout_s, progress)
            except BaseException:  # KeyboardInterrupt while waiting
                self._stop()
                raise
            at = f" at {progress[-1]}" if progress else ""
            if reply is None:  # the process died on this file
                rc = self._stop()
                if attempt == 0 and not progress and rc is not None and rc >= 0:
                    continue  # an idle exit racing the request: try once more
                raise ValueError(
                    f"{path}: libhdf5 crashed ({_signal_name(rc)}) in the process checking the "
                    f"file{at}; the file is corrupt"
                )
            if reply == "timeout":
                self._stop()
                raise ValueError(
                    f"{path}: checking the file made no progress for {timeout_s:g} s (stuck"
                    f"{at or ' opening it'}; libhdf5 loops forever on some corrupt files) and "
                    "was stopped; the file is probably corrupt (raise verify_timeout_s for a "
                    "slow disk)"
                )
            self._served += 1
            if reply.get("restart") or self._served >= _VERIFY_MAX_REQUESTS:
                self._stop()
            if "error" in reply:
                if reply.get("where") is None:
                    raise ValueError(
                        f"{path}: not a readable HDF5 file (empty, truncated or another "
                        f"format): {reply['error']}"
                    )
                raise ValueError(
                    f"{path}: corrupt HDF5 file: reading {reply['where']}: {reply['error']}"
                )
            return

    @staticmethod
    def _wait(replies: queue.Queue, seq: int | None, timeout_s: float,
              progress: list[str] | None = None):
        """The reply to request ``seq`` (``None``: the start message), ``None`` when the
        process exits first, or ``"timeout"`` after ``timeout_s`` seconds without a reply or a
        progress note (kept, the last one, in ``progress``)."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return "timeout"
            try:
                reply = replies.get(timeout=left)
            except queue.Empty:
                return "timeout"
            if reply is None:
                return None
            if reply.get("seq") != seq:
                continue
            if "at" in reply:
                if progress is not None:
                    progress[:] = [str(reply["at"])]
                deadline = time.monotonic() + timeout_s
                continue
            return reply

    def _ensure_started(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            return
        self._stop()
        self._stderr = tempfile.TemporaryFile()
        cmd = [sys.executable, "-c", _VERIFY_WORKER, str(_VERIFY_MEMORY_LIMIT),
               str(_VERIFY_IDLE_S)]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
               "MKL_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=self._stderr, env=env, close_fds=True)
        replies: queue.Queue = queue.Queue()

        def pump() -> None:
            for line in proc.stdout:
                if line.startswith(b"{"):
                    try:
                        replies.put(json.loads(line))
                    except ValueError:
                        pass
            replies.put(None)

        threading.Thread(target=pump, name="spikefuse-hdf5-verify", daemon=True).start()
        self._proc, self._replies, self._served = proc, replies, 0
        ready = self._wait(replies, None, _VERIFY_START_TIMEOUT_S)
        if isinstance(ready, dict) and "ready" in ready:
            return
        rc = self._stop(keep_stderr=True)
        self._stderr.seek(0)
        tail = self._stderr.read().decode("utf-8", "replace").strip()[-800:]
        self._stderr.close()
        self._stderr = None
        status = "no reply" if rc is None else _signal_name(rc)
        raise RuntimeError(
            f"the HDF5 checking process did not start ({status}): {tail or 'no output'}; "
            "pass verify=False to read without it"
        )

    def _stop(self, keep_stderr: bool = False) -> int | None:
        """Ends the checking process; returns its exit status (negative: the signal)."""
        proc, self._proc, self._replies = self._proc, None, None
        rc = None
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
            try:
                rc = proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            for pipe in (proc.stdin, proc.stdout):
                try:
                    pipe.close()
                except OSError:
                    pass
        if self._stderr is not None and not keep_stderr:
            self._stderr.close()
            self._stderr = None
        return rc

    def close(self) -> None:
        """Lets the checking process exit (closing its stdin) or kills it."""
        with self._lock:
            proc = self._proc
            if proc is not None and proc.poll() is None:
                try:
                    proc.stdin.close()
                    proc.wait(timeout=2)
                except (OSError, subprocess.TimeoutExpired):
                    pass
            self._stop()

    def _after_fork(self) -> None:
        # a forked child must not use its parent's checking process or a lock held at the fork
        # (the parent's Popen is kept referenced so that its finaliser never runs here)
        self._inherited = (self._proc, self._stderr)
        self._lock = threading.Lock()
        self._proc = self._replies = self._stderr = None
        self._served = 0


_VERIFIER = _Verifier()
atexit.register(_VERIFIER.close)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_VERIFIER._after_fork)


__all__ = ["DEFAULT_VERIFY_TIMEOUT_S"]
