"""Packings in rounds until the verdicts settle: ``runout run --engine all --seeds auto[:MAX]``.

Three packings rarely settle a comparison of engines, and a fixed larger number is either too few
for a close call or wasted on a clear one. Here the engines run the packings of the design's first
look (:func:`toolkit.analysis.sequential.design`: 3, 5, 8, 12 ... per engine), the comparison is
judged as a group-sequential study (:func:`toolkit.analysis.verdicts.judge_looks`), and the next
round runs only while a headline verdict is open -- and only the engines whose pair with the
reference is still open, with the reference. Each round's runs go through the sweep's executor
(:func:`toolkit.sweep.execute_tasks`): settled packings first, the runs in parallel, and a run that
finished (its ``sweep-run.json`` beside result.json, the same scene, seed, engine and options) is kept,
so a rerun of the same command resumes where the last one stopped. The report in OUT/report is
rewritten after each round: it is complete at every round, not only at the end.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from . import compare
from .report import markdown
from .runfolder import RunFolder


def run_dir(out: Path, engine: str, seed: int) -> Path:
    """Where one run of a study in rounds lives: OUT/<engine>/seed-<seed>."""
    return Path(out) / engine / f"seed-{seed}"


RECORD = "rounds.json"
RECORD_FORMAT = "runout-rounds"


def _record_shape():
    """rounds.json's declared shape (toolkit.schema): the designs a folder was judged under."""
    from .schema import INT, NUMBER, OneOf

    return {"format": OneOf(RECORD_FORMAT),
            "designs": [{"looks": [INT], "alpha": NUMBER, "tolerance?": NUMBER, "first_seed?": INT}]}


def earlier_designs(out: Path) -> list:
    """The designs (looks, alpha) OUT's study in rounds was judged under before, from OUT/rounds.json
    (data: read against its declared shape, and only its lists of numbers are taken); [] when there
    is none. A rounds.json of another shape is not runout's and is refused: it is rewritten once moved
    away."""
    from . import fileio
    from .errors import RunoutError
    from .schema import problem

    path = Path(out) / RECORD
    if not path.exists() and not path.is_symlink():
        return []
    try:
        data = json.loads(fileio.read_regular(path, fileio.LIMITS["json"]))
    except (OSError, ValueError, RecursionError) as exc:
        raise RunoutError(f"{path}: not runout's record of a study in rounds ({exc}); move it away") from None
    why = problem(data, _record_shape())
    if why:
        raise RunoutError(f"{path}: not runout's record of a study in rounds ({why}); move it away")
    return [{"looks": d["looks"], "alpha": float(d["alpha"]),
             **{k: d[k] for k in ("tolerance", "first_seed") if k in d}} for d in data["designs"] if d["looks"]]


def with_history(out: Path, design, tolerance: float | None = None, first_seed: int | None = None):
    """The design, with a note when OUT was judged under another one before (its maximum raised after a
    look was seen, say, or, where given, another tolerance or first packing); OUT/rounds.json updated to
    list it."""
    from dataclasses import replace

    from . import fileio

    before = earlier_designs(out)
    now = {"looks": [int(n) for n in design.looks], "alpha": float(design.alpha)}
    now.update({k: v for k, v in (("tolerance", None if tolerance is None else float(tolerance)),
                                  ("first_seed", first_seed)) if v is not None})
    other = [d for d in before if d != now]
    if other:
        words = "; ".join(f"looks {', '.join(map(str, d['looks']))} at {d['alpha']:g}"
                          + (f", tolerance {d['tolerance']:g}" if "tolerance" in d else "")
                          + (f", from packing {d['first_seed']}" if "first_seed" in d else "") for d in other)
        design = replace(design, note=(
            f"This folder was judged before under another design ({words}). A design changed after its looks were "
            "seen (a maximum raised because a verdict stayed open) no longer holds its error rates at the alpha "
            "stated: choose MAX before the first round, or run the study in a new folder"))
    designs = before + ([now] if now not in before else [])
    fileio.write_json(Path(out) / RECORD, {"format": RECORD_FORMAT, "designs": designs})
    return design


def open_headline(rows) -> list:
    """The headline metrics a pair's verdict rows leave inconclusive (what another look might settle)."""
    return [r["metric"] for r in rows if r.get("family") == "headline" and r["verdict"] == "inconclusive"]


def open_pairs(data) -> dict:
    """{engine: [headline metrics still inconclusive]} of a comparison's metrics.json data, by the engine
    each compared group ran (its label may carry a model: ``yade native``)."""
    out = {}
    for v in data["verdicts"]:
        runs = data["groups"][v["group"]]["runs"]
        for e in {data["runs"][r]["engine"] for r in runs}:
            out[e] = open_headline(v["rows"])
    return out


