"""The manifest of a sweep: every run it needs, planned before any runs, and how one run is done.

A plan folder holds ``manifest.json`` (one entry per run: the scene's data and path, engine, seed,
options, identity hash and output folder, relative to the plan folder; one per table: its points, their
runs and the reference point the others are judged against) and, for a plan made with
``--plan``, ``cache/``: every packing settled once at planning, so shards on other nodes never settle
again or race for the same packing. A run is finished when its folder holds ``sweep-run.json`` with the
same identity and a stop reason (written only after result.json's final ``stop``); anything else is
run again, so running a slice twice, or after a kill, redoes only what did not finish.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .. import fileio, results
from .. import scene as scene_mod
from ..errors import FolderError, RunoutError
from ..schema import ANY, BOOL, INT, NUMBER, TEXT, Map, Opt, problem
from .grid import SweepError

MANIFEST = "manifest.json"
FORMAT = "runout-sweep-manifest"
VERSION = 1
RUN_FIELDS = ("n_particles", "steps", "dt", "simulated_time", "t_stop", "wall_seconds", "lost")


@dataclass
class Task:
    label: str               # folder name of the grid point
    seed: int
    run_dir: str
    raw: dict
    path: str                # the scene's path (relative files and the packing cache are beside it)
    engine: str
    options: dict
    force: bool = False
    cache: str | None = None  # the packing cache of the plan (RUNOUT_CACHE for the run); None: as set

    @property
    def identity(self) -> str:
        return json.dumps({"raw": self.raw, "path": self.path, "seed": self.seed, "engine": self.engine,
                           "options": self.options}, sort_keys=True, default=str)

    @property
    def id(self) -> str:
        """A short hash of the identity: the run's name in the manifest."""
        return hashlib.sha256(self.identity.encode()).hexdigest()[:16]


@contextlib.contextmanager
def _cache(task: Task):
    """RUNOUT_CACHE set to the plan's cache while the task runs (a worker runs one task at a time)."""
    if task.cache is None:
        yield
        return
    old = os.environ.get("RUNOUT_CACHE")
    os.environ["RUNOUT_CACHE"] = task.cache
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("RUNOUT_CACHE", None)
        else:
            os.environ["RUNOUT_CACHE"] = old


def _scene_of(task: Task):
    return scene_mod.from_dict(task.raw, task.path)


def packing_file(task: Task) -> str | None:
    """Where the task's settled packing is cached (None: nothing to settle)."""
    from .. import packing

    sc = _scene_of(task)
    if sc.packing.file is not None or not sc.packing.settle:
        return None
    with _cache(task):
        return str(packing.cache_dir(sc) / packing.packing_key(sc, task.seed))


def settle_task(task: Task) -> str:
    """Make (or find) the settled packing of a task in the cache."""
    from .. import packing

    try:
        with _cache(task):
            packing.initial(_scene_of(task), task.seed, progress=False)
    except RunoutError as exc:
        # one point's packing that cannot settle (e.g. it flows away) must not sink the sweep: its run
        # meets the same error and records it as that point's failed row
        print(f"note: {task.label} seed {task.seed}: no settled packing: {exc}", file=sys.stderr, flush=True)
    return task.label


def run_scalars(run_dir) -> tuple[dict, str]:
    """Every scalar metric of a run folder (toolkit.compare.run_metrics when it can, else the runout
    of result.json) and a note on what failed, if anything."""
    res = results.read(run_dir)
    out = dict(res.info.get("runout") or {})
    note = ""
    try:
        from .. import compare

        out.update(compare.run_metrics(res).scalars)
    except Exception as exc:  # a metric that cannot be taken must not sink the sweep; say so
        note = f"metrics: {type(exc).__name__}: {exc}"
    return out, note


def _stop_fields(row: dict, info: dict):
    """How the run ended, from result.json's ``stop`` and ``at_rest`` (never from its message): a
    result without them counts as failed (toolkit.compare.run_stop)."""
    from .. import compare

    stop, at_rest, usable, why = compare.run_stop(info)
    row.update(stop=stop, at_rest=at_rest, usable=usable)
    if not usable and row.get("status") == "ok":
        row["status"] = "failed"
        row["message"] = why


# what a kept run's record gives the sweep's tables beside result.json (toolkit.schema): its metrics
_RECORD_SHAPE = {"label": TEXT, "seed": INT, "stop": TEXT, "scalars": Map(Opt(NUMBER)), "message?": TEXT,
                 "failed_before_run?": BOOL, "elapsed?": NUMBER}


