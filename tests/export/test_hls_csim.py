"""The HLS kernel in C-simulation (g++ via hls/Makefile) against the Python reference, bit for
bit: hard-coded and quantized learned filters on random, synthetic and simulator epochs; kernel
variants; the fusion step on a hand-built sequence; the testbench's failure modes."""

from __future__ import annotations

import dataclasses
import re

import pytest

from spikefuse.export.golden import (
    FusionStep,
    default_fusion_sequences,
    write_fusion_vectors,
)
from spikefuse.export.hls import HLS_DIR, build_csim, run_csim, to_hls
from spikefuse.fusion.tracker import (
    SOURCE_ANCHOR,
    SOURCE_NONE,
    SOURCE_SNN,
    CnnResult,
    FusionConfig,
    FusionState,
    fusion_step,
)
from spikefuse.snn.config import FilterConfig
from tests.export import SMALL, learned_filter


def _csim(tmp_path, ex):
    binary = build_csim(ex.out_dir, tmp_path / "build")
    return binary, run_csim(binary, ex.vectors)


def _passed(proc) -> int:
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r"PASS: (\d+) checks, all bit-exact", proc.stdout)
    assert m, proc.stdout
    return int(m.group(1))


@pytest.fixture(scope="module")
def hard_coded(gxx, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hls_hard")
    ex = to_hls(SMALL, tmp / "gen", vectors=("random", "synthetic", "sim"), n_epochs=8, seed=1)
    binary, proc = _csim(tmp, ex)
    return ex, binary, proc


def test_hard_coded_bit_exact_on_random_synthetic_and_sim(hard_coded):
    ex, _, proc = hard_coded
    assert ex.max_abs_error == 0.0 and ex.quantized.frac_bits == 0
    n = _passed(proc)
    s = ex.summaries
    # the vectors exercise the filter: epochs with and without survivors, several velocity bins,
    # depth maps, tens of thousands of events; every pixel's maps are compared
    assert s["golden_random.txt"]["found"] >= 3 and s["golden_synthetic.txt"]["found"] >= 3
    assert s["golden_sim.txt"]["events"] > 5000 and s["golden_sim.txt"]["with_depth"] == 8
    assert len(s["golden_random.txt"]["kv_bins"]) >= 6
    assert n >= 3 * 8 * 48 * 64
    assert "2100 steps" in proc.stdout  # the default fusion sequences


def test_quantized_learned_bit_exact(gxx, tmp_path):
    m = learned_filter(SMALL, seed=2)
    ex = to_hls(m, tmp_path / "gen", frac_bits=8, vectors=("random", "synthetic", "sim"),
                n_epochs=6, seed=2, fusion=False)
    assert not ex.quantized.unit_kernels
    assert 0 < ex.max_abs_error <= 2.0 ** -8
    assert ex.geometry.pot_bits == 12
    _, proc = _csim(tmp_path, ex)
    _passed(proc)
    assert sum(s["found"] for s in ex.summaries.values()) >= 6


VARIANTS = [
    # unbinarized (saturating potentials), ON events only, negative θ, sizes not multiples of
    # the lanes, 4 lanes
    (FilterConfig(height=37, width=61, span=5, binarize=False, polarity="on", threshold=-0.5,
                  hist_bin=7, min_activity=3), {"lanes": 4, "frac_bits": 0}),
    # span wider than the lanes (3 words per event), OFF events, fractional steps, 16 lanes
    (FilterConfig(height=29, width=45, span=20, threshold=2.0, polarity="off",
                  velocity_table=tuple(range(13)), velocity_step_px=0.37, depth_step_m=0.5,
                  hist_bin=3), {"lanes": 16, "frac_bits": 3}),
]


@pytest.mark.parametrize("cfg,kw", VARIANTS, ids=["unbinarized-on-4lanes", "span20-off-16lanes"])
def test_kernel_variants_bit_exact(gxx, tmp_path, cfg, kw):
    ex = to_hls(cfg, tmp_path / "gen", vectors=("random",), n_epochs=10, seed=3, fusion=False,
                **kw)
    _, proc = _csim(tmp_path, ex)
    _passed(proc)
    assert ex.summaries["golden_random.txt"]["found"] >= 3


def test_testbench_catches_a_mismatch_and_foreign_vectors(hard_coded, tmp_path):
    ex, binary, _ = hard_coded
    text = (ex.out_dir / "golden_random.txt").read_text().splitlines()
    i = next(k for k, line in enumerate(text) if line.startswith("expect 1 "))
    parts = text[i].split()
    parts[4] = str(int(parts[4]) + 1)  # n_s3 off by one
    text[i] = " ".join(parts)
    bad = tmp_path / "golden_bad.txt"
    bad.write_text("\n".join(text) + "\n")
    proc = run_csim(binary, [bad])
    assert proc.returncode == 1 and "MISMATCH" in proc.stdout and "n_s3" in proc.stdout
    # vectors made for another filter: refused before running
    other = to_hls(dataclasses.replace(SMALL, span=9, velocity_table=None), tmp_path / "other",
                   vectors=("random",), n_epochs=1, fusion=False)
    proc = run_csim(binary, other.vectors)
    assert proc.returncode == 2 and "SF_SPAN" in proc.stderr
    proc = run_csim(binary, [tmp_path / "missing.txt"])
    assert proc.returncode == 2


def _hit(x, y, t, half=5.0):
    return CnnResult(t, t, True, (x, y), (x - half, y - half, x + half, y + half), 0.9)


def hand_sequence():
    """A hand-built run through every branch of Algorithm 2 (threshold 2, radii 10 px)."""
    cfg = FusionConfig(snn_radius_px=10.0, anchor_radius_px=10.0, suspicion_threshold=2,
                       suspicion_max=4, anchor_max_age_us=40)
    steps = [
        FusionStep(True, (100.0, 100.0), 10),   # 0: no previous output: suspicion stays 0
        FusionStep(True, (103.0, 104.0), 20),   # 1: 5 px away: 1
        FusionStep(True, (109.0, 112.0), 30),   # 2: exactly 10 px (inclusive): 2
        FusionStep(True, (110.0, 112.0), 40),   # 3: 3 > 2: the SNN output, CNN requested
        FusionStep(True, (111.0, 112.0), 50),   # 4: 4 (the cap)
        FusionStep(True, (112.0, 112.0), 60),   # 5: stays 4
        FusionStep(False, (0.0, 0.0), 70),      # 6: nothing found: 3, no output
        FusionStep(True, (115.0, 110.0), 80, (_hit(118.0, 111.0, 75),)),  # 7: consistent with
        #    the new anchor (no previous SNN output: 2): SNN output, the anchor follows
        FusionStep(True, (300.0, 300.0), 90),   # 8: inconsistent: the anchor is the output
        FusionStep(True, (121.0, 112.0), 100, (_hit(10.0, 10.0, 95),
                                               _hit(122.0, 118.0, 96))),  # 9: the later wins
        FusionStep(True, (400.0, 40.0), 150),   # 10: anchor refreshed at 100, 50 > 40: dropped
        FusionStep(True, (401.0, 40.0), 160, (CnnResult(155, 160, True, (401.0, 41.0)),)),
        FusionStep(True, (402.0, 40.0), 170, (CnnResult(165, 170, False),)),  # 12: a miss
        #    drops the anchor; suspicion 2 is not above 2
        FusionStep(True, (403.0, 40.0), 180),   # 13: 3 > 2 again: SNN output, CNN requested
    ]
    return cfg, steps


def replay(cfg, steps):
    """``(output, state)`` after each step, from the initial state."""
    state, outs = FusionState(), []
    for st in steps:
        state, out = fusion_step(state, *st[:3], cfg, st.cnn_results)
        outs.append((out, state))
    return outs


def test_hand_fusion_sequence_python_and_csim(gxx, hard_coded, tmp_path):
    cfg, steps = hand_sequence()
    outs = replay(cfg, steps)
    # hand-computed expectations
    n, sn, an = SOURCE_NONE, SOURCE_SNN, SOURCE_ANCHOR
    assert [o.suspicion for o, _ in outs] == [0, 1, 2, 3, 4, 4, 3, 2, 1, 0, 0, 1, 2, 3]
    assert [o.source for o, _ in outs] == [n, n, n, sn, sn, sn, n, sn, an, sn, n, sn, n, sn]
    assert [k for k, (o, _) in enumerate(outs) if o.request_cnn] == [3, 13]
    assert outs[7][1].anchor == (115.0, 110.0) and outs[7][1].anchor_t_us == 80
    assert outs[7][0].snn_consistent and outs[7][1].anchor_area_px2 == 100.0
    assert outs[8][0].position == (115.0, 110.0) and not outs[8][0].snn_consistent
    assert outs[9][1].anchor == (121.0, 112.0) and outs[9][1].anchor_t_us == 100
    assert outs[10][1].anchor is None and outs[10][1].anchor_area_px2 == 0.0
    assert outs[11][1].anchor == (401.0, 40.0) and outs[11][1].anchor_area_px2 == 0.0
    assert outs[12][1].anchor is None
    # and the C++ port agrees on every output and state field, bit for bit
    ex, binary, _ = hard_coded
    path = tmp_path / "golden_fusion_hand.txt"
    summary = write_fusion_vectors(path, [(cfg, steps)] + default_fusion_sequences(7, 200))
    assert summary["steps"] == len(steps) + 7 * 200
    proc = run_csim(binary, [path])
    _passed(proc)
    # a wrong expectation is caught
    text = path.read_text().replace("out 1 0x1.cc00000000000p+6 0x1.b800000000000p+6 2",
                                    "out 1 0x1.cc00000000000p+6 0x1.b800000000000p+6 1", 1)
    assert text != path.read_text()
    path.write_text(text)
    proc = run_csim(binary, [path])
    assert proc.returncode == 1 and "MISMATCH" in proc.stdout


def trust_sequence():
    """A hand-built run of the SNN-trust check (radii 10 px, threshold 0, trusted while at
    least 1 of the last 2 checks agreed)."""
    cfg = FusionConfig(snn_radius_px=10.0, anchor_radius_px=10.0, suspicion_threshold=0,
                       suspicion_max=4, trust_window=2, trust_min_agreements=1)
    steps = [
        FusionStep(True, (100.0, 100.0), 10, (_hit(101.0, 100.0, 5),)),  # 0: agrees: trusted,
        #    the SNN output, the anchor follows
        FusionStep(True, (200.0, 200.0), 20, (_hit(150.0, 150.0, 15),)),  # 1: disagrees: 1 of
        #    2 still agree: trusted; inconsistent, so the anchor is the output
        FusionStep(True, (300.0, 300.0), 30, (_hit(250.0, 250.0, 25),)),  # 2: 0 of 2: untrusted
        FusionStep(True, (251.0, 250.0), 40),  # 3: consistent but untrusted: the anchor, kept
        FusionStep(True, (252.0, 250.0), 50, (CnnResult(45, 50, False),)),  # 4: a miss drops
        #    the anchor; suspicion 1 > 0 and CNN requested, but untrusted: no output
        FusionStep(True, (253.0, 250.0), 60, (_hit(254.0, 250.0, 55),)),  # 5: agrees: trusted
    ]
    return cfg, steps


def test_trust_sequence_python_and_csim(gxx, hard_coded, tmp_path):
    cfg, steps = trust_sequence()
    outs = replay(cfg, steps)
    n, sn, an = SOURCE_NONE, SOURCE_SNN, SOURCE_ANCHOR
    assert [o.source for o, _ in outs] == [sn, an, an, an, n, sn]
    assert [o.snn_trusted for o, _ in outs] == [True, True, False, False, False, True]
    assert [(s.trust_checks, s.trust_agreements) for _, s in outs] == [
        (1, 0b1), (2, 0b10), (2, 0b00), (2, 0b00), (2, 0b00), (2, 0b01)]
    assert outs[3][0].snn_consistent and outs[3][0].position == (250.0, 250.0)
    assert outs[3][1].anchor == (250.0, 250.0)  # not moved by the untrusted SNN
    assert outs[4][0].request_cnn and outs[4][0].suspicion == 1 and not outs[4][0].found
    assert outs[5][0].position == (253.0, 250.0) and outs[5][1].anchor == (253.0, 250.0)
    _, binary, _ = hard_coded
    path = tmp_path / "golden_fusion_trust.txt"
    write_fusion_vectors(path, [(cfg, steps)])
    _passed(run_csim(binary, [path]))
    # a format-1 file is named as such
    old = tmp_path / "golden_fusion_v1.txt"
    old.write_text(path.read_text().replace("spikefuse-golden-fusion 2",
                                            "spikefuse-golden-fusion 1", 1))
    proc = run_csim(binary, [old])
    assert proc.returncode == 2 and "format 1" in proc.stderr


def test_make_csim_on_the_shipped_small_generation(gxx, tmp_path):
    """``make csim`` (the documented command) on hls/gen/small, built into tmp_path."""
    import subprocess

    gen = HLS_DIR / "gen" / "small"
    if not (gen / "sf_params.h").is_file():
        pytest.skip("hls/gen/small is not generated (make -C hls vectors)")
    proc = subprocess.run(["make", "-s", "-C", str(HLS_DIR), "csim", f"GEN={gen}",
                           f"BUILD={tmp_path / 'b'}"], capture_output=True, text=True,
                          timeout=600)
    _passed(proc)


def test_shipped_generation_is_current(tmp_path):
    """hls/gen/small matches what to_hls writes today (header and deterministic vectors)."""
    gen = HLS_DIR / "gen" / "small"
    if not (gen / "sf_params.h").is_file():
        pytest.skip("hls/gen/small is not generated (make -C hls vectors)")
    ex = to_hls(SMALL, tmp_path / "gen", vectors=("random", "synthetic"), n_epochs=8)
    for name in ("sf_params.h", "golden_random.txt", "golden_synthetic.txt", "golden_fusion.txt"):
        assert (ex.out_dir / name).read_bytes() == (gen / name).read_bytes(), name


@pytest.mark.slow
def test_640x480_bit_exact(gxx, tmp_path):
    cfg = FilterConfig(height=480, width=640, hist_bin=10)
    ex = to_hls(cfg, tmp_path / "gen", vectors=("random", "synthetic"), n_epochs=3,
                fusion=False)
    _, proc = _csim(tmp_path, ex)
    _passed(proc)
    assert ex.geometry.words == 80 and ex.geometry.ev_banks == 16

