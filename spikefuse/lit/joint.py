"""The filter and the detector side by side, validated as the fused pipeline (``SpikeFuseModule``).

One Trainer, one data stream: :class:`~spikefuse.lit.RecordingDataModule` with ``frames=True``
gives synchronized SNN epochs and RGB frames of the same recordings. Each training step

1. runs the learnable ego-motion filter on the batch's epochs and computes the
   :func:`~spikefuse.lit.filter.filter_losses` objective;
2. takes the batch's distinct frames (a frame is held over several epochs; at most
   ``frames_per_step`` of them, labelled with the ground truth at the frame's own time) and
   computes the detector's training losses;
3. back-propagates the sum once — the two losses share no parameter, so each part gets exactly
   its own gradient, and DDP sees one backward pass — clips each part's gradients (to
   ``gradient_clip_val``), and steps the two optimizers (manual optimization; Adam for the
   filter, SGD or AdamW for the detector), then projects the filter's constraints.

Validation runs Algorithm 2 (:class:`~spikefuse.fusion.FusionTracker`) on each recording in time
order, once per SNN epoch, with CNN results from the detector on the frames:

- **schedule**: a CNN run starts at an epoch when the engine is free and ``cnn_period_epochs``
  epochs have passed since the last start (``cnn_close_period_epochs`` while the anchor's box is
  smaller than ``cnn_small_box_px2`` — the authors' 50 and 8 epochs below 9000 px², a small box
  being a far target), or, with ``cnn_on_demand``, at the epoch after the fusion asked for one
  (``request_cnn``); the first epoch of a recording starts one;
- **latency**: a run started at epoch ``e`` uses the latest frame at or before that epoch's start
  and delivers its result to the fusion step of epoch ``e + cnn_latency_epochs`` (0: the same
  epoch); one run at a time (the engine is busy until then, at least one epoch);
- **result**: the top-scoring drone box; a drone is found when its score is at least
  ``score_threshold``. The detector's boxes are mapped from the frame's pixels to the event
  sensor's by the ratio of the image sizes (aligned cameras, as in the project's recordings).

Logged under ``val/`` (and ``test/``): ``fused_accuracy``, ``fused_hit_rate``,
``fused_tracking_accuracy``, ``fused_outputs``; the SNN alone as ``snn_accuracy`` … ; the
detector on the frames it ran on as ``cnn_centre_acc`` (runs on frames with the drone whose top
box centre is within ``radius_px`` of the frame's true centre), ``cnn_recall`` (… that reported
a drone) and ``cnn_runs``. Metrics follow :class:`~spikefuse.lit.filter.LocalizationCounts`
(docs/design.md's definitions, the fused output of an epoch available at its end) and are
summed over DDP ranks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import lightning as L
import numpy as np
import torch

from spikefuse.detect.data import DRONE_LABEL
from spikefuse.detect.infer import DEFAULT_SCORE_THRESHOLD, best_drone_box
from spikefuse.detect.zoo import build_detector, load_detector, save_detector
from spikefuse.fusion.tracker import CnnResult, FusionConfig, FusionTracker
from spikefuse.lit.detector import detector_build_kwargs
from spikefuse.lit.filter import (
    LocalizationCounts,
    build_filter_config,
    build_learnable_filter,
    calibrate_filter,
    check_data_matches,
    check_filter_settings,
    filter_losses,
    filter_param_groups,
    keepalive,
    project_constraints,
    read_filter_config,
    reduce_counts,
    run_filter,
    table_scalars,
)


def top_drone(pred: Mapping[str, torch.Tensor], score_threshold: float,
              scale_xy: tuple[float, float] = (1.0, 1.0)) -> tuple[bool, tuple[float, float],
                                                                   tuple[float, ...] | None,
                                                                   float]:
    """The top-scoring drone box of one detector prediction.

    Args:
        pred: ``boxes`` (N, 4) xyxy, ``scores`` (N,), ``labels`` (N,).
        score_threshold: a drone is found iff the top drone score is at least this.
        scale_xy: multiplies box coordinates (frame px → sensor px).

    Returns:
        ``(found, centre (x, y), box xyxy or None, score)`` in scaled px; ``centre`` is NaN
        without a drone box.
    """
    score, frame_box = best_drone_box(pred)
    if frame_box is None:
        return False, (math.nan, math.nan), None, 0.0
    sx, sy = scale_xy
    box = (frame_box[0] * sx, frame_box[1] * sy, frame_box[2] * sx, frame_box[3] * sy)
    centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    return score >= score_threshold, centre, box, score


@dataclass
class EpochCnnSchedule:
    """When the CNN runs during a recording's fused validation (module notes).

    Attributes:
        period_epochs: epochs between two runs.
        close_period_epochs: epochs between two runs while the anchor box is small (far
            target); ``None``: always ``period_epochs``.
        small_box_px2: box area below which ``close_period_epochs`` applies (px²).
        latency_epochs: a run's result reaches the fusion step this many epochs after its
            start (≥ 0).
        on_demand: start a run at the epoch after the fusion requests one.
    """

    period_epochs: int = 50
    close_period_epochs: int | None = 8
    small_box_px2: float = 9000.0
    latency_epochs: int = 0
    on_demand: bool = True

    def __post_init__(self) -> None:
        if int(self.period_epochs) != self.period_epochs or self.period_epochs < 1:
            raise ValueError(f"cnn_period_epochs must be an integer ≥ 1; got "
                             f"{self.period_epochs!r}")
        if self.close_period_epochs is not None and (
                int(self.close_period_epochs) != self.close_period_epochs
                or self.close_period_epochs < 1):
            raise ValueError("cnn_close_period_epochs must be an integer ≥ 1 or None")
        if int(self.latency_epochs) != self.latency_epochs or self.latency_epochs < 0:
            raise ValueError(f"cnn_latency_epochs must be an integer ≥ 0; got "
                             f"{self.latency_epochs!r}")

    def should_start(self, epoch: int, last_start: int | None, busy_until: int,
                     anchor_area_px2: float, requested: bool) -> bool:
        """Whether a run starts at ``epoch`` (pure)."""
        if epoch < busy_until:
            return False
        if last_start is None or (self.on_demand and requested):
            return True
        small = self.close_period_epochs is not None and 0 < anchor_area_px2 < self.small_box_px2
        period = self.close_period_epochs if small else self.period_epochs
        return epoch - last_start >= period


@dataclass
class _RecordingState:
    tracker: FusionTracker
    pending: list = field(default_factory=list)  # (deliver_at_epoch, CnnResult)
    last_start: int | None = None
    busy_until: int = 0
    requested: bool = False
    last_epoch: int = -1


class SpikeFuseModule(L.LightningModule):
    """Trains the ego-motion filter and a detector side by side and validates their fusion.

    Filter arguments are those of :class:`~spikefuse.lit.FilterModule` (same names and
    meaning). Detector arguments: see :class:`~spikefuse.lit.DetectorModule`.

    Args:
        height: sensor ``H`` px.
        width: sensor ``W`` px.
        span: span ``s``.
        threshold: initial ``θ``.
        epoch_us: epoch τ µs.
        velocity_step_px: ``Δ_v`` px.
        velocity_table: initial ``V``.
        depth_step_m: ``Δ_d`` m.
        depth_table: initial ``D``.
        hist_bin: layer-4 bin ``β`` px.
        min_activity: ``found`` threshold.
        binarize: layer 1 binarizes counts.
        init_config: FilterConfig JSON file or mapping to start from.
        calibrate_on: prey-free recordings to calibrate the tables on at the start of ``fit``.
        calibration_quantile: the calibration's quantile.
        learn: the filter's trained parameter groups.
        surrogate: spike surrogate.
        surrogate_slope: its slope.
        filter_lr: Adam learning rate of the filter's tables and ``θ``.
        kernel_lr: of its span kernels (default ``filter_lr``).
        hist_sigma_px: histogram soft-target width (px).
        hist_temperature: histogram softmax temperature (spikes).
        hist_weight: histogram loss weight.
        mask_weight: layer-3 Dice loss weight.
        silence_weight: silence loss weight.
        filter_dtype: ``"float64"`` or ``"float32"``.
        detector_name: the zoo detector.
        num_classes: its classes including background.
        image_min_size: its transform's short side (``None``: the model's default).
        image_max_size: its transform's long-side cap.
        detector_kwargs: further :func:`~spikefuse.detect.build_detector` arguments.
        detector_checkpoint: local detector weights to start from
            (:func:`~spikefuse.detect.load_detector`).
        detector_optimizer: ``"sgd"`` or ``"adamw"``.
        detector_lr: its learning rate.
        momentum: SGD momentum.
        weight_decay: detector weight decay.
        frames_per_step: distinct frames per training step for the detector (≥ 1).
        train_detector: train the detector (``False``: it only runs in validation).
        score_threshold: detection score at which the CNN reports a drone.
        fusion: :class:`~spikefuse.fusion.FusionConfig` fields (mapping); defaults otherwise.
        cnn_period_epochs: see :class:`EpochCnnSchedule`.
        cnn_close_period_epochs: see :class:`EpochCnnSchedule`.
        cnn_small_box_px2: see :class:`EpochCnnSchedule`.
        cnn_latency_epochs: see :class:`EpochCnnSchedule`.
        cnn_on_demand: see :class:`EpochCnnSchedule`.
        radius_px: metrics radius (px).
        gradient_clip_val: max gradient norm of each part (``None``: no clipping). Manual
            optimization cannot use the Trainer's clipping; ``train/train.py`` hands the
            Trainer's ``gradient_clip_val`` to this argument.
    """

    clips_own_gradients = True
    """Marker read by ``train/train.py`` (see ``gradient_clip_val``)."""

    def __init__(
        self,
        height: int,
        width: int,
        span: int = 10,
        threshold: float = 0.0,
        epoch_us: int = 3780,
        velocity_step_px: float = 1.0,
        velocity_table: list[float] | None = None,
        depth_step_m: float = 1.0,
        depth_table: list[float] | None = None,
        hist_bin: int = 1,
        min_activity: int = 1,
        binarize: bool = True,
        init_config: str | dict[str, Any] | None = None,
        calibrate_on: list[str] | str | None = None,
        calibration_quantile: float = 0.99,
        learn: list[str] | None = None,
        surrogate: str = "fast_sigmoid",
        surrogate_slope: float = 1.0,
        filter_lr: float = 0.003,
        kernel_lr: float | None = None,
        hist_sigma_px: float = 10.0,
        hist_temperature: float = 1.0,
        hist_weight: float = 1.0,
        mask_weight: float = 0.0,
        silence_weight: float = 1.0,
        filter_dtype: Literal["float64", "float32"] = "float64",
        detector_name: str = "fcos_tiny",
        num_classes: int = 2,
        image_min_size: int | None = None,
        image_max_size: int | None = None,
        detector_kwargs: dict[str, Any] | None = None,
        detector_checkpoint: str | None = None,
        detector_optimizer: Literal["sgd", "adamw"] = "sgd",
        detector_lr: float = 0.01,
        momentum: float = 0.9,
        weight_decay: float = 1e-4,
        frames_per_step: int = 4,
        train_detector: bool = True,
        score_threshold: float = DEFAULT_SCORE_THRESHOLD,
        fusion: dict[str, Any] | None = None,
        cnn_period_epochs: int = 50,
        cnn_close_period_epochs: int | None = 8,
        cnn_small_box_px2: float = 9000.0,
        cnn_latency_epochs: int = 0,
        cnn_on_demand: bool = True,
        radius_px: float = 50.0,
        gradient_clip_val: float | None = None,
    ) -> None:
        super().__init__()
        learn = check_filter_settings(learn, surrogate, filter_dtype, "filter_dtype")
        if detector_optimizer not in ("sgd", "adamw"):
            raise ValueError(f"detector_optimizer must be 'sgd' or 'adamw'; got "
                             f"{detector_optimizer!r}")
        if int(frames_per_step) != frames_per_step or frames_per_step < 1:
            raise ValueError(f"frames_per_step must be an integer ≥ 1; got {frames_per_step!r}")
        if gradient_clip_val is not None and not gradient_clip_val > 0:
            raise ValueError(f"gradient_clip_val must be > 0 or None; got {gradient_clip_val!r}")
        if init_config is not None and not isinstance(init_config, Mapping):
            init_config = read_filter_config(init_config)
        try:
            fusion_cfg = FusionConfig(**dict(fusion or {}))
        except TypeError as exc:
            raise ValueError(f"fusion: {exc} (fields of spikefuse.fusion.FusionConfig)") from None
        self.schedule = EpochCnnSchedule(cnn_period_epochs, cnn_close_period_epochs,
                                    float(cnn_small_box_px2), cnn_latency_epochs, cnn_on_demand)
        self.save_hyperparameters()
        self.hparams.init_config = init_config
        self.hparams.learn = learn
        self.automatic_optimization = False
        self.fusion_config = fusion_cfg
        cfg = build_filter_config(
            height, width, init_config, span=span, threshold=threshold, epoch_us=epoch_us,
            velocity_step_px=velocity_step_px, velocity_table=velocity_table,
            depth_step_m=depth_step_m, depth_table=depth_table, hist_bin=hist_bin,
            min_activity=min_activity, binarize=binarize)
        self.filter = build_learnable_filter(cfg, learn, surrogate, surrogate_slope,
                                             filter_dtype)
        kwargs = self._detector_kwargs()
        if detector_checkpoint is not None:
            # load_detector returns eval mode, and Lightning keeps a submodule's mode in fit
            self.detector = load_detector(detector_name, detector_checkpoint, num_classes,
                                          **kwargs).train()
        else:
            self.detector = build_detector(detector_name, num_classes=num_classes, **kwargs)
        if not train_detector:
            self.detector.requires_grad_(False)
        self._calibrated = False
        self._eval: dict[str, dict[str, Any]] = {}

    def _detector_kwargs(self) -> dict[str, Any]:
        hp = self.hparams
        return detector_build_kwargs(hp.detector_kwargs, hp.image_min_size, hp.image_max_size)

    # ---- set-up -------------------------------------------------------------------------

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        if dm is not None:
            check_data_matches(self.filter.cfg, dm)
            if getattr(dm, "hparams", {}).get("frames") is False:
                raise ValueError("SpikeFuseModule needs frames: set the data module's "
                                 "frames: true")
        hp = self.hparams
        resuming = self.trainer.ckpt_path is not None
        if hp.calibrate_on is not None and not resuming and not self._calibrated:
            calibrate_filter(self.filter, hp.calibrate_on, hp.calibration_quantile)
            self._calibrated = True

    def configure_optimizers(self):
        hp = self.hparams
        opt_f = torch.optim.Adam(filter_param_groups(self.filter, hp.learn, hp.filter_lr,
                                                     hp.kernel_lr))
        params = [p for p in self.detector.parameters() if p.requires_grad]
        if not params:  # the detector is frozen: a no-op optimizer keeps the pair
            params = [torch.nn.Parameter(torch.zeros(()), requires_grad=False)]
        if hp.detector_optimizer == "sgd":
            opt_d = torch.optim.SGD(params, lr=hp.detector_lr, momentum=hp.momentum,
                                    weight_decay=hp.weight_decay)
        else:
            opt_d = torch.optim.AdamW(params, lr=hp.detector_lr, weight_decay=hp.weight_decay)
        return [opt_f, opt_d]

    # ---- training -----------------------------------------------------------------------

    def _frames(self, batch) -> tuple[list[torch.Tensor], list[dict[str, torch.Tensor]]]:
        """The batch's distinct frames (first occurrences, up to ``frames_per_step``) and their
        detector targets."""
        idx = batch["frame_index"].tolist()
        rec = batch["recording"].tolist()
        seen: set[tuple[int, int]] = set()
        images, targets = [], []
        for i, (r, f) in enumerate(zip(rec, idx, strict=True)):
            if f < 0 or (r, f) in seen:
                continue
            seen.add((r, f))
            images.append(batch["frame"][i].float().div(255.0))
            if bool(batch["frame_visible"][i]):
                boxes = batch["frame_box"][i].float().view(1, 4)
            else:
                boxes = torch.zeros(0, 4, device=self.device)
            targets.append({"boxes": boxes,
                            "labels": torch.full((boxes.shape[0],), DRONE_LABEL,
                                                 dtype=torch.int64, device=self.device)})
            if len(images) >= self.hparams.frames_per_step:
                break
        return images, targets

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        hp = self.hparams
        opt_f, opt_d = self.optimizers()
        out = run_filter(self.filter, batch)
        fl = filter_losses(out, batch, self.filter.row_centers, self.filter.col_centers,
                           hp.hist_sigma_px, hp.hist_temperature, hp.hist_weight,
                           hp.mask_weight, hp.silence_weight)
        images, targets = self._frames(batch) if hp.train_detector else ([], [])
        if images:
            det = self.detector(images, targets)
            det_loss = sum(det.values())
        else:
            det, det_loss = {}, torch.zeros((), device=self.device)
        total = fl["loss"] + det_loss.to(fl["loss"].dtype) + keepalive(self.filter) + \
            keepalive(self.detector).to(fl["loss"].dtype)
        opt_f.zero_grad()
        opt_d.zero_grad()
        self.manual_backward(total)
        if hp.gradient_clip_val is not None:
            self.clip_gradients(opt_f, gradient_clip_val=hp.gradient_clip_val,
                                gradient_clip_algorithm="norm")
            if images:
                self.clip_gradients(opt_d, gradient_clip_val=hp.gradient_clip_val,
                                    gradient_clip_algorithm="norm")
        opt_f.step()
        if images:
            opt_d.step()
        project_constraints(self.filter)
        bs = int(batch["counts"].shape[0])
        self.log("train/filter_loss", fl["loss"].detach(), prog_bar=True, batch_size=bs)
        self.log("train/detector_loss", det_loss.detach().float(), prog_bar=True, batch_size=bs)
        for k in ("hist", "mask", "silence"):
            self.log(f"train/{k}", fl[k], batch_size=bs)
        for k, v in det.items():
            self.log(f"train/{k}", v.detach(), batch_size=bs)
        return total.detach()

    def on_train_epoch_end(self) -> None:
        for k, v in table_scalars(self.filter).items():
            self.log(f"tables/{k}", v, sync_dist=True)  # the same on every rank

    # ---- fused evaluation -----------------------------------------------------------------

    def _start_eval(self, split: str) -> None:
        r = float(self.hparams.radius_px)
        self._eval[split] = {"fused": LocalizationCounts(r), "snn": LocalizationCounts(r),
                             "cnn": torch.zeros(4, dtype=torch.float64), "states": {}}

    def _cnn(self, frame: torch.Tensor, frame_t_us: int, available_t_us: int,
             frame_box: torch.Tensor, visible: bool, stats: torch.Tensor) -> CnnResult:
        """One CNN run on ``frame`` (uint8 ``(3, H_f, W_f)``); ``frame_box`` is the frame's
        true box (xyxy, frame px), ``visible`` whether the drone is in it; ``stats`` gathers
        (runs, runs on frames with the drone, … that reported one, … within the radius)."""
        pred = self.detector([frame.float().div(255.0)])[0]
        h_f, w_f = frame.shape[-2:]
        cfg = self.filter.cfg
        scale = (cfg.width / w_f, cfg.height / h_f)
        found, centre, box, score = top_drone(pred, self.hparams.score_threshold, scale)
        stats[0] += 1
        if visible:
            x0, y0, x1, y1 = (float(v) for v in frame_box)
            truth = ((x0 + x1) / 2 * scale[0], (y0 + y1) / 2 * scale[1])
            stats[1] += 1
            stats[2] += float(found)
            stats[3] += float(found and math.dist(centre, truth) <= self.hparams.radius_px)
        return CnnResult(int(frame_t_us), int(available_t_us), bool(found),
                         centre if found else (0.0, 0.0), box, score)

    def _eval_step(self, split: str, batch) -> None:
        ev = self._eval[split]
        out = run_filter(self.filter, batch)
        ev["snn"].update(out.found, out.position, batch["center"], batch["visible"],
                         batch["labelled"], batch["recording"], batch["epoch"])
        found = out.found.tolist()
        pos = out.position.detach().cpu().numpy()
        fused_found, fused_pos = [], []
        lat = self.schedule.latency_epochs
        epoch_us = self.filter.cfg.epoch_us
        for i in range(len(found)):
            r, e = int(batch["recording"][i]), int(batch["epoch"][i])
            if r < 0:  # padding (RecordingEpochs.padding_sample)
                fused_found.append(False)
                fused_pos.append((math.nan, math.nan))
                continue
            st = ev["states"].get(r)
            if st is None:
                st = ev["states"][r] = _RecordingState(FusionTracker(self.fusion_config))
            if e <= st.last_epoch:
                raise ValueError(f"recording {r}: epoch {e} after {st.last_epoch}; the fused "
                                 "validation needs each recording in time order")
            st.last_epoch = e
            t_end = int(batch["t_end_us"][i])
            if int(batch["frame_index"][i]) >= 0 and self.schedule.should_start(
                    e, st.last_start, st.busy_until, st.tracker.state.anchor_area_px2,
                    st.requested):
                res = self._cnn(batch["frame"][i], int(batch["frame_t_us"][i]),
                                t_end + lat * epoch_us, batch["frame_box"][i],
                                bool(batch["frame_visible"][i]), ev["cnn"])
                st.pending.append((e + lat, res))
                st.last_start, st.busy_until = e, e + max(lat, 1)
                st.requested = False
            ready = [res for at, res in st.pending if at <= e]
            st.pending = [(at, res) for at, res in st.pending if at > e]
            fo = st.tracker.step(bool(found[i]), (float(pos[i, 0]), float(pos[i, 1])), t_end,
                                 ready)
            st.requested = st.requested or fo.request_cnn
            fused_found.append(fo.found)
            fused_pos.append(fo.position)
        ev["fused"].update(np.asarray(fused_found), np.asarray(fused_pos), batch["center"],
                           batch["visible"], batch["labelled"], batch["recording"],
                           batch["epoch"])

    def _end_eval(self, split: str) -> None:
        ev = self._eval.pop(split)
        for name in ("fused", "snn"):
            counts = reduce_counts(self, ev[name].as_tensor())
            for k, v in LocalizationCounts.ratios(counts).items():
                self.log(f"{split}/{name}_{k}", float(v), sync_dist=True,
                         prog_bar=(name, k) == ("fused", "accuracy"))
        cnn = reduce_counts(self, ev["cnn"])
        runs, with_drone, reported, near = (float(v) for v in cnn)
        nan = float("nan")
        self.log(f"{split}/cnn_runs", runs, sync_dist=True)
        self.log(f"{split}/cnn_recall", reported / with_drone if with_drone else nan,
                 sync_dist=True)
        self.log(f"{split}/cnn_centre_acc", near / with_drone if with_drone else nan,
                 sync_dist=True)

    def on_validation_epoch_start(self) -> None:
        self._start_eval("val")

    def validation_step(self, batch, batch_idx: int) -> None:
        self._eval_step("val", batch)

    def on_validation_epoch_end(self) -> None:
        self._end_eval("val")

    def on_test_epoch_start(self) -> None:
        self._start_eval("test")

    def test_step(self, batch, batch_idx: int) -> None:
        self._eval_step("test", batch)

    def on_test_epoch_end(self) -> None:
        self._end_eval("test")

    # ---- export -------------------------------------------------------------------------

    def export_detector(self, path) -> Any:
        """Writes the detector's weights for :func:`spikefuse.detect.load_detector`."""
        hp = self.hparams
        return save_detector(self.detector, path, hp.detector_name, hp.num_classes,
                             **self._detector_kwargs())


__all__ = ["EpochCnnSchedule", "SpikeFuseModule", "top_drone"]
