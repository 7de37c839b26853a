"""FilterModule: the learnable filter starts as the hard-coded one, fine-tunes under the
constraints, logs its metrics and tables, and survives a checkpoint round trip."""

from __future__ import annotations

import json

import lightning as L
import numpy as np
import pytest
import torch

from spikefuse.events.recording import GroundTruth
from spikefuse.lit import FilterModule, RecordingDataModule
from spikefuse.lit.filter import (
    LocalizationCounts,
    clutter_loss,
    evaluate_filter,
    filter_losses,
    gaussian_bin_targets,
    histogram_loss,
    layer3_dice_loss,
    project_constraints,
    run_filter,
    silence_loss,
)
from spikefuse.lit.recording_data import RecordingEpochs, recording_info
from spikefuse.metrics import score_outputs
from spikefuse.snn.calibrate import calibrate
from spikefuse.snn.config import FilterConfig
from spikefuse.snn.module import EgoMotionFilter
from spikefuse.snn.streaming import StreamingFilter
from tests.lit import SIM_SIZE

W, H = SIM_SIZE
CFG = {"height": H, "width": W, "velocity_step_px": 0.05, "hist_bin": 10}


def _batches(paths, batch_size=32):
    infos = [recording_info(str(p), 3780) for p in paths]
    return list(torch.utils.data.DataLoader(RecordingEpochs(infos, 3780), batch_size=batch_size))


def _trainer(tmp_path, **kw):
    return L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                     enable_progress_bar=False, enable_model_summary=False,
                     default_root_dir=tmp_path, num_sanity_val_steps=0, **kw)


# ---- pure pieces -------------------------------------------------------------------------------


def test_gaussian_targets_and_histogram_loss():
    centres = torch.arange(5, dtype=torch.float64) * 10 + 4.5  # bins of 10 px
    t = gaussian_bin_targets(torch.tensor([24.5, float("nan")]), centres, 10.0)
    assert torch.allclose(t.sum(1), torch.ones(2, dtype=torch.float64))
    assert int(t[0].argmax()) == 2 and float(t[0, 1]) == pytest.approx(float(t[0, 3]))
    assert float(t[0, 1]) == pytest.approx(float(t[0, 2]) * np.exp(-0.5))
    peaked_right = torch.tensor([[0, 0, 9.0, 0, 0]], dtype=torch.float64)
    peaked_wrong = torch.tensor([[9.0, 0, 0, 0, 0]], dtype=torch.float64)
    truth = torch.tensor([24.5])
    assert histogram_loss(peaked_right, truth, centres, 10.0) < \
        histogram_loss(peaked_wrong, truth, centres, 10.0)
    with pytest.raises(ValueError, match="sigma"):
        gaussian_bin_targets(truth, centres, 0.0)
    with pytest.raises(ValueError, match="temperature"):
        histogram_loss(peaked_right, truth, centres, 10.0, temperature=0)


def test_dice_and_silence_losses():
    mask = torch.zeros(1, 1, 4, 4, dtype=torch.bool)
    mask[..., 1:3, 1:3] = True
    assert float(layer3_dice_loss(mask.double(), mask)) == 0.0
    assert float(layer3_dice_loss(torch.zeros(1, 1, 4, 4, dtype=torch.float64), mask)) == \
        pytest.approx(1 - 1 / 5)
    assert float(silence_loss(torch.zeros(1, 1, 4, 4))) == 0.0
    s3 = torch.zeros(2, 1, 4, 5)
    s3[0, 0, 0, :2] = 1
    assert silence_loss(s3).tolist() == pytest.approx([10.0, 0.0])  # 2 of 20 pixels


def test_clutter_loss_counts_spikes_outside_the_radius():
    s3 = torch.zeros(2, 1, 4, 5, dtype=torch.float64)
    s3[:, 0, 0, 0] = 1  # pixel (x=0, y=0)
    s3[:, 0, 3, 4] = 1  # pixel (x=4, y=3): 5 px from (0, 0)
    centre = torch.tensor([[0.0, 0.0], [4.0, 3.0]], dtype=torch.float64)
    # radius 5 (inclusive): both spikes inside for either centre
    assert clutter_loss(s3, centre, 5.0).tolist() == [0.0, 0.0]
    # radius 4.9: the far spike is clutter, 1 of 20 pixels
    assert clutter_loss(s3, centre, 4.9).tolist() == pytest.approx([5.0, 5.0])
    nan = torch.full((2, 2), float("nan"), dtype=torch.float64)
    assert clutter_loss(s3, nan, 5.0).tolist() == pytest.approx([10.0, 10.0])  # all outside
    with pytest.raises(ValueError, match="radius"):
        clutter_loss(s3, centre, 0.0)


