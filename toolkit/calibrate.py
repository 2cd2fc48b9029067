"""Calibration: the scene parameters that reproduce observed metrics, from noisy DEM runs.

``runout calibrate SCENE --target METRIC=VALUE[±SIGMA] --vary KEY=LO:HI --seeds K -o DIR``

**The objective is noisy.** A DEM run is chaotic: the same parameters on another packing give another
runout (a few per cent to tens of per cent on a hundred grains), and even on one packing a small change
of a parameter moves the grains onto another path. Two things keep that noise out of the answer:

* *Common random numbers.* Every candidate runs on the same K packings: the base scene's packings are
  settled once, written to ``DIR/scenes/inputs/``, and every candidate starts from them (when a
  varied key changes the packing itself -- ``packing.*``, ``grain_scale``, walls -- or the engine is
  not the reference, the candidates share the packing *seeds* instead, and the result says so). The
  packing-to-packing scatter then moves every candidate alike, and the differences between candidates are the parameters' effect.
* *A fitted response surface, not a sign test.* Bisection or bracketing decides from the sign of
  (metric - target) at single points, and near the root noise flips that sign at random, so the
  bracket closes on the wrong side (with no warning). Here every evaluation enters a least-squares
  fit of a local linear surface m(x) ~ c + g (x - x*) through the evaluations nearest the current
  estimate, and the next estimate is the Gauss-Newton step of sum((m_i - target_i)/s_i)^2. Each
  round evaluates the new estimate and a stencil either side of it (about twice the current
  uncertainty wide, so the slope rises above the noise), in parallel. It stops when the step is
  under a quarter of the uncertainty, or at the evaluation budget. The first round brackets: a
  design over the whole range, and in one dimension the crossing of the target by the piecewise
  linear interpolation of the design's means (a monotone response crosses once).

**The uncertainty** of the values comes from the seed spread, propagated through the local slope:
with all candidates on the same K packings, the mean over those packings is off the mean over all
packings by about sd/sqrt(K) (sd: the packing-to-packing spread of the metric near the solution,
pooled over the evaluations there), the same for every candidate, so the calibrated value is off by
that over the slope. Added in quadrature: the fit's own prediction error at the solution and the
target's sigma. For several keys and targets, cov(x) = (J^T W J)^-1, J the fitted slopes and W the
inverse variances above (a key the targets do not fix has no finite uncertainty: reported as None).

**Resume.** Each run lives in ``DIR/runs/<key=value,...>/seed-S/`` (with the sweep's
``sweep-run.json``, its identity); the method is deterministic given its evaluations, so the same
command after an interruption replays the finished rounds from the kept runs and goes on where it
stopped. ``DIR/calibration.json`` is rewritten after every round.

Metrics: the names of the comparison (:data:`toolkit.analysis.verdicts.METRICS`, e.g. ``front_q95``,
``com_travel``, ``h_over_l``) and, for a gate collapse, the validation's ``collapse_runout``,
``collapse_height``, ``collapse_aspect`` (:data:`toolkit.validate.COLLAPSE_METRICS`).
"""
from __future__ import annotations

import difflib
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import fileio, studyfolder
from . import scene as scene_mod
from .errors import RunoutError, SceneError


class CalibrationError(RunoutError):
    """A calibration that cannot start: a bad --target or --vary, an unknown metric."""


BUDGET = 12            # evaluations (candidates), each on K packings
GRID = 1e-4            # candidates are rounded to this fraction of each range: clean, reproducible folders
MIN_STENCIL = 0.04     # half-width of a round's stencil, as a fraction of the range: at least ...
MAX_STENCIL = 0.15     # ... and at most
STOP_FRACTION = 0.25   # stop when the step is below this fraction of the uncertainty


# ----------------------------------------------------------------------------------------------
# parsing


@dataclass
class Target:
    metric: str
    value: float
    sigma: float = 0.0          # the target's own standard uncertainty (same unit)
    text: str = ""


@dataclass
class Vary:
    key: str
    lo: float
    hi: float
    text: str = ""

    def x(self, u: float) -> float:
        return self.lo + float(u) * (self.hi - self.lo)

    def u(self, x: float) -> float:
        return (float(x) - self.lo) / (self.hi - self.lo)


_PM = ("±", "+/-", "+-")


