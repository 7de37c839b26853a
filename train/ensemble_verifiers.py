"""Combine trained box verifiers into one verifier file (a geometric-mean ensemble).

    python train/ensemble_verifiers.py runs/verifier2/verifier.pt runs/verifier3/verifier.pt \
        --flip --save runs/verifier_ensemble.pt

Each member is a :func:`spikefuse.detect.verify.save_verifier` file (``train/train_verifier.py``
writes them); the result is a :class:`spikefuse.detect.verify.VerifierEnsemble` file
(:func:`~spikefuse.detect.verify.save_verifier_ensemble`) that every ``--verifier`` option and
:class:`~spikefuse.detect.infer.FrameDetector` read like a single verifier: a box's probability
is the geometric mean of the members' (and, with ``--flip``, of each crop's mirror image too).
Score it with ``python eval/detector_thresholds.py DETECTOR --verifier ENSEMBLE``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("members", nargs="+", help="verifier files (train/train_verifier.py --save)")
    p.add_argument("--save", required=True, help="the ensemble file to write")
    p.add_argument("--flip", action="store_true",
                   help="also score each crop's mirror image (test-time augmentation)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --save file")
    p.add_argument("--note", default="", help="a line kept in the file's meta (provenance)")
    args = p.parse_args(argv)

    from spikefuse.detect.verify import (
        BoxVerifier,
        VerifierEnsemble,
        load_verifier,
        save_verifier_ensemble,
    )

    save = Path(args.save)
    members = [Path(m) for m in args.members]
    if any(save.resolve() == m.resolve() for m in members if m.exists()):
        raise ValueError(f"--save {save} is one of the members; write the ensemble elsewhere")
    if save.exists() and not args.overwrite:
        raise ValueError(f"{save} exists; pass --overwrite to replace it")
    loaded = []
    for m in members:
        v = load_verifier(m)
        if not isinstance(v, BoxVerifier):
            raise ValueError(f"{m} is an ensemble already; list its members instead")
        loaded.append(v)
    ensemble = VerifierEnsemble(loaded, flip=args.flip)
    save_verifier_ensemble(ensemble, save, members=[str(m) for m in members], note=args.note)
    print(f"wrote {save}: {len(loaded)} verifiers{', with mirrored crops' if args.flip else ''}")
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "ensemble_verifiers.py"))
