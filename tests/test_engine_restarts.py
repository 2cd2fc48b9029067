"""Restarts of the external engines (toolkit/engines/restarts.py, `runout run --resume`): LIGGGHTS, LAMMPS
and YADE's runners write their own restart files as they go, runout keeps the last one in the run's MAC-ed
checkpoint, and a run stopped by a signal and resumed from it ends as a whole run does: the energy series
from t = 0, every frame, the rest rule's record. In LIGGGHTS and LAMMPS it is not the never-stopped run bit
for bit after the restart step (the engine rebuilds its neighbour lists there); up to that step it is, and
at that step its state is the one the restart holds. YADE's runners load every restart back as they go
on, as a resumed run does, so there the resumed run is the never-stopped one bit for bit."""
from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import SHORT_COLUMN, TEMPLATES, small_column, small_column_run, write_scene
from toolkit import checkpoint, engines, packing, physics
from toolkit.engines import lammps_family as lf
from toolkit.errors import RunoutError

lg = engines.get("liggghts")
RESUMING = [n for n in engines.names() if engines.get(n).resumes and engines.get(n).program is not None]
DECKS = [n for n in RESUMING if n != "yade"]         # the engines whose decks write restarts (LIGGGHTS, LAMMPS)
# every engine that resumes from its own restarts; YADE in its native model: what runout does to resume is
# the same for both models, and what the exact model keeps apart (its rolling springs) is the subject of
# test_a_yade_restart_loaded_back_holds_the_state_it_saved (its run to rest is 4 min a stop and resume)
CASES = [(n, {}) for n in DECKS] + [("yade", {"model": "native"})]


def _available(name):
    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")


@pytest.fixture(params=DECKS)
def family(request):
    """LIGGGHTS and LAMMPS in turn (the decks that write restart files); skipped, saying why, where not
    installed."""
    _available(request.param)
    return request.param


@pytest.fixture(params=CASES, ids=["-".join([n, *o.values()]) for n, o in CASES])
def case(request):
    """(engine, options): every engine that resumes from its own restarts (CASES)."""
    _available(request.param[0])
    return request.param


def _keeper(name, sc, out, options):
    return engines.get(name).restarts(sc, 1, out, 0.0, options=options)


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


@pytest.mark.parametrize("name", DECKS)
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


def _flags(options):
    return ["--yade-model", options["model"]] if "model" in options else []


def _stop_after_a_restart(tmp_path, name, options=None) -> tuple[Path, dict]:
    """The small column of seed 1 run in engine ``name`` (with ``options``) by `runout run`, stopped by
    SIGINT once a restart is kept; returns its run folder and the checkpoint's record."""
    options = options or {}
    sc = small_column(tmp_path / "col", 1)
    out = tmp_path / "run"
    proc = _runout("run", str(sc.path), "--engine", name, "-o", str(out), "--no-progress", *_flags(options),
                   cwd=tmp_path)
    t0 = time.time()
    while not (out / checkpoint.NAME).is_file() and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.01)
    assert proc.poll() is None, f"the run ended before it could be stopped:\n{proc.communicate()[0]}"
    time.sleep(0.2)     # the checkpoint is renamed into place whole: reading it now is safe
    proc.send_signal(signal.SIGINT)
    text = proc.communicate(timeout=120)[0]
    assert proc.returncode != 0, text
    assert "--resume continues it" in text, text
    keeper = _keeper(name, sc, out, options)
    return out, checkpoint.verify(out / checkpoint.NAME, keeper.identity, keeper.ARRAYS)