def _float(text: str, what: str, spec: str, option: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise CalibrationError(f"{option} {spec}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise CalibrationError(f"{option} {spec}: {what} {text!r} must be finite")
    return v


def known_metrics() -> dict:
    """{name: (unit, what)} of every metric a target can name."""
    from . import validate
    from .analysis import verdicts

    out = {m.key: (m.unit, m.what) for m in verdicts.METRICS}
    out.update({k: (u, w) for k, (_, u, w) in validate.COLLAPSE_METRICS.items()})
    return out


def parse_target(spec: str) -> Target:
    """``METRIC=VALUE``, ``METRIC=VALUE±SIGMA`` (also ``+/-``, ``+-``); SIGMA may be ``5%`` of VALUE."""
    name, sep, rhs = spec.partition("=")
    name, rhs = name.strip(), rhs.strip()
    if not sep or not name or not rhs:
        raise CalibrationError(f"--target {spec}: expected METRIC=VALUE or METRIC=VALUE±SIGMA "
                               "(e.g. front_q95=0.15±0.01)")
    known = known_metrics()
    if name not in known and not name.startswith("mass_fraction:"):
        close = difflib.get_close_matches(name, list(known), n=3)
        raise CalibrationError(f"--target {spec}: unknown metric '{name}'"
                               + (f" (did you mean {', '.join(close)}?)" if close else "")
                               + f"; known: {', '.join(sorted(known))}")
    value_text, sigma_text = rhs, None
    for pm in _PM:
        if pm in rhs:
            value_text, _, sigma_text = rhs.partition(pm)
            break
    value = _float(value_text.strip(), "value", spec, "--target")
    sigma = 0.0
    if sigma_text is not None:
        s = sigma_text.strip()
        if s.endswith("%"):
            sigma = abs(value) * _float(s[:-1].strip(), "sigma", spec, "--target") / 100.0
        else:
            sigma = _float(s, "sigma", spec, "--target")
        if sigma < 0:
            raise CalibrationError(f"--target {spec}: sigma must be >= 0")
    return Target(name, value, sigma, spec)


def parse_vary(spec: str) -> Vary:
    """``KEY=LO:HI`` with LO < HI (a dotted scene key, or a special key of the sweep)."""
    key, sep, rhs = spec.partition("=")
    key = key.strip()
    if not sep or not key or rhs.count(":") != 1:
        raise CalibrationError(f"--vary {spec}: expected KEY=LO:HI (e.g. material.rolling_friction=0.02:0.3)")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*(\.[A-Za-z_][A-Za-z0-9_-]*)*", key):
        raise CalibrationError(f"--vary {spec}: '{key}' is not a dotted scene key (e.g. material.friction)")
    if key in ("template", "scene", "damping"):
        raise CalibrationError(f"--vary {spec}: '{key}' is not a number to calibrate")
    lo_t, hi_t = rhs.split(":")
    lo, hi = _float(lo_t.strip(), "LO", spec, "--vary"), _float(hi_t.strip(), "HI", spec, "--vary")
    if not lo < hi:
        raise CalibrationError(f"--vary {spec}: LO must be below HI")
    return Vary(key, lo, hi, spec)


# ----------------------------------------------------------------------------------------------
# the method (independent of DEM: ``evaluate`` maps candidates to per-packing values)


@dataclass
class Evaluation:
    u: np.ndarray                    # position in [0, 1]^d
    x: dict                          # key -> value
    round: int
    values: dict = field(default_factory=dict)    # metric -> [value per packing, None where it did not count]
    runs: list = field(default_factory=list)
    note: str = ""

    def mean(self, m):
        v = [x for x in self.values.get(m, []) if x is not None]
        return float(np.mean(v)) if v else None

    def sd(self, m):
        v = [x for x in self.values.get(m, []) if x is not None]
        return float(np.std(v, ddof=1)) if len(v) > 1 else None


def _round_u(u):
    return np.clip(np.round(np.asarray(u, float) / GRID) * GRID, 0.0, 1.0)


def initial_design(d: int) -> list:
    """Positions in [0, 1]^d of the first round: 4 points over the range in one dimension (enough to see
    the response's curvature and bracket the target); the centre and the 2d face centres otherwise."""
    if d == 1:
        return [np.array([u]) for u in (0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0)]
    pts = [np.full(d, 0.5)]
    for j in range(d):
        for e in (0.0, 1.0):
            p = np.full(d, 0.5)
            p[j] = e
            pts.append(p)
    return pts


def _usable(evals, targets):
    return [e for e in evals if all(e.mean(t.metric) is not None for t in targets)]


def bracket(evals, target: Target):
    """In one dimension: u where the piecewise-linear interpolation of the means crosses the target
    (the crossing nearest the middle if several), or None with the side the target lies on."""
    es = sorted(_usable(evals, [target]), key=lambda e: float(e.u[0]))
    if len(es) < 2:
        return None, "too few evaluations"
    u = np.array([float(e.u[0]) for e in es])
    m = np.array([e.mean(target.metric) for e in es]) - target.value
    cross = []
    for i in range(len(u) - 1):
        if m[i] == 0:
            cross.append(u[i])
        elif m[i] * m[i + 1] < 0:
            cross.append(u[i] + (u[i + 1] - u[i]) * m[i] / (m[i] - m[i + 1]))
    if m[-1] == 0:
        cross.append(u[-1])
    if not cross:
        side = "below" if np.all(m > 0) else "above"   # every mean above the target: it lies below them
        return None, side
    return float(min(cross, key=lambda c: abs(c - 0.5))), "bracketed"


def _near(evals, centre, radius: float, ok, need: int) -> list:
    """The evaluations (passing ``ok``) within ``radius`` of ``centre``, or at least the ``need`` nearest."""
    es = sorted((e for e in evals if ok(e)), key=lambda e: float(np.linalg.norm(e.u - centre)))
    inside = [e for e in es if float(np.linalg.norm(e.u - centre)) <= radius + 1e-12]
    return inside if len(inside) >= need else es[:need]


def local_fit(evals, centre, metric: str, radius: float = np.inf):
    """Weighted least-squares m(u) = c + g . (u - centre) over the usable evaluations within
    ``radius`` of ``centre`` (at least the d + 2 nearest): (c, g, se of c, residual sd, the
    evaluations used, se of g)."""
    es = _near(evals, centre, radius, lambda e: e.mean(metric) is not None, len(centre) + 2)
    U = np.array([e.u - centre for e in es])
    y = np.array([e.mean(metric) for e in es])
    # tricube in the distance (bandwidth 1.5 x the farthest used): the far points of the first round
    # steady the slope without bending the line at the estimate; times the packings that counted
    dist = np.linalg.norm(U, axis=1)
    band = 1.5 * max(float(dist.max()), 1e-9)
    w = (1.0 - (dist / band) ** 3) ** 3 * np.array([max(sum(v is not None for v in e.values[metric]), 1) for e in es], float)
    A = np.hstack([np.ones((len(es), 1)), U])
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)
    resid = y - A @ coef
    dof = len(es) - A.shape[1]
    s2 = float(np.sum(w * resid**2) / dof / np.mean(w)) if dof > 0 else 0.0
    try:
        cov = s2 * np.linalg.inv((A * w[:, None]).T @ A / np.mean(w))
        se_c = float(math.sqrt(max(cov[0, 0], 0.0)))
        se_g = np.sqrt(np.maximum(np.diag(cov)[1:], 0.0))
    except np.linalg.LinAlgError:
        se_c, se_g = float("nan"), np.full(len(centre), np.nan)
    return float(coef[0]), np.asarray(coef[1:], float), se_c, math.sqrt(s2), es, se_g


def packing_sd(evals, metric: str) -> float:
    """The packing-to-packing standard deviation of a metric, pooled over ``evals`` (each evaluation's
    sample variance over its packings, weighted by its degrees of freedom)."""
    num, den = 0.0, 0
    for e in evals:
        v = [x for x in e.values.get(metric, []) if x is not None]
        if len(v) > 1:
            num += float(np.var(v, ddof=1)) * (len(v) - 1)
            den += len(v) - 1
    return math.sqrt(num / den) if den else float("nan")


def solve(evals, targets, centre, radius: float, k: int) -> dict:
    """The Gauss-Newton estimate from local linear surfaces at ``centre``: {u, step, cov_u, per
    target: value at centre, slope, its error budget}."""
    d = len(centre)
    J, r, s, parts = [], [], [], []
    for t in targets:
        c, g, se_c, res_sd, used, se_g = local_fit(evals, centre, t.metric, radius)
        sd = packing_sd(used, t.metric)
        se_stat = sd / math.sqrt(k) if math.isfinite(sd) else 0.0
        se_fit = se_c if math.isfinite(se_c) else 0.0
        var = se_stat**2 + se_fit**2 + t.sigma**2
        J.append(g)
        r.append(t.value - c)
        s.append(math.sqrt(var) if var > 0 else max(abs(t.value), 1e-12) * 1e-6)
        # degrees of freedom: the packings are the same at every candidate, so their spread has K - 1
        # however many candidates it is pooled over; the fit has its points less its parameters
        dof = _welch_dof(((se_stat, k - 1), (se_fit, len(used) - d - 1), (t.sigma, math.inf)))
        # a slope within the noise: the line says nothing about where the target is
        tq = float(_t975(len(used) - d - 1))
        flat = bool(np.all(~(np.abs(g) > tq * se_g)))
        parts.append({"metric": t.metric, "at_centre": c, "slope_u": g.tolist(), "slope_se_u": se_g.tolist(),
                      "flat": flat, "packing_sd": sd, "se_packings": se_stat, "se_fit": se_fit,
                      "sigma_target": t.sigma, "evaluations_used": len(used), "dof": dof})
    J, r, s = np.array(J), np.array(r), np.array(s)
    Jw, rw = J / s[:, None], r / s
    step, *_ = np.linalg.lstsq(Jw, rw, rcond=None)
    # trust region: the line holds where its points are, so a step goes no farther than they reach
    clipped = bool(np.isfinite(radius) and np.any(np.abs(step) > radius))
    if clipped:
        step = np.clip(step, -radius, radius)
    F = Jw.T @ Jw
    determined = np.linalg.matrix_rank(F) == d
    cov = np.linalg.inv(F) if determined else None
    return {"u": np.clip(centre + step, 0.0, 1.0), "step": step, "cov_u": cov, "determined": bool(determined),
            "parts": parts, "raw_u": centre + step, "clipped": clipped,
            "flat": [p["metric"] for p in parts if p["flat"]]}


def _t975(dof) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.975, dof)) if dof > 0 else math.inf


