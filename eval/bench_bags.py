"""Reading throughput and peak memory of ROS bags and Prophesee RAW files.

Writes a synthetic ROS 1 bag of ``dvs_msgs/EventArray`` messages (346×260, 20,000 events a
message, 60 s; rosbags' own writer) and an EVT 3.0 RAW file (1280×720, faery's encoder), then
streams each in a fresh process — ``open_recording(path).iter_epochs(3780)`` over every event —
and prints the open + index time, the streaming rate, the rate with the index and that
process's peak resident memory::

    python eval/bench_bags.py --events 6e6 18e6 50e6 --raw-events 6e6 --dir /tmp/bench_bags

The files are written once into ``--dir`` (kept for reruns; several hundred MB for 50 M
events).
"""

from __future__ import annotations

import argparse
import json
import resource
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

BAG_SIZE = (346, 260)
RAW_SIZE = (1280, 720)
SPAN_S = 60
PER_MESSAGE = 20_000


def write_bag(path: Path, n_events: int, seed: int = 0) -> None:
    """A ROS 1 bag of ``n_events`` uniform events in ``dvs_msgs/EventArray`` messages."""
    from rosbags.rosbag1 import Writer

    from spikefuse.events import rosbag as rb

    store = rb.make_typestore(True)
    ev_dt = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("p", "u1")])
    rng = np.random.default_rng(seed)
    t0 = 1_600_000_000 * 10**9
    t_ns = t0 + np.sort(rng.integers(0, SPAN_S * 10**9, n_events))
    w, h = BAG_SIZE
    with Writer(path) as writer:
        conn = writer.add_connection("/dvs/events", rb.DVS_EVENT_ARRAY, typestore=store)
        for k, i in enumerate(range(0, n_events, PER_MESSAGE)):
            t = t_ns[i:i + PER_MESSAGE]
            e = np.empty(t.size, ev_dt)
            e["x"], e["y"] = rng.integers(0, w, t.size), rng.integers(0, h, t.size)
            e["sec"], e["nsec"] = t // 10**9, t % 10**9
            e["p"] = rng.integers(0, 2, t.size)
            header = struct.pack("<IIII", k, int(t[-1] // 10**9), int(t[-1] % 10**9), 0)
            raw = header + struct.pack("<III", h, w, t.size) + e.tobytes()
            writer.write(conn, int(t[-1]), raw)


def write_raw(path: Path, n_events: int, seed: int = 0) -> None:
    """An EVT 3.0 RAW file of ``n_events`` uniform events (faery's encoder)."""
    import faery
    from faery.extension import evt

    rng = np.random.default_rng(seed)
    ev = np.zeros(n_events, dtype=faery.events_stream.EVENTS_DTYPE)
    ev["t"] = np.sort(rng.integers(0, SPAN_S * 10**6, n_events))
    ev["x"], ev["y"] = rng.integers(0, RAW_SIZE[0], n_events), rng.integers(0, RAW_SIZE[1],
                                                                             n_events)
    ev["on"] = rng.integers(0, 2, n_events).astype(bool)
    with evt.Encoder(str(path), "evt3", False, RAW_SIZE, True) as enc:
        for i in range(0, n_events, 1_000_000):
            enc.write({"events": ev[i:i + 1_000_000]})


def stream(path: str) -> dict:
    """Opens ``path`` and streams every epoch; the figures of this process."""
    from spikefuse.events import open_recording

    t = time.perf_counter()
    rec = open_recording(path)
    t_open = time.perf_counter() - t
    t = time.perf_counter()
    n = sum(ep.events.size for ep in rec.iter_epochs(3780))
    t_stream = time.perf_counter() - t
    if n != rec.num_events:
        raise ValueError(f"{path}: streamed {n} of {rec.num_events} events")
    rec.close()
    return {"events": n, "open_s": t_open, "stream_s": t_stream, "peak_mb": _peak_mb()}


def _peak_mb() -> float:
    """This process's peak resident memory, MB (``VmHWM``: unlike ``ru_maxrss`` it starts
    afresh at ``exec``, so the parent that forked this process does not count)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--events", type=float, nargs="*", default=[6e6],
                   help="bag sizes, events (6e6)")
    p.add_argument("--raw-events", type=float, nargs="*", default=[6e6],
                   help="EVT 3.0 RAW sizes, events (6e6)")
    p.add_argument("--dir", default="/tmp/bench_bags", help="where the files are written")
    p.add_argument("--stream", default=None, help=argparse.SUPPRESS)  # the child's entry
    args = p.parse_args(argv)
    if args.stream is not None:
        print(json.dumps(stream(args.stream)))
        return 0
    if any(n < 1 for n in [*args.events, *args.raw_events]):
        p.error("event counts must be ≥ 1")
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [(folder / f"events_{int(n)}.bag", int(n), write_bag) for n in args.events]
    jobs += [(folder / f"events_{int(n)}.raw", int(n), write_raw) for n in args.raw_events]
    print("file | events | open + index s | streaming M ev/s | with index M ev/s | peak MB")
    for path, n, write in jobs:
        if not path.exists():
            tmp = path.with_name(f".{path.name}.tmp")
            write(tmp, n)
            tmp.replace(path)
        out = subprocess.run([sys.executable, __file__, "--stream", str(path)],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rate = r["events"] / r["stream_s"] / 1e6
        total = r["events"] / (r["stream_s"] + r["open_s"]) / 1e6
        print(f"{path.name} | {r['events']:,} | {r['open_s']:.2f} | {rate:.1f} | {total:.1f} | "
              f"{r['peak_mb']:.0f}", flush=True)
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "bench_bags.py"))