def test_localization_counts_match_score_outputs(rng):
    n = 400
    t = 1000 * (np.arange(n) + 1)
    visible = rng.random(n) < 0.7
    center = np.where(visible[:, None], rng.uniform(0, 200, (n, 2)), np.nan)
    gt = GroundTruth(t, center, np.full((n, 4), np.nan), visible)
    found = rng.random(n) < 0.6
    pos = np.nan_to_num(center, nan=100.0) + rng.normal(0, 40, (n, 2))
    c = LocalizationCounts(50.0)
    for i in range(0, n, 37):  # in batches, one recording in time order
        s = slice(i, i + 37)
        c.update(found[s], pos[s], center[s], visible[s], np.ones(len(t[s]), bool),
                 np.zeros(len(t[s])), np.arange(n)[s])
    got = c.compute()
    ref = score_outputs(t, pos, found, gt, radius_px=50.0)
    assert got["accuracy"] == pytest.approx(ref.accuracy)
    assert got["recall"] == pytest.approx(ref.recall)
    assert got["false_alarm"] == pytest.approx(ref.false_alarm_rate)
    assert got["outputs"] == ref.outputs
    p, r = got["accuracy"], got["hit_rate"]
    assert got["f1"] == pytest.approx(2 * p * r / (p + r))
    # tracking: the latest output so far, scored at every visible epoch
    last, hits = None, []
    for i in range(n):
        if found[i]:
            last = pos[i]
        if visible[i]:
            hits.append(last is not None and np.linalg.norm(last - center[i]) <= 50)
    assert got["tracking_accuracy"] == pytest.approx(np.mean(hits))
    with pytest.raises(ValueError, match="time order"):
        c.update([True], [[0, 0]], [[0, 0]], [True], [True], [0], [5])


# ---- the learnable filter starts as the hard-coded one -----------------------------------------


@pytest.fixture(scope="module")
def calibrated(sim_recordings):
    base = FilterConfig(**CFG)
    return calibrate(sim_recordings["free"], base, quantile=0.99)


@pytest.mark.parametrize("tables", ["default", "calibrated"])
def test_initial_learnable_filter_equals_the_hard_coded_one(sim_recordings, calibrated, tables):
    cfg = FilterConfig(**CFG) if tables == "default" else calibrated
    module = FilterModule(init_config=cfg.to_dict(), **{"height": H, "width": W})
    hard = EgoMotionFilter(cfg)
    stream = StreamingFilter(cfg)
    n_found = 0
    for batch in _batches(sim_recordings["prey"][:2]):
        with torch.no_grad():
            learned, ref = module(batch), run_filter(hard, batch)
        for a, b in zip(learned, ref, strict=True):
            assert torch.equal(a, b)
        n_found += int(learned.found.sum())
        for i in range(batch["counts"].shape[0]):  # and the event-driven filter, bit for bit
            counts = batch["counts"][i, 0].numpy()
            ys, xs = np.nonzero(counts)
            reps = counts[ys, xs]
            ev = np.zeros(int(reps.sum()), dtype=[("t", "<i8"), ("x", "<u2"), ("y", "<u2"),
                                                  ("p", "i1")])
            ev["x"], ev["y"] = np.repeat(xs, reps), np.repeat(ys, reps)
            v = batch["velocity"][i].tolist()
            out = stream.process_epoch(ev, v[0], v[1], batch["depth"][i, 0].numpy())
            assert bool(out.found) == bool(learned.found[i])
            assert np.array_equal(out.row_hist, learned.row_hist[i].numpy())
            assert np.array_equal(out.col_hist, learned.col_hist[i].numpy())
            assert np.array_equal(out.position, learned.position[i].numpy())
    assert n_found > 0  # the comparison covered epochs with outputs
    assert all(p.requires_grad for p in module.filter.parameters())


