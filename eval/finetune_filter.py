"""Hard-coded vs calibrated vs fine-tuned ego-motion filter on held-out simulated sequences.

For each world (sparse and dense forest) and self-velocity noise (0 and 30 %, the paper's
``V·(1 ± n/100)`` model), the script

1. simulates (``spikefuse.sim.simulate``, cached in ``--out``) prey-free runs for calibration
   (seeds 100–101), prey runs for fine-tuning (1–6), prey runs for validation (7–10) and
   held-out prey runs for the test (11–16) — every run its own forest layout (the seed), the same
   scenario: a close prey (0.5 m, 2 m ahead) zigzagging at 6 m/s across the view while the
   predator sweeps its yaw sinusoidally (peak 0.5 rad/s, period 2 s), 2 s per run;
2. scores, on the held-out runs, the **hard-coded** filter (the default tables ``V[k] = k``,
   ``D[k] = floor(exp(0.4k)) − 1``), the **calibrated** one (``spikefuse.snn.calibrate`` on
   the prey-free runs, 99 % quantile) and the **fine-tuned** one (``spikefuse.lit.FilterModule``
   initialized with the calibrated tables, trained with surrogate gradients on the prey runs
   and the prey-free runs for ``--steps`` Adam steps of ``--batch-size`` epochs, validated on
   the validation runs before training and every ``--val-every`` steps; the state with the best
   validation accuracy among those whose validation hit rate is at least the start's is kept
   (``--select accuracy``; ``--select f1``: the best F1) — the calibrated start included, so
   the test runs never choose);
3. prints a table and writes ``results.json`` (with the validation history).

Filter settings: span 10, θ = 0, histogram bins of 10 px, ``Δ_v = 0.05`` px per velocity bin
(the scene sweeps at most ≈0.45 px per 3.78 ms epoch here, all in bin 0 with the default
``Δ_v = 1`` px, where no velocity table can act — the setting the project's sim tests use).

Metrics (docs/design.md, radius ``--radius`` px, each output scored at its epoch's end):
``accuracy`` = outputs within the radius / outputs (an output while the prey is out of view is
wrong); ``hit`` = visible epochs with an output within the radius / visible epochs;
``F1`` = the harmonic mean of accuracy and hit; ``tracking`` = visible epochs at which the
latest output so far is within the radius; ``false alarm`` = epochs without the prey that have
an output.

Example (the numbers in the project's notes)::

    python eval/finetune_filter.py --out runs/finetune_filter --size 320x240 --seconds 2

``--simulate-only`` writes the recordings and stops (``configs/filter/*.yaml`` and
``configs/joint/*.yaml`` train on them).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import lightning as L

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

WORLDS = ("sparse-forest", "dense-forest")
NOISES = (0.0, 30.0)
FILTERS = ("hard-coded", "calibrated", "fine-tuned")
SELECT = ("f1", "accuracy")


def parse_seeds(text: str) -> list[int]:
    """``"1-4"`` or ``"1,2,5"`` → a list of seeds."""
    out: list[int] = []
    for part in str(text).split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    if not out:
        raise ValueError(f"no seeds in {text!r}")
    return out


def scenario(world: str, noise_percent: float, seed: int, prey: bool, size: tuple[int, int],
             seconds: float):
    """The simulated scenario of one run (module notes)."""
    from spikefuse.sim.simulate import load_sim_config

    return load_sim_config(
        [], world=world, width=size[0], height=size[1], seconds=seconds, seed=seed, prey=prey,
        self_velocity_noise_percent=noise_percent,
        trajectory=dict(kind="zigzag", speed_m_s=6.0, start_distance_m=2.0,
                        zigzag_angle_deg=80.0, cone_deg=10.0, start_elevation_deg=5.0,
                        start_spread_deg=10.0),
        predator=dict(kind="sinusoidal-yaw", yaw_rate_rad_s=0.5, period_s=2.0))


def run_path(out: Path, world: str, noise: float, seed: int, prey: bool,
             size: tuple[int, int], seconds: float) -> Path:
    """The cached recording of one run, simulated when missing (or made with other settings)."""
    from spikefuse.events import open_recording
    from spikefuse.sim.simulate import simulate

    cfg = scenario(world, noise, seed, prey, size, seconds)
    tag = f"{world}_{size[0]}x{size[1]}_{seconds:g}s_n{noise:g}_{'prey' if prey else 'free'}"
    path = out / "recordings" / f"{tag}_{seed}.h5"
    want = json.dumps(cfg.to_dict(), sort_keys=True)
    if path.is_file():
        with open_recording(path) as rec:
            if json.dumps(json.loads(rec.provenance.get("config", "{}")), sort_keys=True) == want:
                return path
    path.parent.mkdir(parents=True, exist_ok=True)
    simulate(cfg, path, progress=False, overwrite=True).close()
    return path


def base_config(size: tuple[int, int]):
    """The hard-coded filter's settings (module notes)."""
    from spikefuse.snn import FilterConfig

    return FilterConfig(height=size[1], width=size[0], velocity_step_px=0.05, hist_bin=10)


