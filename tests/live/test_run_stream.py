"""``spikefuse run`` against real localhost dv-processing ``NetworkWriter`` streams."""

import csv
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from spikefuse.cli.run_cmd import VIEW_SPAWN  # noqa: F401 - the command module imports cleanly
from spikefuse.events.types import make_events
from spikefuse.live.sinks import CSV_COLUMNS

dv = pytest.importorskip("dv_processing")

from spikefuse.live.serve import StreamServer, event_stores, free_port  # noqa: E402

SHARED = Path("/work/shared/data/events/dvxplorer-static-person.aedat4")


def _uniform(rate, seconds, size, seed, blob=True):
    rng = np.random.default_rng(seed)
    n = int(rate * seconds)
    t = np.sort(rng.integers(0, int(seconds * 1e6), n))
    x = rng.integers(0, size[0], n)
    y = rng.integers(0, size[1], n)
    if blob:  # a compact moving cluster on top of the noise, a third of the events
        k = rng.random(n) < 0.33
        cx = (20 + (size[0] - 40) * t[k] / (seconds * 1e6)).astype(int)
        x[k] = np.clip(cx + rng.integers(-4, 5, k.sum()), 0, size[0] - 1)
        y[k] = np.clip(size[1] // 2 + rng.integers(-4, 5, k.sum()), 0, size[1] - 1)
    return make_events(t, x, y, rng.integers(0, 2, n))


def _start_run(url, tmp_path, *extra):
    out = tmp_path / "run.csv"
    summary = tmp_path / "summary.json"
    cmd = [sys.executable, "-m", "spikefuse", "--quiet", "run", url, "--out", str(out),
           "--summary", str(summary), "--no-cnn", *extra]
    # SIGINT at its default in the child, even when the tests run in the background (where a
    # non-interactive shell ignores it and children keep that)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, out, summary


def _serve(server, prepared, proc, speed=1.0):
    assert server.wait_for_clients(120, lambda: proc.poll() is None), \
        proc.stderr.read() if proc.poll() is not None else "no client"
    server.serve(prepared, speed=speed)


def _rows(path):
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _check_rows(rows, epoch_us=3780):
    assert rows, "no output rows"
    t = np.array([int(r["t_us"]) for r in rows])
    assert np.all(np.diff(t) > 0) and np.all(np.diff(t) % epoch_us == 0)
    e2e = np.array([float(r["e2e_latency_ms"]) for r in rows if r["e2e_latency_ms"]])
    ev = np.array([float(r["event_latency_ms"]) for r in rows if r["event_latency_ms"]])
    assert e2e.size >= 0.9 * len(rows) and np.all(e2e >= 0) and np.all(e2e < 5000)
    assert ev.size and np.all(np.isfinite(ev))
    return t, e2e


def _run_stream(events, size, tmp_path, speed=1.0, extra=()):
    # the run stops itself (--duration): a NetworkWriter destroyed while its client is still
    # connected can deadlock in its destructor, so the server is closed after the run ends
    server = StreamServer(size)
    prepared = event_stores(events, 1000)
    span_s = (int(events["t"][-1]) - int(events["t"][0])) / 1e6 / speed
    proc, out, summary = _start_run(server.url, tmp_path, "--duration", f"{span_s + 1.0:.3f}",
                                    *extra)
    try:
        _serve(server, prepared, proc, speed)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    server.close()
    assert proc.returncode == 0, err
    return _rows(out), json.loads(summary.read_text()), err


def test_own_stream_outputs_in_order_with_latencies(tmp_path):
    size = (320, 240)
    events = _uniform(200_000, 1.5, size, seed=1)
    # a backlog and an epoch timeout no busy machine reaches: nothing is dropped or late, so
    # every epoch of the stream gives its row
    rows, summary, err = _run_stream(events, size, tmp_path,
                                     extra=("--max-lag-epochs", "100000",
                                            "--epoch-timeout-ms", "2000"))
    t, e2e = _check_rows(rows)
    assert summary["events_dropped"] == 0 and summary["events_late"] == 0
    assert summary["events_processed"] == events.size
    assert len(rows) == summary["epochs"] >= 1.5e6 / 3780 - 1
    assert summary["e2e_p50_ms"] is not None
    assert "epochs of 3780 µs" in err


@pytest.mark.skipif(not SHARED.is_file(), reason=f"the shared DVXplorer recording {SHARED} is "
                    "absent (the own-stream test covers the live path)")
def test_shared_dvxplorer_stream(tmp_path):
    from spikefuse.events.aedat import read_aedat4

    rec = read_aedat4(SHARED)
    events = rec.events.read_all()
    rows, summary, _ = _run_stream(events, tuple(rec.sensor_size), tmp_path)
    _check_rows(rows)
    assert summary["sensor_size"] == [320, 240]
    assert summary["events_received"] == events.size
    assert summary["events_dropped"] == 0


def test_faster_than_the_filter_reports_drops(tmp_path):
    size = (640, 480)
    events = _uniform(1_000_000, 1.0, size, seed=2, blob=False)
    # 1 s of stream in 25 ms of wall time (40 M events/s) against a 1-epoch backlog
    rows, summary, err = _run_stream(events, size, tmp_path, speed=40.0,
                                     extra=("--max-lag-epochs", "1"))
    assert summary["events_dropped"] > 0 and summary["batches_dropped"] > 0
    assert "dropped" in err
    assert int(rows[-1]["dropped"]) >= summary["events_dropped"]
    _check_rows(rows) if len(rows) > 1 else None


def test_ctrl_c_leaves_a_complete_csv(tmp_path):
    size = (320, 240)
    events = _uniform(200_000, 6.0, size, seed=3)
    server = StreamServer(size)
    prepared = event_stores(events, 1000)
    proc, out, summary = _start_run(server.url, tmp_path)
    sender = threading.Thread(target=_serve, args=(server, prepared, proc), daemon=True)
    sender.start()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 20000):
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    sender.join(30)
    server.close()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "epochs of 3780 µs" in err
    text = out.read_text()
    assert text.endswith("\n")
    lines = text.splitlines()
    assert lines[0].split(",") == list(CSV_COLUMNS)
    assert all(len(line.split(",")) == len(CSV_COLUMNS) for line in lines[1:])
    _check_rows(_rows(out))
    assert json.loads(summary.read_text())["interrupted"] is True


def test_nothing_listening_is_one_line_and_quick(tmp_path):
    port = free_port()
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "spikefuse", "run", f"tcp://127.0.0.1:{port}",
                        "--connect-timeout", "2"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert r.stderr.count("\n") == 1 and "nothing listening at tcp://127.0.0.1" in r.stderr
    assert time.monotonic() - t0 < 30


def test_missing_camera_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "spikefuse", "run", "dv:"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1, r.stderr
    assert r.stderr.count("\n") == 1 and "camera" in r.stderr
