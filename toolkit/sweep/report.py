"""The report of a sweep: one row per grid point (CSV, Markdown), one row per run (CSV), plots of
each metric against each varied key, and the verdicts of every point against its table's reference
(verdicts.json, and the headline ones in the Markdown). Every number in it is toolkit.compare's: the
group statistics, the stop rule, the metrics' definitions and the verdicts (judge_pair); this module
only lays them out.
"""
from __future__ import annotations

import csv
import io
import json
import re
import textwrap
from pathlib import Path

import numpy as np

from .. import fileio
from .grid import SPECIAL_KEYS, format_value
from .manifest import RUN_FIELDS

# The metrics of the table and the plots: (key, unit, what), the mass-based ones first (the names
# and definitions of toolkit.analysis.verdicts.METRICS). The CSV holds every metric measured.
TABLE_METRICS = (
    ("front_q95", "m", "runout: front of 95 % of the deposited mass, along the path from the release"),
    ("front_q50", "m", "front of half the deposited mass"),
    ("com_travel", "m", "travel of the centre of mass along the path"),
    ("h_over_l", "-", "H/L (Heim's ratio) to the q95 front"),
    ("com_h_over_l", "-", "drop of the centre of mass over its horizontal travel (mu for a sliding block)"),
    ("depth_max", "m", "largest deposit depth"),
    ("upper_over_lower", "-", "mean radius upper/lower third (> 1: inverse grading)"),
    ("front_over_tail", "-", "mean radius front/rear third (> 1: coarse front)"),
    ("time_to_rest", "s", "time to rest (kinetic energy below 1 % of its peak)"),
    ("wall_seconds", "s", "wall time of the run"),
)


# statistics


def stats(values) -> dict:
    """mean, std (sample standard deviation), min, max, n and the cluster flag of a grid point's
    values: toolkit.analysis.verdicts.group_stats, the one implementation the comparison uses too."""
    from ..analysis import verdicts

    g = verdicts.group_stats(values)
    return {"mean": g["mean"], "std": g["sd"], "min": g["min"], "max": g["max"], "n": g["n"],
            "clusters": bool(g["clusters"].get("split"))}


def metric_keys(rows) -> list:
    """Every scalar metric measured, table metrics first, then the rest (sorted)."""
    keys = [k for k, _, _ in TABLE_METRICS]
    extra = set()
    for r in rows:
        extra.update(k for k, v in (r.get("scalars") or {}).items() if isinstance(v, (int, float)) or v is None)
    extra.update(k for k in RUN_FIELDS)
    return keys + sorted(extra - set(keys))


def _value(row, key):
    if key in RUN_FIELDS and key not in (row.get("scalars") or {}):
        return row.get(key)
    v = (row.get("scalars") or {}).get(key)
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def run_metrics(row, engine: str = "", scene=None, root=None):
    """A sweep run's row as toolkit.compare.RunMetrics: how it ended by compare.run_stop on the row's
    stop fields (result.json's, copied when it finished), its metrics those measured then. ``root``:
    the sweep folder its path is given relative to."""
    from .. import compare

    info = {k: row.get(k) for k in ("stop", "at_rest", "status", "message")}
    if row.get("status") == "missing":
        stop, at_rest, usable, why = "missing", False, False, row.get("message", "")
    else:
        stop, at_rest, usable, why = compare.run_stop(info)
    run_dir = row.get("run_dir", "")
    return compare.RunMetrics(path=Path(_relative(run_dir, root) if root else run_dir),
                              engine=engine, seed=row.get("seed"), status=row.get("status", "failed"),
                              message=row.get("message", ""), scene_sha256="", scene_name=getattr(scene, "name", "?"),
                              raw=getattr(scene, "raw", None), stop=stop, at_rest=at_rest, usable=usable, why=why,
                              scalars=dict(row.get("scalars") or {}), scene=scene)


