"""Train, validate or test a spikefuse system with LightningCLI.

Systems (``model.class_path``) and their data (``data.class_path``):

- ``spikefuse.lit.DetectorModule`` with ``spikefuse.detect.data.DroneVideoDataModule``
  (``configs/detector/*.yaml`` + ``configs/data/*.yaml``);
- ``spikefuse.lit.FilterModule`` with ``spikefuse.lit.RecordingDataModule``
  (``configs/filter/*.yaml``: both in one file);
- ``spikefuse.lit.SpikeFuseModule`` with ``spikefuse.lit.RecordingDataModule`` and
  ``frames: true`` (``configs/joint/*.yaml``).

Examples (from the repository root)::

    python train/train.py fit --config configs/detector/fcos_tiny.yaml \\
        --config configs/data/drone_videos.yaml --config configs/trainer/cpu.yaml
    python train/train.py fit --config configs/filter/finetune.yaml \\
        --config configs/trainer/cpu.yaml
    python train/train.py fit --config configs/joint/default.yaml \\
        --config configs/trainer/cpu.yaml
    python train/train.py fit ... --ckpt_path runs/.../checkpoints/last.ckpt  # resume
    python train/train.py validate ... --ckpt_path best.ckpt

Per-system defaults (each can be overridden on the command line): checkpoints keep the best
epoch by the system's metric and ``last.ckpt`` — ``val/centre_acc`` (detector),
``val/f1`` (filter: the harmonic mean of the accuracy within 50 px and the hit rate, the share
of visible epochs with an output within 50 px; the accuracy alone rewards a filter that hardly
ever answers), ``val/fused_f1`` (joint, the same for the fused output) — and CSV logs go under
``runs/<system>/``. The joint system optimizes manually (two
optimizers), which the Trainer's gradient clipping does not support: its
``trainer.gradient_clip_val`` is handed to the system's own ``gradient_clip_val``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import lightning as L
from jsonargparse import Namespace
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import spikefuse.lit  # noqa: E402,F401  (the systems' class paths resolve through it)

LOGGER_DEFAULT = {"save_dir": "runs", "name": "detector"}
TRAINER_DEFAULTS = {
    "logger": {"class_path": "lightning.pytorch.loggers.CSVLogger",
               "init_args": dict(LOGGER_DEFAULT)},
    "enable_progress_bar": True,
    "log_every_n_steps": 10,
}

SYSTEM_DEFAULTS = {
    "DetectorModule": {"monitor": "val/centre_acc", "name": "detector",
                       "filename": "epoch{epoch:03d}-centre{val/centre_acc:.3f}"},
    "FilterModule": {"monitor": "val/f1", "name": "filter",
                     "filename": "epoch{epoch:03d}-f1{val/f1:.3f}"},
    "SpikeFuseModule": {"monitor": "val/fused_f1", "name": "joint",
                        "filename": "epoch{epoch:03d}-fused_f1{val/fused_f1:.3f}"},
}
"""Checkpoint metric, file name and log folder per system (by class name)."""


def _class_of(class_path: str | None):
    if not class_path:
        return None
    module, _, name = class_path.rpartition(".")
    try:
        return getattr(__import__(module, fromlist=[name]), name)
    except (ImportError, AttributeError):
        return None


class SpikefuseCLI(LightningCLI):
    """LightningCLI over every spikefuse system, with a ModelCheckpoint always present
    (``--checkpoint.*`` to change it; its monitor and file name default to the system's)."""

    def add_arguments_to_parser(self, parser) -> None:
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults({
            "checkpoint.monitor": None,
            "checkpoint.mode": "max",
            "checkpoint.save_last": True,
            "checkpoint.save_top_k": 1,
            "checkpoint.filename": None,
            "checkpoint.auto_insert_metric_name": False,
        })

    def before_instantiate_classes(self) -> None:
        cfg = self.config.get(str(self.subcommand), self.config)
        model = cfg.get("model")
        class_path = model.get("class_path") if isinstance(model, Namespace) else None
        cls = _class_of(class_path)
        defaults = SYSTEM_DEFAULTS.get(getattr(cls, "__name__", ""), None)
        ckpt = cfg.get("checkpoint")
        if defaults is not None and ckpt is not None:
            if ckpt.get("monitor") is None:
                ckpt["monitor"] = defaults["monitor"]
                if ckpt.get("filename") is None:
                    ckpt["filename"] = defaults["filename"]
            logger = cfg.get("trainer", Namespace()).get("logger")
            if isinstance(logger, Namespace) and str(logger.get("class_path", "")).endswith(
                    "CSVLogger"):
                args = logger.get("init_args", Namespace())
                if args.get("save_dir") == LOGGER_DEFAULT["save_dir"] and \
                        args.get("name") == LOGGER_DEFAULT["name"]:
                    args["name"] = defaults["name"]
        trainer_cfg = cfg.get("trainer")
        if ckpt is not None and trainer_cfg is not None and trainer_cfg.get("fast_dev_run"):
            ckpt["save_last"] = False  # a smoke run writes no checkpoint (Lightning still
            ckpt["save_top_k"] = 0     # saved 'last' into the working directory)
        if getattr(cls, "clips_own_gradients", False):
            trainer = cfg.get("trainer")
            clip = trainer.get("gradient_clip_val") if trainer is not None else None
            if clip:
                if model.init_args.get("gradient_clip_val") is None:
                    model.init_args["gradient_clip_val"] = float(clip)
                trainer["gradient_clip_val"] = None


def main(args: list[str] | None = None, run: bool = True) -> SpikefuseCLI:
    """Runs the CLI (``args`` as on the command line; ``None`` reads ``sys.argv``); with
    ``run=False`` only parses and instantiates (no subcommand in ``args``)."""
    return SpikefuseCLI(
        L.LightningModule,
        L.LightningDataModule,
        trainer_defaults=TRAINER_DEFAULTS,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_kwargs={"overwrite": True},
        args=args,
        run=run,
    )


def _run(argv: list[str] | None) -> int:
    main(argv)
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(_run, "train.py"))