def test_an_interrupted_run_resumes_only_with_its_own_dumps_and_ends_as_a_whole_run(tmp_path, case):
    # (one stopped run for both: the refusal changes nothing, so the same folder then resumes)
    name, options = case
    out, meta = _stop_after_a_restart(tmp_path, name, options)
    sc = small_column(tmp_path / "col", 1)
    keeper = _keeper(name, sc, out, options)
    stopped = json.loads((out / "result.json").read_text())
    assert (stopped["status"], stopped["stop"]) == ("failed", "interrupted")
    assert f"restart at step {meta['step']}" in stopped["message"] and "--resume" in stopped["message"]
    assert not keeper.all_restart_files()       # kept in the checkpoint, not twice
    # the frames and exit records up to the restart are read back as the resumed run's own: sealed with it
    frames = [f for f in keeper.dump_files(meta)[0] if f.name.startswith("frame")]
    assert frames and set(meta["dumps"]) >= {f.name for f in frames}
    kept = frames[-1].read_bytes()
    with open(frames[-1], "a") as fh:
        fh.write("1 1 0.001 0.5 0.5 0 0 0\n")
    with pytest.raises(checkpoint.CheckpointError, match=rf"dumps up to step {meta['step']} are not those the run "
                                                         rf"wrote \(changed: {re.escape(frames[-1].name)}\)"):
        engines.simulate(name, sc, out, progress=False, resume=True, **options)
    frames[-1].write_bytes(kept)
    proc = _runout("run", str(tmp_path / "col" / "scene.toml"), "--engine", name, "-o", str(out),
                   "--no-progress", "--resume", *_flags(options), cwd=tmp_path)
    text = proc.communicate(timeout=300)[0]
    assert proc.returncode == 0, text
    info = json.loads((out / "result.json").read_text())
    assert info["status"] == "ok" and info["stop"] == "at_rest", info["message"]
    step = meta["step"]
    assert info["resumed"] == [{"step": step, "t": step * info["dt"]}]
    assert (info["command"].endswith(" --resume") if name == "yade" else f"-var restartstep {step} " in info["command"])
    # the whole run read back: the energy series from the first sample, the frames from the first
    _, whole = small_column_run(name, 1, **options)
    w = json.loads((whole / "result.json").read_text())["energy"]
    t = info["energy"]["t"]
    assert t[0] == w["t"][0] and all(b > a for a, b in zip(t, t[1:])) and t[-1] == pytest.approx(info["simulated_time"])
    pvd, pvd_whole = (out / "frames.pvd").read_text(), (whole / "frames.pvd").read_text()
    assert pvd.split("<DataSet")[1].split()[0] == pvd_whole.split("<DataSet")[1].split()[0]    # the first frame's time
    assert pvd.count("<DataSet") >= info["simulated_time"] / 0.05 - 1
    assert not (out / checkpoint.NAME).exists() and not keeper.all_restart_files()
    if name == "yade":
        # YADE's runner loaded the same restart back in the run never stopped: the same run, bit for bit
        assert (info["energy"]["t"], info["energy"]["kinetic"]) == (w["t"], w["kinetic"])
        assert (out / "final.csv").read_bytes() == (whole / "final.csv").read_bytes()
        return
    # against the run that was never stopped (the same deck, the same restarts): the same numbers up to the
    # restart step, bit for bit; at it the same state (the thermo row the restart's velocities give); after
    # it a neighbour-list rebuild apart, so within chaos' reach after one check, not more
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


DROP_CASES = [(n, {}) for n in DECKS] + [("yade", {"model": "native"})]


@pytest.fixture(params=DROP_CASES, ids=["-".join([n, *o.values()]) for n, o in DROP_CASES])
def drop_case(request):
    _available(request.param[0])
    return request.param


def _wall_frictions_after(case_out: Path, step: int) -> set:
    """The friction coefficients of YADE's grain-wall contacts in the frames after ``step`` (its contacts_*.txt)."""
    summary = json.loads((case_out / "summary.json").read_text())
    found = set()
    for k, _, name in summary["frames"]:
        if k > step:
            for line in (case_out / name.replace("frame_", "contacts_")).read_text().splitlines()[1:]:
                cols = line.split()
                if cols[2] != "-":
                    found.add(round(float(cols[6]), 12))
    return found


