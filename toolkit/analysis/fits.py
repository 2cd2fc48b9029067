"""Fits of a power law y = lambda a^alpha to runs, with confidence intervals from Student's t: the
exponent and prefactor together (log-log least squares), or the prefactor at a fixed exponent, as the
validation compares the model's law with the experiments'.
"""
from __future__ import annotations

import math

import numpy as np

from .laws import LARGE_A, SMALL_A


MIN_SPAN = 1.5     # a power law is fitted only over a that span at least this factor


def power_fit(a, y, level: float = 0.95) -> dict | None:
    """y = prefactor x a^exponent by least squares on log y against log a (each run one point), with
    ``level`` confidence intervals from Student's t on n - 2 degrees of freedom; the prefactor's is
    the interval of the line at a = 1. None with fewer than three points or two distinct a, or where
    the a span less than :data:`MIN_SPAN` (one column's packings, whose settled a scatter by a few per
    cent: a slope through that scatter is no law)."""
    from scipy import stats

    a, y = np.asarray(a, float), np.asarray(y, float)
    keep = np.isfinite(a) & np.isfinite(y) & (a > 0) & (y > 0)
    a, y = a[keep], y[keep]
    if len(a) < 3 or len(np.unique(np.round(a, 6))) < 2 or a.max() < MIN_SPAN * a.min():
        return None
    fit = stats.linregress(np.log(a), np.log(y))
    n = len(a)
    t = float(stats.t.ppf(0.5 + level / 2.0, n - 2))
    se_b, se_c = float(fit.stderr), float(fit.intercept_stderr)
    return {"exponent": float(fit.slope), "exponent_ci": [float(fit.slope - t * se_b), float(fit.slope + t * se_b)],
            "prefactor": float(np.exp(fit.intercept)),
            "prefactor_ci": [float(np.exp(fit.intercept - t * se_c)), float(np.exp(fit.intercept + t * se_c))],
            "n": n, "a_range": [float(a.min()), float(a.max())], "r2": float(fit.rvalue ** 2), "level": level}


def prefactor_fit(a, y, exponent: float, level: float = 0.95) -> dict | None:
    """The prefactor of y = prefactor x a^exponent at a fixed exponent: the mean of y / a^exponent
    with its Student-t ``level`` interval. None without two points."""
    from scipy import stats

    a, y = np.asarray(a, float), np.asarray(y, float)
    keep = np.isfinite(a) & np.isfinite(y) & (a > 0)
    ratio = y[keep] / a[keep] ** exponent
    n = len(ratio)
    if n < 2:
        return None
    m, se = float(ratio.mean()), float(ratio.std(ddof=1) / math.sqrt(n))
    t = float(stats.t.ppf(0.5 + level / 2.0, n - 1))
    return {"prefactor": m, "prefactor_ci": [m - t * se, m + t * se], "exponent": exponent, "n": n,
            "a_range": [float(a[keep].min()), float(a[keep].max())], "level": level}


def law_fits(a, runout, height=None) -> dict:
    """The fits the report states: one power law over every a; the small-a prefactor (a <= 2.3, the
    exponent fixed at 1); the large-a power law and prefactor at the exponent 2/3 (a >= 2.8); the
    height's power law at large a."""
    a, runout = np.asarray(a, float), np.asarray(runout, float)
    small, large = a <= SMALL_A, a >= LARGE_A
    out = {"all": power_fit(a, runout), "small_linear": prefactor_fit(a[small], runout[small], 1.0),
           "large": power_fit(a[large], runout[large]),
           "large_two_thirds": prefactor_fit(a[large], runout[large], 2.0 / 3.0)}
    if height is not None:
        h = np.asarray(height, float)
        out["height_large"] = power_fit(a[large], h[large])
        out["height_all"] = power_fit(a, h)
    return out


