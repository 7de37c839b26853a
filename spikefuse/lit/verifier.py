"""Training the detector's second stage (:class:`~spikefuse.detect.verify.BoxVerifier`).

:class:`VerifierModule` is the Lightning system around the plain ``BoxVerifier``: binary
cross-entropy on mined crops (:func:`spikefuse.detect.verify.mine_crops`), with the positives
weighted by ``pos_weight``. Validation logs ``val/loss``, ``val/accuracy`` (at probability 0.5),
``val/recall`` (positives kept) and ``val/rejection`` (negatives rejected).
:class:`CropDataset` serves the crops, with a random horizontal flip and brightness / contrast
jitter when augmenting.
"""

from __future__ import annotations

import math

import lightning as L
import numpy as np
import torch
from torch.utils.data import Dataset

from spikefuse.detect.data import photometric_jitter
from spikefuse.detect.verify import BoxVerifier


class CropDataset(Dataset):
    """Mined verifier crops as ``(crop float (3, S, S) in [0, 1], label float)``.

    Args:
        crops: ``(N, 3, S, S)`` uint8.
        labels: ``(N,)`` 0/1.
        augment: random flip and jitter.
        brightness: brightness jitter amplitude (added, ``[0, 1]`` units).
        contrast: contrast jitter amplitude (factor ``U(1 − c, 1 + c)``).
        seed: augmentation seed (per item: ``(seed, epoch, index)``).
    """

    def __init__(self, crops: torch.Tensor, labels: torch.Tensor, augment: bool = False,
                 brightness: float = 0.2, contrast: float = 0.2, seed: int = 0) -> None:
        if crops.ndim != 4 or crops.dtype != torch.uint8 or crops.shape[1] != 3:
            raise ValueError(f"crops must be uint8 (N, 3, S, S); got {crops.dtype} "
                             f"{tuple(crops.shape)}")
        if labels.shape != (crops.shape[0],):
            raise ValueError(f"labels must be ({crops.shape[0]},); got {tuple(labels.shape)}")
        if bool(((labels != 0) & (labels != 1)).any()):
            raise ValueError("labels must be 0 or 1")
        self.crops, self.labels = crops, labels.to(torch.float32)
        self.augment, self.brightness, self.contrast = bool(augment), brightness, contrast
        self.seed, self.epoch = int(seed), 0

    def __len__(self) -> int:
        return int(self.crops.shape[0])

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.crops[index].to(torch.float32) / 255.0
        if self.augment:
            rng = np.random.default_rng((self.seed, self.epoch, int(index)))
            if rng.random() < 0.5:
                x = torch.flip(x, dims=(2,))
            x = photometric_jitter(x, rng, self.brightness, self.contrast)
        return x, self.labels[index]


class VerifierModule(L.LightningModule):
    """Trains a :class:`BoxVerifier` (see the module notes).

    Args:
        crop_size: the verifier's crop side, px.
        context: crop window side over the box's longer side.
        min_side_px: smallest crop window side, px.
        width: channels of its first block.
        lr: AdamW learning rate at the start (cosine decay to 0 over the run, per step).
        weight_decay: AdamW weight decay.
        pos_weight: weight of the positives in the loss (> 0).
    """

    def __init__(self, crop_size: int = 64, context: float = 2.0, min_side_px: float = 32.0,
                 width: int = 16, lr: float = 0.002, weight_decay: float = 1e-4,
                 pos_weight: float = 1.0) -> None:
        super().__init__()
        for name, v in (("lr", lr), ("pos_weight", pos_weight)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0; got {v!r}")
        self.save_hyperparameters()
        self.model = BoxVerifier(crop_size, context, min_side_px, width)
        self.register_buffer("pos_weight", torch.tensor([float(pos_weight)]))
        self._val: list[torch.Tensor] = []

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        return self.model(crops)

    def _loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.binary_cross_entropy_with_logits(
            logits, labels, pos_weight=self.pos_weight)

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        x, y = batch
        loss = self._loss(self(x), y)
        self.log("train/loss", loss, prog_bar=True, batch_size=int(y.shape[0]))
        return loss

    def on_validation_epoch_start(self) -> None:
        self._val = []

    def validation_step(self, batch, batch_idx: int) -> None:
        x, y = batch
        logits = self(x)
        self.log("val/loss", self._loss(logits, y), batch_size=int(y.shape[0]))
        self._val.append(torch.stack([logits.detach(), y], dim=1))

    def on_validation_epoch_end(self) -> None:
        if not self._val:
            return
        v = torch.cat(self._val)
        called, pos = v[:, 0] >= 0, v[:, 1] > 0.5
        self.log("val/accuracy", (called == pos).float().mean(), prog_bar=True)
        if bool(pos.any()):
            self.log("val/recall", called[pos].float().mean())
        if bool((~pos).any()):
            self.log("val/rejection", (~called[~pos]).float().mean(), prog_bar=True)

    def configure_optimizers(self):
        opt = torch.optim.AdamW(self.parameters(), lr=self.hparams.lr,
                                weight_decay=self.hparams.weight_decay)
        steps = max(int(self.trainer.estimated_stepping_batches), 1)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def on_train_epoch_start(self) -> None:
        loader = self.trainer.train_dataloader
        ds = getattr(loader, "dataset", None)
        if isinstance(ds, CropDataset):
            ds.set_epoch(self.current_epoch)


__all__ = ["CropDataset", "VerifierModule"]
