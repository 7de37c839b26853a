"""``spikefuse run SOURCE``: the live runtime — real event streams in, fused positions out.

``SOURCE`` is a camera through dv-processing (``dv:`` or ``dv:SERIAL``), a dv-processing network
stream (``tcp://HOST:PORT``, with ``--frames`` / ``--imu`` for the frame and IMU streams, one
connection each), or a recording (any input of ``spikefuse inspect``) replayed at its own pace
with ``--realtime`` (else as fast as the filter takes it, losing nothing).

The SNN runs on the event stream epoch by epoch (``τ`` from the preset, 3780 µs); the detector
runs in its own process on the newest frame, one inference at a time (``--cnn-threads`` torch
threads), and its result reaches the target tracker with its real latency, as of its frame's
capture. One row per epoch — ``t_us, found, x, y, source, cnn_latency_ms, e2e_latency_ms,
event_latency_ms, last_event_t_us, events, dropped, snn_found, snn_x, snn_y`` — goes to stdout
as a JSON line (unless ``--quiet``), to ``--out`` (CSV, flushed per line, so Ctrl-C leaves a
complete file) and to ``--udp HOST:PORT`` (one JSON datagram per epoch, for a controller).

Drop policy: the queue between the receivers and the filter holds at most ``--max-lag-epochs``
epochs of event time (and ``--max-queued-events`` events); beyond that the oldest whole batches
are dropped and counted, and the filter resumes at the oldest kept event
(:mod:`spikefuse.live.backlog`). Latencies: ``e2e_latency_ms`` is the output's wall time minus
the receipt of the epoch's newest events; ``event_latency_ms`` is measured from the newest
event's timestamp mapped to the wall clock (:class:`spikefuse.live.clock.StreamClock`). Ctrl-C
stops cleanly and prints the summary (exit status 130); ``--summary`` also writes it as JSON.
``--view`` logs events, layer 3, the CNN box and the fused point to rerun live, or to an
``.rrd`` file (``--view run.rrd``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from spikefuse.cli.filter_cmd import add_filter_config_arguments, add_hfov_argument, build_preset
from spikefuse.cli.inputs import finite_float
from spikefuse.cli.outputs import check_output

HELP = "the live runtime: camera, network stream or real-time replay in; fused positions out"

VIEW_SPAWN = "spawn"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source",
                        help="dv: or dv:SERIAL (a camera), tcp://HOST:PORT (a dv-processing "
                             "network stream) or a recording (with --realtime: at its pace)")
    parser.add_argument("--frames", default=None, metavar="tcp://HOST:PORT",
                        help="tcp source: the frame stream for the CNN (its own connection)")
    parser.add_argument("--imu", default=None, metavar="tcp://HOST:PORT",
                        help="tcp source: the IMU stream (its own connection)")
    parser.add_argument("--connect-timeout", type=finite_float, default=5.0, metavar="S",
                        help="seconds a network connection may take (5)")
    parser.add_argument("--realtime", action="store_true",
                        help="recording: replay at its own pace (else as fast as the filter "
                             "takes it, nothing dropped)")
    parser.add_argument("--speed", type=finite_float, default=1.0,
                        help="recording with --realtime: this many times its pace (1)")
    parser.add_argument("--batch-us", type=int, default=1000,
                        help="recording: the replay's batch duration in µs (1000)")
    add_hfov_argument(parser)
    add_filter_config_arguments(parser, "--filter-config")
    parser.add_argument("--detector", default=None,
                        help="detector checkpoint (default: the shipped one)")
    parser.add_argument("--verifier", default="auto",
                        help="the detector's second stage: auto, none, or a verifier file")
    parser.add_argument("--score-threshold", type=finite_float, default=0.5,
                        help="a drone box counts at or above this score (0.5)")
    parser.add_argument("--cnn-threads", type=int, default=1,
                        help="torch threads of the CNN worker process (1)")
    parser.add_argument("--cnn-nice", type=int, default=10,
                        help="niceness added to the CNN worker, so the epoch loop gets the CPU "
                             "first (10; 0 keeps the same priority)")
    parser.add_argument("--no-cnn", action="store_true",
                        help="no detector, even when the source has frames")
    parser.add_argument("--events-when", choices=("never", "cnn_missing", "always"),
                        default=None,
                        help="when the SNN's point is offered to the tracker as a measurement "
                             "(TrackerConfig.events_when; default its default, never)")
    parser.add_argument("--max-lag-epochs", type=finite_float, default=8.0,
                        help="drop policy: the most event time queued ahead of the filter, in "
                             "epochs; beyond it the oldest whole batches are dropped (8)")
    parser.add_argument("--max-queued-events", type=int, default=2_000_000,
                        help="drop policy: the most events queued (2000000)")
    parser.add_argument("--epoch-timeout-ms", type=finite_float, default=10.0,
                        help="an epoch no later event closes is closed this long after its end "
                             "on the wall clock (10)")
    parser.add_argument("--duration", type=finite_float, default=None, metavar="S",
                        help="stop after S seconds from the first event")
    parser.add_argument("--max-epochs", type=int, default=None, help="stop after N epochs")
    parser.add_argument("--out", default=None, help="CSV of every row (flushed per line)")
    parser.add_argument("--udp", default=None, metavar="HOST:PORT",
                        help="send each row as one JSON datagram")
    parser.add_argument("--summary", default=None, metavar="JSON",
                        help="write the end-of-run summary as JSON")
    parser.add_argument("--view", nargs="?", const=VIEW_SPAWN, default=None, metavar="RRD",
                        help="log live to rerun: a viewer (no value) or an .rrd file")
    parser.add_argument("--view-every", type=int, default=8,
                        help="--view: log events and layer 3 every N epochs (8)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing --out / --summary / --view files")


def _intrinsics(args: argparse.Namespace, info):
    """The event camera's intrinsics: the source's, else from ``--hfov``, else ``None``."""
    from spikefuse.events.recording import CameraIntrinsics

    if args.hfov is not None:
        if info.intrinsics is not None:
            raise ValueError("--hfov is for a source without intrinsics; this recording has "
                             "them")
        return CameraIntrinsics.from_fov(*info.sensor_size, args.hfov)
    return info.intrinsics


def _prewarm_kernels() -> None:
    """Loads the filter's kernels (numba, cached) on a tiny sensor before connecting, so the
    stream is not left waiting in the receiver while they load."""
    from spikefuse.snn.defaults import filter_preset
    from spikefuse.snn.streaming import StreamingFilter

    for maps in (False, True):
        StreamingFilter(filter_preset("rules", 64, 48).config, return_maps=maps).warm_up()


def run(args: argparse.Namespace) -> int:
    from spikefuse.cli.progress import announce_compile, note
    from spikefuse.fusion.kalman import TrackerConfig
    from spikefuse.live.runtime import LiveConfig, LiveRuntime
    from spikefuse.live.sinks import Sinks
    from spikefuse.live.sources import (
        open_source,
        parse_host_port,
        parse_source,
        parse_tcp,
        probe_tcp,
    )
    from spikefuse.snn import kernels

    quiet = getattr(args, "quiet", False)
    spec = parse_source(args.source)
    if not (math.isfinite(args.connect_timeout) and args.connect_timeout > 0):
        raise ValueError(f"--connect-timeout must be > 0 s; got {args.connect_timeout}")
    if args.max_queued_events < 1:
        raise ValueError(f"--max-queued-events must be ≥ 1; got {args.max_queued_events}")
    if not args.max_lag_epochs >= 1:
        raise ValueError(f"--max-lag-epochs must be ≥ 1; got {args.max_lag_epochs}")
    if args.cnn_threads < 1:
        raise ValueError(f"--cnn-threads must be ≥ 1; got {args.cnn_threads}")
    live_cfg = LiveConfig(max_lag_epochs=args.max_lag_epochs,
                          max_queued_events=args.max_queued_events,
                          epoch_timeout_ms=args.epoch_timeout_ms, duration_s=args.duration,
                          max_epochs=args.max_epochs, view_every=args.view_every)
    udp = parse_host_port(args.udp, "--udp") if args.udp is not None else None
    outs = []
    for _flag, value, suffixes in (("--out", args.out, (".csv",)),
                                  ("--summary", args.summary, (".json",)),
                                  ("--view", None if args.view in (None, VIEW_SPAWN)
                                   else args.view, (".rrd",))):
        if value is not None:
            outs.append(check_output(Path(value), args.overwrite, suffixes))
    if len({p.resolve() for p in outs}) != len(outs):
        raise ValueError("--out, --summary and --view must be different files")
    tracker_cfg = TrackerConfig() if args.events_when is None else \
        TrackerConfig(events_when=args.events_when)
    if args.view is not None:
        from spikefuse.live.view import import_rerun

        import_rerun()

    # fail fast on a network source before paying for the detector
    if spec.kind == "tcp":
        probe_tcp(spec.host, spec.port, args.connect_timeout)
        for flag, url in (("--frames", args.frames), ("--imu", args.imu)):
            if url is not None:
                probe_tcp(*parse_tcp(url), args.connect_timeout, f"{flag} ")
    replay = None  # a recording or a camera opens first (its frames decide the CNN)
    if spec.kind in ("file", "dv"):
        replay = open_source(spec, realtime=args.realtime, speed=args.speed,
                             batch_us=args.batch_us)
    has_frames = replay.info.has_frames if replay is not None else args.frames is not None
    cnn = None
    source = replay
    try:
        announce_compile("the filter's", kernels, quiet=quiet)
        _prewarm_kernels()
        if has_frames and not args.no_cnn:
            from spikefuse.live.cnn import CnnWorker

            note("starting the CNN worker (loading and warming up the detector)…", quiet)
            warm = replay.info.sensor_size if replay is not None else (640, 480)
            cnn = CnnWorker(args.detector, args.score_threshold, args.verifier,
                            args.cnn_threads, warm, nice=args.cnn_nice)
        if source is None:
            source = open_source(spec, frames_url=args.frames, imu_url=args.imu,
                                 connect_timeout_s=args.connect_timeout)
        info = source.info
        if cnn is not None and not info.has_frames:
            cnn.close()
            cnn = None
            note(f"{info.name}: no frame stream; running without the CNN", quiet)
        preset = build_preset(args, info.sensor_size)
        intrinsics = _intrinsics(args, info)
        view = None
        if args.view is not None:
            from spikefuse.live.view import RerunView

            view = RerunView(None if args.view == VIEW_SPAWN else args.view, info.sensor_size)
        sinks = Sinks(stdout=not quiet, csv_path=None if args.out is None else Path(args.out),
                      udp=udp, overwrite=args.overwrite)
        try:
            runtime = LiveRuntime(source, preset, sinks, tracker_cfg, cnn, intrinsics,
                                  live_cfg, view)
            note(f"{info.name}: {info.sensor_size[0]}×{info.sensor_size[1]}, epochs of "
                 f"{preset.config.epoch_us} µs, CNN "
                 f"{'on ' + str(args.cnn_threads) + ' thread(s)' if cnn else 'off'}"
                 f"{', gyro' if info.has_imu else ''}; running (Ctrl-C stops)…", quiet)
            cnn = source = None  # the runtime stops them from here on
            summary = runtime.run()
        finally:
            sinks.close()
    finally:
        if cnn is not None:
            cnn.close()
        if source is not None:
            source.stop()
    print(summary.format(), file=sys.stderr, flush=True)
    if args.summary is not None:
        mode = "w" if args.overwrite else "x"
        with Path(args.summary).open(mode, encoding="utf-8") as fh:
            json.dump(summary.as_dict(), fh, indent=1)
            fh.write("\n")
    if summary.interrupted:
        raise KeyboardInterrupt
    return 0
