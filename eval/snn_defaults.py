"""Measured figures of the chase's filter rules (:mod:`spikefuse.snn.defaults`).

Runs the event-driven filter (:class:`~spikefuse.snn.StreamingFilter`) with
:func:`~spikefuse.snn.defaults.chase_filter_config` and the chase's ``found``
(:func:`~spikefuse.snn.defaults.snn_found`) — and, for comparison, with ``FilterConfig``'s own
defaults (its ``found``: ``ΣS3 ≥ 1``) — over:

- **uniform noise**: the paper's 1.28 M events/s scaled to the sensor (``× W·H / (640·480)``;
  1,209 events per epoch at 320×240) at self-velocities 0, 150 and 500 px/s, and lower rates
  (1, 2, 5, 20 k events/s) at rest, where few isolated events can look compact;
- **prey-free moving runs** (simulator, sparse forest unless named): the ``prey-free`` preset
  (yaw sweep 0.6 rad/s), the chase's default motion without prey (sinusoidal yaw 0.5 rad/s),
  ``prey-free`` in the dense forest, forward flight at 3 m/s, constant yaw at 0.1, 1.5 and
  3 rad/s;
- **prey runs**: a zigzag prey (3 m/s) starting 1, 2, 4, 6, 8, 10 and 12 m ahead of a hovering
  predator (static view), the 6 m one again with the ``noisy-sensors`` preset, and 2–10 m
  ahead of a predator turning slowly (sinusoidal yaw, 0.2 rad/s peak).

It prints, per set, the share of epochs ``found`` (noise and prey-free: false positives) or,
for prey runs, of the epochs with the prey visible: ``found`` and ``hit`` (found with the
reported position inside the prey's box grown by ``hist_bin`` px).

Simulator seeds derive from ``--seed-base`` (``S``): prey-free preset ``S``, chase motion
``S+1``, dense forest ``S+2``, forward ``S+3``, yaw 0.1 ``S+60``, yaw 1.5 ``S+70``, yaw 3
``S+71``, static prey at ``d`` m ``S+d`` (1 m: ``S+81``, 12 m: ``S+92``, noisy sensors
``S+72``), turning prey ``S+20+d``; noise sets ``S+500`` … ``S+506``. The rules were calibrated
with ``--seed-base 100`` and checked with ``--seed-base 200``. Each run is simulated (about 3 s
of CPU each at 320×240) unless ``--cache`` already holds it. Example::

    python eval/snn_defaults.py --seed-base 200 --cache /tmp/snn_defaults
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402

PAPER_RATE_EV_S = 1.28e6
"""The paper's layer-1 event rate (events/s) at 640×480."""


def noise_rate(width: int, height: int) -> float:
    """The paper's 1.28 M events/s scaled to a ``width × height`` sensor (events/s)."""
    return PAPER_RATE_EV_S * width * height / (640 * 480)


