"""The detector data: boxes from the CSVs, negatives, splits by video, augmentation."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from spikefuse.detect.data import (
    DISTANCE_BINS,
    ChunkShuffleSampler,
    DroneFrameDataset,
    DroneVideoDataModule,
    list_videos,
    resolve_data_root,
    split_videos,
)
from spikefuse.events.labels import drone_video_paths, read_drone_label_table
from tests.detect import TINY_LABELLED, TINY_SIZE, make_tiny_layout, tiny_box


@pytest.fixture
def tiny_root(tmp_path):
    return make_tiny_layout(tmp_path / "tiny")


def _region_contrast(img: torch.Tensor, box) -> float:
    """Mean grey level inside a box minus the image's median grey level."""
    x0, y0, x1, y1 = (int(round(float(v))) for v in box)
    g = img.mean(0)
    return float(g[y0:y1, x0:x1].mean() - g.median())


def test_boxes_match_csv_and_drawn_box(tiny_root):
    ds = DroneFrameDataset(list_videos(tiny_root, ["drone"]))
    assert len(ds) == 2 * TINY_LABELLED  # frame 3 of video 1 is absent (no box) but kept
    seen = 0
    for i in range(len(ds)):
        img, t = ds[i]
        v, f = int(t["video"]), int(t["frame"])
        assert img.shape == (3, TINY_SIZE[1], TINY_SIZE[0]) and img.dtype == torch.float32
        assert 0 <= f < TINY_LABELLED
        name = ds.videos[v].info.video
        vid = 0 if name == "V_DRONE_001" else 1
        if vid == 0 and f == 3:
            assert t["boxes"].shape == (0, 4)
            continue
        x, y, w, h = tiny_box(vid, f)
        torch.testing.assert_close(t["boxes"], torch.tensor([[x, y, x + w, y + h]],
                                                            dtype=torch.float32))
        assert t["labels"].tolist() == [1]
        # the labelled region is the bright box; the same box shifted by its width is not
        assert _region_contrast(img, t["boxes"][0]) > 0.5
        shifted = t["boxes"][0] + torch.tensor([0.0, h, 0.0, h]) * 2
        assert _region_contrast(img, shifted) < 0.2
        seen += 1
    assert seen == 2 * TINY_LABELLED - 1


def test_resize_scales_boxes(tiny_root):
    ds = DroneFrameDataset(list_videos(tiny_root, ["drone"]), resize=(64, 72))
    img, t = ds[1]
    x, y, w, h = tiny_box(0, 1)
    sx, sy = 64 / TINY_SIZE[0], 72 / TINY_SIZE[1]
    assert img.shape == (3, 72, 64)
    torch.testing.assert_close(t["boxes"], torch.tensor([[x * sx, y * sy, (x + w) * sx,
                                                          (y + h) * sy]]))
    torch.testing.assert_close(t["scale"], torch.tensor([sx, sy]))
    assert _region_contrast(img, t["boxes"][0]) > 0.4


def test_negatives_have_no_boxes_and_unlabelled_frames_are_excluded(tiny_root):
    entries = list_videos(tiny_root)
    ds = DroneFrameDataset(entries, frame_stride=1)
    per_video = Counter(int(v) for v, _ in ds.items)
    assert all(n <= TINY_LABELLED for n in per_video.values())
    assert int(ds.items[:, 1].max()) == TINY_LABELLED - 1
    negatives = 0
    for i in range(len(ds)):
        img, t = ds[i]
        if not ds.videos[int(t["video"])].info.is_drone:
            negatives += 1
            assert bool(t["negative"])
            assert t["boxes"].shape == (0, 4) and t["labels"].shape == (0,)
            # the bird/airplane is drawn (and labelled in its CSV) but is not a drone
            assert float(img.max()) > 0.7
    assert negatives == 2 * TINY_LABELLED
    assert len(DroneFrameDataset(entries, include_negatives=False)) == 2 * TINY_LABELLED
    assert len(DroneFrameDataset(entries, include_absent=False, include_negatives=False)) == \
        2 * TINY_LABELLED - 1


def test_frame_stride_and_offset(tiny_root):
    ds = DroneFrameDataset(list_videos(tiny_root, ["drone"]), frame_stride=4, frame_offset=1)
    assert sorted({int(f) for _, f in ds.items}) == [1, 5, 9]


