"""The detector's second stage: crops, the box choice, labels, files, mining, training."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from spikefuse.detect import build_detector
from spikefuse.detect.infer import FrameDetector, rgb_to_tensor
from spikefuse.detect.verify import (
    DETECTOR_SCORE_WEIGHT,
    BoxVerifier,
    VerifierEnsemble,
    background_boxes,
    choose_verified_box,
    context_boxes,
    crop_boxes,
    drone_candidates,
    edge_energy,
    label_candidates,
    load_verifier,
    mine_background_crops,
    mine_crops,
    part_box,
    save_verifier,
    save_verifier_ensemble,
    verify_output,
)
from spikefuse.detect.zoo import DRONE_LABEL
from spikefuse.lit.verifier import CropDataset, VerifierModule


def constant_verifier(probability: float) -> BoxVerifier:
    """A real BoxVerifier whose weights make every crop score ``probability``."""
    v = BoxVerifier(crop_size=16, width=2).eval()
    with torch.no_grad():
        for p in v.parameters():
            p.zero_()
        v.head.bias.fill_(float(np.log(probability / (1 - probability))))
    return v


def test_context_boxes_hand_computed():
    w = context_boxes(torch.tensor([[10.0, 20.0, 30.0, 30.0], [0.0, 0.0, 4.0, 4.0]]), 2.0, 32.0)
    # longer side 20 → a 40 px square around (20, 25); a 4 px box → the 32 px minimum
    assert w.tolist() == [[0.0, 5.0, 40.0, 45.0], [-14.0, -14.0, 18.0, 18.0]]


def test_crop_of_a_ramp_is_the_ramp():
    xs = torch.arange(32, dtype=torch.float64)
    image = (xs[None, None, :] / 31).expand(3, 32, 32).contiguous()
    crop = crop_boxes(image, torch.tensor([[8.0, 8.0, 24.0, 24.0]]), crop_size=16, context=1.0,
                      min_side_px=1.0)
    assert crop.shape == (1, 3, 16, 16)
    # pixel centres 8.5 … 23.5 of the window sample the ramp at pixels 8 … 23
    expect = (torch.arange(8, 24, dtype=torch.float64) / 31)[None, None, None, :]
    assert torch.allclose(crop, expect.expand(1, 3, 16, 16), atol=1e-12)
    assert crop_boxes(image, torch.zeros(0, 4), crop_size=16).shape == (0, 3, 16, 16)
    with pytest.raises(ValueError, match="image"):
        crop_boxes(image[0], torch.zeros(1, 4))


def test_choose_verified_box_hand_computed():
    i, s = choose_verified_box(torch.tensor([0.9, 0.4]), torch.tensor([0.1, 0.9]),
                               detector_weight=0.5)
    assert i == 1 and s == pytest.approx(0.6)  # sqrt(0.09) = 0.3 < sqrt(0.36) = 0.6
    # the default weight 0.3 leans on the verifier: 0.5^0.3 · 0.8^0.7 = 0.6948 beats
    # 0.9^0.3 · 0.6^0.7 = 0.6777, though the geometric mean prefers the latter (0.632 < 0.735)
    scores, probs = torch.tensor([0.9, 0.5]), torch.tensor([0.6, 0.8])
    assert DETECTOR_SCORE_WEIGHT == 0.3
    i, s = choose_verified_box(torch.tensor([0.5, 0.9]), torch.tensor([0.8, 0.6]))
    assert i == 0 and s == pytest.approx(0.5 ** 0.3 * 0.8 ** 0.7)
    assert choose_verified_box(scores, probs, detector_weight=0.5)[0] == 0
    assert choose_verified_box(scores, probs, detector_weight=0.0) == (1, pytest.approx(0.8))
    with pytest.raises(ValueError, match="detector_weight"):
        choose_verified_box(scores, probs, detector_weight=1.5)
    assert choose_verified_box(torch.zeros(0), torch.zeros(0)) == (-1, 0.0)
    with pytest.raises(ValueError, match="shape"):
        choose_verified_box(torch.zeros(2), torch.zeros(3))


def test_drone_candidates_keep_the_best_drone_boxes():
    out = {"boxes": torch.arange(16, dtype=torch.float32).reshape(4, 4),
           "scores": torch.tensor([0.2, 0.9, 0.6, 0.03]),
           "labels": torch.tensor([DRONE_LABEL, 2, DRONE_LABEL, DRONE_LABEL])}
    boxes, scores = drone_candidates(out, top_k=5, min_score=0.05)
    assert scores.tolist() == pytest.approx([0.6, 0.2]) and boxes[0].tolist() == [8, 9, 10, 11]
    assert drone_candidates(out, top_k=1, min_score=0.0)[1].tolist() == pytest.approx([0.6])
    with pytest.raises(ValueError, match="top_k"):
        drone_candidates(out, 0, 0.0)


def test_part_box_lies_inside():
    rng = np.random.default_rng(0)
    box = torch.tensor([10.0, 20.0, 110.0, 70.0])
    for _ in range(50):
        x0, y0, x1, y1 = part_box(box, rng).tolist()
        assert 10 <= x0 < x1 <= 110 and 20 <= y0 < y1 <= 70
        assert 30 - 1e-9 <= x1 - x0 <= 60 + 1e-9 and 15 - 1e-9 <= y1 - y0 <= 30 + 1e-9


def test_label_candidates_hand_computed():
    drone = torch.tensor([100.0, 100.0, 120.0, 110.0])  # centre (110, 105), longer side 20
    boxes = torch.tensor([[105.0, 100.0, 125.0, 110.0],   # 5 px away: positive (≤ 15)
                          [130.0, 100.0, 150.0, 110.0],   # 30 px: left out
                          [200.0, 100.0, 220.0, 110.0]])  # 100 px: negative
    assert label_candidates(boxes, drone).tolist() == [1, -1, 0]
    assert label_candidates(boxes, None).tolist() == [0, 0, 0]


def test_verify_output_picks_by_the_combined_score():
    out = {"boxes": torch.tensor([[0.0, 0.0, 8.0, 8.0], [10.0, 10.0, 20.0, 20.0]]),
           "scores": torch.tensor([0.3, 0.8]), "labels": torch.tensor([DRONE_LABEL] * 2)}
    image = torch.rand(3, 32, 32, generator=torch.Generator().manual_seed(0))
    got = verify_output(out, image, constant_verifier(0.5))
    assert got["boxes"].tolist() == [[10.0, 10.0, 20.0, 20.0]]
    assert float(got["scores"][0]) == pytest.approx(0.8 ** 0.3 * 0.5 ** 0.7, rel=1e-6)
    none = verify_output({k: v[:0] for k, v in out.items()}, image, constant_verifier(0.5))
    assert none["boxes"].shape == (0, 4) and none["scores"].numel() == 0


def test_frame_detector_with_a_verifier_thresholds_the_combined_score():
    torch.manual_seed(0)
    model = build_detector("fcos_tiny", min_size=64, max_size=96, score_thresh=0.0).eval()
    rgb = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    plain = FrameDetector(model, 0.0)(rgb)
    with torch.inference_mode():
        raw = model([rgb_to_tensor(rgb)])[0]
    top = float(drone_candidates(raw, 5, 0.05)[1][0])
    half = FrameDetector(model, 0.0, verifier=constant_verifier(0.5))(rgb)
    assert half.box == pytest.approx(plain.box)  # equal probabilities: the top box
    assert half.score == pytest.approx(top ** 0.3 * 0.5 ** 0.7, rel=1e-5)
    mean = FrameDetector(model, 0.0, verifier=constant_verifier(0.5), detector_weight=0.5)(rgb)
    assert mean.score == pytest.approx(np.sqrt(top * 0.5), rel=1e-5)
    assert not FrameDetector(model, 0.99 * top ** 0.3, verifier=constant_verifier(0.01))(
        rgb).found
    with pytest.raises(ValueError, match="detector_weight"):
        FrameDetector(model, 0.5, detector_weight=-0.1)


def test_save_load_round_trip_gives_identical_outputs(tmp_path):
    torch.manual_seed(1)
    v = BoxVerifier(crop_size=32, width=4).eval()
    path = save_verifier(v, tmp_path / "v.pt", note="test")
    w = load_verifier(path)
    x = torch.rand(5, 3, 32, 32)
    assert torch.equal(v(x), w(x)) and w.config() == v.config()
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"bad.pt: cannot be read as a weights-only torch "
                                         r"checkpoint \(not a torch file\)"):
        load_verifier(tmp_path / "bad.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a box verifier"):
        load_verifier(tmp_path / "other.pt")
    with pytest.raises(ValueError, match="does not exist"):
        load_verifier(tmp_path / "missing.pt")


def test_ensemble_is_the_geometric_mean_of_its_members():
    image = torch.rand(3, 40, 40, generator=torch.Generator().manual_seed(0))
    boxes = torch.tensor([[2.0, 2.0, 12.0, 12.0], [20.0, 5.0, 30.0, 25.0]])
    ens = VerifierEnsemble([constant_verifier(0.2), constant_verifier(0.8)])
    assert ens.probabilities(image, boxes).tolist() == pytest.approx([0.4, 0.4], rel=1e-6)
    three = VerifierEnsemble([constant_verifier(0.5), constant_verifier(0.5),
                              constant_verifier(0.004)], flip=True)
    assert float(three.probabilities(image, boxes)[0]) == pytest.approx(0.1, rel=1e-5)
    assert ens.probabilities(image, boxes[:0]).shape == (0,)
    # the combined score then picks and thresholds as with one verifier
    out = {"boxes": boxes, "scores": torch.tensor([0.9, 0.4]),
           "labels": torch.tensor([DRONE_LABEL] * 2)}
    got = verify_output(out, image, ens)
    assert got["boxes"].tolist() == [boxes[0].tolist()]
    assert float(got["scores"][0]) == pytest.approx(0.9 ** 0.3 * 0.4 ** 0.7, rel=1e-6)


def test_ensemble_of_one_is_its_member_and_flip_is_the_mirrored_view():
    torch.manual_seed(3)
    v = BoxVerifier(crop_size=32, width=4).eval()
    with torch.no_grad():  # BN statistics away from the identity, so the views differ
        for m in v.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
        v.head.weight.mul_(20.0)
    image = torch.rand(3, 48, 64, generator=torch.Generator().manual_seed(1))
    boxes = torch.tensor([[3.0, 4.0, 19.0, 14.0], [30.0, 10.0, 61.0, 40.0], [40, 2, 50, 9.0]])
    assert torch.allclose(VerifierEnsemble([v]).probabilities(image, boxes),
                          v.probabilities(image, boxes), rtol=1e-6, atol=1e-7)
    w = image.shape[2]
    mirrored = torch.stack([w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]], dim=1)
    p, q = v.probabilities(image, boxes), v.probabilities(torch.flip(image, dims=[2]), mirrored)
    assert (p.log() - q.log()).abs().max() > 0.01  # the views differ (by 2.5 % here)
    both = VerifierEnsemble([v], flip=True).probabilities(image, boxes)
    assert torch.allclose(both, torch.sqrt(p * q), rtol=1e-4, atol=1e-6)


def test_ensemble_file_round_trip(tmp_path):
    torch.manual_seed(2)
    a, b = BoxVerifier(crop_size=32, width=4).eval(), BoxVerifier(crop_size=16, context=3.0,
                                                                   width=2).eval()
    ens = VerifierEnsemble([a, b], flip=True)
    path = save_verifier_ensemble(ens, tmp_path / "e.pt", note="test")
    back = load_verifier(path)
    assert isinstance(back, VerifierEnsemble) and back.flip
    assert [m.config() for m in back.members] == [a.config(), b.config()]
    image = torch.rand(3, 40, 50)
    boxes = torch.tensor([[5.0, 5.0, 15.0, 20.0], [25.0, 10.0, 45.0, 30.0]])
    assert torch.equal(ens.probabilities(image, boxes), back.probabilities(image, boxes))
    with pytest.raises(ValueError, match="at least one BoxVerifier"):
        VerifierEnsemble([])
    with pytest.raises(ValueError, match="at least one BoxVerifier"):
        VerifierEnsemble([torch.nn.Linear(2, 1)])


def test_bad_verifier_settings_raise():
    with pytest.raises(ValueError, match="crop_size"):
        BoxVerifier(crop_size=40)
    with pytest.raises(ValueError, match="context"):
        BoxVerifier(context=0.5)
    with pytest.raises(ValueError, match="labels"):
        CropDataset(torch.zeros(2, 3, 16, 16, dtype=torch.uint8), torch.tensor([0, 2]))
    with pytest.raises(ValueError, match="uint8"):
        CropDataset(torch.zeros(2, 3, 16, 16), torch.tensor([0, 1]))


def test_mine_crops_on_synthetic_frames_labels_every_source():
    torch.manual_seed(0)
    model = build_detector("fcos_tiny", min_size=64, max_size=96, score_thresh=0.0).eval()
    image = torch.rand(3, 64, 96, generator=torch.Generator().manual_seed(0))
    drone = {"boxes": torch.tensor([[40.0, 20.0, 56.0, 30.0]]),
             "labels": torch.tensor([DRONE_LABEL])}
    bird = {"boxes": torch.tensor([[10.0, 10.0, 20.0, 16.0]]), "labels": torch.tensor([4])}
    v = BoxVerifier(crop_size=16, width=2)
    d = mine_crops(model, [(image, drone), (image, bird)], v, top_k=3, min_score=0.0,
                   jitter_copies=2)
    n = d["labels"].numel()
    assert d["crops"].shape == (n, 3, 16, 16) and d["crops"].dtype == torch.uint8
    src, lab = d["source"], d["labels"]
    assert int((src == 1).sum()) == 3 and bool((lab[src == 1] == 1).all())  # box + 2 jittered
    assert int((src == 2).sum()) == 1 and bool((lab[src == 2] == 0).all())  # the bird
    assert int((src == 3).sum()) == 2 and bool((lab[src == 3] == 0).all())  # two parts of it
    # the bird frame's detector boxes are all negatives; at most top_k per frame
    assert int((src == 0).sum()) <= 6


def test_edge_energy_hand_computed():
    image = torch.zeros(3, 4, 5)
    image[:, :, 3:] = 1.0  # a vertical step between columns 2 and 3
    e = edge_energy(image)
    assert e.shape == (4, 5)
    # central differences: 0.5 on both sides of the step, 0 elsewhere and on the border
    expected = torch.zeros(4, 5)
    expected[:, 2] = expected[:, 3] = 0.5
    assert torch.equal(e, expected)
    with pytest.raises(ValueError, match=r"\(3, H, W\)"):
        edge_energy(torch.zeros(4, 5))


def test_background_boxes_pick_structure_and_avoid_labelled_objects():
    image = torch.full((3, 240, 320), 0.6)
    image[:, 20:220, 250:253] = 0.1  # a mast: the only structure
    drone = torch.tensor([[30.0, 100.0, 50.0, 116.0]])
    rng = np.random.default_rng(0)
    boxes = background_boxes(image, drone, 3, rng, candidates=256)
    assert boxes.shape == (3, 4)
    assert bool((boxes[:, 0] >= 0).all() and (boxes[:, 2] <= 319).all())
    assert bool((boxes[:, 1] >= 0).all() and (boxes[:, 3] <= 239).all())
    side = (boxes[:, 2:] - boxes[:, :2]).amax(dim=1)
    assert bool((side <= 64 * np.sqrt(1.5) + 1e-3).all())
    # the most structured box covers the mast
    assert float(boxes[0, 0]) <= 251 and float(boxes[0, 2]) >= 251
    # a drone covering the whole mast: no box may come within 25 px of it
    mast = torch.tensor([[240.0, 10.0, 263.0, 230.0]])
    clear = background_boxes(image, mast, 5, np.random.default_rng(1), candidates=256)
    gap = torch.maximum(torch.maximum(mast[0, 0] - clear[:, 2], clear[:, 0] - mast[0, 2]),
                        torch.maximum(mast[0, 1] - clear[:, 3], clear[:, 1] - mast[0, 3]))
    assert clear.shape[0] == 5 and bool((gap > 25).all())
    # reproducible from the seed
    again = background_boxes(image, drone, 3, np.random.default_rng(0), candidates=256)
    assert torch.equal(boxes, again)
    assert background_boxes(image, drone, 0, rng).shape == (0, 4)
    with pytest.raises(ValueError, match="side_px"):
        background_boxes(image, drone, 1, rng, side_px=(10.0, 5.0))
    with pytest.raises(ValueError, match="count"):
        background_boxes(image, drone, -1, rng)


def test_mine_background_crops_are_negatives_of_source_4():
    image = torch.rand(3, 128, 160, generator=torch.Generator().manual_seed(0))
    target = {"boxes": torch.tensor([[40.0, 20.0, 56.0, 30.0]]),
              "labels": torch.tensor([DRONE_LABEL])}
    v = BoxVerifier(crop_size=16, width=2)
    d = mine_background_crops([(image, target), (image, target)], v, copies=2, seed=0)
    n = d["labels"].numel()
    assert 1 <= n <= 4 and d["crops"].shape == (n, 3, 16, 16)
    assert d["crops"].dtype == torch.uint8
    assert bool((d["labels"] == 0).all()) and bool((d["source"] == 4).all())
    empty = mine_background_crops([], v, copies=2)
    assert empty["crops"].shape == (0, 3, 16, 16)


def test_verifier_module_learns_bright_from_dark(tmp_path):
    g = torch.Generator().manual_seed(0)
    bright = (200 + 55 * torch.rand(64, 3, 16, 16, generator=g)).to(torch.uint8)
    dark = (55 * torch.rand(64, 3, 16, 16, generator=g)).to(torch.uint8)
    crops = torch.cat([bright, dark])
    labels = torch.cat([torch.ones(64), torch.zeros(64)]).long()
    L.seed_everything(0, verbose=False)
    module = VerifierModule(crop_size=16, width=4, lr=0.01)
    dl = torch.utils.data.DataLoader(CropDataset(crops, labels, augment=True), batch_size=32,
                                     shuffle=True)
    val = torch.utils.data.DataLoader(CropDataset(crops, labels), batch_size=64)
    trainer = L.Trainer(accelerator="cpu", max_epochs=8, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path)
    trainer.fit(module, dl, val)
    assert float(trainer.callback_metrics["val/accuracy"]) == 1.0
