"""Every shipped detector, data and trainer config parses and passes ``fast_dev_run``."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from tests.conftest import REPO_ROOT
from tests.detect import make_tiny_layout

pytest.importorskip("jsonargparse", reason="LightningCLI needs jsonargparse[signatures]")

CONFIGS = REPO_ROOT / "configs"
DETECTORS = sorted((CONFIGS / "detector").glob("*.yaml"))
DATA = sorted((CONFIGS / "data").glob("*.yaml"))
TRAINERS = sorted((CONFIGS / "trainer").glob("*.yaml"))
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
    assert DATA and TRAINERS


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
