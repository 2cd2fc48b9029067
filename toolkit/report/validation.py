"""The validation studies' Markdown reports and PNG figures (runout validate collapse | effects): the
model's runout and height against the experiments' laws, the fits, the resolution check and each
modelling choice's effect."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .. import fileio
from ..analysis.laws import CAVEAT, LARGE_A, LAWS, SMALL_A, experiment_height, experiment_runout


# The runout measures a collapse report puts side by side, each with its definition: a law's exponent,
# or a trend with the grain count, can depend on which one is taken (the deposit's thin tip).
RUNOUT_MEASURES = (
    ("runout", "(L∞ − L0)/L0",
     "L∞, the front of the **continuous deposit** from the back wall: a window of 3 mean diameters walks "
     "forward; the deposit goes on while the grains in the window hold at least half a mean diameter of solid "
     "(Σπr² / window width; a layer of touching grains holds π/4 diameter, a grain alone about 1/4). The "
     "column's own ground behind the gate always counts, and the front is never behind the gate while a grain "
     "reaches beyond it. One grain, or a few strewn ahead, cannot move it; the papers too measure the end of "
     "the continuous deposit"),
    ("runout_q95", "q95 front / L0",
     "the **q95 mass front** (`front_q95`/L0, grain centres, from the gate): 95 % of the deposited mass lies "
     "behind it; it leaves out the deposit's thin tip"),
    ("runout_q99", "q99 front / L0",
     "the **q99 mass front** (`front_q99`/L0, from the gate): 99 % of the mass lies behind it, so it reaches "
     "into the tip (at 10³ grains, the last ten or so)"),
)
HEIGHT_MEASURE = ("height", "H∞/L0",
                  "H∞, the deposit's largest height: the top of the highest grain per bin of 3 mean diameters, "
                  "over the bins holding at least half a diameter of solid (the metrics' `depth_max`)")


def collapse_xy(rows, role="main", variant="baseline", key="runout"):
    """(aspect ratios, values of ``key``) of the collapse measures of the runs of one role and variant."""
    a, y = [], []
    for r in rows:
        c = r.get("collapse") or {}
        if r.get("role") == role and r.get("variant") == variant and c.get(key) is not None:
            a.append(c["aspect"])
            y.append(c[key])
    return np.asarray(a), np.asarray(y)


def _fmt(v, digits=3):
    return "–" if v is None else f"{v:.{digits}g}"


def _ci(f, key):
    if not f:
        return "–"
    lo, hi = f[f"{key}_ci"]
    return f"{f[key]:.3g} [{lo:.3g}, {hi:.3g}]"


def collapse_figures(fig_dir, rows, table, fits) -> dict:
    from ..plot import _mpl

    plt = _mpl()
    fig_dir = Path(fig_dir)
    made = {}
    a, R = collapse_xy(rows)
    _, H = collapse_xy(rows, key="height")
    aq, Rq = collapse_xy(rows, key="runout_q95")
    a99, R99 = collapse_xy(rows, key="runout_q99")
    grid = np.geomspace(0.3, 12, 200)

    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    ax.loglog(grid[grid <= SMALL_A], 1.2 * grid[grid <= SMALL_A], "k-", lw=1.5, label="experiments: 1.2 a (a ≤ 2.3)")
    ax.loglog(grid[grid >= SMALL_A], 1.9 * grid[grid >= SMALL_A] ** (2 / 3), "k--", lw=1.5,
              label="experiments: 1.9 a^(2/3) (large a)")
    ax.axvspan(1.8, 2.8, color="0.9", zorder=0, label="quoted crossover 1.8–2.8")
    ax.loglog(a, R, "o", color="C0", ms=5, alpha=0.8, label="model: front of the continuous deposit")
    if len(aq):
        ax.loglog(aq, Rq, "s", color="C2", ms=4, alpha=0.6, mfc="none", label="model: q95 mass front")
    if len(a99):
        ax.loglog(a99, R99, "^", color="C4", ms=4, alpha=0.6, mfc="none", label="model: q99 mass front")
    for r in rows:
        c = r.get("collapse") or {}
        if r.get("role") == "resolution" and c.get("runout") is not None:
            ax.loglog([c["aspect"]], [c["runout"]], "D", color="C3", ms=6, mfc="none")
    ax.plot([], [], "D", color="C3", mfc="none", label="model: twice the grains across L0")
    f = fits.get("all")
    if f:
        ax.loglog(grid, f["prefactor"] * grid ** f["exponent"], "-", color="C0", lw=1,
                  label=f"fit: {f['prefactor']:.2f} a^{f['exponent']:.2f}")
    ax.set_xlabel("a = H0/L0 (settled)")
    ax.set_ylabel("runout / L0: (L∞ − L0)/L0, q95 or q99 front / L0")
    ax.set_title("Runout of a 2D column collapse: model against experiments", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    made["runout"] = _save(fig, fig_dir / "runout_vs_a.png", plt)

    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    ax.loglog(grid, experiment_height(grid), "k-", lw=1.5, label="experiments: a (small a), a^(2/5) (large a)")
    ax.loglog(a, H, "o", color="C1", ms=5, alpha=0.8, label="model: largest deposit height")
    ax.set_xlabel("a = H0/L0 (settled)")
    ax.set_ylabel("H∞/L0")
    ax.set_title("Final height of the deposit", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    made["height"] = _save(fig, fig_dir / "height_vs_a.png", plt)

    fig, ax = plt.subplots(figsize=(6.2, 3.8))
    ratio = R / experiment_runout(a)
    ax.semilogx(a, ratio, "o", color="C0", label="front of the continuous deposit")
    if len(aq):
        ax.semilogx(aq, Rq / experiment_runout(aq), "s", color="C2", mfc="none", label="q95 mass front")
    if len(a99):
        ax.semilogx(a99, R99 / experiment_runout(a99), "^", color="C4", mfc="none", label="q99 mass front")
    ax.axhline(1.0, color="k", lw=1)
    ax.set_xlabel("a = H0/L0 (settled)")
    ax.set_ylabel("model / experiments")
    ax.set_title("Runout over the experiments' law (1.2 a; 1.9 a^(2/3) above a = 2.3)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    made["ratio"] = _save(fig, fig_dir / "runout_ratio.png", plt)

    conv = [e for e in table if e["role"] == "resolution"]
    if conv:
        fig, ax = plt.subplots(figsize=(6.2, 3.8))
        for k_, nominal in enumerate(sorted({e["nominal"] for e in conv})):
            es = sorted([e for e in table if e["nominal"] == nominal and e["role"] in ("main", "resolution")],
                        key=lambda e: e["grains_across"]["mean"] or 0)
            n = [e["grains_across"]["mean"] for e in es]
            for key, mk, lab in (("runout", "o-", "front of the continuous deposit"), ("runout_q95", "s--", "q95 mass front"),
                                 ("runout_q99", "^-.", "q99 mass front")):
                ys = [(e.get(key) or {}).get("mean") for e in es]
                if None in ys:
                    continue
                ax.errorbar(n, ys, yerr=[e[key]["sd"] or 0.0 for e in es], fmt=mk,
                            color=f"C{k_}", capsize=3, mfc="none" if key != "runout" else None,
                            label=f"a = {nominal:g}: {lab}")
            ax.axhline(float(experiment_runout(es[0]["aspect"]["mean"])), color=f"C{k_}", lw=0.8, ls=":")
        ax.set_xscale("log")
        ticks = sorted({round(e["grains_across"]["mean"]) for e in table if e["grains_across"]["mean"]})
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.minorticks_off()
        ax.set_xlabel("mean grain diameters across L0")
        ax.set_ylabel("runout / L0 (each measure)")
        ax.set_title("Does the runout depend on the grain count? (dotted: experiments)", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        fig.tight_layout()
        made["resolution"] = _save(fig, fig_dir / "resolution.png", plt)

    prof = deposit_profiles(rows)
    if prof:
        fig, ax = plt.subplots(figsize=(7.0, 3.6))
        for k_, (aspect, xs, hs) in enumerate(prof):
            ax.plot(xs, hs, "-", lw=1.2, label=f"a = {aspect:.2g}")
        ax.set_xlabel("x / L0 (back wall at 0, gate at 1)")
        ax.set_ylabel("h / L0")
        ax.set_title("Deposits (first packing of each a): surface height, bins of 3 diameters", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        made["profiles"] = _save(fig, fig_dir / "deposits.png", plt)
    return made


def deposit_profiles(rows) -> list:
    """[(aspect, x/L0, h/L0)] of the first main run of each point, from its final.csv."""
    from .. import metrics, results

    out, seen = [], set()
    for r in rows:
        c = r.get("collapse") or {}
        if r.get("role") != "main" or not c or r["point"] in seen:
            continue
        seen.add(r["point"])
        res = results.read(r["run_dir"])
        p = res.final
        prof = metrics.depth_profile(p.x, p.y, p.r, bed=0.0)
        out.append((c["aspect"], np.asarray(prof["centres"]) / c["L0"], np.asarray(prof["h"]) / c["L0"]))
    return sorted(out, key=lambda t: t[0])


def _save(fig, path, plt):
    with fileio.atomic_path(path, suffix=".part.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


def _engine_words(data) -> str:
    e = data.get("engine", "ref")
    model = (data.get("options") or {}).get("model")
    return "reference DEM" if e == "ref" else f"in **{e}**" + (f" ({model} model)" if model else "")


def collapse_markdown(data) -> str:
    fits, points = data["fits"], data["points"]
    page = ["# Validation: 2D granular column collapse against experiments", ""]
    if data.get("command"):
        page += [f"`{data['command']}`", ""]
    la, le = data.get("load_average_start"), data.get("load_average_end")
    rounds = bool((data.get("law") or {}).get("design"))
    page += [f"- {'quick study' if data['quick'] else 'full study'}: {len(points)} columns x "
          + ("packings in rounds, " if rounds else "") + f"{'up to ' if rounds else ''}{len(data['seeds'])} "
          f"packings (seeds {', '.join(map(str, data['seeds']))}), {_engine_words(data)}, {data['jobs']} processes on "
          f"{data['cpu_count']} CPUs; wall time {data['wall_seconds']:.0f} s; load average "
          + (f"{la[0]:.2f} at the start, {le[0]:.2f} at the end" if la and le else "unknown"),
          "- changes on every column: " + (", ".join(f"`{k} = {v}`" for k, v in data["fixed"].items())
                                           if data["fixed"] else "none (the column-collapse template's material: "
                                           "friction 0.5, wall friction 0.5, rolling resistance 0.1, restitution "
                                           "0.5, quasi-2D spheres)"),
             "- floor: " + (f"**rough**: fixed grains of {data['base_roughness']:g} x the mean radius, touching, their "
                            "tops at the smooth floor's height (`--rough-base`)" if data.get("base_roughness")
                            else "smooth (a wall)"), ""]
    page += ["## How it is measured", "",
             "- a = H0/L0 **after settling**: H0 the mean height of the settled column's top (top of the highest "
             "grain per bin of one mean diameter across the column), L0 the gate minus the rear of the column."]
    page += [f"- {label}: {text}." for _, label, text in RUNOUT_MEASURES + (HEIGHT_MEASURE,)]
    page += ["", "The three runouts are shown side by side, with every fit for each: where they disagree, the "
             "conclusion depends on the definition.", ""]
    page += ["## Runout and height against the experiments", "",
          "| a nominal | a settled | grains across L0 | N | runs | (L∞−L0)/L0 | q95 front / L0 | q99 front / L0 | "
          "experiments | model (L∞) / exp. | H∞/L0 | exp. (a, a^(2/5)) | t_rest / √(2H0/g) |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in points:
        am = e["aspect"]["mean"]
        R = e["runout"]["mean"]
        ex = float(experiment_runout(am)) if am is not None else None
        page.append("| " + " | ".join([
            f"{e['nominal']:g}" + (" (resolution)" if e["role"] == "resolution" else ""),
            _pm(e["aspect"]), _fmt(e["grains_across"]["mean"]), _fmt(e["n_particles"]["mean"], 4),
            f"{e['measured']}/{e['runs']}", _pm(e["runout"]), _pm(e["runout_q95"]), _pm(e.get("runout_q99")), _fmt(ex),
            _fmt(R / ex if R is not None and ex else None), _pm(e["height"]),
            _fmt(float(experiment_height(am)) if am is not None else None), _pm(e["t_rest_scaled"])]) + " |")
    page += ["", "Each cell: mean ± sample sd over the packings. Experiments: 1.2 a up to a = 2.3, 1.9 a^(2/3) above "
          "(Lube et al. 2005; Lajeunesse et al. 2005). t_rest: kinetic energy below 1 % of its peak (Staron & Hinch "
          "2005: the flow stops at about 2.5 √(2H0/g)).", ""]
    bad = [f"- {e['label']}: {m}" for e in points for m in e["not_measured"]]
    if bad:
        page += ["Runs not measured (not ok or not at rest):", *bad, ""]
    page += _law_lines(data.get("law"))
    page += ["## Fitted laws (95 % confidence intervals, scipy.stats)", "",
             "| measure | fit | over | runs | exponent | prefactor | experiments |", "|---|---|---|---|---|---|---|"]
    rows_ = (("all", "power law, every a", "1 to 2/3 (piecewise); Balmforth & Kerswell 0.9 wide, 0.65 narrow",
              "exponent"),
             ("small_linear", f"prefactor at exponent 1, a ≤ {SMALL_A}", "1.2 (Lube; Lajeunesse)", None),
             ("large", f"power law, a ≥ {LARGE_A}", "2/3, prefactor 1.9 (Lube)", "exponent"),
             ("large_two_thirds", f"prefactor at exponent 2/3, a ≥ {LARGE_A}", "1.9 (Lube; another reading 1.8)",
              None))
    for mkey, label, _ in RUNOUT_MEASURES:
        mfits = fits if mkey == "runout" else (data.get(f"fits_{mkey}") or {})
        page += [_fit_row(label, key, mfits.get(key), over, exp, ek) for key, over, exp, ek in rows_]
    page.append(_fit_row(HEIGHT_MEASURE[1], "height_large", fits.get("height_large"), f"power law, a ≥ {LARGE_A}",
                         "2/5 (Lube)", "exponent"))
    page += ["", "## Does the result depend on the grain count?", ""]
    if data["resolution"]:
        for r in data["resolution"]:
            f = r["height"]
            page.append(f"- a = {r['nominal']:g} (nominal): {_fmt(r['grains_across'][0])} → {_fmt(r['grains_across'][1])} grains "
                        f"across L0; H∞/L0 {_fmt(f[0])} → {_fmt(f[1])}, settled a {_fmt(r['aspect'][0])} → "
                        f"{_fmt(r['aspect'][1])}")
            for mkey, label, _ in RUNOUT_MEASURES:
                c = r.get(mkey) or [None, None]
                page.append(f"  - {label}: {_fmt(c[0])} → {_fmt(c[1])}"
                            + (f" ({100 * (c[1] - c[0]) / c[0]:+.0f} %)" if None not in c and c[0] else "")
                            + _resolution_verdict(data, r, mkey))
        page += _convergence_lines(data["resolution"])
        signs = _resolution_signs(data)
        if len(signs) > 1:
            page += ["", "The measures disagree on the direction of the grain count's effect "
                     f"({', '.join(signs)}): the conclusion depends on the definition."]
    else:
        page.append("- no resolution point in this study")
    page += ["", "## Sources", ""] + [f"- **{x['id']}** ({x['what']}): {x['law']}. {x['source']}."
                                   + (f" {x['note'][0].upper() + x['note'][1:]}." if x["note"] else "") for x in LAWS]
    page += ["", "## Caveat", "", CAVEAT, ""]
    page += ["## Figures", ""] + [f"![{k}]({v})" for k, v in data.get("figures", {}).items()] + [""]
    page += ["Every run: runs.csv (and validation.json); each run's folder under runs/ is kept, so a second call "
          "reuses it.", ""]
    return "\n".join(page)


def _law_lines(law) -> list:
    """The section that judges each column against the law (toolkit.analysis.agreement)."""
    if not law:
        return []
    from ..analysis import agreement

    tol = 100 * law["tolerance"]
    page = ["## Each column against the experiments' law", ""]
    if not law["looks"]:
        return page + ["Not judged: one packing per column has no scatter to judge by (--seeds 2 or more, or "
                       "--seeds auto).", ""]
    d = law.get("design")
    why = (" The tolerance: the law steps by 20 % at its own crossover (1.2 a = 2.76 against 1.9 a^(2/3) = 3.31 "
           "at a = 2.3), so in the crossover band the law is known no better; `--tolerance` sets another."
           if law["tolerance"] == agreement.TOLERANCE else " The tolerance was set by `--tolerance`.")
    page += [f"Each packing's measure over what the law gives at its own settled a, minus 1: the relative misfit. "
             f"A column **agrees** with the law where the mean misfit's interval lies within ±{tol:g} % (two one-sided "
             f"tests), **differs** where the test that the misfit lies beyond ±{tol:g} % passes after Holm's "
             "adjustment over the columns, and is **inconclusive** otherwise, or where a run of the column could "
             "not be measured (the run left out may be the farthest)." + why,
             "",
             ("Packings in rounds: " + d["summary"] + ". Only the columns still open ran the next round; the "
              "resolution points ran the first.") if d else
             f"One look at {law['looks'][0]['packings']} packings per column, at alpha {law['looks'][0]['level']:.2g}.",
             *([f"Note: {law['note']}."] if law.get("note") else []),
             "", "| a nominal | a settled | family | measure | packings | mean misfit | interval | level | verdict | "
             "reached at |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in law["rows"]:
        iv = (f"[{100 * r['low']:+.1f}, {100 * r['high']:+.1f}] %" if r["low"] is not None else "—")
        page.append(f"| {r['nominal']:g} | {_fmt(r['aspect'])}{' (crossover band)' if r.get('band') else ''} | "
                    f"{r['family']} | {r['measure']} | {r['n']} | "
                    + (f"{100 * r['estimate']:+.1f} %" if r["estimate"] is not None else "—")
                    + f" | {iv} | {r['level']:.2g} | {agreement.WORDS[r['verdict']]}"
                    + (f" ({r['unmeasured']} run(s) not measured)" if r.get("unmeasured") else "") + " | "
                    + (f"{r['at']} packings" if r["at"] else "—") + " |")
    page += ["", "The interval is the 1 − 2·level one the two one-sided tests read, at the look that reached the "
             "verdict (the last look for an open one). The headline is the runout as the papers define it; the "
             "secondary family (the mass fronts, the height) is judged beside it with its own Holm count and never "
             "holds a round open; the q95 front lies behind the deposit's front by its definition, so its misfit "
             "against the front's law says as much of the definition as of the model. A settled a in the crossover "
             f"band ({agreement.CROSSOVER[0]:g} to {agreement.CROSSOVER[1]:g}) is marked: the law there is either "
             "branch, 20 % apart at most.", ""]
    page += [f"- {line}" for line in agreement.summary_lines(law)[-1:]] + [""]
    return page


def _convergence_lines(steps) -> list:
    """Per nominal a, its finest step in words: which measures converged, which still change."""
    out = []
    finest = {}
    for r in steps:
        if r.get("steps") and (r["nominal"] not in finest or r["grains_across"][1] > finest[r["nominal"]]["grains_across"][1]):
            finest[r["nominal"]] = r
    for nominal, r in sorted(finest.items()):
        by = {}
        for mkey, label, _ in RUNOUT_MEASURES + (HEIGHT_MEASURE,):
            if mkey in r["steps"]:
                by.setdefault(_STEP_WORDS[r["steps"][mkey]["verdict"]], []).append(label)
        frac = next((s["tolerance_fraction"] for s in r["steps"].values() if "tolerance_fraction" in s), None)
        a0, a1 = r.get("aspect") or [None, None]
        out.append(f"- **a = {nominal:g}, {_fmt(r['grains_across'][0])} → {_fmt(r['grains_across'][1])} across**"
                   + (f" (\"converged\" where the change's 90 % interval lies within ±{100 * frac:g} % of the coarser "
                      "count's mean, two one-sided tests)" if frac else "") + ": "
                   + "; ".join(f"{w}: {', '.join(v)}" for w, v in by.items())
                   + (f". The settled a moves too ({_fmt(a0)} → {_fmt(a1)}): part of a change may be the aspect's"
                      if a0 and a1 and abs(a1 - a0) > 0.01 * a0 else ""))
    return ([""] + out) if out else []


def _resolution_runs(data, r, key):
    """The coarse and the fine point's values of ``key``, run by run."""
    def of(label):
        return [x["collapse"][key] for x in data["runs"] if x["point"] == label and x.get("collapse")
                and x["collapse"].get(key) is not None]
    return of(r["coarse"]), of(r["fine"])