def kept(task: Task, metrics: bool = True):
    """The row of an earlier, finished run of exactly this task, or None (also for a record written
    before the structured stop reason: that run is redone). ``metrics``: take its metrics from its
    files (the sweep's tables need them; whether a run is finished does not)."""
    run_dir = Path(task.run_dir)
    record = run_dir / "sweep-run.json"
    if not record.is_file():
        return None
    try:
        row = json.loads(fileio.read_regular(record, fileio.LIMITS["json"]))
    except (OSError, ValueError, RecursionError):
        return None
    # a run that failed before it started (a packing that cannot settle, a refused option) left no
    # result.json: its record is its end, and rerunning the same task would fail the same way
    if not isinstance(row, dict) or row.get("identity") != task.identity or "stop" not in row:
        return None
    if problem(row, _RECORD_SHAPE):     # a record of another shape (edited, forged) is no finished run
        return None
    if not (run_dir / "result.json").is_file():
        return row if row.get("failed_before_run") is True else None
    # how the run ended is result.json's word, never the record's (a record saying ok beside a result
    # saying unstable, edited or stale, is not believed)
    try:
        info = results.read(run_dir).info
        _from_result(row, run_dir, info, metrics)
    except RunoutError:     # read again for the metrics, and changed meanwhile: not a finished run now
        return None
    return row


def _from_result(row: dict, run_dir: Path, info: dict, metrics: bool = True):
    """Fill a run's row from its run folder: how it ended (``info``, its result.json) and its metrics
    (unless not ``metrics``), taken from its files as ``compare`` takes them. A kept run's row gets them
    the same way, so no number in a sweep's tables is the record's (an edited or forged
    ``sweep-run.json`` changes none)."""
    row.update(status=info.get("status", "failed"), message=str(info.get("message", "")))
    _stop_fields(row, info)
    for k in RUN_FIELDS:
        row[k] = info.get(k)
    row["t_stop"] = info.get("simulated_time") if row["at_rest"] else None
    if not metrics:
        return
    scalars, note = run_scalars(run_dir)
    row["scalars"] = scalars
    if note:
        row["message"] = f"{row['message']}; {note}"


def run_task(task: Task) -> dict:
    """Run one task (or keep its finished run) and return its row. Runs in the calling process: safe
    in a daemonic worker (a Dask worker), which may not start processes of its own."""
    from .. import engines

    run_dir = Path(task.run_dir)
    record = run_dir / "sweep-run.json"
    row = None if task.force else kept(task)
    if row is not None:
        row["kept"] = True
        return row
    row = {"label": task.label, "seed": task.seed, "run_dir": str(run_dir), "identity": task.identity,
           "status": "failed", "message": "", "stop": "failed", "at_rest": False, "usable": False, "scalars": {}}
    t0 = time.perf_counter()
    if record.is_file() and not record.is_symlink():
        # not kept: it is rewritten below, and until then it would make a folder that holds nothing
        # else (an earlier try refused before the run) look like a user's
        record.unlink()
    try:
        with _cache(task):
            sc = _scene_of(task)
            # an interrupted reference run goes on from its checkpoint (the same task: the same scene, seed,
            # packing and code, which the checkpoint checks)
            info = engines.simulate(task.engine, sc, run_dir, seed=task.seed, progress=False,
                                    resume=False if task.force else "checkpoint", **task.options)
        _from_result(row, run_dir, info)
    except RunoutError as exc:
        row["message"] = str(exc)
        # a folder it could not write into (busy, a killed run's leftovers, a user's file) is no end of
        # the run: the next --run tries it again
        row["failed_before_run"] = not isinstance(exc, FolderError) and not (run_dir / "result.json").is_file()
    row["elapsed"] = time.perf_counter() - t0
    fileio.write_json(record, row)     # last: the record is what says the run finished
    row["kept"] = False
    return row


def run_in_worker(task: Task) -> dict:
    """run_task in a worker of a cluster: the plan's cache is set for the worker process and left set
    (a worker thread restoring it could pull it from under another thread's run of the same plan)."""
    if task.cache is not None:
        os.environ["RUNOUT_CACHE"] = task.cache
    return run_task(Task(**{**task.__dict__, "cache": None}))


def settle_in_worker(task: Task) -> str:
    if task.cache is not None:
        os.environ["RUNOUT_CACHE"] = task.cache
    return settle_task(Task(**{**task.__dict__, "cache": None}))


# ----------------------------------------------------------------------------------------------
# the manifest file


@dataclass
class Plan:
    """Everything a sweep runs and reports: its runs, its tables (groups with the runs of each point)
    and the facts its report states (meta)."""
    root: Path
    tasks: list
    groups: list
    point_tasks: dict        # (group name, label) -> [task ids]
    meta: dict
    cache: str | None = None

    def shard(self, index: int, count: int) -> list:
        """The runs of shard ``index`` of ``count`` (1-based): every count-th run from the index-th,
        so each shard gets a share of every grid point."""
        return [t for i, t in enumerate(self.tasks) if i % count == index - 1]


