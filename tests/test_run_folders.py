"""runout owns only what it wrote; one run writes into a folder at a time; no stale result survives a rerun."""
from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys

import pytest

from toolkit import engines, runfolder
from toolkit.cli import main as cli
from toolkit.errors import RunoutError
from conftest import write_scene

ONE_GRAIN = """
[scene]
name = "one"
gravity = [0.0, -9.81]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
[[wall]]
id = "floor"
points = [[-0.01, 0.0], [0.01, 0.0]]
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.02, -0.01], [0.02, 0.02]]
[run]
duration = 0.02
output_interval = 0.005
"""


@pytest.fixture
def scene(tmp_path):
    return write_scene(tmp_path / "scene", ONE_GRAIN, [(0.0, 0.0015, 0.001)])


def test_rerun_keeps_a_users_file_inside_frames(tmp_path, scene):
    # a user's note beside the frames is not runout's to delete
    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    (out / "frames" / "mine.txt").write_text("my notes")
    engines.simulate("ref", scene, out, progress=False)
    assert (out / "frames" / "mine.txt").read_text() == "my notes"
    assert (out / "result.json").is_file()


def test_rerun_removes_what_the_previous_run_wrote(tmp_path, scene):
    # a frame of a longer earlier run must not sit beside a shorter new one
    out = tmp_path / "run"
    engines.simulate("ref", scene.with_changes({"run.duration": 0.05, "run.stop_when_kinetic_below": 0.0}),
                     out, progress=False)
    many = len(list((out / "frames").glob("*.vtu")))
    engines.simulate("ref", scene.with_changes({"run.duration": 0.01, "run.stop_when_kinetic_below": 0.0}),
                     out, progress=False)
    assert len(list((out / "frames").glob("*.vtu"))) < many
    listed = json.loads((out / runfolder.MANIFEST).read_text())["files"]
    assert all((out / f).exists() for f in listed)


def test_a_non_empty_folder_runout_did_not_write_is_refused(tmp_path, scene):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    with pytest.raises(RunoutError, match="--use-nonempty"):
        engines.simulate("ref", scene, out, progress=False)
    assert (out / "thesis.tex").read_text() == "precious"


def test_use_nonempty_writes_beside_a_users_files_without_touching_them(tmp_path, scene):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    engines.simulate("ref", scene, out, progress=False, use_nonempty=True)
    engines.simulate("ref", scene, out, progress=False, use_nonempty=True)
    assert (out / "thesis.tex").read_text() == "precious" and (out / "result.json").is_file()


def test_a_users_file_where_runout_would_write_is_not_overwritten(tmp_path, scene):
    # even with the override, a file runout did not write is never replaced
    out = tmp_path / "mine"
    out.mkdir()
    (out / "final.csv").write_text("my own deposit")
    with pytest.raises(RunoutError, match="not written by runout"):
        engines.simulate("ref", scene, out, progress=False, use_nonempty=True)
    assert (out / "final.csv").read_text() == "my own deposit"


def test_emit_does_not_overwrite_a_users_readme(tmp_path, scene):
    case = tmp_path / "u"
    case.mkdir()
    (case / "README.md").write_text("mine")
    assert cli(["emit", str(scene.path), "--engine", "yade", "-o", str(case)]) == 2
    assert cli(["emit", str(scene.path), "--engine", "yade", "-o", str(case), "--use-nonempty"]) == 2
    assert (case / "README.md").read_text() == "mine"


def test_a_symlink_is_never_followed_to_delete(tmp_path, scene):
    # a link planted in a run folder must not let a rerun delete the files it points to
    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.vtu").write_text("x")
    (elsewhere / "frame_00000.vtu").write_text("x")
    for f in (out / "frames").iterdir():
        f.unlink()
    (out / "frames").rmdir()
    (out / "frames").symlink_to(elsewhere)
    with pytest.raises(RunoutError, match="symbolic link"):
        engines.simulate("ref", scene, out, progress=False)
    assert sorted(p.name for p in elsewhere.iterdir()) == ["frame_00000.vtu", "keep.vtu"]