_STEP_WORDS = {"equivalent": "converged", "differ": "still changing", "inconclusive": "inconclusive"}


def _resolution_step(data, r, key: str) -> dict:
    """The step of ``key`` at resolution row ``r`` (validate.resolution_check: ``estimate``, ``low``,
    ``high`` of the fine minus the coarse value, Welch 95 %, and its verdict); for a validation.json of
    before the steps, the Welch interval from its runs, with no verdict. {} with too few runs."""
    from .. import stats as S

    step = (r.get("steps") or {}).get(key)
    if step is not None:
        return step if "estimate" in step else {}
    xs, ys = _resolution_runs(data, r, key)
    if len(xs) < 2 or len(ys) < 2:
        return {}
    d = S.difference(np.asarray(xs, float), np.asarray(ys, float))
    return {"estimate": float(d["estimate"]), "low": float(d["low"]), "high": float(d["high"])}


def _resolution_verdict(data, r, key: str = "runout") -> str:
    """The Welch interval of the fine minus the coarse value of ``key`` and whether it has converged."""
    step = _resolution_step(data, r, key)
    if not step:
        return " (too few runs for an interval)"
    text = f"; difference {step['estimate']:+.2f}, 95 % interval [{step['low']:+.2f}, {step['high']:+.2f}] (Welch)"
    if "verdict" in step:
        text += f"; {_STEP_WORDS[step['verdict']]} at ±{100 * step['tolerance_fraction']:g} %"
    return text