def test_augmentation_moves_boxes_with_the_flip(tiny_root):
    entries = list_videos(tiny_root, ["drone"])
    plain = DroneFrameDataset(entries)
    aug = DroneFrameDataset(entries, augment=True, hflip_prob=1.0, brightness=0.1,
                            contrast=0.1, seed=3)
    img0, t0 = plain[2]
    img1, t1 = aug[2]
    w = TINY_SIZE[0]
    b = t0["boxes"][0]
    torch.testing.assert_close(t1["boxes"][0], torch.stack([w - b[2], b[1], w - b[0], b[3]]))
    assert _region_contrast(img1, t1["boxes"][0]) > 0.4
    assert float(img1.min()) >= 0.0 and float(img1.max()) <= 1.0
    img2, _ = aug[2]
    torch.testing.assert_close(img1, img2)  # seeded per (seed, epoch, index)
    aug.set_epoch(1)
    assert not torch.equal(aug[2][0], img1)  # the jitter changes with the epoch


def test_split_by_video_is_deterministic_stratified_and_disjoint(tiny_root):
    entries = list_videos(tiny_root)
    s1 = split_videos(entries, val_fraction=0.5, seed=1)
    s2 = split_videos(entries, val_fraction=0.5, seed=1)
    assert [e.key for e in s1["val"]] == [e.key for e in s2["val"]]
    keys = [e.key for part in s1.values() for e in part]
    assert sorted(keys) == sorted(e.key for e in entries) and len(set(keys)) == len(keys)
    assert len(s1["val"]) == 2 and s1["test"] == []
    with pytest.raises(ValueError, match="val_fraction"):
        split_videos(entries, val_fraction=1.0)
    with pytest.raises(ValueError, match="< 1"):
        split_videos(entries, val_fraction=0.5, test_fraction=0.5)


def test_resolve_data_root(tiny_root, tmp_path, monkeypatch):
    assert resolve_data_root(tiny_root) == tiny_root.resolve()
    monkeypatch.chdir(tmp_path)
    assert resolve_data_root("tiny") == tiny_root.resolve()
    monkeypatch.setenv("SPIKEFUSE_SHARED_DATA", str(tmp_path))
    assert resolve_data_root("../shared/data/tiny") == tiny_root.resolve()
    with pytest.raises(ValueError, match="index.csv"):
        resolve_data_root(tmp_path / "nowhere")


def test_chunk_shuffle_sampler_is_a_seeded_permutation(tiny_root):
    ds = DroneFrameDataset(list_videos(tiny_root))
    s = ChunkShuffleSampler(ds, chunk=4, seed=0)
    order = list(s)
    assert sorted(order) == list(range(len(ds))) and order != list(range(len(ds)))
    assert all(b == a + 1 for a, b in zip(order[:3], order[1:4], strict=True))  # a run
    s.set_epoch(1)
    assert list(s) != order and ds.epoch == 1


def test_datamodule_loaders(tiny_root):
    dm = DroneVideoDataModule(root=str(tiny_root), batch_size=3, val_fraction=0.5,
                              frame_stride=2, resize=(64, 48))
    dm.setup("fit")
    train_keys = {e.key for e in dm.splits["train"]}
    assert not train_keys & {e.key for e in dm.splits["val"]}
    images, targets = next(iter(dm.train_dataloader()))
    assert len(images) == len(targets) == 3 and images[0].shape == (3, 48, 64)
    assert {"boxes", "labels", "scale"} <= set(targets[0])
    images, targets = next(iter(dm.val_dataloader()))
    assert images[0].shape == (3, 48, 64)
    dm.teardown("fit")
    with pytest.raises(ValueError, match="batch_size"):
        DroneVideoDataModule(root=str(tiny_root), batch_size=0)


def test_eval_frame_offset_moves_only_the_held_out_frames(tiny_root):
    kw = dict(root=str(tiny_root), val_fraction=0.5, frame_stride=2, eval_frame_stride=4)
    plain, shifted = DroneVideoDataModule(**kw), DroneVideoDataModule(**kw, eval_frame_offset=2)
    for dm in (plain, shifted):
        dm.setup("fit")
    assert sorted({int(f) for _, f in plain.datasets["val"].items}) == [0, 4, 8]
    assert sorted({int(f) for _, f in shifted.datasets["val"].items}) == [2, 6]
    assert np.array_equal(plain.datasets["train"].items, shifted.datasets["train"].items)
    with pytest.raises(ValueError, match="eval_frame_offset"):
        DroneVideoDataModule(root=str(tiny_root), eval_frame_offset=-1)


def test_two_roots_are_combined(tmp_path):
    a = make_tiny_layout(tmp_path / "a")
    b = make_tiny_layout(tmp_path / "b")
    entries = list_videos([a, b])
    assert len(entries) == 8 and len({e.key for e in entries}) == 8


# ---- the shared real videos ----------------------------------------------------------------