def run_rounds(scene, out, engines, first_seed: int, design, jobs: int = 1, options=None, tolerances=None,
               headline=None, use_nonempty: bool = False, stream=None) -> dict:
    """Run ``engines`` (the reference first) on ``scene`` in the rounds of ``design`` until every headline
    verdict of every engine against the reference is equivalent or differ, or the last look is run.

    Returns ``report`` (OUT/report/report.md), ``data`` (its metrics.json), ``packings`` ({engine: packings
    run}), ``open`` ({engine: headline metrics still open}), ``failed`` (rows of runs that did not end ok) and
    ``settled`` (True when nothing is open)."""
    from . import sweep

    stream = sys.stdout if stream is None else stream
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    design = with_history(out, design)
    if design.note:
        print(f"note: {design.note}", file=stream, flush=True)
    ref, others = engines[0], list(engines[1:])
    active, ran = [ref, *others], {e: 0 for e in engines}
    failed, data, report, still = [], None, None, {e: ["(not run)"] for e in others}
    done_before = 0
    for k, n in enumerate(design.looks):
        tasks = [sweep.Task(label=e, seed=first_seed + s, run_dir=str(run_dir(out, e, first_seed + s)), raw=scene.raw,
                            path=str(scene.path), engine=e, options=dict(options or {}))
                 for e in active for s in range(done_before, n)]
        print(f"round {k + 1} of at most {len(design.looks)}: packings {done_before + 1}-{n} of {', '.join(active)} "
              f"({len(tasks)} runs; the look at {n} packings tests at {design.level(n):.2g})", file=stream, flush=True)
        rows = sweep.execute_tasks(tasks, jobs, stream)
        for e in active:
            ran[e] = n
        failed += [r for r in rows if r.get("status") != "ok"]
        done_before = n
        folders = [run_dir(out, e, first_seed + s) for e in engines for s in range(ran[e])]
        folders = [f for f in folders if (f / "result.json").is_file()]
        with RunFolder(out / "report", compare.REPORT_FILES, allow_foreign=use_nonempty, what="report folder"):
            report = compare.compare(folders, out / "report", tolerances=tolerances, headline=headline, design=design)
        data = compare.read_metrics(report.parent)
        ref_group = {data["runs"][r]["engine"] for r in data["groups"].get(data["reference"], {}).get("runs", [])}
        if ref_group != {ref} or not data["verdicts"]:
            print(f"no comparison against {ref}: " + ("; ".join(f"{e['run']}: {e['reason']}" for e in data["excluded"])
                                                      or "one group only"), file=stream, flush=True)
            still = {e: ["(no comparison)"] for e in others}
            break
        still = open_pairs(data)
        for e in others:          # an engine with no usable run is in no pair: nothing more to learn by running it
            still.setdefault(e, ["(no run ended ok)"])
        for g, m in still.items():
            print(f"  {g} vs {ref} at {n} packings: " + ("settled" if not m else "open: " + ", ".join(m)),
                  file=stream, flush=True)
        keep = [e for e in others if still.get(e) and not still[e][0].startswith("(")]
        if not keep or n == design.max:
            break
        active = [ref, *keep]
    for line in markdown.headline_lines(data) if data else []:
        print(line, file=stream)
    settled = bool(data and data["verdicts"]) and not any(still.values())
    return {"report": report, "data": data, "packings": ran, "open": {e: m for e, m in still.items() if m},
            "failed": failed, "settled": settled, "design": design}


def summary_lines(result) -> list:
    """One line per engine: its headline answer against the reference and the packings it took, or which
    verdicts stayed open and why (the difference's interval against the tolerance)."""
    d, data = result["design"], result["data"]
    out = []
    for v in (data or {}).get("verdicts", []):
        rows = [r for r in v["rows"] if r.get("family") == "headline"]
        n = (v.get("design") or {}).get("packings", 0)
        still = [r for r in rows if r["verdict"] == "inconclusive"]
        if not still:
            out.append(f"{v['group']} vs {v['reference']}: settled by {n} packings: {markdown.answer(rows)}")
            continue
        why = "; ".join(f"{r['metric']} {_why_open(r)}" for r in still)
        nxt = next((k for k in d.looks if k > n), None)
        out.append(f"{v['group']} vs {v['reference']}: open after {n} packings"
                   + (f" (stopped before the look at {nxt})" if nxt else f" (the design's last look, {d.max})")
                   + f": {why}")
    for e, m in result["open"].items():
        if m and m[0].startswith("("):
            out.append(f"{e}: no verdict {m[0]}")
    return out


def _why_open(r) -> str:
    """Why a headline row is open, in a few words: where its interval lies against the tolerance."""
    tol, iv = r.get("tolerance"), r.get("interval_tost")
    if any(f.startswith("clusters") for f in r.get("flags", [])):
        return "(a group splits into clusters)"
    if tol is None or not iv:
        return f"({r.get('note') or 'not judged'})"
    lo, hi = iv
    where = f"its 90 % interval [{lo:.3g}, {hi:.3g}] {r.get('unit', '')}".rstrip()
    if lo > -tol and hi < tol:
        return f"({where} lies inside +-{tol:.3g}, short of the level of the look)"
    if lo > tol or hi < -tol:
        return f"({where} lies beyond +-{tol:.3g}, short of the level of the look)"
    return f"({where} straddles the tolerance +-{tol:.3g})"
