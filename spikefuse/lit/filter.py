"""Fine-tuning the ego-motion filter with surrogate gradients (``FilterModule``).

The hard-coded filter (docs/design.md, "The ego-motion filter (exact semantics)") is the
initialization of a trainable one:
:class:`~spikefuse.snn.module.EgoMotionFilter` with ``learnable=True`` makes the span kernels,
the velocity and depth tables and ``θ`` parameters; its forward pass is the same function (the
spikes are exact Heaviside steps), and the surrogate (:class:`~spikefuse.snn.surrogate.
SurrogateSpike`) only shapes the backward pass.

Losses, per epoch sample (:func:`filter_losses`), on epochs with ground truth:

- **histogram** (prey visible): cross-entropy between the softmax of each layer-4 histogram
  (``hist / temperature``) and a Gaussian soft target of ``hist_sigma_px`` around the true row
  and column (:func:`gaussian_bin_targets`), the mean of the row and column terms;
- **layer 3** (prey visible): the soft Dice loss ``1 − (2·Σ S3·M + 1) / (Σ S3 + Σ M + 1)``
  of the layer-3 spikes against the prey mask ``M`` (:func:`layer3_dice_loss`). The spikes are
  hard 0/1 in the forward pass, so a log-loss (BCE) would be infinite; Dice is linear in each
  spike and takes its gradient through the surrogate;
- **silence** (prey not visible, e.g. prey-free recordings): the percentage of layer-3 pixels
  that spike, ``100 · mean(S3)`` (:func:`silence_loss`), zero when layer 3 is silent. (A
  per-epoch form such as ``log(1 + Σ S3)``, whose last spikes weigh most, silenced the filter
  for good in a trial — dense forest, 30 % noise, 320×240: with both layer-2 maps silent the
  AND passes no gradient and nothing can grow back.)
- **clutter** (prey visible, off by default): the percentage of pixels that spike farther than
  ``radius_px`` from the true centre (:func:`clutter_loss`) — the spikes that pull the output
  away.

The total is ``hist_weight · histogram + mask_weight · layer3 + silence_weight · silence +
clutter_weight · clutter``, each term averaged over the samples it applies to.

Gradients reach a layer-2 neuron through the surrogate of its own spike and, into layer 3,
through ``S3 = S_h · S_v``: a pixel whose two layer-2 neurons are both silent passes no
gradient, so a filter silenced everywhere cannot recover. Keep the learning rate small. Trials
on the dense forest with 30 % velocity noise (320×240, calibrated start, 300 Adam steps of 16
epochs, scored on 1060 held-out epochs where the calibrated filter gives 135 outputs, all within
50 px): with ``lr = 0.05`` three runs (other data orders, with and without the prey-free runs)
ended with 167 outputs (97.6 % within 50 px), 33 (21 %) and 71 (24 %); with ``lr = 0.01``, 440
outputs (90.2 %) after 100 steps, 393 (91.4 %) after 200 and 208 (70.2 %) after 300, and the
sparse forest went silent; with ``lr = 0.003`` (the default) 627 outputs (96.8 %) after 300
steps, and on a validation run the metrics held steady. Select the checkpoint on validation
recordings (``val/f1``, the default monitor of ``train/train.py``; to beat the calibrated
filter's accuracy, ``eval/finetune_filter.py`` keeps the most accurate validation state whose
hit rate is at least the start's, on four validation runs — see ``train/README.md``).

Constraints (docs/design.md, "Learnable form") hold throughout: the module applies them in every
forward pass (kernels ``max(raw, 0)`` on their fixed ``s`` taps, tables
``cummax([T0, raw])``), and :func:`project_constraints` writes the constrained values back
into the raw parameters after every optimizer step, so raw and effective values coincide and a
weight at 0 keeps its gradient (it can grow back).

Validation metrics (:class:`LocalizationCounts`, docs/design.md's definitions; the output of an
epoch is available at its end and scored against the ground truth held then): ``accuracy``
(outputs within ``radius_px`` / outputs; an output while the prey is absent is wrong),
``hit_rate`` (visible epochs with an output within the radius / visible epochs), ``recall``
(visible epochs with any output), ``false_alarm`` (absent epochs with an output),
``tracking_accuracy`` (visible epochs at which the latest output of the recording so far is
within the radius), ``f1`` (the harmonic mean of ``accuracy`` and ``hit_rate``, the two sides
of the trade-off a table moves: more inhibition, fewer but surer outputs; 0 without a correct
output) and ``outputs``. Counts are summed over DDP ranks before the ratios.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import lightning as L
import numpy as np
import torch

from spikefuse.metrics import f_beta
from spikefuse.snn.config import FilterConfig, FilterOutput
from spikefuse.snn.module import EgoMotionFilter
from spikefuse.snn.surrogate import SURROGATES, SurrogateSpike

LEARNABLE = ("span", "velocity_table", "depth_table", "threshold")
"""Parameter groups :class:`FilterModule` can train (``learn``)."""
RAW_NAMES = {"span": ("span_h_raw", "span_v_raw"), "velocity_table": ("velocity_table_raw",),
              "depth_table": ("depth_table_raw",), "threshold": ("threshold_raw",)}
DTYPES = {"float64": torch.float64, "float32": torch.float32}


# ---- configuration ------------------------------------------------------------------------


def build_filter_config(
    height: int,
    width: int,
    init_config: str | Path | Mapping[str, Any] | None = None,
    **fields: Any,
) -> FilterConfig:
    """The filter's settings from explicit fields, or from a saved config.

    Args:
        height: sensor ``H`` px.
        width: sensor ``W`` px.
        init_config: a JSON file or mapping of :meth:`FilterConfig.to_dict` fields (e.g. the
            calibrated ``filter_config.json`` of ``spikefuse demo``); when given it is the
            config, and its size must be ``height × width``.
        **fields: other :class:`FilterConfig` fields; ``None`` values take the defaults.

    Returns:
        The config.

    Raises:
        ValueError: on a size mismatch, an unreadable file or invalid fields.
    """
    if init_config is not None:
        data = read_filter_config(init_config)
        cfg = FilterConfig.from_dict(data)
        if (cfg.height, cfg.width) != (int(height), int(width)):
            raise ValueError(f"init_config is for {cfg.width}×{cfg.height} px; the module is "
                             f"{width}×{height}")
        return cfg
    kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in fields.items()
              if v is not None}
    return FilterConfig(height=int(height), width=int(width), **kwargs)


def read_filter_config(init_config: str | Path | Mapping[str, Any]) -> dict[str, Any]:
    """FilterConfig fields from a JSON file (e.g. ``FilterConfig.to_dict()`` saved) or a mapping.

    Raises:
        ValueError: when the file cannot be read or holds no JSON object.
    """
    if isinstance(init_config, Mapping):
        return dict(init_config)
    path = Path(init_config)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read the filter config {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a JSON object of FilterConfig fields")
    return data


@torch.no_grad()
def load_tables(filt: EgoMotionFilter, cfg: FilterConfig) -> None:
    """Copies ``cfg``'s velocity and depth tables and ``θ`` into ``filt`` (in place).

    Raises:
        ValueError: when the table lengths differ from the filter's.
    """
    v = torch.tensor(cfg.velocity_table, dtype=filt.dtype, device=filt.span_h_raw.device)
    d = torch.tensor(cfg.depth_table, dtype=filt.dtype, device=filt.span_h_raw.device)
    if v.numel() != filt.velocity_table_raw.numel() + 1 or \
            d.numel() != filt.depth_table_raw.numel() + 1:
        raise ValueError("table lengths differ from the filter's (K_v, K_d are structural)")
    filt.velocity_table_first.copy_(v[:1])
    filt.velocity_table_raw.copy_(v[1:])
    filt.depth_table_first.copy_(d[:1])
    filt.depth_table_raw.copy_(d[1:])
    filt.threshold_raw.fill_(float(cfg.threshold))
    filt.cfg = cfg


@torch.no_grad()
def project_constraints(filt: EgoMotionFilter) -> None:
    """Writes the constrained values into the raw parameters (in place): kernels ``≥ 0``,
    tables ``cummax([T0, raw])``. The forward pass is unchanged by it (it applies the same
    constraints); afterwards raw and effective values are equal."""
    filt.span_h_raw.clamp_(min=0)
    filt.span_v_raw.clamp_(min=0)
    filt.velocity_table_raw.copy_(filt.velocity_table[1:])
    filt.depth_table_raw.copy_(filt.depth_table[1:])


def filter_state(filt: EgoMotionFilter) -> dict[str, Any]:
    """The learned values as plain Python (for JSON): kernels, tables, ``θ``, and the config
    (``to_config(check_kernels=False)``: the kernels are not part of it)."""
    p = filt.effective_parameters()
    return {"span_h": p["span_h"].tolist(), "span_v": p["span_v"].tolist(),
            "velocity_table": p["velocity_table"].tolist(),
            "depth_table": p["depth_table"].tolist(), "threshold": float(p["threshold"]),
            "config": filt.to_config(check_kernels=False).to_dict()}


def check_filter_settings(learn: Sequence[str] | None, surrogate: str, dtype: str,
                          dtype_name: str = "dtype") -> list[str]:
    """Validates the learnable filter's settings shared by the systems.

    Args:
        learn: trained parameter groups (``None``: all of :data:`LEARNABLE`).
        surrogate: the spike surrogate's name.
        dtype: ``"float64"`` or ``"float32"``.
        dtype_name: the argument's name in error messages.

    Returns:
        ``learn`` as a list.

    Raises:
        ValueError: naming the bad setting.
    """
    learn = list(LEARNABLE) if learn is None else list(learn)
    bad = sorted(set(learn) - set(LEARNABLE))
    if bad:
        raise ValueError(f"learn: unknown parameter group(s) {bad}; choose from {LEARNABLE}")
    if surrogate not in SURROGATES:
        raise ValueError(f"surrogate must be one of {SURROGATES}; got {surrogate!r}")
    if dtype not in DTYPES:
        raise ValueError(f"{dtype_name} must be one of {tuple(DTYPES)}; got {dtype!r}")
    return learn


def build_learnable_filter(cfg: FilterConfig, learn: Sequence[str], surrogate: str,
                           surrogate_slope: float, dtype: str, learnable: bool = True
                           ) -> EgoMotionFilter:
    """The filter a system trains: ``cfg``'s weights, with only the ``learn`` groups'
    parameters requiring gradients.

    Args:
        cfg: the initial settings (hard-coded or calibrated tables).
        learn: trained parameter groups (:data:`LEARNABLE`).
        surrogate: the spike surrogate's name.
        surrogate_slope: its slope.
        dtype: ``"float64"`` or ``"float32"``.
        learnable: ``False`` gives the hard-coded filter (buffers, no parameters).

    Returns:
        The filter.
    """
    filt = EgoMotionFilter(cfg, learnable=learnable,
                           surrogate=SurrogateSpike(surrogate, surrogate_slope),
                           dtype=DTYPES[dtype])
    if learnable:
        for group, names in RAW_NAMES.items():
            for n in names:
                getattr(filt, n).requires_grad_(group in learn)
    return filt


def calibrate_filter(filt: EgoMotionFilter, recordings, quantile: float,
                     unseen: str = "prior") -> FilterConfig:
    """Calibrates ``filt``'s tables on prey-free recordings and loads them (in place).

    Args:
        filt: the filter.
        recordings: paths or globs, or :class:`~spikefuse.events.Recording` objects.
        quantile: the silent-epoch quantile of :func:`spikefuse.snn.calibrate.calibrate`.
        unseen: its rule for bins without data.

    Returns:
        The calibrated config.
    """
    from spikefuse.lit.recording_data import resolve_recordings
    from spikefuse.snn.calibrate import calibrate

    items = [recordings] if isinstance(recordings, str | Path) else list(recordings)
    if all(isinstance(r, str | Path) for r in items):
        items = resolve_recordings([str(r) for r in items])
    cfg = calibrate(items, filt.to_config(check_kernels=False), quantile=quantile,
                    unseen=unseen)
    load_tables(filt, cfg)
    return cfg


# ---- losses (pure) ----------------------------------------------------------------------


def gaussian_bin_targets(center_px: torch.Tensor, bin_centers: torch.Tensor, sigma_px: float
                         ) -> torch.Tensor:
    """Soft targets over histogram bins: a Gaussian of ``sigma_px`` around each true position.

    Args:
        center_px: ``(B,)`` true coordinates in px (NaN rows give uniform targets; mask them
            out of the loss).
        bin_centers: ``(n,)`` bin centres in px.
        sigma_px: the Gaussian's standard deviation (px, > 0).

    Returns:
        ``(B, n)`` rows summing to 1, in ``bin_centers``' dtype.
    """
    if not sigma_px > 0:
        raise ValueError(f"sigma_px must be > 0; got {sigma_px!r}")
    c = torch.nan_to_num(center_px.to(bin_centers.dtype), nan=0.0)
    logits = -0.5 * ((bin_centers[None, :] - c[:, None]) / float(sigma_px)) ** 2
    return torch.softmax(logits, dim=1)


def histogram_loss(hist: torch.Tensor, center_px: torch.Tensor, bin_centers: torch.Tensor,
                   sigma_px: float, temperature: float = 1.0) -> torch.Tensor:
    """Cross-entropy of ``softmax(hist / temperature)`` against the Gaussian soft target.

    Args:
        hist: ``(B, n)`` layer-4 histogram (spike counts per bin, differentiable).
        center_px: ``(B,)`` true coordinate along the histogram's axis, px.
        bin_centers: ``(n,)`` bin centres, px.
        sigma_px: target width (px).
        temperature: spikes per logit unit (> 0).

    Returns:
        ``(B,)`` losses (nats).
    """
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0; got {temperature!r}")
    target = gaussian_bin_targets(center_px, bin_centers, sigma_px).to(hist.dtype)
    return -(target * torch.log_softmax(hist / float(temperature), dim=1)).sum(dim=1)


def layer3_dice_loss(s3: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Soft Dice loss ``1 − (2·Σ S3·M + 1) / (Σ S3 + Σ M + 1)`` per sample.

    Args:
        s3: ``(B, 1, H, W)`` layer-3 spikes (0/1, surrogate gradients).
        mask: ``(B, 1, H, W)`` prey mask (bool or 0/1).

    Returns:
        ``(B,)`` in ``[0, 1]``: 0 when the spikes are exactly the mask.
    """
    m = mask.to(s3.dtype)
    inter = (s3 * m).sum(dim=(1, 2, 3))
    return 1.0 - (2.0 * inter + 1.0) / (s3.sum(dim=(1, 2, 3)) + m.sum(dim=(1, 2, 3)) + 1.0)


