"""The detector training system: a zoo detector (plain ``nn.Module``) under Lightning.

Metrics, logged under ``val/`` (and ``test/``) once per epoch:

- ``map_50``: COCO mAP at IoU 0.5 of the drone class (torchmetrics
  ``MeanAveragePrecision(iou_thresholds=[0.5])``, with pycocotools or faster_coco_eval as its
  backend). When torchmetrics or a backend is
  missing it is not computed; :data:`MAP_UNAVAILABLE` says why and the module warns once.
- ``centre_acc``: on frames with a drone, the fraction where the top-scoring drone box's centre
  is within ``centre_radius_px`` (default 50) of the true box centre, in the original frame's
  pixels (a frame with no predicted box counts as a miss, whatever its score); also per distance
  bin (``centre_acc_close`` / ``_medium`` / ``_distant``).
- ``precision``, ``recall``: drone-present detection per frame, a frame being called "drone" iff
  its top drone score is ≥ ``score_threshold``; ``false_alarm``: the fraction of frames without
  a drone called "drone"; ``false_alarm_negatives``: the same on the frames of the
  airplane/bird/helicopter videos only (the issue's selectivity target).
- ``called_centre_acc``: on frames with a drone, the fraction whose top drone box is a centre
  hit *and* called (score ≥ ``score_threshold``) — what the fusion gets from the CNN;
  ``detection_margin`` = ``called_centre_acc − false_alarm_negatives`` (a checkpoint metric that
  rewards finding drones and punishes calling birds and airplanes drones alike).
"""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path
from typing import Any, Literal

import lightning as L
import torch

from spikefuse.detect.data import DISTANCE_BINS, DRONE_LABEL, target_drone_boxes
from spikefuse.detect.infer import DEFAULT_SCORE_THRESHOLD
from spikefuse.detect.zoo import build_detector, load_detector, save_detector


def _map_backend() -> tuple[str | None, str | None]:
    """(backend, reason): the usable MeanAveragePrecision backend, or why there is none."""
    if importlib.util.find_spec("torchmetrics") is None:
        return None, "torchmetrics is not installed (pip install torchmetrics pycocotools)"
    for mod, name in (("pycocotools", "pycocotools"), ("faster_coco_eval", "faster_coco_eval")):
        if importlib.util.find_spec(mod) is not None:
            return name, None
    return None, "neither pycocotools nor faster_coco_eval is installed (pip install pycocotools)"


MAP_BACKEND, MAP_UNAVAILABLE = _map_backend()
"""The mAP backend in use, or (``MAP_UNAVAILABLE``) why mAP is not computed."""

MODEL_TARGET_KEYS = ("boxes", "labels")


def top_drone_hit(pred: dict[str, torch.Tensor], target: dict[str, torch.Tensor],
                  radius_px: float) -> tuple[float, bool]:
    """The top-scoring drone box of one prediction against one frame's target.

    Args:
        pred: ``boxes`` (N, 4) xyxy, ``scores``, ``labels`` (the model's frame px).
        target: ``boxes`` (M, 4) xyxy and ``labels`` (only the drone boxes count); optional
            ``scale`` (x, y) from original-frame px to the model's px.
        radius_px: hit radius in original-frame px.

    Returns:
        ``(score, hit)``: the top drone score (``-inf`` without a drone box) and whether its
        centre lies within ``radius_px`` of the target's first drone box centre (``False``
        without a predicted or a true drone box).
    """
    drone = pred["labels"] == DRONE_LABEL
    scores, boxes = pred["scores"][drone], pred["boxes"][drone]
    if scores.numel() == 0:
        return float("-inf"), False
    top = int(scores.argmax())
    true_boxes = target_drone_boxes(target)
    if true_boxes.shape[0] == 0:
        return float(scores[top]), False
    scale = target.get("scale", torch.ones(2)).to(boxes.device)
    pc = (boxes[top, :2] + boxes[top, 2:]) / 2 / scale
    tb = true_boxes[0].to(boxes.device)
    tc = (tb[:2] + tb[2:]) / 2 / scale
    return float(scores[top]), bool(torch.linalg.vector_norm(pc - tc) <= radius_px)


