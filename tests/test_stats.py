"""The statistics of a verdict, checked against scipy's own tests and, on synthetic draws (thousands
at once), against what theory says the false-differ rate and the power are."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as st

from toolkit import stats as S

DRAWS = 20000


def rng(seed=0):
    return np.random.default_rng(seed)


# --- against scipy ------------------------------------------------------------------------------

@pytest.mark.parametrize("na, nb, sa, sb", [(3, 3, 1.0, 1.0), (5, 8, 0.5, 2.0), (10, 4, 3.0, 0.2)])
def test_welch_difference_is_scipys_unequal_variance_t_test(na, nb, sa, sb):
    # mean(b) - mean(a), its Welch-Satterthwaite degrees of freedom, p and 95 % interval as scipy has them
    g = rng(na * nb)
    a, b = g.normal(1.0, sa, na), g.normal(1.7, sb, nb)
    d = S.difference(a, b)
    ref = st.ttest_ind(b, a, equal_var=False)
    ci = ref.confidence_interval(0.95)
    assert d["estimate"] == pytest.approx(b.mean() - a.mean())
    assert d["p"] == pytest.approx(ref.pvalue, rel=1e-10)
    assert d["df"] == pytest.approx(ref.df, rel=1e-10)
    assert (d["low"], d["high"]) == pytest.approx((ci.low, ci.high), rel=1e-10)


def test_paired_difference_is_scipys_related_samples_t_test():
    # the same packings in both groups: the t of the run-by-run differences
    g = rng(3)
    a = g.normal(0.0, 1.0, 7)
    b = a + g.normal(0.4, 0.3, 7)
    d = S.difference(a, b, paired=True)
    ref = st.ttest_rel(b, a)
    ci = ref.confidence_interval(0.95)
    assert d["p"] == pytest.approx(ref.pvalue, rel=1e-10)
    assert d["df"] == 6
    assert (d["low"], d["high"]) == pytest.approx((ci.low, ci.high), rel=1e-10)


@pytest.mark.parametrize("paired", [False, True])
def test_tost_one_sided_p_values_are_scipys_shifted_one_sided_tests(paired):
    # H0: diff <= -tol is the one-sided test of b + tol against a; H0: diff >= tol of b - tol
    g = rng(4)
    a = g.normal(0.0, 1.0, 9)
    b = a * 0.5 + g.normal(0.2, 0.8, 9)
    tol = 0.9
    d = S.difference(a, b, paired=paired)
    e = S.tost(d["estimate"], d["se"], d["df"], tol)
    test = (lambda x, y, alt: st.ttest_rel(x, y, alternative=alt)) if paired else \
        (lambda x, y, alt: st.ttest_ind(x, y, equal_var=False, alternative=alt))
    assert e["p_lower"] == pytest.approx(test(b + tol, a, "greater").pvalue, rel=1e-10)
    assert e["p_upper"] == pytest.approx(test(b - tol, a, "less").pvalue, rel=1e-10)
    assert e["p"] == max(e["p_lower"], e["p_upper"])


def test_tost_rejects_exactly_when_its_90_percent_interval_lies_inside_the_tolerance():
    # the duality that lets the report show an interval instead of two p-values
    g = rng(5)
    a, b = g.normal(0, 1, (2000, 6)), g.normal(0.3, 1, (2000, 6))
    d = S.difference(a, b)
    e = S.tost(d["estimate"], d["se"], d["df"], 1.0)
    inside = (e["low"] > -1.0) & (e["high"] < 1.0)
    assert np.array_equal(e["p"] < 0.05, inside)
    assert 0.05 < inside.mean() < 0.95   # both outcomes occur: the check is not empty


def test_holm_adjustment_by_hand():
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1, then made monotone; NaN is not counted
    adj = S.holm([0.01, 0.04, np.nan, 0.03, 0.005])
    assert adj[[4, 0, 3, 1]] == pytest.approx([0.02, 0.03, 0.06, 0.06])
    assert np.isnan(adj[2])
    assert S.holm([0.3, 0.04]) == pytest.approx([0.3, 0.08])
    assert S.holm([0.9, 0.8]) == pytest.approx([1.0, 1.0])


def test_no_scatter_at_all_gives_an_exact_answer():
    # two deterministic groups: equal means are equivalent, unequal ones differ beyond any tolerance
    d = S.difference([1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
    e = S.tost(d["estimate"], d["se"], d["df"], 0.1)
    assert d["p"] == 1.0 and e["p"] == 0.0
    d = S.difference([1.0, 1.0], [2.0, 2.0])
    assert d["p"] == 0.0 and S.verdict(d["p"], d["estimate"], 0.1, 1.0) == "differ"


# --- power on synthetic draws --------------------------------------------------------------------

def _verdicts(a, b, tol, paired=False):
    d = S.difference(a, b, paired=paired)
    e = S.tost(d["estimate"], d["se"], d["df"], tol)
    return S.verdict(d["p"], d["estimate"], tol, e["p"])


@pytest.mark.parametrize("n, paired", [(8, False), (12, False), (5, True), (10, True)])
def test_false_differ_rate_is_the_nominal_level(n, paired):
    # no true difference, no tolerance: "differ" comes up in alpha = 5 % of the draws (4 binomial sd)
    g = rng(10 + n)
    a = g.normal(0.0, 1.0, (DRAWS, n))
    b = (a + g.normal(0.0, 1.0, (DRAWS, n))) if paired else g.normal(0.0, 1.0, (DRAWS, n))
    rate = np.mean(_verdicts(a, b, 0.0, paired) == "differ")
    assert abs(rate - 0.05) < 4 * np.sqrt(0.05 * 0.95 / DRAWS)


@pytest.mark.parametrize("n, low", [(3, 0.025), (5, 0.035)])
def test_with_few_runs_welch_errs_on_the_safe_side(n, low):
    # with 3-5 runs per group Welch's degrees of freedom are underestimated: fewer false alarms than
    # alpha (3.4 % at n = 3, 4.2 % at n = 5, measured), never more
    g = rng(20 + n)
    a, b = g.normal(0.0, 1.0, (DRAWS, n)), g.normal(0.0, 1.0, (DRAWS, n))
    rate = np.mean(_verdicts(a, b, 0.0) == "differ")
    assert low < rate < 0.05


def test_a_tolerance_only_lowers_the_false_differ_rate():
    # differ also needs the difference beyond the tolerance, so a tolerance can only remove false alarms
    g = rng(11)
    a, b = g.normal(0, 1, (DRAWS, 5)), g.normal(0, 1, (DRAWS, 5))
    assert np.mean(_verdicts(a, b, 2.0) == "differ") < np.mean(_verdicts(a, b, 0.0) == "differ") <= 0.05


@pytest.mark.parametrize("effect, n", [(1.0, 8), (0.8, 12), (1.5, 10)])
def test_power_to_find_a_true_difference_is_what_theory_says(effect, n):
    # equal variances: Welch's test has the power of the pooled t, the noncentral t at 2n - 2 dof
    g = rng(int(10 * effect) + n)
    a, b = g.normal(0.0, 1.0, (DRAWS, n)), g.normal(effect, 1.0, (DRAWS, n))
    rate = np.mean(_verdicts(a, b, 0.0) == "differ")
    assert rate == pytest.approx(S.power_differ(effect, 1.0, n), abs=0.015)


def test_with_few_runs_welch_has_a_little_less_power_than_the_pooled_t():
    # the price of not assuming equal variances: at 4 runs per group and a 2 sd effect, about 5 % less
    g = rng(24)
    a, b = g.normal(0.0, 1.0, (DRAWS, 4)), g.normal(2.0, 1.0, (DRAWS, 4))
    rate = np.mean(_verdicts(a, b, 0.0) == "differ")
    theory = S.power_differ(2.0, 1.0, 4)
    assert theory - 0.08 < rate < theory


def test_paired_power_is_what_theory_says_and_beats_welch_on_correlated_runs():
    # runs from the same packings share most of their scatter: the paired test removes it
    g = rng(21)
    n, effect = 6, 0.5
    common = g.normal(0.0, 1.0, (DRAWS, n))
    a = common + g.normal(0.0, 0.3, (DRAWS, n))
    b = common + effect + g.normal(0.0, 0.3, (DRAWS, n))
    rate = np.mean(_verdicts(a, b, 0.0, paired=True) == "differ")
    theory = S.power_differ(effect, None, n, paired=True, sd_d=0.3 * np.sqrt(2.0))
    assert rate == pytest.approx(theory, abs=0.02)
    assert np.mean(_verdicts(a, b, 0.0) == "differ") < 0.2 < rate


def test_equivalence_is_claimed_at_most_alpha_of_the_time_at_the_tolerance():
    # a true difference exactly at the tolerance is not equivalent: TOST says so wrongly <= 5 %
    # (with many runs the far bound no longer matters and the rate is alpha itself; with few, below it)
    g = rng(31)
    for n, low in ((50, 0.04), (10, 0.01)):
        a, b = g.normal(0.0, 1.0, (DRAWS, n)), g.normal(0.8, 1.0, (DRAWS, n))
        rate = np.mean(_verdicts(a, b, 0.8) == "equivalent")
        assert low < rate <= 0.05 + 4 * np.sqrt(0.05 * 0.95 / DRAWS), n


def test_holm_keeps_the_chance_of_any_false_differ_among_many_metrics_at_alpha():
    # ten metrics judged at once with no true difference: "differ" on any of them in <= 5 % of pairs
    g = rng(41)
    m, n = 10, 5
    a, b = g.normal(0, 1, (DRAWS, m, n)), g.normal(0, 1, (DRAWS, m, n))
    d = S.difference(a, b)
    raw = d["p"] < 0.05
    adj = S.holm(d["p"]) < 0.05
    assert np.mean(raw.any(axis=1)) > 0.3                          # unadjusted: a false alarm most days
    assert np.mean(adj.any(axis=1)) <= 0.05 + 4 * np.sqrt(0.05 * 0.95 / DRAWS)


@pytest.mark.parametrize("d, tol, paired", [(0.0, 0.6, False), (0.3, 0.8, False), (1.2, 0.3, False),
                                            (0.1, 0.5, True)])
def test_packings_needed_settles_the_verdict_about_four_times_in_five(d, tol, paired):
    # at the n it names, the verdict it heads for (equivalent or differ) comes out with about 80 % power
    g = rng(51)
    n = S.packings_needed(d, tol, 1.0, 1.0, paired=paired, sd_d=0.7 if paired else None)
    assert n is not None and n >= 2
    k = 4000
    if paired:
        common = g.normal(0, 1, (k, n))
        a, b = common + g.normal(0, 0.7 / np.sqrt(2), (k, n)), common + d + g.normal(0, 0.7 / np.sqrt(2), (k, n))
    else:
        a, b = g.normal(0, 1, (k, n)), g.normal(d, 1, (k, n))
    target = "equivalent" if d < tol else "differ"
    rate = np.mean(_verdicts(a, b, tol, paired) == target)
    assert rate == pytest.approx(S.POWER, abs=0.07)


def test_packings_needed_gives_up_at_the_tolerance():
    # a difference that sits on the tolerance is never settled by more packings
    assert S.packings_needed(0.5, 0.5, 1.0, 1.0) is None


# --- clusters -------------------------------------------------------------------------------------

def test_two_clusters_are_flagged_and_named():
    # the case grown to six packings: three deposits at a bench, three in the basin below
    c = S.clusters([0.327, 0.186, 0.328, 0.187, 0.329, 0.185], tol=0.01)
    assert c["split"] and c["clusters"] == [[0.185, 0.186, 0.187], [0.327, 0.328, 0.329]]
    assert "two clusters (3 runs up to 0.187, 3 from 0.327)" in c["note"]


def test_one_packing_far_from_the_rest_is_a_cluster_of_its_own():
    c = S.clusters([0.186, 0.187, 0.185, 0.188, 0.327])
    assert c["split"] and c["clusters"][1] == [0.327]


def test_below_five_runs_the_cluster_rule_says_too_few_to_check():
    c = S.clusters([0.327, 0.186, 0.328])
    assert not c["checked"] and not c["split"] and "too few to check" in c["note"]


def test_clusters_closer_than_the_tolerance_are_not_flagged():
    # a gap that no verdict could see is no reason to withhold one
    assert S.clusters([1.0, 1.0, 1.0, 1.001, 1.001], tol=0.01)["split"] is False
    assert S.clusters([1.0, 1.0, 1.0, 1.001, 1.001], tol=0.0)["split"] is True


def test_normal_scatter_is_rarely_flagged_and_separate_clusters_usually_are():
    # the rates the docstring states: <= 1 % of normal groups of 10; >= 90 % of two clusters 12 sd apart
    g = rng(61)
    null = np.mean([S.clusters(g.normal(size=10))["split"] for _ in range(1000)])
    split = np.mean([S.clusters(np.r_[g.normal(size=5), 12.0 + g.normal(size=5)])["split"] for _ in range(500)])
    assert null <= 0.01 and split >= 0.9


def test_a_flagged_group_is_never_called_differ():
    assert S.verdict(1e-9, 5.0, 0.1, 1.0, flagged=True) == "inconclusive"


def _settling_study(rng, delta, sd, tol, n0):
    """One simulated study of one metric: n0 packings a group; if inconclusive, the packings it says would
    settle it, run afresh. None: it settled at once; "none": no prediction; else whether it settled."""
    def judge(a, b):
        d = S.difference(a, b)
        e = S.tost(d["estimate"], d["se"], d["df"], tol)
        return str(S.verdict(d["p"], d["estimate"], tol, e["p"])), d

    a, b = rng.normal(0.0, sd, n0), rng.normal(delta, sd, n0)
    v, d = judge(a, b)
    if v != "inconclusive":
        return None
    n, how = S.packings_to_settle(d["estimate"], d["se"], d["df"], tol, np.std(a, ddof=1), np.std(b, ddof=1),
                                  start=n0 + 1)
    if how != "predicted":
        return "none"
    return judge(rng.normal(0.0, sd, n), rng.normal(delta, sd, n))[0] != "inconclusive"


@pytest.mark.parametrize("delta, sd", [(0.0, 0.5), (0.5, 0.5), (0.8, 1.0), (1.5, 1.0), (2.0, 2.0)])
def test_the_packings_said_to_settle_a_verdict_settle_it_at_least_70_percent_of_the_time(delta, sd):
    # 2000 studies of 5 packings a group (tolerance 1): where the report names a number, that many
    # packings settle the verdict in >= 70 % of the studies; the observed effect alone did not (0.36 at
    # delta 0.8, sd 1: an estimate kept for being unsettled sits farther from the tolerance than the effect)
    rng = np.random.default_rng([7, int(10 * delta), int(10 * sd)])
    out = [_settling_study(rng, delta, sd, 1.0, 5) for _ in range(2000)]
    said = [o for o in out if o not in (None, "none")]
    assert len(said) >= 10          # a number is given (often it is not: then it says "at least")
    assert np.mean(said) >= 0.70


def test_an_effect_at_the_tolerance_is_rarely_given_a_number():
    # no number of packings settles an effect at the tolerance: the report says "at least" instead
    rng = np.random.default_rng(11)
    out = [_settling_study(rng, 1.0, 1.0, 1.0, 5) for _ in range(2000)]
    unsettled = [o for o in out if o is not None]
    assert sum(o not in (None, "none") for o in unsettled) <= 0.05 * len(unsettled)