def silence_loss(s3: torch.Tensor) -> torch.Tensor:
    """``100 · mean(S3)`` per sample (the percentage of pixels spiking): ``(B, 1, H, W)`` →
    ``(B,)``; 0 when layer 3 is silent."""
    return 100.0 * s3.mean(dim=(1, 2, 3))


def clutter_loss(s3: torch.Tensor, center_px: torch.Tensor, radius_px: float) -> torch.Tensor:
    """``100 · mean(S3 · [‖p − c‖ > r])`` per sample: the percentage of pixels that spike
    farther than ``radius_px`` from the true centre — the spikes that can pull the layer-4
    peaks, and so the output, out of the accuracy radius.

    Args:
        s3: ``(B, 1, H, W)`` layer-3 spikes (0/1, surrogate gradients).
        center_px: ``(B, 2)`` true centre ``(x, y)`` px (pixel ``(x, y)`` at column ``x``,
            row ``y``); NaN rows count every pixel as clutter (mask them out).
        radius_px: the disc's radius, px (> 0).

    Returns:
        ``(B,)``; 0 when no pixel outside the disc spikes.
    """
    if not radius_px > 0:
        raise ValueError(f"radius_px must be > 0; got {radius_px!r}")
    _, _, h, w = s3.shape
    ys = torch.arange(h, dtype=s3.dtype, device=s3.device)[None, :, None]
    xs = torch.arange(w, dtype=s3.dtype, device=s3.device)[None, None, :]
    c = center_px.to(s3.dtype)
    d2 = (xs - c[:, 0, None, None]) ** 2 + (ys - c[:, 1, None, None]) ** 2
    outside = ~(d2 <= float(radius_px) ** 2)  # NaN centres: everything outside
    return 100.0 * (s3[:, 0] * outside.to(s3.dtype)).mean(dim=(1, 2))