def _welch_dof(parts) -> float:
    """Welch-Satterthwaite degrees of freedom of a sum of variances [(standard error, dof)]."""
    num = sum(se**2 for se, _ in parts) ** 2
    den = sum(se**4 / nu for se, nu in parts if se > 0 and nu > 0 and math.isfinite(nu))
    return num / den if den > 0 else math.inf


def calibrate_core(evaluate, keys, targets, k: int, budget: int = BUDGET, log=None, on_round=None) -> dict:
    """Run the method. ``evaluate([Evaluation, ...])`` fills each one's ``values`` (metric -> a list of
    K per-packing values, None where a packing did not count) for the candidates of one round, in
    parallel if it can; ``keys``: [Vary]; ``on_round(partial result)`` is called after each round's
    evaluations; returns the result (see :func:`result_dict`)."""
    d = len(keys)
    log = log or (lambda msg: None)
    evals, rounds = [], []

    def run(us, rnd):
        new = []
        for u in us:
            u = _round_u(u)
            if any(np.allclose(u, e.u, atol=GRID / 2) for e in evals + new):
                continue
            new.append(Evaluation(u=u, x={v.key: v.x(float(ui)) for v, ui in zip(keys, u)}, round=rnd))
        room = budget - len(evals)
        new = new[:max(room, 0)]
        if new:
            evaluate(new)
            evals.extend(new)
            if on_round is not None:
                on_round(result_dict(evals, rounds, None, keys, targets, k, f"running (round {rnd})"))
        return new

    run(initial_design(d), 0)
    if not _usable(evals, targets):
        return result_dict(evals, rounds, None, keys, targets, k, "no evaluation gave every target metric")
    # the start: the bracket of the first target in 1D, else the usable evaluation nearest the targets
    status = "running"
    bracketed = False
    if d == 1:
        u0, how = bracket(evals, targets[0])
        bracketed = u0 is not None
        centre = np.array([u0]) if bracketed else None
        if centre is None:
            end = min(_usable(evals, targets), key=lambda e: abs(e.mean(targets[0].metric) - targets[0].value))
            centre = end.u.copy()
            log(f"the target lies {how} the response over the whole range: starting at the nearest end")
    else:
        def miss(e):
            return sum(((e.mean(t.metric) - t.value) / (abs(t.value) + 1e-300)) ** 2 for t in targets)
        centre = min(_usable(evals, targets), key=miss).u.copy()
    sol = solve(evals, targets, centre, np.inf, k)
    if bracketed:
        # the bracket's crossing is the first estimate: a line through the whole coarse design would
        # step by the response's curvature; the stencil around the crossing measures the slope there
        sol = dict(sol, u=centre.copy(), raw_u=centre.copy(), cov_u=None)
    rounds.append(_round_record(0, centre, sol, keys))
    rnd = 0
    radius = np.inf
    while len(evals) < budget:
        rnd += 1
        u_star = sol["u"]
        sd_u = _sd_u(sol, d)
        h = np.clip(2.0 * sd_u, MIN_STENCIL, MAX_STENCIL)
        stencil = [u_star]
        for j in range(d):
            for sgn in (-1.0, 1.0):
                p = u_star.copy()
                p[j] = np.clip(p[j] + sgn * h[j], 0.0, 1.0)
                stencil.append(p)
        new = run(stencil, rnd)
        if not new:
            status = "converged (no new point to evaluate)"
            break
        prev = u_star
        # the surface through the points of this stencil's neighbourhood: near enough that its
        # curvature does not bend the line, wide enough to hold the earlier rounds' points there
        radius = float(2.0 * np.max(h))
        sol = solve(evals, targets, u_star, radius, k)
        rounds.append(_round_record(rnd, u_star, sol, keys))
        move = np.abs(sol["u"] - prev)
        log(f"round {rnd}: " + ", ".join(f"{v.key} = {v.x(float(ui)):.6g}" for v, ui in zip(keys, sol["u"])))
        if rnd >= 2 and np.all(move <= STOP_FRACTION * np.maximum(_sd_u(sol, d), GRID)):
            status = "converged"
            break
    else:
        status = "budget reached"
    # the final answer: the surface refitted at the last estimate
    final = solve(evals, targets, sol["u"], radius, k)
    final["radius_u"] = radius
    return result_dict(evals, rounds, final, keys, targets, k, status)


