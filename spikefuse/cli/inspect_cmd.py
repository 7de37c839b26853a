"""``spikefuse inspect PATH``: what a recording holds."""

from __future__ import annotations

import argparse
import json
import math

from spikefuse.cli.inputs import add_reader_arguments

HELP = "show duration, events, rate, sensor size and streams of a recording (a bag's topics)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="recording: .h5, .aedat4, .npy/.npz, ROS bag, Prophesee "
                                     ".raw/.dat, RPG folder or video")
    parser.add_argument("--json", action="store_true", help="print the facts as JSON")
    add_reader_arguments(parser)
    parser.add_argument("--max-frames", type=int, default=None,
                        help="videos only: emulate events for at most this many frames")


def format_summary(summary: dict) -> str:
    """Renders :meth:`Recording.summary` as aligned ``key: value`` lines."""
    lines = []
    for key, value in summary.items():
        if isinstance(value, float):
            value = f"{value:,.6g}"
        elif isinstance(value, int):
            value = f"{value:,}"
        elif isinstance(value, list) and key == "topics":
            value = ("\n" + " " * 24).join(value)
        elif isinstance(value, list):
            value = " ".join(str(v) for v in value) if key == "streams" else \
                "×".join(str(v) for v in value)
        elif isinstance(value, dict):
            value = ", ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                              for k, v in value.items())
        lines.append(f"{key:>22}: {value}")
    return "\n".join(lines)


def _json_safe(value):
    """``value`` with NaN and infinite floats as ``None`` (JSON has no NaN)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def run(args: argparse.Namespace) -> int:
    from spikefuse.cli.inputs import reader_options, video_reader_options
    from spikefuse.events import open_recording

    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError("--max-frames must be ≥ 1")
    kwargs = video_reader_options(args.path, max_frames=("--max-frames", args.max_frames))
    kwargs.update(reader_options(args.path, args))
    with open_recording(args.path, **kwargs) as rec:
        summary = {"path": str(args.path), **rec.summary()}
    from spikefuse.events.rosbag import is_rosbag_path

    if is_rosbag_path(args.path):
        from spikefuse.events.rosbag import list_bag_topics

        summary["topics"] = [f"{topic} ({msgtype}, {count:,})"
                             for topic, msgtype, count in list_bag_topics(args.path)]
    if args.json:
        print(json.dumps(_json_safe(summary), indent=2, default=str))
    else:
        print(format_summary(summary))
    return 0
