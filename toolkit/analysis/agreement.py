"""Verdicts of a validation: the model's runs against the published law, column by column, and against
themselves at twice the grains across L0 (the resolution check).

**Against the law.** A column's packings each give a measure (the runout (L_inf - L0)/L0 as the papers
define it) at their own settled aspect ratio a; the law gives what the experiments would at that a.
The column's question is whether the model's mean relative misfit, measure / law - 1, lies within a
tolerance of zero (``agrees``: two one-sided tests), beyond it (``differs``: the test that the misfit
lies beyond the tolerance, Holm's step-down over the study's columns) or neither yet
(``inconclusive``). The law
is a fixed curve, not a second sample: the test is the one-sample t of the misfits (the paired t
against zeros), so its standard error is the packings' scatter alone.

The tolerance defaults to :data:`TOLERANCE`, 20 %: the size of the step the published law takes at its
own crossover (at a = 2.3, 1.2 a = 2.76 and 1.9 a^(2/3) = 3.31, +20 % from the linear branch), so in
the crossover band (a from 1.8 to 2.8, where the papers place it) the law itself is known no better
than that; a column whose settled a lies there says so. It is a choice, not a measured scatter of the
experiments (their prefactors, 1.8 or 1.9 at large a, differ by 5 %): a user who needs another gives
``--tolerance``.

**In rounds** (``runout validate collapse --seeds auto[:MAX]``): the columns run the packings of a
group-sequential design's looks (:mod:`toolkit.analysis.sequential`: 3, 5, 8, 12 ...), each look
judges at the alpha it newly spends, a verdict once reached stands, and only the columns still open
run the next round's packings. Holm's family at a look is every column, each with the packings it
has (a settled column's p from the packings that settled it), so each look's chance of a false call
is about its level at most and, by the union bound, the study's about alpha at most (a settled
column's p is conditional on its having settled; the simulations measure the rates that result).
:func:`run_looks` is that loop on simulated misfits, the one tests/test_agreement.py measures the
error rates of; toolkit.validate judges real runs by the same :func:`judge` (through
:func:`judge_columns`, a family each) and holds them by the same rule (:func:`held_rows`).
"""
from __future__ import annotations

import numpy as np

from .. import stats as S
from .laws import LARGE_A, experiment_height, experiment_runout

TOLERANCE = 0.20      # relative: the law's own step at its crossover (see the module's docstring)
CROSSOVER = (1.8, LARGE_A)   # the a over which the papers quote the crossover between the law's branches
HEADLINE = "runout"   # the measure whose verdicts decide the rounds: the papers' own definition
# measure -> (the law it is judged against, what the law is): the headline first; the others are the
# secondary family, judged at each look beside it but never holding a round open
MEASURES = {
    "runout": (experiment_runout, "(L_inf - L0)/L0 against 1.2 a (a <= 2.3), 1.9 a^(2/3) above"),
    "runout_q95": (experiment_runout, "q95 mass front / L0 against the same runout law"),
    "runout_q99": (experiment_runout, "q99 mass front / L0 against the same runout law"),
    "height": (experiment_height, "H_inf/L0 against a (a <= 1), a^(2/5) above"),
}
# Holm runs within a family: the headline decides the rounds, the secondary is judged beside it
FAMILIES = {"headline": (HEADLINE,), "secondary": tuple(k for k in MEASURES if k != HEADLINE)}
WORDS = {"equivalent": "agrees", "differ": "differs", "inconclusive": "inconclusive"}


def misfits(measures, key: str = HEADLINE) -> np.ndarray:
    """The relative misfits measure / law - 1 of a column's runs (``measures``: each run's collapse
    measures, :func:`toolkit.validate.measure`), in the order given; runs without the measure, or
    whose law is zero, are left out (-)."""
    law = MEASURES[key][0]
    out = []
    for m in measures:
        v, a = m.get(key), m.get("aspect")
        if v is None or a is None or not np.isfinite(v) or not np.isfinite(a):
            continue
        expected = float(law(a))
        if expected > 0:
            out.append(v / expected - 1.0)
    return np.asarray(out, float)


