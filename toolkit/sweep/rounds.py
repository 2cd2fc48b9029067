"""A sweep in rounds: ``runout sweep ... --seeds auto[:MAX]``.

The packings of every grid point run in the rounds of a group-sequential design
(:func:`toolkit.analysis.sequential.design`: 3, 5, 8, 12 ... per point), as ``runout run --seeds auto``
runs engines. After each round every point is judged against its table's reference point
(:func:`toolkit.analysis.verdicts.judge_looks`, each look at the alpha it newly spends), and the next round
runs only the points whose headline verdicts are still open, with their reference point. A point that has
its answer costs no more runs; a close call gets the packings it needs, up to MAX.

The plan (OUT/manifest.json) grows by a round at a time, so it always lists exactly the runs asked for:
``runout sweep --collect OUT`` judges what finished under the same design (it is in the plan's meta), and
a rerun of the same command keeps every run that finished and resumes where it stopped.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from . import executors, manifest, report
from .manifest import Plan


def grow(p: Plan, n: int, points) -> list:
    """Give each grid point of ``points`` ({(table, label)}) its first ``n`` packings (seeds from the
    plan's first on); returns the runs added, which the manifest now lists. A run shared by two tables
    (a study's standard point) is added once."""
    first = p.meta["seeds"][0]
    by_id = {t.id: t for t in p.tasks}
    added = []
    for key in sorted(points):
        ids = p.point_tasks[key]
        have = {by_id[i].seed for i in ids}
        model = by_id[ids[0]]
        for s in range(first, first + n):
            if s in have:
                continue
            t = dataclasses.replace(model, seed=s, run_dir=str(Path(model.run_dir).parent / f"seed-{s}"), force=False)
            if t.id not in by_id:
                by_id[t.id] = t
                p.tasks.append(t)
                added.append(t)
            ids.append(t.id)
    p.meta["seeds"] = sorted({t.seed for t in p.tasks})
    manifest.save(p)
    return added


def open_points(verdicts) -> dict:
    """{(table, label): [headline metrics still inconclusive]} of the pairs a round leaves open, each
    entry for the compared point; a pair with nothing to judge (no run of a side ended ok) is not open:
    more packings of it would not give it a verdict."""
    from ..rounds import open_headline

    out = {}
    for v in verdicts:
        still = open_headline(v["rows"])
        if v["rows"] and still:
            out[(v["table"], v["group"])] = still
    return out


def sweep_in_rounds(base, design, axes=(), out_dir="sweep", engine: str = "ref", first_seed=None, jobs=None,
                    fixed=None, force: bool = False, options=None, groups=None, title: str = "", stream=None,
                    executor: str = "local", scheduler=None, scheduler_file=None, allow_large: bool = False,
                    tolerances=None, use_nonempty: bool = False) -> dict:
    """Plan the sweep's first look, then run it round by round until every point's headline verdicts
    against its table's reference point are equivalent or differ, or the design's last look is run.
    Returns :func:`toolkit.sweep.collect`'s dict with ``design``, ``open`` ({(table, label): metrics
    still open}) and ``summary`` (one line per pair)."""
    import os

    from .. import rounds as run_rounds
    from ..analysis import sequential
    from .workflow import collect, plan, rows_of

    stream = sys.stdout if stream is None else stream
    executors.check(executor, scheduler, scheduler_file)
    p = plan(base, axes, out_dir, engine=engine, seeds=design.looks[0], first_seed=first_seed, fixed=fixed,
             options=options, groups=groups, title=title, own_cache=executor != "local", allow_large=allow_large,
             tolerances=tolerances, use_nonempty=use_nonempty, design=design)
    # a design changed after its looks were seen no longer holds its error rates: say so, as `run` does
    design = run_rounds.with_history(p.root, design)
    if design.note:
        print(f"note: {design.note}", file=stream, flush=True)
        p.meta["design"]["note"] = design.note
        manifest.save(p)
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    how = f"{jobs} processes" if executor == "local" else f"Dask at {scheduler or scheduler_file}"
    print(f"sweep in rounds: {p.meta['n_points']} grid points, engine {engine}, {how} -> {p.root}; "
          f"{sequential.summary(design.looks, design.alpha)}", file=stream, flush=True)
    todo, still, done_before = list(p.tasks), {}, 0
    for k, n in enumerate(design.looks):
        if k:
            tables = {table for table, _ in still}
            wanted = set(still) | {(g.name, g.reference) for g in p.groups if g.name in tables}
            todo = grow(p, n, wanted)
        for t in todo:
            t.force = force
        labels = sorted({t.label for t in todo})
        print(f"round {k + 1} of at most {len(design.looks)}: packings {done_before + 1}-{n} of {len(labels)} "
              f"grid point{'s' if len(labels) != 1 else ''} ({len(todo)} runs; the look at {n} packings tests at "
              f"{design.level(n):.2g})", file=stream, flush=True)
        if executor == "dask":
            executors.dask(todo, stream, scheduler=scheduler, scheduler_file=scheduler_file)
        else:
            executors.local(todo, jobs, stream)
        done_before = n
        finished = rows_of(p)
        verdicts = report.verdicts(p, finished[0])
        still = open_points(verdicts)
        refs = {g.name: g.reference for g in p.groups}
        for (table, label), metrics in sorted(still.items()):
            where = f" ({table})" if len(p.groups) > 1 else ""
            print(f"  {label} vs {refs[table]}{where} at {n} packings: open: {', '.join(metrics)}",
                  file=stream, flush=True)
        if not still:
            print(f"  every point settled at {n} packings or before", file=stream, flush=True)
            break
        if n == design.max:
            break
    # judged at the last look, with nothing run since
    res = collect(p, how, stream=stream, judged=(finished, verdicts))
    res.update(design=design, open=still, summary=run_rounds.summary_lines(
        {"design": design, "data": {"verdicts": [v for v in res["verdicts"] if v["rows"]]}, "open": {}}))
    return res