def _sd_u(sol, d):
    if sol["cov_u"] is None:    # no local slope yet: a stencil of a quarter of the design's spacing
        return np.full(d, MAX_STENCIL / 4.0)
    return np.sqrt(np.maximum(np.diag(sol["cov_u"]), 0.0))


def _round_record(rnd, centre, sol, keys):
    return {"round": rnd, "centre": {v.key: v.x(float(c)) for v, c in zip(keys, centre)},
            "estimate": {v.key: v.x(float(c)) for v, c in zip(keys, sol["u"])}}


def per_packing_values(evals, key: Vary, target: Target, centre_u: float, radius: float, k: int) -> list:
    """In one dimension: the root of each packing's own local line (the same evaluations, one packing
    at a time) -- the calibrated value each packing alone would give."""
    out = []
    for j in range(k):
        es = _near(evals, np.array([centre_u]), radius, lambda e: len(e.values.get(target.metric, [])) > j
                   and e.values[target.metric][j] is not None, 3)
        if len(es) < 2:
            out.append(None)
            continue
        u = np.array([float(e.u[0]) for e in es])
        y = np.array([e.values[target.metric][j] for e in es])
        g, c = np.polyfit(u - centre_u, y, 1)
        out.append(key.x(centre_u + (target.value - c) / g) if g != 0 else None)
    return out


