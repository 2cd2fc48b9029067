"""Restarts of the external engines (toolkit/engines/restarts.py, `runout run --resume`): LIGGGHTS and
LAMMPS write their own restart files as they go, runout keeps the last one in the run's MAC-ed checkpoint, and a
run stopped by a signal and resumed from it ends as a whole run does: the energy series from t = 0,
every frame, the rest rule's record. It is not the never-stopped run bit for bit after the restart step
(the engine rebuilds its neighbour lists there); up to that step it is, and at that step its state is
the one the restart holds."""
from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import TEMPLATES, small_column, small_column_run, write_scene
from toolkit import checkpoint, engines, packing, physics
from toolkit.engines import lammps_family as lf
from toolkit.engines import restarts
from toolkit.errors import RunoutError

lg = engines.get("liggghts")
RESUMING = [n for n in engines.names() if engines.get(n).resumes and engines.get(n).program is not None]


@pytest.fixture(params=RESUMING)
def family(request):
    """LIGGGHTS and LAMMPS in turn (the engines that resume from their own restart files); skipped,
    saying why, where not installed."""
    why = engines.get(request.param).unavailable()
    if why is not None:
        pytest.skip(f"engine '{request.param}' not available: {why}")
    return request.param


def _runout(*args, cwd):
    return subprocess.Popen([sys.executable, "-m", "toolkit", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_a_restart_marker_is_read_as_checked_numbers_only():
    # its values go back into the deck as -var switches: nothing but numbers of the loop's kinds passes
    ok = lf.restart_marker("restart at step 1200 peak 0.00120285758000765 quiet0 -1 wasfast 0 dropped 1")
    assert ok == {"step": 1200, "peak": 0.00120285758000765, "quiet0": -1, "wasfast": 0, "dropped": 1}
    assert lf.resume_args(ok) == ["-var", "restartstep", "1200", "-var", "r_peak", "0.00120285758000765",
                                  "-var", "r_quiet0", "-1", "-var", "r_wasfast", "0", "-var", "r_dropped", "1"]
    for bad in ("restart at step 12 peak nan quiet0 -1 wasfast 0 dropped 1",
                "restart at step 12 peak -1 quiet0 -1 wasfast 0 dropped 1",
                "restart at step 12 peak 0 quiet0 1.5 wasfast 0 dropped 1",
                "restart at step 12 peak 0 quiet0 40 wasfast 0 dropped 1",      # a quiet run starting later
                "restart at step 12 peak 0 quiet0 -1 wasfast 2 dropped 1",
                "restart at step 12 peak 0 quiet0 -1 wasfast 0 dropped 1; shell rm x",
                "restart at step -3 peak 0 quiet0 -1 wasfast 0 dropped 1",
                "restart at step 12 peak 0 quiet0 -1 wasfast 0"):
        assert lf.restart_marker(bad) is None, bad


@pytest.mark.parametrize("name", RESUMING)
def test_a_deck_writes_its_restarts_on_the_steps_of_its_checks(tmp_path, name):
    # a restart step must be a check's (chunks end on every multiple of the sample), so the loop's values
    # beside it are its own
    sc = small_column(tmp_path / "col", 1)
    grains = packing.initial(sc, 1, progress=False)
    deck = engines.get(name).write(sc, grains, tmp_path / "case", 1).read_text()
    sched = physics.schedule(sc, float(grains.r.min()))
    every = lf.restart_every(sched)
    assert every % sched.sample == 0 and sched.total // every in range(5, 16)
    assert f"restart          {every} post/restart.*" in deck
    assert lf.restart_marker_line() in deck
    assert 'then "read_data data/particles.data" else "read_restart post/restart.${restartstep}"' in deck
    for name in lf.RESUME_VARS:
        assert f"variable         {name} index " in deck


def test_a_checkpoint_of_another_account_is_not_resumed_by_liggghts(tmp_path, capsys):
    # the restart it holds is fed to the engine: only one runout sealed under this user's key is
    sc = small_column(tmp_path / "col", 1)
    out = tmp_path / "run"
    out.mkdir()
    (out / checkpoint.NAME).write_bytes(b"PK\x05\x06" + b"\0" * 18)
    assert not engines._checkpoint_ok(lg, sc, 1, out)
    assert "not resumed, the run starts from t = 0" in capsys.readouterr().err


def _stop_after_a_restart(tmp_path, name) -> tuple[Path, dict]:
    """The small column of seed 1 run in engine ``name`` by `runout run`, stopped by SIGINT once a restart
    is kept; returns its run folder and the checkpoint's record."""
    sc = small_column(tmp_path / "col", 1)
    out = tmp_path / "run"
    proc = _runout("run", str(sc.path), "--engine", name, "-o", str(out), "--no-progress", cwd=tmp_path)
    t0 = time.time()
    while not (out / checkpoint.NAME).is_file() and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.01)
    assert proc.poll() is None, f"the run ended before it could be stopped:\n{proc.communicate()[0]}"
    time.sleep(0.2)     # the checkpoint is renamed into place whole: reading it now is safe
    proc.send_signal(signal.SIGINT)
    text = proc.communicate(timeout=120)[0]
    assert proc.returncode != 0, text
    assert "--resume continues it" in text, text
    identity = restarts.expected(name, sc, 1, engines.get(name).version())
    return out, checkpoint.verify(out / checkpoint.NAME, identity, ("restart",))


def test_an_interrupted_run_resumed_from_its_restart_ends_as_a_whole_run(tmp_path, family):
    out, meta = _stop_after_a_restart(tmp_path, family)
    stopped = json.loads((out / "result.json").read_text())
    assert (stopped["status"], stopped["stop"]) == ("failed", "interrupted")
    assert f"restart at step {meta['step']}" in stopped["message"] and "--resume" in stopped["message"]
    assert not list((out / "case" / "post").glob("restart.*"))      # kept in the checkpoint, not twice
    proc = _runout("run", str(tmp_path / "col" / "scene.toml"), "--engine", family, "-o", str(out),
                   "--no-progress", "--resume", cwd=tmp_path)
    text = proc.communicate(timeout=300)[0]
    assert proc.returncode == 0, text
    info = json.loads((out / "result.json").read_text())
    assert info["status"] == "ok" and info["stop"] == "at_rest", info["message"]
    step = meta["step"]
    assert info["resumed"] == [{"step": step, "t": step * info["dt"]}]
    assert f"-var restartstep {step} " in info["command"]
    # the whole run read back: the energy series from t = 0, the frames from the first
    t = info["energy"]["t"]
    assert t[0] == 0.0 and all(b > a for a, b in zip(t, t[1:])) and t[-1] == pytest.approx(info["simulated_time"])
    pvd = (out / "frames.pvd").read_text()
    assert 'timestep="0.0"' in pvd and pvd.count("<DataSet") >= info["simulated_time"] / 0.05 - 1
    assert not (out / checkpoint.NAME).exists() and not list((out / "case" / "post").glob("restart.*"))
    # against the run that was never stopped (the same deck, the same restarts): the same numbers up to the
    # restart step, bit for bit; at it the same state (the thermo row the restart's velocities give); after
    # it a neighbour-list rebuild apart, so within chaos' reach after one check, not more
    _, whole = small_column_run(family, 1)
    w = json.loads((whole / "result.json").read_text())["energy"]
    upto = [k for k, s in enumerate(w["t"]) if s <= step * info["dt"] + 1e-12]
    assert [w["kinetic"][k] for k in upto] == [info["energy"]["kinetic"][k] for k in upto]
    after = upto[-1] + 1
    assert w["t"][after] == pytest.approx(t[after])
    assert info["energy"]["kinetic"][after] == pytest.approx(w["kinetic"][after], rel=1e-2)


def test_a_case_resumed_by_hand_is_refused_by_import_saying_why(tmp_path, family):
    # its log starts at the restart: runout would read a run without its beginning as a whole one
    sc = small_column(tmp_path / "col", 1)
    case = tmp_path / "case"
    engines.emit(family, sc, case, progress=False)
    eng = engines.get(family)
    exe = eng.program.path()
    first = subprocess.run([exe, "-in", "in.runout", "-log", eng.log_name], cwd=case, capture_output=True,
                           text=True, timeout=300)
    marks = [lf.restart_marker(ln[len(lf.MARKER):]) for ln in first.stdout.splitlines() if ln.startswith(lf.MARKER)]
    marks = [m for m in marks if m is not None]
    assert marks, first.stdout[-2000:]
    again = subprocess.run([exe, "-in", "in.runout", "-log", eng.log_name, *lf.resume_args(marks[0])], cwd=case,
                           capture_output=True, text=True, timeout=300)
    assert "runout: finished" in again.stdout, again.stdout[-2000:]
    with pytest.raises(RunoutError, match="resumed by hand from a restart file"):
        engines.import_case(case, tmp_path / "imported")


@pytest.mark.study      # about 40 s an engine: two runs of a sliding layer and one stopped
def test_a_run_resumed_after_its_friction_drop_goes_on_with_the_friction_after_it(tmp_path, family):
    # the restart holds the grains, not the deck's tables: a run resumed past the drop must read the
    # drop's tables again, or the layer it resumes would brake on the friction before the drop
    text = (TEMPLATES / "friction-drop" / "scene.toml").read_text()
    text = re.sub(r"(?m)^at = [0-9.]+", "at = 0.2", text)
    text = re.sub(r"(?m)^duration = [0-9.]+", "duration = 0.6", text)
    sc = write_scene(tmp_path / "fd", text)
    out = tmp_path / "run"
    whole = engines.simulate(family, sc, tmp_path / "whole", progress=False)
    drop = round(0.2 / whole["dt"])
    proc = _runout("run", str(sc.path), "--engine", family, "-o", str(out), "--no-progress", cwd=tmp_path)
    identity = restarts.expected(family, sc, sc.packing.seed, engines.get(family).version())
    t0 = time.time()
    step = -1
    while step <= drop and proc.poll() is None and time.time() - t0 < 300:
        try:
            step = checkpoint.verify(out / checkpoint.NAME, identity, ("restart",))["step"]
        except checkpoint.CheckpointError:     # none yet
            pass
        time.sleep(0.02)
    assert step > drop, f"no restart after the drop before the run ended:\n{proc.communicate()[0]}"
    proc.send_signal(signal.SIGINT)
    assert proc.communicate(timeout=120)[0]
    info = engines.simulate(family, sc, out, progress=False, resume=True)
    assert info["status"] == "ok" and info["resumed"][0]["step"] > drop, info["message"]
    t, k = info["energy"]["t"], info["energy"]["kinetic"]
    after = next(i for i, s in enumerate(t) if s > info["resumed"][0]["t"] + 1e-12)
    # three checks on: measured 1e-5 to 1e-4 in LIGGGHTS, and 1 % to 18 % where its tables before the drop stay
    assert t[after:after + 3] == pytest.approx(whole["energy"]["t"][after:after + 3])
    assert k[after:after + 3] == pytest.approx(whole["energy"]["kinetic"][after:after + 3], rel=1e-2)


def test_a_resume_whose_dumps_were_changed_since_is_refused_by_name(tmp_path, family):
    # the frames and exit records up to the restart are read back as the resumed run's own: sealed with it
    out, meta = _stop_after_a_restart(tmp_path, family)
    frames = sorted(f for f in (out / "case" / "post").glob("frame.*") if restarts._step(f.name) <= meta["step"])
    assert frames and set(meta["dumps"]) >= {f.name for f in frames}
    with open(frames[-1], "a") as fh:
        fh.write("1 1 0.001 0.5 0.5 0 0 0\n")
    sc = small_column(tmp_path / "col", 1)
    with pytest.raises(checkpoint.CheckpointError, match=rf"dumps up to step {meta['step']} are not those the run "
                                                         rf"wrote \(changed: {re.escape(frames[-1].name)}\)"):
        engines.simulate(family, sc, out, progress=False, resume=True)
