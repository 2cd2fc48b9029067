"""Files runout reads back are data from a stranger (issue 25): a forged run manifest deletes nothing it
did not write, a forged sweep plan runs no command and writes nothing outside its folder, and a report
is never written into the runs it compares."""
from __future__ import annotations

import json
import shutil

import pytest

from toolkit import engines, runfolder
from toolkit.cli import main as cli_main
from toolkit.errors import RunoutError
from toolkit.sweep import manifest
from toolkit.sweep.grid import SweepError
from conftest import small_column, write_scene
from test_run_folders import ONE_GRAIN


@pytest.fixture
def scene(tmp_path):
    return write_scene(tmp_path / "scene", ONE_GRAIN, [(0.0, 0.0015, 0.001)])


def forge(out, files=(), dirs=()):
    out.mkdir(parents=True, exist_ok=True)
    (out / runfolder.MANIFEST).write_text(json.dumps({"written_by": "runout", "files": files, "dirs": dirs}))


@pytest.mark.parametrize("listed", [
    "../victim.txt",                      # up and out of the folder
    "ABSOLUTE",                           # an absolute path anywhere
    "./notes/../../victim.txt",
    "",
])
def test_a_manifest_listing_a_path_outside_its_folder_is_refused_whole(tmp_path, scene, listed):
    # a downloaded run folder whose manifest names a user's file: runout would have deleted it on rerun
    victim = tmp_path / "victim.txt"
    victim.write_text("mine")
    mine = tmp_path / "run" / "notes.txt"
    forge(tmp_path / "run", files=["notes.txt", str(victim) if listed == "ABSOLUTE" else listed])
    mine.write_text("also mine")
    with pytest.raises(RunoutError, match="nothing was deleted"):
        engines.simulate("ref", scene, tmp_path / "run", progress=False)
    assert victim.read_text() == "mine" and mine.read_text() == "also mine"


def test_a_manifest_whose_files_are_a_string_deletes_nothing(tmp_path, scene):
    # "files": "abc" was read as the three files a, b and c
    out = tmp_path / "run"
    out.mkdir()
    for name in "abc":
        (out / name).write_text(name)
    (out / runfolder.MANIFEST).write_text(json.dumps({"files": "abc", "dirs": []}))
    with pytest.raises(RunoutError, match="'files' must be a list"):
        engines.simulate("ref", scene, out, progress=False)
    assert sorted(p.name for p in out.iterdir() if p.name in "abc") == ["a", "b", "c"]


@pytest.mark.parametrize("dirs", [["."], ["data"], ["case"], ["case/post/deeper"], ["ABSOLUTE"]])
def test_a_manifest_engine_folder_must_be_one_runout_makes(tmp_path, scene, dirs):
    # "dirs": ["."] made every file of the folder runout's at the next close, and the next run deleted them
    out = tmp_path / "run"
    (out / "data").mkdir(parents=True)
    (out / "data" / "keep.txt").write_text("keep")
    (out / "mine.txt").write_text("keep")
    forge(out, dirs=[str(tmp_path) if d == "ABSOLUTE" else d for d in dirs])
    with pytest.raises(RunoutError, match="nothing was deleted"):
        engines.simulate("ref", scene, out, progress=False)
    assert (out / "data" / "keep.txt").read_text() == "keep" and (out / "mine.txt").read_text() == "keep"


def test_a_manifest_that_is_not_a_regular_file_is_refused(tmp_path, scene):
    out = tmp_path / "run"
    out.mkdir()
    (tmp_path / "elsewhere.json").write_text(json.dumps({"files": [], "dirs": []}))
    (out / runfolder.MANIFEST).symlink_to(tmp_path / "elsewhere.json")
    with pytest.raises(RunoutError, match="not a regular file"):
        engines.simulate("ref", scene, out, progress=False)


def test_a_genuine_rerun_still_clears_its_own_files(tmp_path, scene):
    # the checks refuse forgeries, not runout's own manifests
    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    engines.simulate("ref", scene, out, progress=False)
    assert (out / "result.json").is_file()


# ---------------------------------------------------------------------------------------------
# sweep plans


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    """A small plan (two friction values, one packing each) to forge copies of."""
    root = tmp_path_factory.mktemp("hostile-plan")
    small_column(root / "col")
    assert cli_main(["sweep", str(root / "col" / "scene.toml"), "--vary", "material.friction=0.3,0.5",
                     "--seeds", "1", "--jobs", "1", "--plan", str(root / "plan")]) == 0
    return root / "plan"


def forged(plan_dir, tmp_path, change):
    copy = tmp_path / "plan"
    shutil.copytree(plan_dir, copy)
    doc = json.loads((copy / manifest.MANIFEST).read_text())
    change(doc)
    (copy / manifest.MANIFEST).write_text(json.dumps(doc))
    return copy


def test_a_plan_cannot_carry_an_mpi_launcher(plan_dir, tmp_path):
    # options.mpirun = 'sh -c "touch X" #' ran the command on `sweep --run`
    witness = tmp_path / "X"

    def change(doc):
        for r in doc["runs"]:
            r["options"]["mpirun"] = f'sh -c "touch {witness}" #'
    with pytest.raises(SweepError, match="options.mpirun"):
        manifest.load(forged(plan_dir, tmp_path, change))
    assert not witness.exists()


@pytest.mark.parametrize("key,value,words", [
    ("run_dir", "../../victim", "without '..'"),
    ("run_dir", "/tmp/victim", "relative path"),
    ("cache", "/", "relative path"),
    ("cache", "../elsewhere", "without '..'"),
    ("options", {"np": 0}, "options"),
    ("options", {"rm": "-rf"}, "not an option"),
    ("engine", "sh", "not one of"),
    ("seed", "1; rm", "seed"),
])
def test_a_plan_is_checked_as_data(plan_dir, tmp_path, key, value, words):
    # each wrote outside the plan, ran something or ended in a traceback
    def change(doc):
        if key == "cache":
            doc["cache"] = value
        else:
            for r in doc["runs"]:
                r[key] = value
    with pytest.raises(SweepError, match="not a readable sweep manifest") as err:
        manifest.load(forged(plan_dir, tmp_path, change))
    assert words in str(err.value)


def test_a_plan_run_dir_through_a_link_is_refused(plan_dir, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()

    def change(doc):
        doc["runs"][0]["run_dir"] = "link/run"
    copy = forged(plan_dir, tmp_path, change)
    (copy / "link").symlink_to(outside)
    with pytest.raises(SweepError, match="outside the plan folder"):
        manifest.load(copy)


def test_a_plans_options_are_part_of_a_runs_identity(plan_dir):
    # a finished run of other options is not this run
    t = manifest.load(plan_dir).tasks[0]
    other = manifest.Task(**{**t.__dict__, "options": {**t.options, "timeout": 123.0}})
    assert other.id != t.id


# ---------------------------------------------------------------------------------------------
# compare


@pytest.mark.parametrize("where", ["same", "inside", "around"])
def test_compare_never_writes_its_report_into_a_compared_run(tmp_path, scene, capsys, where):
    # `compare -o` one of the compared folders deleted its result.json at the report's next run
    run = tmp_path / "runs" / "a"
    engines.simulate("ref", scene, run, progress=False)
    out = {"same": run, "inside": run / "report", "around": tmp_path / "runs"}[where]
    rc = cli_main(["compare", f"a={run}", f"b={run}", "-o", str(out)])
    assert rc == 2
    assert "write the report elsewhere" in capsys.readouterr().err
    assert (run / "result.json").is_file()
