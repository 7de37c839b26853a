"""Input options of the commands: reader options that only some inputs take."""

from __future__ import annotations

from pathlib import Path


def video_reader_options(src: str | Path, **options: tuple[str, object]) -> dict:
    """Reader keyword arguments for the video-only options a command was given.

    Args:
        src: the input path.
        **options: ``reader_keyword=(flag, value)``, e.g. ``max_frames=("--max-frames", 30)``;
            a ``None`` value is an option not given.

    Returns:
        ``{reader_keyword: value}`` for the options given (empty when none was).

    Raises:
        ValueError: naming the flag, when one is given for an input that is not a video.
    """
    from spikefuse.events.video import VIDEO_SUFFIXES

    given = {key: (flag, value) for key, (flag, value) in options.items() if value is not None}
    if given and Path(src).suffix.lower() not in VIDEO_SUFFIXES:
        flags = ", ".join(flag for flag, _ in given.values())
        raise ValueError(f"{flags}: for video inputs ({'/'.join(VIDEO_SUFFIXES)}) only; "
                         f"{Path(src).name} is not one")
    return {key: value for key, (_, value) in given.items()}


def finite_float(text: str) -> float:
    """An ``argparse`` type: a float option's value, refusing ``inf`` and ``nan``."""
    import argparse
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number; got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number; got {text!r}")
    return value


MEASURED = "measured"
"""The value of a latency option that asks for the latency to be timed on this host."""


def latency_ms_or_measured(text: str) -> float | None:
    """An ``argparse`` type for ``--cnn-latency-ms``: a latency in ms, or ``measured``.

    Returns:
        The latency in ms, or ``None`` for ``measured`` (to be timed on this host).
    """
    import argparse

    if text.strip().lower() == MEASURED:
        return None
    try:
        return finite_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be a latency in ms or {MEASURED!r}; got "
                                         f"{text!r}") from None


DEFAULT_STALL_TIMEOUT_S = 10.0
"""The commands' default ``--stall-timeout-s``: an AEDAT4 decoder silent this long is stopped
(the library's own default, for huge files without a data table, is longer)."""


def topic_choice(text: str) -> tuple[str, str | None]:
    """``--topic KIND=TOPIC`` → ``(kind, topic)``; ``KIND=none`` skips that stream."""
    import argparse

    kind, sep, topic = text.partition("=")
    if not sep or not kind or not topic:
        raise argparse.ArgumentTypeError(f"expected KIND=TOPIC, e.g. events=/dvs/events; got "
                                         f"{text!r}")
    return kind, None if topic.lower() == "none" else topic


def add_reader_arguments(parser) -> None:
    """The input options of the commands that read recordings (read by
    :func:`reader_options`): ``--stall-timeout-s`` (AEDAT4) and ``--topic`` (ROS bags)."""
    parser.add_argument("--stall-timeout-s", type=finite_float, default=DEFAULT_STALL_TIMEOUT_S,
                        metavar="S",
                        help="AEDAT4 inputs: stop the decoder (a damaged file) after this many "
                             f"seconds without progress ({DEFAULT_STALL_TIMEOUT_S:g}; raise it "
                             "for a huge file without a data table)")
    parser.add_argument("--topic", type=topic_choice, action="append", default=None,
                        metavar="KIND=TOPIC",
                        help="ROS bag inputs: the topic of a stream (events, imu, frames, "
                             "camera_info, twist, ground_truth), e.g. --topic events=/dvs/events; "
                             "KIND=none skips it (default: found by message type; `spikefuse "
                             "inspect BAG` lists them)")


def reader_options(src: str | Path, args) -> dict:
    """Reader keyword arguments from the input options every reading command has.

    Args:
        src: the input path.
        args: parsed options (``stall_timeout_s`` and ``topic``, when the command has them).

    Returns:
        ``{"stall_timeout_s": S}`` for an ``.aedat4`` input, ``{"topics": {kind: topic}}`` for
        a bag given ``--topic``, ``{"progress": bar}`` (the emulation's) for a video, else
        ``{}``.

    Raises:
        ValueError: for a ``--stall-timeout-s`` that is not positive, or ``--topic`` on an input
            that is not a bag (or a kind given twice).
    """
    out: dict = {}
    from spikefuse.events.video import VIDEO_SUFFIXES

    if Path(src).suffix.lower() in VIDEO_SUFFIXES:
        from spikefuse.cli.progress import FrameProgress

        out["progress"] = FrameProgress("emulate events", quiet=getattr(args, "quiet", False))
    topics = getattr(args, "topic", None)
    if topics:
        from spikefuse.events.rosbag import is_rosbag_path

        if not is_rosbag_path(src):
            raise ValueError(f"--topic is for ROS bag inputs; {src} is not one")
        chosen: dict[str, str | None] = {}
        for kind, topic in topics:
            if kind in chosen:
                raise ValueError(f"--topic {kind}= given twice")
            chosen[kind] = topic
        out["topics"] = chosen
    timeout = getattr(args, "stall_timeout_s", None)
    if timeout is None:
        return out
    if not timeout > 0:
        raise ValueError(f"--stall-timeout-s must be > 0; got {timeout:g}")
    if Path(src).suffix.lower() == ".aedat4":
        out["stall_timeout_s"] = float(timeout)
    return out