def sim_runs(seed_base: int) -> list[tuple[str, str, list[str], dict]]:
    """``(name, kind, presets, overrides)`` of every simulated run; ``kind`` is ``"prey-free"``,
    ``"static"`` or ``"turning"``."""
    s = seed_base
    hover = {"predator": {"kind": "hover"}}
    runs = [
        ("prey-free preset (yaw sweep 0.6 rad/s)", "prey-free", ["prey-free"], {"seed": s}),
        ("chase motion, no prey (sin. yaw 0.5)", "prey-free", [],
         {"prey": False, "seed": s + 1,
          "predator": {"kind": "sinusoidal-yaw", "yaw_rate_rad_s": 0.5}}),
        ("prey-free preset, dense forest", "prey-free", ["prey-free"],
         {"world": "dense-forest", "seed": s + 2}),
        ("forward 3 m/s, no prey", "prey-free", [],
         {"prey": False, "seed": s + 3, "predator": {"kind": "forward", "speed_m_s": 3.0}}),
    ]
    for rate, off in ((0.1, 60), (1.5, 70), (3.0, 71)):
        runs.append((f"constant yaw {rate} rad/s, no prey", "prey-free", [],
                     {"prey": False, "seed": s + off,
                      "predator": {"kind": "constant-yaw", "yaw_rate_rad_s": rate}}))
    for d in (1, 2, 4, 6, 8, 10, 12):
        off = {1: 81, 12: 92}.get(d, d)
        runs.append((f"static view, prey from {d} m", "static", [],
                     {"seed": s + off, **hover,
                      "trajectory": {"kind": "zigzag", "start_distance_m": float(d)}}))
    runs.append(("static view, noisy-sensors, prey from 6 m", "static", ["noisy-sensors"],
                 {"seed": s + 72, **hover,
                  "trajectory": {"kind": "zigzag", "start_distance_m": 6.0}}))
    for d in (2, 4, 6, 8, 10):
        runs.append((f"turning 0.2 rad/s, prey from {d} m", "turning", [],
                     {"seed": s + 20 + d,
                      "predator": {"kind": "sinusoidal-yaw", "yaw_rate_rad_s": 0.2},
                      "trajectory": {"kind": "zigzag", "start_distance_m": float(d)}}))
    return runs


def recording_for(name: str, presets: list[str], overrides: dict, size: tuple[int, int],
                  seconds: float, cache: Path):
    """The run's recording, simulated into ``cache`` unless it is there already."""
    from spikefuse.events.readers import open_recording
    from spikefuse.sim.simulate import load_sim_config, simulate

    cfg = load_sim_config(presets, width=size[0], height=size[1], seconds=seconds, **overrides)
    stem = "".join(c if c.isalnum() else "_" for c in name)
    path = cache / f"{stem}_{size[0]}x{size[1]}_{seconds:g}s_seed{cfg.seed}.h5"
    if not path.exists():
        simulate(cfg, out_path=path, progress=False)
    return open_recording(path)


def score_recording(rec, cfg, hist_bin: int) -> dict[str, np.ndarray]:
    """Per epoch of a recording: the filter's ``found``, :func:`snn_found`, whether the prey is
    visible (at the epoch's start) and whether the position falls in its box ± ``hist_bin``."""
    from spikefuse.snn import StreamingFilter
    from spikefuse.snn.defaults import snn_found

    filt = StreamingFilter(cfg)
    gt = rec.ground_truth
    raw, chase, vis, inside = [], [], [], []
    for t_end, out in filt.run(rec):
        raw.append(bool(out.found))
        chase.append(snn_found(out))
        ok = False
        seen = False
        if gt is not None:
            st = gt.at(t_end - cfg.epoch_us)
            seen = st.visible
            if seen:
                x, y = out.position
                bx, by, bw, bh = st.box
                ok = (bx - hist_bin <= x <= bx + bw + hist_bin
                      and by - hist_bin <= y <= by + bh + hist_bin)
        vis.append(seen)
        inside.append(ok)
    return {k: np.asarray(v, dtype=bool) for k, v in
            (("raw", raw), ("chase", chase), ("visible", vis), ("inside", inside))}


