"""``spikefuse demo``: the built-in end-to-end run of the event pipeline.

1. Renders built-in synthetic recordings (:mod:`spikefuse.snn.synthetic`): a textured scene swept
   by a known self-velocity, prey-free for calibration, and one with a small fast target.
2. Writes the target recording in the project's HDF5 format and inspects it.
3. Calibrates the filter's velocity and depth tables on the prey-free recordings.
4. Streams the HDF5 recording epoch by epoch through the event-driven filter with the default,
   the calibrated, and no velocity inhibition, and scores each against the ground truth.
5. Writes the per-epoch CSV and the layers video of the calibrated filter
   (``spikefuse filter``).

Every figure it prints is measured in the run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

HELP = "the built-in end-to-end demo"

_OUTPUTS = ("scene.h5", "filter_config.json", "outputs.csv", "layers.mp4")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    parser.add_argument("--seconds", type=float, default=1.0, help="recording length (1.0)")
    parser.add_argument("--size", default="346x260", help="sensor WxH in px (346x260)")
    parser.add_argument("--velocity", type=float, default=600.0,
                        help="horizontal self-velocity of the scene in px/s (600)")
    parser.add_argument("--radius", type=float, default=10.0,
                        help="accuracy radius in px for this small sensor (10)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the outputs of an earlier demo in the folder")


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must be WxH in px, e.g. 346x260; got {text!r}") from None
    if w < 32 or h < 32:
        raise ValueError(f"--size must be at least 32x32; got {text!r}")
    return w, h


def run(args: argparse.Namespace) -> int:
    from spikefuse.cli import main as cli_main
    from spikefuse.cli.inspect_cmd import format_summary
    from spikefuse.events import open_recording
    from spikefuse.events.hdf5 import write_hdf5
    from spikefuse.metrics import score_outputs
    from spikefuse.snn import FilterConfig, StreamingFilter, calibrate
    from spikefuse.snn.streaming import epoch_inputs
    from spikefuse.snn.synthetic import SceneConfig, prey_free_scenes, render_scene

    width, height = _parse_size(args.size)
    if not 0.1 <= args.seconds <= 60:
        raise ValueError(f"--seconds must be in [0.1, 60]; got {args.seconds}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    existing = [name for name in _OUTPUTS if (out / name).exists()]
    if existing and not args.overwrite:
        raise ValueError(f"{out} already holds {', '.join(existing)}; pass --overwrite to "
                         "replace them")
    for name in existing:
        (out / name).unlink()
    duration_us = int(args.seconds * 1e6)
    v = float(args.velocity)
    clock = time.perf_counter()

    print(f"[1/5] rendering synthetic recordings at {width}×{height}, self-velocity {v:g} px/s")
    scene = dict(width=width, height=height)
    calib = prey_free_scenes([(v, 0.0), (0.5 * v, 0.0), (0.0, 0.5 * v)], seed=args.seed + 100,
                             duration_us=min(duration_us, 400_000), **scene)
    target = render_scene(SceneConfig(velocity_px_s=(v, 0.0), prey=True, seed=args.seed,
                                      duration_us=duration_us, **scene))

    print("[2/5] writing the HDF5 recording")
    h5 = write_hdf5(target.recording, out / "scene.h5")
    with open_recording(h5) as rec:
        print(format_summary({"path": str(h5), **rec.summary()}))

    print("[3/5] calibrating the inhibition tables on prey-free recordings")
    base = FilterConfig(height=height, width=width)
    calibrated = calibrate([s.recording for s in calib], base, quantile=0.99)
    print(f"      velocity table {list(base.velocity_table)} -> "
          f"{list(calibrated.velocity_table)}")
    (out / "filter_config.json").write_text(json.dumps(calibrated.to_dict(), indent=2))

    print("[4/5] streaming the recording through the filter")
    variants = (
        ("default tables", base, True),
        ("calibrated tables", calibrated, True),
        ("no velocity input", calibrated, False),
    )
    rows = []
    with open_recording(h5) as rec:
        for name, cfg, use_velocity in variants:
            filt = StreamingFilter(cfg)
            filt.warm_up()
            t_end, positions, found = [], [], []
            busy = 0.0
            for ep, v_h, v_v, depth in epoch_inputs(rec, cfg.epoch_us):
                if not use_velocity:
                    v_h = v_v = 0.0
                t0 = time.perf_counter()
                res = filt.process_epoch(ep.events, v_h, v_v, depth)
                busy += time.perf_counter() - t0
                t_end.append(ep.t_end_us)
                positions.append(res.position)
                found.append(bool(res.found))
            score = score_outputs(t_end, positions, found, rec.ground_truth,
                                  radius_px=args.radius, duration_us=rec.duration_us)
            rows.append((name, len(t_end) / busy, score))

    print("[5/5] writing the per-epoch CSV and the layers video (spikefuse filter)")
    status = cli_main(["filter", str(h5), "--out", str(out / "outputs.csv"),
                       "--video", str(out / "layers.mp4"),
                       "--config", str(out / "filter_config.json")])
    if status != 0:
        return status

    print()
    print(f"event pipeline on {args.seconds:g} s at {width}×{height} "
          f"({calibrated.epoch_us} µs epochs, accuracy within {args.radius:g} px)")
    header = (f"{'filter':<20}{'outputs/s':>11}{'found':>8}{'accuracy':>10}{'recall':>8}"
              f"{'median err px':>15}")
    print(header)
    print("-" * len(header))
    for name, rate, s in rows:
        print(f"{name:<20}{rate:>11,.0f}{s.outputs:>8}{s.accuracy:>10.1%}{s.recall:>8.1%}"
              f"{s.median_error_px:>15.1f}")
    print(f"\noutputs in {out}/: {', '.join(_OUTPUTS)}  ({time.perf_counter() - clock:.1f} s)")
    return 0

