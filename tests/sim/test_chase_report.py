"""spikefuse.sim.chase_report: the run-by-run comparison of chases, hand-computed."""

from __future__ import annotations

import pytest

from spikefuse.sim.chase_report import paired_in_view, sign_test_p


def test_sign_test_hand_computed():
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(3, 0) == pytest.approx(2 / 8)
    assert sign_test_p(0, 3) == pytest.approx(2 / 8)
    assert sign_test_p(1, 2) == 1.0  # (1 + 3) / 8, doubled, capped
    assert sign_test_p(4, 0) == pytest.approx(2 / 16)
    assert sign_test_p(9, 1) == pytest.approx(2 * (1 + 10) / 1024)
    with pytest.raises(ValueError, match="≥ 0"):
        sign_test_p(-1, 2)


def _row(world, trajectory, seed, in_view, mode="fused"):
    return {"world": world, "trajectory": trajectory, "seed": seed, "mode": mode,
            "in_view": in_view}


def test_paired_in_view_pairs_by_path_and_counts():
    base = [_row("sparse", "zigzag", 0, 1.0), _row("sparse", "zigzag", 1, 0.9),
            _row("sparse", "escape", 0, 0.5), _row("dense", "zigzag", 0, 0.2),
            _row("dense", "escape", 7, 1.0)]  # no partner: left out
    # read back from a CSV the seeds are text and the fractions strings: still paired
    other = [_row("sparse", "zigzag", "0", "1.0"), _row("sparse", "zigzag", "1", "0.95"),
             _row("sparse", "escape", "0", "0.25"), _row("dense", "zigzag", "0", "1.0")]
    table = paired_in_view(base, other)
    assert [t["world"] for t in table] == ["dense", "sparse"]
    dense, sparse = table
    assert (dense["pairs"], dense["longer"], dense["shorter"], dense["equal"]) == (1, 1, 0, 0)
    assert dense["mean_difference"] == pytest.approx(0.8)
    assert dense["sign_test_p"] == 1.0
    assert (sparse["pairs"], sparse["longer"], sparse["shorter"], sparse["equal"]) == (3, 1, 1, 1)
    assert sparse["mean_difference"] == pytest.approx((0.0 + 0.05 - 0.25) / 3)
    assert sparse["sign_test_p"] == 1.0
    # swapping the sides mirrors the counts and the difference
    back = paired_in_view(other, base)[1]
    assert (back["longer"], back["shorter"]) == (1, 1)
    assert back["mean_difference"] == pytest.approx(-sparse["mean_difference"])


def test_paired_in_view_refuses_two_modes_on_one_side():
    rows = [_row("sparse", "zigzag", 0, 1.0, "cnn"), _row("sparse", "zigzag", 0, 0.5)]
    with pytest.raises(ValueError, match="twice"):
        paired_in_view(rows, rows[:1])
    assert paired_in_view(rows[:1], []) == []

