"""Executors of a sweep's manifest: the local process pool, a Dask cluster, and SLURM job arrays.

Each takes the tasks of a plan (all, or one shard) and runs them with
:func:`toolkit.sweep.manifest.run_task`, which keeps a finished run and redoes anything else; so any
executor may be stopped and started again, and several may work on separate shards of one plan.
Settling comes first, once per distinct packing: two runs of the same packing never settle it twice
or race for its cache file.
"""
from __future__ import annotations

import math
import re
import shlex
import sys
import time
from pathlib import Path

from .. import fileio
from .. import workers as workers_mod
from .grid import SweepError
from .manifest import kept, packing_file, run_in_worker, run_task, settle_in_worker, settle_task

EXECUTORS = ("local", "dask")


def to_settle(tasks) -> list:
    """One task per distinct packing that a task still to run needs settled."""
    out, seen = [], set()
    for t in tasks:
        if not t.force and kept(t, metrics=False):
            continue
        key = packing_file(t)
        if key is not None and key not in seen:
            seen.add(key)
            out.append(t)
    return out


def local(tasks, jobs: int, stream) -> list:
    """The tasks in ``jobs`` processes (in this process for jobs = 1); one progress line per run."""
    import multiprocessing
    from concurrent.futures import as_completed

    from ..dem.jit import share_cores

    if jobs > 1 and multiprocessing.current_process().daemon:
        # a daemonic process (a Dask worker, a pool's child) may not start processes of its own
        print(f"note: in a daemonic worker process: {len(tasks)} runs one after another, not in {jobs} "
              "processes", file=stream, flush=True)
        jobs = 1
    settle = to_settle(tasks)
    rows = [None] * len(tasks)
    total = len(tasks)
    t_start = time.perf_counter()
    if jobs == 1:
        for t in settle:
            settle_task(t)
        for i, t in enumerate(tasks):
            rows[i] = run_task(t)
            progress(stream, i + 1, total, rows[i], t_start)
        return rows
    workers = min(jobs, max(len(tasks), 1))
    with workers_mod.pool(workers, share_cores, (workers,)) as pool:
        try:
            if settle:
                print(f"settling {len(settle)} packings", file=stream, flush=True)
                for f in as_completed([pool.submit(settle_task, t) for t in settle]):
                    f.result()
            futs = {pool.submit(run_task, t): i for i, t in enumerate(tasks)}
            done = 0
            for f in as_completed(futs):
                i = futs[f]
                rows[i] = f.result()
                done += 1
                progress(stream, done, total, rows[i], t_start)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return rows


def check(executor: str, scheduler: str | None = None, scheduler_file: str | None = None):
    """Refuse an executor that cannot start, before anything is planned or settled."""
    if executor not in EXECUTORS:
        raise SweepError(f"--executor {executor}: unknown (known: {', '.join(EXECUTORS)})")
    if executor != "dask":
        if scheduler is not None or scheduler_file is not None:
            raise SweepError("--scheduler / --scheduler-file go with --executor dask")
        return
    if (scheduler is None) == (scheduler_file is None):
        raise SweepError("--executor dask: give the scheduler, either --scheduler ADDRESS or --scheduler-file F")
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise SweepError("--executor dask: dask.distributed is not installed (pip install 'runout[dask]')") from None
    if scheduler_file is not None and not Path(scheduler_file).is_file():
        raise SweepError(f"--scheduler-file {scheduler_file}: no such file (is the scheduler running?)")


def dask_client(scheduler: str | None = None, scheduler_file: str | None = None):
    """A client of a running Dask scheduler (an address, or the file ``dask scheduler --scheduler-file``
    writes)."""
    check("dask", scheduler, scheduler_file)
    from distributed import Client

    try:
        if scheduler_file is not None:
            return Client(scheduler_file=str(scheduler_file), timeout="30s")
        return Client(scheduler, timeout="30s")
    except (OSError, TimeoutError) as exc:
        where = scheduler or scheduler_file
        raise SweepError(f"--executor dask: cannot reach the scheduler {where}: {exc}") from None