def _rel(path, root: Path) -> str:
    p = Path(path)
    try:
        return p.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return str(p.resolve())


def save(plan: Plan) -> Path:
    root = plan.root
    files = {path: _scene_file_sha256(path) for path in {t.path for t in plan.tasks}}
    doc = {"format": FORMAT, "version": VERSION, "meta": plan.meta,
           "cache": _rel(plan.cache, root) if plan.cache else None,
           "groups": [{"name": g.name, "keys": g.keys, "points": [[list(kv) for kv in p] for p in g.points],
                       "labels": g.labels, "reference": g.reference,
                       "runs": [plan.point_tasks[(g.name, lab)] for lab in g.labels]}
                      for g in plan.groups],
           "runs": [{"id": t.id, "label": t.label, "seed": t.seed, "engine": t.engine, "options": t.options,
                     "run_dir": _rel(t.run_dir, root), "scene": t.path, "raw": t.raw,
                     # the scene file's, so that a plan read back knows it is where it was made (its cache)
                     "scene_sha256": files[t.path]} for t in plan.tasks]}
    fileio.write_json(root / MANIFEST, doc)
    return root / MANIFEST


def _scene_file_sha256(path: str) -> str | None:
    """The sha256 of the scene file at ``path`` as runout reads it, where a readable scene is there; else
    None."""
    if not isinstance(path, str):
        return None
    try:
        return scene_mod.load(path).sha256
    except (RunoutError, OSError, ValueError):
        return None


def _inside(root: Path, rel, what: str) -> str:
    """``root / rel`` for a path a plan names (run_dir, cache): relative, no '..', inside the plan
    folder even with its links followed; ValueError otherwise (a plan is data from anyone)."""
    if not isinstance(rel, str) or not rel or "\x00" in rel:
        raise ValueError(f"{what} {rel!r}: must be a relative path inside the plan folder")
    p = Path(rel)
    if p.is_absolute() or ".." in p.parts or "\\" in rel:
        raise ValueError(f"{what} {rel!r}: must be a relative path inside the plan folder, without '..'")
    full = root / p
    try:
        full.resolve().relative_to(root.resolve())
    except ValueError:
        raise ValueError(f"{what} {rel!r}: leads outside the plan folder (through a link)") from None
    return str(full)


