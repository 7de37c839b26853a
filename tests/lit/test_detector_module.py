"""DetectorModule: metrics, a short fit on a tiny layout, checkpoint round trips."""

from __future__ import annotations

import lightning as L
import pytest
import torch

from spikefuse.detect import load_detector
from spikefuse.detect.data import DroneVideoDataModule
from spikefuse.lit import DetectorModule, DroneFrameMetrics
from spikefuse.lit.detector import MAP_BACKEND
from tests.detect import make_tiny_layout


def _pred(box, score, label=1):
    return {"boxes": torch.tensor([box], dtype=torch.float32), "scores": torch.tensor([score]),
            "labels": torch.tensor([label])}


def _target(box=None, negative=False, dist=0, scale=1.0):
    boxes = torch.zeros(0, 4) if box is None else torch.tensor([box], dtype=torch.float32)
    return {"boxes": boxes, "labels": torch.ones(len(boxes), dtype=torch.int64),
            "negative": torch.tensor(negative), "distance_bin": torch.tensor(dist),
            "scale": torch.tensor([scale, scale])}


def test_frame_metrics():
    m = DroneFrameMetrics(centre_radius_px=50, score_threshold=0.5)
    m.update(
        [_pred([100, 100, 120, 120], 0.9),  # hit, called
         _pred([300, 300, 320, 320], 0.3),  # miss (far), not called
         _pred([10, 10, 20, 20], 0.8),  # false alarm on a bird frame
         _pred([10, 10, 20, 20], 0.2),  # quiet on a bird frame
         _pred([55, 55, 65, 65], 0.9, label=0),  # only a non-drone label: no drone box
         _pred([20, 20, 30, 30], 0.9)],  # half-size frame: 30 px off → 60 px original, miss
        [_target([90, 90, 110, 110], dist=0), _target([100, 100, 120, 120], dist=2),
         _target(None, negative=True), _target(None, negative=True),
         _target([50, 50, 70, 70], dist=1), _target([50, 50, 60, 60], dist=0, scale=0.5)])
    out = m.compute()
    assert out["centre_acc"] == pytest.approx(1 / 4)
    assert out["centre_acc_close"] == pytest.approx(1 / 2)
    assert out["centre_acc_distant"] == 0.0 and out["centre_acc_medium"] == 0.0
    assert out["precision"] == pytest.approx(2 / 3)  # tp: frames 0, 5; fp: frame 2
    assert out["recall"] == pytest.approx(2 / 4)
    assert out["false_alarm"] == pytest.approx(1 / 2)
    assert out["false_alarm_negatives"] == pytest.approx(1 / 2)
    assert out["called_centre_acc"] == pytest.approx(1 / 4)  # frame 0 only
    assert out["detection_margin"] == pytest.approx(1 / 4 - 1 / 2)
    m.reset()
    assert torch.isnan(torch.tensor(m.compute()["centre_acc"]))


@pytest.fixture
def tiny_dm(tmp_path):
    root = make_tiny_layout(tmp_path / "tiny")
    return DroneVideoDataModule(root=str(root), batch_size=2, val_fraction=0.5, frame_stride=3,
                                resize=(128, 96))


def _trainer(tmp_path, **kw):
    return L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                     enable_progress_bar=False, enable_model_summary=False,
                     default_root_dir=tmp_path, **kw)


def test_fit_logs_metrics_and_checkpoint_round_trip(tmp_path, tiny_dm):
    L.seed_everything(0)
    module = DetectorModule(name="fcos_tiny", image_min_size=96, image_max_size=128, lr=0.005,
                            warmup_steps=1)
    trainer = _trainer(tmp_path, max_epochs=1, limit_train_batches=2, limit_val_batches=2,
                       num_sanity_val_steps=0)
    trainer.fit(module, datamodule=tiny_dm)
    logged = trainer.logged_metrics
    for key in ("train/loss", "val/centre_acc", "val/precision", "val/recall",
                "val/false_alarm_negatives", "val/centre_acc_close"):
        assert key in logged, key
    assert ("val/map_50" in logged) == (MAP_BACKEND is not None)

    ckpt = tmp_path / "m.ckpt"
    trainer.save_checkpoint(ckpt)
    images = [torch.rand(3, 96, 128, generator=torch.Generator().manual_seed(1))]
    module.eval()
    with torch.no_grad():
        ref = module(images)[0]
    again = DetectorModule.load_from_checkpoint(ckpt, weights_only=True).eval()
    assert again.hparams.name == "fcos_tiny" and again.hparams.image_min_size == 96
    via_zoo = load_detector(None, ckpt)  # the Lightning checkpoint, read weights-only
    exported = load_detector(None, module.export_detector(tmp_path / "tiny.pt"))
    with torch.no_grad():
        for model in (again, via_zoo, exported):
            out = model(images)[0]
            for k in ("boxes", "scores", "labels"):
                torch.testing.assert_close(out[k], ref[k], rtol=0, atol=0)


def test_training_step_returns_the_loss_sum(tiny_dm):
    torch.manual_seed(0)
    module = DetectorModule(name="fasterrcnn_squeezenet1_1", image_min_size=96,
                            image_max_size=128)
    tiny_dm.setup("fit")
    batch = next(iter(tiny_dm.train_dataloader()))
    module.train()
    loss = module.training_step(batch, 0)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    assert any(p.grad is not None for p in module.model.parameters())


