"""The comparison's Markdown report (report.md) and the few lines `runout compare` prints: tables of
verdicts, group means and the runs left out, from metrics.json's data."""
from __future__ import annotations

import json

import numpy as np

from .. import stats as S
from ..provenance import engine_label


# ----------------------------------------------------------------------------------------------
# the report


def provenance_lines(data) -> list[str]:
    """Where the report and its runs came from: runout's version and command for the report, and per
    group the engine with its model and version, the runout version and the scene of its runs."""
    me = data.get("provenance") or {}
    page = ["## Provenance", "",
            f"This report: runout {_cell(me.get('runout_version', '?'))}, command `{_code(me.get('command', '?'))}`, "
            f"{_cell(me.get('platform', '?'))} ({_cell(me.get('cpus', '?'))} CPUs), Python {_cell(me.get('python', '?'))}; "
            f"{_cell(data.get('format', '?'))}.", "",
            "| group | engine | engine version | runout version (runs) | scene sha256 |", "|---|---|---|---|---|"]
    for g, info in data["groups"].items():
        page.append(f"| {_cell(g)} | {_cell(', '.join(info['engine']))} | "
                    f"{_cell(', '.join(info.get('engine_version') or ['?']))} | "
                    f"{_cell(', '.join(info.get('runout_version') or ['?']))} | "
                    + ", ".join(f"`{_code(x[:16])}`" for x in info.get("scene_sha256") or []) + " |")
    page.append("")
    return page


def _code(text) -> str:
    """Text for inside a Markdown code span of a table cell: no backtick to end it, no bar to split it."""
    return _cell(text).replace("`", "'")


def short_value(v) -> str:
    text = json.dumps(v) if not isinstance(v, str) else v
    return text if len(text) <= 40 else text[:37] + "..."


def _fmt(v, unit="") -> str:
    if v is None:
        return "-"
    if isinstance(v, (int, np.integer)) and unit == "-":
        return str(int(v))
    return f"{v:.4g}"


def _cell(text) -> str:
    """Free text (a note, an engine's message) made safe inside a Markdown table cell."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _p(v) -> str:
    if v is None:
        return "-"
    return "< 0.001" if v < 0.001 else f"{v:.3f}"


def _interval(r) -> str:
    if r.get("interval") is None:
        return _fmt(r.get("difference"))
    lo, hi = r["interval"]
    return f"{_fmt(r['difference'])} [{_fmt(lo)}, {_fmt(hi)}]"


def _mean_sd(r, side) -> str:
    m, sd, n = r[f"mean_{side}"], r[f"sd_{side}"], r[f"n_{side}"]
    return f"{_fmt(m)} ± {_fmt(sd)} ({n})"


def _family(r) -> str:
    """A verdict row's family (rows of an older metrics.json have only a role)."""
    return r.get("family") or ("headline" if r.get("role") == "headline" else "secondary")


