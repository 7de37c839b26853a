"""RecordingDataModule / RecordingEpochs: samples equal the recording's own streams, shards
split the work exactly, splits are by recording, bad input raises."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from spikefuse.events import open_recording
from spikefuse.events.hdf5_writer import write_hdf5
from spikefuse.lit import RecordingDataModule, RecordingEpochs
from spikefuse.lit.recording_data import (
    EpochRange,
    balanced_shard,
    box_mask,
    chunk_ranges,
    count_epochs,
    recording_info,
    resolve_recordings,
    split_recordings,
    whole_shards,
)
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.reference import counts_from_events
from spikefuse.snn.streaming import epoch_inputs
from tests.lit import SIM_SIZE

# ---- pure helpers ----------------------------------------------------------------------------


def test_count_epochs_matches_the_recording_grid():
    assert count_epochs(0, 0, 10) == 1
    assert count_epochs(0, 9, 10) == 1
    assert count_epochs(0, 10, 10) == 2
    assert count_epochs(5, 4, 10) == 0
    with pytest.raises(ValueError, match="epoch_us"):
        count_epochs(0, 10, 0)


def test_box_mask_covers_pixel_centres_inside_the_box():
    m = box_mask((2.5, 1.0, 3.0, 2.0), 6, 8)  # x in [2.5, 5.5] → 3, 4, 5; y in [1, 3] → 1, 2, 3
    assert m.shape == (6, 8) and m.dtype == bool
    assert np.array_equal(np.argwhere(m.any(0)).ravel(), [3, 4, 5])
    assert np.array_equal(np.argwhere(m.any(1)).ravel(), [1, 2, 3])
    grown = box_mask((2.5, 1.0, 3.0, 2.0), 6, 8, margin_px=1.0)
    assert grown.sum() > m.sum() and np.all(grown[m])
    assert not box_mask((np.nan,) * 4, 6, 8).any()
    clipped = box_mask((-10.0, -10.0, 12.0, 12.0), 6, 8)
    assert clipped[0, 0] and clipped[2, 2] and not clipped[3, 3]
    with pytest.raises(ValueError, match="margin"):
        box_mask((0, 0, 1, 1), 4, 4, margin_px=-1)
    with pytest.raises(ValueError, match="x, y, w, h"):
        box_mask((0, 0, 1), 4, 4)


def test_resolve_recordings(tmp_path):
    for name in ("b.h5", "a.h5", "c.txt"):
        (tmp_path / name).write_bytes(b"")
    assert resolve_recordings(str(tmp_path / "*.h5")) == [str(tmp_path / "a.h5"),
                                                          str(tmp_path / "b.h5")]
    assert resolve_recordings(tmp_path) == [str(tmp_path / "a.h5"), str(tmp_path / "b.h5")]
    assert resolve_recordings([str(tmp_path / "b.h5"), str(tmp_path / "*.h5")]) == [
        str(tmp_path / "b.h5"), str(tmp_path / "a.h5")]
    assert resolve_recordings(None) == []
    with pytest.raises(ValueError, match="no recordings match"):
        resolve_recordings(str(tmp_path / "*.aedat4"))
    with pytest.raises(ValueError, match="no such recording"):
        resolve_recordings(str(tmp_path / "missing.h5"))
    with pytest.raises(ValueError, match="not a recording"):
        resolve_recordings(str(tmp_path / "c.txt"))


def test_split_by_recording_is_seeded_and_disjoint():
    paths = [f"r{i}.h5" for i in range(10)]
    train, val = split_recordings(paths, 0.3, seed=4)
    assert len(val) == 3 and len(train) == 7 and not set(train) & set(val)
    assert set(train) | set(val) == set(paths)
    assert split_recordings(paths, 0.3, seed=4) == (train, val)
    assert split_recordings(paths, 0.3, seed=5) != (train, val)
    assert split_recordings(["a"], 0.5, 0) == (["a"], [])
    assert split_recordings(["a", "b"], 0.9, 0)[0] != []  # one recording stays for training
    with pytest.raises(ValueError, match="val_fraction"):
        split_recordings(paths, 1.0, 0)


def test_chunks_and_balanced_shards_cover_every_epoch_equally():
    n_epochs = [23, 5, 0, 41]
    chunks = chunk_ranges(n_epochs, 8)
    assert sum(c.count for c in chunks) == 69 and max(c.count for c in chunks) == 8
    assert all(c.recording != 2 for c in chunks)
    for n_shards in (1, 2, 3, 4, 7):
        per = -(-69 // n_shards)
        covered = []
        for s in range(n_shards):
            pieces = balanced_shard(chunks, n_shards, s, per)
            assert sum(p.count for p in pieces) == per
            covered += [(p.recording, p.first + k) for p in pieces for k in range(p.count)]
        assert set(covered) == {(r, e) for r, n in enumerate(n_epochs) for e in range(n)}
        assert len(covered) - len(set(covered)) == n_shards * per - 69  # wrap-around only
    with pytest.raises(ValueError, match="shard"):
        balanced_shard(chunks, 2, 2, 10)
    with pytest.raises(ValueError, match="chunk_epochs"):
        chunk_ranges([3], 0)


def test_whole_shards_balance_longest_first():
    shards = whole_shards([10, 1, 7, 3, 3], 2)
    assert sorted(r for s in shards for r in s) == [0, 1, 2, 3, 4]
    loads = [sum([10, 1, 7, 3, 3][r] for r in s) for s in shards]
    assert loads == [11, 13] or loads == [13, 11]
    assert whole_shards([4], 3) == [[0], [], []]


# ---- streaming the simulated recordings ---------------------------------------------------------


def _all(ds: RecordingEpochs, workers: int = 0, batch_size: int = 1) -> list[dict]:
    loader = DataLoader(ds, batch_size=batch_size, num_workers=workers)
    out = []
    for b in loader:
        n = b["counts"].shape[0]
        out += [{k: v[i] for k, v in b.items()} for i in range(n)]
    return out


def test_samples_equal_the_recording_streams(sim_recordings):
    path = sim_recordings["prey"][0]
    info = recording_info(str(path), 3780)
    samples = _all(RecordingEpochs([info], 3780))
    cfg = FilterConfig(height=SIM_SIZE[1], width=SIM_SIZE[0])
    with open_recording(path) as rec:
        expected = list(epoch_inputs(rec, 3780))
        gt = rec.ground_truth
        assert info.n_epochs == len(expected) == len(samples)
        assert info.velocity == "self_velocity" and info.has_depth and info.has_ground_truth
        for s, (ep, v_h, v_v, depth) in zip(samples, expected, strict=True):
            assert int(s["epoch"]) == ep.index and int(s["t_end_us"]) == ep.t_end_us
            assert np.array_equal(s["counts"][0].numpy(), counts_from_events(ep.events, cfg))
            assert s["velocity"].tolist() == [v_h, v_v]
            assert np.array_equal(s["depth"][0].numpy(), np.asarray(depth, np.float32))
            truth = gt.at(ep.t_end_us)
            assert bool(s["visible"]) == truth.visible and bool(s["labelled"])
            if truth.visible:
                assert np.array_equal(s["center"].numpy(), truth.center)
                assert np.array_equal(s["mask"][0].numpy(), box_mask(truth.box, *cfg.sensor_size
                                                                     [::-1]))
            else:
                assert np.isnan(s["center"].numpy()).all() and not s["mask"].any()
    assert any(bool(s["visible"]) for s in samples)


def test_polarity_counts_only_the_chosen_events(sim_recordings):
    info = recording_info(str(sim_recordings["prey"][0]), 3780)
    both, on, off = (_all(RecordingEpochs([info], 3780, polarity=p), batch_size=64)
                     for p in ("both", "on", "off"))
    for a, b, c in zip(both, on, off, strict=True):
        assert torch.equal(a["counts"], b["counts"] + c["counts"])
    assert sum(int(s["counts"].sum()) for s in on) > 0
    with pytest.raises(ValueError, match="polarity"):
        RecordingEpochs([info], polarity="ON")


def test_frames_are_the_latest_at_the_epoch_start(sim_recordings):
    path = sim_recordings["prey"][1]
    info = recording_info(str(path), 3780)
    samples = _all(RecordingEpochs([info], 3780, frames=True, frame_size=(80, 60)),
                   batch_size=32)
    with open_recording(path) as rec:
        frames, gt = rec.frames, rec.ground_truth
        for s in samples:
            i = frames.index_at(int(s["t_start_us"]))
            assert int(s["frame_index"]) == i and int(s["frame_t_us"]) == int(frames.t_us[i])
            assert int(s["frame_t_us"]) <= int(s["t_start_us"]) or i == 0
            assert tuple(s["frame"].shape) == (3, 60, 80) and s["frame"].dtype == torch.uint8
            truth = gt.at(int(frames.t_us[i]))
            assert bool(s["frame_visible"]) == truth.visible
            if truth.visible:  # the box at the frame's time, scaled to 80×60 (half size)
                x, y, w, h = truth.box
                assert np.allclose(s["frame_box"].numpy(), [x / 2, y / 2, (x + w) / 2,
                                                            (y + h) / 2])
    assert len({int(s["frame_index"]) for s in samples}) > 5


def test_eval_workers_split_recordings_and_keep_time_order(sim_recordings):
    infos = [recording_info(str(p), 3780) for p in sim_recordings["prey"]]
    for workers in (0, 2):
        ds = RecordingEpochs(infos, 3780, num_workers=workers, batch_size=7)
        samples = _all(ds, workers=workers, batch_size=7)
        pairs = [(int(s["recording"]), int(s["epoch"])) for s in samples]
        assert sorted(pairs) == [(r, e) for r, i in enumerate(infos) for e in range(i.n_epochs)]
        for r in range(len(infos)):
            epochs = [e for rr, e in pairs if rr == r]
            assert epochs == sorted(epochs)
    with pytest.raises(TypeError):
        len(RecordingEpochs(infos, 3780))


def test_training_shards_are_equal_across_ranks_and_workers(sim_recordings):
    paths = sim_recordings["prey"] + sim_recordings["free"]
    infos = [recording_info(str(p), 3780) for p in paths]
    total = sum(i.n_epochs for i in infos)
    seen = []
    for rank in (0, 1):
        ds = RecordingEpochs(infos, 3780, balanced=True, batch_size=8, num_workers=2, rank=rank,
                             world_size=2, chunk_epochs=16, shuffle=True, shuffle_buffer=8)
        loader = DataLoader(ds, batch_size=8, num_workers=2)
        batches = list(loader)
        assert len(batches) == len(loader) == len(ds) // 8  # every rank: the same steps
        assert all(b["counts"].shape[0] == 8 for b in batches)
        seen += [(int(r), int(e)) for b in batches for r, e in zip(b["recording"], b["epoch"],
                                                                   strict=True)]
    assert len(seen) == 4 * ds.per_shard >= total
    assert set(seen) == {(r, e) for r, i in enumerate(infos) for e in range(i.n_epochs)}


@pytest.mark.parametrize(("n_recordings", "workers"), [(1, 0), (3, 2)])
def test_eval_ranks_get_the_same_number_of_batches(sim_recordings, n_recordings, workers):
    """Under DDP every evaluation forward is a collective: ranks with less data are padded."""
    infos = [recording_info(str(p), 3780) for p in sim_recordings["prey"][:n_recordings]]
    pairs, counts = [], []
    for rank in (0, 1):
        ds = RecordingEpochs(infos, 3780, batch_size=8, num_workers=workers, rank=rank,
                             world_size=2, frames=True)
        batches = list(DataLoader(ds, batch_size=8, num_workers=workers))
        counts.append(len(batches))
        for b in batches:
            for r, e, lab in zip(b["recording"], b["epoch"], b["labelled"], strict=True):
                if int(r) >= 0:
                    pairs.append((int(r), int(e)))
                else:
                    assert not bool(lab) and int(e) == -1
    assert counts[0] == counts[1]
    assert sorted(pairs) == [(r, e) for r, i in enumerate(infos) for e in range(i.n_epochs)]
    single = RecordingEpochs(infos, 3780, batch_size=8)
    assert single.padding(0) == 0


def test_training_order_is_seeded_per_epoch(sim_recordings):
    infos = [recording_info(str(p), 3780) for p in sim_recordings["prey"]]

    def order(epoch, seed=0):
        ds = RecordingEpochs(infos, 3780, balanced=True, batch_size=4, chunk_epochs=8,
                             shuffle=True, shuffle_buffer=16, seed=seed)
        ds.set_epoch(epoch)
        return [(int(s["recording"]), int(s["epoch"])) for s in _all(ds, batch_size=4)]

    assert order(0) == order(0)
    assert order(0) != order(1) and sorted(order(0)) == sorted(order(1))
    assert order(0, seed=1) != order(0)


def test_worker_count_must_match(sim_recordings):
    infos = [recording_info(str(sim_recordings["prey"][0]), 3780)]
    ds = RecordingEpochs(infos, 3780, num_workers=0)
    with pytest.raises(Exception, match="num_workers=0"):
        list(DataLoader(ds, num_workers=2))


# ---- the data module ----------------------------------------------------------------------


def test_data_module_splits_by_recording_and_feeds_the_loaders(sim_recordings):
    prey = [str(p) for p in sim_recordings["prey"]]
    dm = RecordingDataModule(recordings=prey, val_fraction=0.34, split_seed=1, batch_size=8,
                             chunk_epochs=32)
    dm.setup("fit")
    names = {k: {dm.recordings[i].path for i in v} for k, v in dm.splits.items()}
    assert len(names["val"]) == 1 and len(names["train"]) == 2
    assert names["train"] | names["val"] == set(prey) and names["test"] == names["val"]
    assert dm.sensor_size == SIM_SIZE
    batch = next(iter(dm.train_dataloader()))
    assert batch["counts"].shape == (8, 1, SIM_SIZE[1], SIM_SIZE[0])
    assert batch["counts"].dtype == torch.int16 and batch["velocity"].dtype == torch.float64
    val_recs = {int(r) for b in dm.val_dataloader() for r in b["recording"]}
    assert {dm.recordings[r].path for r in val_recs} == names["val"]

    explicit = RecordingDataModule(recordings=prey[:2], val_recordings=prey[2:],
                                   test_recordings=sim_recordings["free"][0])
    explicit.setup()
    assert [explicit.recordings[i].path for i in explicit.splits["val"]] == prey[2:]
    assert [explicit.recordings[i].path for i in explicit.splits["test"]] == [
        str(sim_recordings["free"][0])]
    only = RecordingDataModule(recordings=prey[0], val_fraction=0.0)
    only.setup("fit")
    assert only.val_dataloader() == []


def test_data_module_rejects_bad_input(sim_recordings, tmp_path):
    from spikefuse.snn.synthetic import SceneConfig, render_scene

    small = render_scene(SceneConfig(width=64, height=48, duration_us=20_000, seed=0))
    other = write_hdf5(small.recording, tmp_path / "small.h5")
    dm = RecordingDataModule(recordings=[str(sim_recordings["prey"][0]), str(other)])
    with pytest.raises(ValueError, match="different sensor sizes"):
        dm.setup()
    with pytest.raises(ValueError, match="no such recording"):
        RecordingDataModule(recordings=str(tmp_path / "none.h5")).setup()
    with pytest.raises(ValueError, match="at least one training"):
        RecordingDataModule(recordings=None, val_recordings=str(other)).setup("fit")
    for kwargs, match in (({"polarity": "x"}, "polarity"), ({"val_fraction": 1.0}, "val_frac"),
                          ({"batch_size": 0}, "batch_size"), ({"num_workers": -1}, "workers")):
        with pytest.raises(ValueError, match=match):
            RecordingDataModule(**kwargs)


def test_epoch_range_is_a_plain_value():
    assert EpochRange(1, 2, 3) == EpochRange(1, 2, 3)