@pytest.mark.study      # about 40 s an engine: two runs of a sliding layer and one stopped
def test_a_run_resumed_after_its_friction_drop_goes_on_with_the_friction_after_it(tmp_path, drop_case):
    # the restart holds the grains, not the deck's tables: a run resumed past the drop must read the
    # drop's tables again, or the layer it resumes would brake on the friction before the drop
    name, options = drop_case
    text = (TEMPLATES / "friction-drop" / "scene.toml").read_text()
    text = re.sub(r"(?m)^at = [0-9.]+", "at = 0.2", text)
    text = re.sub(r"(?m)^duration = [0-9.]+", "duration = 0.6", text)
    sc = write_scene(tmp_path / "fd", text)
    out = tmp_path / "run"
    whole = engines.simulate(name, sc, tmp_path / "whole", progress=False, **options)
    drop = round(0.2 / whole["dt"])
    proc = _runout("run", str(sc.path), "--engine", name, "-o", str(out), "--no-progress", *_flags(options),
                   cwd=tmp_path)
    keeper = engines.get(name).restarts(sc, sc.packing.seed, out, 0.0, options=options)
    t0 = time.time()
    step = -1
    while step <= drop and proc.poll() is None and time.time() - t0 < 300:
        try:
            step = checkpoint.verify(out / checkpoint.NAME, keeper.identity, keeper.ARRAYS)["step"]
        except checkpoint.CheckpointError:     # none yet
            pass
        time.sleep(0.02)
    assert step > drop, f"no restart after the drop before the run ended:\n{proc.communicate()[0]}"
    proc.send_signal(signal.SIGINT)
    assert proc.communicate(timeout=120)[0]
    info = engines.simulate(name, sc, out, progress=False, resume=True, **options)
    assert info["status"] == "ok" and info["resumed"][0]["step"] > drop, info["message"]
    t, k = info["energy"]["t"], info["energy"]["kinetic"]
    if name == "yade":
        # the same run bit for bit (both loaded their restarts back), and after the drop, whether made in the
        # run never stopped after a restart was loaded or in the resumed one, every wall contact has the
        # friction after it (0.3): the drop's MatchMaker is the loaded scene's
        assert (t, k) == (whole["energy"]["t"], whole["energy"]["kinetic"])
        wall_after = float(sc.release.wall_friction)
        for case_out in (tmp_path / "whole" / "case" / "out", out / "case" / "out"):
            assert _wall_frictions_after(case_out, drop) == {round(wall_after, 12)}
        return
    after = next(i for i, s in enumerate(t) if s > info["resumed"][0]["t"] + 1e-12)
    # three checks on: measured 1e-5 to 1e-4 in LIGGGHTS, and 1 % to 18 % where its tables before the drop stay
    assert t[after:after + 3] == pytest.approx(whole["energy"]["t"][after:after + 3])
    assert k[after:after + 3] == pytest.approx(whole["energy"]["kinetic"][after:after + 3], rel=1e-2)


def _yade_energy(case: Path, model: str, every: int, total: int, out: str, **more) -> list[list[float]]:
    """The energy rows (step t kinetic max_speed) of the YADE case run by hand with a restart every
    ``every`` steps (0: none) up to ``total`` steps (``more``: other parameters.json values)."""
    params = json.loads((case / "parameters.json").read_text())
    params["scene"].update(RESTART_EVERY=every, TOTAL_STEPS=total, **more)
    (case / "parameters.json").write_text(json.dumps(params))
    runner = "runout_yade.py" if model == "exact" else "runout_yade_native.py"
    done = subprocess.run([engines.get("yade").program.path(), "-n", "-x", "-j", "1", runner, ".", out], cwd=case,
                          capture_output=True, text=True, timeout=300)
    assert "RUNOUT-END ok" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]
    return [[float(v) for v in ln.split()] for ln in (case / out / "energy.txt").read_text().splitlines()[1:]]


