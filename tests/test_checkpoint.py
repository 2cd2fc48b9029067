"""Checkpoints of the reference DEM (toolkit/checkpoint.py, runout run --resume): a run stopped by a
signal keeps its whole state, and the resumed run ends bit for bit as the run that was never stopped;
a checkpoint runout did not write under this account, or of another scene, packing or code, is refused
by name (its integers index the kernels' memory unchecked); a run that ended is kept, not rerun."""
from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import small_column, small_column_run
from toolkit import checkpoint, engines, packing, physics
from toolkit.cli import main as cli_main
from toolkit.dem.solver import Simulation
from toolkit.engines.ref import Checkpoints

ROOT = Path(__file__).resolve().parents[1]


def _runout(*args, cwd):
    return subprocess.Popen([sys.executable, "-m", "toolkit", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _interrupt_once_checkpointed(tmp_path, sig) -> Path:
    """The small column of seed 1 run by `runout run` with a checkpoint every 0.05 s, stopped by ``sig``
    once its first checkpoint is on disk; returns its run folder."""
    sc = small_column(tmp_path / "col", 1)
    out = tmp_path / "run"
    proc = _runout("run", str(sc.path), "-o", str(out), "--no-progress", "--checkpoint", "0.05", cwd=tmp_path)
    t0 = time.time()
    while not (out / checkpoint.NAME).is_file() and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.005)
    assert proc.poll() is None, f"the run ended before it could be stopped:\n{proc.communicate()[0]}"
    proc.send_signal(sig)
    text = proc.communicate(timeout=120)[0]
    assert proc.returncode != 0, text
    assert "--resume continues it" in text, text
    return out


def _group_gone(pgid: int, within: float) -> bool:
    t0 = time.time()
    while time.time() - t0 < within:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def _same_run(a: Path, b: Path):
    ra, rb = (json.loads((d / "result.json").read_text()) for d in (a, b))
    assert rb["status"] == ra["status"] == "ok"
    assert (rb["steps"], rb["energy"], rb["runout"], rb["rest"]) == (ra["steps"], ra["energy"], ra["runout"], ra["rest"])
    assert (a / "final.csv").read_bytes() == (b / "final.csv").read_bytes()
    frames = sorted(p.name for p in (a / "frames").iterdir())
    assert frames == sorted(p.name for p in (b / "frames").iterdir())
    assert all((a / "frames" / f).read_bytes() == (b / "frames" / f).read_bytes() for f in frames)
    assert (a / "frames.pvd").read_bytes() == (b / "frames.pvd").read_bytes()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_run_stopped_by_a_signal_and_resumed_ends_bit_for_bit_as_the_run_never_stopped(tmp_path, sig):
    # the checkpoint holds every array a step reads and the loop's record (frames, energy series, rest
    # watch): the resumed run takes the same steps on the same numbers
    out = _interrupt_once_checkpointed(tmp_path, sig)
    stopped = json.loads((out / "result.json").read_text())
    assert (stopped["status"], stopped["stop"]) == ("failed", "interrupted")
    assert "--resume" in stopped["message"]
    proc = _runout("run", str(tmp_path / "col" / "scene.toml"), "-o", str(out), "--no-progress", "--resume",
                   cwd=tmp_path)
    text = proc.communicate(timeout=300)[0]
    assert proc.returncode == 0, text
    _, never_stopped = small_column_run("ref", 1)
    _same_run(never_stopped, out)
    resumed = json.loads((out / "result.json").read_text())["resumed"]
    assert len(resumed) == 1 and 0 < resumed[0]["step"] < stopped["steps"] + 1
    assert not (out / checkpoint.NAME).exists()        # a finished run needs none


def test_a_run_that_ended_is_kept_by_resume_not_run_again(tmp_path, capsys):
    # --resume goes on with what is left: a run of this scene and seed that ended is its answer already
    sc = small_column(tmp_path / "col", 1)
    out = tmp_path / "run"
    assert cli_main(["run", str(sc.path), "-o", str(out), "--no-progress"]) == 0
    before = (out / "result.json").stat().st_mtime_ns
    assert cli_main(["run", str(sc.path), "-o", str(out), "--no-progress", "--resume"]) == 0
    assert "kept (ok" in capsys.readouterr().out
    assert (out / "result.json").stat().st_mtime_ns == before


def test_the_state_restored_on_two_threads_steps_on_as_the_one_it_was_taken_from(tmp_path):
    # bit for bit whatever the thread count, with grains asleep and lists rebuilt on the way
    sc = small_column(tmp_path / "col", 1)
    parts = packing.initial(sc, 1)
    a = Simulation(sc, parts, threads=1, sleep=True)
    a.release()
    a.step(700)
    snap = a.snapshot()
    a.step(1500)
    b = Simulation(sc, parts, threads=2, sleep=True)
    b.restore(snap)
    b.step(1500)
    assert np.array_equal(a.state, b.state) and a.total_energy() == b.total_energy() and a.steps == b.steps


def test_a_state_of_another_shape_is_refused_by_name(tmp_path):
    sc = small_column(tmp_path / "col", 1)
    parts = packing.initial(sc, 1)
    sim = Simulation(sc, parts, threads=1)
    snap = sim.snapshot()
    snap["state"] = snap["state"][:, :-1]
    with pytest.raises(ValueError, match="'state' is float64"):
        Simulation(sc, parts, threads=1).restore(snap)
    del snap["iw"]
    with pytest.raises(ValueError, match="'iw' is missing"):
        Simulation(sc, parts, threads=1).restore(snap)


NAMES = Simulation.SNAPSHOT_NAMES


def _written(tmp_path):
    """A checkpoint of the small column's state and the Checkpoints that wrote it."""
    sc = small_column(tmp_path / "col", 1)
    parts = packing.initial(sc, 1)
    sim = Simulation(sc, parts, threads=1)
    keeper = Checkpoints(tmp_path / checkpoint.NAME, sc, parts, 1, 0.0)
    meta = {"format": checkpoint.FORMAT, **keeper.identity, "step": 0}
    checkpoint.write(keeper.path, sim.snapshot(), meta)
    return sc, parts, keeper


def _rewritten(path: Path, change=None, compression=zipfile.ZIP_STORED):
    """The archive at ``path`` written again member by member (``change``: {member: new bytes}), its MAC
    member kept as it was."""
    with zipfile.ZipFile(path) as zf:
        members = [(i.filename, zf.read(i)) for i in zf.infolist()]
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        for name, data in members:
            zf.writestr(name, (change or {}).get(name, data))


def test_a_checkpoint_written_under_another_account_is_refused(tmp_path, monkeypatch):
    # the kernels trust its integers as indices: only a checkpoint whose MAC verifies under this
    # user's key is read
    sc, parts, keeper = _written(tmp_path)
    assert keeper.read(NAMES)[1]["step"] == 0
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "someone-else"))
    with pytest.raises(checkpoint.CheckpointError, match="MAC does not verify"):
        keeper.read(NAMES)


