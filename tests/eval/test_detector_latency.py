"""eval/detector_latency.py: the GEMM lowering, the analytic cycle count and the SCALE-Sim
bookkeeping (with a stand-in simulator: the real one is too slow for whole models), and the
real SCALE-Sim on one small layer where the ``scalesim`` extra is installed."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from tests.conftest import load_script


@pytest.fixture(scope="module")
def lat():
    return load_script("eval/detector_latency.py")


def test_scalesim_cycles_sums_repeats_and_caches(lat):
    calls = []

    def fake_simulate(shapes, bandwidth):
        calls.append(list(shapes))
        return {(m, n, k): m * n + k + bandwidth for m, n, k in shapes}

    seen = []
    cache: dict = {}
    gemms = [(1000, 100, 27, 1), (1000, 100, 27, 3), (40, 8, 9, 2)]
    total = lat.scalesim_cycles(gemms, 10, cache, simulate=fake_simulate,
                                on_layer=lambda shape, c, s: seen.append((shape, c)))
    assert total == (1000 * 100 + 27 + 10) * (1 + 3) + (40 * 8 + 9 + 10) * 2
    # one shape per run, the cheapest first, each reported
    assert calls == [[(40, 8, 9)], [(1000, 100, 27)]]
    assert seen == [((40, 8, 9), 339), ((1000, 100, 27), 100037)]
    assert lat.scalesim_cycles(gemms, 10, cache, simulate=fake_simulate) == total
    assert len(calls) == 2  # the second model reuses the cache


def test_cycle_cache_round_trip_and_setting_check(lat, tmp_path):
    path = tmp_path / "new" / "cycles.json"  # its folder is made
    assert lat.load_cycle_cache(path, 10) == {}
    lat.save_cycle_cache(path, 10, {(64, 32, 27): 1234, (1, 2, 3): 5})
    assert lat.load_cycle_cache(path, 10) == {(64, 32, 27): 1234, (1, 2, 3): 5}
    with pytest.raises(ValueError, match="another setting"):
        lat.load_cycle_cache(path, 20)
    assert not (tmp_path / "new" / "cycles.json.tmp").exists()
    path.write_text("{not json")
    with pytest.raises(ValueError):
        lat.load_cycle_cache(path, 10)


class _TwoLayers(nn.Module):
    """A detector-shaped module (takes a list of images) with one grouped conv and a linear."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(4, 8, 3, stride=2, padding=1, groups=2)
        self.fc = nn.Linear(8, 5)

    def forward(self, images):
        x = torch.stack([torch.cat([im, im[:1]]) for im in images])  # 3 → 4 channels
        y = self.conv(x)  # (1, 8, 5, 6)
        return self.fc(y.mean(dim=(2, 3)))


def test_gemm_layers_and_analytic_cycles(lat):
    gemms = lat.gemm_layers(_TwoLayers(), torch.rand(3, 10, 12))
    # conv: 5·6 = 30 output pixels, 8/2 channels per group, K = 3·3·(4/2), 2 groups
    assert gemms == [(30, 4, 18, 2), (1, 5, 8, 1)]
    expected = 2 * math.ceil(30 / 16) * 1 * (18 + 46) + 1 * 1 * (8 + 46)
    assert lat.analytic_cycles(gemms) == expected


def test_real_scalesim_small_layer_patches_change_nothing(lat, monkeypatch):
    pytest.importorskip("scalesim", reason="SCALE-Sim is an extra: pip install -e '.[scalesim]'")
    import importlib

    import tqdm
    from scalesim.memory import read_buffer, write_buffer

    shape = (512, 16, 27)
    # SCALE-Sim as shipped (apart from the numpy-2 fix it cannot run without) for the reference
    monkeypatch.setattr(read_buffer, "tqdm", tqdm.tqdm)
    monkeypatch.setattr(write_buffer, "tqdm", tqdm.tqdm)
    for (module, cls_name), names in lat._GROWN_ATTRIBUTES.items():
        cls = getattr(importlib.import_module(module), cls_name)
        for name in names:
            monkeypatch.delattr(cls, name, raising=False)
    speedups = (lat.patch_scalesim_progress_bars, lat.patch_scalesim_traces)
    monkeypatch.setattr(lat, "patch_scalesim_progress_bars", lambda: None)
    monkeypatch.setattr(lat, "patch_scalesim_traces", lambda: None)
    reference = lat.scalesim_reports([shape], 10)
    monkeypatch.setattr(lat, "patch_scalesim_progress_bars", speedups[0])
    monkeypatch.setattr(lat, "patch_scalesim_traces", speedups[1])
    patched = lat.scalesim_reports([shape], 10)
    assert read_buffer.tqdm is lat._no_progress_bar
    assert isinstance(read_buffer.read_buffer.__dict__["trace_matrix"], property)
    # every report (cycles, bandwidths, access counts: the latter read the traces) is the same
    assert set(reference) >= {"COMPUTE_REPORT.csv", "BANDWIDTH_REPORT.csv"}
    assert patched == reference
    cycles = lat.run_scalesim([shape], 10)[shape]
    assert cycles == int(float(reference["COMPUTE_REPORT.csv"].splitlines()[1].split(",")[1]))
    # stalls only add to the output-stationary folds
    assert cycles >= lat.analytic_cycles([(*shape, 1)])


def test_chunked_rows_append_and_read_like_an_array(lat):
    a = np.arange(6.0).reshape(3, 2)
    rows = lat._ChunkedRows(a)
    out = np.concatenate((rows, np.ones((2, 2))), axis=0)
    assert out is rows and rows.shape == (5, 2) and len(rows) == 5
    out = np.concatenate((rows, np.full((1, 2), 7.0)), axis=0)
    expected = np.concatenate([a, np.ones((2, 2)), np.full((1, 2), 7.0)])
    np.testing.assert_array_equal(np.asarray(rows), expected)
    np.testing.assert_array_equal(rows[:, 0], expected[:, 0])
    assert np.amax(rows[:, 0]) == 7.0 and rows.dtype == expected.dtype
    # anything but a row append sees the joined array, errors included
    np.testing.assert_array_equal(np.concatenate((rows, rows), axis=1),
                                  np.concatenate((expected, expected), axis=1))
    with pytest.raises(ValueError):
        np.concatenate((rows, np.ones((1, 3))), axis=0)
    # item assignment, operators and ufuncs act on the joined values
    rows[0, 0] = -1.0
    expected[0, 0] = -1.0
    np.testing.assert_array_equal(rows * 2 + 1, expected * 2 + 1)
    np.testing.assert_array_equal(np.abs(rows), np.abs(expected))
    np.testing.assert_array_equal(np.column_stack((rows[:, :1], rows)),
                                  np.column_stack((expected[:, :1], expected)))
    # an appended array is copied: changing it afterwards changes nothing
    extra = np.zeros((1, 2))
    np.concatenate((rows, extra), axis=0)
    extra[0, 0] = 99.0
    assert float(np.asarray(rows)[-1, 0]) == 0.0
    # np.array(..., copy=True) copies; np.asarray shares
    copied = np.array(rows, copy=True)
    copied[0, 0] = 123.0
    assert float(rows[0, 0]) == -1.0
    assert np.asarray(rows, dtype=np.float32).dtype == np.float32
    with pytest.raises(ValueError, match="2-D"):
        lat._ChunkedRows(np.ones(3))
