"""Benchmark of ``spikefuse run`` on a live localhost dv-processing stream.

Replays a recording — by default a seeded synthetic 640×480 one (uniform background events plus
a compact cluster crossing the view, and 30 fps frames with a dark square) made at exactly the
rate asked; ``--recording`` replays a real one, time-compressed to the rate — through
dv-processing's ``NetworkWriter`` (events and frames, one server each) on localhost into
``spikefuse run tcp://…`` with the shipped detector running concurrently, and reports per rate:

- the sustained event rate (events the filter took per wall second) and the drops;
- the end-to-end latency from an event's timestamp to the UDP datagram that used it, received
  here (the sender's pacing gives each timestamp its wall time: the event at ``t`` was due at
  ``wall0 + (t − t_first)``; the same monotonic clock on both sides), p50 and p99; and the
  run's own receipt-to-output latency;
- the CNN's real latency (frame capture to result in hand), p50 and p99.

Writes ``bench_live.json`` and ``bench_live_latency.png`` (histograms) under ``--out-dir``.

    python eval/bench_live.py                       # 1.28 M and 20 M events/s
    python eval/bench_live.py --rates 1.28e6 --seconds 5
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np


def synthetic(rate: float, seconds: float, size=(640, 480), fps=30.0, seed=0):
    """Seeded events (``EVENT_DTYPE``) at ``rate`` events/s and RGB frames ``[(t_us, rgb)]``."""
    from spikefuse.events.types import make_events

    rng = np.random.default_rng(seed)
    n = int(rate * seconds)
    t = np.sort(rng.integers(0, int(seconds * 1e6), n))
    x = rng.integers(0, size[0], n)
    y = rng.integers(0, size[1], n)
    k = rng.random(n) < 0.1
    cx = (40 + (size[0] - 80) * t[k] / (seconds * 1e6)).astype(int)
    x[k] = np.clip(cx + rng.integers(-8, 9, k.sum()), 0, size[0] - 1)
    y[k] = np.clip(size[1] // 2 + rng.integers(-8, 9, k.sum()), 0, size[1] - 1)
    events = make_events(t, x, y, rng.integers(0, 2, n))
    frames = []
    for i in range(int(seconds * fps)):
        tf = int(i * 1e6 / fps)
        img = np.full((size[1], size[0], 3), 170, np.uint8)
        c = int(40 + (size[0] - 80) * tf / (seconds * 1e6))
        img[size[1] // 2 - 10:size[1] // 2 + 10, max(c - 14, 0):c + 14] = 30
        frames.append((tf, img))
    return events, frames


def from_recording(path: str, rate: float, seconds: float):
    """A recording's events and frames, time-compressed (or stretched) to ``rate``."""
    from spikefuse.events import open_recording
    from spikefuse.events.numpy_io import frame_at

    with open_recording(path) as rec:
        ev = np.array(rec.events.read_all())
        native = ev.size / max((int(ev["t"][-1]) - int(ev["t"][0])) / 1e6, 1e-6)
        speed = rate / native
        t0 = int(ev["t"][0])
        ev["t"] = t0 + ((ev["t"] - t0) / speed).astype(np.int64)
        ev = ev[ev["t"] < t0 + int(seconds * 1e6)]
        frames = []
        if rec.frames is not None:
            for i, tf in enumerate(np.asarray(rec.frames.t_us).tolist()):
                tf2 = t0 + int((tf - t0) / speed)
                if tf2 < t0 + seconds * 1e6:
                    frames.append((tf2, frame_at(rec.frames.values, i, "frames")))
        return ev, frames, tuple(rec.sensor_size)


