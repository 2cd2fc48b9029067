"""`runout import`: a case run by hand reads back as the run runout would have made, and a case from a
stranger is checked field by field before anything is read."""
from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from toolkit import engines
from toolkit.cli import main as cli
from toolkit.errors import RunoutError
from conftest import write_scene
from test_provenance import FEW, GRAINS

BY_HAND = {   # what a user types in the case folder (the case README says the same)
    "liggghts": ["liggghts", "-in", "in.runout"],
    "lammps": ["lmp", "-in", "in.runout"],
    "yade": ["yade", "-n", "-x", "-j", "1", "runout_yade.py"],
}


@pytest.mark.parametrize("name", engines.with_inputs())
def test_a_case_run_by_hand_imports_as_the_run_runout_makes(tmp_path, name):
    # the same deck run by hand or by runout: the same deposit, bit for bit, and compare takes both
    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")
    sc = write_scene(tmp_path / "s", FEW, GRAINS)
    case = tmp_path / "case"
    engines.emit(name, sc, case, progress=False)
    done = subprocess.run(BY_HAND[name], cwd=case, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert cli(["import", str(case), "-o", str(tmp_path / "imported")]) == 0
    engines.simulate(name, sc, tmp_path / "runout", progress=False)
    by_runout = json.loads((tmp_path / "runout" / "result.json").read_text())
    imported = json.loads((tmp_path / "imported" / "result.json").read_text())
    assert imported["status"] == by_runout["status"] == "ok" and imported["stop"] == by_runout["stop"]
    assert imported["imported"]["case"] == str(case) and imported["command"] == "(run by hand)"
    assert (tmp_path / "imported" / "final.csv").read_bytes() == (tmp_path / "runout" / "final.csv").read_bytes()
    assert imported["energy"] == by_runout["energy"]
    assert cli(["compare", str(tmp_path / "imported"), str(tmp_path / "runout"), "-o", str(tmp_path / "report")]) == 0


@pytest.fixture
def emitted(tmp_path):
    """A LIGGGHTS case as emit writes it (no engine needed to write one)."""
    sc = write_scene(tmp_path / "s", FEW, GRAINS)
    case = tmp_path / "case"
    engines.emit("liggghts", sc, case, progress=False)
    return case


def _forge(case, **changes):
    path = case / "runout-case.json"
    rec = json.loads(path.read_text())
    rec.update(changes)
    path.write_text(json.dumps(rec))


@pytest.mark.parametrize("change, words", [
    ({"format": "runout-case 9"}, "format must be one of runout-case 1"),
    ({"engine": "ref"}, "engine: 'ref' runs no case folder"),
    ({"engine": "rm -rf"}, "engine: must be one of"),
    ({"engine": 5}, "engine must be text"),
    ({"seed": "1"}, "seed must be a whole number"),
    ({"seed": True}, "seed must be a whole number"),
    ({"seed": -1}, "seed: must be a whole number >= 0"),
    ({"options": {"model": "native"}}, "options: model is not an input option of liggghts"),
    ({"options": "abc"}, "options must be a table"),
    ({"scene_sha256": 5}, "scene_sha256 must be text"),
])
def test_a_forged_case_record_is_refused_naming_the_file_and_the_key(emitted, tmp_path, change, words):
    # the record decides which engine's reader runs and on what: every field is checked first
    _forge(emitted, **change)
    with pytest.raises(RunoutError, match=words) as err:
        engines.import_case(emitted, tmp_path / "out")
    assert "runout-case.json" in str(err.value) and not (tmp_path / "out").exists()


def test_a_case_whose_scene_was_edited_is_refused(emitted, tmp_path):
    # the case's inputs are those of the scene the record names; an edited scene.toml is another scene
    path = emitted / "scene.toml"
    path.write_text(path.read_text().replace("duration = 0.005", "duration = 0.006"))
    with pytest.raises(RunoutError, match="the scene was changed after the case was written"):
        engines.import_case(emitted, tmp_path / "out")


def test_a_folder_without_a_record_and_a_run_folder_inside_the_case_are_refused(emitted, tmp_path):
    with pytest.raises(RunoutError, match="no runout-case.json: not a case folder written by runout"):
        engines.import_case(tmp_path / "s", tmp_path / "out")
    with pytest.raises(RunoutError, match="must lie outside the case folder"):
        engines.import_case(emitted, emitted / "run")


def test_a_case_never_run_is_refused_not_a_traceback(emitted, tmp_path, capsys):
    # no log, no dumps: a named error, exit 2, and no run folder
    rc = cli(["import", str(emitted), "-o", str(tmp_path / "out")])
    assert rc == 2 and "no post/final.txt" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_a_case_whose_log_is_missing_imports_as_failed(emitted, tmp_path):
    # the dumps are there but not the log that says how the run ended: failed, with the reason
    (emitted / "post").mkdir(exist_ok=True)
    (emitted / "post" / "final.txt").write_text("")
    rc = cli(["import", str(emitted), "-o", str(tmp_path / "out")])
    info = json.loads((tmp_path / "out" / "result.json").read_text())
    assert rc == 4 and info["status"] == "failed" and "LIGGGHTS" in info["message"]


def test_a_truncated_packing_in_the_case_is_named(emitted, tmp_path):
    (emitted / "post").mkdir(exist_ok=True)
    (emitted / "post" / "final.txt").write_text("")         # as if run: the packing is read next
    data = emitted / "data" / "particles.data"
    data.write_text(data.read_text().split("\nVelocities")[0])
    with pytest.raises(RunoutError, match="no 'Velocities' section"):
        engines.import_case(emitted, tmp_path / "out")
    shutil.rmtree(emitted / "data")
    with pytest.raises(RunoutError, match="not readable"):
        engines.import_case(emitted, tmp_path / "out")


def test_a_yade_folder_run_by_the_native_runner_imports_as_native(tmp_path):
    # a committed scene folder runs with either runner: the model is the one the runner reports
    why = engines.get("yade").unavailable()
    if why is not None:
        pytest.skip(f"engine 'yade' not available: {why}")
    sc = write_scene(tmp_path / "s", FEW, GRAINS)
    case = tmp_path / "case"
    engines.emit("yade", sc, case, progress=False)          # written for the default (exact) model
    done = subprocess.run(["yade", "-n", "-x", "-j", "1", "runout_yade_native.py"], cwd=case, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:]
    info = engines.import_case(case, tmp_path / "imported")
    assert info["engine_model"] == "native" and info["status"] == "ok"


SLIDER = FEW.replace('duration = 0.005', 'duration = 0.02').replace('output_interval = 0.005', 'output_interval = 0.01')


@pytest.mark.parametrize("name", ["liggghts", "lammps"])
def test_a_var_override_reaches_the_contacts_and_import_refuses_it(tmp_path, name):
    # a grain sliding on the floor loses mu g t of its speed: -var on the floor's friction must change
    # that in the deck's contacts, the default must be the scene's, and the overridden run is not the scene
    from toolkit.engines import lammps_family as lf

    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")
    v0, t, g = 0.5, 0.02, 9.81
    sc = write_scene(tmp_path / "s", SLIDER, [(0.05, 0.002, 0.002, v0, 0.0, 0.0)])
    names = [n for n, _ in engines.get(name).variables(sc)]
    assert names[0] == "friction" and names[1].startswith("wall_friction_") and "floor" in names[1]
    speeds = {}
    for label, extra in (("scene", []), ("override", ["-var", names[1], "0.1"])):
        case = tmp_path / label
        engines.emit(name, sc, case, progress=False)
        done = subprocess.run(BY_HAND[name] + extra, cwd=case, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout[-2000:]
        _, cols = lf.read_dump(case / "post" / "final.txt")
        speeds[label] = float(lf.dump_particles(cols)[0].vx[0])
    assert speeds["scene"] == pytest.approx(v0 - 0.5 * g * t, rel=0.05)        # the floor's own 0.5
    assert speeds["override"] == pytest.approx(v0 - 0.1 * g * t, rel=0.05)     # the -var's 0.1
    with pytest.raises(RunoutError, match=f"the run overrode {names[1]} = 0.1"):
        engines.import_case(tmp_path / "override", tmp_path / "imported")
    assert engines.import_case(tmp_path / "scene", tmp_path / "imported")["status"] == "ok"


def test_a_run_folder_around_the_case_is_refused_before_anything_is_cleared(emitted, tmp_path):
    # importing a run's own case/ into that run folder would clear the case as the last run's files
    with pytest.raises(RunoutError, match="not around it"):
        engines.import_case(emitted, emitted.parent)
    assert (emitted / "runout-case.json").is_file() and (emitted / "in.runout").is_file()


def test_a_case_without_its_final_dump_is_refused_not_read_as_ok(emitted, tmp_path):
    # a case copied back without post/ (or never run) has no deposit to read
    (emitted / "log.liggghts").write_text("LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0)\n")
    with pytest.raises(RunoutError, match="no post/final.txt"):
        engines.import_case(emitted, tmp_path / "out")


def test_a_symlinked_log_in_a_case_is_refused(emitted, tmp_path):
    (emitted / "post").mkdir(exist_ok=True)
    (emitted / "post" / "final.txt").write_text("")
    secret = tmp_path / "secret.txt"
    secret.write_text("a line the case should not reach\n")
    (emitted / "log.liggghts").symlink_to(secret)
    with pytest.raises(RunoutError, match="a symbolic link"):
        engines.import_case(emitted, tmp_path / "out")


def test_a_case_of_a_smooth_floor_is_not_the_run_of_a_rough_scene(emitted, tmp_path):
    # a run by hand of a smooth floor is not the rough scene's run, whatever its record says: its data
    # holds no base grains where the scene's floor has them
    from toolkit import scene as scene_mod

    path = emitted / "scene.toml"
    text = path.read_text().replace('kind = "polyline"',
                                    'kind = "polyline"\nroughness = { radius = 0.001, spacing = 0.002 }', 1)
    path.write_text(text)
    _forge(emitted, scene_sha256=scene_mod.load(path).sha256)
    (emitted / "log.liggghts").write_text("LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0)\n")
    (emitted / "post" / "final.txt").write_text("")
    with pytest.raises(RunoutError, match="rough base has"):
        engines.import_case(emitted, tmp_path / "out")
    assert not (tmp_path / "out").exists()
