"""The live runtime's pure parts: the epoch grid, the clock mapping, the drop policy, parsing."""

import time

import numpy as np
import pytest

from spikefuse.events.types import make_events
from spikefuse.live.backlog import END, BatchQueue, EventBatch
from spikefuse.live.clock import StreamClock, epoch_index, split_points
from spikefuse.live.sinks import CSV_COLUMNS, OutputRow, row_csv, row_json
from spikefuse.live.sources import parse_host_port, parse_source


def _batch(t0, t1, n=10):
    t = np.linspace(t0, t1, n).astype(np.int64)
    return EventBatch(make_events(t, np.zeros(n, int), np.zeros(n, int), np.ones(n, int)),
                      time.monotonic_ns())


def test_split_points_cuts_on_the_grid():
    t = np.array([5, 10, 99, 100, 150, 230, 401])
    n_late, cuts = split_points(t, 0, 100, 0)
    assert n_late == 0
    assert cuts.tolist() == [3, 5, 6, 6]  # ends 100, 200, 300, 400
    n_late, cuts = split_points(t, 0, 100, 1)
    assert n_late == 3 and cuts.tolist() == [5, 6, 6]
    assert epoch_index(-1, 0, 100) == -1


def test_stream_clock_keeps_the_best_delivery():
    c = StreamClock()
    assert c.to_stream_us(5) is None
    c.observe(1000, 5_000_000)
    c.observe(2000, 5_500_000)  # better delivered: smaller offset
    assert c.offset_ns == 3_500_000
    assert c.to_wall_ns(3000) == 6_500_000
    assert c.to_stream_us(6_500_000) == 3000


def test_queue_drops_oldest_whole_batches_beyond_the_lag():
    q = BatchQueue(epoch_us=100, max_lag_epochs=2)
    for k in range(5):
        q.put(_batch(k * 100, k * 100 + 99))
    # only the batches within 200 µs of the newest stay
    assert q.dropped_batches == 3 and q.dropped_events == 30
    b = q.get(0)
    assert b.dropped_before == 30 and int(b.events["t"][0]) == 300
    assert q.get(0).dropped_before == 0
    assert q.get(0) is False
    q.close()
    assert q.get(0) is END


def test_queue_bounds_events():
    q = BatchQueue(epoch_us=1000, max_lag_epochs=100, max_events=25)
    for k in range(4):
        q.put(_batch(k * 10, k * 10 + 9))
    assert q.queued_events <= 25 and q.dropped_batches == 2


def test_parse_source():
    assert parse_source("dv:").kind == "dv" and parse_source("dv:").serial is None
    assert parse_source("dv:DVXplorer_123").serial == "DVXplorer_123"
    s = parse_source("tcp://127.0.0.1:7777")
    assert (s.kind, s.host, s.port) == ("tcp", "127.0.0.1", 7777)
    assert parse_source("rec.aedat4").kind == "file"
    for bad in ("tcp://host", "tcp://:80", "tcp://h:70000", "udp://h:1", ""):
        with pytest.raises(ValueError):
            parse_source(bad)
    assert parse_host_port("localhost:9", "--udp") == ("localhost", 9)
    with pytest.raises(ValueError, match="--udp"):
        parse_host_port("localhost", "--udp")


def test_rows_render():
    row = OutputRow(3780, False, float("nan"), float("nan"), "none", float("nan"), 0.5, 1.25,
                    3700, 12, 0, True, 10.0, 20.0)
    line = row_csv(row)
    assert line.endswith("\n") and len(line.split(",")) == len(CSV_COLUMNS)
    assert '"x":null' in row_json(row) and '"snn_found":true' in row_json(row)