def _masked_mean(values: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    w = weights.to(values.dtype)
    return (values * w).sum() / w.sum().clamp(min=1.0)


def filter_losses(
    out: FilterOutput,
    batch: Mapping[str, torch.Tensor],
    row_centers: torch.Tensor,
    col_centers: torch.Tensor,
    hist_sigma_px: float = 10.0,
    hist_temperature: float = 1.0,
    hist_weight: float = 1.0,
    mask_weight: float = 0.0,
    silence_weight: float = 1.0,
    clutter_weight: float = 0.0,
    clutter_radius_px: float = 50.0,
) -> dict[str, torch.Tensor]:
    """The fine-tuning objective of one batch (module notes).

    Args:
        out: the filter's output on the batch.
        batch: the samples (``center``, ``visible``, ``labelled``, ``mask``).
        row_centers: ``(n_row_bins,)`` px.
        col_centers: ``(n_col_bins,)`` px.
        hist_sigma_px: width of the soft histogram targets (px).
        hist_temperature: spikes per logit unit of the histogram softmax.
        hist_weight: weight of the histogram term.
        mask_weight: weight of the layer-3 Dice term.
        silence_weight: weight of the silence term.
        clutter_weight: weight of the clutter term (:func:`clutter_loss`, prey visible).
        clutter_radius_px: its disc radius (px; the accuracy radius).

    Returns:
        ``{"loss", "hist", "mask", "silence", "clutter"}`` scalars; every term stays connected
        to the graph (zero-weighted when no sample applies) so that every trained parameter
        gets a gradient, which DDP requires.
    """
    visible = batch["visible"] & batch["labelled"]
    absent = batch["labelled"] & ~batch["visible"]
    center = batch["center"]
    h = 0.5 * (histogram_loss(out.row_hist, center[:, 1], row_centers, hist_sigma_px,
                              hist_temperature)
               + histogram_loss(out.col_hist, center[:, 0], col_centers, hist_sigma_px,
                                hist_temperature))
    hist = _masked_mean(torch.where(visible, h, torch.zeros_like(h)), visible)
    mask = _masked_mean(layer3_dice_loss(out.s3, batch["mask"]), visible)
    silence = _masked_mean(silence_loss(out.s3), absent)
    clutter = _masked_mean(clutter_loss(out.s3, center, clutter_radius_px), visible)
    loss = (hist_weight * hist + mask_weight * mask + silence_weight * silence
            + clutter_weight * clutter)
    return {"loss": loss, "hist": hist.detach(), "mask": mask.detach(),
            "silence": silence.detach(), "clutter": clutter.detach()}


# ---- metrics ------------------------------------------------------------------------------

COUNT_KEYS = ("outputs", "correct", "visible", "seen", "absent", "false_alarms", "ticks",
              "tracked")


class LocalizationCounts:
    """Accumulates docs/design.md's localization metrics over epochs, per recording in time order.

    ``update`` takes a batch of epoch outputs; each recording's epochs must arrive in
    increasing order (the evaluation streams guarantee it) because tracking accuracy follows
    the latest output. Samples with a negative recording id (padding) are skipped. Unlabelled
    epochs are ignored, as in
    :func:`spikefuse.metrics.score_outputs`, which this matches.

    Args:
        radius_px: an output is correct within this distance of the true centre.
    """

    def __init__(self, radius_px: float = 50.0) -> None:
        if not radius_px > 0:
            raise ValueError(f"radius_px must be > 0; got {radius_px!r}")
        self.radius_px = float(radius_px)
        self.reset()

    def reset(self) -> None:
        self.counts = dict.fromkeys(COUNT_KEYS, 0.0)
        self._last: dict[int, tuple[int, np.ndarray | None]] = {}

    def update(self, found, position, center, visible, labelled, recording, epoch) -> None:
        """Adds a batch.

        Args:
            found: ``(B,)`` bool outputs.
            position: ``(B, 2)`` ``(x, y)`` px.
            center: ``(B, 2)`` true centre px (NaN when not visible).
            visible: ``(B,)`` bool.
            labelled: ``(B,)`` bool.
            recording: ``(B,)`` recording ids.
            epoch: ``(B,)`` epoch indices.

        Raises:
            ValueError: when a recording's epochs arrive out of order.
        """
        found, visible, labelled = (np.asarray(_np(a), dtype=bool).reshape(-1)
                                    for a in (found, visible, labelled))
        position = np.asarray(_np(position), dtype=np.float64).reshape(-1, 2)
        center = np.asarray(_np(center), dtype=np.float64).reshape(-1, 2)
        recording = np.asarray(_np(recording), dtype=np.int64).reshape(-1)
        epoch = np.asarray(_np(epoch), dtype=np.int64).reshape(-1)
        err = np.linalg.norm(position - center, axis=1)
        near = visible & (err <= self.radius_px)
        c = self.counts
        for i in range(found.size):
            r, e = int(recording[i]), int(epoch[i])
            if r < 0:  # padding (RecordingEpochs.padding_sample)
                continue
            prev_e, last = self._last.get(r, (-1, None))
            if e <= prev_e:
                raise ValueError(f"recording {r}: epoch {e} after epoch {prev_e}; tracking needs "
                                 "each recording's epochs in time order")
            if found[i]:
                last = position[i].copy()
            self._last[r] = (e, last)
            if not labelled[i]:
                continue
            if found[i]:
                c["outputs"] += 1
                c["correct"] += float(near[i])
            if visible[i]:
                c["visible"] += 1
                c["seen"] += float(found[i])
                c["ticks"] += 1
                c["tracked"] += float(last is not None and np.linalg.norm(last - center[i])
                                      <= self.radius_px)
            else:
                c["absent"] += 1
                c["false_alarms"] += float(found[i])

    def as_tensor(self, device=None) -> torch.Tensor:
        """The counts as a float64 vector (in :data:`COUNT_KEYS` order), e.g. to sum over
        ranks."""
        return torch.tensor([self.counts[k] for k in COUNT_KEYS], dtype=torch.float64,
                            device=device)

    @staticmethod
    def ratios(counts: torch.Tensor | Sequence[float]) -> dict[str, float]:
        """The metrics from a count vector; a ratio without anything to count is NaN."""
        c = dict(zip(COUNT_KEYS, (float(v) for v in counts), strict=True))

        def ratio(a, b):
            return c[a] / c[b] if c[b] else float("nan")

        acc, hit = ratio("correct", "outputs"), ratio("correct", "visible")
        return {"accuracy": acc, "hit_rate": hit, "f1": f_beta(acc, hit),
                "recall": ratio("seen", "visible"),
                "false_alarm": ratio("false_alarms", "absent"),
                "tracking_accuracy": ratio("tracked", "ticks"), "outputs": c["outputs"]}

    def compute(self) -> dict[str, float]:
        """The metrics of this process's counts."""
        return self.ratios(self.as_tensor())


def _np(a):
    return a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else a


def reduce_counts(module: L.LightningModule, counts: torch.Tensor) -> torch.Tensor:
    """Sums a count vector over the DDP ranks (unchanged in a single process)."""
    trainer = getattr(module, "_trainer", None)
    if trainer is None or trainer.world_size == 1:
        return counts
    return trainer.strategy.reduce(counts.to(module.device), reduce_op="sum").cpu()


# ---- the system ---------------------------------------------------------------------------


class FilterModule(L.LightningModule):
    """Fine-tunes the ego-motion filter with surrogate gradients (see the module notes).

    Args:
        height: sensor ``H`` in px.
        width: sensor ``W`` in px.
        span: span ``s``.
        threshold: initial ``θ``.
        epoch_us: epoch τ in µs (must equal the data module's).
        velocity_step_px: ``Δ_v`` px per velocity bin.
        velocity_table: initial ``V[0 … K_v]`` (default ``V[k] = k``, ``K_v = s``).
        depth_step_m: ``Δ_d`` m per depth bin.
        depth_table: initial ``D[0 … K_d]`` (default ``floor(exp(0.4k)) − 1``, ``K_d = 16``).
        hist_bin: layer-4 bin width ``β`` px.
        min_activity: ``found`` iff at least this many layer-3 spikes.
        binarize: layer 1 binarizes counts.
        init_config: a JSON file (or mapping) of :class:`FilterConfig` fields to start from
            instead of the fields above, e.g. saved calibrated tables; stored in the
            checkpoint's hyperparameters as the mapping itself.
        calibrate_on: prey-free recordings (paths, globs) to calibrate the tables on at the
            set-up of the first ``fit`` / ``validate`` / ``test``
            (:func:`spikefuse.snn.calibrate.calibrate`), before fine-tuning; skipped when
            resuming from a checkpoint (the checkpoint holds the tables).
        calibration_quantile: the calibration's silent-epoch quantile.
        calibration_unseen: the calibration's rule for bins without data.
        learnable: train (``True``) or keep the filter hard-coded (a baseline for
            ``validate``).
        learn: which parameter groups train (:data:`LEARNABLE`); the others stay fixed.
        surrogate: the spike surrogate (:data:`~spikefuse.snn.surrogate.SURROGATES`).
        surrogate_slope: its slope (1 / membrane unit; the membrane counts events).
        lr: Adam learning rate of the tables and ``θ`` (in events per step, roughly).
        kernel_lr: Adam learning rate of the span kernels (default ``lr``).
        hist_sigma_px: width of the histogram soft targets (px).
        hist_temperature: spikes per logit unit in the histogram softmax.
        hist_weight: weight of the histogram loss.
        mask_weight: weight of the layer-3 Dice loss against the prey mask.
        silence_weight: weight of the silence loss on epochs without the prey.
        clutter_weight: weight of the clutter loss (layer-3 spikes farther than
            ``radius_px`` from the prey, on epochs with the prey visible).
        radius_px: accuracy radius of the metrics and of the clutter loss (px).
        dtype: ``"float64"`` (exact, the default) or ``"float32"`` (faster; exact only for
            integer weights, see :mod:`spikefuse.snn.module`).
    """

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
        calibration_unseen: Literal["prior", "hold"] = "prior",
        learnable: bool = True,
        learn: list[str] | None = None,
        surrogate: str = "fast_sigmoid",
        surrogate_slope: float = 1.0,
        lr: float = 0.003,
        kernel_lr: float | None = None,
        hist_sigma_px: float = 10.0,
        hist_temperature: float = 1.0,
        hist_weight: float = 1.0,
        mask_weight: float = 0.0,
        silence_weight: float = 1.0,
        clutter_weight: float = 0.0,
        radius_px: float = 50.0,
        dtype: Literal["float64", "float32"] = "float64",
    ) -> None:
        super().__init__()
        learn = check_filter_settings(learn, surrogate, dtype)
        for name, v in (("lr", lr), ("hist_sigma_px", hist_sigma_px),
                        ("hist_temperature", hist_temperature), ("radius_px", radius_px)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0; got {v!r}")
        for name, v in (("hist_weight", hist_weight), ("mask_weight", mask_weight),
                        ("silence_weight", silence_weight), ("clutter_weight", clutter_weight)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number ≥ 0; got {v!r}")
        if init_config is not None and not isinstance(init_config, Mapping):
            init_config = read_filter_config(init_config)
        self.save_hyperparameters()
        self.hparams.init_config = init_config  # the mapping, not the path: self-contained
        self.hparams.learn = learn
        cfg = build_filter_config(
            height, width, init_config, span=span, threshold=threshold, epoch_us=epoch_us,
            velocity_step_px=velocity_step_px, velocity_table=velocity_table,
            depth_step_m=depth_step_m, depth_table=depth_table, hist_bin=hist_bin,
            min_activity=min_activity, binarize=binarize)
        self.filter = build_learnable_filter(cfg, learn, surrogate, surrogate_slope, dtype,
                                             learnable)
        self.metrics = {s: LocalizationCounts(radius_px) for s in ("val", "test")}
        self._calibrated = False

    # ---- set-up -------------------------------------------------------------------------

    @property
    def cfg(self) -> FilterConfig:
        """The filter's construction settings (tables as calibrated or initialized)."""
        return self.filter.cfg

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if dm is not None:
            check_data_matches(self.cfg, dm)
        hp = self.hparams
        resuming = self._trainer is not None and self.trainer.ckpt_path is not None
        if hp.calibrate_on is not None and not resuming and not self._calibrated:
            self.calibrate(hp.calibrate_on)

    def calibrate(self, recordings, quantile: float | None = None) -> FilterConfig:
        """Calibrates the tables on prey-free recordings and loads them into the filter.

        Args:
            recordings: paths or globs (or :class:`~spikefuse.events.Recording` objects).
            quantile: silent-epoch quantile (default ``calibration_quantile``).

        Returns:
            The calibrated config.
        """
        hp = self.hparams
        cfg = calibrate_filter(self.filter, recordings, hp.calibration_quantile
                               if quantile is None else quantile, hp.calibration_unseen)
        self._calibrated = True
        return cfg

    # ---- steps --------------------------------------------------------------------------

    def forward(self, batch: Mapping[str, torch.Tensor]) -> FilterOutput:
        """The filter on a batch of epoch samples (``counts``, ``velocity``, ``depth``,
        ``has_depth``); depth is left out when no sample has any."""
        return run_filter(self.filter, batch)

    def _losses(self, batch, out):
        hp = self.hparams
        return filter_losses(out, batch, self.filter.row_centers, self.filter.col_centers,
                             hp.hist_sigma_px, hp.hist_temperature, hp.hist_weight,
                             hp.mask_weight, hp.silence_weight, hp.clutter_weight, hp.radius_px)

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        out = self(batch)
        losses = self._losses(batch, out)
        loss = losses["loss"] + keepalive(self.filter)
        bs = int(batch["counts"].shape[0])
        self.log("train/loss", losses["loss"].detach(), prog_bar=True, batch_size=bs)
        for k in ("hist", "mask", "silence", "clutter"):
            self.log(f"train/{k}", losses[k], batch_size=bs)
        return loss

    def on_train_batch_end(self, outputs, batch, batch_idx: int) -> None:
        if self.filter.learnable:
            project_constraints(self.filter)

    def on_train_epoch_end(self) -> None:
        for k, v in table_scalars(self.filter).items():
            self.log(f"tables/{k}", v, sync_dist=True)  # the same on every rank

    def _eval_step(self, split: str, batch) -> None:
        out = self(batch)
        losses = self._losses(batch, out)
        if bool(batch["labelled"].any()):  # not on a batch of padding
            self.log(f"{split}/loss", losses["loss"], batch_size=int(batch["counts"].shape[0]))
        self.metrics[split].update(out.found, out.position, batch["center"], batch["visible"],
                                   batch["labelled"], batch["recording"], batch["epoch"])

    def _eval_epoch_end(self, split: str) -> None:
        counts = reduce_counts(self, self.metrics[split].as_tensor())
        self.metrics[split].reset()
        for k, v in LocalizationCounts.ratios(counts).items():
            self.log(f"{split}/{k}", float(v), prog_bar=k in ("accuracy", "hit_rate"),
                     sync_dist=True)  # already summed over ranks: the mean is the value

    def on_validation_epoch_start(self) -> None:
        self.metrics["val"].reset()

    def validation_step(self, batch, batch_idx: int) -> None:
        self._eval_step("val", batch)

    def on_validation_epoch_end(self) -> None:
        self._eval_epoch_end("val")

    def on_test_epoch_start(self) -> None:
        self.metrics["test"].reset()

    def test_step(self, batch, batch_idx: int) -> None:
        self._eval_step("test", batch)

    def on_test_epoch_end(self) -> None:
        self._eval_epoch_end("test")

    def predict_step(self, batch, batch_idx: int) -> dict[str, torch.Tensor]:
        out = self(batch)
        return {"position": out.position, "found": out.found, "recording": batch["recording"],
                "epoch": batch["epoch"], "t_end_us": batch["t_end_us"]}

    def configure_optimizers(self):
        if not self.filter.learnable:
            raise ValueError("a hard-coded FilterModule (learnable=False) cannot be fitted; "
                             "use validate/test")
        return torch.optim.Adam(filter_param_groups(self.filter, self.hparams.learn,
                                                    self.hparams.lr, self.hparams.kernel_lr))

    def on_fit_end(self) -> None:
        """Writes ``learned_filter.json`` (:func:`filter_state`) to the logger's folder (none
        without a logger)."""
        if self.trainer.logger is None:
            return
        # trainer.log_dir broadcasts from rank 0: every rank asks, rank 0 writes
        log_dir = self.trainer.log_dir
        if log_dir is not None and self.trainer.is_global_zero:
            path = Path(log_dir) / "learned_filter.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(filter_state(self.filter), indent=2))


@torch.no_grad()
def evaluate_filter(
    filt: EgoMotionFilter,
    recordings,
    radius_px: float = 50.0,
    batch_size: int = 32,
    max_epochs_per_recording: int | None = None,
) -> dict[str, float]:
    """docs/design.md's localization metrics of a filter on whole recordings, epoch by epoch.

    Streams every epoch of every recording (in time order, in this process) through ``filt``
    (hard-coded or learned) and scores its outputs with :class:`LocalizationCounts`.

    Args:
        filt: the filter; its config gives the epoch and the polarity.
        recordings: paths or globs (:func:`~spikefuse.lit.recording_data.resolve_recordings`).
        radius_px: the accuracy radius.
        batch_size: epochs per forward pass.
        max_epochs_per_recording: score only the first epochs of each recording.

    Returns:
        :meth:`LocalizationCounts.ratios` (``accuracy``, ``hit_rate``, ``recall``,
        ``false_alarm``, ``tracking_accuracy``, ``outputs``) plus ``epochs``.
    """
    from spikefuse.lit.recording_data import RecordingEpochs, recording_info, resolve_recordings

    cfg = filt.cfg
    infos = [recording_info(p, cfg.epoch_us) for p in resolve_recordings(recordings)]
    ds = RecordingEpochs(infos, cfg.epoch_us, batch_size=batch_size, polarity=cfg.polarity,
                         max_epochs_per_recording=max_epochs_per_recording)
    counts = LocalizationCounts(radius_px)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size)
    was_training = filt.training
    filt.eval()
    n = 0
    try:
        for batch in loader:
            out = run_filter(filt, batch)
            counts.update(out.found, out.position, batch["center"], batch["visible"],
                          batch["labelled"], batch["recording"], batch["epoch"])
            n += int(batch["counts"].shape[0])
    finally:
        filt.train(was_training)
    return {**counts.compute(), "epochs": float(n)}


# ---- shared by FilterModule and SpikeFuseModule ---------------------------------------------


def run_filter(filt: EgoMotionFilter, batch: Mapping[str, torch.Tensor]) -> FilterOutput:
    """Runs ``filt`` on a batch of epoch samples; depth is passed only when some sample has a
    depth map (the others then hold zeros: unknown depth, bin 0)."""
    depth = batch["depth"] if bool(batch["has_depth"].any()) else None
    return filt(batch["counts"], batch["velocity"], depth)


def keepalive(module: torch.nn.Module) -> torch.Tensor:
    """``0 · Σ p`` over the trainable parameters: keeps every one in the graph (DDP expects a
    gradient for each, even when e.g. no depth map reached the depth table)."""
    params = [p for p in module.parameters() if p.requires_grad]
    if not params:
        return torch.zeros(())
    return sum(p.sum() for p in params) * 0.0


def filter_param_groups(filt: EgoMotionFilter, learn: Sequence[str], lr: float,
                        kernel_lr: float | None = None) -> list[dict[str, Any]]:
    """Optimizer parameter groups of the trained parameters (kernels at ``kernel_lr``)."""
    groups = []
    tables = [getattr(filt, n) for g in learn if g != "span" for n in RAW_NAMES[g]]
    if tables:
        groups.append({"params": tables, "lr": float(lr)})
    if "span" in learn:
        groups.append({"params": [filt.span_h_raw, filt.span_v_raw],
                       "lr": float(lr if kernel_lr is None else kernel_lr)})
    if not groups:
        raise ValueError("learn is empty: nothing to train")
    return groups


def table_scalars(filt: EgoMotionFilter) -> dict[str, float]:
    """The learned values as named scalars for the logger: ``theta``, ``V{k}``, ``D{k}``,
    ``w_h{k}``, ``w_v{k}``."""
    p = filt.effective_parameters()
    out = {"theta": float(p["threshold"])}
    for prefix, key in (("V", "velocity_table"), ("D", "depth_table"), ("w_h", "span_h"),
                        ("w_v", "span_v")):
        for k, v in enumerate(p[key].tolist()):
            out[f"{prefix}{k}"] = float(v)
    return out


def check_data_matches(cfg: FilterConfig, dm) -> None:
    """Raises ValueError when a data module's sensor size, epoch or polarity differ from the
    filter's (checked once the data module has been set up)."""
    if hasattr(dm, "setup") and not getattr(dm, "recordings", None):
        return
    size = getattr(dm, "sensor_size", None)
    if size is not None and tuple(size) != cfg.sensor_size:
        raise ValueError(f"the recordings are {size[0]}×{size[1]} px but the filter is "
                         f"{cfg.width}×{cfg.height} (set the module's width and height)")
    hp = getattr(dm, "hparams", {})
    if "epoch_us" in hp and int(hp["epoch_us"]) != cfg.epoch_us:
        raise ValueError(f"the data module's epoch_us ({hp['epoch_us']}) differs from the "
                         f"filter's ({cfg.epoch_us})")
    if "polarity" in hp and hp["polarity"] != cfg.polarity:
        raise ValueError(f"the data module counts {hp['polarity']!r} events but the filter's "
                         f"polarity is {cfg.polarity!r}")


__all__ = ["COUNT_KEYS", "DTYPES", "LEARNABLE", "RAW_NAMES", "FilterModule",
           "LocalizationCounts", "build_filter_config", "build_learnable_filter",
           "calibrate_filter", "check_data_matches", "check_filter_settings", "evaluate_filter",
           "filter_losses", "filter_param_groups", "filter_state", "gaussian_bin_targets",
           "histogram_loss", "keepalive", "layer3_dice_loss", "load_tables",
           "project_constraints", "read_filter_config", "reduce_counts", "run_filter",
           "silence_loss", "table_scalars"]
