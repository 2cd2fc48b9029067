"""`runout run --jobs J` runs engines x packings in parallel processes with the same results as one by one."""
from __future__ import annotations

import json

import pytest

from toolkit.cli import main as cli
from toolkit.dem.jit import cores_per_job, max_threads
from conftest import small_column


@pytest.mark.study   # 32 s: a study (make test-studies, run by CI); the suite's killed-run tests run --jobs 2
def test_parallel_runs_give_the_results_of_serial_runs(tmp_path):
    # each run is deterministic from its packing: where it ran must not matter
    small_column(tmp_path / "scene", 2)      # both packings settled once a test run, not by this test
    sc = small_column(tmp_path / "scene", 1).with_changes({"run.duration": 0.05})
    sc.path.write_text(sc.path.read_text().replace("duration = 1.5", "duration = 0.05"))
    args = [str(sc.path), "--seeds", "2", "--no-progress"]
    assert cli(["run", *args, "-o", str(tmp_path / "serial")]) == 0
    assert cli(["run", *args, "--jobs", "2", "-o", str(tmp_path / "parallel")]) == 0
    for s in (1, 2):
        a = (tmp_path / "serial" / f"seed-{s}" / "final.csv").read_text()
        b = (tmp_path / "parallel" / f"seed-{s}" / "final.csv").read_text()
        assert a == b
    assert (tmp_path / "parallel" / "report" / "report.md").is_file()


def test_threads_option_reaches_the_reference(tmp_path):
    # --threads has one meaning for the reference: its kernels' threads (recorded, results unchanged)
    sc = small_column(tmp_path / "scene", 1)
    sc.path.write_text(sc.path.read_text().replace("duration = 1.5", "duration = 0.01"))
    assert cli(["run", str(sc.path), "--threads", "2", "--no-progress", "-o", str(tmp_path / "t2")]) == 0
    info = json.loads((tmp_path / "t2" / "result.json").read_text())
    assert info["threads"] == min(2, max_threads())   # numba's pool is at most NUMBA_NUM_THREADS
    assert info["thread_choice"] == {"auto": False, "threads": info["threads"]}  # told: no choosing


def test_parallel_runs_share_the_free_cores(tmp_path, capsys):
    # J runs at once get at most the free cores / J threads each: more would oversubscribe the cores

    small_column(tmp_path / "scene", 2)
    sc = small_column(tmp_path / "scene", 1)
    sc.path.write_text(sc.path.read_text().replace("duration = 1.5", "duration = 0.01"))
    assert cli(["run", str(sc.path), "--seeds", "2", "--jobs", "2", "--no-progress", "-o", str(tmp_path / "p")]) == 0
    for s in (1, 2):
        info = json.loads((tmp_path / "p" / f"seed-{s}" / "result.json").read_text())
        assert info["threads"] <= cores_per_job(2)
    assert cli(["run", str(sc.path), "--seeds", "2", "--jobs", "2", "--threads", "64", "--no-progress",
                "-o", str(tmp_path / "q")]) == 0
    assert "oversubscribe" in capsys.readouterr().err


def test_an_engines_differences_are_printed_once_per_command_not_once_per_packing(capsys):
    # three packings of one engine declare the same differences: a user reads them once
    from toolkit.cli.run import _show

    info = {"status": "ok", "stop": "at_rest", "message": "at rest", "n_particles": 3, "steps": 10,
            "simulated_time": 0.1, "wall_seconds": 1.0, "particle_steps_per_second": 30.0, "lost": 0,
            "differences": ["walls are boxes", "rolling is viscous"]}
    said: set = set()
    for seed in (1, 2, 3):
        _show("yade", f"out/seed-{seed}", info, said=said)
    _show("lammps", "out/lammps", dict(info, differences=["walls are boxes"]), said=said)
    out = capsys.readouterr().out
    assert out.count("[yade] difference: walls are boxes") == 1 and out.count("[yade] difference: rolling") == 1
    assert out.count("[yade] (and the 2 differences above)") == 2
    assert out.count("[lammps] difference: walls are boxes") == 1     # another engine's own
