"""Two chase-protocol folders (``eval/chase.py --out``) compared run by run.

    python eval/compare_chases.py out/chase out/chase_k4                  # fused against fused
    python eval/compare_chases.py out/chase out/chase --base-mode cnn     # CNN-only against fused

Runs are paired by world, trajectory and seed (the same prey path); for each world the table
gives the runs in which the second folder's chases kept the prey in view longer, shorter or as
long, the mean difference and the two-sided sign test's p (``spikefuse.sim.chase_report``).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spikefuse.sim.chase_report import PAIRED_COLUMNS, format_rows, paired_in_view  # noqa: E402


def read_rows(folder: Path, mode: str) -> list[dict]:
    """The ``results.csv`` rows of ``folder`` steered by ``mode``.

    Raises:
        ValueError: when the folder has no ``results.csv`` or no row of that mode.
    """
    path = folder / "results.csv"
    if not path.is_file():
        raise ValueError(f"{folder} has no results.csv (an eval/chase.py output folder?)")
    with path.open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r.get("mode") == mode]
    if not rows:
        raise ValueError(f"{path} has no {mode!r} chases")
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("base", type=Path, help="the baseline folder")
    p.add_argument("other", type=Path, help="the compared folder")
    p.add_argument("--base-mode", default="fused", choices=("cnn", "fused", "snn"))
    p.add_argument("--other-mode", default="fused", choices=("cnn", "fused", "snn"))
    args = p.parse_args(argv)
    pairs = paired_in_view(read_rows(args.base, args.base_mode),
                           read_rows(args.other, args.other_mode))
    if not pairs:
        raise ValueError("the two folders have no world, trajectory and seed in common")
    print(f"time in view, {args.other} ({args.other_mode}) against {args.base} "
          f"({args.base_mode}), run by run:")
    print(format_rows(pairs, PAIRED_COLUMNS))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except ValueError as exc:
        sys.exit(f"compare_chases.py: error: {exc}")
