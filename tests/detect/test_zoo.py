"""The detector zoo: every model builds, runs and trains a step; checkpoints load safely."""

from __future__ import annotations

import pickle

import pytest
import torch

from spikefuse.detect import DETECTOR_NAMES, build_detector, load_detector, save_detector
from spikefuse.detect.zoo import TinyBackbone, count_parameters

# models whose step takes well over 10 s on a shared 2-core CPU
SLOW = {"fasterrcnn_resnet50_fpn", "retinanet_resnet50_fpn", "fasterrcnn_googlenet",
        "ssdlite320_mobilenet_v3_large", "fasterrcnn_mobilenet_v3_large_fpn",
        "fcos_resnet50_fpn"}


def _batch():
    g = torch.Generator().manual_seed(0)
    images = [torch.rand(3, 128, 128, generator=g), torch.rand(3, 128, 128, generator=g)]
    targets = [{"boxes": torch.tensor([[20.0, 30.0, 60.0, 62.0]]), "labels": torch.tensor([1])},
               {"boxes": torch.zeros(0, 4), "labels": torch.zeros(0, dtype=torch.int64)}]
    return images, targets


def test_names():
    assert DETECTOR_NAMES == (
        "fasterrcnn_resnet50_fpn", "fasterrcnn_mobilenet_v3_large_fpn",
        "fasterrcnn_mobilenet_v3_large_320_fpn", "fasterrcnn_googlenet",
        "fasterrcnn_squeezenet1_1", "retinanet_resnet50_fpn", "fcos_resnet50_fpn",
        "ssdlite320_mobilenet_v3_large", "fcos_tiny")


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in DETECTOR_NAMES])
def test_build_forward_and_train_step(name):
    torch.manual_seed(0)
    model = build_detector(name, min_size=128, max_size=128)
    images, targets = _batch()
    model.train()
    losses = model(images, targets)
    loss = sum(losses.values())
    assert torch.isfinite(loss)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)
    opt.zero_grad()
    loss.backward()
    opt.step()
    model.eval()
    with torch.no_grad():
        out = model(images)
    assert len(out) == 2
    for o in out:
        assert o["boxes"].shape[1:] == (4,) and o["scores"].shape == o["labels"].shape
        assert set(o["labels"].tolist()) <= {0, 1}  # sigmoid heads also score index 0


def test_fcos_tiny_is_small_and_keeps_full_resolution():
    model = build_detector("fcos_tiny")
    assert count_parameters(model) < 1_000_000
    assert model.transform.min_size == (512,) and model.transform.max_size == 640
    feats = TinyBackbone()(torch.zeros(1, 3, 512, 640))
    assert [tuple(f.shape[-2:]) for f in feats.values()] == [(64, 80), (32, 40)]


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown detector 'yolo'.*fcos_tiny"):
        build_detector("yolo")
    with pytest.raises(ValueError, match="weights"):
        build_detector("fcos_tiny", weights="DEFAULT")
    with pytest.raises(ValueError, match="num_classes"):
        build_detector("fcos_tiny", num_classes=1)
    with pytest.raises(ValueError, match="no_such_option"):
        build_detector("fasterrcnn_squeezenet1_1", no_such_option=3)


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = build_detector("fcos_tiny", min_size=128, max_size=128).eval()
    path = save_detector(model, tmp_path / "tiny.pt", "fcos_tiny", min_size=128, max_size=128)
    loaded = load_detector(None, path)
    images, _ = _batch()
    with torch.no_grad():
        a, b = model(images), loaded(images)
    for x, y in zip(a, b, strict=True):
        for k in ("boxes", "scores", "labels"):
            torch.testing.assert_close(x[k], y[k], rtol=0, atol=0)
    # a bare state dict loads too, given the name
    torch.save(model.state_dict(), tmp_path / "bare.pt")
    load_detector("fcos_tiny", tmp_path / "bare.pt", min_size=128, max_size=128)