def _drone_class_only(d: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A prediction or target dict (``boxes``, ``labels``, …) cut to the drone class, on CPU."""
    keep = (d["labels"] == DRONE_LABEL).cpu()
    return {k: v.detach().cpu()[keep] for k, v in d.items()}


class DroneFrameMetrics:
    """Centre accuracy and drone-present precision/recall, accumulated over frames.

    Args:
        centre_radius_px: hit radius for the centre accuracy, in original-frame px.
        score_threshold: a frame is called "drone" iff its top drone score is ≥ this.
    """

    def __init__(self, centre_radius_px: float = 50.0,
                 score_threshold: float = DEFAULT_SCORE_THRESHOLD) -> None:
        self.centre_radius_px = float(centre_radius_px)
        self.score_threshold = float(score_threshold)
        self.reset()

    def reset(self) -> None:
        self.counts: dict[str, float] = {
            k: 0.0 for k in ("tp", "fp", "fn", "tn", "hit", "called_hit", "drone_frames",
                             "neg_frames", "neg_alarms")}
        for b in DISTANCE_BINS:
            self.counts[f"hit_{b}"] = 0.0
            self.counts[f"drone_frames_{b}"] = 0.0

    def update(self, preds: list[dict[str, torch.Tensor]],
               targets: list[dict[str, torch.Tensor]]) -> None:
        c = self.counts
        for p, t in zip(preds, targets, strict=True):
            score, hit = top_drone_hit(p, t, self.centre_radius_px)
            called = score >= self.score_threshold
            has = target_drone_boxes(t).shape[0] > 0
            c["tp" if called and has else "fp" if called else "fn" if has else "tn"] += 1
            if bool(t.get("negative", torch.tensor(False))):
                c["neg_frames"] += 1
                c["neg_alarms"] += float(called)
            if not has:
                continue
            hit = float(hit)
            c["drone_frames"] += 1
            c["hit"] += hit
            c["called_hit"] += hit * float(called)
            d = int(t.get("distance_bin", torch.tensor(-1)))
            if 0 <= d < len(DISTANCE_BINS):
                c[f"drone_frames_{DISTANCE_BINS[d]}"] += 1
                c[f"hit_{DISTANCE_BINS[d]}"] += hit

    def compute(self) -> dict[str, float]:
        """The metrics; a ratio with no frame to count is NaN."""
        c = self.counts

        def ratio(a: float, b: float) -> float:
            return a / b if b else float("nan")

        out = {
            "centre_acc": ratio(c["hit"], c["drone_frames"]),
            "precision": ratio(c["tp"], c["tp"] + c["fp"]),
            "recall": ratio(c["tp"], c["tp"] + c["fn"]),
            "false_alarm": ratio(c["fp"], c["fp"] + c["tn"]),
            "false_alarm_negatives": ratio(c["neg_alarms"], c["neg_frames"]),
            "called_centre_acc": ratio(c["called_hit"], c["drone_frames"]),
        }
        out["detection_margin"] = out["called_centre_acc"] - out["false_alarm_negatives"]
        for b in DISTANCE_BINS:
            out[f"centre_acc_{b}"] = ratio(c[f"hit_{b}"], c[f"drone_frames_{b}"])
        return out


def detector_build_kwargs(detector_kwargs: dict[str, Any] | None, image_min_size: int | None,
                          image_max_size: int | None) -> dict[str, Any]:
    """The :func:`~spikefuse.detect.build_detector` keyword arguments of a system's settings:
    ``detector_kwargs`` with the transform's ``min_size`` / ``max_size`` (px) when given."""
    kwargs = dict(detector_kwargs or {})
    if image_min_size is not None:
        kwargs["min_size"] = int(image_min_size)
    if image_max_size is not None:
        kwargs["max_size"] = int(image_max_size)
    return kwargs


class DetectorModule(L.LightningModule):
    """Trains and evaluates a zoo detector on frames with drone boxes.

    Args:
        name: the zoo model (:data:`spikefuse.detect.DETECTOR_NAMES`).
        num_classes: classes including the background.
        image_min_size: the model transform's short side (``min_size``); ``None`` for the
            model's default. For ``ssdlite320_mobilenet_v3_large``, its square input side.
        image_max_size: the model transform's long-side cap (``max_size``).
        detector_kwargs: further :func:`~spikefuse.detect.build_detector` keyword arguments.
        optimizer: ``"sgd"`` (momentum) or ``"adamw"``.
        lr: peak learning rate.
        momentum: SGD momentum.
        weight_decay: weight decay.
        warmup_steps: linear warm-up steps from ``lr / 100``; then cosine decay to
            ``lr · min_lr_ratio`` over the remaining training steps.
        min_lr_ratio: final learning rate as a fraction of ``lr``.
        score_threshold: top score at or above which a frame is called "drone".
        centre_radius_px: centre accuracy radius in original px.
        compute_map: compute COCO mAP@0.5 (needs torchmetrics and pycocotools).
        init_weights: a local checkpoint (Lightning ``.ckpt`` of this module, a
            :func:`~spikefuse.detect.save_detector` file or a state dict) whose weights start
            the model (read with ``weights_only=True``; the name and classes must match) — to
            go on training with new data settings without resuming the old run's state.
        init_grow_classes: let ``init_weights`` have fewer classes than ``num_classes`` (a
            drone detector going on with the distractor classes; see
            :func:`~spikefuse.detect.zoo.grow_class_rows`).
        train_at_input_size: in training, feed images to the model at their own size (the
            transform still normalizes) instead of rescaling them to ``image_min_size``; use it
            with the data module's random crops so a crop is not blown up to a full frame.
            Evaluation always uses the model's resize.
    """

    def __init__(
        self,
        name: str = "fcos_tiny",
        num_classes: int = 2,
        image_min_size: int | None = None,
        image_max_size: int | None = None,
        detector_kwargs: dict[str, Any] | None = None,
        optimizer: Literal["sgd", "adamw"] = "sgd",
        lr: float = 0.01,
        momentum: float = 0.9,
        weight_decay: float = 1e-4,
        warmup_steps: int = 100,
        min_lr_ratio: float = 0.05,
        score_threshold: float = DEFAULT_SCORE_THRESHOLD,
        centre_radius_px: float = 50.0,
        compute_map: bool = True,
        init_weights: str | None = None,
        train_at_input_size: bool = False,
        init_grow_classes: bool = False,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        if init_weights is not None:
            self.model = load_detector(name, init_weights, num_classes=num_classes,
                                       grow_classes=init_grow_classes,
                                       **self._build_kwargs()).train()
        else:
            self.model = build_detector(name, num_classes=num_classes, **self._build_kwargs())
        # torchvision's GeneralizedRCNNTransform skips its resize in training when this is set
        self.model.transform._skip_resize = bool(train_at_input_size)
        self.frame_metrics = {s: DroneFrameMetrics(centre_radius_px, score_threshold)
                              for s in ("val", "test")}
        self.map_metrics: dict[str, Any] = {}
        if compute_map and MAP_BACKEND is not None:
            from torchmetrics.detection import MeanAveragePrecision

            # kept out of the module's children: no state in checkpoints, plain CPU tensors
            self.map_metrics = {s: MeanAveragePrecision(iou_thresholds=[0.5], box_format="xyxy",
                                                        backend=MAP_BACKEND)
                                for s in ("val", "test")}
        elif compute_map:
            warnings.warn(f"mAP@0.5 is not computed: {MAP_UNAVAILABLE}", stacklevel=2)

    def _build_kwargs(self) -> dict[str, Any]:
        hp = self.hparams
        return detector_build_kwargs(hp.detector_kwargs, hp.image_min_size, hp.image_max_size)

    def forward(self, images: list[torch.Tensor]) -> list[dict[str, torch.Tensor]]:
        """Detections (``boxes`` xyxy, ``scores``, ``labels``) per image, in eval mode."""
        return self.model(images)

    @staticmethod
    def _model_targets(targets: list[dict[str, torch.Tensor]]) -> list[dict[str, torch.Tensor]]:
        return [{k: t[k] for k in MODEL_TARGET_KEYS} for t in targets]

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        images, targets = batch
        losses = self.model(images, self._model_targets(targets))
        loss = sum(losses.values())
        bs = len(images)
        self.log("train/loss", loss, prog_bar=True, batch_size=bs)
        for k, v in losses.items():
            self.log(f"train/{k}", v, batch_size=bs)
        return loss

    def _eval_step(self, split: str, batch) -> list[dict[str, torch.Tensor]]:
        images, targets = batch
        preds = self.model(images)
        self.frame_metrics[split].update(preds, targets)
        if split in self.map_metrics:
            self.map_metrics[split].update(
                [_drone_class_only(p) for p in preds],
                [_drone_class_only(t) for t in self._model_targets(targets)])
        return preds

    def _eval_epoch_end(self, split: str) -> None:
        values = self.frame_metrics[split].compute()
        self.frame_metrics[split].reset()
        if split in self.map_metrics:
            result = self.map_metrics[split].compute()
            values["map_50"] = float(result["map"])
            self.map_metrics[split].reset()
        for k, v in values.items():
            self.log(f"{split}/{k}", float(v), prog_bar=k in ("centre_acc", "map_50"))

    def on_validation_epoch_start(self) -> None:
        self.frame_metrics["val"].reset()
        if "val" in self.map_metrics:
            self.map_metrics["val"].reset()

    def validation_step(self, batch, batch_idx: int) -> None:
        self._eval_step("val", batch)

    def on_validation_epoch_end(self) -> None:
        self._eval_epoch_end("val")

    def on_test_epoch_start(self) -> None:
        self.frame_metrics["test"].reset()
        if "test" in self.map_metrics:
            self.map_metrics["test"].reset()

    def test_step(self, batch, batch_idx: int) -> None:
        self._eval_step("test", batch)

    def on_test_epoch_end(self) -> None:
        self._eval_epoch_end("test")

    def predict_step(self, batch, batch_idx: int) -> list[dict[str, torch.Tensor]]:
        images = batch[0] if isinstance(batch, tuple | list) and len(batch) == 2 and \
            isinstance(batch[0], list) else batch
        return self.model(images)

    def configure_optimizers(self):
        hp = self.hparams
        params = [p for p in self.model.parameters() if p.requires_grad]
        if hp.optimizer == "sgd":
            opt = torch.optim.SGD(params, lr=hp.lr, momentum=hp.momentum,
                                  weight_decay=hp.weight_decay)
        elif hp.optimizer == "adamw":
            opt = torch.optim.AdamW(params, lr=hp.lr, weight_decay=hp.weight_decay)
        else:
            raise ValueError(f"optimizer must be 'sgd' or 'adamw'; got {hp.optimizer!r}")
        total = max(int(self.trainer.estimated_stepping_batches), 1)
        warmup = max(min(int(hp.warmup_steps), total - 1), 0)
        min_ratio = float(hp.min_lr_ratio)

        def factor(step: int) -> float:
            if step < warmup:
                return 0.01 + 0.99 * step / warmup
            progress = min((step - warmup) / max(total - warmup, 1), 1.0)
            return min_ratio + (1 - min_ratio) * 0.5 * (1 + torch.cos(
                torch.tensor(progress * torch.pi)).item())

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def export_detector(self, path: str | Path) -> Path:
        """Writes the model's weights for :func:`spikefuse.detect.load_detector`."""
        hp = self.hparams
        return save_detector(self.model, path, hp.name, hp.num_classes, **self._build_kwargs())


__all__ = ["MAP_BACKEND", "MAP_UNAVAILABLE", "DetectorModule", "DroneFrameMetrics",
           "detector_build_kwargs", "top_drone_hit"]