def result_dict(evals, rounds, final, keys, targets, k, status) -> dict:
    d = len(keys)
    out = {"status": status, "packings": k, "budget_used": len(evals),
           "targets": [{"metric": t.metric, "value": t.value, "sigma": t.sigma, "text": t.text} for t in targets],
           "vary": [{"key": v.key, "lo": v.lo, "hi": v.hi, "text": v.text} for v in keys],
           "rounds": rounds, "values": None, "evaluations": []}
    for i, e in enumerate(evals):
        out["evaluations"].append({"index": i, "round": e.round, "x": e.x, "runs": e.runs, "note": e.note,
                                   "values": e.values,
                                   "mean": {t.metric: e.mean(t.metric) for t in targets},
                                   "sd": {t.metric: e.sd(t.metric) for t in targets}})
    if final is None:
        return out
    span = np.array([v.hi - v.lo for v in keys])
    cov_x = final["cov_u"] * np.outer(span, span) if final["cov_u"] is not None else None
    from scipy import stats

    dof = min(p["dof"] for p in final["parts"])
    tq = float(stats.t.ppf(0.975, dof)) if math.isfinite(dof) else 1.959963984540054
    vals = {}
    beyond = []
    for j, v in enumerate(keys):
        xv = v.x(float(final["u"][j]))
        sd = float(math.sqrt(cov_x[j, j])) if cov_x is not None else None
        vals[v.key] = {"value": xv, "uncertainty": sd, "dof": dof,
                       "interval_95": [xv - tq * sd, xv + tq * sd] if sd is not None else None}
        if final["raw_u"][j] < -1e-9 or final["raw_u"][j] > 1 + 1e-9:
            beyond.append(v.key)
    # with a flat target the fit's solution is not a position to trust: "widen --vary" would mislead
    at_bound = beyond if not final.get("flat") else []
    out["values"] = vals
    out["beyond_range"] = beyond
    out["covariance"] = cov_x.tolist() if cov_x is not None else None
    out["determined"] = final["determined"]
    out["at_bound"] = at_bound
    out["flat"] = final.get("flat", [])
    out["error_budget"] = []
    for t, p in zip(targets, final["parts"]):
        slope_x = (np.asarray(p["slope_u"]) / span).tolist()
        item = dict(p, slope=slope_x)
        if d == 1 and slope_x[0] != 0:
            g = abs(slope_x[0])
            item["contribution"] = {"packings": p["se_packings"] / g, "fit": p["se_fit"] / g,
                                    "target": p["sigma_target"] / g}
        item.pop("slope_u")
        out["error_budget"].append(item)
    if d == 1 and len(targets) == 1:
        out["per_packing"] = per_packing_values(evals, keys[0], targets[0], float(final["u"][0]),
                                                final.get("radius_u", np.inf), k)
    notes = []
    if not final["determined"]:
        notes.append("the targets do not fix every varied key (fewer independent targets than keys, or a flat "
                     "response): the values are the smallest change that meets them, without a finite uncertainty")
    for p in final["parts"]:
        if not p["flat"]:
            continue
        band = 2.0 * math.sqrt(p["se_packings"] ** 2 + p["sigma_target"] ** 2)
        t = next(t for t in targets if t.metric == p["metric"])
        near = [e for e in evals if e.mean(t.metric) is not None and abs(e.mean(t.metric) - t.value) <= band]
        span = {v.key: [min(e.x[v.key] for e in near), max(e.x[v.key] for e in near)] for v in keys} if near else {}
        out.setdefault("consistent", {})[t.metric] = span
        notes.append(f"{t.metric} is flat within the noise near the answer (its slope is within its 95 % interval of "
                     "0): this target does not determine the value; "
                     + ("the candidates whose mean lies within 2 sd of the target span "
                        + ", ".join(f"{k} {a:.4g} to {b:.4g}" for k, (a, b) in span.items()) if span
                        else "no candidate's mean lies within 2 sd of it"))
    if final.get("clipped") and not final.get("flat") and not at_bound:
        notes.append("the last step was longer than the fit's neighbourhood and was cut to it: the value is where "
                     "the evaluations end, not a solution; raise --budget")
    if at_bound:
        notes.append(f"the solution lies beyond the range of {', '.join(at_bound)}: the value is the range's end; "
                     "widen --vary")
    elif beyond:
        flat = final["flat"]
        notes.append(f"the fit puts {', '.join(beyond)} beyond the range searched, but {', '.join(flat)} "
                     f"{'is' if len(flat) == 1 else 'are'} flat near the answer, so that place is not determined: "
                     "the value is the range's end; widening --vary helps only if another target moves with it")
    wide = [v.key for v in keys if vals[v.key]["interval_95"] and v.key not in at_bound
            and (vals[v.key]["interval_95"][0] < v.lo or vals[v.key]["interval_95"][1] > v.hi)]
    if wide:
        notes.append(f"the 95 % interval of {', '.join(wide)} reaches beyond the range searched: the surface there "
                     "is extrapolated")
    out["notes"] = notes
    return out