def dask(tasks, stream, scheduler: str | None = None, scheduler_file: str | None = None) -> list:
    """The tasks on a Dask cluster, one task per run. Dask workers are daemonic processes, which may
    not start processes of their own: run_task runs in the worker (an external engine is a plain
    subprocess, which they may)."""
    from distributed import as_completed

    client = dask_client(scheduler, scheduler_file)
    rows = [None] * len(tasks)
    total = len(tasks)
    t_start = time.perf_counter()
    with client:
        threads = {n for n in client.nthreads().values()}
        if any(n > 1 for n in threads):
            print(f"note: Dask workers with {max(threads)} threads run that many runs at once in one process; "
                  "start them with --nthreads 1 (a run is CPU-bound and single-threaded)", file=stream, flush=True)
        settle = to_settle(tasks)
        if settle:
            print(f"settling {len(settle)} packings on the cluster", file=stream, flush=True)
            for f in as_completed(client.map(settle_in_worker, settle, pure=False)):
                f.result()
        futs = client.map(run_in_worker, tasks, pure=False)
        index = {f.key: i for i, f in enumerate(futs)}
        done = 0
        for f in as_completed(futs):
            i = index[f.key]
            rows[i] = f.result()
            done += 1
            progress(stream, done, total, rows[i], t_start)
    return rows


def progress(stream, done, total, row, t_start):
    sc = row.get("scalars") or {}
    dep = sc.get("front_q95")
    wall = row.get("wall_seconds")
    how = "kept" if row.get("kept") else (f"{wall:.1f} s" if wall is not None else "-")
    msg = (row.get("message") or "")
    msg = msg if len(msg) <= 60 else msg[:57] + "..."
    print(f"[{done:>{len(str(total))}}/{total}] {row['label']} seed {row['seed']}: {row['status']} ({how}; {msg})"
          + ("" if row.get("at_rest") or row["status"] != "ok" else ", NOT AT REST")
          + (f", runout (q95 front) {dep:.4g} m" if dep is not None else "")
          + f"  [{time.perf_counter() - t_start:.0f} s]", file=stream, flush=True)


# ----------------------------------------------------------------------------------------------
# SLURM

# characters a path may have in an #SBATCH line, which SLURM reads without shell quoting
_SBATCH_SAFE = re.compile(r"[A-Za-z0-9._/+=,:@%-]+")


def sbatch_option(text: str) -> str:
    """An #SBATCH option as given (``--partition=short`` or ``partition=short``), refused if it could
    end the line or start another."""
    opt = text.strip()
    if not opt.startswith("-"):
        opt = "--" + opt
    if not opt or any(c in opt for c in "\n\r\0") or not re.fullmatch(r"--?[A-Za-z][A-Za-z0-9-]*(=.*)?|-[A-Za-z]( .*)?", opt):
        raise SweepError(f"--sbatch {text!r}: not one sbatch option (e.g. --sbatch=--partition=short)")
    return opt


# what a shard's --time and --mem are estimated from (budget.estimate of each run): a rate every engine
# reaches on one core (LIGGGHTS and LAMMPS serial: 3e6-7e6 particle-steps/s here; the reference more),
# twice over, plus a start-up (Python, numba's compile, reading the plan)
SLURM_RATE = 2e6              # particle-steps/s per process
SLURM_STARTUP_S = 600.0
SLURM_MARGIN = 2.0


