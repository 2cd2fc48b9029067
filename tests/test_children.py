"""Engines die with runout: TERM (what `timeout` and schedulers send) and KILL leave no engine running."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from toolkit import engines


def _engine_pids(folder: Path) -> list[int]:
    """Processes whose working directory is inside ``folder`` (an engine and its MPI ranks run there)."""
    found = []
    root = str(folder.resolve())
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cwd = os.readlink(d / "cwd")
        except OSError:
            continue
        if cwd.startswith(root) and int(d.name) != os.getpid():
            found.append(int(d.name))
    return found


def _start(tmp_path, engine, extra=()):
    """runout running a long column collapse in ``engine``, once the engine is running."""
    from conftest import SMALL_COLUMN, small_column

    folder = tmp_path / "scene"
    small_column(folder, 1)   # the packing long.toml shares (run settings aside), settled in the cache beside it
    scene = folder / "long.toml"
    scene.write_text(SMALL_COLUMN.format(seed=1).replace("duration = 1.5", "duration = 60.0")
                     .replace("stop_when_kinetic_below = 1e-4", "stop_when_kinetic_below = 0.0"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "toolkit", "run", str(scene), "--engine", engine, "-o", str(out),
                             "--no-progress", *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline:          # until the engine itself is running in the case folder
        if (out / "case").is_dir() and _engine_pids(out / "case"):
            time.sleep(1.0)
            return proc, out
        if proc.poll() is not None:
            pytest.fail(f"runout ended before the engine started: {proc.stdout.read().decode()[-2000:]}")
        time.sleep(0.2)
    proc.kill()
    pytest.fail("the engine did not start within 120 s")


def _gone(folder: Path, within: float = 15.0) -> list[int]:
    deadline = time.time() + within
    while time.time() < deadline:
        left = _engine_pids(folder)
        if not left:
            return []
        time.sleep(0.2)
    return _engine_pids(folder)


CASES = [("yade", ()), ("liggghts", ()), ("liggghts", ("--np", "2")), ("lammps", ()), ("lammps", ("--np", "2"))]
IDS = ["yade", "liggghts", "liggghts-np2", "lammps", "lammps-np2"]


@pytest.mark.slow
@pytest.mark.parametrize("engine,extra", CASES, ids=IDS)
def test_sigterm_stops_the_engine_and_records_the_interruption(tmp_path, engine, extra):
    why = engines.unavailable(engine)
    if why:
        pytest.skip(f"engine '{engine}' not available: {why}")
    proc, out = _start(tmp_path, engine, extra)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    left = _gone(out / "case")
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"engine processes still running after runout got SIGTERM: {left}"
    info = json.loads((out / "result.json").read_text())
    assert info["stop"] == "interrupted" and info["status"] == "failed"
    assert proc.returncode != 0


@pytest.mark.slow
@pytest.mark.parametrize("engine,extra", CASES, ids=IDS)
def test_sigkill_of_runout_leaves_no_engine_running(tmp_path, engine, extra):
    # SIGKILL runs no handler: the watchdog kills the engine's process group, MPI ranks included
    why = engines.unavailable(engine)
    if why:
        pytest.skip(f"engine '{engine}' not available: {why}")
    proc, out = _start(tmp_path, engine, extra)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    left = _gone(out / "case")
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"engine processes still running after runout was killed: {left}"


def test_sigterm_during_a_reference_run_records_the_interruption(tmp_path):
    # the in-process engine also stops at the user's signal and says so, rather than vanishing
    from conftest import SMALL_COLUMN, small_column

    folder = tmp_path / "scene"
    small_column(folder, 1)   # the packing long.toml shares (run settings aside), settled in the cache beside it
    scene = folder / "long.toml"
    scene.write_text(SMALL_COLUMN.format(seed=1).replace("duration = 1.5", "duration = 60.0")
                     .replace("stop_when_kinetic_below = 1e-4", "stop_when_kinetic_below = 0.0"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "toolkit", "run", str(scene), "-o", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 120
    while time.time() < deadline and not list((out / "frames").glob("frame_00001.vtu")):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    info = json.loads((out / "result.json").read_text())
    assert info["stop"] == "interrupted" and "SIGTERM" in info["message"]
    assert proc.returncode == 130 and not (out / ".runout.lock").exists()


def _descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (children, their children ...), from /proc."""
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_bytes().rsplit(b")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out.update(kids)
        todo.extend(kids)
    return out


def _running(pids) -> list[int]:
    from toolkit.workers import alive

    return [p for p in pids if alive(p)]


KILLED = [pytest.param("run", signal.SIGKILL, id="run-SIGKILL"), pytest.param("run", signal.SIGTERM, id="run-SIGTERM"),
          # the issue's own case, a sweep's pool: a study (make test-studies, run by CI), 15 s
          pytest.param("sweep", signal.SIGKILL, id="sweep-SIGKILL", marks=pytest.mark.study)]


@pytest.mark.parametrize("command,sig", KILLED)
def test_workers_of_a_killed_multi_packing_run_die_and_start_no_run(tmp_path, command, sig):
    # `run --seeds 4 --jobs 2` or `sweep --jobs 2` killed: their workers kept running, and one started a new
    # run after the parent had died; now each worker watches the runout that started it
    from conftest import SHORT_COLUMN, short_column

    folder = tmp_path / "scene"
    for s in (1, 2, 3, 4):
        short_column(folder, s, settled=True)
    scene = folder / "long.toml"
    scene.write_text(SHORT_COLUMN.format(seed=1).replace("duration = 1.5", "duration = 60.0")
                     .replace("stop_when_kinetic_below = 1e-4", "stop_when_kinetic_below = 0.0"))
    out = tmp_path / "out"
    how = (["run", str(scene), "--seeds", "4", "--no-progress"] if command == "run" else
           # a run setting varied: the packings are the settled ones (their key leaves [run] out)
           ["sweep", str(scene), "--vary", "run.dt_fraction=0.2,0.25", "--seeds", "2"])
    proc = subprocess.Popen([sys.executable, "-m", "toolkit", *how, "--jobs", "2", "-o", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 180
    while time.time() < deadline and len(list(out.rglob("frames/frame_00001.vtu"))) < 2:
        time.sleep(0.2)
    started = {p.parent.parent for p in out.rglob("frames/frame_00001.vtu")}
    kids = _descendants(proc.pid)
    assert len(started) == 2 and kids, "the two first runs did not start"
    proc.send_signal(sig)
    proc.wait(timeout=60)
    deadline = time.time() + 20
    while time.time() < deadline and _running(kids):
        time.sleep(0.2)
    left = _running(kids)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"worker processes still running 20 s after runout ended: {left}"
    time.sleep(1.0)
    now = {p.parent.parent for p in out.rglob("frames/frame_00001.vtu")}
    assert now == started, f"a run started after runout ended: {sorted(now - started)}"