# ----------------------------------------------------------------------------------------------
# the DEM evaluator


PACKING_KEYS = ("packing.", "wall", "slope", "domain", "grain_scale", "scene.shape", "scene.thickness")


def _changes_packing(key: str) -> bool:
    return any(key == p.rstrip(".") or key.startswith(p) for p in PACKING_KEYS)


def _point_changes(base, key, value):
    from . import sweep

    try:
        return sweep.special_changes(base, key, value)
    except sweep.SweepError as exc:
        raise CalibrationError(str(exc)) from None


class DemEvaluator:
    """Runs candidates on the K packings (one process each, the sweep's pool) and reads the target
    metrics back."""

    def __init__(self, base, out: Path, keys, targets, seeds, jobs, engine="ref", options=None, force=False,
                 stream=None):
        from . import packing, particles

        self.base, self.out, self.keys, self.targets = base, out, keys, targets
        self.seeds, self.jobs, self.engine = list(seeds), jobs, engine
        self.options, self.force = dict(options or {}), force
        self.stream = sys.stdout if stream is None else stream
        # frozen packings need the run folder to hold its packing file under the scene's name for it:
        # the reference engine copies it into inputs/; the external engines' folders do not, so they
        # share the packing seeds instead (each candidate settles its own packing from the same seed)
        self.frozen = (not any(_changes_packing(v.key) for v in keys) and packing.needs_settling(base)
                       and engine == "ref")
        self.explicit = base.packing.file is not None
        self.crn = "packings" if (self.frozen or self.explicit) else "seeds"
        self.files = {}
        (out / "scenes").mkdir(parents=True, exist_ok=True)
        if self.explicit and len(self.seeds) > 1:
            raise CalibrationError(f"{base.label}: the packing is explicit (packing.file): there is one packing, "
                                   "so --seeds must be 1")
        # the packings go to DIR/scenes/inputs/ and the candidates name them "inputs/<file>": the
        # reference engine copies a scene's packing file into its run's inputs/, so the scene a run
        # folder holds (result.json's scene_raw, read with the run folder as its place) finds it there
        if self.explicit:
            rel = f"inputs/{Path(base.packing.file).name}"
            dest = out / "scenes" / rel
            text = Path(base.packing.file).read_text()
            if not dest.is_file() or dest.read_text() != text:
                fileio.atomic_write_text(dest, text)
            self.files = {s: rel for s in self.seeds}
        elif self.frozen:
            self._settle()
            for s in self.seeds:
                p = packing.initial(base, s, progress=False)
                rel = f"inputs/packing-seed-{s}.csv"
                dest = out / "scenes" / rel
                text = particles.csv_text(p)
                if not dest.is_file() or dest.read_text() != text:
                    fileio.atomic_write_text(dest, text)
                self.files[s] = rel

    def _settle(self):
        """Settle the base scene's K packings in parallel (kept in its packing cache)."""
        from . import packing, workers

        todo = [s for s in self.seeds if packing.cached(self.base, s, look_only=True) is None]
        if not todo:
            return
        print(f"settling {len(todo)} packings of {self.base.label}", file=self.stream, flush=True)
        if self.jobs == 1:
            for s in todo:
                packing.initial(self.base, s, progress=False)
            return
        with workers.pool(min(self.jobs, len(todo))) as pool:
            for f in [pool.submit(_settle_one, self.base.raw, str(self.base.path), s) for s in todo]:
                f.result()

    def scene(self, x: dict, seed: int):
        from . import validate

        sc = self.base
        try:
            for key, value in x.items():
                sc = sc.with_changes(_point_changes(sc, key, value))
        except SceneError as exc:
            raise CalibrationError(f"candidate {_label(x)}: {exc}") from None
        if seed in self.files:
            raw = dict(sc.raw)
            raw["packing"] = {"file": self.files[seed], "settle": False}
            path = self.out / "scenes" / f"{_label(x)},seed-{seed}.toml"
            validate.write_scene(raw, path, header="# a calibration candidate (runout calibrate)")
            return scene_mod.load(path)
        path = self.out / "scenes" / f"{_label(x)}.toml"
        validate.write_scene(sc.raw, path, header="# a calibration candidate (runout calibrate)")
        return scene_mod.load(path)

    def __call__(self, evals):
        from . import sweep

        tasks, where = [], []
        for e in evals:
            for j, s in enumerate(self.seeds):
                sc = self.scene(e.x, s)
                t = sweep.Task(label=_label(e.x), seed=s, run_dir=str(self.out / "runs" / _label(e.x) / f"seed-{s}"),
                               raw=sc.raw, path=str(sc.path), engine=self.engine, options=self.options,
                               force=self.force)
                tasks.append(t)
                where.append((e, j))
        print(f"calibrate: {len(evals)} candidates x {len(self.seeds)} packings: "
              + "; ".join(_label(e.x) for e in evals), file=self.stream, flush=True)
        rows = sweep.execute_tasks(tasks, self.jobs, self.stream)
        for e in evals:
            e.values = {t.metric: [None] * len(self.seeds) for t in self.targets}
            e.runs = [None] * len(self.seeds)
        for (e, j), t, row in zip(where, tasks, rows):
            e.runs[j] = {"run_dir": t.run_dir, "seed": t.seed, "status": row.get("status"), "stop": row.get("stop")}
            for tg in self.targets:
                e.values[tg.metric][j] = metric_value(row, t.run_dir, tg.metric)
        for e in evals:
            missing = sum(v is None for vs in e.values.values() for v in vs)
            if missing:
                e.note = f"{missing} packing-metric values did not count (run not ok, or not at rest for a deposit metric)"