def test_real_boxes_match_csv_and_mark_the_drone(drone_videos):
    entries = [e for e in list_videos(drone_videos, ["drone"])
               if e.info.video in ("V_DRONE_001", "V_DRONE_025", "V_DRONE_049")]
    assert len(entries) == 3
    ds = DroneFrameDataset(entries, frame_stride=60, include_absent=False, resize=(320, 256))
    hits = 0
    for i in range(len(ds)):
        img, t = ds[i]
        entry = ds.videos[int(t["video"])]
        table = read_drone_label_table(drone_video_paths(entry.root, entry.info).labels)
        x, y, w, h = table.box[int(t["frame"])]
        torch.testing.assert_close(t["boxes"][0], torch.tensor(
            [x / 2, y / 2, (x + w) / 2, (y + h) / 2], dtype=torch.float32))
        # the drone makes its box busier than the same box shifted sideways (the sky)
        x0, y0, x1, y1 = (int(round(float(v))) for v in t["boxes"][0])
        g = img.mean(0)
        bw = max(x1 - x0, 2)
        sx = x0 + 2 * bw if x1 + 2 * bw < g.shape[1] else x0 - 2 * bw
        inside, shifted = g[y0:y1 + 1, x0:x1 + 1], g[y0:y1 + 1, sx:sx + bw + 1]
        hits += float(inside.std()) > 1.5 * float(shifted.std()) + 1e-3
    assert hits >= 0.7 * len(ds)


def test_real_negatives_and_split(drone_videos):
    entries = list_videos(drone_videos)
    splits = split_videos(entries, val_fraction=0.2, test_fraction=0.1, seed=0)
    names = [e.info.video for part in splits.values() for e in part]
    assert len(names) == len(set(names)) == len(entries)
    for part in splits.values():
        assert {e.info.object_class for e in part} == {"drone", "airplane", "bird", "helicopter"}
    bird = [e for e in entries if e.info.object_class == "bird"][:1]
    ds = DroneFrameDataset(bird, frame_stride=100)
    for i in range(len(ds)):
        _, t = ds[i]
        assert t["boxes"].shape == (0, 4) and bool(t["negative"])
        assert int(t["distance_bin"]) == DISTANCE_BINS.index(bird[0].info.distance_bin)
    assert len(ds) == len(np.arange(0, bird[0].info.labelled_frames, 100))


def test_distractor_labels_on_real_negatives(drone_videos):
    from spikefuse.detect.zoo import DETECTION_CLASSES, DRONE_LABEL

    entries = list_videos(drone_videos)
    picked = [next(e for e in entries if e.info.object_class == c)
              for c in ("drone", "airplane", "bird", "helicopter")]
    plain = DroneFrameDataset(picked, frame_stride=97)
    labelled = DroneFrameDataset(picked, frame_stride=97, distractor_labels=True)
    assert len(plain) == len(labelled)
    boxed = Counter()
    for i in range(len(labelled)):
        _, t0 = plain[i]
        _, t1 = labelled[i]
        entry = labelled.videos[int(t1["video"])]
        table = read_drone_label_table(drone_video_paths(entry.root, entry.info).labels)
        f = int(t1["frame"])
        if entry.info.is_drone:  # drone frames are the same either way
            assert torch.equal(t0["boxes"], t1["boxes"]) and torch.equal(t0["labels"], t1["labels"])
            assert set(t1["labels"].tolist()) <= {DRONE_LABEL}
            continue
        assert t0["boxes"].shape == (0, 4) and bool(t1["negative"])
        if not table.present[f]:
            assert t1["boxes"].shape == (0, 4)
            continue
        x, y, w, h = table.box[f]
        torch.testing.assert_close(t1["boxes"], torch.tensor([[x, y, x + w, y + h]],
                                                             dtype=torch.float32))
        assert t1["labels"].tolist() == [DETECTION_CLASSES.index(entry.info.object_class)]
        assert not labelled.has_drone(i)
        boxed[entry.info.object_class] += 1
    assert set(boxed) == {"airplane", "bird", "helicopter"}


def test_distractor_labels_survive_the_random_crop(tmp_path):
    from tests.detect import make_tiny_layout

    root = make_tiny_layout(tmp_path / "tiny")
    ds = DroneFrameDataset(list_videos(root, ["bird", "airplane"]), distractor_labels=True,
                           augment=True, crop_size=(48, 40), crop_object_prob=1.0)
    labels = Counter(tuple(ds[i][1]["labels"].tolist()) for i in range(len(ds)))
    assert labels[(2,)] > 0 and labels[(3,)] > 0 and set(labels) <= {(2,), (3,), ()}
    bird = list_videos(root, ["bird"])[0]
    kite = replace(bird, info=replace(bird.info, object_class="kite"))
    DroneFrameDataset([kite])  # without distractor labels any other class is a negative
    with pytest.raises(ValueError, match="'kite' has no distractor label"):
        DroneFrameDataset([kite], distractor_labels=True)