class _KeepBest(L.Callback):
    """Keeps the filter state with the best validation score; the validation before training
    is included, so the start competes.

    Args:
        beta: ``select="f1"``: the score is the F-beta of accuracy and hit rate (1: F1).
        select: ``"f1"``, or ``"accuracy"``: the score is the accuracy, among the states whose
            hit rate is at least the start's (a quieter filter is not a better one).
    """

    def __init__(self, beta: float = 1.0, select: str = "f1") -> None:
        if select not in SELECT:
            raise ValueError(f"select must be one of {SELECT}; got {select!r}")
        self.beta = float(beta)
        self.select = select
        self.best: tuple[float, int, dict] | None = None
        self.history: list[tuple[int, dict]] = []

    def score(self, m: dict) -> float:
        """The selection score of validation metrics ``m`` (−1 for an ineligible state)."""
        from spikefuse.metrics import f_beta

        acc, hit = m.get("accuracy", float("nan")), m.get("hit_rate", float("nan"))
        if self.select == "accuracy":
            start_hit = self.history[0][1].get("hit_rate", float("nan"))
            score = acc if hit >= start_hit else float("nan")
        else:
            score = f_beta(acc, hit, self.beta)
        return -1.0 if score != score else float(score)

    def on_validation_end(self, trainer, module) -> None:
        m = {k[4:]: float(v) for k, v in trainer.callback_metrics.items()
             if k.startswith("val/")}
        self.history.append((int(trainer.global_step), m))
        score = self.score(m)
        if self.best is None or score > self.best[0]:
            state = {k: v.detach().clone() for k, v in module.filter.state_dict().items()}
            self.best = (score, int(trainer.global_step), state)


def finetune(train: list[Path], val: list[Path], init_cfg, steps: int, batch_size: int,
             lr: float, seed: int, workers: int = 1, val_every: int = 50,
             select_beta: float = 1.0, select: str = "f1", **module_kwargs):
    """Fine-tunes a FilterModule started from ``init_cfg`` on ``train`` for ``steps`` steps,
    validating on ``val`` before training and every ``val_every`` steps, and keeps the state
    with the best validation score (:class:`_KeepBest`: ``select``, ``select_beta``).

    Returns:
        ``(module with the best state, {"seconds", "best_step", "history"})``.
    """
    from spikefuse.lit import FilterModule, RecordingDataModule

    L.seed_everything(seed, verbose=False)
    dm = RecordingDataModule(recordings=[str(p) for p in train],
                             val_recordings=[str(p) for p in val], epoch_us=init_cfg.epoch_us,
                             batch_size=batch_size, eval_batch_size=32, num_workers=workers,
                             chunk_epochs=16, shuffle_buffer=128, seed=seed)
    module = FilterModule(height=init_cfg.height, width=init_cfg.width,
                          init_config=init_cfg.to_dict(), lr=lr, **module_kwargs)
    keep = _KeepBest(select_beta, select)
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=steps, max_epochs=-1,
                        val_check_interval=val_every, check_val_every_n_epoch=None,
                        logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0,
                        callbacks=[keep])
    t0 = time.perf_counter()
    trainer.validate(module, datamodule=dm, verbose=False)
    trainer.fit(module, datamodule=dm)
    seconds = time.perf_counter() - t0
    module.filter.load_state_dict(keep.best[2])
    return module, {"seconds": seconds, "best_step": keep.best[1], "history": keep.history}


def compare(out: Path, world: str, noise: float, args) -> list[dict]:
    """One (world, noise) condition: the three filters on the held-out runs."""
    from spikefuse.lit.filter import evaluate_filter
    from spikefuse.snn.calibrate import calibrate
    from spikefuse.snn.module import EgoMotionFilter

    size, secs = args.size, args.seconds

    def paths(seeds, prey):
        return [run_path(out, world, noise, s, prey, size, secs) for s in seeds]

    t0 = time.perf_counter()
    free = paths(args.calib_seeds, False)
    train = paths(args.train_seeds, True)
    val = paths(args.val_seeds, True)
    test = paths(args.test_seeds, True)
    sim_s = time.perf_counter() - t0
    base = base_config(size)
    t0 = time.perf_counter()
    cal = calibrate(free, base, quantile=0.99)
    cal_s = time.perf_counter() - t0
    module, ft = finetune(train + free, val, cal, args.steps, args.batch_size, args.lr,
                          args.seed, args.workers, args.val_every, args.select_beta,
                          args.select, silence_weight=args.silence_weight,
                          clutter_weight=args.clutter_weight, radius_px=args.radius)
    filters = {"hard-coded": EgoMotionFilter(base), "calibrated": EgoMotionFilter(cal),
               "fine-tuned": module.filter}
    rows = []
    for name, filt in filters.items():
        scores = evaluate_filter(filt, [str(p) for p in test], radius_px=args.radius)
        rows.append({"world": world, "noise_percent": noise, "filter": name, **scores})
    learned = module.filter.effective_parameters()
    rows[-1]["learned"] = {k: v.tolist() for k, v in learned.items()}
    rows[1]["learned"] = {"velocity_table": list(cal.velocity_table),
                          "depth_table": list(cal.depth_table), "threshold": cal.threshold}
    rows[-1]["best_step"] = ft["best_step"]
    rows[-1]["validation"] = ft["history"]
    for r in rows:
        r["timing_s"] = {"simulate": sim_s, "calibrate": cal_s, "finetune": ft["seconds"]}
    return rows