def _settle_one(raw, path, seed):
    from . import packing

    packing.initial(scene_mod.from_dict(raw, path), seed, progress=False)
    return seed


def metric_value(row, run_dir, metric: str):
    """A run's value of a target metric, or None where it does not count: the run did not end ok, or
    (a metric of the final deposit) it did not come to rest."""
    from . import validate
    from .analysis import verdicts

    if row.get("status") != "ok" or not row.get("usable", False):
        return None
    if metric in validate.COLLAPSE_METRICS:
        if not row.get("at_rest"):
            return None
        m = validate.measure(run_dir, (row.get("scalars") or {}).get("front_q95"))
        v = m.get(validate.COLLAPSE_METRICS[metric][0])
        return float(v) if v is not None else None
    try:
        deposit = verdicts.metric_info(metric).deposit
    except (KeyError, AttributeError):
        deposit = True
    if deposit and not row.get("at_rest"):
        return None
    v = (row.get("scalars") or {}).get(metric)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _label(x: dict) -> str:
    text = ",".join(f"{k}={v:.8g}" for k, v in x.items())
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)[:200]


# ----------------------------------------------------------------------------------------------
# the command


def calibrate(scene_path, targets, keys, out_dir, seeds: int = 3, first_seed=None, jobs=None, budget: int = BUDGET,
              fixed=None, engine: str = "ref", options=None, force: bool = False, stream=None) -> dict:
    """Calibrate ``keys`` ([Vary]) of the scene at ``scene_path`` to ``targets`` ([Target]) on ``seeds``
    packings; writes OUT/calibration.json (after every round) and OUT/calibration.png; returns the
    JSON's dict."""
    from . import sweep

    stream = sys.stdout if stream is None else stream
    out = Path(out_dir)
    studyfolder.claim_study_folder(out, "calibration", ("scenes", "runs", "calibration.json", "calibration.png"),
                                 also_ours=lambda p: studyfolder.json_says(p / "calibration.json", "method",
                                                                        "local linear response surface"))
    t0 = time.perf_counter()
    if not targets:
        raise CalibrationError("nothing to calibrate to: give --target METRIC=VALUE[±SIGMA]")
    if not keys:
        raise CalibrationError("nothing to vary: give --vary KEY=LO:HI")
    if len({v.key for v in keys}) != len(keys):
        raise CalibrationError("--vary: a key is given twice")
    if len({t.metric for t in targets}) != len(targets):
        raise CalibrationError("--target: a metric is given twice")
    if budget < len(initial_design(len(keys))) + 1:
        raise CalibrationError(f"--budget {budget}: at least {len(initial_design(len(keys))) + 1} evaluations "
                               f"for {len(keys)} varied key(s)")
    base = sweep.load_base(scene_path, out)
    if fixed:
        try:
            base = base.with_changes(fixed)
        except SceneError as exc:
            raise CalibrationError(f"--set: {exc}") from None
    for v in keys:                        # both ends must be valid scenes before anything runs
        for x in (v.lo, v.hi):
            try:
                base.with_changes(_point_changes(base, v.key, x))
            except SceneError as exc:
                raise CalibrationError(f"--vary {v.text}: {exc}") from None
    if base.packing.file is None and base.packing.settle:
        from . import packing

        problem = packing.cache_problem(base)
        if problem:
            raise CalibrationError(f"packing cache: {problem}; set RUNOUT_CACHE to a folder you can write")
    first_seed = base.packing.seed if first_seed is None else int(first_seed)
    seed_list = [first_seed + i for i in range(seeds)]
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    # a base scene given as a template lives in OUT/scenes/ (sweep.load_base); a file stays where it is,
    # its packing cache beside it
    ev = DemEvaluator(base, out, keys, targets, seed_list, jobs, engine, options, force, stream)
    meta = {"scene": str(base.path), "scene_name": base.name, "engine": engine, "seeds": seed_list, "jobs": jobs,
            "fixed": dict(fixed or {}), "common_random_numbers": ev.crn, "budget": budget,
            "method": "local linear response surface, Gauss-Newton steps, common random numbers (toolkit.calibrate)",
            "command": sweep.command_line()}

    def log(msg):
        print(f"calibrate: {msg}", file=stream, flush=True)

    evaluate = ev
    def on_round(partial):
        partial.update(meta)
        fileio.write_json(out / "calibration.json", partial)

    result = calibrate_core(evaluate, keys, targets, len(seed_list), budget=budget, log=log, on_round=on_round)
    result.update(meta)
    result["wall_seconds"] = time.perf_counter() - t0
    fileio.write_json(out / "calibration.json", result)
    try:
        result["plot"] = str(plot(result, out / "calibration.png"))
        fileio.write_json(out / "calibration.json", result)
    except Exception as exc:  # noqa: BLE001 -- a plot must not lose the calibration; say why
        print(f"calibrate: the plot failed ({type(exc).__name__}: {exc})", file=stream)
    return result


