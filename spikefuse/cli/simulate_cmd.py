"""``spikefuse simulate``: one synthetic predator–prey recording (HDF5 + an mp4 of the frames).

Example::

    spikefuse simulate --world sparse-forest --trajectory zigzag --seconds 5 --out run.h5

Settings compose in order: :class:`~spikefuse.sim.simulate.SimConfig`'s defaults, then each
``--config`` preset (``configs/sim/<name>.yaml`` or a YAML path), then the flags given.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import uuid
from pathlib import Path

from spikefuse.cli.inputs import finite_float

HELP = "simulate a predator-prey run in a synthetic world, write an HDF5 recording and an mp4"


def add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags shared by ``simulate`` and ``dataset`` (all default to "not given")."""
    parser.add_argument("--config", action="append", default=[], metavar="PRESET",
                        help="a preset (configs/sim/<name>.yaml or a YAML file); repeatable, "
                             "later ones override earlier ones")
    parser.add_argument("--size", default=None, metavar="WxH", help="sensor size, e.g. 640x480")
    parser.add_argument("--hfov", type=finite_float, default=None, metavar="DEG",
                        help="horizontal field of view in degrees (default 70)")
    parser.add_argument("--prey-speed", type=finite_float, default=None, metavar="M_S",
                        help="prey speed in m/s (1-10)")
    parser.add_argument("--prey-distance", type=finite_float, default=None, metavar="M",
                        help="prey start distance ahead of the predator (m)")
    parser.add_argument("--no-prey", action="store_true", help="a prey-free run")
    parser.add_argument("--predator", default=None, metavar="PROGRAM",
                        help="predator motion: hover, constant-yaw, yaw-sweep, sinusoidal-yaw, "
                             "forward, orbit, sinusoidal-pitch, strafe")
    parser.add_argument("--yaw-rate", type=finite_float, default=None, metavar="RAD_S",
                        help="(peak) yaw rate of the predator program (rad/s)")
    parser.add_argument("--predator-speed", type=finite_float, default=None, metavar="M_S",
                        help="speed of the forward/orbit/strafe programs (m/s)")
    parser.add_argument("--period", type=finite_float, default=None, metavar="S",
                        help="period of the sweeping programs (s)")
    parser.add_argument("--fps", type=finite_float, default=None, help="RGB frames per second")
    parser.add_argument("--depth-fps", type=finite_float, default=None,
                        help="depth maps per second (0: none)")
    parser.add_argument("--velocity-noise", type=finite_float, default=None, metavar="PERCENT",
                        help="the paper's V(1 ± noise/100) self-velocity noise, in %%")
    parser.add_argument("--no-events", action="store_true",
                        help="render frames and depth only (no DVS emulation)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", default=None,
                        help="world name (configs/worlds) or YAML path (default sparse-forest)")
    parser.add_argument("--trajectory", default=None,
                        help="prey trajectory: straight, sinusoid, zigzag, escape")
    parser.add_argument("--seconds", type=finite_float, default=None, help="simulated seconds")
    parser.add_argument("--seed", type=int, default=None, help="seed of everything random")
    parser.add_argument("--out", required=True, help="output .h5 recording")
    parser.add_argument("--video", default=None, metavar="MP4",
                        help="where to write the mp4 of the frames (default: beside --out)")
    parser.add_argument("--no-video", action="store_true", help="do not write the mp4")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing outputs")
    parser.add_argument("--compression", choices=("blosc-lz4", "gzip", "lzf", "none"),
                        default="blosc-lz4",
                        help="HDF5 compression (blosc-lz4: fastest; gzip: readable without "
                             "hdf5plugin)")
    add_sim_arguments(parser)