def _resolution_signs(data) -> list:
    """The measures whose finer-grain change is significant, as "NAME up|down at a = A"; more than one
    direction among them means the measures disagree."""
    seen = {}
    for r in data["resolution"]:
        for mkey, label, _ in RUNOUT_MEASURES:
            step = _resolution_step(data, r, mkey)
            if step and (step["low"] > 0 or step["high"] < 0):
                seen.setdefault("up" if step["low"] > 0 else "down", []).append(f"{label} at a = {r['nominal']:g}")
    return [f"{', '.join(v)} {k}" for k, v in seen.items()] if len(seen) > 1 else []


def _fit_row(label, key, f, over, exp, exponent_key) -> str:
    """One row of the fitted-laws table: measure | fit | over | runs | exponent | prefactor | experiments."""
    if not f:
        return f"| {label} | {key} | {over} | – | – | – | {exp} |"
    return (f"| {label} | {key} | {over} (a {f['a_range'][0]:.2g}–{f['a_range'][1]:.2g}) | {f['n']} | "
            f"{_ci(f, 'exponent') if exponent_key else _fixed(f)} | {_ci(f, 'prefactor')} | {exp} |")


def _fixed(f):
    return f"{f['exponent']:.3g} (fixed)"


def _pm(s):
    if not s or s.get("mean") is None:
        return "–"
    return f"{s['mean']:.3g}" + (f" ± {s['sd']:.2g}" if s.get("sd") is not None else "")