def headline_lines(data, roles=("headline",)) -> list[str]:
    """The verdicts of each pair in a few lines (from a comparison's metrics.json, :func:`read_metrics`):
    what is equivalent, what differs (by how much, with its interval), what is inconclusive and how
    many packings per group would settle it; and which runs were dropped. ``roles``: the families
    shown (the headline family by default; add "secondary" for every judged metric). ``runout run
    --engine all`` and ``runout compare`` print these."""
    out = []
    if not data["verdicts"]:
        out.append(f"one group ({data['reference']}): nothing to compare against")
    for v in data["verdicts"]:
        rows = [r for r in v["rows"] if _family(r) in roles]
        by = {w: [r for r in rows if r["verdict"] == w] for w in S.VERDICTS}
        na = max((r["n_a"] for r in rows), default=0)
        nb = max((r["n_b"] for r in rows), default=0)
        looks = _looks_text(v)
        head = (f"{v['group']} vs {v['reference']} ({'paired t' if v['paired'] else 'Welch t'}, {nb} and {na} runs; "
                f"headline family, Holm over {v.get('holm', {}).get('headline', v['holm_m'])}"
                + (f"; {looks}" if looks else "") + "): " + answer(rows))
        out.append(head)
        if by["equivalent"]:
            out.append("  equivalent: " + ", ".join(f"{r['metric']} (within {r['tolerance_spec']}{_at(r)})"
                                                   for r in by["equivalent"]))
        if by["differ"]:
            out.append("  differ: " + ", ".join(f"{r['metric']} by {_interval(r)} {r['unit']}"
                                               + (f" ({_at(r)[2:]})" if _at(r) else "") for r in by["differ"]))
        if by["inconclusive"] and isinstance(v.get("design"), dict):
            d = v["design"]
            judged = d.get("judged_looks") or []
            nxt = next((n for n in d["looks"] if n > (judged[-1] if judged else 0)), None)
            split = [r["metric"] for r in by["inconclusive"] if any(f.startswith("clusters") for f in r["flags"])]
            out.append("  inconclusive: " + ", ".join(r["metric"] + (" (clusters)" if r["metric"] in split else "")
                                                      for r in by["inconclusive"])
                       + (f" (the design's next look: {nxt} packings)" if nxt else
                          f" (open at the design's last look, {d['max']} packings: no verdict)"))
        elif by["inconclusive"]:
            parts = []
            for r in by["inconclusive"]:
                if any(f.startswith("clusters") for f in r["flags"]):
                    why = "clusters"
                elif r["packings_needed"]:
                    why = f"~{r['packings_needed']} packings per group would settle it"
                elif r.get("packings_at_least"):
                    why = f"at least {r['packings_at_least']} packings per group, perhaps no number"
                else:
                    why = r["note"] or "no scatter to judge"
                parts.append(f"{r['metric']} ({why})")
            out.append("  inconclusive: " + ", ".join(parts))
        if v["dropped"]:
            out.append("  dropped from the deposit metrics: " + ", ".join(
                f"{d['run']} ({d['stop']})" for d in v["dropped"]))
    for e in data["excluded"]:
        out.append(f"excluded {e['run']}: {e['reason']}")
    return out


def _looks_text(v) -> str:
    """A sequential pair's looks in words ("" for a pair judged once)."""
    d = v.get("design")
    if not isinstance(d, dict):
        return ""
    judged = d.get("judged_looks") or []
    if not judged:
        return f"sequential: no look yet (the first at {d['looks'][0]} packings)"
    return (f"sequential: looked at {', '.join(map(str, judged))} of {', '.join(map(str, d['looks']))} packings"
            + (f", {d['beyond']} beyond the last look unjudged" if d.get("beyond") else ""))


def _at(r) -> str:
    """", at N packings" for a verdict a sequential study reached at a look."""
    return f", at {r['reached_at']} packings" if r.get("reached_at") else ""


def answer(rows) -> str:
    """The pair's answer on a family in words: the same where every metric is equivalent, different
    where any differs, else open, with how many are settled."""
    n = len(rows)
    differ = [r["metric"] for r in rows if r["verdict"] == "differ"]
    same = [r for r in rows if r["verdict"] == "equivalent"]
    if not n:
        return "nothing judged"
    if differ:
        return f"DIFFER on {', '.join(differ)} ({len(same)} of {n} equivalent)"
    if len(same) == n:
        return f"EQUIVALENT on all {n}"
    return f"INCONCLUSIVE ({len(same)} of {n} equivalent, none differs)"