@pytest.mark.parametrize("model", ["native", "exact"])
def test_a_yade_restart_loaded_back_holds_the_state_it_saved(tmp_path, model):
    # a run that loads its restart back (as every YADE run does, and a resumed one) goes on from the state
    # it saved: its springs (the contacts' shear, the exact model's rolling springs), its rest rule's
    # values. Against a run without restarts only the order of the force sums may differ after it, so the
    # next sample agrees to round-off; a lost spring would show at 1e-3 or more
    _available("yade")
    text = SHORT_COLUMN.format(seed=1).replace("rolling_friction = 0.1", 'rolling_friction = 0.1\nrolling_model = "epsd"')
    sc = write_scene(tmp_path / "col", text)
    case = tmp_path / "case"
    engines.emit("yade", sc, case, progress=False, model=model)
    sample = json.loads((case / "parameters.json").read_text())["scene"]["SAMPLE"]
    every = 6 * sample          # into the collapse: springs loaded everywhere
    plain = _yade_energy(case, model, 0, every + 2 * sample, "plain", OUT_EVERY=2 * sample)
    loaded = _yade_energy(case, model, every, every + 2 * sample, "loaded", OUT_EVERY=2 * sample)
    if model == "exact":
        springs = json.loads((case / "loaded" / f"restart.{every}.json").read_text())["model_state"]
        assert len(springs) > 50 and any(abs(m) > 0 for _, _, m in springs)
    k = next(i for i, row in enumerate(plain) if row[0] > every)
    assert [r[:3] for r in loaded[:k]] == [r[:3] for r in plain[:k]]
    assert loaded[k][2] == pytest.approx(plain[k][2], rel=1e-9)
    # what does not depend on the trajectory is the same: the steps of the samples, the frames, YADE's energy rows
    assert [r[0] for r in loaded] == [r[0] for r in plain]
    frames = [json.loads((case / run / "summary.json").read_text())["frames"] for run in ("plain", "loaded")]
    assert frames[0] == frames[1]
    if model == "native":
        rows = [[ln.split()[0] for ln in (case / run / "yade_energy.txt").read_text().splitlines()[1:]]
                for run in ("plain", "loaded")]
        assert rows[0] == rows[1] and len(rows[0]) >= 2


def test_a_yade_restart_of_other_engines_is_refused_before_a_step(tmp_path):
    # a restart of another runner or scene folder would go on as this one: a resumed runner goes on only
    # with the engines it makes itself (a consistency check: a forged file's labels run as Python while
    # YADE loads it, so runout's MAC on the checkpoint is what keeps strangers' restarts out)
    _available("yade")
    sc = write_scene(tmp_path / "col", SHORT_COLUMN.format(seed=1))
    case = tmp_path / "case"
    engines.emit("yade", sc, case, progress=False, model="native")
    sample = json.loads((case / "parameters.json").read_text())["scene"]["SAMPLE"]
    _yade_energy(case, "native", 2 * sample, 3 * sample, "out")
    out = case / "out"
    for f in out.glob("restart.*"):
        if f"restart.{2 * sample}." not in f.name:
            f.unlink()
    saved = out / f"restart.{2 * sample}.yade.gz"
    forge = tmp_path / "forge.py"
    forge.write_text("from yade import *\n"
                     f"O.load({str(saved)!r})\n"
                     "[e for e in O.engines if e.label == 'checks'][0].command = "
                     f"\"open({str(tmp_path / 'ran')!r}, 'w')\"\n"
                     f"O.save({str(saved)!r})\n")
    exe = engines.get("yade").program.path()
    subprocess.run([exe, "-n", "-x", "-j", "1", str(forge)], cwd=tmp_path, capture_output=True, timeout=120, check=True)
    done = subprocess.run([exe, "-n", "-x", "-j", "1", "runout_yade_native.py", ".", "out", "--resume"], cwd=case,
                          capture_output=True, text=True, timeout=120)
    assert "RUNOUT-ERROR" in done.stdout and "its engines are not the ones this runner makes" in done.stdout, done.stdout
    assert not (tmp_path / "ran").exists() and done.returncode != 0     # the checks' PyRunner fires every CHECK steps


def test_a_yade_run_without_restarts_writes_and_loads_none(tmp_path):
    # --no-yade-restarts: the run as it goes without them (no reload reorders its contacts), and says so
    _available("yade")
    sc = write_scene(tmp_path / "col", SHORT_COLUMN.format(seed=1))
    case = tmp_path / "case"
    engines.emit("yade", sc, case, progress=False, model="native", restarts=False)
    assert json.loads((case / "parameters.json").read_text())["scene"]["RESTART_EVERY"] == 0
    out = tmp_path / "run"
    info = engines.simulate("yade", sc, out, progress=False, model="native", restarts=False)
    assert info["status"] == "ok" and info["yade_restarts"] is False
    assert "RUNOUT-RESTART" not in (out / "yade.log").read_text()
    assert not (out / checkpoint.NAME).exists() and not list((out / "case" / "out").glob("restart.*"))
    with pytest.raises(RunoutError, match="restarts option 'no'"):
        engines.check_options("yade", {"restarts": "no"})


