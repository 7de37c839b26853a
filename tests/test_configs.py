"""Every shipped detector, data, trainer, filter and joint config parses and passes
``fast_dev_run``; DDP on two CPU processes trains the filter and the joint system."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.conftest import REPO_ROOT
from tests.detect import make_tiny_layout
from tests.lit import SIM_SIZE, make_sim_recordings

pytest.importorskip("jsonargparse", reason="LightningCLI needs jsonargparse[signatures]")

CONFIGS = REPO_ROOT / "configs"
DETECTORS = sorted((CONFIGS / "detector").glob("*.yaml"))
DATA = sorted((CONFIGS / "data").glob("*.yaml"))
TRAINERS = sorted((CONFIGS / "trainer").glob("*.yaml"))
FILTERS = sorted((CONFIGS / "filter").glob("*.yaml"))
JOINTS = sorted((CONFIGS / "joint").glob("*.yaml"))
FAST = {"fcos_tiny", "fasterrcnn_squeezenet1_1", "fasterrcnn_mobilenet_v3_large_320_fpn"}


def _train_main():
    spec = importlib.util.spec_from_file_location("spikefuse_train", REPO_ROOT / "train" /
                                                  "train.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


def _tiny_args(root: Path | list[Path], model: str, tmp_path: Path) -> list[str]:
    roots = [root] if isinstance(root, Path) else root
    size = ["--model.init_args.image_min_size", "128"] if model.startswith("ssdlite") else [
        "--model.init_args.image_min_size", "96", "--model.init_args.image_max_size", "128"]
    return ["--data.init_args.root", "[" + ",".join(str(r) for r in roots) + "]",
            "--data.init_args.resize", "[128, 96]", "--data.init_args.batch_size", "2",
            "--data.init_args.num_workers", "0", "--data.init_args.val_fraction", "0.5",
            "--data.init_args.frame_stride", "5", "--data.init_args.eval_roots", "null", *size,
            "--trainer.fast_dev_run", "1", "--trainer.default_root_dir", str(tmp_path)]


def test_configs_exist():
    from spikefuse.detect import DETECTOR_NAMES

    assert set(DETECTOR_NAMES) <= {p.stem for p in DETECTORS}  # one per zoo model, and recipes
    assert DATA and FILTERS and JOINTS
    assert {"cpu", "ddp"} <= {p.stem for p in TRAINERS}


@pytest.mark.parametrize("config", DETECTORS + DATA + TRAINERS, ids=lambda p: p.stem)
def test_config_parses(config, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    kind = config.parent.name
    parts = [config if kind == "detector" else CONFIGS / "detector" / "fcos_tiny.yaml",
             config if kind == "data" else CONFIGS / "data" / "drone_videos.yaml"]
    if kind == "trainer":
        parts.append(config)
    args = [a for p in parts for a in ("--config", str(p))]
    cli = _train_main()(args, run=False)
    assert type(cli.model).__name__ == "DetectorModule"
    assert type(cli.datamodule).__name__ == "DroneVideoDataModule"


def _params():
    for p in DETECTORS:
        marks = () if p.stem in FAST else (pytest.mark.slow,)
        yield pytest.param(p, marks=marks, id=p.stem)


@pytest.mark.parametrize("detector", list(_params()))
def test_detector_fast_dev_run(detector, tmp_path, monkeypatch):
    root = make_tiny_layout(tmp_path / "tiny")
    monkeypatch.chdir(tmp_path)
    args = ["fit", "--config", str(detector), "--config", str(CONFIGS / "data" /
            "drone_videos.yaml"), "--config", str(CONFIGS / "trainer" / "cpu.yaml"),
            *_tiny_args(root, detector.stem, tmp_path)]
    cli = _train_main()(args)
    assert cli.trainer.state.finished
    assert not list(tmp_path.rglob("*.ckpt"))  # a smoke run writes no checkpoint


@pytest.mark.parametrize("data", DATA + TRAINERS, ids=lambda p: p.stem)
def test_data_and_trainer_fast_dev_run(data, tmp_path, monkeypatch):
    roots = [make_tiny_layout(tmp_path / "a"), make_tiny_layout(tmp_path / "b")]
    monkeypatch.chdir(tmp_path)
    parts = [CONFIGS / "detector" / "fcos_tiny.yaml", data]
    if data.parent.name != "data":
        parts.insert(1, CONFIGS / "data" / "drone_videos.yaml")
    args = ["fit", *[a for p in parts for a in ("--config", str(p))],
            *_tiny_args(roots, "fcos_tiny", tmp_path)]
    cli = _train_main()(args)
    assert cli.trainer.state.finished


def test_default_config_on_the_shared_videos(drone_videos, tmp_path, monkeypatch):
    monkeypatch.setenv("SPIKEFUSE_SHARED_DATA", str(drone_videos.parent))
    monkeypatch.chdir(tmp_path)
    args = ["fit", "--config", str(CONFIGS / "detector" / "fcos_tiny.yaml"),
            "--config", str(CONFIGS / "data" / "drone_videos.yaml"),
            "--config", str(CONFIGS / "trainer" / "cpu.yaml"),
            "--data.init_args.num_workers", "0", "--data.init_args.batch_size", "2",
            "--data.init_args.resize", "[320, 256]", "--model.init_args.image_min_size", "256",
            "--model.init_args.image_max_size", "320",
            "--trainer.fast_dev_run", "1", "--trainer.default_root_dir", str(tmp_path)]
    cli = _train_main()(args)
    assert cli.trainer.state.finished
    assert len(cli.datamodule.splits["val"]) > 0


# ---- filter and joint systems on tiny simulated recordings --------------------------------------


def _is_full(config: Path) -> bool:
    """A full config names its model class; the others are overlays on the first full one of
    their folder."""
    data = yaml.safe_load(config.read_text()) or {}
    return "class_path" in (data.get("model") or {})


def _system_parts(config: Path) -> list[Path]:
    if _is_full(config):
        return [config]
    base = next(p for p in sorted(config.parent.glob("*.yaml")) if _is_full(p))
    return [base, config]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    return make_sim_recordings(tmp_path_factory.mktemp("sim"))


def _sim_args(sim, tmp_path: Path, joint: bool) -> list[str]:
    prey = [str(p) for p in sim["prey"]]
    free = [str(p) for p in sim["free"]]
    args = ["--model.init_args.height", str(SIM_SIZE[1]),
            "--model.init_args.width", str(SIM_SIZE[0]),
            "--model.init_args.calibrate_on", "[" + ",".join(free) + "]",
            "--data.init_args.recordings", "[" + ",".join(prey[:2] + free) + "]",
            "--data.init_args.val_recordings", "[" + prey[2] + "]",
            "--data.init_args.test_recordings", "[" + prey[2] + "]",
            "--data.init_args.batch_size", "8", "--data.init_args.num_workers", "0",
            "--trainer.default_root_dir", str(tmp_path)]
    if joint:
        args += ["--model.init_args.image_min_size", "120",
                 "--model.init_args.image_max_size", "160"]
    return args


SYSTEMS = FILTERS + JOINTS


@pytest.mark.parametrize("config", SYSTEMS, ids=lambda p: f"{p.parent.name}-{p.stem}")
def test_system_config_parses(config, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = [a for p in _system_parts(config) for a in ("--config", str(p))]
    cli = _train_main()(args, run=False)
    expected = "SpikeFuseModule" if config.parent.name == "joint" else "FilterModule"
    assert type(cli.model).__name__ == expected
    assert type(cli.datamodule).__name__ == "RecordingDataModule"
    assert cli.datamodule.hparams.frames == (expected == "SpikeFuseModule")
    ckpt = next(c for c in cli.trainer.callbacks if type(c).__name__ == "ModelCheckpoint")
    assert ckpt.monitor == ("val/fused_f1" if expected == "SpikeFuseModule" else "val/f1")


def _system_params():
    for config in SYSTEMS:
        for trainer in TRAINERS:
            yield pytest.param(config, trainer, id=f"{config.parent.name}-{config.stem}-"
                                                   f"{trainer.stem}")


@pytest.mark.parametrize(("config", "trainer"), list(_system_params()))
def test_system_config_fast_dev_run(config, trainer, sim, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    parts = _system_parts(config) + [trainer]
    joint = config.parent.name == "joint"
    args = ["fit", *[a for p in parts for a in ("--config", str(p))],
            *_sim_args(sim, tmp_path, joint), "--trainer.fast_dev_run", "1"]
    cli = _train_main()(args)
    assert cli.trainer.state.finished
    logged = cli.trainer.logged_metrics
    assert ("val/fused_accuracy" if joint else "val/accuracy") in logged
    if joint:  # the trainer's clipping went to the module (manual optimization)
        assert cli.model.hparams.gradient_clip_val == 10.0
        assert cli.trainer.gradient_clip_val is None


@pytest.mark.slow
@pytest.mark.parametrize("config", [FILTERS[0], JOINTS[0]], ids=lambda p: p.parent.name)
def test_ddp_on_two_cpu_processes(config, sim, tmp_path):
    """``--trainer.strategy=ddp --trainer.devices=2 --trainer.accelerator=cpu`` as a user runs
    it (a subprocess: Lightning starts the second rank by re-running the script)."""
    joint = config.parent.name == "joint"
    cmd = [sys.executable, str(REPO_ROOT / "train" / "train.py"), "fit", "--config", str(config),
           "--config", str(CONFIGS / "trainer" / "ddp.yaml"), "--trainer.strategy=ddp",
           "--trainer.devices=2", "--trainer.accelerator=cpu", "--trainer.max_epochs=1",
           "--trainer.max_steps=-1", "--trainer.limit_train_batches=4",
           "--trainer.val_check_interval=1.0", "--trainer.check_val_every_n_epoch=1",
           *_sim_args(sim, tmp_path, joint)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=1200)
    assert proc.returncode == 0, proc.stderr[-4000:]
    name = "joint" if joint else "filter"
    metrics = (tmp_path / "runs" / name / "version_0" / "metrics.csv").read_text()
    assert ("val/fused_f1" if joint else "val/f1") in metrics.splitlines()[0]
    assert (tmp_path / "runs" / name / "version_0" / "checkpoints" / "last.ckpt").is_file()
    if not joint:
        assert (tmp_path / "runs" / name / "version_0" / "learned_filter.json").is_file()


@pytest.mark.slow
def test_ddp_validation_counts_every_recording_once(sim, tmp_path):
    """``validate`` on two CPU processes: the ranks split the recordings (2 and 1 of them) and
    the metrics, summed over the ranks, equal a single-process evaluation of the same filter."""
    import csv

    from spikefuse.lit.filter import evaluate_filter
    from spikefuse.snn.calibrate import calibrate
    from spikefuse.snn.config import FilterConfig
    from spikefuse.snn.module import EgoMotionFilter

    prey = [str(p) for p in sim["prey"]]
    cmd = [sys.executable, str(REPO_ROOT / "train" / "train.py"), "validate", "--config",
           str(FILTERS[0]), "--config", str(CONFIGS / "trainer" / "ddp.yaml"),
           "--trainer.strategy=ddp", "--trainer.devices=2", "--trainer.accelerator=cpu",
           *_sim_args(sim, tmp_path, False),
           "--data.init_args.val_recordings", "[" + ",".join(prey) + "]"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=1200)
    assert proc.returncode == 0, proc.stderr[-4000:]
    with (tmp_path / "runs" / "filter" / "version_0" / "metrics.csv").open() as fh:
        logged = {k: float(v) for k, v in next(csv.DictReader(fh)).items() if v}
    cfg = calibrate(sim["free"], FilterConfig(height=SIM_SIZE[1], width=SIM_SIZE[0],
                                              velocity_step_px=0.05, hist_bin=10))
    ref = evaluate_filter(EgoMotionFilter(cfg), prey)
    assert ref["outputs"] > 0
    for key in ("outputs", "accuracy", "hit_rate", "tracking_accuracy", "false_alarm"):
        assert logged[f"val/{key}"] == pytest.approx(ref[key]), key