def judge(samples, tol: float, level: float) -> dict:
    """The verdicts of a family at one look: ``samples`` one array per column of its relative misfits,
    shape (..., n_c) (the leading axes: independent studies, for simulations); ``tol`` relative (> 0),
    ``level`` the look's alpha. Returns arrays of shape (..., columns): ``verdict`` (equivalent, differ,
    inconclusive), ``estimate`` (the mean misfit), ``low``/``high`` (its 1 - 2 level interval, the one
    the two one-sided tests read), ``p_beyond`` (of a misfit within the tolerance), ``p_holm`` (it
    adjusted over the family), ``p_tost`` and ``n``.

    Both calls hold their error at ``level`` whatever the true misfit: ``equivalent`` by the two
    one-sided tests (a misfit at or beyond the tolerance is called so at most ``level`` of the time);
    ``differ`` where Holm rejects "the misfit lies within +-tol" (the test of a minimum effect: its
    p-value is the chance, at a true misfit of exactly +-tol, of a mean misfit as far out as the one
    seen), so a model inside the tolerance is called differing at most ``level`` of the time, not
    only one exactly on the law. A column of fewer than two packings, or of no scatter at all, has no
    standard error to judge by: inconclusive, and out of Holm's count."""
    from scipy import stats as st

    cols = {k: [] for k in ("estimate", "se", "df", "n")}
    for x in samples:
        x = np.asarray(x, float)
        k, shape = x.shape[-1], x.shape[:-1]
        if k >= 2:
            d = S.difference(np.zeros_like(x), x, paired=True)
        else:
            nan = np.full(shape, np.nan)
            d = {"estimate": x[..., 0] if k else nan, "se": nan, "df": nan}
        for key in ("estimate", "se", "df"):
            cols[key].append(np.broadcast_to(d[key], shape))
        cols["n"].append(np.full(shape, k))
    est, se, df, n = (np.stack(cols[k], axis=-1) for k in ("estimate", "se", "df", "n"))
    ok = (n >= 2) & np.isfinite(se) & (se > 0)
    e, s, f = np.where(ok, est, 0.0), np.where(ok, se, 1.0), np.where(ok, df, 1.0)
    m = np.abs(e)
    # at a true misfit of +tol (the null's worst case: P(|mean| >= m) grows with |true misfit|)
    p_beyond = np.where(ok, st.t.sf((m - tol) / s, f) + st.t.cdf((-m - tol) / s, f), np.nan)
    p_holm = S.holm(p_beyond)                       # NaN (nothing to judge by) is not counted
    tost = S.tost(e, s, f, tol, alpha=level)
    p_tost = np.where(ok, tost["p"], np.nan)
    differ = ok & (np.where(ok, p_holm, 1.0) < level)
    equivalent = ok & ~differ & (np.where(ok, p_tost, 1.0) < level)
    verdict = np.where(differ, "differ", np.where(equivalent, "equivalent", "inconclusive"))
    return {"verdict": verdict, "estimate": est, "low": np.where(ok, tost["low"], np.nan),
            "high": np.where(ok, tost["high"], np.nan), "p_beyond": p_beyond, "p_holm": p_holm, "p_tost": p_tost,
            "n": n}


def hold(held, now):
    """The verdicts after a look: those reached before stand (``held``, "" where none), the look's own
    where it reached one (``now``)."""
    held, now = np.asarray(held, dtype=object), np.asarray(now, dtype=object)
    return np.where((held == "") & (now != "inconclusive"), now, held)


def run_looks(values, tol: float, design) -> dict:
    """A study in rounds on simulated misfits ``values`` (..., columns, design.max): at each look the
    columns still open have the look's packings, a settled column keeps those it settled with; the
    verdicts (:func:`judge`) held (:func:`hold`). Returns ``verdict`` (..., columns; inconclusive where
    none by the last look), ``at`` (the packings it was reached at, 0: never) and ``packings`` (...,
    columns: what each column ran)."""
    values = np.asarray(values, float)
    cols = values.shape[-2]
    held = np.full(values.shape[:-1], "", dtype=object)
    at = np.zeros(values.shape[:-1], dtype=int)
    used = np.zeros(values.shape[:-1], dtype=int)
    for n, level in zip(design.looks, design.levels):
        used = np.where(held == "", n, used)
        # a column's sample at this look: its first `used` packings, each study its own count
        samples = [_ragged(values[..., c, :n], used[..., c]) for c in range(cols)]
        now = _judge_ragged(samples, tol, level)
        fresh = (held == "") & (now != "inconclusive")
        at = np.where(fresh, n, at)
        held = hold(held, now)
        if (held != "").all():
            break
    return {"verdict": np.where(held == "", "inconclusive", held).astype(str), "at": at, "packings": used}


def _ragged(v, counts):
    """Values (..., n_max) with each study's own count: the ones past it set to NaN."""
    idx = np.arange(v.shape[-1])
    return np.where(idx < np.asarray(counts)[..., None], v, np.nan)


def _judge_ragged(samples, tol, level):
    """:func:`judge` where a column's arrays carry NaN past each study's own count: each distinct count
    judged on its own studies, the verdicts put back together."""
    if all(not np.isnan(s).any() for s in samples):
        return judge(samples, tol, level)["verdict"]
    # every study's count per column, and the combinations of counts that occur
    counts = np.stack([(~np.isnan(s)).sum(axis=-1) for s in samples], axis=-1)
    flat = counts.reshape(-1, counts.shape[-1])
    out = np.empty(flat.shape, dtype=object)
    flats = [s.reshape(-1, s.shape[-1]) for s in samples]
    for combo in np.unique(flat, axis=0):
        rows = np.all(flat == combo, axis=1)
        part = [f[rows, :k] for f, k in zip(flats, combo)]
        out[rows] = judge(part, tol, level)["verdict"]
    return out.reshape(counts.shape)