def _dump(step, rows):
    """A `dump custom` snapshot of LIGGGHTS' fast grains (post/fast.txt) at ``step``: id x y vx vy rows."""
    head = (f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{len(rows)}\nITEM: BOX BOUNDS pp pp pp\n0 1\n0 1\n"
            "-1 1\nITEM: ATOMS id x y vx vy\n")
    return (head + "".join(" ".join(str(v) for v in r) + "\n" for r in rows)).encode()


def _deck_keeper(tmp_path):
    from toolkit.engines import restarts

    sc = small_column(tmp_path / "col", 1, settled=False)
    out = tmp_path / "run"
    (out / "case" / "post").mkdir(parents=True)
    return restarts.keeper(restarts.DeckRestarts, "liggghts", "LIGGGHTS (test)", sc, 1, out, 1e-5), out / "case" / "post"


@pytest.mark.parametrize("at_seal", ["its check", "an earlier check", "a later check", "half written", "cut at a row",
                                     "none"])
def test_a_deck_restart_puts_back_the_fast_grains_of_its_check_or_none(tmp_path, at_seal):
    # post/fast.txt names the wall a grain that vanishes within the next chunk went through: a resumed run
    # must follow the grains of the restart's check (or an earlier one), never those of a check after it
    keeper, post = _deck_keeper(tmp_path)
    (post / "restart.1200").write_bytes(b"a LIGGGHTS restart")
    fast = {"its check": _dump(1200, [[3, 0.1, 0.2, 4.0, 0.0]]), "an earlier check": _dump(1100, [[3, 0.1, 0.2, 4.0, 0.0]]),
            "a later check": _dump(1300, [[3, 0.1, 0.2, 4.0, 0.0]]),
            "half written": _dump(1200, [[3, 0.1, 0.2, 4.0, 0.0], [4, 0.1, 0.2, 4.0, 0.0]])[:-25],
            "cut at a row": _dump(1200, [[3, 0.1, 0.2, 4.0, 0.0], [4, 0.1, 0.2, 4.0, 0.0]]).rsplit(b"4 0.1", 1)[0],
            "none": None}[at_seal]
    if fast is not None:
        (post / "fast.txt").write_bytes(fast)
    keeper.seen("restart at step 1200 peak 0.001 quiet0 -1 wasfast 1 dropped 1", 1.0, thermo=lf.Thermo())
    assert keeper.at_step == 1200 and not (post / "restart.1200").exists()     # sealed, then removed
    (post / "fast.txt").write_bytes(_dump(1500, [[7, 0.5, 0.2, 9.0, 0.0]]))    # the interrupted run went on
    meta, arrays = keeper.read()
    keeper.put_back(meta, arrays, {})
    assert (post / "restart.1200").read_bytes() == b"a LIGGGHTS restart"
    if at_seal in ("its check", "an earlier check"):
        assert (post / "fast.txt").read_bytes() == fast
    else:
        assert not (post / "fast.txt").exists()


def test_a_yade_restart_being_written_is_left_alone_and_a_killed_ones_temporaries_go_on_resume(tmp_path):
    # the runner saves under a temporary name, then renames: sealing the restart before must not delete the
    # next one as it is written; a run killed as it saved leaves the temporaries, which a resume removes
    from toolkit.engines import restarts

    sc = small_column(tmp_path / "col", 1, settled=False)
    out = tmp_path / "run"
    o = out / "case" / "out"
    o.mkdir(parents=True)
    keeper = restarts.keeper(restarts.YadeRestarts, "yade", "YADE (test)", sc, 1, out, 1e-5, yade_model="native")
    (o / "restart.100.yade.gz").write_bytes(b"O.save")
    (o / "restart.100.json").write_text("{}")
    writing = [o / ".part.restart.200.yade.gz", o / ".restart.200.json.part"]
    for f in writing:
        f.write_bytes(b"being written")
    keeper.seen("RUNOUT-RESTART step 100 frames 0", 1.0)
    assert keeper.at_step == 100 and not (o / "restart.100.yade.gz").exists()
    assert all(f.exists() for f in writing)
    meta, arrays = keeper.read()
    keeper.put_back(meta, arrays, {})
    assert (o / "restart.100.yade.gz").read_bytes() == b"O.save" and (o / "restart.100.json").read_text() == "{}"
    assert not any(f.exists() for f in writing)
