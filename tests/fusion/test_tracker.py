"""Algorithm 2's branches on hand-built sequences."""

from __future__ import annotations

import math
import pickle

import pytest

from spikefuse.fusion import (
    SOURCE_ANCHOR,
    SOURCE_NONE,
    SOURCE_SNN,
    CnnResult,
    FusionConfig,
    FusionState,
    FusionTracker,
    fusion_step,
    within,
)


def _hit(x: float, y: float, t: int = 0, area: float = 20.0) -> CnnResult:
    s = math.sqrt(area)
    return CnnResult(t, t, True, (x, y), (x - s / 2, y - s / 2, x + s / 2, y + s / 2), 0.9)


MISS = CnnResult(0, 0, False)


def test_within_is_inclusive_and_squared():
    assert within((0.0, 0.0), (3.0, 4.0), 5.0)
    assert not within((0.0, 0.0), (3.0, 4.0), 4.999)


def test_suspicion_rises_with_consistent_outputs_and_releases_the_snn_above_threshold():
    tr = FusionTracker(FusionConfig(suspicion_threshold=2, snn_radius_px=10.0))
    outs = [tr.step(True, (100.0 + i, 50.0), i) for i in range(5)]
    # first output has no predecessor: suspicion stays 0 (falls, floored)
    assert [o.suspicion for o in outs] == [0, 1, 2, 3, 4]
    assert [o.found for o in outs] == [False, False, False, True, True]
    assert outs[3].source == SOURCE_SNN and outs[3].position == (103.0, 50.0)
    # the on-demand trigger fires once, when 2 → 3 crosses the threshold
    assert [o.request_cnn for o in outs] == [False, False, False, True, False]
    assert all(math.isnan(v) for v in outs[0].position)


def test_suspicion_falls_on_jumps_and_missing_outputs_not_below_zero():
    tr = FusionTracker(FusionConfig(suspicion_threshold=6, snn_radius_px=10.0))
    for i in range(4):
        tr.step(True, (10.0, 10.0), i)
    assert tr.state.suspicion == 3
    assert tr.step(True, (200.0, 10.0), 4).suspicion == 2  # a jump
    assert tr.step(True, (200.0, 15.0), 5).suspicion == 3  # consistent with the jump
    assert tr.step(False, (0.0, 0.0), 6).suspicion == 2  # nothing found
    assert tr.step(True, (200.0, 15.0), 7).suspicion == 1  # predecessor missing
    for i in range(5):
        tr.step(False, (0.0, 0.0), 8 + i)
    assert tr.state.suspicion == 0 and tr.state.prev_snn is None


def test_suspicion_cap():
    tr = FusionTracker(FusionConfig(suspicion_threshold=2, suspicion_max=4))
    for i in range(10):
        out = tr.step(True, (5.0, 5.0), i)
    assert out.suspicion == 4


def test_cnn_confirm_then_snn_moves_anchor_and_inconsistent_is_replaced():
    cfg = FusionConfig(suspicion_threshold=6, anchor_radius_px=20.0, snn_radius_px=20.0)
    tr = FusionTracker(cfg)
    out = tr.step(True, (105.0, 100.0), 10, [_hit(100.0, 100.0)])
    assert out.found and out.source == SOURCE_SNN and out.position == (105.0, 100.0)
    assert out.snn_consistent and tr.state.anchor == (105.0, 100.0)  # followed
    assert tr.state.anchor_t_us == 10
    # inconsistent SNN output: the anchor replaces it, and does not move
    out = tr.step(True, (300.0, 300.0), 11)
    assert out.found and out.source == SOURCE_ANCHOR and out.position == (105.0, 100.0)
    assert not out.snn_consistent and tr.state.anchor == (105.0, 100.0)
    # a missing SNN output is replaced too
    out = tr.step(False, (0.0, 0.0), 12)
    assert out.source == SOURCE_ANCHOR and out.position == (105.0, 100.0)


def test_pseudocode_variant_outputs_the_anchor_and_none_variant_gives_nothing():
    cfg = FusionConfig(consistent_output="anchor", anchor_follows_snn=False,
                       inconsistent_output="none", anchor_radius_px=20.0)
    tr = FusionTracker(cfg)
    out = tr.step(True, (110.0, 100.0), 0, [_hit(100.0, 100.0)])
    assert out.source == SOURCE_ANCHOR and out.position == (100.0, 100.0)
    assert tr.state.anchor == (100.0, 100.0)
    out = tr.step(True, (400.0, 100.0), 1)
    assert not out.found and out.source == SOURCE_NONE


def test_cnn_miss_drops_the_anchor_unless_configured():
    tr = FusionTracker(FusionConfig(suspicion_threshold=6))
    tr.step(True, (100.0, 100.0), 0, [_hit(100.0, 100.0)])
    assert tr.state.anchor is not None
    out = tr.step(True, (100.0, 100.0), 1, [MISS])
    assert tr.state.anchor is None
    assert not out.found  # suspicion 1 ≤ 6, no anchor
    keep = FusionTracker(FusionConfig(miss_drops_anchor=False))
    keep.step(True, (100.0, 100.0), 0, [_hit(100.0, 100.0)])
    keep.step(True, (100.0, 100.0), 1, [MISS])
    assert keep.state.anchor == (100.0, 100.0)


