"""Session-wide tiny simulated recordings for the spikefuse.lit tests."""

from __future__ import annotations

import pytest

from tests.lit import make_sim_recordings


@pytest.fixture(scope="session")
def sim_recordings(tmp_path_factory):
    """``{"prey": [3 paths], "free": [1 path]}`` (see :func:`make_sim_recordings`)."""
    return make_sim_recordings(tmp_path_factory.mktemp("sim"))
