"""Fixtures of the export tests."""

from __future__ import annotations

import shutil

import pytest


@pytest.fixture(scope="session")
def gxx():
    path = shutil.which("g++")
    if path is None or shutil.which("make") is None:
        pytest.skip("g++ and make are needed for the C-simulation")
    return path