def test_an_engine_folder_that_is_a_symlink_is_refused(tmp_path, scene):
    out = tmp_path / "run"
    (out / "case").mkdir(parents=True)
    (out / runfolder.MANIFEST).write_text(json.dumps({"files": [], "dirs": []}))
    target = tmp_path / "target"
    target.mkdir()
    (target / "data.txt").write_text("keep")
    (out / "case" / "post").symlink_to(target)
    folder = runfolder.RunFolder(out, engines.run_files())
    with folder, pytest.raises(RunoutError, match="symbolic link"):
        folder.engine_dir("case/post")
    assert (target / "data.txt").read_text() == "keep"


def test_a_second_run_into_a_busy_folder_is_refused(tmp_path, scene):
    out = tmp_path / "run"
    with runfolder.RunFolder(out, engines.run_files()):
        with pytest.raises(RunoutError, match="another runout"):
            engines.simulate("ref", scene, out, progress=False)


def _dead_lock(out):
    """A lock of a process that has ended, in the new folder ``out``; returns the dead pid."""
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / runfolder.LOCK).write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname()}))
    return dead.pid


def test_a_lock_left_by_a_killed_run_is_taken_over(tmp_path, scene, capsys):
    out = tmp_path / "run"
    _dead_lock(out)
    engines.simulate("ref", scene, out, progress=False)
    assert "took over the lock" in capsys.readouterr().err
    assert not (out / runfolder.LOCK).exists()


