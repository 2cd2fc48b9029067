"""Calibration's method, independent of DEM: find the values of a few scene keys that reproduce target
metrics, from noisy evaluations that share their packings.

``evaluate`` maps candidates (:class:`Evaluation`, points u in [0, 1]^d of the keys' ranges) to
per-packing values of each metric; :func:`calibrate_core` fits a local linear response surface through
every evaluation near the current centre (:func:`local_fit`), steps by Gauss-Newton within a trust
region, and stops when the step is below a fraction of the result's uncertainty (the packings' spread
through the local slope, the fit's error and the target's own sigma, with Welch-Satterthwaite degrees
of freedom). :mod:`toolkit.calibrate` runs it on DEM runs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

BUDGET = 12            # evaluations (candidates), each on K packings
GRID = 1e-4            # candidates are rounded to this fraction of each range: clean, reproducible folders
MIN_STENCIL = 0.04     # half-width of a round's stencil, as a fraction of the range: at least ...
MAX_STENCIL = 0.15     # ... and at most
STOP_FRACTION = 0.25   # stop when the step is below this fraction of the uncertainty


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
    from .. import stats as S     # scipy.stats: 0.4 s, paid here, not by every `runout` command's start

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
        dof = S.welch_dof(((se_stat, k - 1), (se_fit, len(used) - d - 1), (t.sigma, math.inf)))
        # a slope within the noise: the line says nothing about where the target is
        tq = float(S.t975(len(used) - d - 1))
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
    if d == 1 and not bracketed and unreachable(evals, targets, sol["parts"], d, []):
        # both ends of the range are measured and the target is beyond them both by more than its
        # noise: more rounds at the end would spend the budget on a known answer
        log("the target lies beyond every candidate's mean by more than its noise: unreachable over this range")
        final = dict(sol, radius_u=np.inf)
        return result_dict(evals, rounds, final, keys, targets, k, "unreachable")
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
    # a target flat within its noise fixes nothing, whatever the rank of its noisy slopes says: the
    # value is then determined only if the other targets fix every key by themselves
    out["determined"] = bool(final["determined"] and determined_without_flat(final["parts"], d))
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
    if not out["determined"]:
        for v in vals.values():
            # no finite uncertainty can be claimed for a value the targets do not fix
            v["uncertainty"], v["interval_95"] = None, None
        out["covariance"] = None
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
    missed = unreachable(evals, targets, final["parts"], d, at_bound)
    if missed:
        # no value to give: the range's end is where the search stopped, not an answer
        out["status"] = "unreachable"
        out["reached"] = missed
        out["nearest"] = {v.key: vals[v.key]["value"] for v in keys}
        out["values"] = None
        searched = ", ".join(f"{v.key} {v.lo:.4g} to {v.hi:.4g}" for v in keys)
        # the other notes are about a value; there is none
        notes = [f"unreachable: {m} = {r['target']:.4g} lies {r['side']} every candidate's mean over {searched} "
                 f"(reached {r['lo']:.4g} to {r['hi']:.4g}, each the mean of {k} packings; the target is farther "
                 f"than 2 standard errors, {r['margin']:.2g}); no value is given" for m, r in missed.items()]
        notes.append("widen --vary, vary another key, or check the target against what this scene can produce")
    out["notes"] = notes
    return out


def determined_without_flat(parts, d: int) -> bool:
    """Whether the targets whose slope stands out of its noise fix all ``d`` keys (their slopes' rank)."""
    rows = [p["slope_u"] for p in parts if not p["flat"]]
    return bool(rows) and int(np.linalg.matrix_rank(np.asarray(rows, float))) == d


def unreachable(evals, targets, parts, d: int, at_bound) -> dict:
    """The targets no candidate came near: {metric: {target, lo, hi, side, margin}}. A target lies
    beyond every candidate's mean by more than twice its standard error (the packings' spread over
    sqrt(K) and the target's own sigma). In one dimension the design holds both ends of the range, so
    that is what the range reaches; in more, only face centres are sampled, so the fit must also put
    the solution beyond the range."""
    if d > 1 and not at_bound:
        return {}
    out = {}
    for t, p in zip(targets, parts):
        means = [e.mean(t.metric) for e in evals if e.mean(t.metric) is not None]
        if not means:
            continue
        if d == 1:
            ends = {round(float(e.u[0]), 6) for e in evals if e.mean(t.metric) is not None}
            if not {0.0, 1.0} <= ends:
                continue        # an end whose runs did not count: the range's reach is not known
        lo, hi = min(means), max(means)
        margin = 2.0 * math.sqrt(p["se_packings"] ** 2 + t.sigma ** 2)
        if t.value < lo - margin or t.value > hi + margin:
            out[t.metric] = {"target": t.value, "sigma": t.sigma, "lo": lo, "hi": hi, "margin": margin,
                             "side": "below" if t.value < lo else "above"}
    return out
