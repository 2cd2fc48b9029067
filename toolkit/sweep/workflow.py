"""A sweep from grid to report: plan (every run, validated and budgeted before any starts), execute
(one executor, all runs or one shard), collect (the tables of whatever finished)."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from .. import budget, fileio, studyfolder, workers
from .. import scene as scene_mod
from ..errors import RunoutError, SceneError
from . import executors, manifest, report
from .grid import (Group, SweepError, _check_axes, check_tolerances, folder_name, format_value, grid, load_base,
                   point_scene)
from .manifest import Plan, Task
from .studies import STUDIES, study_groups


WRITES = (manifest.MANIFEST, "runs", "cache", "sweep.csv", "runs.csv", "verdicts.json", "plots", "sweep.md",
          "rounds.json")


def _a_sweep(out: Path) -> bool:
    """An older sweep folder (before the study marker): its manifest.json names a sweep."""
    try:
        doc = json.loads(fileio.read_regular(out / manifest.MANIFEST, fileio.LIMITS["json"]))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and doc.get("format") == manifest.FORMAT


def plan(base, axes=(), out_dir="sweep", engine: str = "ref", seeds: int = 1, first_seed=None,
         fixed: dict | None = None, options=None, groups=None, title: str = "", own_cache: bool = False,
         allow_large: bool = False, tolerances: dict | None = None, use_nonempty: bool = False,
         design=None) -> Plan:
    """Every run of a sweep, each grid point validated and its cost checked (toolkit.budget) before
    anything runs; written to OUT/manifest.json. ``own_cache``: the runs' packings go to OUT/cache
    (a plan for other machines carries its packings), else where RUNOUT_CACHE or the scene puts them.

    ``base``: a Scene, a scene path or a template name (None when an axis is template or scene);
    ``axes``: [(key, [values])] for one cartesian grid, or ``groups``: [Group] for several tables
    (a study) that share runs; ``fixed``: changes applied to every point (--set); ``tolerances``:
    {metric: ("rel" | "abs", value)} (toolkit.analysis.verdicts.parse_tolerance) over compare's defaults, for the
    verdicts of every point against its table's reference point: the point whose scene is the base
    scene (the standard one of a study), else the table's first point. ``design``: the points are
    judged as a group-sequential study (toolkit.analysis.sequential.Design), a sweep in rounds
    (:mod:`.rounds`) whose plan grows a round at a time."""
    out = Path(out_dir)
    try:
        studyfolder.claim_study_folder(out, "sweep", WRITES, use_nonempty, also_ours=_a_sweep)
    except RunoutError as exc:
        raise SweepError(str(exc)) from None
    fixed = dict(fixed or {})
    if seeds < 1:
        raise SweepError(f"--seeds {seeds}: must be >= 1")
    if groups is None:
        axes = [(k, list(v)) for k, v in axes]
        _check_axes(axes)
        groups = [Group(name="sweep", keys=[k for k, _ in axes], points=grid(axes))]
    whole = any(k in ("template", "scene") for g in groups for k in g.keys)
    if base is None:
        if not whole:
            raise SweepError("no SCENE given (give a scene file or template, or --vary template=... / scene=...)")
        first = next(p for g in groups for p in g.points)
        base_sc = point_scene(None, [(k, v) for k, v in first if k in ("template", "scene")], out)
    elif isinstance(base, scene_mod.Scene):
        base_sc = base
    else:
        base_sc = load_base(base, out)
    try:
        base_sc = base_sc.with_changes(fixed) if fixed else base_sc
    except SceneError as exc:
        raise SweepError(f"--set: {exc}") from None
    first_seed = base_sc.packing.seed if first_seed is None else int(first_seed)
    problem = scene_mod.seeds_problem(first_seed, design.max if design is not None else seeds)
    if problem:
        raise SweepError(f"--seeds: {problem}")
    seed_list = [first_seed + k for k in range(seeds)]
    cache = str((out / "cache").resolve()) if own_cache else None
    tolerances = check_tolerances(tolerances)

    tasks, by_identity, point_tasks = [], {}, {}
    warnings = []
    for g in groups:
        g.labels = []
        g.reference = ""
        for point in g.points:
            sc = point_scene(base_sc, point, out, fixed)
            try:
                budget.enforce(sc, out, seed=first_seed, allow_large=allow_large)
            except budget.BudgetError as exc:
                what = ", ".join(f"{k}={format_value(v)}" for k, v in point) or "the base scene"
                raise SweepError(f"grid point {what}: {exc}") from None
            for w in sc.warnings:
                if w not in warnings:
                    warnings.append(w)
            label = folder_name(point)
            g.labels.append(label)
            standard = sc.raw == base_sc.raw and sc.path == base_sc.path
            g.reference = g.reference or (label if standard else "")
            # in a study the standard point recurs in every parameter: one folder, "base"
            folder = "base" if len(groups) > 1 and standard else label
            ids = []
            for s in seed_list:
                t = Task(label=label, seed=s, run_dir="", raw=sc.raw, path=str(Path(sc.path).resolve()),
                         engine=engine, options=dict(options or {}), cache=cache)
                if t.id not in by_identity:
                    t.run_dir = str(out / "runs" / folder / f"seed-{s}")
                    by_identity[t.id] = t
                    tasks.append(t)
                ids.append(t.id)
            point_tasks[(g.name, label)] = ids
        g.reference = g.reference or g.labels[0]
    if len({t.run_dir for t in tasks}) != len(tasks):
        raise SweepError("two grid points give the same folder name (values equal to 6 significant digits?)")
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"title": title, "base": f"{base_sc.name} ({base_sc.path})", "engine": engine, "seeds": seed_list,
            "fixed": fixed, "command": report.command_line(), "n_points": sum(len(g.points) for g in groups),
            "shared": len(groups) > 1, "tolerances": {k: list(v) for k, v in tolerances.items()}}
    if design is not None:
        meta["design"] = {"looks": [int(n) for n in design.looks], "alpha": float(design.alpha)}
    p = Plan(root=out, tasks=tasks, groups=groups, point_tasks=point_tasks, meta=meta, cache=cache)
    manifest.save(p)
    return p


def parse_shard(text: str) -> tuple[int, int]:
    """``I/N`` (1 <= I <= N) -> (I, N)."""
    i, sep, n = str(text).partition("/")
    try:
        i, n = int(i), int(n)
    except ValueError:
        i = n = 0
    if not sep or not 1 <= i <= n:
        raise SweepError(f"--shard {text}: expected I/N with 1 <= I <= N (e.g. --shard 1/4)")
    return i, n


def execute(p: Plan, executor: str = "local", jobs: int | None = None, shard=None, force: bool = False,
            scheduler=None, scheduler_file=None, stream=None) -> list:
    """Run the plan's runs (or shard (I, N) of them) with one executor; returns their rows."""
    stream = sys.stdout if stream is None else stream
    tasks = p.shard(*shard) if shard else list(p.tasks)
    for t in tasks:
        t.force = force
    executors.check(executor, scheduler, scheduler_file)
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    how = f"{jobs} processes" if executor == "local" else f"Dask at {scheduler or scheduler_file}"
    part = f"shard {shard[0]}/{shard[1]}: " if shard else ""
    print(f"sweep: {part}{len(tasks)} runs" + ("" if shard else f" ({p.meta['n_points']} grid points x "
          f"{len(p.meta['seeds'])} seeds" + (", shared runs counted once" if p.meta.get("shared") else "") + ")")
          + f", engine {p.meta['engine']}, {how} -> {p.root}", file=stream, flush=True)
    if executor == "dask":
        return executors.dask(tasks, stream, scheduler=scheduler, scheduler_file=scheduler_file)
    return executors.local(tasks, jobs, stream)