def hstop_fit(theta_deg, h_over_d, level: float = 0.95) -> dict | None:
    """Pouliquen's law h_stop/d = L (tan theta2 - tan theta)/(tan theta - tan theta1) fitted to runs
    (theta in degrees, each run one point) by least squares on log(h_stop/d), the measured quantity's
    relative scatter being about the same at every angle; theta1 < every angle < theta2. Intervals
    from the fit's covariance with Student's t on n - 3 degrees of freedom (a parameter pressed against
    its bound is named in ``at_bound`` and its interval is not a confidence interval). None with fewer
    than four points or three distinct angles."""
    from scipy import optimize, stats

    th, h = np.asarray(theta_deg, float), np.asarray(h_over_d, float)
    keep = np.isfinite(th) & np.isfinite(h) & (h > 0)
    th, h = th[keep], h[keep]
    if len(th) < 4 or len(np.unique(np.round(th, 6))) < 3:
        return None
    t, logh = np.tan(np.radians(th)), np.log(h)
    lo_t1, hi_t2 = float(th.min()), float(th.max())

    def resid(p):
        t1, t2, logL = np.tan(np.radians(p[0])), np.tan(np.radians(p[1])), p[2]
        return logL + np.log(t2 - t) - np.log(t - t1) - logh

    # a coarse grid first (log L is the mean residual's shift at given angles), then the refinement
    eps = 1e-3
    best = None
    for a1 in np.linspace(max(lo_t1 - 15.0, 0.5), lo_t1 - eps, 30):
        for a2 in np.linspace(hi_t2 + eps, min(hi_t2 + 25.0, 89.0), 30):
            r0 = resid([a1, a2, 0.0])
            logL = -float(r0.mean())
            s = float(np.sum((r0 + logL) ** 2))
            if best is None or s < best[0]:
                best = (s, [a1, a2, logL])
    bounds = ([0.01, hi_t2 + 1e-6, -20.0], [lo_t1 - 1e-6, 89.9, 20.0])
    sol = optimize.least_squares(resid, best[1], bounds=bounds, x_scale=[1.0, 1.0, 0.3])
    n, k = len(th), 3
    dof = n - k
    rss = float(np.sum(sol.fun ** 2))
    at_bound = [name for name, v, lo, hi in zip(("theta1", "theta2", "L"), sol.x, *bounds)
                if abs(v - lo) < 1e-3 or abs(v - hi) < 1e-3]
    out = {"theta1": float(sol.x[0]), "theta2": float(sol.x[1]), "L": float(np.exp(sol.x[2])), "n": n,
           "angles": sorted(float(a) for a in np.unique(np.round(th, 6))), "rss_log": rss, "level": level,
           "at_bound": at_bound}
    if dof > 0:
        s2 = rss / dof
        try:
            cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
        except np.linalg.LinAlgError:
            cov = None
        if cov is not None and np.all(np.isfinite(np.diag(cov))):
            tq = float(stats.t.ppf(0.5 + level / 2.0, dof))
            var = np.diag(cov)
            out["degenerate"] = bool(np.any(var <= 0.0))     # a singular fit's variance: no interval at all
            se = np.sqrt(np.maximum(var, 0.0))
            out["theta1_ci"] = [float(sol.x[0] - tq * se[0]), float(sol.x[0] + tq * se[0])]
            out["theta2_ci"] = [float(sol.x[1] - tq * se[1]), float(sol.x[1] + tq * se[1])]
            with np.errstate(over="ignore"):       # an undetermined L's interval runs to infinity: say so
                out["L_ci"] = [float(np.exp(sol.x[2] - tq * se[2])), float(np.exp(sol.x[2] + tq * se[2]))]
    out["determined"] = _determined(out)
    return out


# a fitted angle is determined when its interval lies within 0-90 degrees and spans at most this much;
# L when its interval spans at most this factor
DETERMINED_DEG, DETERMINED_FACTOR = 6.0, 10.0


def _determined(f) -> dict:
    """{parameter: whether the runs determine it} of a Pouliquen fit: an interval that runs past the
    physical range (theta1's above the lowest angle, theta2's below the highest), or wide enough to hold
    any law, leaves the parameter undetermined; and a fit with a parameter pinned at its bound, an
    undetermined L or a singular covariance determines none (its intervals come from a covariance that does
    not describe it)."""
    ci1, ci2, ciL = f.get("theta1_ci"), f.get("theta2_ci"), f.get("L_ci")
    lo, hi = min(f["angles"]), max(f["angles"])
    out = {"theta1": bool(ci1 and 0.0 < ci1[0] and ci1[1] < lo and ci1[1] - ci1[0] <= DETERMINED_DEG),
           "theta2": bool(ci2 and hi < ci2[0] and ci2[1] < 90.0 and ci2[1] - ci2[0] <= DETERMINED_DEG),
           "L": bool(ciL and ciL[0] > 0 and np.isfinite(ciL[1]) and ciL[1] / ciL[0] <= DETERMINED_FACTOR)}
    if f["at_bound"] or not out["L"] or f.get("degenerate", True):
        out = dict.fromkeys(out, False)
    return out