def test_an_edited_checkpoint_is_refused_before_numpy_reads_it(tmp_path):
    # an index far outside the arrays, or a header claiming an array of 2^60 items: the MAC is checked
    # on the stored bytes before any member is parsed
    sc, parts, keeper = _written(tmp_path)
    with zipfile.ZipFile(keeper.path) as zf:
        raw = bytearray(zf.read("pp_j.npy"))
    raw[-4:] = (2**30).to_bytes(4, "little")
    _rewritten(keeper.path, {"pp_j.npy": bytes(raw)})
    with pytest.raises(checkpoint.CheckpointError, match="MAC does not verify"):
        keeper.read(NAMES)
    header = np.lib.format.header_data_from_array_1_0(np.zeros(3))
    header["shape"] = (2**60,)
    fake = io.BytesIO()
    np.lib.format.write_array_header_1_0(fake, header)
    _rewritten(keeper.path, {"state.npy": fake.getvalue()})
    with pytest.raises(checkpoint.CheckpointError, match="MAC does not verify"):
        keeper.read(NAMES)


def test_a_compressed_or_foreign_archive_is_refused_before_it_is_inflated(tmp_path):
    # a stored archive's members are no larger than the file; a deflated one could be
    sc, parts, keeper = _written(tmp_path)
    _rewritten(keeper.path, compression=zipfile.ZIP_DEFLATED)
    with pytest.raises(checkpoint.CheckpointError, match="compressed"):
        keeper.read(NAMES)
    _written(tmp_path)
    with zipfile.ZipFile(keeper.path, "a") as zf:
        zf.writestr("extra.npy", b"x")
    with pytest.raises(checkpoint.CheckpointError, match="members are not"):
        keeper.read(NAMES)
    keeper.path.write_bytes(b"not a zip")
    with pytest.raises(checkpoint.CheckpointError, match="not a checkpoint runout wrote"):
        keeper.read(NAMES)
    keeper.path.unlink()
    os.mkfifo(keeper.path)                  # read without blocking: refused, not waited on
    with pytest.raises(checkpoint.CheckpointError, match="not a regular file"):
        keeper.read(NAMES)