def settle(p: Plan, jobs: int | None = None, stream=None) -> int:
    """Settle every packing of the plan once, now (into its cache); returns how many were settled."""
    todo = executors.to_settle(p.tasks)
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    if todo:
        print(f"settling {len(todo)} packings", file=stream or sys.stdout, flush=True)
    if jobs == 1 or len(todo) <= 1:
        for t in todo:
            manifest.settle_task(t)
    else:
        with workers.pool(min(jobs, len(todo))) as pool:
            list(pool.map(manifest.settle_task, todo))
    return len(todo)


def collect(p, how: str = "", stream=None, judged=None) -> dict:
    """The tables and plots of every finished run of a plan (a Plan or its folder); the runs not
    finished are listed as missing. With them the verdicts of every point against its table's
    reference point (toolkit.analysis.verdicts.judge_pair on the runs that finished; OUT/verdicts.json, sweep.md).
    ``judged``: (rows_of(p), report.verdicts(p, its rows)) taken by the caller since the last run ended,
    so the runs are not read and judged twice.
    Returns {"rows", "points", "csv", "md", "plots", "out", "missing", "verdicts", "verdicts_json"}."""
    stream = sys.stdout if stream is None else stream
    if not isinstance(p, Plan):
        p = manifest.load(p)
    out = p.root
    (row_of, missing), verdicts = judged if judged is not None else (rows_of(p), None)
    rows = [row_of[t.id] for t in p.tasks]
    table = []
    for g in p.groups:
        for point, label in zip(g.points, g.labels):
            rs = [row_of[i] for i in p.point_tasks[(g.name, label)]]
            table.append({"group": g.name, "point": point, "label": label, **report.aggregate(rs)})
    meta = dict(p.meta, executor=how or "collected from the run folders", missing=missing, n_runs=len(rows))
    if verdicts is None:
        verdicts = report.verdicts(p, row_of)
    csv_path = report.write_csv(out / "sweep.csv", p.groups, table)
    report.write_runs_csv(out / "runs.csv", p.tasks, rows, out)
    verdicts_path = report.write_verdicts(out / "verdicts.json", verdicts, meta)
    plots = report.write_plots(out / "plots", p.groups, table)
    md_path = report.write_markdown(out / "sweep.md", p.groups, table, meta, plots, out, verdicts)
    for line in report.verdict_lines(p.groups, verdicts):
        print(line, file=stream)
    if missing:
        print(f"{len(missing)} of {len(rows)} runs not finished: " + ", ".join(missing[:10])
              + (", ..." if len(missing) > 10 else ""), file=stream, flush=True)
    return {"rows": rows, "points": table, "csv": csv_path, "md": md_path, "plots": plots, "out": out,
            "missing": missing, "verdicts": verdicts, "verdicts_json": verdicts_path}