def test_cnn_miss_resets_the_suspicion_when_configured():
    """Suspicion 3 > threshold 2 releases the SNN; a CNN miss then sends it back to 0 (+1 for
    this epoch's consistent output), so the SNN needs two more epochs and asks again."""
    runs = {}
    for reset in (False, True):
        tr = FusionTracker(FusionConfig(suspicion_threshold=2, miss_resets_suspicion=reset))
        outs = [tr.step(True, (10.0, 10.0), t) for t in range(4)]
        assert [o.suspicion for o in outs] == [0, 1, 2, 3] and outs[3].found
        outs += [tr.step(True, (11.0, 10.0), 4, [MISS])]
        outs += [tr.step(True, (11.0, 11.0), t) for t in (5, 6)]
        runs[reset] = outs[4:]
    assert [(o.suspicion, o.found, o.request_cnn) for o in runs[False]] == [
        (4, True, False), (5, True, False), (6, True, False)]
    assert [(o.suspicion, o.found, o.request_cnn) for o in runs[True]] == [
        (1, False, False), (2, False, False), (3, True, True)]
    assert all(o.source == SOURCE_SNN for o in runs[True] if o.found)


def test_results_apply_in_order_and_anchor_ages_out():
    tr = FusionTracker(FusionConfig(anchor_max_age_us=1000, anchor_follows_snn=False))
    tr.step(False, (0.0, 0.0), 100, [MISS, _hit(50.0, 60.0, t=100, area=400.0)])
    assert tr.state.anchor == (50.0, 60.0) and tr.state.anchor_area_px2 == pytest.approx(400.0)
    tr.step(False, (0.0, 0.0), 100, [_hit(50.0, 60.0, t=100), MISS])
    assert tr.state.anchor is None
    tr.step(False, (0.0, 0.0), 200, [_hit(50.0, 60.0, t=200)])
    assert tr.step(False, (0.0, 0.0), 1200).source == SOURCE_ANCHOR  # age 1000: kept
    assert tr.step(False, (0.0, 0.0), 1201).source == SOURCE_NONE  # too old: dropped
    assert tr.state.anchor is None


def test_no_request_while_anchored_and_suspicion_frozen_when_configured():
    cfg = FusionConfig(suspicion_threshold=1, suspicion_with_anchor=False)
    tr = FusionTracker(cfg)
    tr.step(True, (10.0, 10.0), 0, [_hit(10.0, 10.0)])
    outs = [tr.step(True, (10.0, 10.0), i) for i in range(1, 5)]
    assert all(o.suspicion == 0 and not o.request_cnn for o in outs)


def test_step_is_pure_and_tracker_pickles():
    cfg = FusionConfig()
    s0 = FusionState()
    a = fusion_step(s0, True, (1.0, 2.0), 0, cfg)
    b = fusion_step(s0, True, (1.0, 2.0), 0, cfg)
    assert repr(a) == repr(b) and s0 == FusionState()
    tr = FusionTracker(cfg)
    tr.step(True, (1.0, 2.0), 0)
    clone = pickle.loads(pickle.dumps(tr))
    assert clone.state == tr.state and clone.config == cfg
    tr.reset()
    assert tr.state == FusionState()


@pytest.mark.parametrize("kwargs, match", [
    ({"snn_radius_px": 0.0}, "snn_radius_px"),
    ({"anchor_radius_px": float("nan")}, "anchor_radius_px"),
    ({"suspicion_threshold": -1}, "suspicion_threshold"),
    ({"suspicion_threshold": 6, "suspicion_max": 6}, "suspicion_max"),
    ({"consistent_output": "cnn"}, "consistent_output"),
    ({"inconsistent_output": "snn"}, "inconsistent_output"),
    ({"anchor_max_age_us": 0}, "anchor_max_age_us"),
    ({"trust_window": 33}, "trust_window"),
    ({"trust_window": -1}, "trust_window"),
    ({"trust_window": 2.5}, "trust_window"),
    ({"trust_window": 3, "trust_min_agreements": 4}, "trust_min_agreements"),
    ({"trust_min_agreements": 1}, "trust_min_agreements"),  # no window
])
def test_config_rejects_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FusionConfig(**kwargs)


def test_config_and_step_refuse_non_numbers():
    for kwargs in ({"suspicion_threshold": math.nan}, {"suspicion_threshold": math.inf},
                   {"snn_radius_px": "5"}, {"suspicion_max": math.inf},
                   {"anchor_max_age_us": "10"}):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            FusionConfig(**kwargs)
    with pytest.raises(ValueError, match="non-finite position"):
        FusionTracker().step(True, (math.nan, 3.0), 0)
    assert not FusionTracker().step(False, (math.nan, math.nan), 0).found  # not found: ignored