def test_bad_checkpoints(tmp_path):
    model = build_detector("fcos_tiny")
    path = save_detector(model, tmp_path / "tiny.pt", "fcos_tiny")
    with pytest.raises(ValueError, match="no such checkpoint"):
        load_detector("fcos_tiny", tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="holds a 'fcos_tiny' model"):
        load_detector("fcos_resnet50_fpn", path)
    with pytest.raises(ValueError, match="unknown detector"):
        load_detector("nope", path)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="weights-only"):
        load_detector("fcos_tiny", tmp_path / "junk.pt")
    with (tmp_path / "evil.pt").open("wb") as fh:  # an arbitrary pickled object is refused
        pickle.dump({"state_dict": TinyBackbone}, fh)
    with pytest.raises(ValueError, match="weights-only"):
        load_detector("fcos_tiny", tmp_path / "evil.pt")
    torch.save(build_detector("fcos_tiny", out_channels=32).state_dict(), tmp_path / "other.pt")
    with pytest.raises(ValueError, match="do not fit"):
        load_detector("fcos_tiny", tmp_path / "other.pt")
    torch.save({"a": 1}, tmp_path / "dict.pt")
    with pytest.raises(ValueError, match="no model weights"):
        load_detector("fcos_tiny", tmp_path / "dict.pt")


def test_grow_class_rows_hand_cases():
    from spikefuse.detect.zoo import grow_class_rows

    # anchor-major (FCOS / RetinaNet / SSD heads): row a·C + c; 3 anchors, 2 → 4 classes
    old = torch.arange(6.0).view(6, 1)
    new = torch.full((12, 1), -1.0)
    got = grow_class_rows(old, new, "head.classification_head.cls_logits.weight", 2, 4)
    assert got.view(-1).tolist() == [0, 1, -1, -1, 2, 3, -1, -1, 4, 5, -1, -1]
    assert float(new.sum()) == -12.0  # the model's tensor is not written
    # class-major (Faster R-CNN's box regression): row c·4 + j
    old = torch.arange(8.0).view(8, 1)
    got = grow_class_rows(old, torch.full((12, 1), -1.0),
                          "roi_heads.box_predictor.bbox_pred.weight", 2, 3)
    assert got.view(-1).tolist() == [*range(8), -1, -1, -1, -1]
    with pytest.raises(ValueError, match="not a class-head tensor"):
        grow_class_rows(old, torch.zeros(12, 1), "backbone.conv.weight", 2, 3)
    with pytest.raises(ValueError, match="do not fit"):
        grow_class_rows(torch.zeros(7, 1), torch.zeros(12, 1),
                        "roi_heads.box_predictor.bbox_pred.weight", 2, 3)


@pytest.mark.parametrize("name", ["fcos_tiny", "fasterrcnn_squeezenet1_1"])
def test_load_detector_grows_classes(tmp_path, name):
    """A drone detector loaded with the distractor classes keeps every weight it had: all
    tensors equal, the class heads' old rows equal, and (FCOS) the same drone logits."""
    from spikefuse.detect.zoo import DETECTION_CLASSES

    torch.manual_seed(0)
    small = build_detector(name, min_size=128, max_size=128).eval()
    path = save_detector(small, tmp_path / "two.pt", name, min_size=128, max_size=128)
    with pytest.raises(ValueError, match="do not fit"):
        load_detector(name, path, num_classes=len(DETECTION_CLASSES))
    grown = load_detector(name, path, num_classes=len(DETECTION_CLASSES), grow_classes=True)
    with pytest.raises(ValueError, match="cannot shrink"):
        load_detector(name, save_detector(grown, tmp_path / "five.pt", name, 5), num_classes=2,
                      grow_classes=True)
    old, new = small.state_dict(), grown.state_dict()
    assert old.keys() == new.keys()
    changed = [k for k in old if old[k].shape != new[k].shape]
    assert changed  # the class heads
    for k in old:
        if k not in changed:
            assert torch.equal(old[k], new[k]), k
        elif "bbox_pred" in k:
            assert torch.equal(new[k][:old[k].shape[0]], old[k])
        else:
            assert torch.equal(new[k][:2], old[k]), k
    if name == "fcos_tiny":
        images = torch.rand(1, 3, 128, 128)
        with torch.no_grad():
            a = small.head(list(small.backbone(images).values()))["cls_logits"]
            b = grown.head(list(grown.backbone(images).values()))["cls_logits"]
        assert b.shape[-1] == len(DETECTION_CLASSES)
        torch.testing.assert_close(b[..., :2], a, rtol=1e-5, atol=1e-4)  # conv blocking differs