def _counts(row, key) -> bool:
    """Whether a run's value of a metric counts (toolkit.compare's rule): it ended ok with a known
    stop, and for a metric of the final state (verdicts.METRICS' deposit flag; any metric not listed
    there) it came to rest."""
    from ..analysis import verdicts

    rm = run_metrics(row)
    if not rm.usable:
        return False
    if key in RUN_FIELDS:
        return True
    try:
        deposit = verdicts.metric_info(key).deposit
    except KeyError:
        deposit = True
    return rm.deposit_final if deposit else True


def aggregate(rows) -> dict:
    """Status counts and the stats of every metric: over the runs that ended ok, those of the final
    deposit over the runs at rest only."""
    counts = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    ok = [r for r in rows if r["status"] == "ok" and r.get("usable", False)]
    keys = metric_keys(rows)
    moving = sum(1 for r in ok if not r.get("at_rest"))
    status = ", ".join(f"{k} {n}" for k, n in sorted(counts.items()))
    if moving:
        status += f" ({moving} not at rest)"
    vals = {k: [_value(r, k) for r in rows if _counts(r, k)] for k in keys}
    return {"status": status, "n_runs": len(rows), "n_ok": len(ok), "n_at_rest": len(ok) - moving,
            "metrics": {k: stats(v) for k, v in vals.items()}, "values": vals,
            "messages": sorted({r["message"] for r in rows if r["status"] != "ok"}
                               | {f"not at rest: {r['message']}" for r in ok if not r.get("at_rest")})}


# verdicts


def verdicts(plan, row_of) -> list:
    """Every grid point against its table's reference point (Group.reference): the verdicts
    ``runout compare --across-scenes`` gives on the two points' run folders (toolkit.analysis.verdicts.judge_pair:
    Welch or paired t, TOST, Holm, clusters, packings needed) over the runs of each that finished and
    can be judged, with compare's metric keys, the plan's tolerances and, as compare does, the two
    points' deposit profiles on common bins. One entry per pair: ``table``, ``reference``, ``group``
    (point labels), ``missing`` and ``excluded`` runs of each side, and judge_pair's fields (``rows``,
    ``descriptive``, ``paired``, ``dropped`` ...), or ``rows`` empty and a ``note`` when a side has
    no run to judge."""
    import dataclasses

    from .. import compare, results
    from ..analysis import verdicts as V      # this function is called verdicts too
    from .manifest import MANIFEST, _scene_of, plan_design

    design = plan_design(plan.meta, str(Path(plan.root) / MANIFEST))
    tasks = {t.id: t for t in plan.tasks}
    tolerances = {k: tuple(v) for k, v in (plan.meta.get("tolerances") or {}).items()}
    rms, finals, beds = {}, {}, {}

    def final_of(rm):
        key = str(rm.path)
        if key not in finals:
            finals[key] = results.read(Path(plan.root) / rm.path).final
        return finals[key]

    def bed_of(rm):
        key = json.dumps(rm.raw, sort_keys=True, default=str)
        if key not in beds:
            beds[key] = compare.path_axis(rm.scene)[0].bed
        return beds[key]

    def common_binned(a, b):
        """The runs with their profile metrics on the bins the pair shares (compare.common_bins)."""
        width, origin = compare.common_bins([final_of(rm) for rm in a + b])
        out = []
        for side in (a, b):
            got = []
            for rm in side:
                p = final_of(rm)
                binned = compare.binned_scalars(p, bed_of(rm), width, origin)[0] if len(p) else {}
                got.append(dataclasses.replace(rm, scalars={**rm.scalars, **binned}))
            out.append(got)
        return out

    def side(ids):
        got, missing, excluded = [], [], []
        for i in ids:
            t, row = tasks[i], row_of[i]
            if i not in rms:
                rms[i] = run_metrics(row, t.engine, _scene_of(t), plan.root)
            rm = rms[i]
            if row["status"] == "missing":
                missing.append(f"{t.label} seed {t.seed}")
            elif not rm.usable:
                excluded.append({"run": str(rm.path), "seed": t.seed, "stop": rm.stop, "reason": rm.why})
            else:
                got.append(rm)
        return got, missing, excluded

    def nothing(v, note):
        v.update(rows=[], descriptive=[], paired=False, paired_seeds=None, dropped=[], holm_m=0,
                 holm={f: 0 for f in V.FAMILIES}, headline_family=[], alpha=V.ALPHA, note=note)

    out = []
    for g in plan.groups:
        ref = g.reference or g.labels[0]
        try:
            a, miss_a, exc_a = side(plan.point_tasks[(g.name, ref)])
            ref_error = None
        except Exception as exc:  # one unreadable run must not stop the tables being written; say so
            a, miss_a, exc_a, ref_error = [], [], [], f"{type(exc).__name__}: {exc}"
        for label in g.labels:
            if label == ref:
                continue
            v = {"table": g.name, "reference": ref, "group": label}
            try:
                b, miss_b, exc_b = side(plan.point_tasks[(g.name, label)])
                v.update(missing={"reference": miss_a, "group": miss_b},
                         excluded={"reference": exc_a, "group": exc_b})
                if ref_error is not None:
                    nothing(v, f"the reference point's runs could not be read ({ref_error}): nothing to judge")
                elif a and b:
                    ca, cb = common_binned(a, b)
                    keys = V.metric_keys({ref: ca, label: cb})
                    v.update(V.judge_pair(ca, cb, keys, tolerances) if design is None
                             else V.judge_looks(ca, cb, keys, design, tolerances))
                else:
                    empty = ref if not a else label
                    nothing(v, f"no run of {empty} finished and ended ok: nothing to judge")
            except Exception as exc:
                v.setdefault("missing", {"reference": miss_a, "group": []})
                v.setdefault("excluded", {"reference": exc_a, "group": []})
                nothing(v, f"could not be judged ({type(exc).__name__}: {exc})")
            out.append(v)
    return out


