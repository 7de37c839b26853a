"""SpikeFuseModule: the filter and the detector train side by side (two optimizers), and the
fused validation runs Algorithm 2 with the CNN schedule and latency it is given."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from spikefuse.fusion import FusionConfig, FusionTracker
from spikefuse.lit import RecordingDataModule, SpikeFuseModule
from spikefuse.lit.filter import LocalizationCounts, run_filter
from spikefuse.lit.joint import EpochCnnSchedule, top_drone
from tests.lit import SIM_SIZE

W, H = SIM_SIZE
FILTER = {"height": H, "width": W, "velocity_step_px": 0.05, "hist_bin": 10}
DETECTOR = {"detector_name": "fcos_tiny", "image_min_size": 120, "image_max_size": 160,
            "detector_kwargs": {"out_channels": 32, "widths": [8, 16, 16, 32]}}


def test_schedule():
    s = EpochCnnSchedule(period_epochs=50, close_period_epochs=8, small_box_px2=9000,
                    latency_epochs=3, on_demand=True)
    assert s.should_start(0, None, 0, 0.0, False)  # the first epoch starts one
    assert not s.should_start(2, 0, 3, 0.0, True)  # busy: one run at a time
    assert s.should_start(3, 0, 3, 0.0, True)  # on demand once free
    assert not s.should_start(49, 0, 3, 0.0, False) and s.should_start(50, 0, 3, 0.0, False)
    assert s.should_start(8, 0, 3, 2500.0, False)  # small box (far): every 8 epochs
    assert not s.should_start(8, 0, 3, 12000.0, False)
    assert not EpochCnnSchedule(on_demand=False).should_start(5, 0, 1, 0.0, True)
    for kwargs in ({"period_epochs": 0}, {"latency_epochs": -1}, {"close_period_epochs": 0}):
        with pytest.raises(ValueError):
            EpochCnnSchedule(**kwargs)


def test_top_drone_scales_to_the_sensor():
    pred = {"boxes": torch.tensor([[0.0, 0, 10, 10], [10, 20, 30, 40], [0, 0, 5, 5]]),
            "scores": torch.tensor([0.9, 0.6, 0.95]), "labels": torch.tensor([1, 1, 0])}
    found, centre, box, score = top_drone(pred, 0.5, (2.0, 0.5))
    assert found and centre == (10.0, 2.5) and box == (0.0, 0.0, 20.0, 5.0)
    assert score == pytest.approx(0.9)
    assert not top_drone(pred, 0.95)[0]
    empty = {"boxes": torch.zeros(0, 4), "scores": torch.zeros(0),
             "labels": torch.zeros(0, dtype=torch.int64)}
    assert top_drone(empty, 0.1)[0] is False


def _dm(sim_recordings, **kw):
    return RecordingDataModule(recordings=[str(p) for p in sim_recordings["prey"][:2]],
                               val_recordings=[str(sim_recordings["prey"][2])], frames=True,
                               batch_size=8, chunk_epochs=16, shuffle_buffer=8, **kw)


def _trainer(tmp_path, **kw):
    return L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                     enable_progress_bar=False, enable_model_summary=False,
                     default_root_dir=tmp_path, num_sanity_val_steps=0, **kw)


def test_both_parts_train_and_the_fused_pipeline_validates(sim_recordings, tmp_path):
    L.seed_everything(0)
    module = SpikeFuseModule(calibrate_on=[str(p) for p in sim_recordings["free"]],
                             frames_per_step=2, gradient_clip_val=5.0, cnn_latency_epochs=2,
                             detector_optimizer="adamw", detector_lr=1e-3, **FILTER,
                             **DETECTOR)
    assert not module.automatic_optimization
    dm = _dm(sim_recordings)
    trainer = _trainer(tmp_path, max_epochs=1, limit_train_batches=3, limit_val_batches=12)
    trainer.fit(module, datamodule=dm)
    calibrated = module.filter.effective_parameters()
    det_before = {k: v.clone() for k, v in module.detector.state_dict().items()}
    trainer = _trainer(tmp_path, max_epochs=1, limit_train_batches=3, limit_val_batches=12)
    trainer.fit(module, datamodule=dm)
    after = module.filter.effective_parameters()
    assert not torch.equal(after["threshold"], calibrated["threshold"])
    assert any(not torch.equal(v, module.detector.state_dict()[k])
               for k, v in det_before.items() if v.is_floating_point())
    for key in ("velocity_table", "depth_table"):
        t = after[key]
        assert bool((t >= 0).all()) and bool((t[1:] >= t[:-1]).all())
    assert bool((after["span_h"] >= 0).all()) and bool((after["span_v"] >= 0).all())
    logged = trainer.logged_metrics
    for key in ("train/filter_loss", "train/detector_loss", "val/fused_accuracy",
                "val/fused_hit_rate", "val/fused_tracking_accuracy", "val/snn_accuracy",
                "val/cnn_runs", "val/cnn_centre_acc", "tables/V3"):
        assert key in logged, key
    assert float(logged["val/cnn_runs"]) >= 1


def test_a_detector_checkpoint_starts_the_detector_and_it_trains(sim_recordings, tmp_path):
    """``detector_checkpoint`` loads the weights and the detector then trains (load_detector
    hands back eval mode, which Lightning would keep through fit)."""
    from spikefuse.detect.zoo import build_detector, save_detector

    torch.manual_seed(0)
    kwargs = {"min_size": 120, "max_size": 160, **DETECTOR["detector_kwargs"]}
    path = save_detector(build_detector("fcos_tiny", **kwargs), tmp_path / "det.pt",
                         "fcos_tiny", **kwargs)
    module = SpikeFuseModule(detector_checkpoint=str(path), frames_per_step=2, **FILTER,
                             **DETECTOR)
    loaded = {k: v.clone() for k, v in module.detector.state_dict().items()}
    assert module.detector.training
    trainer = _trainer(tmp_path, max_epochs=1, limit_train_batches=2, limit_val_batches=2)
    trainer.fit(module, datamodule=_dm(sim_recordings))
    assert torch.isfinite(torch.tensor(float(trainer.logged_metrics["train/detector_loss"])))
    assert any(not torch.equal(v, module.detector.state_dict()[k])
               for k, v in loaded.items() if v.is_floating_point())


def test_fused_validation_is_algorithm_2_on_the_filter_outputs(sim_recordings, tmp_path):
    """A CNN that never reports a drone (score threshold above 1) leaves Algorithm 2 to the
    SNN alone: the module's fused metrics equal a FusionTracker run by hand on the filter's
    outputs, and the CNN runs exactly on its periodic schedule."""
    period = 7
    fusion = {"suspicion_threshold": 2, "snn_radius_px": 30.0}
    module = SpikeFuseModule(score_threshold=1.5, cnn_period_epochs=period,
                             cnn_close_period_epochs=None, cnn_on_demand=False,
                             cnn_latency_epochs=1, fusion=fusion, **FILTER, **DETECTOR)
    dm = _dm(sim_recordings)
    trainer = _trainer(tmp_path)
    trainer.validate(module, datamodule=dm)
    logged = trainer.logged_metrics
    tracker = FusionTracker(FusionConfig(**fusion))
    counts, snn_counts = LocalizationCounts(50.0), LocalizationCounts(50.0)
    n = 0
    with torch.no_grad():
        for batch in dm.val_dataloader():
            out = run_filter(module.filter, batch)
            snn_counts.update(out.found, out.position, batch["center"], batch["visible"],
                              batch["labelled"], batch["recording"], batch["epoch"])
            fused = [tracker.step(bool(f), tuple(p.tolist()), int(t))
                     for f, p, t in zip(out.found, out.position, batch["t_end_us"],
                                        strict=True)]
            counts.update(np.array([f.found for f in fused]),
                          np.array([f.position for f in fused]), batch["center"],
                          batch["visible"], batch["labelled"], batch["recording"],
                          batch["epoch"])
            n += int(batch["counts"].shape[0])
    for name, c in (("fused", counts), ("snn", snn_counts)):
        for k, v in c.compute().items():
            got = float(logged[f"val/{name}_{k}"])
            assert (np.isnan(got) and np.isnan(v)) or got == pytest.approx(v), (name, k)
    assert counts.counts["outputs"] > 0
    assert float(logged["val/cnn_runs"]) == -(-n // period)
    assert float(logged["val/cnn_recall"]) == 0.0


def test_bad_settings_raise(sim_recordings, tmp_path):
    with pytest.raises(ValueError, match="fusion"):
        SpikeFuseModule(fusion={"radius": 3}, **FILTER)
    with pytest.raises(ValueError, match="frames_per_step"):
        SpikeFuseModule(frames_per_step=0, **FILTER)
    with pytest.raises(ValueError, match="detector_optimizer"):
        SpikeFuseModule(detector_optimizer="lbfgs", **FILTER)
    with pytest.raises(ValueError, match="cnn_period_epochs"):
        SpikeFuseModule(cnn_period_epochs=0, **FILTER)
    dm = RecordingDataModule(recordings=[str(sim_recordings["prey"][0])], val_fraction=0.0)
    with pytest.raises(ValueError, match="frames: true"):
        _trainer(tmp_path, max_steps=1).fit(SpikeFuseModule(**FILTER, **DETECTOR),
                                            datamodule=dm)