def test_a_key_that_others_may_read_or_cut_short_is_refused_by_name(tmp_path):
    _written(tmp_path)
    key = checkpoint.key_path()
    key.chmod(0o644)
    with pytest.raises(checkpoint.CheckpointError, match="chmod 600"):
        checkpoint.verify(tmp_path / checkpoint.NAME, {}, NAMES)
    key.chmod(0o600)
    data = key.read_bytes()
    key.write_bytes(data[:5])
    try:
        with pytest.raises(checkpoint.CheckpointError, match="cut short"):
            checkpoint.verify(tmp_path / checkpoint.NAME, {}, NAMES)
    finally:
        key.write_bytes(data)


@pytest.mark.parametrize("change, words", [
    ({"scene_sha256": "0" * 64}, "another scene"), ({"seed": 2}, "another packing seed"),
    ({"initial_sha256": "0" * 64}, "another initial packing"), ({"code": "0" * 64}, "another version of runout")])
def test_a_checkpoint_of_another_scene_packing_seed_or_code_is_refused(tmp_path, change, words):
    # it would not continue the run it claims to: another scene, packing or kernels give other steps
    sc, parts, keeper = _written(tmp_path)
    keeper.identity = {**keeper.identity, **change}
    with pytest.raises(checkpoint.CheckpointError, match=words):
        keeper.read(NAMES)


def test_the_rest_watch_goes_on_from_its_state(tmp_path):
    sc = small_column(tmp_path / "col", 1)
    plan = physics.schedule(sc, 0.001)
    watch = physics.RestWatch(physics.rest_rule(sc, 0.001, 0.0015, plan))
    for step, ke in ((plan.out_every * 10**3, 1.0), (plan.out_every * 10**3 + 1, 0.0)):
        watch.check(step + watch.rule.after_step, ke, 0.0)
    again = physics.RestWatch(watch.rule)
    again.restore(json.loads(json.dumps(watch.state())))
    assert (again.peak, again.quiet_since, again.held_by, again.last) == (watch.peak, watch.quiet_since,
                                                                          watch.held_by, watch.last)
    with pytest.raises(ValueError, match="rest watch"):
        again.restore({**watch.state(), "held_by": 7})


def test_checkpoint_takes_seconds_from_zero(tmp_path, capsys):
    sc = small_column(tmp_path / "col", 1)
    with pytest.raises(SystemExit):
        cli_main(["run", str(sc.path), "-o", str(tmp_path / "r"), "--checkpoint", "-1"])
    assert "from 0 (never)" in capsys.readouterr().err
    with pytest.raises(Exception, match="--checkpoint"):
        engines.check_options("ref", {"checkpoint": float("nan")})


@pytest.mark.parametrize("key, value, ok", [("checkpoint", 0, True), ("timeout", 0, False), ("timeout", 0.5, True),
                                            ("timeout", True, False), ("checkpoint", True, False),
                                            ("timeout", float("inf"), False), ("checkpoint", -1e-9, False)])
def test_a_checkpoint_interval_may_be_zero_and_a_timeout_may_not(key, value, ok):
    # 0 s between checkpoints means "only when stopped"; a 0 s timeout would stop every run at once
    name = "ref" if key == "checkpoint" else "lammps"
    if ok:
        assert engines.check_options(name, {key: value})[key] == value
    else:
        with pytest.raises(Exception, match=f"--{key} .*finite number of seconds"):
            engines.check_options(name, {key: value})