def write_verdicts(path, verdicts_, meta) -> Path:
    """verdicts.json: the pairs' verdicts as compare's metrics.json ``verdicts[]`` (same rows)."""
    fileio.write_json(path, {
        "format": "runout-sweep-verdicts", "engine": meta["engine"], "seeds": meta["seeds"],
        "tolerances": meta.get("tolerances") or {},
        "definitions": "each point against its table's reference point: the verdicts of runout compare "
                       "--across-scenes on the two points' runs (toolkit.analysis.verdicts.judge_pair; docs/results.md, Metrics "
                       "and verdicts), on each run's metrics as measured when it finished (sweep-run.json) "
                       "with the deposit profiles (deposit_area, depth_*, segregation) on the bins the pair "
                       "shares, as compare bins them (sweep.csv: each run on its own bins)",
        "sequential": meta.get("design"), "missing": meta.get("missing") or [], "verdicts": verdicts_})
    return Path(path)


def _pair_missing(v) -> str:
    parts = [f"{len(v['missing'][s])} of {k}" for s, k in (("reference", v["reference"]), ("group", v["group"]))
             if v["missing"][s]]
    return f"not finished: {', '.join(parts)} runs (the verdict is on the runs that finished)" if parts else ""


def verdict_lines(groups, verdicts_) -> list:
    """The headline verdicts of every pair, as ``runout compare`` prints them (markdown.headline_lines)."""
    from ..report import markdown

    out = []
    for g in groups:
        vs = [v for v in verdicts_ if v["table"] == g.name]
        if not vs:
            continue
        out.append(f"verdicts{f' ({g.name})' if len(groups) > 1 else ''}, against {g.reference}:")
        for v in vs:
            if not v["rows"]:
                out.append(f"{v['group']} vs {v['reference']}: {v['note']}")
                continue
            out += markdown.headline_lines({"verdicts": [v], "reference": v["reference"], "excluded": []})
            note = _pair_missing(v)
            if note:
                out.append(f"  {note}")
    return out