def rows_of(p: Plan):
    """({task id: its row}, [runs not finished]): each run's row from its folder (manifest.kept), or a
    row saying it is missing."""
    row_of, missing = {}, []
    for t in p.tasks:
        row = manifest.kept(t)
        if row is None:
            missing.append(f"{t.label} seed {t.seed}")
            row = {"label": t.label, "seed": t.seed, "run_dir": t.run_dir, "identity": t.identity,
                   "status": "missing", "stop": "", "at_rest": False, "usable": False, "scalars": {},
                   "message": "missing: not finished (run its shard again)"}
        row_of[t.id] = row
    return row_of, missing


def sweep(base, axes=(), out_dir="sweep", engine: str = "ref", seeds: int = 1, first_seed=None,
          jobs: int | None = None, fixed: dict | None = None, force: bool = False, options=None,
          groups=None, title: str = "", stream=None, executor: str = "local", scheduler=None,
          scheduler_file=None, allow_large: bool = False, tolerances: dict | None = None,
          use_nonempty: bool = False) -> dict:
    """Plan, run every run with one executor and write the tables, plots and verdicts (:func:`collect`)."""
    executors.check(executor, scheduler, scheduler_file)
    p = plan(base, axes, out_dir, engine=engine, seeds=seeds, first_seed=first_seed, fixed=fixed,
             options=options, groups=groups, title=title, own_cache=executor != "local",
             allow_large=allow_large, tolerances=tolerances, use_nonempty=use_nonempty)
    execute(p, executor, jobs=jobs, force=force, scheduler=scheduler, scheduler_file=scheduler_file,
            stream=stream)
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    how = f"{jobs} processes" if executor == "local" else f"Dask at {scheduler or scheduler_file}"
    return collect(p, how, stream=stream)


def study_plan(name: str, quick: bool = False):
    """(base, groups, seeds, title) of a named study."""
    base, groups, k = study_groups(name, quick)
    title = f"Study '{name}'{' (quick)' if quick else ''}: {STUDIES[name]['what']}"
    return base, groups, k, title


def run_study(name: str, out_dir, quick: bool = False, engine: str = "ref", seeds=None, jobs=None,
              fixed=None, force=False, options=None, stream=None, **executor) -> dict:
    base, groups, k, title = study_plan(name, quick)
    return sweep(base, out_dir=out_dir, engine=engine, seeds=seeds or k, jobs=jobs, fixed=fixed, force=force,
                 options=options, groups=groups, title=title, stream=stream, **executor)
