"""Design-space exploration (the paper's section 3.3): run a sweep, then report it.

    python eval/dse.py --config configs/dse/span.yaml --out out/dse/span --jobs 2
    python eval/dse.py --config configs/dse/span.yaml --out out/dse/span --shard 3/8  # array job
    python eval/dse.py --config configs/dse/span.yaml --out out/dse/span --report-only
    python eval/dse.py --config configs/dse/span.yaml --out out/dse/span --ray --jobs 8
    python eval/dse.py --config configs/dse/span.yaml --out out/dse/span --ray auto --jobs 64

With ``--ray`` each cell is a task on Ray (:func:`spikefuse.parallel.run_tasks`: a local
instance, or the cluster at an address); the rows, and their order in ``results.csv``, are the
process pool's. A cell that fails every attempt (``--retries``) is named on stderr and the
script exits 1; its row is missing, so running again retries it.

Cells (one setting on one sequence, :mod:`spikefuse.dse`) already in ``results.csv`` are
skipped, so an interrupted sweep resumes and shards can share a folder (each appends its rows;
give each shard its own ``--out`` on filesystems without append atomicity and concatenate the
CSVs). Then ``report.md`` and one figure per swept setting are written: accuracy (SNN-only,
CNN-only, fused; mean ± sd over replicates) against the setting, per source, and accuracy
against latency (Fig. 7's axes).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spikefuse import dse  # noqa: E402
from spikefuse.parallel import add_engine_arguments  # noqa: E402


def _group(rows: list[dict], key: str, others: list[str] = ()) -> dict:
    """rows → {(source group, value): [rows]} with sim worlds as their own groups, and one
    group per value of the ``others`` swept keys (e.g. each detector of a latency sweep)."""
    out: dict = {}
    for r in rows:
        group = r["sequence"].split("/")[0] if r["source"] == "sim" else "real videos"
        group = ", ".join([group] + [f"{k} {r[k]}" for k in others])
        out.setdefault((group, r[key]), []).append(r)
    return out


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def report(out: Path, sweep: dict) -> str:
    """Writes the figures and ``report.md`` from ``results.csv``; returns the markdown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    csv_path = out / "results.csv"
    with csv_path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    swept = [k for k in dse.GRID_KEYS if len(sweep["grid"].get(k, [None])) > 1] or ["span"]
    lines = [f"# DSE: {sweep['name']}", "", f"{len(rows)} cells from `{csv_path.name}`. Mean ± "
             "sd over replicates (sim seeds, real videos); accuracy = outputs within "
             f"{sweep.get('fixed', {}).get('radius_px', 50)} px.", ""]
    for key in swept:
        groups = _group(rows, key, [k for k in swept if k != key])
        sources = sorted({g for g, _ in groups})
        values = sorted({v for _, v in groups}, key=lambda v: (_num(v), str(v)))
        ncols = min(3, len(sources))
        nrows = -(-len(sources) // ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.8 * nrows),
                                 squeeze=False)
        for ax in axes.flat[len(sources):]:
            ax.set_visible(False)
        lines += [f"## Accuracy against `{key}`", "", f"![{key}]({key}.png)", "",
                  "| source | " + key + " | SNN | CNN-only | fused | CNN-only tracking | "
                  "fused tracking | fused/CNN-only outputs per s | n |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for ax, src in zip(axes.flat, sources, strict=False):
            for stream, colour in (("snn", "tab:orange"), ("cnn", "tab:green"),
                                   ("fused", "tab:red")):
                xs, ms, sds = [], [], []
                for i, v in enumerate(values):
                    sel = groups.get((src, v), [])
                    a = np.array([_num(r[f"{stream}_accuracy"]) for r in sel])
                    a = a[np.isfinite(a)]
                    if a.size:
                        xs.append(_num(v) if np.isfinite(_num(v)) else i)
                        ms.append(a.mean())
                        sds.append(a.std())
                ax.errorbar(xs, ms, yerr=sds, marker="o", capsize=3, color=colour,
                            label=stream)
            ax.set_title(src)
            ax.set_xlabel(key)
            ax.set_ylabel("accuracy")
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            for v in values:
                sel = groups.get((src, v), [])
                if not sel:
                    continue

                def ms(col: str, sel=sel) -> str:
                    a = np.array([_num(r[col]) for r in sel])
                    a = a[np.isfinite(a)]
                    return f"{a.mean():.3f} ± {a.std():.3f}" if a.size else "–"

                ratio = np.array([_num(r["fused_throughput_hz"]) / _num(r["cnn_throughput_hz"])
                                  for r in sel if _num(r["cnn_throughput_hz"]) > 0])
                rtxt = f"{np.median(ratio):.1f}×" if ratio.size else "–"
                lines.append(f"| {src} | {v} | {ms('snn_accuracy')} | {ms('cnn_accuracy')} | "
                             f"{ms('fused_accuracy')} | {ms('cnn_tracking')} | "
                             f"{ms('fused_tracking')} | {rtxt} | {len(sel)} |")
        fig.tight_layout()
        fig.savefig(out / f"{key}.png", dpi=110)
        plt.close(fig)
        lines.append("")
    # Fig. 7: accuracy against latency, every cell
    fig, ax = plt.subplots(figsize=(5.2, 4))
    for stream, lat_col, colour in (("snn", None, "tab:orange"),
                                    ("cnn", "cnn_latency_used_ms", "tab:green"),
                                    ("fused", "fused_latency_ms", "tab:red")):
        acc = np.array([_num(r[f"{stream}_accuracy"]) for r in rows])
        if lat_col is None:
            lat = np.array([_num(r["fused_latency_ms"]) * 0 + _num(r["epoch_ms"]) for r in rows])
        else:
            lat = np.array([_num(r[lat_col]) for r in rows])
        ok = np.isfinite(acc) & np.isfinite(lat) & (lat > 0)
        ax.scatter(lat[ok], acc[ok], s=14, alpha=0.5, color=colour, label=stream)
    ax.set_xscale("log")
    ax.set_xlabel("latency per output (ms; SNN: the epoch)")
    ax.set_ylabel("accuracy")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "accuracy_latency.png", dpi=110)
    plt.close(fig)
    lines += ["## Accuracy against latency (Fig. 7's axes)", "",
              "![accuracy vs latency](accuracy_latency.png)", ""]
    text = "\n".join(lines) + "\n"
    (out / "report.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", required=True, help="a configs/dse/*.yaml sweep")
    p.add_argument("--out", required=True, help="output folder (results.csv, report.md, …)")
    add_engine_arguments(p, "cells")
    p.add_argument("--tune", type=int, default=None, metavar="N",
                   help="search instead of the grid: Ray Tune tries N settings drawn from the "
                        "grid's values (every sequence each), --jobs trials at a time, on a "
                        "local Ray instance or --ray ADDRESS")
    p.add_argument("--tune-metric", default="fused_tracking", choices=dse.TUNE_METRICS,
                   help="what --tune maximises: its mean over the sequences (fused_tracking)")
    p.add_argument("--tune-seed", type=int, default=0, help="the search's seed (0)")
    p.add_argument("--shard", default=None, help="run only shard k/n of the cells")
    p.add_argument("--report-only", action="store_true", help="only write the report")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.jobs < 1:
        raise ValueError("--jobs must be ≥ 1")
    sweep = dse.load_sweep(args.config)
    out = Path(args.out)
    csv_path = out / "results.csv"
    sweep_path = out / "sweep.json"
    recorded = json.loads(json.dumps(sweep, default=str))
    if sweep_path.exists():
        if json.loads(sweep_path.read_text()) != recorded:
            raise ValueError(f"{out} holds a sweep with other settings ({sweep_path}); its rows "
                             "would be mixed into this report: use another --out")
    elif csv_path.exists():
        print(f"warning: {csv_path} predates sweep.json: its rows' settings cannot be checked",
              file=sys.stderr)
    if not args.report_only:
        out.mkdir(parents=True, exist_ok=True)
        sweep_path.write_text(json.dumps(recorded, indent=1))
    if args.tune is not None and not args.report_only:
        if args.shard is not None:
            raise ValueError("--tune searches the whole grid; it takes no --shard")
        _tune(args, sweep, out, csv_path)
        failures = []
    elif not args.report_only:
        cells = dse.shard(dse.expand_cells(sweep, dse.list_sequences(sweep)), args.shard)
        done = dse.read_done(csv_path)
        todo = [c for c in cells if c.cell_id not in done]
        print(f"sweep {sweep['name']}: {len(cells)} cells in this shard, {len(cells) - len(todo)}"
              f" done, {len(todo)} to run")
        # simulate each sim sequence once, before the cells that share it
        for seq in dict.fromkeys(c.sequence for c in todo):
            if seq.source == "sim":
                dse.ensure_sim_sequence(out, seq)
        from spikefuse.parallel import TaskFailure, run_tasks

        failures = []
        for _, row in run_tasks(todo, functools.partial(dse.CellRunner, str(out)),
                                jobs=args.jobs, ray=args.ray, retries=args.retries,
                                desc="cells", quiet=args.no_progress):
            if isinstance(row, TaskFailure):
                failures.append(row)
            else:
                dse.write_rows(csv_path, [row])
        if failures:
            print(f"{len(failures)} of {len(todo)} cells failed (their rows are missing; run "
                  "again to retry them):", file=sys.stderr)
            for f in failures:
                cell = todo[f.index]
                print(f"  {cell.sequence.name} {dict(cell.setting)}: {f.error}",
                      file=sys.stderr)
    if not csv_path.exists():
        raise ValueError(f"{csv_path} does not exist: run the sweep first")
    print(report(out, sweep))
    return 1 if not args.report_only and failures else 0


def _tune(args, sweep: dict, out: Path, csv_path: Path) -> None:
    """Runs the Ray Tune search and appends its rows (see ``--tune``)."""
    from spikefuse.parallel import ray_session

    for seq in dse.list_sequences(sweep):
        if seq.source == "sim":
            dse.ensure_sim_sequence(out, seq)
    with ray_session(True if args.ray is False else args.ray, args.jobs):
        trials = dse.tune_sweep(sweep, out, args.tune, args.tune_metric, jobs=args.jobs,
                                seed=args.tune_seed, done=dse.read_done(csv_path))
    for _, _, rows in trials:
        dse.write_rows(csv_path, rows)
    print(f"Ray Tune: {len(trials)} settings, mean {args.tune_metric} over the sequences:")
    for setting, score, _ in sorted(trials, key=lambda t: -t[1] if t[1] == t[1] else 1e9):
        print(f"  {score:.3f}  " + ", ".join(f"{k}={v}" for k, v in setting.items()))


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "dse.py"))