def test_random_crop_keeps_object_and_shifts_box():
    from spikefuse.detect.data import random_crop
    rng = np.random.default_rng(0)
    img = torch.arange(3 * 100 * 120, dtype=torch.float32).reshape(3, 100, 120)
    box = np.array([[50.0, 40.0, 70.0, 55.0]])
    for _ in range(50):
        crop, b = random_crop(img, box, (40, 30), 1.0, rng)
        assert crop.shape == (3, 30, 40)
        assert b.shape == (1, 4)
        # the crop's pixel at the shifted box corner is the image's pixel at the box corner
        x0 = int(box[0, 0] - b[0, 0])
        y0 = int(box[0, 1] - b[0, 1])
        assert torch.equal(crop, img[:, y0:y0 + 30, x0:x0 + 40])
        np.testing.assert_allclose(b[0, 2:] - b[0, :2], [20.0, 15.0])


def test_random_crop_drops_mostly_outside_box_and_pads_small_images():
    from spikefuse.detect.data import random_crop
    rng = np.random.default_rng(1)
    img = torch.ones(3, 20, 20)
    crop, b = random_crop(img, np.zeros((0, 4)), (32, 24), 0.7, rng)
    assert crop.shape == (3, 24, 32) and b.shape == (0, 4)
    assert float(crop[:, 20:, :].abs().sum()) == 0.0  # zero padding below the image
    big = torch.zeros(3, 200, 200)
    seen_empty = seen_box = False
    for _ in range(200):
        _, b = random_crop(big, np.array([[0.0, 0.0, 20.0, 20.0]]), (50, 50), 0.0, rng)
        if len(b):
            seen_box = True
            area = np.prod(b[0, 2:] - b[0, :2])
            assert area >= 0.5 * 400 - 1e-9
        else:
            seen_empty = True
    assert seen_empty and seen_box


def test_dataset_rejects_bad_crop_settings(drone_videos):
    from spikefuse.detect.data import DroneFrameDataset, list_videos
    entries = list_videos(drone_videos)[:1]
    with pytest.raises(ValueError, match="crop_size"):
        DroneFrameDataset(entries, crop_size=(0, 10))
    with pytest.raises(ValueError, match="crop_object_prob"):
        DroneFrameDataset(entries, crop_object_prob=1.5)


def test_root_split_is_unchanged_by_other_roots(tmp_path):
    real = make_tiny_layout(tmp_path / "real")
    other = make_tiny_layout(tmp_path / "other")
    alone = DroneVideoDataModule(root=str(real), val_fraction=0.5)
    both = DroneVideoDataModule(root=[str(real), str(other)], val_fraction=0.5)
    for split in ("train", "val"):
        keys = {e.key for e in alone._split()[split]}
        assert keys == {e.key for e in both._split()[split] if Path(e.root) == Path(real)}
    assert {Path(e.root) for e in both._split()["val"]} == {Path(real), Path(other)}


def test_training_crops_reach_the_loader(tiny_root):
    dm = DroneVideoDataModule(root=str(tiny_root), batch_size=2, val_fraction=0.5,
                              crop_size=(32, 24), crop_object_prob=1.0)
    dm.setup("fit")
    images, targets = next(iter(dm.train_dataloader()))
    assert all(img.shape == (3, 24, 32) for img in images)
    for t in targets:
        b = t["boxes"]
        assert b.shape[0] <= 1 and bool((b[:, 2:] <= torch.tensor([32.0, 24.0])).all())
    val_images, _ = next(iter(dm.val_dataloader()))
    assert val_images[0].shape[-2:] == (TINY_SIZE[1], TINY_SIZE[0])  # whole frames


def test_eval_roots_keep_only_their_held_out_videos(tmp_path):
    real = make_tiny_layout(tmp_path / "real")
    other = make_tiny_layout(tmp_path / "other")
    dm = DroneVideoDataModule(root=[str(real), str(other)], val_fraction=0.5,
                              eval_roots=[str(real)])
    splits = dm._split()
    assert {Path(e.root).resolve() for e in splits["val"]} == {Path(real).resolve()}
    assert {Path(e.root).resolve() for e in splits["train"]} == {Path(real).resolve(),
                                                                 Path(other).resolve()}