def config_from_args(args: argparse.Namespace, **extra):
    """The :class:`~spikefuse.sim.simulate.SimConfig` the flags describe.

    Args:
        args: parsed flags (``add_sim_arguments`` plus optionally world/trajectory/...).
        **extra: settings applied after the flags (e.g. ``world=``, ``seed=`` of a dataset).
    """
    from spikefuse.sim.simulate import load_sim_config, parse_size

    over: dict = {}
    traj: dict = {}
    pred: dict = {}
    depth: dict = {}
    for flag, key in (("world", "world"), ("seconds", "seconds"), ("seed", "seed"),
                      ("hfov", "hfov_deg"), ("fps", "fps"),
                      ("velocity_noise", "self_velocity_noise_percent")):
        v = getattr(args, flag, None)
        if v is not None:
            over[key] = v
    if getattr(args, "size", None):
        over["width"], over["height"] = parse_size(args.size)
    if getattr(args, "trajectory", None):
        traj["kind"] = args.trajectory
    if args.prey_speed is not None:
        traj["speed_m_s"] = args.prey_speed
    if args.prey_distance is not None:
        traj["start_distance_m"] = args.prey_distance
    if args.predator is not None:
        pred["kind"] = args.predator
    if args.yaw_rate is not None:
        pred["yaw_rate_rad_s"] = args.yaw_rate
    if args.predator_speed is not None:
        pred["speed_m_s"] = args.predator_speed
    if args.period is not None:
        pred["period_s"] = args.period
    if args.depth_fps is not None:
        depth["fps"] = args.depth_fps
    if args.no_prey:
        over["prey"] = False
    if args.no_events:
        over["events"] = False
    for key, sub in (("trajectory", traj), ("predator", pred), ("depth", depth)):
        if sub:
            over[key] = sub
    cfg = load_sim_config(args.config, **over)
    if extra:
        cfg = load_sim_config((), base=cfg, **extra)
    return cfg


class Mp4Writer:
    """Writes RGB frames to an mp4 (OpenCV, ``mp4v``) under a temporary name, renamed onto
    the target by :meth:`close` (so an interrupted run leaves no half video).

    Args:
        path: the ``.mp4`` to write.
        fps: frame rate.
        overwrite: replace an existing file.
    """

    def __init__(self, path: str | Path, fps: float, overwrite: bool = False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise ValueError(f"{self.path} exists; pass --overwrite to replace it")
        self.fps = float(fps)
        self._tmp = self.path.parent / f".{self.path.stem}.{uuid.uuid4().hex[:8]}.tmp.mp4"
        self._writer = None
        self.frames = 0

    def __call__(self, t_us: int, rgb) -> None:
        import cv2

        if self._writer is None:
            h, w = rgb.shape[:2]
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"),
                                           self.fps, (w, h))
            if not self._writer.isOpened():
                raise ValueError(f"OpenCV cannot write the mp4 video {self.path} "
                                 f"({w}×{h} frames)")
        self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> Path | None:
        """Finishes the video; returns its path (``None`` when no frame was written)."""
        if self._writer is None:
            return None
        self._writer.release()
        self._writer = None
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Drops the partial video."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        try:
            self._tmp.unlink()
        except FileNotFoundError:
            pass


def run(args: argparse.Namespace) -> int:
    from spikefuse.cli.outputs import check_output
    from spikefuse.sim.simulate import simulate

    out = Path(args.out)
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"--out must end in .h5 or .hdf5; got {out.name}")
    if out.exists() and not args.overwrite:
        raise ValueError(f"{out} exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise ValueError(f"the folder {out.parent} does not exist")
    if args.video is not None and args.no_video:
        raise ValueError("--video and --no-video contradict each other")
    video_path = None if args.no_video else Path(args.video or out.with_suffix(".mp4"))
    if video_path is not None:  # an .mp4, so never the .h5 recording itself
        check_output(video_path, args.overwrite, (".mp4",))
    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed must be ≥ 0; got {args.seed}")
    cfg = config_from_args(args)
    video = Mp4Writer(video_path, cfg.fps, overwrite=args.overwrite) if video_path else None
    stats: dict = {}
    start = time.perf_counter()
    try:
        rec = simulate(cfg, out, progress=not args.no_progress, overwrite=args.overwrite,
                       on_frame=video, stats=stats,
                       compression=None if args.compression == "none" else args.compression)
    except BaseException:
        if video is not None:
            video.abort()
        raise
    written_video = video.close() if video is not None else None
    elapsed = time.perf_counter() - start
    with rec:
        n_events = rec.num_events
        n_frames = 0 if rec.frames is None else len(rec.frames)
    setup = stats.get("setup_s", 0.0)
    per_s = (elapsed - setup) / cfg.seconds
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB): {n_events} events, {n_frames} "
          f"frames, {stats.get('renders', 0)} renders, {cfg.seconds:g} s simulated in "
          f"{elapsed:.1f} s ({setup:.1f} s world set-up, then {per_s:.2f} s per simulated s)")
    if written_video is not None:
        print(f"wrote {written_video}")
    print(f"settings: world={cfg.world} trajectory={cfg.trajectory.kind} "
          f"prey_speed={cfg.trajectory.speed_m_s} m/s predator={cfg.predator.kind} "
          f"size={cfg.width}x{cfg.height} seed={cfg.seed}"
          + ("" if cfg.prey else " (no prey)"), file=sys.stderr)
    return 0


__all__ = ["HELP", "Mp4Writer", "add_arguments", "add_sim_arguments", "config_from_args",
           "run"]