def _random_run(config: FusionConfig, seed: int, n: int = 400) -> list:
    """Fused outputs of a seeded random run: an SNN right or far off, CNN hits and misses."""
    import numpy as np

    rng = np.random.default_rng(seed)
    tr, outs = FusionTracker(config), []
    target = np.array([160.0, 120.0])
    for k in range(n):
        target = np.clip(target + rng.normal(0, 3, 2), 0, [319, 239])
        right = rng.random() < 0.3
        snn = target + rng.normal(0, 4, 2) if right else rng.uniform([0, 0], [320, 240])
        cnn = []
        if k % 20 == 0:
            cnn = [_hit(*target, t=k) if rng.random() < 0.9 else CnnResult(k, k, False)]
        outs.append(tr.step(bool(rng.random() < 0.9), (float(snn[0]), float(snn[1])), k, cnn))
    return outs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_trust_check_that_always_trusts_is_algorithm_2(seed):
    off = _random_run(FusionConfig(snn_radius_px=40.0, anchor_radius_px=40.0), seed)
    always = _random_run(FusionConfig(snn_radius_px=40.0, anchor_radius_px=40.0,
                                      trust_window=5, trust_min_agreements=0), seed)
    assert [repr(o[:7]) for o in off] == [repr(o[:7]) for o in always]
    assert all(o.snn_trusted for o in off + always)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_untrusted_snn_is_never_the_output(seed):
    cfg = FusionConfig(snn_radius_px=40.0, anchor_radius_px=40.0, trust_window=4,
                       trust_min_agreements=3)
    outs = _random_run(cfg, seed)
    assert any(not o.snn_trusted for o in outs) and any(o.snn_trusted for o in outs)
    assert all(o.source != SOURCE_SNN for o in outs if not o.snn_trusted)
    # and the SNN is the output less often than without the check
    cfg_off = FusionConfig(snn_radius_px=40.0, anchor_radius_px=40.0)
    off = _random_run(cfg_off, seed)
    assert sum(o.source == SOURCE_SNN for o in outs) < sum(o.source == SOURCE_SNN for o in off)


def test_trust_counts_only_fresh_detections():
    cfg = FusionConfig(anchor_radius_px=10.0, trust_window=3, trust_min_agreements=3)
    s = FusionState()
    s, out = fusion_step(s, True, (0.0, 0.0), 1, cfg, (_hit(50.0, 50.0),))
    assert (s.trust_checks, s.trust_agreements) == (1, 0) and not out.snn_trusted
    s, out = fusion_step(s, True, (50.0, 50.0), 2, cfg)  # no CNN result: no check
    assert (s.trust_checks, s.trust_agreements) == (1, 0) and out.source == SOURCE_ANCHOR
    s, out = fusion_step(s, True, (50.0, 50.0), 3, cfg, (MISS,))  # a miss is no check
    assert (s.trust_checks, s.trust_agreements) == (1, 0) and not out.found
    s, out = fusion_step(s, True, (50.0, 50.0), 4, cfg, (MISS, _hit(51.0, 50.0)))
    assert (s.trust_checks, s.trust_agreements) == (2, 0b01)
    s, out = fusion_step(s, True, (51.0, 50.0), 5, cfg, (_hit(51.0, 51.0), _hit(90.0, 90.0)))
    assert (s.trust_checks, s.trust_agreements) == (3, 0b010)  # one check: the latest result
    s, _ = fusion_step(s, True, (90.0, 90.0), 6, cfg, (_hit(90.0, 91.0),))
    s, out = fusion_step(s, True, (90.0, 90.0), 7, cfg, (_hit(90.0, 91.0),))
    assert (s.trust_checks, s.trust_agreements) == (3, 0b011) and not out.snn_trusted
    s, out = fusion_step(s, True, (90.0, 90.0), 8, cfg, (_hit(90.0, 91.0),))
    assert (s.trust_checks, s.trust_agreements) == (3, 0b111) and out.snn_trusted
    assert out.source == SOURCE_SNN


def test_unchecked_trust_setting_decides_the_cold_start():
    """With ``trust_unchecked=False`` the SNN is not the output until the CNN confirmed it."""
    base = dict(snn_radius_px=10.0, anchor_radius_px=10.0, suspicion_threshold=1,
                trust_window=2, trust_min_agreements=1)
    walk = [(True, (100.0 + k, 50.0), k) for k in range(4)]
    for unchecked, sources in ((True, [SOURCE_NONE, SOURCE_NONE, SOURCE_SNN, SOURCE_SNN]),
                               (False, [SOURCE_NONE] * 4)):
        tr = FusionTracker(FusionConfig(**base, trust_unchecked=unchecked))
        assert [tr.step(*w).source for w in walk] == sources
    tr = FusionTracker(FusionConfig(**base, trust_unchecked=False))
    for w in walk:
        tr.step(*w)
    out = tr.step(True, (104.0, 50.0), 4, (_hit(105.0, 50.0),))  # the CNN agrees once
    assert out.snn_trusted and out.source == SOURCE_SNN
    tr.step(True, (105.0, 50.0), 5, (MISS,))  # the anchor goes; trust stays (1 of 1)
    assert tr.step(True, (106.0, 50.0), 6).source == SOURCE_SNN