def _verdict_markdown(g, verdicts_) -> list:
    from ..report import markdown

    vs = [v for v in verdicts_ if v["table"] == g.name]
    if not vs:
        return []
    lines = [f"Verdicts against {g.reference} (toolkit.compare's, as `runout compare` writes them; every judged "
             "metric in verdicts.json):", ""]
    for v in vs:
        if not v["rows"]:
            lines += [f"**{v['group']} vs {v['reference']}**: {v['note']}.", ""]
            continue
        note = _pair_missing(v)
        if note:
            lines += [f"**{v['group']} vs {v['reference']}**: {note}.", ""]
        for side in ("reference", "group"):
            for e in v["excluded"][side]:
                lines += [f"Excluded `{e['run']}` (seed {e['seed']}): stop {e['stop']} - {e['reason']}", ""]
        lines += markdown.pair_markdown(v)
    return lines


# writing


def _csv_text(header, lines) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(lines)
    return buf.getvalue()


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return format_value(v) if not isinstance(v, (int, str)) else v


def write_csv(path, groups, table) -> Path:
    multi = len(groups) > 1
    keys = [] if multi else list(groups[0].keys)
    mkeys = []
    for t in table:
        mkeys += [k for k in t["metrics"] if k not in mkeys]
    header = (["parameter", "value"] if multi else keys) + ["status", "n_runs", "n_ok"]
    for m in mkeys:
        header += [f"{m}_mean", f"{m}_std", f"{m}_min", f"{m}_max"]
    lines = []
    for t in table:
        pt = dict(t["point"])
        if multi:
            k = next(iter(pt), "")
            head = [k, _cell(pt.get(k))]
        else:
            head = [_cell(pt.get(k)) for k in keys]
        line = head + [t["status"], t["n_runs"], t["n_ok"]]
        for m in mkeys:
            s = t["metrics"].get(m) or {}
            line += [_cell(s.get("mean")), _cell(s.get("std")), _cell(s.get("min")), _cell(s.get("max"))]
        lines.append(line)
    fileio.atomic_write_text(path, _csv_text(header, lines))
    return Path(path)


def write_runs_csv(path, tasks, rows, out) -> Path:
    """One row per run; its folder relative to the sweep folder ``out``."""
    mkeys = metric_keys(rows)
    header = ["point", "seed", "run_dir", "status", "stop", "at_rest", "message"] + mkeys
    lines = [[r["label"], r["seed"], _relative(r["run_dir"], out), r["status"], r.get("stop", ""),
              format_value(bool(r.get("at_rest"))), r["message"]] + [_cell(_value(r, m)) for m in mkeys] for r in rows]
    fileio.atomic_write_text(path, _csv_text(header, lines))
    return Path(path)


def _num(v, digits: int = 4) -> str:
    if v is None:
        return "-"
    if v == 0:
        return "0"
    a = abs(v)
    return f"{v:.{digits}g}" if 1e-3 <= a < 1e5 else f"{v:.{digits - 1}e}"


def _md_cell(s: dict) -> str:
    if not s or s.get("mean") is None:
        return "-"
    if s["n"] == 1:
        return _num(s["mean"])
    cell = f"{_num(s['mean'])} ± {_num(s['std'], 2)} ({_num(s['min'])}–{_num(s['max'])})"
    return cell + " **clusters**" if s.get("clusters") else cell


