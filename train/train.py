"""Train, validate or test a zoo detector with LightningCLI.

Examples (from the repository root)::

    python train/train.py fit --config configs/detector/fcos_tiny.yaml \\
        --config configs/data/drone_videos.yaml --config configs/trainer/cpu.yaml
    python train/train.py fit ... --ckpt_path runs/detector/.../checkpoints/last.ckpt  # resume
    python train/train.py validate ... --ckpt_path best.ckpt

Checkpoints (best by ``val/centre_acc`` and ``last.ckpt``) and CSV logs go under
``runs/detector/`` unless the trainer config says otherwise. Export the weights for
:func:`spikefuse.detect.load_detector` with ``DetectorModule.export_detector``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from spikefuse.detect.data import DroneVideoDataModule  # noqa: E402
from spikefuse.lit.detector import DetectorModule  # noqa: E402

TRAINER_DEFAULTS = {
    "logger": {"class_path": "lightning.pytorch.loggers.CSVLogger",
               "init_args": {"save_dir": "runs", "name": "detector"}},
    "enable_progress_bar": True,
    "log_every_n_steps": 10,
}


class DetectorCLI(LightningCLI):
    """LightningCLI with a ModelCheckpoint always present (``--checkpoint.*`` to change it)."""

    def add_arguments_to_parser(self, parser) -> None:
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults({
            "checkpoint.monitor": "val/centre_acc",
            "checkpoint.mode": "max",
            "checkpoint.save_last": True,
            "checkpoint.save_top_k": 1,
            "checkpoint.filename": "epoch{epoch:03d}-centre{val/centre_acc:.3f}",
            "checkpoint.auto_insert_metric_name": False,
        })


def main(args: list[str] | None = None, run: bool = True) -> DetectorCLI:
    """Runs the CLI (``args`` as on the command line; ``None`` reads ``sys.argv``); with
    ``run=False`` only parses and instantiates (no subcommand in ``args``)."""
    return DetectorCLI(
        DetectorModule,
        DroneVideoDataModule,
        trainer_defaults=TRAINER_DEFAULTS,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_kwargs={"overwrite": True},
        args=args,
        run=run,
    )


if __name__ == "__main__":
    main()