def test_calibrate_on_loads_the_calibrated_tables(sim_recordings, calibrated, tmp_path):
    module = FilterModule(calibrate_on=[str(p) for p in sim_recordings["free"]], **CFG)
    dm = RecordingDataModule(recordings=[str(sim_recordings["prey"][0])], val_fraction=0.0,
                             batch_size=4)
    _trainer(tmp_path, max_steps=1, limit_val_batches=0).fit(module, datamodule=dm)
    assert module.cfg.velocity_table == calibrated.velocity_table
    assert module.cfg.depth_table == calibrated.depth_table
    assert calibrated.velocity_table != FilterConfig(**CFG).velocity_table


# ---- fine-tuning ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fitted(sim_recordings, calibrated, tmp_path_factory):
    root = tmp_path_factory.mktemp("fit")
    L.seed_everything(0)
    dm = RecordingDataModule(recordings=[str(p) for p in sim_recordings["prey"][:2]
                                         + sim_recordings["free"]],
                             val_recordings=[str(sim_recordings["prey"][2])], batch_size=8,
                             chunk_epochs=16, shuffle_buffer=16, num_workers=0)
    module = FilterModule(init_config=calibrated.to_dict(), height=H, width=W, lr=0.1,
                          mask_weight=0.5)
    before = module.filter.effective_parameters()
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=12, max_epochs=-1,
                        val_check_interval=12, check_val_every_n_epoch=None,
                        logger=L.pytorch.loggers.CSVLogger(root, name="filter"),
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=root,
                        num_sanity_val_steps=0)
    trainer.fit(module, datamodule=dm)
    return module, trainer, before, dm, root


def test_fine_tuning_moves_the_weights_within_the_constraints(fitted):
    module, trainer, before, _, _ = fitted
    after = module.filter.effective_parameters()
    changed = [k for k in after if not torch.equal(after[k], before[k])]
    assert {"velocity_table", "threshold", "span_h", "span_v"} <= set(changed), changed
    s = module.cfg.span
    for key in ("span_h", "span_v"):  # the sparse support: s taps, excitatory
        assert after[key].shape == (s,) and bool((after[key] >= 0).all())
    for key in ("velocity_table", "depth_table"):
        t = after[key]
        assert bool((t >= 0).all()) and bool((t[1:] >= t[:-1]).all())
        assert t.numel() == before[key].numel()
    assert float(after["velocity_table"][0]) == 0.0  # V[0] = 0 is fixed
    # after the projection the raw parameters are the effective values
    f = module.filter
    assert torch.equal(f.span_h_raw.detach(), after["span_h"])
    assert torch.equal(f.velocity_table_raw.detach(), after["velocity_table"][1:])
    assert trainer.global_step == 12


def test_fit_logs_accuracy_and_tables(fitted):
    module, trainer, _, _, root = fitted
    logged = trainer.logged_metrics
    for key in ("train/loss", "train/hist", "train/silence", "val/accuracy", "val/hit_rate",
                "val/tracking_accuracy", "val/false_alarm", "val/outputs", "tables/theta",
                "tables/V1", "tables/D16", "tables/w_h0", "tables/w_v9"):
        assert key in logged, key
    eff = module.filter.effective_parameters()
    assert float(logged["tables/V5"]) == pytest.approx(float(eff["velocity_table"][5]))
    learned = json.loads((root / "filter" / "version_0" / "learned_filter.json").read_text())
    assert learned["velocity_table"] == eff["velocity_table"].tolist()
    assert learned["config"]["threshold"] == float(eff["threshold"])
    # the logged val metrics are those of evaluate_filter on the validation recording
    ref = evaluate_filter(module.filter, trainer.datamodule.recordings[
        trainer.datamodule.splits["val"][0]].path)
    for k in ("accuracy", "hit_rate", "tracking_accuracy", "outputs"):
        a, b = float(logged[f"val/{k}"]), ref[k]
        assert (np.isnan(a) and np.isnan(b)) or a == pytest.approx(b, rel=1e-6), k