def test_bad_optimizer_and_name():
    with pytest.raises(ValueError, match="unknown detector"):
        DetectorModule(name="nope")


def test_init_weights_start_from_a_checkpoint_and_skip_resize(tmp_path):
    torch.manual_seed(0)
    a = DetectorModule(name="fcos_tiny", image_min_size=48, image_max_size=64, compute_map=False)
    path = a.export_detector(tmp_path / "a.pt")
    b = DetectorModule(name="fcos_tiny", image_min_size=48, image_max_size=64,
                       compute_map=False, init_weights=str(path), train_at_input_size=True)
    assert b.model.training and b.model.transform._skip_resize
    assert not a.model.transform._skip_resize
    x = [torch.rand(3, 48, 64)]
    a.eval()
    b.eval()
    with torch.no_grad():
        pa, pb = a(x)[0], b(x)[0]
    torch.testing.assert_close(pa["boxes"], pb["boxes"])
    torch.testing.assert_close(pa["scores"], pb["scores"])
    with pytest.raises(ValueError, match="no such checkpoint"):
        DetectorModule(name="fcos_tiny", init_weights=str(tmp_path / "missing.pt"))


def test_top_drone_hit_hand_cases():
    from spikefuse.lit.detector import top_drone_hit

    pred = {"boxes": torch.tensor([[0.0, 0.0, 20.0, 20.0], [100.0, 100.0, 120.0, 120.0]]),
            "scores": torch.tensor([0.9, 0.4]), "labels": torch.tensor([2, 1])}
    near = {"boxes": torch.tensor([[105.0, 105.0, 125.0, 125.0]])}
    far = {"boxes": torch.tensor([[300.0, 300.0, 320.0, 320.0]])}
    assert top_drone_hit(pred, near, 50.0) == (pytest.approx(0.4), True)  # label 2 ignored
    assert top_drone_hit(pred, far, 50.0)[1] is False
    # the scale maps model px back to original px: 283 px apart in model px, 35 px at 1/8
    assert top_drone_hit(pred, {**far, "scale": torch.tensor([8.0, 8.0])}, 50.0)[1] is True
    none = {"boxes": torch.zeros(0, 4), "scores": torch.zeros(0), "labels": torch.zeros(0)}
    assert top_drone_hit(none, near, 50.0) == (float("-inf"), False)


def test_distractor_boxes_are_not_drones():
    """A bird or airplane box in a target (``distractor_labels``) is a no-drone frame for every
    metric, and a drone box next to it is still found."""
    from spikefuse.lit.detector import top_drone_hit

    bird = {"boxes": torch.tensor([[10.0, 10.0, 20.0, 20.0]]), "labels": torch.tensor([3]),
            "negative": torch.tensor(True)}
    both = {"boxes": torch.tensor([[10.0, 10.0, 20.0, 20.0], [200.0, 200.0, 220.0, 220.0]]),
            "labels": torch.tensor([2, 1])}
    on_bird = _pred([10, 10, 20, 20], 0.9)
    assert top_drone_hit(on_bird, bird, 50.0) == (pytest.approx(0.9), False)
    assert top_drone_hit(_pred([205, 205, 215, 215], 0.6), both, 50.0)[1] is True
    assert top_drone_hit(on_bird, both, 50.0)[1] is False
    m = DroneFrameMetrics(score_threshold=0.5)
    m.update([on_bird, _pred([10, 10, 20, 20], 0.9, label=3)], [bird, bird])
    out = m.compute()
    assert out["false_alarm_negatives"] == pytest.approx(1 / 2)  # only the drone-labelled call
    assert out["false_alarm"] == pytest.approx(1 / 2) and torch.isnan(
        torch.tensor(out["centre_acc"]))


def test_fit_with_distractor_classes_grown_from_a_drone_detector(tmp_path):
    """The distractor-class recipe end to end on the tiny layout: a 2-class export starts a
    5-class module, which trains on bird/airplane boxes and exports a 5-class detector."""
    from spikefuse.detect.zoo import DETECTION_CLASSES

    L.seed_everything(0)
    two = DetectorModule(name="fcos_tiny", image_min_size=96, image_max_size=128,
                         compute_map=False)
    path = two.export_detector(tmp_path / "two.pt")
    dm = DroneVideoDataModule(root=str(make_tiny_layout(tmp_path / "tiny")), batch_size=4,
                              val_fraction=0.5, frame_stride=1, resize=(128, 96),
                              distractor_labels=True)
    dm.setup("fit")
    labels = {int(c) for split in ("train", "val") for i in range(len(dm.datasets[split]))
              for c in dm.datasets[split][i][1]["labels"]}
    assert labels == {1, 2, 3}  # drone, airplane, bird
    five = DetectorModule(name="fcos_tiny", num_classes=len(DETECTION_CLASSES),
                          image_min_size=96, image_max_size=128, lr=0.005, warmup_steps=1,
                          init_weights=str(path), init_grow_classes=True)
    trainer = _trainer(tmp_path, max_epochs=1, limit_train_batches=2, limit_val_batches=2,
                       num_sanity_val_steps=0)
    trainer.fit(five, datamodule=dm)
    assert "val/false_alarm_negatives" in trainer.logged_metrics
    again = load_detector(None, five.export_detector(tmp_path / "five.pt"))
    assert again.head.classification_head.num_classes == len(DETECTION_CLASSES)