def runs_text(runs) -> str:
    """[{aspect, seed}] as "a = 4 seed 1, ..." (the effects study's left-out runs)."""
    return ", ".join(f"a = {u['aspect']:g} seed {u['seed']}" for u in runs)


def effects_figures(fig_dir, rows, variants) -> dict:
    from ..plot import _mpl

    plt = _mpl()
    made = {}
    factors = [f for f in dict.fromkeys(v["factor"] for v in variants) if f != "baseline"]
    if not factors:
        return made
    ncol = 3
    nrow = math.ceil(len(factors) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.0 * ncol, 3.3 * nrow), squeeze=False)
    grid = np.geomspace(0.5, 10, 100)
    base = next(v for v in variants if v["variant"] == "baseline")
    for ax, fac in zip(axes.flat, factors):
        ax.loglog(grid, experiment_runout(grid), "k-", lw=1.2, label="experiments")
        for k_, v in enumerate([base] + [v for v in variants if v["factor"] == fac]):
            xs = [b["aspect"] for b in v["by_aspect"]]
            ys = [b["runout"] for b in v["by_aspect"]]
            es = [b["runout_sd"] or 0.0 for b in v["by_aspect"]]
            ax.errorbar(xs, ys, yerr=es, marker="o", ms=4, capsize=3, lw=1, label=v["variant"],
                        color="0.5" if v is base else f"C{k_}")
        ax.set_title(fac, fontsize=9)
        ax.set_xlabel("a (settled)", fontsize=8)
        ax.set_ylabel("(L∞ − L0)/L0", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(factors):]:
        ax.axis("off")
    fig.tight_layout()
    made["effects_runout"] = _save(fig, Path(fig_dir) / "effects_runout.png", plt)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 0.42 * len(variants) + 1.6))
    fig.suptitle("(L∞ − L0)/L0 = λ a^α fitted to each variant", fontsize=9)
    names = [v["variant"] for v in variants]
    ypos = np.arange(len(variants))[::-1]
    for y, v in zip(ypos, variants):
        f, e = v["fit"], v["experiments_fit"]
        col = "0.4" if v["variant"] == "baseline" else "C0"
        if f:
            for ax, key in ((ax1, "exponent"), (ax2, "prefactor")):
                lo, hi = f[key + "_ci"]
                ax.errorbar([f[key]], [y], xerr=[[f[key] - lo], [hi - f[key]]], fmt="o", color=col, capsize=3)
        if e:
            ax1.plot([e["exponent"]], [y], "k|", ms=12)
            ax2.plot([e["prefactor"]], [y], "k|", ms=12)
    for ax, what in ((ax1, "exponent α"), (ax2, "prefactor λ")):
        ax.set_yticks(ypos, names, fontsize=7)
        ax.set_xlabel(f"{what}, 95 % interval (|: experiments at the same a)", fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    made["effects_fits"] = _save(fig, Path(fig_dir) / "effects_fits.png", plt)
    return made


def effects_markdown(data) -> str:
    page = ["# Why the model runs long: each modelling choice against the prefactor and the exponent", ""]
    if data.get("command"):
        page += [f"`{data['command']}`", ""]
    la, le = data.get("load_average_start"), data.get("load_average_end")
    aspects = ", ".join(f"{a:g}" for a in data["aspects"])
    page += [f"- {'quick' if data['quick'] else 'full'} study: aspect ratios (nominal) {aspects}, "
          f"{len(data['seeds'])} packings each; {data['jobs']} processes on {data['cpu_count']} CPUs; wall time "
          f"{data['wall_seconds']:.0f} s; load average "
          + (f"{la[0]:.2f} → {le[0]:.2f}" if la and le else "unknown"),
          "- baseline: the validation's collapse (friction 0.5, wall friction 0.5, rolling resistance 0.1, "
          f"restitution 0.5, quasi-2D spheres, {data['grains_across']} mean diameters across L0, radii ±20 %); "
          "each variant changes one thing. Material variants (rolling resistance, friction, basal friction, shape) "
          "start from the baseline's own settled packings, so their difference to it is paired packing by packing.",
          "- fit: (L∞ − L0)/L0 = λ a^α over the variant's runs; the experiments' law (1.2 a; 1.9 a^(2/3) above "
          "2.3) fitted the same way at the same settled a is the column 'experiments'.", ""]
    page += ["| variant | runs | α [95 %] | λ [95 %] | small-a slope (a ≤ 2.3) | experiments α, λ "
          "| runout at each a (model / exp.; Δ vs baseline [95 %]) |",
          "|---|---|---|---|---|---|---|"]
    for v in data["variants"]:
        f, e, s = v["fit"], v["experiments_fit"], v["small_linear"]
        cells = []
        for b in v["by_aspect"]:
            c = f"a {b['aspect']:.2g}: {b['runout']:.3g} / {b['experiments']:.3g}"
            if "vs_baseline" in b:
                d = b["vs_baseline"]
                c += f"; Δ {d['difference']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}]"
            cells.append(c)
        page.append(f"| {v['variant']} | {v['runs']} | {_ci(f, 'exponent')} | {_ci(f, 'prefactor')} | "
                 f"{_ci(s, 'prefactor') if s else '–'} | "
                 + (f"{e['exponent']:.3g}, {e['prefactor']:.3g}" if e else "–") + " | " + "<br>".join(cells) + " |")
    page += ["", "Δ: the variant's runout minus the baseline's. Material variants: at the same nominal a on the "
          "same packings (paired t). Packing variants (grains across, polydispersity) settle to another a: "
          "against the baseline's fitted law at each run's own settled a (paired t). With 2 packings the "
          "interval uses t(0.975, 1) = 12.7: only large effects come out significant.", ""]
    bad = [f"- {e['label']}: {m}" for e in data["points"] for m in e["not_measured"]]
    if bad:
        page += ["Runs not measured (not ok, or still moving at run.duration):", *bad, ""]
    gone = data.get("frozen_left_out") or []
    if gone:
        page += ["Material variants not run, at every value, because the baseline's run did not settle their "
              f"packing: {runs_text(gone)}.", ""]
    page += ["## Figures", ""] + [f"![{k}]({v})" for k, v in data.get("figures", {}).items()] + [""]
    page += ["## Caveat", "", CAVEAT, ""]
    return "\n".join(page)


def overlay_figure(studies, path, title: str = "") -> Path:
    """Several collapse studies' runouts on one plot against the experiments: ``studies`` is
    [(label, validation.json path)] (e.g. the template's material and a calibrated one)."""
    from ..plot import _mpl

    plt = _mpl()
    grid = np.geomspace(0.3, 12, 200)
    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    ax.loglog(grid[grid <= SMALL_A], 1.2 * grid[grid <= SMALL_A], "k-", lw=1.5, label="experiments: 1.2 a")
    ax.loglog(grid[grid >= SMALL_A], 1.9 * grid[grid >= SMALL_A] ** (2 / 3), "k--", lw=1.5,
              label="experiments: 1.9 a^(2/3)")
    for k, (label, jpath) in enumerate(studies):
        data = json.loads(Path(jpath).read_text())
        pts = [e for e in data["points"] if e["role"] == "main" and e["runout"]["mean"] is not None]
        ax.errorbar([e["aspect"]["mean"] for e in pts], [e["runout"]["mean"] for e in pts],
                    yerr=[e["runout"]["sd"] or 0.0 for e in pts], fmt="o", color=f"C{k}", capsize=3, ms=5,
                    label=label)
        f = (data.get("fits") or {}).get("all")
        if f:
            ax.loglog(grid, f["prefactor"] * grid ** f["exponent"], "-", color=f"C{k}", lw=0.8,
                      label=f"  fit {f['prefactor']:.2f} a^{f['exponent']:.2f}")
    ax.set_xlabel("a = H0/L0 (settled)")
    ax.set_ylabel("(L∞ − L0)/L0")
    ax.set_title(title or "Runout against the experiments", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, Path(path), plt)