def format_table(rows: list[dict], radius: float) -> str:
    """The results as a text table."""
    head = (f"{'world':<15}{'noise':>6}  {'filter':<12}{'outputs':>8}{'accuracy':>10}"
            f"{'hit':>8}{'F1':>8}{'tracking':>10}{'false alarm':>13}")
    lines = [f"accuracy within {radius:g} px on held-out sequences", head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['world']:<15}{r['noise_percent']:>5g}%  {r['filter']:<12}"
                     f"{r['outputs']:>8.0f}{r['accuracy']:>10.1%}{r['hit_rate']:>8.1%}"
                     f"{r['f1']:>8.3f}{r['tracking_accuracy']:>10.1%}{r['false_alarm']:>13.1%}")
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line (``argv``; ``None`` reads ``sys.argv``), ``size`` parsed to ``(W, H)``."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/finetune_filter", help="cache and results folder")
    p.add_argument("--size", default="320x240", help="sensor WxH (320x240)")
    p.add_argument("--seconds", type=float, default=2.0, help="seconds per run (2)")
    p.add_argument("--worlds", nargs="+", default=list(WORLDS))
    p.add_argument("--noise", nargs="+", type=float, default=list(NOISES),
                   help="self-velocity noise in %% (0 30)")
    p.add_argument("--calib-seeds", type=parse_seeds, default=parse_seeds("100-101"))
    p.add_argument("--train-seeds", type=parse_seeds, default=parse_seeds("1-6"))
    p.add_argument("--val-seeds", type=parse_seeds, default=parse_seeds("7-10"),
                   help="prey runs that select the fine-tuning checkpoint (7-10)")
    p.add_argument("--test-seeds", type=parse_seeds, default=parse_seeds("11-16"))
    p.add_argument("--steps", type=int, default=300, help="fine-tuning optimizer steps (300)")
    p.add_argument("--batch-size", type=int, default=16, help="epochs per step (16)")
    p.add_argument("--lr", type=float, default=0.003, help="Adam learning rate (0.003)")
    p.add_argument("--val-every", type=int, default=25,
                   help="validate (and keep the best state) every N steps (25)")
    p.add_argument("--seed", type=int, default=0, help="fine-tuning seed (0)")
    p.add_argument("--silence-weight", type=float, default=1.0,
                   help="FilterModule's silence_weight: the loss on epochs without the prey (1)")
    p.add_argument("--clutter-weight", type=float, default=0.0,
                   help="FilterModule's clutter_weight: the loss on layer-3 spikes farther than "
                        "--radius from the prey (0)")
    p.add_argument("--select", choices=SELECT, default="accuracy",
                   help="keep the state with the best validation accuracy among those with at "
                        "least the start's hit rate (accuracy, the default), or the best "
                        "validation F-beta of accuracy and hit rate (f1)")
    p.add_argument("--select-beta", type=float, default=1.0,
                   help="keep the state with the best validation F-beta of accuracy and hit "
                        "rate (1 = F1; < 1 weighs accuracy more)")
    p.add_argument("--workers", type=int, default=1, help="data loader workers (1)")
    p.add_argument("--radius", type=float, default=50.0, help="accuracy radius px (50)")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--simulate-only", action="store_true",
                   help="only write the recordings (e.g. for configs/filter/*.yaml)")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps must be ≥ 1 (the fine-tuned row needs training); got {args.steps}")
    if not (math.isfinite(args.radius) and args.radius > 0):
        p.error(f"--radius must be a finite number > 0; got {args.radius}")
    from spikefuse.sim.simulate import parse_size

    args.size = parse_size(args.size)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.simulate_only:
        for world in args.worlds:
            for noise in args.noise:
                for seeds, prey in ((args.calib_seeds, False), (args.train_seeds, True),
                                    (args.val_seeds, True), (args.test_seeds, True)):
                    for s in seeds:
                        print(run_path(out, world, noise, s, prey, args.size, args.seconds))
        return 0
    rows: list[dict] = []
    for world in args.worlds:
        for noise in args.noise:
            t0 = time.perf_counter()
            rows += compare(out, world, noise, args)
            print(format_table(rows[-3:], args.radius).split("\n", 3)[-1],
                  f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    print()
    print(format_table(rows, args.radius))
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()}
    (out / "results.json").write_text(json.dumps({"settings": settings, "rows": rows},
                                                 indent=2))
    print(f"\nresults in {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "finetune_filter.py"))