def _verdict_table(page, v, rows):
    a, b = v["reference"], v["group"]
    page.append(f"| metric | unit | {a} mean ± sd (n) | {b} mean ± sd (n) | difference [95 % CI] | tolerance | "
             f"p (Holm) | p equiv. | verdict |")
    page.append("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        verd = f"**{r['verdict']}**"
        extra = [r["note"]] if r["note"] else []
        extra += [f for f in r["flags"] if f.startswith("clusters")]
        if extra:
            verd += " - " + _cell("; ".join(extra))
        tol = "-" if r["tolerance"] is None else f"±{_fmt(r['tolerance'])} ({r['tolerance_spec']})"
        page.append(f"| {r['metric']} | {r['unit']} | {_mean_sd(r, 'a')} | {_mean_sd(r, 'b')} | {_interval(r)} | {tol} | "
                 f"{_p(r['p'])} ({_p(r['p_adjusted'])}) | {_p(r['p_tost'])} | {verd} |")
    page.append("")


def pair_markdown(v, roles=("headline",)) -> list[str]:
    """One pair's verdicts in Markdown (a verdict of :func:`judge_pair` with its ``reference`` and
    ``group``): the counts of each verdict, the runs dropped from the deposit metrics and the table of
    the metrics of ``roles``. The comparison's report and the sweep's tables both write them so."""
    page = []
    rows = [r for r in v["rows"] if _family(r) in roles]
    words = {w: [r["metric"] for r in rows if r["verdict"] == w] for w in S.VERDICTS}
    test = "paired t: the same packings, seeds " + ", ".join(map(str, v["paired_seeds"])) if v["paired"] else "Welch t"
    holm = v.get("holm", {}).get("headline", v["holm_m"]) if roles == ("headline",) else v.get("holm", {}).get(
        roles[0], v["holm_m"])
    looks = _looks_text(v)
    page.append(f"**{v['group']} vs {v['reference']}: {answer(rows)}** ({test}; Holm over {holm} p-values "
                f"within the {roles[0]} family" + (f"; {looks}" if looks else "") + "): "
                + "; ".join(f"{w} on {len(words[w])}" + (f" ({', '.join(words[w])})" if words[w] and w != 'equivalent' else "")
                            for w in S.VERDICTS) + ".")
    page.append("")
    if v["dropped"]:
        page.append("Dropped from the deposit metrics (deposit not final): " + "; ".join(
            f"`{x['run']}` ({x['side']}, seed {x['seed']}: {x['reason']})" for x in v["dropped"]))
        page.append("")
    _verdict_table(page, v, rows)
    return page


def comparison_markdown(data, groups, figures) -> str:
    d = data["definitions"]
    page = [f"# Comparison: {', '.join(data['scene'])}", ""]
    page.append(f"Each verdict compares the *means* of two groups of runs (packings of the same statistics), by the "
             f"difference of the means and its {100 * (1 - d['alpha']):g} % confidence interval (Welch's t, or "
             f"the paired t where both groups ran the same packings). **equivalent**: the difference lies within "
             f"the metric's tolerance (two one-sided tests at {d['alpha']:g}: the "
             f"{100 * (1 - 2 * d['alpha']):g} % interval inside ±tolerance). **differ**: the difference is "
             f"significant (Holm-adjusted p < {d['alpha']:g} within the metric's family) and larger than "
             f"the tolerance. **inconclusive**: neither - "
             + ("the design's next look is named" if d.get("sequential") else
                "the packings per group that would settle it are given (80 % power, if the means and spreads "
                "stay as observed)")
             + f"; also where a group splits into clusters "
             f"({d['clusters']}) or holds one run. The headline family ("
             f"{', '.join(d.get('headline_family', []))}) is judged apart from the secondary one, so many "
             f"secondary metrics do not dilute its answer; metrics a single grain decides are descriptive, never "
             f"judged.")
    page.append("")
    if d.get("sequential"):
        q = d["sequential"]
        page.append(f"**Sequential design.** The packings ran in rounds and every verdict was judged at each look: "
                    f"{q['summary']}. Each look tests at the alpha it newly spends, so the chance of a false "
                    f"*differ* or a false *equivalent* stays at most {q['alpha']:g} over all the looks, whenever "
                    f"the study stopped; a verdict's note says at which look it was reached. The means, "
                    f"intervals ({100 * (1 - d['alpha']):g} %) and p-values in the tables are those of the packings "
                    f"of the last look reached: they describe, the looks decide."
                    + (f" **{q['note']}**" if q.get("note") else ""))
        page.append("")
    page.append("## Headline verdicts")
    page.append("")
    if not data["verdicts"]:
        page.append(f"Only one group ({data['reference']}): nothing to compare against; its statistics are below.")
        page.append("")
    for v in data["verdicts"]:
        page += pair_markdown(v)
    if data["verdicts"]:
        page.append("## Secondary metrics")
        page.append("")
        page.append("Every other judged metric, in a family of its own: Holm's adjustment runs within it, so these "
                    "verdicts neither dilute nor lean on the headline ones.")
        page.append("")
        for v in data["verdicts"]:
            page += pair_markdown(v, roles=("secondary",))
        page.append("## Descriptive metrics (never judged)")
        page.append("")
        page.append("Positions and fronts that one grain (or one bridge of grains) can decide; shown with the "
                 "difference of the means and its interval only.")
        page.append("")
        for v in data["verdicts"]:
            a, b = v["reference"], v["group"]
            page.append(f"**{b} vs {a}**")
            page.append("")
            page.append(f"| metric | unit | {a} mean ± sd (n) | {b} mean ± sd (n) | difference [95 % CI] | what |")
            page.append("|---|---|---|---|---|---|")
            for r in v["descriptive"]:
                page.append(f"| {r['metric']} | {r['unit']} | {_mean_sd(r, 'a')} | {_mean_sd(r, 'b')} | {_interval(r)} | "
                         f"{r['what']} |")
            page.append("")
    page.append("## Runs")
    page.append("")
    page.append("| group | engine | seed | stop | deposit | run |")
    page.append("|---|---|---|---|---|---|")
    for g, info in data["groups"].items():
        for run, seed in zip(info["runs"], info["seeds"]):
            r = data["runs"][run]
            dep = "final (at rest)" if r["final"] else f"**not final**: {_cell(r['note'])}"
            page.append(f"| {g} | {_cell(engine_label(r['engine'], r.get('engine_model')))} | {seed} | {r['stop']} | "
                        f"{dep} | `{run}` |")
    for e in data["excluded"]:
        page.append(f"| {e['group']} | {e['engine']} | {e['seed']} | {e['stop']} | excluded | `{e['run']}` |")
    page.append("")
    if data["excluded"]:
        page.append("### Excluded runs")
        page.append("")
        for e in data["excluded"]:
            page.append(f"- `{e['run']}` ({e['engine']}, seed {e['seed']}): stop **{e['stop']}** - {e['reason']}")
        page.append("")
    page.append("## Scenes")
    page.append("")
    if len(data["scene_sha256"]) == 1:
        page.append(f"All runs are of one scene (scene_sha256 `{data['scene_sha256'][0][:16]}`).")
    else:
        page.append(f"Runs of {len(data['scene_sha256'])} scenes (compared with --across-scenes). Scene keys that differ:")
        page.append("")
        page.append("| key | " + " | ".join(f"`{s[:8]}`" for s in data["scene_sha256"]) + " |")
        page.append("|---|" + "---|" * len(data["scene_sha256"]))
        for k, vals in data["differing_keys"].items():
            page.append(f"| `{k}` | " + " | ".join(short_value(vals.get(s)) for s in data["scene_sha256"]) + " |")
        if data["scene_keys_unknown"]:
            page.append("")
            page.append("Scene keys unknown for " + ", ".join(f"`{s[:8]}`" for s in data["scene_keys_unknown"])
                     + " (result.json holds no scene_raw and no scene.toml lies beside the run).")
    page.append("")
    page += provenance_lines(data)
    page.append("## Metrics of each group")
    page.append("")
    page.append("Mean ± sample standard deviation (runs); deposit metrics over the runs at rest only.")
    page.append("")
    names = list(data["groups"])
    page.append("| metric | unit | role | tolerance | " + " | ".join(names) + " | what |")
    page.append("|---|---|---|---|" + "---|" * len(names) + "---|")
    for k, mi in data["metrics"].items():
        cells = []
        for g in names:
            s = data["groups"][g]["stats"][k]
            cell = f"{_fmt(s['mean'])} ± {_fmt(s['sd'])} ({s['n']})"
            if s["clusters"].get("split"):
                cell += " **clusters**"
            cells.append(cell)
        page.append(f"| {k} | {mi['unit']} | {mi['role']} | {mi['tolerance']} | " + " | ".join(cells) + f" | {mi['what']} |")
    page.append("")
    page.append("## Differences the engines declared")
    page.append("")
    if data["declared_differences"]:
        for eng, lst in data["declared_differences"].items():
            for x in lst:
                page.append(f"- {eng}: {x}")
    else:
        page.append("None: every engine reproduced the scene exactly.")
    page.append("")
    page.append("## Figures")
    page.append("")
    for title, name in figures.items():
        page.append(f"### {title}")
        page.append("")
        page.append(f"![{title}]({name})")
        page.append("")
    return "\n".join(page)
