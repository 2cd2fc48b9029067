"""Sweeps beyond one process: a plan run as shards in separate processes, by a real Dask cluster and
by the tasks of a SLURM job array, gives the tables of one local sweep; a killed shard, rerun, redoes
only what had not finished."""
from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import short_column
from toolkit.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
# two packings a point: the verdicts have a scatter to judge against (Welch's t, packings needed)
VARY = ["--vary", "friction=0.2,0.6", "--seeds", "2", "--set", "run.duration=1.0"]


def _env(**extra) -> dict:
    """This tree's toolkit in every child process (bash, Dask workers), whatever is installed."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.update(extra)
    return env


def _tables(folder: Path) -> dict:
    """sweep.csv and runs.csv without their timing columns (the only ones two machines may differ in),
    and the verdicts (verdicts.json)."""
    out = {}
    for name in ("sweep.csv", "runs.csv"):
        with open(folder / name) as fh:
            out[name] = [{k: v for k, v in r.items() if "wall_seconds" not in k} for r in csv.DictReader(fh)]
    out["verdicts"] = json.loads((folder / "verdicts.json").read_text())["verdicts"]
    return out


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """One local sweep: 2 friction values x 2 packings of the short column, the reference to match."""
    root = tmp_path_factory.mktemp("cluster")
    short_column(root / "col")
    scene = str(root / "col" / "scene.toml")
    old = os.environ.get("RUNOUT_CACHE")
    os.environ["RUNOUT_CACHE"] = str(root / "local-cache")
    try:
        # on every core: each run is deterministic from its packing, so the tables are those of --jobs 1
        assert cli_main(["sweep", scene, *VARY, "--jobs", "2", "-o", str(root / "local")]) == 0
    finally:
        os.environ.pop("RUNOUT_CACHE") if old is None else os.environ.__setitem__("RUNOUT_CACHE", old)
    return {"root": root, "scene": scene, "tables": _tables(root / "local")}


def _plan(local, tmp_path, *extra, fresh: bool = False) -> Path:
    """A plan of the local sweep's grid in tmp_path/plan; unless ``fresh``, its cache starts as a copy of
    a first plan's, so planning finds every packing settled (the tests stay short)."""
    plan = tmp_path / "plan"
    first = local["root"] / "first-plan"
    if not fresh:
        if not first.is_dir():
            assert cli_main(["sweep", local["scene"], *VARY, "--jobs", "1", "--plan", str(first)]) == 0
        shutil.copytree(first / "cache", plan / "cache")
        shutil.copyfile(first / ".runout-study.json", plan / ".runout-study.json")   # a sweep's own folder
    assert cli_main(["sweep", local["scene"], *VARY, "--jobs", "1", "--plan", str(plan), *extra]) == 0
    return plan


