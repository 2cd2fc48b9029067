"""The statistics behind a verdict: is group b's mean the same as group a's, within a tolerance?

Two groups of runs (two engines, or two sets of packings) give, per metric, samples a and b. DEM is
chaotic, so each run is one draw from the scatter over packings, and what is compared is the mean.

* :func:`difference`: mean(b) - mean(a) with its standard error, its ``1 - alpha`` confidence
  interval and the two-sided p-value: Welch's t (unequal variances, Welch-Satterthwaite degrees of
  freedom) or, where both groups ran the same packings (run by run), the paired t on the differences.
* :func:`tost`: the two one-sided tests of equivalence against a tolerance +-tol: p_tost < alpha
  exactly when the ``1 - 2 alpha`` interval lies inside +-tol.
* :func:`holm`: Holm's step-down adjustment of the p-values of the metrics judged at once.
* :func:`clusters`: the rule that flags a group falling into separate clusters.
* :func:`verdict`: ``equivalent`` (p_tost < alpha), ``differ`` (Holm-adjusted p < alpha *and* the
  difference beyond the tolerance), else ``inconclusive``; a flagged group or a group of one run is
  always ``inconclusive``.
* :func:`packings_needed`: how many packings per group would settle an inconclusive verdict, if the
  means and standard deviations stay as observed.

The distributions are scipy.stats'; every function takes samples along the last axis, so thousands
of synthetic draws are judged at once (tests/test_stats.py checks the false-differ rate and the
power against theory that way).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats as st

ALPHA = 0.05
VERDICTS = ("equivalent", "differ", "inconclusive")
POWER = 0.8          # target power of packings_needed
MAX_PACKINGS = 1000  # packings_needed gives up above this (a difference at the tolerance)
CLUSTER_MIN_N = 5
CLUSTER_GAP = 3.0    # a gap wider than CLUSTER_GAP spreads (2 sd) within the clusters splits a group


def _arr(x):
    return np.asarray(x, dtype=float)


def difference(a, b, paired: bool = False, alpha: float = ALPHA) -> dict:
    """mean(b) - mean(a) along the last axis: ``estimate``, ``se``, ``df``, the ``1 - alpha`` interval
    ``low``/``high`` and the two-sided ``p``. Welch's t, or with ``paired`` the t of the run-by-run
    differences b - a (same length). Where there is no scatter at all (se = 0) p is 1 for a zero
    difference and 0 otherwise, and the interval is the point."""
    a, b = _arr(a), _arr(b)
    na, nb = a.shape[-1], b.shape[-1]
    if paired:
        if na != nb:
            raise ValueError(f"paired samples of different lengths ({na}, {nb})")
        d = b - a
        est = d.mean(axis=-1)
        se = d.std(axis=-1, ddof=1) / np.sqrt(na)
        df = np.full(np.shape(est), na - 1.0)
    else:
        va, vb = a.var(axis=-1, ddof=1) / na, b.var(axis=-1, ddof=1) / nb
        est = b.mean(axis=-1) - a.mean(axis=-1)
        se = np.sqrt(va + vb)
        with np.errstate(invalid="ignore", divide="ignore"):
            df = (va + vb) ** 2 / (va**2 / (na - 1) + vb**2 / (nb - 1))
        df = np.where(np.isfinite(df), df, na + nb - 2.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = est / se
    zero = se == 0
    p = np.where(zero, np.where(est == 0, 1.0, 0.0), 2.0 * st.t.sf(np.abs(np.where(zero, 0.0, t)), df))
    half = st.t.ppf(1.0 - alpha / 2.0, df) * se
    return {"estimate": est, "se": se, "df": df, "low": est - half, "high": est + half, "p": p,
            "test": "paired t" if paired else "Welch t"}


def tost(estimate, se, df, tol, alpha: float = ALPHA) -> dict:
    """Two one-sided tests of |true difference| < ``tol`` (tol >= 0, same unit): ``p_lower`` of
    H0: difference <= -tol, ``p_upper`` of H0: difference >= +tol, and ``p`` = the larger; with it the
    ``1 - 2 alpha`` interval ``low``/``high``, which lies inside +-tol exactly when p < alpha."""
    est, se, df, tol = _arr(estimate), _arr(se), _arr(df), _arr(tol)
    zero = se == 0
    safe = np.where(zero, 1.0, se)
    p_lo = np.where(zero, np.where(est > -tol, 0.0, 1.0), st.t.sf((est + tol) / safe, df))
    p_hi = np.where(zero, np.where(est < tol, 0.0, 1.0), st.t.cdf((est - tol) / safe, df))
    half = st.t.ppf(1.0 - alpha, df) * se
    return {"p": np.maximum(p_lo, p_hi), "p_lower": p_lo, "p_upper": p_hi, "low": est - half, "high": est + half}


def holm(p) -> np.ndarray:
    """Holm's step-down adjusted p-values along the last axis (NaN entries are not counted and stay
    NaN): the k-th smallest of m becomes max over j <= k of min(1, (m - j + 1) p_(j))."""
    p = _arr(p)
    flat = p.reshape(-1, p.shape[-1]) if p.ndim else p.reshape(1, 1)
    out = np.full(flat.shape, np.nan)
    for i, row in enumerate(flat):
        ok = np.flatnonzero(np.isfinite(row))
        if not len(ok):
            continue
        order = ok[np.argsort(row[ok], kind="stable")]
        m = len(order)
        adj = np.minimum(1.0, (m - np.arange(m)) * row[order])
        out[i, order] = np.maximum.accumulate(adj)
    return out.reshape(p.shape) if p.ndim else float(out[0, 0])


def clusters(values, tol: float = 0.0, min_n: int = CLUSTER_MIN_N, gap_spreads: float = CLUSTER_GAP) -> dict:
    """Whether one group's values fall into separate clusters.

    The rule: with at least ``min_n`` values, sort them; for every gap between neighbours, split the
    values there and take the pooled standard deviation within the two sides (n - 2 degrees of
    freedom); the group is *split* when some gap is wider than ``gap_spreads`` x the spread within
    (spread = 2 x that standard deviation) and wider than ``tol`` (clusters closer than the tolerance
    change no verdict). A side may hold one run (one packing apart from the rest). Measured on normal
    scatter, the rule flags 7.5 % of groups of 5, 4 % of 6, 1 % of 8, 0.3 % of 10 and none of 20;
    two clusters 12 standard deviations apart (each cluster's own) are flagged in 94 % of groups of 5
    or 10, 15 apart in 99 %. A flagged group makes the metric ``inconclusive``, never ``differ``.
    Returns ``checked``, ``split``, the widest ``gap`` relative to the spread within (``ratio``), the
    two ``clusters`` (sorted values) when split, and a ``note``."""
    v = np.sort(_arr([x for x in values if x is not None and np.isfinite(x)]))
    n = len(v)
    if n < min_n:
        return {"checked": False, "split": False, "note": f"too few to check ({n} runs, the rule needs {min_n})"}
    gaps = np.diff(v)
    best = {"checked": True, "split": False, "gap": 0.0, "ratio": 0.0, "note": "one cluster"}
    for i, g in enumerate(gaps):
        lo, hi = v[: i + 1], v[i + 1:]
        ss = ((lo - lo.mean()) ** 2).sum() + ((hi - hi.mean()) ** 2).sum()
        spread = 2.0 * np.sqrt(ss / (n - 2))
        ratio = g / spread if spread > 0 else (np.inf if g > 0 else 0.0)
        if ratio > best["ratio"]:
            best.update(gap=float(g), ratio=float(ratio), spread_within=float(spread), at=i)
    if best["ratio"] > gap_spreads and best["gap"] > tol:
        i = best.pop("at")
        best.update(split=True, clusters=[v[: i + 1].tolist(), v[i + 1:].tolist()],
                    note=f"two clusters ({i + 1} runs up to {v[i]:.4g}, {n - i - 1} from {v[i + 1]:.4g}), a gap "
                         f"of {best['ratio']:.3g} x the spread within them")
    else:
        best.pop("at", None)
    return best


def verdict(p_adjusted, estimate, tol, p_tost, alpha: float = ALPHA, flagged=False) -> np.ndarray:
    """``differ`` where the Holm-adjusted p < alpha and |estimate| > tol; ``equivalent`` where
    p_tost < alpha; else (and wherever ``flagged``) ``inconclusive``. Vectorised; strings."""
    pa, est, tol, pt = _arr(p_adjusted), _arr(estimate), _arr(tol), _arr(p_tost)
    differ = (pa < alpha) & (np.abs(est) > tol)
    equiv = ~differ & (pt < alpha)
    out = np.where(differ, "differ", np.where(equiv, "equivalent", "inconclusive"))
    return np.where(np.asarray(flagged, bool), "inconclusive", out)


def packings_needed(estimate: float, tol: float, sd_a: float, sd_b: float, alpha: float = ALPHA,
                    m: int = 1, paired: bool = False, sd_d: float | None = None, power: float = POWER,
                    start: int = 2, cap: int = MAX_PACKINGS):
    """Packings per group (runs each, n) at which, if the difference and the standard deviations stay
    as observed, the verdict would settle with probability ``power``: the smallest n >= ``start``
    whose chance (t approximation, se(n) taken as known) of

    * ``equivalent``, when |estimate| < tol: P(the 1 - 2 alpha interval fits in +-tol) =
      T((tol - |d|)/se - t_{1-alpha}) + T((tol + |d|)/se - t_{1-alpha}) - 1,
    * ``differ`` otherwise: P(d_hat beyond both the significance bound at alpha / m (the most Holm can
      demand of m metrics) and the tolerance) = T(|d|/se - max(t_{1-alpha/2m}, tol/se)),

    reaches ``power``. ``se(n)``: Welch's with sd_a, sd_b at n per group, or the paired one from
    sd_d. None when more than ``cap`` would be needed (a difference that sits at the tolerance)."""
    d = abs(float(estimate))
    if paired and sd_d is None:
        raise ValueError("paired needs sd_d")
    n = np.arange(max(int(start), 2), int(cap) + 1, dtype=float)
    if paired:
        se, df = sd_d / np.sqrt(n), n - 1.0
    else:
        va, vb = sd_a**2 / n, sd_b**2 / n
        se = np.sqrt(va + vb)
        with np.errstate(invalid="ignore", divide="ignore"):
            df = np.where(va**2 + vb**2 > 0, (va + vb) ** 2 / ((va**2 + vb**2) / (n - 1)), 2.0 * n - 2.0)
    if se[0] == 0:
        return int(n[0])
    if d < tol:
        ta = st.t.ppf(1.0 - alpha, df)
        chance = st.t.cdf((tol - d) / se - ta, df) + st.t.cdf((tol + d) / se - ta, df) - 1.0
    else:
        chance = st.t.cdf(d / se - np.maximum(st.t.ppf(1.0 - alpha / (2.0 * m), df), tol / se), df)
    ok = np.flatnonzero(chance >= power)
    return int(n[ok[0]]) if len(ok) else None


SETTLE_INTERVAL = 0.80   # the interval of the effect whose end nearest the tolerance packings_to_settle plans for


def packings_to_settle(estimate: float, se: float, df: float, tol: float, sd_a: float, sd_b: float,
                       alpha: float = ALPHA, m: int = 1, paired: bool = False, sd_d: float | None = None,
                       start: int = 2) -> tuple[int | None, str]:
    """(n, how) for an inconclusive verdict: packings per group that would settle it.

    An estimate taken from a few runs because it did not settle is farther from the tolerance than the
    effect (the winner's curse: at n = 5 an estimated "16 packings" became ~94 at n = 15). So ``n``
    plans for the end of the effect's :data:`SETTLE_INTERVAL` interval nearest the tolerance, and
    ``how`` is ``"predicted"``. Where that interval reaches the tolerance, no number can be promised
    (an effect at the tolerance never settles): ``how`` is ``"at_least"`` and ``n`` is what the
    observed estimate itself would need, a lower bound (None: more than MAX_PACKINGS). Simulated
    (tests/test_stats.py, 2000 studies a case): a predicted n settles at least 70 % of the time."""
    d = abs(float(estimate))
    k = float(st.t.ppf(0.5 + SETTLE_INTERVAL / 2.0, df)) * float(se)
    lo, hi = d - k, d + k
    kw = dict(alpha=alpha, m=m, paired=paired, sd_d=sd_d, start=start)
    if (d < tol and hi < tol) or (d > tol and lo > tol):
        n = packings_needed(hi if d < tol else lo, tol, sd_a, sd_b, **kw)
        if n is not None:
            return n, "predicted"
    return packings_needed(d, tol, sd_a, sd_b, **kw), "at_least"


def power_differ(effect: float, sd: float, n: int, alpha: float = ALPHA, paired: bool = False,
                 sd_d: float | None = None) -> float:
    """Theory: the chance that a two-sided t test at ``alpha`` finds a true difference ``effect``
    between two groups of n runs with standard deviation ``sd`` each (pooled-variance t, 2n - 2
    degrees of freedom, the noncentral t), or, ``paired``, n differences of standard deviation sd_d."""
    if paired:
        df, nc = n - 1.0, effect / (sd_d / np.sqrt(n))
    else:
        df, nc = 2.0 * n - 2.0, effect / (sd * np.sqrt(2.0 / n))
    tc = st.t.ppf(1.0 - alpha / 2.0, df)
    upper = st.nct.sf(tc, df, nc)
    # the other tail, P(T < -tc) = P(T' > tc) for the mirrored noncentrality; scipy's nct.cdf returns NaN
    # far in that tail (nc ~ 6.5 at df 18), where the probability is below 1e-10 anyway
    lower = st.nct.sf(tc, df, -nc)
    return float(upper + (lower if np.isfinite(lower) else 0.0))


def t975(dof) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom (a 95 % two-sided interval's
    half-width in standard errors); inf without a degree of freedom."""
    return float(st.t.ppf(0.975, dof)) if dof > 0 else math.inf


def welch_dof(parts) -> float:
    """Welch-Satterthwaite degrees of freedom of a sum of variances [(standard error, dof)]."""
    num = sum(se**2 for se, _ in parts) ** 2
    den = sum(se**4 / nu for se, nu in parts if se > 0 and nu > 0 and math.isfinite(nu))
    return num / den if den > 0 else math.inf
