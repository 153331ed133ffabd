"""The ablation's report on hand-made rows: the paired differences from ``none`` and their sign
test against closed forms, and the tables that carry them."""

from __future__ import annotations

from math import comb

import pytest

from autoloop.apps.ablation_report import paired_against, results_markdown, summarize


def _row(arm, seed, ate, rotation=None, translation=None):
    return {"arm": arm, "seed": seed, "ate": ate, "loop_rotation_deg": rotation, "loop_translation_rel": translation,
            "seconds": 60.0}


def _sign_p(lower: int, n: int) -> float:
    """P(at least ``lower`` of ``n`` fair coin flips come up 'lower')."""
    return sum(comb(n, k) for k in range(lower, n + 1)) / 2**n


ROWS = [
    # none: the baseline of every seed
    _row("none", 0, 0.50, 3.0, 0.30), _row("none", 1, 0.40, 2.0, 0.20), _row("none", 2, 0.60, 1.0, 0.25),
    _row("none", 3, 0.45, 2.5, 0.35),
    # ddpg lower on seeds 0, 1 and 3, higher on seed 2; rotation tied on seed 1
    _row("ddpg", 0, 0.40, 2.0, 0.20), _row("ddpg", 1, 0.35, 2.0, 0.25), _row("ddpg", 2, 0.65, 1.5, 0.20),
    _row("ddpg", 3, 0.30, 2.0, 0.30),
    # cosine ran seeds 1 and 3 only, with no revisit scores
    _row("cosine", 1, 0.50), _row("cosine", 3, 0.40),
]


def test_paired_differences_and_sign_test():
    paired = paired_against(ROWS, ["ddpg", "none", "cosine"])
    assert set(paired) == {"ddpg", "cosine"}  # the baseline is not paired with itself
    ate = paired["ddpg"]["ate"]
    assert ate["seeds"] == [0, 1, 2, 3]
    assert ate["differences"] == pytest.approx([-0.10, -0.05, 0.05, -0.15])
    assert ate["median"] == pytest.approx(-0.075) and ate["min"] == pytest.approx(-0.15)
    assert ate["max"] == pytest.approx(0.05)
    assert (ate["lower"], ate["n"]) == (3, 4) and ate["sign_p"] == pytest.approx(_sign_p(3, 4))  # 5/16
    rotation = paired["ddpg"]["loop_rotation_deg"]  # the tie on seed 1 counts for neither side
    assert rotation["differences"] == pytest.approx([-1.0, 0.0, 0.5, -0.5])
    assert (rotation["lower"], rotation["n"]) == (2, 3) and rotation["sign_p"] == pytest.approx(_sign_p(2, 3))
    cosine = paired["cosine"]
    assert cosine["ate"]["seeds"] == [1, 3] and cosine["ate"]["differences"] == pytest.approx([0.10, -0.05])
    assert cosine["ate"]["sign_p"] == pytest.approx(_sign_p(1, 2))
    assert cosine["loop_rotation_deg"] is None  # no seed where both have the score


def test_every_seed_lower_reaches_the_smallest_p_the_seed_count_allows():
    rows = [_row("none", s, 1.0) for s in range(5)] + [_row("ddpg", s, 0.5) for s in range(5)]
    assert paired_against(rows, ["ddpg", "none"])["ddpg"]["ate"]["sign_p"] == pytest.approx(0.5**5)


def test_results_markdown_carries_the_paired_table():
    arms = ["ddpg", "none", "cosine"]
    text = results_markdown(summarize(ROWS, arms), "From test rows.", 120.0, rows=ROWS,
                            paired=paired_against(ROWS, arms))
    assert "## Paired with `none`" in text and "From test rows." in text
    ddpg = next(line for line in text.splitlines() if line.startswith("| ddpg |") and "lower in" in line)
    assert "-0.075 [-0.15, +0.05]; lower in 3/4, p = 0.31" in ddpg
    assert "With 4 seeds the smallest possible p is 0.0625." in text
    assert "summed over the 10 runs" in text
    assert "## Paired" not in results_markdown(summarize(ROWS, arms), "x", 1.0, rows=ROWS)