def slurm_resources(tasks, shards: int, jobs: int) -> tuple[int, int]:
    """(seconds, bytes) to ask SLURM for one array task: the largest shard's runs (``jobs`` at a
    time) at :data:`SLURM_RATE`, and ``jobs`` of the largest run's working set, with a margin."""
    from .. import budget, scene as scene_mod

    cost, mem = [], []
    for t in tasks:
        est = budget.estimate(scene_mod.from_dict(t.raw, t.path), t.seed)
        cost.append(float(est.particles) * est.steps)        # settled already: the plan settled them
        mem.append(est.memory_bytes)
    per_shard = -(-len(tasks) // shards)
    worst = sorted(cost, reverse=True)[:per_shard]
    # jobs processes share the shard's runs, but no faster than its longest run
    seconds = SLURM_STARTUP_S + SLURM_MARGIN * (sum(worst) / max(jobs, 1) + max(worst, default=0.0)) / SLURM_RATE
    memory = int(SLURM_MARGIN * max(mem, default=0) * max(jobs, 1))
    return int(math.ceil(seconds)), memory


def _slurm_time(seconds: int) -> str:
    """SLURM's D-HH:MM:SS, rounded up to whole minutes."""
    minutes = -(-seconds // 60)
    d, rest = divmod(minutes, 24 * 60)
    return (f"{d}-" if d else "") + f"{rest // 60:02d}:{rest % 60:02d}:00"


def emit_slurm(root, shards: int, throttle: int | None = None, sbatch=(), jobs: int = 1,
               python: str | None = None, resources: tuple[int, int] | None = None) -> dict:
    """Write ROOT/slurm/: ``shards.sbatch`` (a job array, one shard per task, at most ``throttle``
    at once), ``collect.sbatch`` (the tables) and ``submit.sh`` (submits both, the collect after the
    array with ``afterany``, so it reports whatever finished). ``resources``: (seconds, bytes) an array
    task asks for (:func:`slurm_resources`) as ``--time`` and ``--mem``, unless ``sbatch`` sets them.
    Logs are ``shard-%A_%a.out``: a resubmission does not overwrite the last one's. Returns their paths."""
    root = Path(root).resolve()
    if shards < 1:
        raise SweepError(f"--shards {shards}: must be >= 1")
    if throttle is not None and throttle < 1:
        raise SweepError(f"--throttle {throttle}: must be >= 1")
    if not _SBATCH_SAFE.fullmatch(str(root)):
        raise SweepError(f"--emit-slurm: the plan folder {root} has characters an #SBATCH line cannot hold "
                         "(spaces, quotes): plan into a plainer path")
    opts = [sbatch_option(o) for o in sbatch]
    py = python or sys.executable
    q_root, q_py = shlex.quote(str(root)), shlex.quote(py)
    slurm = root / "slurm"
    array = f"0-{shards - 1}" + (f"%{throttle}" if throttle else "")
    head = ["#!/bin/bash"]
    shard_lines = head + ["#SBATCH --job-name=runout-sweep", f"#SBATCH --array={array}",
                          f"#SBATCH --cpus-per-task={jobs}", f"#SBATCH --output={slurm}/shard-%A_%a.out"]
    given = {o.split("=", 1)[0].split(" ", 1)[0] for o in opts}
    if resources is not None:
        seconds, memory = resources
        # (a comment of its own line: sbatch reads the rest of an #SBATCH line as arguments)
        if not given & {"--time", "-t"}:
            shard_lines += ["## --time: runout's estimate for the largest shard; --sbatch=--time=... overrides",
                            f"#SBATCH --time={_slurm_time(seconds)}"]
        if memory > 0 and not given & {"--mem", "--mem-per-cpu"}:
            shard_lines += ["## --mem: runout's estimate of the largest run's memory x --jobs; --sbatch=--mem=... "
                            "overrides", f"#SBATCH --mem={-(-memory // 2**20)}M"]
    shard_lines += [f"#SBATCH {o}" for o in opts]
    shard_lines += ["# one shard of the plan per array task; a rerun keeps the runs that finished",
                    "set -euo pipefail",
                    f'PY="${{RUNOUT_PYTHON:-{q_py}}}"',
                    f'exec "$PY" -m toolkit sweep --run {q_root} --shard "$((SLURM_ARRAY_TASK_ID + 1))/{shards}" '
                    f'--jobs "${{SLURM_CPUS_PER_TASK:-{jobs}}}"', ""]
    collect_lines = head + ["#SBATCH --job-name=runout-collect", "#SBATCH --cpus-per-task=1",
                            f"#SBATCH --output={slurm}/collect-%j.out"]
    collect_lines += [f"#SBATCH {o}" for o in opts if not o.startswith(("--array", "--cpus-per-task", "-a"))]
    collect_lines += ["# the tables and plots of whatever finished; names what is missing",
                      "set -euo pipefail",
                      f'PY="${{RUNOUT_PYTHON:-{q_py}}}"',
                      f"exec \"$PY\" -m toolkit sweep --collect {q_root}", ""]
    q_shards, q_collect = shlex.quote(str(slurm / "shards.sbatch")), shlex.quote(str(slurm / "collect.sbatch"))
    submit_lines = ["#!/bin/bash", "# submit the shards, then the collect once they all ended (ok or not)",
                    "set -euo pipefail",
                    f"jid=$(sbatch --parsable {q_shards})",
                    'jid="${jid%%;*}"',
                    f'sbatch --dependency="afterany:$jid" {q_collect}',
                    f'echo "shards: job $jid (logs {slurm}/shard-${{jid}}_*.out); then the collect: '
                    f'{slurm}/collect-JOBID.out"', ""]
    paths = {}
    for name, lines in (("shards.sbatch", shard_lines), ("collect.sbatch", collect_lines),
                        ("submit.sh", submit_lines)):
        p = slurm / name
        fileio.atomic_write_text(p, "\n".join(lines))
        p.chmod(0o755)
        paths[name] = p
    return paths