def test_a_failed_rerun_leaves_no_stale_ok_result(tmp_path, scene, monkeypatch):
    # the previous run's "ok" and deposit must not survive beside the new, failed attempt
    out = tmp_path / "run"
    fake = tmp_path / "fake-yade"
    fake.write_text("#!/bin/sh\nexit 0\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("RUNOUT_YADE", str(fake))
    ok = tmp_path / "fake-ok"
    engines.simulate("ref", scene, ok, progress=False)
    # a first "run" into the folder, then a rerun that fails: only the failure may be there
    engines.simulate("yade", scene, out, progress=False)
    (out / "final.csv").write_text("stale")  # as if an earlier run had written it
    listed = json.loads((out / runfolder.MANIFEST).read_text())
    listed["files"].append("final.csv")
    (out / runfolder.MANIFEST).write_text(json.dumps(listed))
    info = engines.simulate("yade", scene, out, progress=False)
    assert info["status"] == "failed" and info["stop"] == "failed"
    assert not (out / "final.csv").exists()
    assert json.loads((out / "result.json").read_text())["status"] == "failed"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_output_folder_is_a_named_error(tmp_path, scene):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        with pytest.raises(RunoutError, match="not writable"):
            engines.simulate("ref", scene, out, progress=False)
    finally:
        out.chmod(0o755)


def test_an_output_folder_that_cannot_be_made_is_a_named_error(tmp_path, scene):
    # (also as root, who may write into read-only folders): a path below a plain file
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    with pytest.raises(RunoutError, match="cannot create"):
        engines.simulate("ref", scene, blocker / "run", progress=False)


def _race(path: str, barrier, results, rounds: int):
    """Take the lock at the barrier's release, as another process does the same; say who won."""
    import os as _os
    from pathlib import Path as _Path

    from toolkit import runfolder as rf

    lock = _Path(path) / rf.LOCK
    for k in range(rounds):
        barrier.wait()
        try:
            rf._take(lock, {"pid": _os.getpid()})
            results.put((k, _os.getpid()))
            barrier.wait()                 # both have tried: the winner lets go
            lock.unlink()
        except FileExistsError:
            barrier.wait()
        barrier.wait()


def test_two_processes_taking_one_lock_at_once_never_both_get_it(tmp_path):
    # the lock is a hard link of a complete file (NFS-safe): at each of 40 simultaneous tries exactly
    # one of two processes holds the folder, and no private file is left behind
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    barrier, results = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_race, args=(str(tmp_path), barrier, results, 40)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert all(p.exitcode == 0 for p in procs)
    wins = [results.get(timeout=5) for _ in range(40)]
    assert results.empty() and sorted(k for k, _ in wins) == list(range(40))
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------------
# a full disk


def _enospc(*_a, **_k):
    import errno

    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_at_the_manifest_leaves_no_part_file_and_no_lock(tmp_path, monkeypatch):
    # the folder stays free for the rerun, and no half-written manifest sits beside the last whole one
    folder = runfolder.RunFolder(tmp_path / "run", engines.run_files())
    folder.open()
    # the temporary manifest is written, then the disk refuses its rename (as a full disk refuses a flush)
    monkeypatch.setattr(runfolder.os, "replace", _enospc)
    with pytest.raises(OSError):
        folder.close()
    monkeypatch.undo()
    assert not (tmp_path / "run" / runfolder.LOCK).exists()
    assert not [p.name for p in (tmp_path / "run").iterdir() if p.name.endswith(".part")]


def test_a_run_that_fills_the_disk_says_so_and_its_rerun_succeeds_once_space_is_freed(tmp_path, scene, monkeypatch,
                                                                                     capsys):
    # "No space left" alone does not say what to do; after freeing space the same command must work
    from toolkit.engines import base

    out = tmp_path / "run"
    monkeypatch.setattr(base, "write_json", _enospc)      # the disk fills as the run writes result.json
    assert cli(["run", str(scene.path), "--no-progress", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and "free space and run the same command again" in err
    monkeypatch.undo()
    assert cli(["run", str(scene.path), "--no-progress", "-o", str(out)]) == 0
    assert json.loads((out / "result.json").read_text())["status"] == "ok"
    assert "took over the lock" not in capsys.readouterr().err


def test_the_disk_check_counts_what_a_rerun_replaces_as_free(tmp_path, scene, monkeypatch):
    # frames of the earlier run in the same folder are deleted before the rerun writes: they are free space
    from toolkit import budget, machine

    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    est = budget.estimate(scene)
    held = runfolder.replaced_bytes(out, engines.run_files())
    assert held > 0
    monkeypatch.setattr(machine, "free_disk", lambda _p: max(est.disk_bytes - held // 2, 0))
    assert not [p for p in budget.problems(est, out) if "on disk" in p]
    assert [p for p in budget.problems(est, tmp_path / "elsewhere") if "on disk" in p]


def test_a_file_a_rerun_would_not_free_is_not_counted_as_free(tmp_path):
    # a second name (a hard link) or a link to another folder: the clearing frees nothing there
    out = tmp_path / "run"
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "frame_00000.vtu").write_bytes(b"x" * 5000)
    with runfolder.RunFolder(out, engines.run_files()):
        pass
    (out / "frames").symlink_to(tmp_path / "elsewhere")
    (out / "final.csv").write_bytes(b"y" * 7000)
    os.link(out / "final.csv", tmp_path / "second-name.csv")
    (out / "result.json").write_bytes(b"z" * 300)
    (out / runfolder.MANIFEST).write_text(json.dumps({"written_by": "runout", "dirs": [],
                                                      "files": ["frames/frame_00000.vtu", "final.csv", "result.json"]}))
    assert runfolder.replaced_bytes(out, engines.run_files()) == 300


def test_a_run_killed_while_writing_its_first_manifest_is_rerun(tmp_path, scene, capsys):
    # SIGKILL between the manifest's temporary write and its rename (seen once in a killed sweep shard):
    # the temporary file is runout's own, so the rerun takes the folder over instead of calling it a user's
    out = tmp_path / "run"
    pid = _dead_lock(out)
    part = out / f"{runfolder.MANIFEST}.{pid}.140157229915008.part"
    part.write_text('{\n "written_by": "runout",\n "files": [],\n "dirs": []\n}\n')
    assert runfolder.foreign_problem(out) is None
    assert engines.simulate("ref", scene, out, progress=False)["status"] == "ok"
    assert "took over the lock" in capsys.readouterr().err
    assert not part.exists() and not (out / runfolder.LOCK).exists()
