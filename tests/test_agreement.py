"""A validation's columns against the published law (toolkit.analysis.agreement): each column's runout
agrees with the law within a tolerance, differs from it, or is open; in rounds, the error rates hold
over the looks, on thousands of simulated studies (seeded), and the design still finds what is there.

Each simulated study is a family of four columns, each packing's relative misfit drawn normal with
sd 1, a tolerance of 0.5 sd, looks at 3, 5, 8 and 12 packings per column."""
from __future__ import annotations

import numpy as np
import pytest

from toolkit import stats
from toolkit.analysis import agreement as ag
from toolkit.analysis import sequential as seq
from toolkit.analysis.laws import experiment_runout

STUDIES, COLUMNS, TOL = 2000, 4, 0.5
DESIGN = seq.design(12)


def draw(seed: int, delta: float, sd: float = 1.0):
    return np.random.default_rng(seed).normal(delta, sd, (STUDIES, COLUMNS, DESIGN.max))


def test_a_runs_misfit_is_its_runout_over_the_law_at_its_own_settled_aspect_ratio():
    # the law is read at each packing's settled a, not the column's nominal one
    runs = [{"aspect": 1.0, "runout": 1.8}, {"aspect": 4.0, "runout": float(experiment_runout(4.0))},
            {"aspect": 2.0, "runout": None}, {"aspect": None, "runout": 1.0}]
    assert ag.misfits(runs) == pytest.approx([1.8 / 1.2 - 1.0, 0.0])
    assert ag.misfits([{"aspect": 1.0, "height": 0.5}], "height") == pytest.approx([-0.5])


def test_a_column_far_from_the_law_differs_one_on_it_agrees_one_in_between_stays_open():
    # the verdict reads the mean misfit's interval against the tolerance
    rng = np.random.default_rng(0)
    far, on = 0.5 + 0.01 * rng.standard_normal(8), 0.01 * rng.standard_normal(8)
    between = 0.15 + 0.1 * np.array([-1.5, -1.0, -0.5, 0.0, 0.0, 0.5, 1.0, 1.5])   # an interval over +0.2
    got = ag.judge([far, on, between], 0.2, 0.05)
    assert list(got["verdict"]) == ["differ", "equivalent", "inconclusive"]
    assert got["low"][0] > 0.2 and -0.2 < got["low"][1] < got["high"][1] < 0.2


def test_a_column_of_one_packing_is_open_and_out_of_holms_count():
    # one packing has no scatter to judge by; it must not make the other columns' test stricter
    x = 0.5 + 0.05 * np.random.default_rng(1).standard_normal(5)
    alone = ag.judge([x], 0.2, 0.05)
    beside = ag.judge([x, np.array([3.0])], 0.2, 0.05)
    assert beside["verdict"][1] == "inconclusive" and np.isnan(beside["p_holm"][1])
    assert beside["p_holm"][0] == pytest.approx(alone["p_holm"][0])
    # nor has a column of identical values (no standard error), however far from the law
    assert ag.judge([np.full(5, 0.9)], 0.2, 0.05)["verdict"][0] == "inconclusive"


def test_the_secondary_measures_never_dilute_the_headline():
    # Holm within a family: the headline's adjusted p is the one it has alone
    rng = np.random.default_rng(2)
    cols = [(f"a={a}", a, [{"aspect": a, "runout": float(experiment_runout(a)) * (1.3 + 0.1 * rng.standard_normal()),
                            "runout_q95": 1.0, "runout_q99": 2.0, "height": 0.5} for _ in range(5)], 5)
            for a in (1.0, 4.0)]
    rows = ag.judge_columns(cols, 0.2, 0.05, 5)
    head = [r for r in rows if r["family"] == "headline"]
    alone = ag.judge([ag.misfits(c[2]) for c in cols], 0.2, 0.05)
    assert [r["p_holm"] for r in head] == pytest.approx(list(alone["p_holm"]))
    assert {r["measure"] for r in rows if r["family"] == "secondary"} == {"runout_q95", "runout_q99", "height"}