def bench_rate(rate, seconds, args, out_dir: Path) -> dict:
    from spikefuse.live.serve import StreamServer, event_stores

    if args.recording:
        events, frames, size = from_recording(args.recording, rate, seconds)
    else:
        size = (640, 480)
        events, frames = synthetic(rate, seconds, size, seed=args.seed)
    t_build = time.perf_counter()
    prepared = event_stores(events, args.batch_us)
    build_s = time.perf_counter() - t_build
    fsize = (frames[0][1].shape[1], frames[0][1].shape[0]) if frames else None
    server = StreamServer(size, fsize)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(0.2)
    got: list[tuple[int, dict]] = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            try:
                data = udp.recv(65536)
            except TimeoutError:
                continue
            got.append((time.monotonic_ns(), json.loads(data)))

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    tag = f"{rate / 1e6:g}M"
    csv_path = out_dir / f"bench_live_{tag}.csv"
    summary_path = out_dir / f"bench_live_{tag}.json"
    cmd = [sys.executable, "-m", "spikefuse", "--quiet", "run", server.url, "--udp",
           f"127.0.0.1:{udp.getsockname()[1]}", "--out", str(csv_path), "--summary",
           str(summary_path), "--overwrite", "--duration", f"{seconds + 1.0:g}"]
    if server.frames_url:
        cmd += ["--frames", server.frames_url]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    try:
        if not server.wait_for_clients(180, lambda: proc.poll() is None):
            raise SystemExit(f"spikefuse run did not connect: {proc.stderr.read()}")
        time.sleep(0.5)
        wall0, t_first = server.serve(prepared, frames)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        stop.set()
        th.join(2)
    server.close()
    summary = json.loads(summary_path.read_text())
    lat = np.array([(ns - (wall0 + (r["last_event_t_us"] - t_first) * 1000)) / 1e6
                    for ns, r in got if r["last_event_t_us"] >= 0])
    e2e = np.array([r["e2e_latency_ms"] for _, r in got if r["e2e_latency_ms"] is not None])
    cnn = np.array(sorted({r["cnn_latency_ms"] for _, r in got
                           if r["cnn_latency_ms"] is not None}))

    def pct(a, q):
        return float(np.percentile(a, q)) if a.size else float("nan")

    return {
        "rate_asked_per_s": rate, "seconds": seconds, "events": int(events.size),
        "build_s": build_s, "sustained_rate_per_s": summary["sustained_rate_per_s"],
        "received_rate_per_s": summary["received_rate_per_s"],
        "events_dropped": summary["events_dropped"], "events_late": summary["events_late"],
        "epochs": summary["epochs"], "skipped_epochs": summary["skipped_epochs"],
        "udp_rows": len(got),
        "event_to_udp_p50_ms": pct(lat, 50), "event_to_udp_p99_ms": pct(lat, 99),
        "receipt_to_output_p50_ms": pct(e2e, 50), "receipt_to_output_p99_ms": pct(e2e, 99),
        "cnn_runs": summary["cnn_runs"], "cnn_latency_p50_ms": summary["cnn_latency_p50_ms"],
        "cnn_latency_p99_ms": summary["cnn_latency_p99_ms"],
        "cnn_compute_p50_ms": summary["cnn_compute_p50_ms"],
        "_lat": lat.tolist(), "_cnn": cnn.tolist(), "_stderr": err[-2000:],
    }


def plot(results, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4), squeeze=False)
    for ax, r in zip(axes[0], results, strict=True):
        lat = np.asarray(r["_lat"])
        if lat.size:
            ax.hist(np.clip(lat, 0, 50), bins=100, color="tab:blue")
            for q, c in ((50, "k"), (99, "r")):
                v = np.percentile(lat, q)
                ax.axvline(v, color=c, ls="--", label=f"p{q} {v:.2f} ms")
            ax.legend()
        ax.set_title(f"{r['rate_asked_per_s'] / 1e6:g} M events/s: event → UDP output")
        ax.set_xlabel("latency (ms, clipped at 50)")
        ax.set_ylabel("epochs")
        ax.axvline(10, color="tab:green", ls=":")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", type=float, nargs="+", default=[1.28e6, 20e6])
    p.add_argument("--seconds", type=float, nargs="+", default=[5.0, 1.0],
                   help="stream seconds per rate (one value: the same for all)")
    p.add_argument("--recording", default=None, help="replay this recording instead")
    p.add_argument("--batch-us", type=int, default=1000, help="sender batch, µs (1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", default="out/bench_live")
    args = p.parse_args(argv)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    secs = args.seconds * len(args.rates) if len(args.seconds) == 1 else args.seconds
    if len(secs) != len(args.rates):
        raise ValueError("--seconds: one value, or one per rate")
    load = " ".join(open("/proc/loadavg").read().split()[:3])
    results = [bench_rate(r, s, args, out_dir) for r, s in zip(args.rates, secs, strict=True)]
    plot(results, out_dir / "bench_live_latency.png")
    print(f"load average before: {load}; after: "
          f"{' '.join(open('/proc/loadavg').read().split()[:3])}")
    for r in results:
        print(f"{r['rate_asked_per_s'] / 1e6:g} M ev/s: sustained "
              f"{r['sustained_rate_per_s'] / 1e6:.3f} M/s, dropped {r['events_dropped']} "
              f"(late {r['events_late']}), event→UDP p50 {r['event_to_udp_p50_ms']:.2f} / p99 "
              f"{r['event_to_udp_p99_ms']:.2f} ms, receipt→output p50 "
              f"{r['receipt_to_output_p50_ms']:.2f} / p99 {r['receipt_to_output_p99_ms']:.2f} ms, "
              f"CNN {r['cnn_runs']} runs p50 {r['cnn_latency_p50_ms']} / p99 "
              f"{r['cnn_latency_p99_ms']} ms")
    (out_dir / "bench_live.json").write_text(json.dumps(
        {"load_before": load, "results": [{k: v for k, v in r.items() if not k.startswith("_")}
                                          for r in results]}, indent=1))
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "bench_live", sys.argv[1:]))