def test_checkpoint_round_trip_gives_identical_outputs(fitted, sim_recordings, tmp_path):
    module, trainer, _, _, _ = fitted
    path = tmp_path / "filter.ckpt"
    trainer.save_checkpoint(path)
    loaded = FilterModule.load_from_checkpoint(path)
    for k, v in module.filter.state_dict().items():
        assert torch.equal(v, loaded.filter.state_dict()[k]), k
    assert loaded.cfg == module.cfg
    with torch.no_grad():
        for batch in _batches(sim_recordings["prey"][2:], batch_size=40):
            for a, b in zip(module(batch), loaded(batch), strict=True):
                assert torch.equal(a, b)
    # the learned state also loads into a hard-coded filter: the same function
    hard = EgoMotionFilter(module.cfg)
    hard.load_state_dict(module.filter.state_dict())
    batch = _batches(sim_recordings["prey"][2:], batch_size=40)[1]
    for a, b in zip(module(batch), run_filter(hard, batch), strict=True):
        assert torch.equal(a, b)


def test_losses_reach_every_trained_parameter(sim_recordings):
    # (from the default tables, where layer 2 spikes: S3 = S_h·S_v passes no gradient to a
    # pixel whose two inputs are both silent)
    module = FilterModule(mask_weight=1.0, **CFG)
    batch = next(b for b in _batches(sim_recordings["prey"][:1], batch_size=16)
                 if bool(b["visible"].any()))
    out = module(batch)
    losses = filter_losses(out, batch, module.filter.row_centers, module.filter.col_centers,
                           mask_weight=1.0)
    losses["loss"].backward()
    f = module.filter
    for name in ("span_h_raw", "span_v_raw", "threshold_raw", "depth_table_raw",
                 "velocity_table_raw"):
        grad = getattr(f, name).grad
        assert grad is not None and bool(grad.abs().sum() > 0), name


def test_projection_restores_the_constraints():
    f = EgoMotionFilter(FilterConfig(height=8, width=8, span=3), learnable=True)
    with torch.no_grad():
        f.span_h_raw[1] = -2.0
        f.velocity_table_raw[0] = 5.0  # above V[2] = 2
        f.depth_table_raw[3] = -1.0
    eff = f.effective_parameters()
    project_constraints(f)
    assert float(f.span_h_raw.detach()[1]) == 0.0
    assert torch.equal(f.velocity_table_raw.detach(), eff["velocity_table"][1:])
    assert torch.equal(f.depth_table_raw.detach(), eff["depth_table"][1:])
    for k, v in f.effective_parameters().items():
        assert torch.equal(v, eff[k]), k  # the function is unchanged


def test_bad_settings_raise(sim_recordings, tmp_path):
    with pytest.raises(ValueError, match="learn"):
        FilterModule(height=H, width=W, learn=["span", "kernels"])
    with pytest.raises(ValueError, match="surrogate"):
        FilterModule(height=H, width=W, surrogate="sigmoid")
    with pytest.raises(ValueError, match="lr"):
        FilterModule(height=H, width=W, lr=0)
    with pytest.raises(ValueError, match="init_config is for"):
        FilterModule(height=H + 1, width=W, init_config=FilterConfig(H, W).to_dict())
    with pytest.raises(ValueError, match="cannot read"):
        FilterModule(height=H, width=W, init_config=str(tmp_path / "none.json"))
    dm = RecordingDataModule(recordings=[str(sim_recordings["prey"][0])], val_fraction=0.0)
    with pytest.raises(ValueError, match="160×120 px but the filter is 80×60"):
        _trainer(tmp_path, max_steps=1).fit(FilterModule(height=60, width=80), datamodule=dm)
    dm = RecordingDataModule(recordings=[str(sim_recordings["prey"][0])], val_fraction=0.0,
                             epoch_us=1000)
    with pytest.raises(ValueError, match="epoch_us"):
        _trainer(tmp_path, max_steps=1).fit(FilterModule(height=H, width=W), datamodule=dm)
    with pytest.raises(ValueError, match="cannot be fitted"):
        dm = RecordingDataModule(recordings=[str(sim_recordings["prey"][0])], val_fraction=0.0)
        _trainer(tmp_path, max_steps=1).fit(FilterModule(height=H, width=W, learnable=False),
                                            datamodule=dm)


