"""Fits of a power law y = lambda a^alpha to runs, with confidence intervals from Student's t: the
exponent and prefactor together (log-log least squares), or the prefactor at a fixed exponent, as the
validation compares the model's law with the experiments'.
"""
from __future__ import annotations

import math

import numpy as np

from .laws import LARGE_A, SMALL_A


def power_fit(a, y, level: float = 0.95) -> dict | None:
    """y = prefactor x a^exponent by least squares on log y against log a (each run one point), with
    ``level`` confidence intervals from Student's t on n - 2 degrees of freedom; the prefactor's is
    the interval of the line at a = 1. None with fewer than three points or two distinct a."""
    from scipy import stats

    a, y = np.asarray(a, float), np.asarray(y, float)
    keep = np.isfinite(a) & np.isfinite(y) & (a > 0) & (y > 0)
    a, y = a[keep], y[keep]
    if len(a) < 3 or len(np.unique(np.round(a, 6))) < 2:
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