# a measure has converged where doubling the grains across changes it by less than this fraction of
# its value (judged by two one-sided tests on the runs, as the comparisons judge equivalence)
CONVERGED = 0.05
RESOLUTION_KEYS = ("runout", "runout_q95", "runout_q99", "height")


def resolution_check(table, rows=()) -> list:
    """Successive grain counts at each nominal a (its main point and its resolution points, coarse to
    fine), one row per step: the means of each measure at both counts and, from the runs (``rows``),
    ``steps[measure]``: the change fine - coarse with its Welch 95 % interval and a verdict at
    +-CONVERGED of the coarse mean -- ``equivalent`` (converged: two one-sided tests), ``differ`` (the
    interval excludes 0 and the change exceeds the tolerance) or ``inconclusive``. Each measure and
    step is judged alone (no multiplicity adjustment: a description of the convergence, not a test
    family)."""
    out = []
    for nominal in sorted({e["nominal"] for e in table if e["role"] == "resolution"}):
        ladder = sorted((e for e in table if e["nominal"] == nominal and e["role"] in ("main", "resolution")
                         and e["grains_across"]["mean"] is not None), key=lambda e: e["grains_across"]["mean"])
        for m, e in zip(ladder, ladder[1:]):
            row = {"nominal": nominal, "coarse": m["label"], "fine": e["label"],
                   "grains_across": [m["grains_across"]["mean"], e["grains_across"]["mean"]]}
            for key in (*RESOLUTION_KEYS, "aspect"):
                row[key] = [m[key]["mean"], e[key]["mean"]]
            row["steps"] = {key: _resolution_step(rows, m["label"], e["label"], key) for key in RESOLUTION_KEYS}
            out.append(row)
    return out


def _resolution_step(rows, coarse: str, fine: str, key: str) -> dict:
    def of(label):
        return np.asarray([r["collapse"][key] for r in rows if r["point"] == label and r.get("collapse")
                           and r["collapse"].get(key) is not None], float)

    xs, ys = of(coarse), of(fine)
    if len(xs) < 2 or len(ys) < 2:
        return {"verdict": "inconclusive", "n": [len(xs), len(ys)], "note": "fewer than 2 runs at a count"}
    d = S.difference(xs, ys)
    tol = CONVERGED * abs(float(xs.mean()))
    t = S.tost(d["estimate"], d["se"], d["df"], tol)
    verdict = str(S.verdict(d["p"], d["estimate"], tol, t["p"]))
    return {"verdict": verdict, "n": [len(xs), len(ys)], "estimate": float(d["estimate"]), "low": float(d["low"]),
            "high": float(d["high"]), "p": float(d["p"]), "tolerance": tol, "tolerance_fraction": CONVERGED,
            "p_tost": float(t["p"])}


def judge_columns(columns, tol: float, level: float, look: int) -> list:
    """The look at ``look`` packings per column of a validation: ``columns`` as (label, nominal a, [each
    measured run's collapse measures], the column's runs, measured or not); every measure of
    :data:`FAMILIES` judged on every column (:func:`judge`), Holm within each family (the secondary
    measures never dilute the headline). One row per column and measure: ``label``, ``nominal``,
    ``measure``, ``family``, ``aspect`` (the settled a, mean), ``band`` (that a inside the law's
    crossover band), ``n`` (measured packings), ``packings`` (the column's runs: a settled column runs
    no more, so it can be below ``look``), ``unmeasured`` (runs not measured: not ok or not at rest),
    ``estimate`` (mean misfit, relative), ``low``/``high``, ``p_beyond``, ``p_holm``, ``p_tost``,
    ``verdict``, ``level``, ``tolerance``, ``look``.

    A column with a run that could not be measured is held open whatever its other runs say: the run
    left out may be the one that ran farthest (still moving at run.duration), so a verdict on the
    others could lean."""
    out = []
    for family, keys in FAMILIES.items():
        pairs = [(c, k) for k in keys for c in columns]
        got = judge([misfits(c[2], k) for c, k in pairs], tol, level)
        for i, ((label, nominal, ms, runs), key) in enumerate(pairs):
            a = [m["aspect"] for m in ms if m.get("aspect") is not None]
            mean_a = float(np.mean(a)) if a else None
            row = {"label": label, "nominal": nominal, "measure": key, "family": family, "aspect": mean_a,
                   "band": mean_a is not None and CROSSOVER[0] <= mean_a <= CROSSOVER[1],
                   "level": float(level), "tolerance": float(tol), "look": int(look)}
            for name in ("estimate", "low", "high", "p_beyond", "p_holm", "p_tost"):
                v = float(got[name][i])
                row[name] = v if np.isfinite(v) else None
            row["n"], row["packings"], row["unmeasured"] = int(got["n"][i]), int(runs), max(0, int(runs) - len(ms))
            row["verdict"] = "inconclusive" if row["unmeasured"] else str(got["verdict"][i])
            out.append(row)
    return out


