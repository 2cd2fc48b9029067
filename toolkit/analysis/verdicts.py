"""The metrics a comparison judges, and the verdicts on them.

:data:`METRICS` is the catalogue: every scalar metric of a run with its unit, role (the headline or
the secondary family, or descriptive) and default tolerance (docs/results.md lists them). :func:`judge_pair` turns two groups
of runs into one verdict per judged metric -- equivalent, differ or inconclusive -- by the difference
of the means and its confidence interval (Welch's t, or the paired t where both groups ran the same
packings), two one-sided tests against the tolerance, and Holm's adjustment within each family of the
pair's metrics (:mod:`toolkit.stats`). :func:`group_stats` is the one implementation of a group's statistics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import stats as S
from ..errors import RunoutError


@dataclass(frozen=True)
class Metric:
    key: str
    unit: str
    what: str
    role: str                 # headline | secondary | descriptive: the family it is judged in, or never judged
    tolerance: tuple | None   # ("rel", fraction of the reference mean) | ("abs", in the unit) | None
    deposit: bool = True      # read from the final state: final only for a run at rest
    scale: str | None = None  # a relative tolerance is a fraction of this metric's reference mean (default: its own)


# Every scalar metric of a run, in two judged families and one shown only. Holm's adjustment runs within a
# family, so the headline answer is not diluted by the many secondary metrics (with one family of 17, a +14
# % change of front_q90 at raw p 0.046 was inconclusive). The headline family is four mass-based measures of
# four aspects of a runout, each robust to a handful of grains: how far the bulk went (front_q90), how far
# its centre went (com_travel, the energy line), the mobility ratio used in practice (h_over_l) and the
# deposit's shape (deposit_area: a change that keeps the fronts but thins or piles the deposit). secondary:
# every other judged metric -- the other fronts and depths, which repeat those four in part, segregation,
# and the energies and times, which describe the flow rather than the runout. descriptive: shown with its
# difference and interval, never judged (a single grain decides it, or it repeats a judged one). `runout
# compare --metrics A,B,...` declares another headline family. Tolerances are what a verification would call
# the same: a few per cent for fronts and travel, more for depths and energies whose seed scatter is larger;
# absolute for fractions and ratios near 1. The fronts' relative tolerance is a fraction of the runout
# (front_q95): measured from the release, front_q50 sits near zero where half the mass stays behind a gate,
# and a fraction of itself would demand sub-grain agreement.
METRICS = (
    Metric("front_q50", "m", "front of 50 % of the deposited mass, along the path from the release", "secondary",
           ("rel", 0.05), scale="front_q95"),
    Metric("front_q90", "m", "front of 90 % of the deposited mass", "headline", ("rel", 0.05), scale="front_q95"),
    Metric("front_q95", "m", "front of 95 % of the deposited mass", "secondary", ("rel", 0.05), scale="front_q95"),
    Metric("com_travel", "m", "travel of the deposited mass's centre along the path", "headline", ("rel", 0.05)),
    Metric("h_over_l", "-", "H/L: top of the released mass to the bed under the q95 front", "headline", ("rel", 0.05)),
    Metric("deposit_length", "m", "extent of the central 90 % of the mass (q95 - q05 front)", "secondary", ("rel", 0.05),
           scale="front_q95"),
    Metric("deposit_area", "m^2", "area under the deposit's surface where it is >= half a diameter of solid thick",
           "headline", ("rel", 0.10)),
    Metric("depth_max", "m", "largest deposit depth", "secondary", ("rel", 0.10)),
    Metric("depth_mean", "m", "mean deposit depth over the deposit", "secondary", ("rel", 0.10)),
    Metric("mass_behind_release", "-", "fraction of the deposited mass behind the release", "secondary", ("abs", 0.03)),
    Metric("com_h_over_l", "-", "drop of the centre of mass over its horizontal travel", "secondary", ("rel", 0.05)),
    Metric("upper_over_lower", "-", "mean radius, upper / lower third of the deposit", "secondary", ("abs", 0.05)),
    Metric("front_over_tail", "-", "mean radius, front / rear third of the deposit", "secondary", ("abs", 0.05)),
    Metric("potential_released", "J", "potential energy released", "secondary", ("rel", 0.05)),
    Metric("kinetic_peak", "J", "peak kinetic energy", "secondary", ("rel", 0.10), deposit=False),
    Metric("t_kinetic_peak", "s", "time of the kinetic-energy peak", "secondary", ("rel", 0.10), deposit=False),
    Metric("time_to_rest", "s", "time to rest (kinetic energy below 1 % of its peak)", "secondary", ("rel", 0.15)),
    Metric("front_q99", "m", "front of 99 % of the mass (a handful of grains)", "descriptive", ("rel", 0.05), scale="front_q95"),
    Metric("travel_angle", "deg", "travel angle atan(h_over_l)", "descriptive", ("rel", 0.05)),
    Metric("front_x_deposit", "m", "x of the end of the continuous deposit (first gap)", "descriptive", None),
    Metric("front_x_p99", "m", "x of the 99th-percentile grain edge", "descriptive", None),
    Metric("front_x", "m", "x of the farthest grain edge", "descriptive", None),
    Metric("front_travel", "m", "travel in x of the 99th-percentile grain edge", "descriptive", None),
    Metric("along_path", "m", "travel along the path of the 99th-percentile grain", "descriptive", None),
    Metric("h_over_l_deposit_end", "-", "H/L to the end of the continuous deposit", "descriptive", None),
    Metric("com_dx", "m", "centre-of-mass displacement in x", "descriptive", None),
    Metric("com_dy", "m", "centre-of-mass displacement in y", "descriptive", None),
    Metric("x_head_start", "m", "start of the deposit's head (last 20 % of its area)", "descriptive", None),
    Metric("lost", "-", "grains that left the domain", "descriptive", None),
)
MASS_FRACTION = "mass_fraction:"   # + a path curve's id: the deposited mass ahead of the release on it
MASS_FRACTION_TOLERANCE = ("abs", 0.03)
UNITS = {m.key: m.unit for m in METRICS}
ALPHA = S.ALPHA


def metric_info(key: str) -> Metric:
    """The :class:`Metric` of a key, the per-curve mass fractions included."""
    for m in METRICS:
        if m.key == key:
            return m
    if key.startswith(MASS_FRACTION):
        curve = key[len(MASS_FRACTION):]
        return Metric(key, "-", f"fraction of the deposited mass ahead of the release on '{curve}'", "secondary",
                      MASS_FRACTION_TOLERANCE)
    raise KeyError(key)


def parse_tolerance(spec: str) -> tuple[str, tuple]:
    """``METRIC=5%`` (a percentage of the reference group's mean) or ``METRIC=0.002`` (absolute, in
    the metric's unit) -> (metric, ("rel" | "abs", value))."""
    key, sep, val = spec.partition("=")
    key, val = key.strip(), val.strip()
    if not sep or not key or not val:
        raise RunoutError(f"--tolerance {spec}: expected METRIC=VALUE (e.g. front_q50=5% or depth_max=0.002)")
    judged = [m.key for m in METRICS if m.role != "descriptive"]
    if key not in judged and not key.startswith(MASS_FRACTION):
        import difflib

        near = difflib.get_close_matches(key, judged, n=1)
        raise RunoutError(f"--tolerance {spec}: '{key}' is not a judged metric"
                          + (f" (did you mean '{near[0]}'?)" if near else "") + f"; judged: {', '.join(judged)}, "
                          f"{MASS_FRACTION}<curve>")
    rel = val.endswith("%")
    try:
        x = float(val[:-1] if rel else val)
    except ValueError:
        raise RunoutError(f"--tolerance {spec}: '{val}' is not a number (or a percentage like 5%)") from None
    if not (x >= 0 and math.isfinite(x)):
        raise RunoutError(f"--tolerance {spec}: must be a finite number >= 0")
    return key, ("rel", x / 100.0) if rel else ("abs", x)


def tolerance_text(tol, scale=None) -> str:
    if tol is None:
        return "-"
    kind, v = tol
    if kind == "abs":
        return f"{v:g}"
    return f"{100 * v:g} %" + (f" of {scale}" if scale else "")


def tolerance_spec(key, tolerances):
    mi = metric_info(key)
    return tolerances.get(key, mi.tolerance), mi.scale


# ----------------------------------------------------------------------------------------------
# statistics and verdicts


def group_stats(values, tol: float = 0.0) -> dict:
    """One group's statistics of one metric: ``mean``, ``sd`` (sample standard deviation, ddof 1;
    None for one run), ``min``, ``max``, ``n`` over the values that are numbers, the ``values`` as
    given, and ``clusters`` (:func:`toolkit.stats.clusters` with gaps narrower than ``tol`` ignored).
    The one implementation of group statistics: the comparison and the sweep tables use it."""
    v = np.asarray([x for x in values if _number(x)], float)
    out = {"mean": None, "sd": None, "min": None, "max": None, "n": int(len(v)), "values": list(values)}
    if len(v):
        out.update(mean=float(v.mean()), sd=float(v.std(ddof=1)) if len(v) > 1 else None,
                   min=float(v.min()), max=float(v.max()))
    out["clusters"] = S.clusters(v, tol)
    return out


def _number(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and math.isfinite(x)


def resolve_tolerance(spec, mean_a, mean_b=None):
    """Absolute tolerance (the metric's unit) of a ("rel" | "abs", value) spec: relative ones are a
    fraction of |mean_a| (the reference group's mean of the metric or of its scale metric; mean_b's
    when the reference has none)."""
    if spec is None:
        return None
    kind, v = spec
    if kind == "abs":
        return float(v)
    scale = mean_a if mean_a is not None else mean_b
    return None if scale is None else float(v) * abs(scale)


def group_mean(rms, key):
    vals, _ = metric_values(rms, key)
    return float(np.mean(list(vals.values()))) if vals else None


def _packing_keys(rms) -> dict:
    """{seed: what identifies the packing a run started from} of a group's runs."""
    from .. import packing

    out = {}
    for rm in rms:
        try:
            key = packing.packing_key(rm.scene, int(rm.seed)) if rm.scene is not None else None
        except (TypeError, ValueError):
            key = None
        out.setdefault(rm.seed, []).append(key or f"{rm.scene_sha256}:{rm.seed}")
    return out


def paired_seeds(rms_a, rms_b) -> list | None:
    """The seeds both groups ran from the same settled packing, run by run (each seed once per group,
    the same seeds in both, the same packing cache key: the same scene apart from its run and release
    keys), sorted; None when the groups are not paired."""
    ka, kb = _packing_keys(rms_a), _packing_keys(rms_b)
    if set(ka) != set(kb) or any(len(v) != 1 for v in (*ka.values(), *kb.values())):
        return None
    if any(ka[s] != kb[s] for s in ka):
        return None
    return sorted(ka, key=str)


def metric_values(rms, key):
    """(values, dropped) of a metric over a group: a run's value counts when it is usable and, for a
    deposit metric, at rest."""
    deposit = metric_info(key).deposit
    vals, dropped = {}, []
    for rm in rms:
        if deposit and not rm.deposit_final:
            dropped.append(rm)
            continue
        v = rm.scalars.get(key)
        if _number(v):
            vals[rm.seed if rm.seed is not None else str(rm.path)] = float(v)
    return vals, dropped


FAMILIES = ("headline", "secondary")
HEADLINE_FAMILY = tuple(m.key for m in METRICS if m.role == "headline")


def family_of(key: str, headline=None) -> str | None:
    """The family ``key`` is judged in: "headline" (``headline``, the metrics a user's question names,
    else :data:`HEADLINE_FAMILY`), "secondary", or None for a descriptive metric."""
    role = metric_info(key).role
    if role == "descriptive":
        return None
    return "headline" if key in (HEADLINE_FAMILY if headline is None else headline) else "secondary"


def check_headline(keys) -> tuple:
    """A headline family a user names (``--metrics``): judged metrics, known, at least one."""
    keys = tuple(dict.fromkeys(k.strip() for k in keys if k.strip()))
    if not keys:
        raise RunoutError("--metrics: name at least one metric (e.g. --metrics front_q90,com_travel)")
    for k in keys:
        try:
            role = metric_info(k).role
        except KeyError:
            import difflib

            near = difflib.get_close_matches(k, [m.key for m in METRICS], 1)
            raise RunoutError(f"--metrics: no metric '{k}'" + (f" (did you mean {near[0]}?)" if near else "")) from None
        if role == "descriptive":
            raise RunoutError(f"--metrics: {k} is descriptive (a grain or two decide it): it is never judged")
    return keys


def judge_pair(rms_a, rms_b, keys, tolerances=None, alpha: float = ALPHA, headline=None) -> dict:
    """Verdicts of group b against the reference group a on each metric of ``keys``.

    Returns ``rows`` (one per judged metric, in the order of ``keys``, each with its ``family``),
    ``descriptive`` (the same numbers without a verdict), ``paired`` (whether the paired test was used),
    ``dropped`` (runs left out and why), ``holm`` ({family: how many p-values Holm's adjustment counted
    in it}: Holm runs within each family) and ``holm_m`` (the headline family's). ``headline``: the
    metrics of the headline family (default :data:`HEADLINE_FAMILY`)."""
    tolerances = dict(tolerances or {})
    seeds = paired_seeds(rms_a, rms_b)
    rows, desc = [], []
    for key in keys:
        mi = metric_info(key)
        va, _ = metric_values(rms_a, key)
        vb, _ = metric_values(rms_b, key)
        paired = seeds is not None
        if paired:
            common = [s for s in seeds if s in va and s in vb]
            a = np.array([va[s] for s in common])
            b = np.array([vb[s] for s in common])
        else:
            a, b = np.array(list(va.values())), np.array(list(vb.values()))
        spec, scale = tolerance_spec(key, tolerances)
        ma = float(a.mean()) if len(a) else None
        mb = float(b.mean()) if len(b) else None
        if scale:
            tol = resolve_tolerance(spec, group_mean(rms_a, scale), group_mean(rms_b, scale))
        else:
            tol = resolve_tolerance(spec, ma, mb)
        ga, gb = group_stats(list(a), tol or 0.0), group_stats(list(b), tol or 0.0)
        row = {"metric": key, "unit": mi.unit, "what": mi.what, "role": mi.role, "family": family_of(key, headline),
               "test": None,
               "n_a": len(a), "n_b": len(b), "mean_a": ma, "mean_b": mb, "sd_a": ga["sd"], "sd_b": gb["sd"],
               "difference": (mb - ma) if ma is not None and mb is not None else None,
               "interval": None, "interval_tost": None, "tolerance": tol, "tolerance_spec": tolerance_text(spec, scale),
               "p": None, "p_adjusted": None, "p_tost": None, "packings_needed": None, "flags": [], "note": ""}
        for label, g in (("reference group", ga), ("compared group", gb)):
            c = g["clusters"]
            if c.get("split"):
                row["flags"].append(f"clusters in the {label}: {c['note']}")
            elif not c.get("checked") and g["n"] > 0:
                row["flags"].append(f"{label}: {c['note']}")
        if len(a) >= 2 and len(b) >= 2:
            d = S.difference(a, b, paired=paired, alpha=alpha)
            row.update(test=d["test"], difference=float(d["estimate"]), se=float(d["se"]), df=float(d["df"]),
                       interval=[float(d["low"]), float(d["high"])], p=float(d["p"]))
            if tol is not None:
                e = S.tost(d["estimate"], d["se"], d["df"], tol, alpha)
                row.update(p_tost=float(e["p"]), interval_tost=[float(e["low"]), float(e["high"])])
            if paired:
                row["sd_difference"] = float(np.std(b - a, ddof=1))
        elif row["difference"] is not None:
            row["note"] = "a group has fewer than 2 runs: no scatter to judge against (run --seeds K, K >= 2)"
        else:
            row["note"] = "not measured in both groups"
        (rows if mi.role != "descriptive" else desc).append(row)
    holm_m = {}
    for fam in FAMILIES:
        members = [r for r in rows if r["family"] == fam]
        pv = np.array([r["p"] if r["p"] is not None else np.nan for r in members])
        adj = S.holm(pv) if len(pv) else pv
        holm_m[fam] = int(np.isfinite(pv).sum())
        for r, pa in zip(members, adj):
            if np.isfinite(pa):
                r["p_adjusted"] = float(pa)
    for r in rows:
        m = holm_m[r["family"]]
        split = any(f.startswith("clusters") for f in r["flags"])
        if r["p"] is None:
            r["verdict"] = "inconclusive"
            continue
        if r["tolerance"] is None:
            r["verdict"] = "inconclusive"
            r["note"] = ("a relative tolerance of a zero mean: give an absolute one "
                         f"(--tolerance {r['metric']}=VALUE)")
            continue
        r["verdict"] = str(S.verdict(r["p_adjusted"], r["difference"], r["tolerance"],
                                     r["p_tost"] if r["p_tost"] is not None else 1.0, alpha, split))
        if split:
            r["note"] = "a group falls into separate clusters: its mean is no summary, so no verdict"
        elif r["verdict"] == "inconclusive":
            sd_d = r.get("sd_difference")
            n, how = S.packings_to_settle(
                r["difference"], r["se"], r["df"], r["tolerance"], r["sd_a"], r["sd_b"], alpha, max(m, 1),
                paired=seeds is not None, sd_d=sd_d, start=max(r["n_a"], r["n_b"]) + 1)
            r["packings_needed"] = n if how == "predicted" else None
            r["packings_at_least"] = n if how == "at_least" else None
            if how == "predicted":
                r["note"] = f"about {n} packings per group would settle it"
            elif n is not None:
                r["note"] = (f"at least {n} packings per group, perhaps no number: the difference's "
                             f"{100 * S.SETTLE_INTERVAL:g} % interval reaches the tolerance")
            else:
                r["note"] = f"the difference sits at the tolerance: more than {S.MAX_PACKINGS} packings per group"
    dropped = []
    deposit_keys = [k for k in keys if metric_info(k).deposit]
    for label, rms in (("reference", rms_a), ("group", rms_b)):
        for rm in rms:
            if not rm.deposit_final and deposit_keys:
                dropped.append({"run": str(rm.path), "side": label, "engine": rm.engine, "seed": rm.seed,
                                "stop": rm.stop, "metrics": "deposit", "reason": rm.why})
    return {"rows": rows, "descriptive": desc, "paired": seeds is not None, "paired_seeds": seeds,
            "dropped": dropped, "holm_m": holm_m["headline"], "holm": holm_m, "alpha": alpha,
            "headline_family": [r["metric"] for r in rows if r["family"] == "headline"]}


def _seed_order(seed):
    return (0, int(seed), "") if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) else (1, 0, str(seed))


def look_groups(rms_a, rms_b, n: int):
    """The runs of each group a look at ``n`` packings judges: the first ``n`` of the seeds both groups ran
    (seed order: the order the rounds ran them), or, for groups that share no seed, each group's first
    ``n``. Returns (runs of a, runs of b) or None when a group has fewer than ``n`` there."""
    sa = {rm.seed for rm in rms_a}
    sb = {rm.seed for rm in rms_b}
    common = sorted(sa & sb, key=_seed_order)
    if common:
        take_a = take_b = set(common[:n])
        if len(common) < n:
            return None
    else:
        oa, ob = sorted(sa, key=_seed_order), sorted(sb, key=_seed_order)
        if min(len(oa), len(ob)) < n:
            return None
        take_a, take_b = set(oa[:n]), set(ob[:n])
    return [rm for rm in rms_a if rm.seed in take_a], [rm for rm in rms_b if rm.seed in take_b]


def judge_looks(rms_a, rms_b, keys, design, tolerances=None, headline=None) -> dict:
    """Verdicts of group b against group a judged as a group-sequential study
    (:class:`toolkit.analysis.sequential.Design`): at each look the design reaches with these runs, on
    the first packings of both groups (:func:`look_groups`), :func:`judge_pair` at the alpha that look
    newly spends; a metric's first verdict stands. Returns :func:`judge_pair`'s dict for the packings of
    the last look reached (its numbers, intervals at the nominal alpha, are descriptive), the verdicts
    replaced by the design's, each row with ``reached_at`` (packings per group; None: still open),
    ``look_alpha`` and ``looks`` (the verdict at each look), and ``design`` (the looks judged, the
    packings left beyond them). Holding the levels per look keeps both error rates at the design's
    alpha whatever rule stops the study, so families other than the one that decides it are judged the
    same way."""
    judged, standing, per_look = [], {}, {}
    last = None
    for n, level in zip(design.looks, design.levels):
        sub = look_groups(rms_a, rms_b, n)
        if sub is None:
            break
        v = judge_pair(*sub, keys, tolerances, float(level), headline=headline)
        judged.append(n)
        for r in v["rows"]:
            per_look.setdefault(r["metric"], []).append({"n": n, "alpha": float(level), "verdict": r["verdict"]})
            if r["metric"] not in standing and r["verdict"] != "inconclusive":
                standing[r["metric"]] = (r["verdict"], n, float(level))
        last = sub
    sa, sb = {rm.seed for rm in rms_a}, {rm.seed for rm in rms_b}
    ran = len(sa & sb) if sa & sb else min(len(sa), len(sb))
    out = judge_pair(*(last or (rms_a, rms_b)), keys, tolerances, ALPHA, headline=headline)
    for r in out["rows"]:
        r["looks"] = per_look.get(r["metric"], [])
        r["packings_needed"] = r["packings_at_least"] = None
        if r["metric"] in standing:
            verdict, n, level = standing[r["metric"]]
            r.update(verdict=verdict, reached_at=n, look_alpha=level)
            r["note"] = f"reached at {n} packings per group (the look at level {level:.2g}); it stands"
            continue
        r.update(verdict="inconclusive", reached_at=None, look_alpha=None)
        split = any(f.startswith("clusters") for f in r["flags"])
        if not judged:
            r["note"] = (f"fewer than {design.looks[0]} packings in both groups: the design's first look is at "
                         f"{design.looks[0]}")
        elif split:
            r["note"] = "a group falls into separate clusters: its mean is no summary, so no verdict"
        elif design.next_look(judged[-1]) is not None:
            r["note"] = f"open at {judged[-1]} packings per group: the design's next look is at {design.next_look(judged[-1])}"
        else:
            r["note"] = f"still open at the design's last look ({design.max} packings per group): no verdict"
    out["design"] = {**design.as_dict(), "judged_looks": judged, "packings": judged[-1] if judged else 0,
                     "beyond": max(ran - (judged[-1] if judged else 0), 0)}
    out["alpha"] = ALPHA
    return out


def metric_keys(groups) -> list:
    """The metrics of a comparison in report order: :data:`METRICS`, with the per-curve mass
    fractions after mass_behind_release."""
    extra = sorted({k for rms in groups.values() for rm in rms for k in rm.scalars if k.startswith(MASS_FRACTION)})
    out = []
    for m in METRICS:
        out.append(m.key)
        if m.key == "mass_behind_release":
            out += extra
    return out
