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
        from spikefuse.events.staging import remove_stale_temps, temp_name

        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise ValueError(f"{self.path} exists; pass --overwrite to replace it")
        self.fps = float(fps)
        self.overwrite = bool(overwrite)
        remove_stale_temps(self.path)
        self._tmp = temp_name(self.path, ".mp4")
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
        from spikefuse.events.staging import publish

        self._writer.release()
        self._writer = None
        publish(self._tmp, self.path, self.overwrite)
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


SIM_KERNEL_MODULES = ("spikefuse.sim.render", "spikefuse.sim.drone", "spikefuse.events.emulate")
"""The modules of the simulator's numba kernels (compiled on the first run, then cached)."""


def warm_up(cfg, quiet: bool = False) -> float:
    """Compiles the simulator's kernels before a timed run when numba has not cached them.

    Announces the compile on stderr (unless ``quiet``) and simulates a tiny run in memory
    (the same world, 64×48 px, 0.05 s), so the real run's progress bar and its per-second
    figure measure simulation, not the one-off compile.

    Args:
        cfg: the run's :class:`~spikefuse.sim.simulate.SimConfig`.
        quiet: say nothing.

    Returns:
        The seconds spent compiling (0 when every kernel was cached).
    """
    import importlib

    from spikefuse.cli.progress import announce_compile
    from spikefuse.sim.simulate import load_sim_config, simulate

    modules = [importlib.import_module(m) for m in SIM_KERNEL_MODULES]
    if not announce_compile("the simulator's", *modules, quiet=quiet):
        return 0.0
    t0 = time.perf_counter()
    tiny = load_sim_config((), base=cfg, seconds=min(cfg.seconds, 0.05), width=64, height=48)
    simulate(tiny, None, progress=False)
    return time.perf_counter() - t0


def check_run_size(cfg, memory_bytes: int | None = None) -> None:
    """Refuses a run whose schedules alone (one int64 per epoch, frame, IMU sample and control
    tick) would not fit in this machine's memory, before anything is written.

    Args:
        cfg: the run's settings (``seconds``, ``epoch_us``, ``fps``, ``control_hz``, ``imu``).
        memory_bytes: the memory to compare with (default: this machine's physical memory).

    Raises:
        ValueError: naming ``--seconds`` and the sizes.
    """
    if memory_bytes is None:
        try:
            memory_bytes = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            return
    rates = (1e6 / cfg.epoch_us, cfg.fps, cfg.control_hz, cfg.imu.gyro_rate_hz,
             cfg.imu.accel_rate_hz, cfg.depth.fps)
    need = 8.0 * 4 * cfg.seconds * sum(float(r) for r in rates)  # a few arrays of each
    if need > memory_bytes:
        raise ValueError(f"--seconds {cfg.seconds:g}: the run's schedules alone would need "
                         f"{need / 1e9:,.0f} GB of memory, more than this machine's "
                         f"{memory_bytes / 1e9:,.0f} GB; simulate fewer seconds")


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
    check_run_size(cfg)
    quiet = bool(getattr(args, "quiet", False))
    show = not (args.no_progress or quiet)
    compile_s = warm_up(cfg, quiet)
    video = Mp4Writer(video_path, cfg.fps, overwrite=args.overwrite) if video_path else None
    stats: dict = {}
    start = time.perf_counter()
    try:
        rec = simulate(cfg, out, progress=show, overwrite=args.overwrite,
                       on_frame=video, stats=stats,
                       compression=None if args.compression == "none" else args.compression)
    except BaseException:
        if video is not None:
            video.abort()
        raise
    try:
        written_video = video.close() if video is not None else None
    except BaseException:
        rec.close()
        if not args.overwrite:  # this run's new recording: all outputs or none
            out.unlink(missing_ok=True)
        raise
    elapsed = time.perf_counter() - start
    with rec:
        n_events = rec.num_events
        n_frames = 0 if rec.frames is None else len(rec.frames)
    setup = stats.get("setup_s", 0.0)
    per_s = (elapsed - setup) / cfg.seconds
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB): {n_events} events, {n_frames} "
          f"frames, {stats.get('renders', 0)} renders, {cfg.seconds:g} s simulated in "
          f"{elapsed:.1f} s ({setup:.1f} s world set-up, then {per_s:.2f} s per simulated s)"
          + (f"; {compile_s:.1f} s compiling before, not counted" if compile_s else ""))
    if written_video is not None:
        print(f"wrote {written_video}")
    print(f"settings: world={cfg.world} trajectory={cfg.trajectory.kind} "
          f"prey_speed={cfg.trajectory.speed_m_s} m/s predator={cfg.predator.kind} "
          f"size={cfg.width}x{cfg.height} seed={cfg.seed}"
          + ("" if cfg.prey else " (no prey)"), file=sys.stderr)
    return 0


__all__ = ["HELP", "Mp4Writer", "add_arguments", "add_sim_arguments", "config_from_args",
           "run"]