def held_rows(looks) -> list:
    """The study's verdict per column and measure after its looks (``looks``: each look's
    :func:`judge_columns` rows, in order): the first verdict reached stands, with the statistics of the
    look that reached it (``at``: the packings the column had then); a row no look settled is
    ``inconclusive`` with the last look's statistics (``at`` 0)."""
    final = {}
    for rows in looks:
        for r in rows:
            key = (r["label"], r["measure"])
            if key in final and final[key]["verdict"] != "inconclusive":
                continue
            final[key] = dict(r, at=r.get("packings", r["look"]) if r["verdict"] != "inconclusive" else 0)
    return list(final.values())


def open_columns(rows) -> list:
    """The labels of the headline rows still inconclusive (what another round might settle)."""
    return [r["label"] for r in rows if r["measure"] == HEADLINE and r["verdict"] == "inconclusive"]


def why_open(r) -> str:
    """Why a row is open, in a few words: runs not measured, or where its interval lies against the
    tolerance."""
    if r.get("unmeasured"):
        return (f"{r['unmeasured']} of its runs not measured (not ok, or not at rest): held open, as the runs "
                "left out may be the farthest")
    if r["low"] is None:
        return f"no scatter to judge by ({r['n']} measured packings)"
    lo, hi, tol = 100 * r["low"], 100 * r["high"], 100 * r["tolerance"]
    where = f"its {100 * (1 - 2 * r['level']):.4g} % interval [{lo:+.3g}, {hi:+.3g}] %"
    if -tol < lo and hi < tol:
        return f"{where} lies inside +-{tol:.3g} %, short of the look's level"
    if lo > tol or hi < -tol:
        return f"{where} lies beyond +-{tol:.3g} %, short of the look's level"
    return f"{where} straddles +-{tol:.3g} %"


def words(r) -> str:
    """A column's verdict against the law, in a line's words."""
    band = (f"; its settled a lies in the law's crossover band {CROSSOVER[0]:g}-{CROSSOVER[1]:g}, where the law's "
            "two branches differ by up to 20 %") if r.get("band") else ""
    if r["verdict"] == "inconclusive":
        return f"open after {r['look']} packings: {why_open(r)}{band}"
    return (f"{WORDS[r['verdict']]} (mean misfit {100 * r['estimate']:+.0f} % of the law, interval "
            f"[{100 * r['low']:+.0f}, {100 * r['high']:+.0f}] %, tolerance +-{100 * r['tolerance']:g} %) "
            f"at {r['at']} packings{band}")


def record(judged, design, tol, note: str = "") -> dict:
    """validation.json's ``law``: each column's verdict per measure (the runout the headline, the others
    secondary) after the looks, the design of a study in rounds (None: one fixed look), the looks'
    open columns and ``note`` (what a report must say of the folder's earlier judgements)."""
    held = held_rows(judged)
    return {"headline": HEADLINE, "tolerance": float(tol), "note": note,
            "measures": {k: w for k, (_, w) in MEASURES.items()},
            "design": design.as_dict() if design is not None else None,
            "looks": [{"packings": rows[0]["look"], "level": rows[0]["level"],
                       "open": open_columns(held_rows(judged[:i + 1]))}
                      for i, rows in enumerate(judged) if rows],
            "rows": held, "settled": bool(judged) and not open_columns(held)}


def summary_lines(law) -> list:
    """The lines a terminal gets of validation.json's ``law``: one per column (its runout against the
    law), then the study's state in one line."""
    rows = [r for r in law["rows"] if r["family"] == "headline"]
    if not law["looks"]:
        return ["against the law: not judged (one packing per column has no scatter to judge by; give --seeds 2 "
                "or more, or --seeds auto)"]
    out = [f"a = {r['nominal']:g} (settled {r['aspect']:.3g}): " + words(r) if r["aspect"] is not None else
           f"a = {r['nominal']:g}: no measured run" for r in rows]
    still = open_columns(rows)
    n = law["looks"][-1]["packings"]
    d = law.get("design")
    if not still:
        out.append(f"against the law (+-{100 * law['tolerance']:g} %): every column settled by {n} packings")
    else:
        out.append(f"against the law: {len(still)} column(s) open after {n} packings"
                   + (" (the design's last look)" if d and n >= d["max"] else
                      "" if d else "; --seeds auto runs packings in rounds until they settle"))
    return out