@pytest.mark.study  # ~35 s: two runs in parallel to their checkpoints; the suite keeps the single run stopped by each signal
def test_ctrl_c_of_runs_in_parallel_leaves_each_a_checkpoint_and_no_process(tmp_path):
    # the terminal's Ctrl-C reaches every process of the group, and the parent then stops its workers
    # (SIGTERM): each worker still ends its window, keeps its state and records the stop, then ends
    sc = small_column(tmp_path / "col", 1)
    out = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "toolkit", "run", str(sc.path), "-o", str(out), "--seeds", "2",
                             "--jobs", "2", "--checkpoint", "0.05"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    marks = [out / f"seed-{s}" / checkpoint.NAME for s in (1, 2)]
    t0 = time.time()
    while not all(m.is_file() for m in marks) and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.005)
    assert proc.poll() is None, f"the runs ended before they could be stopped:\n{proc.communicate()[0]}"
    os.killpg(proc.pid, signal.SIGINT)
    text = proc.communicate(timeout=60)[0]
    assert proc.returncode == 130, text
    assert "--resume continues them" in text, text
    for s in (1, 2):
        info = json.loads((out / f"seed-{s}" / "result.json").read_text())
        assert info["stop"] == "interrupted" and (out / f"seed-{s}" / checkpoint.NAME).is_file()
    assert _group_gone(proc.pid, 10.0), "a process of the stopped run is still alive"
    assert cli_main(["run", str(sc.path), "-o", str(out), "--seeds", "2", "--no-progress", "--resume"]) == 0
    for s in (1, 2):
        _, never_stopped = small_column_run("ref", s)
        _same_run(never_stopped, out / f"seed-{s}")


def test_a_checkpoint_of_other_code_is_not_resumed_and_the_run_starts_over_saying_so(tmp_path, capsys, monkeypatch):
    # --resume goes on with what it can: a checkpoint it cannot continue is said, and the run starts
    # from t = 0 (the run's files stand until then)
    sc = small_column(tmp_path / "col", 1)
    out = tmp_path / "run"
    real = checkpoint.code_hash
    monkeypatch.setattr(checkpoint, "code_hash", lambda: "0" * 64)
    _, parts, _ = _written(tmp_path)
    out.mkdir()
    assert cli_main(["run", str(sc.path), "-o", str(out), "--no-progress"]) == 0
    (out / "result.json").unlink()                                   # as if a run of other code was killed
    (tmp_path / checkpoint.NAME).rename(out / checkpoint.NAME)        # and left its checkpoint
    monkeypatch.setattr(checkpoint, "code_hash", real)
    assert cli_main(["run", str(sc.path), "-o", str(out), "--no-progress", "--resume"]) == 0
    err = capsys.readouterr().err
    assert "another version of runout" in err and "the run starts from t = 0" in err
    _, never_stopped = small_column_run("ref", 1)
    assert (out / "final.csv").read_bytes() == (never_stopped / "final.csv").read_bytes()


def test_a_checkpoint_that_cannot_be_written_is_said_and_the_run_goes_on(tmp_path, capsys, monkeypatch):
    # a full disk at a timed checkpoint costs the checkpoint, not the run
    import errno

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(checkpoint, "write", full)
    sc = small_column(tmp_path / "col", 1)
    info = engines.simulate("ref", sc, tmp_path / "run", progress=False, checkpoint=1e-6)
    assert info["status"] == "ok"
    err = capsys.readouterr().err
    assert err.count("could not be written") == 1 and "the run goes on" in err


def test_a_killed_writers_temporary_checkpoint_is_removed_by_the_next_run(tmp_path):
    sc = small_column(tmp_path / "col", 1)
    out = tmp_path / "run"
    engines.simulate("ref", sc, out, progress=False)
    part = out / ".checkpoint.npz.k1ll3d_x.part"
    part.write_bytes(b"half")
    mine = out / "notes.checkpoint.npz.txt"
    mine.write_text("a user's file")
    engines.simulate("ref", sc, out, progress=False, use_nonempty=True)
    assert not part.exists() and mine.exists()