def summary_lines(result) -> list:
    lines = [f"status: {result['status']} ({result['budget_used']} evaluations x {result['packings']} packings, "
             f"common {result.get('common_random_numbers', '?')})"]
    for k, v in (result.get("values") or {}).items():
        u = v["uncertainty"]
        lines.append(f"{k} = {v['value']:.4g}" + (f" ± {u:.2g} (1 sd; 95 %: {v['interval_95'][0]:.4g} to "
                                                  f"{v['interval_95'][1]:.4g})" if u is not None else " (not determined)"))
    for n in result.get("notes", []):
        lines.append(f"note: {n}")
    return lines


def plot(result, path) -> Path:
    """Each target metric against each varied key: every packing's value (one line per packing: the
    common random numbers), the means, the target band and the calibrated value with its band."""
    from .plot import _mpl

    plt = _mpl()
    targets, keys = result["targets"], result["vary"]
    nt, nk = len(targets), len(keys)
    fig, axes = plt.subplots(nt, nk, figsize=(5.2 * nk, 3.8 * nt), squeeze=False)
    evals = result["evaluations"]
    vals = result.get("values") or {}
    for i, t in enumerate(targets):
        for j, v in enumerate(keys):
            ax = axes[i][j]
            xs = np.array([e["x"][v["key"]] for e in evals])
            order = np.argsort(xs)
            per = np.array([[np.nan if y is None else y for y in e["values"].get(t["metric"], [])] for e in evals], float)
            if per.size:
                for s in range(per.shape[1]):
                    ax.plot(xs[order], per[order, s], "-", color=f"C{s % 10}", lw=0.6, alpha=0.5)
                    ax.plot(xs[order], per[order, s], ".", color=f"C{s % 10}", ms=4, alpha=0.7)
                mean = np.nanmean(per, axis=1)
                ax.plot(xs[order], mean[order], "ko", ms=5, label="mean over the packings")
                for e, x_, m_ in zip(evals, xs, mean):
                    ax.annotate(str(e["index"]), (x_, m_), fontsize=6, xytext=(3, 3), textcoords="offset points")
            ax.axhline(t["value"], color="C3", lw=1, label=f"target {t['value']:.4g}")
            if t["sigma"] > 0:
                ax.axhspan(t["value"] - t["sigma"], t["value"] + t["sigma"], color="C3", alpha=0.12)
            sol = vals.get(v["key"])
            if sol:
                ax.axvline(sol["value"], color="C2", lw=1.2, label=f"calibrated {sol['value']:.4g}")
                if sol["uncertainty"]:
                    ax.axvspan(sol["value"] - sol["uncertainty"], sol["value"] + sol["uncertainty"], color="C2", alpha=0.15)
            ax.set_xlabel(v["key"])
            ax.set_ylabel(t["metric"])
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle("Calibration: thin lines join each packing's values (the same packings at every candidate);\n"
                 "black: their mean, numbered in the order evaluated", fontsize=8)
    fig.tight_layout()
    with fileio.atomic_path(path, suffix=".part.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)