def _plan_options(engine: str, options) -> dict:
    """A plan's run options, checked as the command line checks them. A plan never carries an MPI launcher:
    `runout sweep` has no --mpirun, so one in a plan was written by someone else, and it would run."""
    from .. import engines

    if engine not in engines.names():
        raise ValueError(f"engine {engine!r}: not one of {', '.join(engines.names())}")
    if not isinstance(options, dict):
        raise ValueError(f"options {options!r}: must be a table")
    if "mpirun" in options:
        raise ValueError("options.mpirun: a plan cannot name an MPI launcher (runout would run it); "
                         "plan again with `runout sweep ... --plan`")
    eng = engines.get(engine)
    allowed = set(eng.options) | set(eng.write_options) | {"timeout"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ValueError(f"options.{unknown[0]}: not an option of engine {engine!r} "
                         f"(it takes {', '.join(sorted(allowed))})")
    if "model" in options and not isinstance(options["model"], str):
        raise ValueError(f"options.model {options['model']!r}: must be a model name")
    try:
        engines.check_options(engine, options)
    except RunoutError as exc:
        raise ValueError(f"options: {exc}") from None
    return dict(options)


# what a plan's meta holds (workflow.plan writes it; the report, verdicts and rounds read it): a plan is
# data from anyone, so its shape is checked before a field is read
META_SHAPE = {"title": Opt(TEXT), "engine": TEXT, "seeds": [INT], "fixed": Map(ANY), "command": TEXT, "n_points": INT,
              "base?": TEXT, "shared?": BOOL, "tolerances?": Map([ANY]), "missing?": [TEXT],
              "design?": ANY}


def _meta_tolerances(tolerances: dict):
    """A plan's tolerances pass the command line's check (judged metrics, a kind and a finite value >= 0)."""
    import math

    from .grid import check_tolerances

    for k, spec in tolerances.items():
        if len(spec) != 2 or spec[0] not in ("rel", "abs") or isinstance(spec[1], bool) \
                or not isinstance(spec[1], (int, float)) or not (math.isfinite(spec[1]) and spec[1] >= 0):
            raise ValueError(f"meta.tolerances[{k!r}] must be [\"rel\" or \"abs\", a number >= 0], not {str(spec)[:60]}")
    try:
        check_tolerances(tolerances)
    except SweepError as exc:
        raise ValueError(f"meta.tolerances: {exc}") from None


def load(root) -> Plan:
    """The plan in folder ``root`` (SweepError naming the file when there is none or it is damaged)."""
    from .grid import Group

    root = Path(root)
    path = root / MANIFEST
    if not path.is_file():
        raise SweepError(f"{path}: no sweep manifest here (make one with runout sweep SCENE --vary ... --plan {root})")
    try:
        doc = json.loads(fileio.read_regular(path, fileio.LIMITS["json"]))
        if doc.get("format") != FORMAT or doc.get("version") != VERSION:
            raise ValueError(f"format {doc.get('format')!r} version {doc.get('version')!r}, "
                             f"expected {FORMAT!r} version {VERSION}")
        if not isinstance(doc.get("runs"), list) or not isinstance(doc.get("groups"), list):
            raise ValueError("'runs' and 'groups' must be lists")
        why = problem(doc.get("meta"), META_SHAPE, "meta")
        if why:
            raise ValueError(why)
        _meta_tolerances(doc["meta"].get("tolerances") or {})
        cache = _inside(root, doc["cache"], "cache") if doc.get("cache") is not None else None
        tasks = []
        for r in doc["runs"]:
            if not isinstance(r, dict) or not isinstance(r.get("raw"), dict) or not isinstance(r.get("scene"), str) \
                    or not isinstance(r.get("label"), str) or type(r.get("seed")) is not int or r["seed"] < 0:
                raise ValueError(f"run {str(r)[:80]!r}: needs a label, a seed >= 0, a scene path and its raw table")
            tasks.append(Task(label=r["label"], seed=r["seed"], run_dir=_inside(root, r["run_dir"], "run_dir"),
                              raw=r["raw"], path=r["scene"], engine=r["engine"],
                              options=_plan_options(r["engine"], r["options"]), cache=cache))
        for t, r in zip(tasks, doc["runs"]):
            if t.id != r["id"]:      # edited by hand: its runs would not be the ones planned
                raise ValueError(f"run {t.label} seed {t.seed}: its scene does not match its id {r['id']}")
        # packings are cached beside the scene only where the plan's own scene file is there (a local
        # sweep's, shared with `runout run`; its sha256 recorded at planning): a plan from elsewhere keeps them
        # inside itself, never creating a folder at a path a stranger chose
        here = {} if cache is not None else {path: _scene_file_sha256(path) for path in {t.path for t in tasks}}
        if cache is None and not all(here[r["scene"]] is not None and here[r["scene"]] == r.get("scene_sha256")
                                     for r in doc["runs"]):
            cache = str(root / "cache")
            for t in tasks:
                t.cache = cache
        ids = {t.id for t in tasks}
        groups, point_tasks = [], {}
        for g in doc["groups"]:
            grp = Group(name=g["name"], keys=list(g["keys"]),
                        points=[[tuple(kv) for kv in p] for p in g["points"]], labels=list(g["labels"]),
                        reference=g.get("reference") or (g["labels"][0] if g["labels"] else ""))
            if grp.reference not in grp.labels:
                raise ValueError(f"group {grp.name}: its reference {grp.reference!r} is none of its points")
            for lab, runs in zip(grp.labels, g["runs"]):
                if set(runs) - ids:
                    raise ValueError(f"grid point {lab} names runs not in 'runs'")
                point_tasks[(grp.name, lab)] = list(runs)
            groups.append(grp)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError, json.JSONDecodeError) as exc:
        raise SweepError(f"{path}: not a readable sweep manifest ({exc})") from None
    return Plan(root=root, tasks=tasks, groups=groups, point_tasks=point_tasks, meta=doc["meta"], cache=cache)


def plan_design(meta: dict, where: str):
    """The group-sequential design a plan's points are judged under (its meta's ``design``, data from
    anyone: read against its shape), or None for a sweep of fixed packings."""
    from ..analysis import sequential
    from ..schema import INT, NUMBER, problem

    d = meta.get("design")
    if d is None:
        return None
    why = problem(d, {"looks": [INT], "alpha": NUMBER}) if isinstance(d, dict) else "must be a table"
    if not why and not 0.0 < float(d["alpha"]) < 0.5:
        why = f"alpha {d['alpha']!r}: must be between 0 and 0.5"
    if not why:
        try:
            sequential.look_alphas(d["looks"], float(d["alpha"]))
        except ValueError as exc:
            why = str(exc)
    if why:
        raise SweepError(f"{where}: meta.design is not a sequential design ({why})")
    return sequential.Design(tuple(int(n) for n in d["looks"]), float(d["alpha"]), str(d.get("note") or ""))