def write_markdown(path, groups, table, meta, plots, out, verdicts_=()) -> Path:
    seeds = meta["seeds"]
    lines = [f"# {meta['title'] or 'Parameter sweep'}", ""]
    if meta["command"]:
        lines += [f"`{meta['command']}`", ""]
    from ..analysis import sequential

    d = meta.get("design")
    per = (f"up to {len(seeds)} packings per grid point, in rounds until its headline verdicts settle: "
           f"{sequential.summary(d['looks'], d['alpha'])}" if d else f"{len(seeds)} packings per grid point")
    lines += [f"- base scene: {meta['base']}", f"- engine: {meta['engine']}; seeds {', '.join(map(str, seeds))}"
              f" ({per}); {meta['executor']}"]
    if d and d.get("note"):
        lines.append(f"- note: {d['note']}")
    if meta["fixed"]:
        lines.append("- set on every point: " + ", ".join(f"`{k} = {format_value(v)}`" for k, v in meta["fixed"].items()))
    lines += ["- each cell: mean ± sample standard deviation over the seeds (min–max): runs that ended ok, and "
              "for the deposit's metrics only the runs at rest; **clusters**: the seeds fall into separate "
              "clusters (a gap wider than 3 x the spread within them, toolkit.stats.clusters, from 5 seeds on), "
              "so the mean is no summary",
              "- N: particles; status: how the runs ended (ok | unstable | failed; \"not at rest\": result.json's "
              "stop = duration, still moving at run.duration: its deposit is not final and not averaged)", ""]
    if meta.get("missing"):
        lines += [f"**{len(meta['missing'])} of {meta['n_runs']} runs have not finished** (status \"missing\"; "
                  f"rerun their shards: a finished run is kept): " + ", ".join(meta["missing"][:20])
                  + (", ..." if len(meta["missing"]) > 20 else ""), ""]
    units = {k: u for k, u, _ in TABLE_METRICS}
    head = [f"{k} ({units[k]})" if units[k] != "-" else k for k, _, _ in TABLE_METRICS]
    for g in groups:
        rows = [t for t in table if t["group"] == g.name]
        if len(groups) > 1:
            lines += [f"## {g.name}", "", SPECIAL_KEYS.get(g.name, ""), ""]
        lines.append("| " + " | ".join(g.keys + ["N", "status"] + head) + " |")
        lines.append("|" + "---|" * (len(g.keys) + 2 + len(head)))
        for t in rows:
            pt = dict(t["point"])
            n = t["metrics"].get("n_particles", {}).get("mean")
            cells = [format_value(pt[k]) for k in g.keys] + [f"{n:.0f}" if n is not None else "-", t["status"]]
            cells += [_md_cell(t["metrics"].get(k)) for k, _, _ in TABLE_METRICS]
            lines.append("| " + " | ".join(cells) + " |")
        msgs = sorted({m for t in rows for m in t["messages"]})
        if msgs:
            lines += ["", "Runs that did not end ok:"] + [f"- {m}" for m in msgs]
        lines.append("")
        lines += _verdict_markdown(g, verdicts_)
        mine = [p for p in plots if p.get("key") in g.keys and p.get("group") == g.name]
        if mine:
            lines += ["Plots: " + ", ".join(f"[{Path(p['path']).name}]({Path(p['path']).relative_to(out)})"
                                            for p in mine), ""]
            letters = list(dict.fromkeys(ln for p in mine for ln in p.get("letters", [])))
            if letters:
                lines += ["Letters in the plots (long values): " + "; ".join(f"`{ln}`" for ln in letters), ""]
    lines += ["Metrics: " + "; ".join(f"{k}: {w}" for k, _, w in TABLE_METRICS) + ". "
              "Every metric, with its std, min and max, is in sweep.csv; every run in runs.csv.", ""]
    fileio.atomic_write_text(path, "\n".join(lines))
    return Path(path)


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


SHORT_LABEL = 14      # characters: a longer value (a region, a list of points) is named by a letter


def _distinct(rows, key) -> list:
    """The values of ``key`` over the rows' grid points, each once, in the order they come."""
    out = []
    for t in rows:
        v = dict(t["point"])[key]
        if v not in out:
            out.append(v)
    return out


def short_labels(values) -> tuple[list, list]:
    """(a label for each value, the lines that say what the letters stand for): each value as the table
    writes it where every one is short, else A, B, C ... (a region's corner list is unreadable on an axis)."""
    full = [format_value(v) for v in values]
    if all(len(f) <= SHORT_LABEL for f in full):
        return full, []
    letters = [chr(ord("A") + i) if i < 26 else f"#{i + 1}" for i in range(len(full))]
    return letters, [f"{a} = {f}" for a, f in zip(letters, full)]