def test_a_column_with_a_run_not_measured_is_held_open_whatever_the_others_say():
    # the run left out (not at rest at run.duration, say) may be the one that ran farthest
    far = [{"aspect": 1.0, "runout": 1.2 * (2.0 + 0.01 * k)} for k in range(5)]
    (whole,) = [r for r in ag.judge_columns([("a=1", 1.0, far, 5)], 0.2, 0.05, 5) if r["family"] == "headline"]
    (short,) = [r for r in ag.judge_columns([("a=1", 1.0, far, 6)], 0.2, 0.05, 6) if r["family"] == "headline"]
    assert whole["verdict"] == "differ" and short["verdict"] == "inconclusive" and short["unmeasured"] == 1
    assert "not measured" in ag.why_open(short)


def test_a_verdict_once_reached_stands_with_the_statistics_of_its_look():
    look = lambda v, n, est: [{"label": "a=1", "measure": "runout", "verdict": v, "n": n, "look": n,  # noqa: E731
                               "estimate": est}]
    held = ag.held_rows([look("inconclusive", 3, 0.1), look("differ", 5, 0.4), look("inconclusive", 5, 0.3)])
    assert held[0]["verdict"] == "differ" and held[0]["at"] == 5 and held[0]["estimate"] == 0.4
    # a secondary verdict reached at a later look, on a column that settled before it, is at the packings
    # the column had, not the look's
    late = [dict(look("inconclusive", 5, 0.1)[0], packings=5), dict(look("differ", 8, 0.4)[0], packings=5)]
    assert ag.held_rows([late[:1], late[1:]])[0]["at"] == 5
    assert ag.open_columns(ag.held_rows([look("inconclusive", 3, 0.1)])) == ["a=1"]


def test_the_spent_levels_keep_a_column_on_the_law_from_differing_over_all_looks():
    # family-wise: no column of a model exactly on the law is called differs at any look, but in at
    # most alpha of the studies
    out = ag.run_looks(draw(1, 0.0), TOL, DESIGN)
    assert (out["verdict"] == "differ").any(axis=-1).mean() <= stats.ALPHA


def test_a_misfit_at_the_tolerance_is_called_agreeing_in_at_most_alpha_of_the_columns():
    # the equivalence error spent alike: a model exactly at the tolerance does not agree
    out = ag.run_looks(draw(2, TOL), TOL, DESIGN)
    assert (out["verdict"] == "equivalent").mean() <= stats.ALPHA


def test_a_misfit_at_the_tolerance_is_called_differing_in_at_most_alpha_of_the_studies():
    # "differs" tests a misfit beyond the tolerance, not merely a nonzero one: a model at the edge of
    # the tolerance is called differing in at most alpha of the studies, family-wise (measured 3.9 %)
    out = ag.run_looks(draw(5, TOL, sd=TOL), TOL, DESIGN)
    assert (out["verdict"] == "differ").any(axis=-1).mean() <= stats.ALPHA


def test_a_misfit_of_twice_the_tolerance_is_found_and_the_columns_stop_early():
    # power: 2 tolerances (2 sd) off the law is called differs in at least 85 % of the columns (measured
    # 87 %), and a column that settles runs no more packings: the mean cost is below the design's
    # maximum (measured 10.5 of 12)
    out = ag.run_looks(draw(3, 2 * TOL, sd=TOL), TOL, DESIGN)
    assert (out["verdict"] == "differ").mean() >= 0.85
    assert out["packings"].mean() < 0.9 * DESIGN.max
    assert set(np.unique(out["at"])) <= {0, *DESIGN.looks}


def test_a_model_close_to_the_law_is_called_agreeing_before_the_last_look():
    # sd of a fifth of the tolerance: agreement is clear after a few rounds
    out = ag.run_looks(draw(4, 0.0, sd=0.2 * TOL / 0.5), TOL, DESIGN)
    assert (out["verdict"] == "equivalent").mean() >= 0.99
    assert out["packings"].mean() < DESIGN.max