# ---- fine-tuned vs calibrated on held-out simulated sequences (slow) ---------------------------


def _eval_script():
    import importlib.util

    from tests.conftest import REPO_ROOT

    spec = importlib.util.spec_from_file_location("finetune_filter",
                                                  REPO_ROOT / "eval" / "finetune_filter.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_keep_best_by_accuracy_needs_the_start_hit_rate():
    keep = _eval_script()._KeepBest(select="accuracy")
    keep.history = [(0, {"accuracy": 0.9, "hit_rate": 0.2})]
    assert keep.score({"accuracy": 0.9, "hit_rate": 0.2}) == 0.9
    assert keep.score({"accuracy": 1.0, "hit_rate": 0.1}) == -1.0  # quieter: not eligible
    assert keep.score({"accuracy": 0.95, "hit_rate": 0.3}) == 0.95
    f1 = _eval_script()._KeepBest(select="f1")
    assert f1.score({"accuracy": 0.5, "hit_rate": 0.5}) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="select"):
        _eval_script()._KeepBest(select="loss")


@pytest.mark.slow
def test_fine_tuning_against_calibration_on_held_out_dense_forest(tmp_path):
    """The dense forest with 30 % self-velocity noise as ``eval/finetune_filter.py`` runs it by
    default (320×240, 2 s runs; calibration on prey-free seeds 100–101; fine-tuning from the
    calibrated tables on prey seeds 1–6 and the prey-free runs, Adam steps of 16 epochs at lr
    0.003, validated every 25 steps on seeds 7–10, the state kept being the best validation
    accuracy among those with at least the start's hit rate; test on seeds 11–16, 3180
    epochs), but for the first 100 of its 300 steps: the script keeps the state of step 75
    (its validation accuracy 0.879 is the best of the 13 validations), which these steps
    reach the same way (constant learning rate, the same data order).

    Measured (this project's CPU machine, 2026-12-18, seeds fixed): hard-coded 2542 outputs,
    accuracy 59.8 %, tracking 63.3 %; calibrated 361 outputs, accuracy 92.2 %, hit 11.8 %,
    tracking 38.0 %; fine-tuned (step 75) 1402 outputs, accuracy 95.6 %, hit 47.5 %, tracking
    92.5 %. So the fine-tuned filter is more accurate than the calibrated one *and* answers
    four times as often. The assertions are those measurements, with a little room for
    floating-point differences between machines.
    """
    ff = _eval_script()
    args = ff.parse_args(["--out", str(tmp_path), "--worlds", "dense-forest", "--noise", "30",
                          "--steps", "100"])
    rows = ff.compare(tmp_path, "dense-forest", 30.0, args)
    hard, cal, tuned = (next(r for r in rows if r["filter"] == f) for f in ff.FILTERS)
    assert tuned["best_step"] == 75
    assert cal["outputs"] == 361 and cal["accuracy"] == pytest.approx(0.9224, abs=1e-3)
    # the comparison: accuracy within 50 px on held-out runs (measured +0.034)
    assert tuned["accuracy"] - cal["accuracy"] >= 0.025
    # with more correct outputs, not fewer (measured hit +0.357, tracking +0.546)
    assert tuned["hit_rate"] - cal["hit_rate"] >= 0.30
    assert tuned["tracking_accuracy"] - cal["tracking_accuracy"] >= 0.50
    assert tuned["accuracy"] - hard["accuracy"] >= 0.30  # measured +0.359
    assert tuned["tracking_accuracy"] - hard["tracking_accuracy"] >= 0.25  # measured +0.292
    # the learned filter keeps the learnable form's constraints
    learned = {k: torch.tensor(v, dtype=torch.float64) for k, v in tuned["learned"].items()}
    for key in ("span_h", "span_v"):
        assert learned[key].shape == (10,) and bool((learned[key] >= 0).all())
    for key in ("velocity_table", "depth_table"):
        t = learned[key]
        assert bool((t >= 0).all()) and bool((t[1:] >= t[:-1]).all())
    assert float(learned["velocity_table"][0]) == 0.0