def write_plots(plot_dir, groups, table) -> list:
    """<metric>_vs_<key>.png for each table metric and each varied key of every group."""
    from ..plot import _mpl

    plt = _mpl()
    made = []
    for g in groups:
        rows = [t for t in table if t["group"] == g.name]
        for key in g.keys:
            others = [k for k in g.keys if k != key]
            xs_all = _distinct(rows, key)
            numeric = all(_is_number(v) for v in xs_all)
            pos = {json.dumps(v, default=str): (float(v) if numeric else i) for i, v in enumerate(xs_all)}
            ticks, legend_lines = ([], []) if numeric else short_labels(xs_all)
            legend_lines = [f"{key}: {ln}" for ln in legend_lines]
            # the other keys' values name the series, by letter where they are long
            name_of = {}
            for k in others:
                vals = _distinct(rows, k)
                names, lines_k = short_labels(vals)
                name_of[k] = {json.dumps(v, default=str): n for v, n in zip(vals, names)}
                legend_lines += [f"{k}: {ln}" for ln in lines_k]
            # what the letters stand for, under the axes, in full
            wrapped = [w for ln in legend_lines for w in textwrap.wrap(ln, 95, subsequent_indent="    ")]
            series = {}
            for t in rows:
                pt = dict(t["point"])
                lab = ", ".join(f"{k}={name_of[k][json.dumps(pt[k], default=str)]}" for k in others)
                series.setdefault(lab, []).append(t)
            for metric, unit, what in TABLE_METRICS:
                fig, ax = plt.subplots(figsize=(5.5, 3.8))
                anything = False
                for lab, ts in series.items():
                    x, y, e, dots = [], [], [], []
                    for t in ts:
                        s = t["metrics"].get(metric) or {}
                        xp = pos[json.dumps(dict(t["point"])[key], default=str)]
                        if s.get("mean") is None:
                            continue
                        x.append(xp)
                        y.append(s["mean"])
                        e.append(s["std"] or 0.0)
                        dots += [(xp, v) for v in t["values"].get(metric, []) if v is not None]
                    if not x:
                        continue
                    anything = True
                    order = np.argsort(x)
                    # categories are not joined by lines: nothing lies between two regions
                    ln = ax.errorbar(np.asarray(x)[order], np.asarray(y)[order], yerr=np.asarray(e)[order],
                                     marker="o", capsize=4, label=lab or None, linestyle="-" if numeric else "none")
                    if dots:
                        dx, dy = zip(*dots)
                        ax.plot(dx, dy, ".", color=ln.lines[0].get_color(), alpha=0.4, ms=5)
                if not anything:
                    plt.close(fig)
                    continue
                if not numeric:
                    ax.set_xticks(range(len(xs_all)), ticks)
                    ax.set_xlim(-0.5, len(xs_all) - 0.5)
                ax.set_xlabel(key)
                ax.set_ylabel(f"{metric} ({unit})" if unit != "-" else metric)
                ax.set_title(f"{textwrap.shorten(what, 70, placeholder=' ...')}\nmean ± std over seeds "
                             "(dots: each seed)", fontsize=9)
                if others:
                    ax.legend(fontsize=7)
                ax.grid(alpha=0.3)
                if wrapped:
                    fig.set_size_inches(5.5, 3.8 + 0.14 * len(wrapped))
                    fig.text(0.01, 0.01, "\n".join(wrapped), fontsize=6, family="monospace", va="bottom")
                    fig.tight_layout(rect=(0, (0.14 * len(wrapped) + 0.1) / (3.8 + 0.14 * len(wrapped)), 1, 1))
                else:
                    fig.tight_layout()
                path = Path(plot_dir) / f"{metric}_vs_{re.sub(r'[^A-Za-z0-9._-]', '_', key)}.png"
                with fileio.atomic_open(path, "wb") as fh:
                    fig.savefig(fh, format="png", dpi=110)
                plt.close(fig)
                made.append({"group": g.name, "key": key, "metric": metric, "path": str(path),
                             "letters": legend_lines})
    return made


def _relative(path, out) -> str:
    try:
        return Path(path).resolve().relative_to(Path(out).resolve()).as_posix()
    except ValueError:
        return str(path)


def command_line() -> str:
    """The command as typed, when it was ``runout`` / ``python -m toolkit``; else empty."""
    import shlex
    import sys

    argv = list(sys.argv or [])
    if not argv or Path(argv[0]).name not in ("runout", "__main__.py"):
        return ""
    return " ".join(["runout"] + [shlex.quote(a) for a in argv[1:]])