def _toolkit(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "toolkit", "sweep", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


def test_plan_writes_one_entry_per_run_and_settles_each_packing_once(local, tmp_path, capsys):
    plan = _plan(local, tmp_path, fresh=True)
    assert "4 packings settled" in capsys.readouterr().out
    doc = json.loads((plan / "manifest.json").read_text())
    runs = doc["runs"]
    assert len(runs) == 4 and {r["run_dir"] for r in runs} == {f"runs/friction={f}/seed-{s}" for f in ("0.2", "0.6")
                                                                for s in (1, 2)}
    for r in runs:
        assert r["engine"] == "ref" and r["seed"] in (1, 2) and len(r["id"]) == 16 and r["raw"]["run"]["duration"] == 1.0
    # friction acts while the packing settles, so each point has its own packings: four, cached in the plan
    assert len(list((plan / "cache").glob("packing-*.csv"))) == 4
    assert not (plan / "runs").exists()      # planning runs nothing


@pytest.mark.study   # 17-30 s: a study (make test-studies, run by CI), the suite's time kept under 12 min
def test_shards_in_two_processes_then_collect_give_the_local_sweeps_tables(local, tmp_path):
    plan = _plan(local, tmp_path)
    # the shards must use the plan's packings: a cache anywhere else staying empty shows no one settled
    env = _env(RUNOUT_CACHE=str(tmp_path / "elsewhere"))
    procs = [_toolkit("--run", str(plan), "--shard", f"{i}/2", "--jobs", "1", env=env) for i in (1, 2)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert all("2 of 2 runs ended ok" in o for o in outs)
    assert not (tmp_path / "elsewhere").exists()
    assert cli_main(["sweep", "--collect", str(plan)]) == 0
    tables = _tables(plan)
    assert tables == local["tables"]
    # the verdicts too: the same rows, p-values and packings needed, judged the same way
    (v,) = tables["verdicts"]
    assert (v["reference"], v["group"], v["paired"]) == ("friction=0.2", "friction=0.6", False)
    front = next(r for r in v["rows"] if r["metric"] == "front_q95")
    assert front["test"] == "Welch t" and front["n_a"] == front["n_b"] == 2 and front["p"] is not None


def test_collect_names_the_runs_not_finished(local, tmp_path, capsys):
    plan = _plan(local, tmp_path)
    assert cli_main(["sweep", "--run", str(plan), "--shard", "2/2", "--jobs", "1"]) == 0
    assert cli_main(["sweep", "--collect", str(plan)]) == 3
    out = capsys.readouterr().out
    assert "2 of 4 runs not finished: friction=0.2 seed 1, friction=0.6 seed 1" in out
    with open(plan / "sweep.csv") as fh:
        status = {r["friction"]: r["status"] for r in csv.DictReader(fh)}
    assert status == {"0.2": "missing 1, ok 1", "0.6": "missing 1, ok 1"}
    md = (plan / "sweep.md").read_text()
    assert "2 of 4 runs have not finished" in md
    # the verdicts are on the runs that finished, one a side here, and say which did not
    (v,) = json.loads((plan / "verdicts.json").read_text())["verdicts"]
    assert v["missing"] == {"reference": ["friction=0.2 seed 1"], "group": ["friction=0.6 seed 1"]}
    assert {r["verdict"] for r in v["rows"]} == {"inconclusive"} and all(r["n_a"] == 1 for r in v["rows"])
    assert "not finished: 1 of friction=0.2, 1 of friction=0.6 runs" in out and "not finished: 1 of" in md


def test_a_killed_shard_rerun_completes_without_redoing_finished_runs(local, tmp_path):
    plan = _plan(local, tmp_path)
    records = [plan / "runs" / f"friction={f}" / "seed-1" / "sweep-run.json" for f in ("0.2", "0.6")]
    proc = _toolkit("--run", str(plan), "--jobs", "1", env=_env())
    deadline = time.monotonic() + 240
    while not records[0].is_file() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)       # mid-way through the second run: a lock, no record
    proc.communicate()
    assert records[0].is_file() and not records[1].is_file(), "the shard finished before it was killed"
    first = records[0].stat().st_mtime_ns
    again = _toolkit("--run", str(plan), "--jobs", "1", env=_env())
    out = again.communicate(timeout=300)[0]
    assert again.returncode == 0, out
    assert out.count("(kept;") == 1 and "friction=0.2 seed 1: ok (kept;" in out
    assert records[0].stat().st_mtime_ns == first and records[1].is_file()
    assert cli_main(["sweep", "--collect", str(plan)]) == 0
    assert _tables(plan) == local["tables"]


def test_a_run_whose_folder_was_refused_is_tried_again_by_the_next_shard_run(local, tmp_path, capsys):
    # a folder that could not be written (here a user's file in it) says nothing of the run: not kept as its end
    plan = _plan(local, tmp_path)
    blocked = plan / "runs" / "friction=0.2" / "seed-2"
    blocked.mkdir(parents=True)
    (blocked / "mine.txt").write_text("mine")
    assert cli_main(["sweep", "--run", str(plan), "--jobs", "1"]) != 0
    assert "friction=0.2 seed 2: failed" in capsys.readouterr().out
    (blocked / "mine.txt").unlink()
    assert cli_main(["sweep", "--run", str(plan), "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "friction=0.2 seed 2: ok" in out and out.count("(kept;") == 3


def test_shard_and_manifest_errors_are_named(local, tmp_path, capsys):
    assert cli_main(["sweep", "--run", str(tmp_path / "nothing")]) == 2
    assert "no sweep manifest here" in capsys.readouterr().err
    plan = _plan(local, tmp_path)
    for bad in ("3/2", "0/2", "1", "a/b"):
        assert cli_main(["sweep", "--run", str(plan), "--shard", bad]) == 2
        assert "expected I/N" in capsys.readouterr().err
    doc = json.loads((plan / "manifest.json").read_text())
    doc["runs"][0]["seed"] = 7                # edited by hand: no longer the run its id names
    (plan / "manifest.json").write_text(json.dumps(doc))
    assert cli_main(["sweep", "--collect", str(plan)]) == 2
    assert "does not match its id" in capsys.readouterr().err


def test_a_grid_point_past_the_budget_is_refused_before_any_run(local, tmp_path, capsys):
    # a step far below the grains' critical step: more steps than MAX_STEPS, named with --allow-large
    argv = ["sweep", local["scene"], "--vary", "run.duration=1.0,1e9", "--seeds", "1", "--jobs", "1",
            "-o", str(tmp_path / "out")]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert "grid point run.duration=1e+09" in err and "--allow-large" in err
    assert not (tmp_path / "out" / "runs").exists()


# ----------------------------------------------------------------------------------------------
# Dask: a real local cluster (a scheduler and two single-threaded workers, separate processes)


@pytest.fixture
def dask_cluster(tmp_path):
    pytest.importorskip("distributed", reason="dask.distributed is not installed (pip install '.[dask]')")
    from distributed import Client

    sched_file = tmp_path / "scheduler.json"
    env = _env()
    logs = []

    def start(*args):
        log = open(tmp_path / f"dask-{len(logs)}.log", "w")
        logs.append(log)
        return subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=tmp_path, env=env, stdout=log,
                                stderr=subprocess.STDOUT)

    procs = [start("scheduler", "--scheduler-file", str(sched_file), "--port", "0", "--no-dashboard")]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline and procs[0].poll() is None:
            time.sleep(0.1)
        assert sched_file.is_file(), "the Dask scheduler did not start"
        for _ in range(2):
            procs.append(start("worker", "--scheduler-file", str(sched_file), "--nworkers", "1", "--nthreads", "1",
                               "--no-dashboard"))
        with Client(scheduler_file=str(sched_file), timeout="30s") as c:
            c.wait_for_workers(2, timeout=120)
        yield sched_file
    finally:
        for p in reversed(procs):                 # by pid, workers first
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for log in logs:
            log.close()


@pytest.mark.study  # ~35 s (a local Dask cluster started and stopped); the shards and SLURM tests stay in the suite
def test_a_sweep_on_a_dask_cluster_matches_the_local_pool(local, tmp_path, dask_cluster):
    out = tmp_path / "dask"
    argv = ["sweep", local["scene"], *VARY, "--executor", "dask", "--scheduler-file", str(dask_cluster),
            "-o", str(out)]
    assert cli_main(argv) == 0
    assert _tables(out) == local["tables"]
    assert len(list((out / "cache").glob("packing-*.csv"))) == 4   # settled once, in the sweep's own cache


def test_dask_without_a_scheduler_is_a_named_error_before_any_run(local, tmp_path, capsys):
    argv = ["sweep", local["scene"], *VARY, "--executor", "dask", "-o", str(tmp_path / "o")]
    assert cli_main(argv) == 2
    assert "either --scheduler ADDRESS or --scheduler-file F" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------------------------
# SLURM: the job-array script, its tasks run as written (bash, SLURM_ARRAY_TASK_ID), concurrently


@pytest.mark.study   # 14 s: a study (make test-studies, run by CI); the suite keeps the killed-shard rerun
def test_the_slurm_array_tasks_run_as_written_and_collect_after_them(local, tmp_path):
    plan = _plan(local, tmp_path, "--emit-slurm", "--shards", "2", "--throttle", "1",
                 "--sbatch=--partition=short", "--sbatch", "time=00:10:00")
    slurm = plan / "slurm"
    shards = (slurm / "shards.sbatch").read_text()
    for line in ("#SBATCH --array=0-1%1", "#SBATCH --partition=short", "#SBATCH --time=00:10:00"):
        assert line in shards.splitlines(), line
    collect = (slurm / "collect.sbatch").read_text()
    assert "#SBATCH --partition=short" in collect and "--collect" in collect
    submit = (slurm / "submit.sh").read_text()
    assert 'sbatch --dependency="afterany:$jid"' in submit and "collect.sbatch" in submit
    # the array's tasks, at once, as SLURM would start them (bash reads #SBATCH lines as comments)
    tasks = [subprocess.Popen(["bash", str(slurm / "shards.sbatch")], cwd=tmp_path, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, env=_env(SLURM_ARRAY_TASK_ID=str(i)))
             for i in range(2)]
    outs = [t.communicate(timeout=300)[0] for t in tasks]
    assert [t.returncode for t in tasks] == [0, 0], outs
    assert "shard 1/2" in outs[0] and "shard 2/2" in outs[1]
    done = subprocess.run(["bash", str(slurm / "collect.sbatch")], cwd=tmp_path, capture_output=True, text=True,
                          env=_env(), timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert _tables(plan) == local["tables"]


def test_an_sbatch_option_cannot_add_lines_to_the_script(local, tmp_path, capsys):
    argv = ["sweep", local["scene"], *VARY, "--plan", str(tmp_path / "p"), "--emit-slurm",
            "--sbatch=--partition=a\n#SBATCH --wrap=rm"]
    assert cli_main(argv) == 2
    assert "not one sbatch option" in capsys.readouterr().err


def test_the_sweeps_verdicts_are_runout_compares_on_the_same_runs(local, tmp_path):
    # one implementation of the verdicts: a point against the reference point gives exactly what
    # runout compare gives on the two points' run folders (deposit profiles on shared bins included)
    from toolkit import compare

    runs = local["root"] / "local" / "runs"
    compare.compare({"friction=0.2": [runs / "friction=0.2"], "friction=0.6": [runs / "friction=0.6"]},
                    tmp_path / "report", across_scenes=True)
    (want,) = compare.read_metrics(tmp_path / "report")["verdicts"]
    (got,) = local["tables"]["verdicts"]
    for key in ("reference", "group", "rows", "descriptive", "paired", "paired_seeds", "holm_m", "alpha"):
        assert got[key] == want[key], key


def test_a_shard_runs_from_the_plan_alone_when_the_scene_file_is_gone(local, tmp_path):
    # a plan copied to a cluster carries its scenes in manifest.json: the scene file it was made from
    # may be elsewhere or gone (it used to be copied into each run's inputs/, and the shard failed)
    col = tmp_path / "col"
    shutil.copytree(Path(local["scene"]).parent, col, ignore=shutil.ignore_patterns(".runout-cache"))
    _plan(local, tmp_path / "warm")                 # the first plan exists: its packings are settled
    plan = tmp_path / "plan"
    shutil.copytree(local["root"] / "first-plan" / "cache", plan / "cache")
    shutil.copyfile(local["root"] / "first-plan" / ".runout-study.json", plan / ".runout-study.json")
    assert cli_main(["sweep", str(col / "scene.toml"), *VARY, "--jobs", "1", "--plan", str(plan)]) == 0
    shutil.rmtree(col)
    assert cli_main(["sweep", "--run", str(plan), "--shard", "1/2", "--jobs", "1"]) == 0
    copies = sorted(plan.glob("runs/*/seed-*/inputs/scene.toml"))
    assert copies and any("friction = 0.2" in c.read_text() for c in copies)   # the point's scene, not the base


def test_the_slurm_array_asks_for_an_estimated_time_and_memory_and_logs_per_job(local, tmp_path, capsys):
    # a job without --time gets the partition's default (often too short); logs named by array job and task
    plan = _plan(local, tmp_path, "--emit-slurm", "--shards", "9")
    err = capsys.readouterr().err
    assert "--shards 9 for 4 runs: 4 array tasks of one run each" in err        # no task left with nothing
    lines = (plan / "slurm" / "shards.sbatch").read_text().splitlines()
    assert "#SBATCH --array=0-3" in lines and f"#SBATCH --output={plan.resolve()}/slurm/shard-%A_%a.out" in lines
    (time_line,) = [x for x in lines if x.startswith("#SBATCH --time=")]
    h, m, s = (int(v) for v in time_line.split("=")[1].split(":"))
    assert 10 <= 60 * h + m <= 60 and s == 0          # start-up, then twice one small column at 2e6 steps/s
    (mem_line,) = [x for x in lines if x.startswith("#SBATCH --mem=")]
    assert 200 <= int(mem_line.split("=")[1].rstrip("M")) <= 4096


def test_an_sbatch_time_replaces_the_estimate(local, tmp_path):
    plan = _plan(local, tmp_path, "--emit-slurm", "--shards", "2", "--sbatch=--time=02:00:00", "--sbatch=--mem=1G")
    lines = (plan / "slurm" / "shards.sbatch").read_text().splitlines()
    assert [x for x in lines if x.startswith("#SBATCH --time")] == ["#SBATCH --time=02:00:00"]
    assert [x for x in lines if x.startswith("#SBATCH --mem")] == ["#SBATCH --mem=1G"]
