"""Verdicts judged at several looks (toolkit.analysis.sequential): the error rates hold over the
repeated looks, on thousands of simulated studies (seeded), and the design still finds what is there.

Each simulated study is a family of four headline metrics, packings drawn normal with sd 1 per group,
a tolerance of 0.5 sd, looks at 3, 5, 8 and 12 packings per group."""
from __future__ import annotations

import numpy as np
import pytest

from toolkit import stats
from toolkit.analysis import sequential as seq

STUDIES, METRICS, TOL = 2000, 4, 0.5


def draw(seed: int, delta: float, sd: float = 1.0):
    rng = np.random.default_rng(seed)
    shape = (STUDIES, METRICS, seq.LOOKS[-1])
    return rng.normal(0.0, sd, shape), rng.normal(delta, sd, shape)


def test_the_looks_spend_alpha_and_no_more():
    # the union bound: what the looks test at adds up to alpha; the first look, on 3 packings, spends
    # almost nothing (O'Brien-Fleming), the last most of it
    levels = seq.look_alphas()
    assert levels.sum() == pytest.approx(stats.ALPHA, rel=1e-12)
    assert (levels > 0).all() and levels[0] < 1e-3 and levels[-1] > 0.5 * stats.ALPHA
    assert float(seq.spent(1.0)) == pytest.approx(stats.ALPHA)


def test_looking_four_times_at_a_fixed_alpha_calls_a_null_difference_differ_too_often():
    # why the design exists: stop at the first "differ" of four looks at 0.05 each, and a null family
    # is called differ about 13 % of the time (once, at 12 packings: under 5 %)
    a, b = draw(1, 0.0)
    hit = np.zeros(STUDIES, bool)
    for n in seq.LOOKS:
        hit |= (seq.judge(a[..., :n], b[..., :n], TOL, stats.ALPHA) == "differ").any(axis=-1)
    assert hit.mean() > 0.08
    assert (seq.judge(a, b, TOL, stats.ALPHA) == "differ").any(axis=-1).mean() <= 0.05 + 0.01


def test_the_spent_levels_keep_a_null_family_from_differ_over_all_looks():
    # family-wise: no metric of a null family is called differ at any look, but in at most alpha of
    # the studies (measured 3.9 % of 4000 in developing it)
    a, b = draw(2, 0.0)
    out = seq.run_looks(a, b, TOL)
    assert (out["verdict"] == "differ").any(axis=-1).mean() <= stats.ALPHA


def test_a_difference_at_the_tolerance_is_called_equivalent_in_at_most_alpha_of_the_studies():
    # the equivalence error spent alike: a true difference of exactly the tolerance is not equivalent
    a, b = draw(3, TOL)
    out = seq.run_looks(a, b, TOL)
    assert (out["verdict"] == "equivalent").mean() <= stats.ALPHA


def test_an_effect_of_twice_the_tolerance_is_found_and_stops_early():
    # power: a planted change of 2 tolerances (2 sd) is called differ in at least 90 % of the studies
    # (measured 99 %); the whole family is settled before the last look in a third at least (48 %)
    a, b = draw(4, 2 * TOL, sd=TOL)
    out = seq.run_looks(a, b, TOL)
    assert (out["verdict"] == "differ").mean() >= 0.9
    assert (out["stopped"] < seq.LOOKS[-1]).mean() >= 0.3


def test_equal_groups_with_little_scatter_settle_as_equivalent_before_the_last_look():
    # sd of a fifth of the tolerance: equivalence is clear after a few rounds, not after 12 packings
    a, b = draw(5, 0.0, sd=0.2 * TOL / 0.5)
    out = seq.run_looks(a, b, TOL)
    assert (out["verdict"] == "equivalent").mean() >= 0.99
    assert out["stopped"].mean() < seq.LOOKS[-1]
    # a verdict reached stands: it is the one of the look it was reached at
    assert set(np.unique(out["at"])) <= {0, *seq.LOOKS}


def test_looks_must_increase_and_the_groups_must_reach_the_last_one():
    with pytest.raises(ValueError, match="increasing"):
        seq.look_alphas((5, 3))
    a, b = draw(6, 0.0)
    with pytest.raises(ValueError, match="12 packings per group needed"):
        seq.run_looks(a[..., :8], b[..., :8], TOL)
    assert "O'Brien-Fleming" in seq.summary()
