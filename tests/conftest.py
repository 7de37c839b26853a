"""Shared fixtures: where the real data lives, seeded generators."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def load_script(relative_path: str) -> ModuleType:
    """Imports a script of the checkout (e.g. ``"eval/chase.py"``) as a module."""
    path = REPO_ROOT / relative_path
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def shared_data_dir() -> Path:
    """The real data folder: ``$SPIKEFUSE_SHARED_DATA`` or ``../shared/data`` beside the repo."""
    env = os.environ.get("SPIKEFUSE_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    path = shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"real data folder {path} is absent (set SPIKEFUSE_SHARED_DATA)")
    return path


@pytest.fixture
def dvxplorer_file(shared_data) -> Path:
    path = shared_data / "events" / "dvxplorer-static-person.aedat4"
    if not path.is_file():
        pytest.skip(f"DVXplorer recording {path} is absent")
    return path


@pytest.fixture
def drone_videos(shared_data) -> Path:
    path = shared_data / "drone-videos"
    if not (path / "index.csv").is_file():
        pytest.skip(f"drone videos {path} are absent")
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