def noise_found(cfg, rate_ev_s: float, v_h: float, epochs: int, seed: int,
                rule: bool) -> float:
    """Share of epochs of uniform noise (``rate_ev_s``, both polarities) found, at a constant
    horizontal self-velocity ``v_h`` px/s: :func:`snn_found` when ``rule``, else the filter's own
    ``found``."""
    from spikefuse.events.types import make_events
    from spikefuse.snn import StreamingFilter
    from spikefuse.snn.defaults import snn_found

    rng = np.random.default_rng(seed)
    n = int(rate_ev_s * cfg.epoch_us * 1e-6)
    filt = StreamingFilter(cfg)
    hits = 0
    for _ in range(epochs):
        ev = make_events(np.zeros(n, np.int64), rng.integers(0, cfg.width, n),
                         rng.integers(0, cfg.height, n), rng.integers(0, 2, n))
        out = filt.process_epoch(ev, v_h, 0.0, None)
        hits += bool(snn_found(out)) if rule else bool(out.found)
    return hits / epochs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed-base", type=int, default=200,
                   help="simulator seed base (100: calibration, 200: check; default 200)")
    p.add_argument("--size", default="320x240", help="sensor WxH (320x240)")
    p.add_argument("--seconds", type=float, default=1.5, help="simulated seconds per run (1.5)")
    p.add_argument("--hist-bin", type=int, default=10, help="layer-4 bin, px (10, the chase's)")
    p.add_argument("--noise-epochs", type=int, default=1000,
                   help="epochs per noise set (1000)")
    p.add_argument("--cache", default=None,
                   help="folder keeping the simulated recordings (default: a temporary one)")
    p.add_argument("--no-sim", action="store_true", help="noise sets only")
    args = p.parse_args(argv)

    from spikefuse.events.types import DEFAULT_EPOCH_US
    from spikefuse.snn.config import FilterConfig
    from spikefuse.snn.defaults import chase_filter_config

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        p.error(f"--size must be WxH, e.g. 320x240; got {args.size!r}")
    if args.seconds <= 0 or args.noise_epochs < 1:
        p.error("--seconds must be > 0 and --noise-epochs ≥ 1")
    tau = DEFAULT_EPOCH_US
    chase = chase_filter_config(w, h, tau, args.hist_bin)
    default = FilterConfig(width=w, height=h, epoch_us=tau, hist_bin=args.hist_bin)
    s = args.seed_base
    print(f"sensor {w}x{h}, tau {tau} us, hist_bin {args.hist_bin}, seed base {s}")
    print(f"chase filter: span {chase.span}, theta {chase.threshold:g}, dv {chase.velocity_step_px}"
          f" px, K_v {chase.k_v}, D = 0 ({chase.k_d + 1} bins), min_activity "
          f"{chase.min_activity}; found = snn_found (defaults)")
    print()
    print(f"{'noise set':44s} {'default found':>13s} {'chase found':>12s}")
    paper = noise_rate(w, h)
    sets = [(f"uniform {paper / 1e3:.0f} k ev/s, v = {v:g} px/s", paper, v)
            for v in (0.0, 150.0, 500.0)]
    sets += [(f"uniform {r / 1e3:g} k ev/s, v = 0", r, 0.0) for r in (1e3, 2e3, 5e3, 2e4)]
    for i, (label, rate, v) in enumerate(sets):
        seed = s + 500 + i
        f_def = noise_found(default, rate, v, args.noise_epochs, seed, rule=False)
        f_ch = noise_found(chase, rate, v, args.noise_epochs, seed, rule=True)
        print(f"{label:44s} {f_def:13.1%} {f_ch:12.1%}")
    if args.no_sim:
        return 0
    print()
    print(f"{'simulated run':44s} {'epochs':>6s} {'default found':>13s} {'default hit':>11s} "
          f"{'chase found':>12s} {'chase hit':>10s}")
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(args.cache) if args.cache else Path(tmp)
        cache.mkdir(parents=True, exist_ok=True)
        for name, kind, presets, over in sim_runs(s):
            rec = recording_for(name, presets, over, (w, h), args.seconds, cache)
            try:
                d = score_recording(rec, default, args.hist_bin)
                c = score_recording(rec, chase, args.hist_bin)
            finally:
                rec.close()
            if kind == "prey-free":
                print(f"{name:44s} {d['raw'].size:6d} {d['raw'].mean():13.1%} {'':>11s} "
                      f"{c['chase'].mean():12.1%}")
            else:
                v = c["visible"]
                print(f"{name:44s} {int(v.sum()):6d} {d['raw'][v].mean():13.1%} "
                      f"{(d['raw'] & d['inside'])[v].mean():11.1%} {c['chase'][v].mean():12.1%} "
                      f"{(c['chase'] & c['inside'])[v].mean():10.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
