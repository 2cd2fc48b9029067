"""Files runout reads back are data from a stranger (issue 25): a forged run manifest deletes nothing it
did not write, a forged sweep plan runs no command and writes nothing outside its folder, and a report
is never written into the runs it compares."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from toolkit import engines, runfolder
from toolkit.cli import main as cli_main
from toolkit.errors import RunoutError
from toolkit.sweep import manifest
from toolkit.sweep.grid import SweepError
from conftest import short_column, small_column, write_scene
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
    short_column(root / "col")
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
    ("options", {"threads": 10 ** 9}, "from 1 to 4096"),          # the command line's bounds, in a plan too
    ("options", {"timeout": 1e300}, "at most"),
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


def test_a_plan_the_command_line_wrote_loads_with_a_zero_tolerance_and_without_the_later_keys(tmp_path):
    # --tolerance front_q90=0 is a tolerance the command line takes (every difference matters), and a plan
    # of this format written before tolerances, shared and base were recorded is still this format
    short_column(tmp_path / "col")
    plan = tmp_path / "plan"
    assert cli_main(["sweep", str(tmp_path / "col" / "scene.toml"), "--vary", "material.friction=0.3,0.5",
                     "--seeds", "1", "--jobs", "1", "--tolerance", "front_q90=0", "--plan", str(plan)]) == 0
    assert manifest.load(plan).meta["tolerances"]["front_q90"][1] == 0
    doc = json.loads((plan / manifest.MANIFEST).read_text())
    for key in ("tolerances", "shared", "base"):
        doc["meta"].pop(key, None)
    (plan / manifest.MANIFEST).write_text(json.dumps(doc))
    assert manifest.load(plan).meta["engine"] == "ref"


@pytest.mark.parametrize("meta,words", [
    ({}, "meta.title is missing"),
    ("abc", "meta must be a table"),
    ({"drop": "engine"}, "meta.engine is missing"),
    ({"seeds": "12"}, "meta.seeds must be a list"),
    ({"n_points": "9"}, "meta.n_points must be a whole number"),
    ({"tolerances": {"front_q90": ["rel"]}}, "meta.tolerances['front_q90'] must be"),
    ({"tolerances": {"front_q90": ["rel", float("inf")]}}, "meta.tolerances['front_q90'] must be"),
    ({"tolerances": {"front_q90": ["abs", -0.1]}}, "meta.tolerances['front_q90'] must be"),
    ({"tolerances": {"front_x": ["rel", 0.1]}}, "never judged"),
    ({"tolerances": {"no_such": ["abs", 0.1]}}, "no such metric"),
])
def test_a_plans_meta_is_read_against_its_shape(plan_dir, tmp_path, meta, words):
    # meta = {} ended `sweep --collect` in KeyError: 'engine' and `sweep --run` in KeyError: 'n_points'
    def change(doc):
        if not isinstance(meta, dict) or not meta:
            doc["meta"] = meta
        elif "drop" in meta:
            del doc["meta"][meta["drop"]]
        else:
            doc["meta"].update(meta)
    with pytest.raises(SweepError, match="not a readable sweep manifest") as err:
        manifest.load(forged(plan_dir, tmp_path, change))
    assert words in str(err.value)


def test_a_plan_with_no_cache_keeps_its_packings_inside_unless_its_scene_file_is_here(tmp_path):
    # "cache": null (how `sweep -o` writes a local plan) put the packings beside the scene path the plan
    # names: a downloaded plan naming /victim/scene.toml made runout write /victim/.runout-cache
    victim = tmp_path / "victim"
    short_column(victim)
    assert cli_main(["sweep", str(victim / "scene.toml"), "--vary", "material.friction=0.3,0.5", "--seeds", "1",
                     "--jobs", "1", "--plan", str(tmp_path / "plan")]) == 0
    doc = json.loads((tmp_path / "plan" / manifest.MANIFEST).read_text())
    doc["cache"] = None
    (tmp_path / "plan" / manifest.MANIFEST).write_text(json.dumps(doc))
    shutil.rmtree(victim)                       # the plan came from a machine where that scene was
    plan = manifest.load(tmp_path / "plan")
    assert all(Path(manifest.packing_file(t)).parent == plan.root / "cache" for t in plan.tasks)
    for t in plan.tasks:
        manifest.settle_task(t)                 # finds or makes its packing: inside the plan
    assert not victim.exists()
    # another scene file at that path (any .toml a stranger names) is not the plan's: inside the plan still
    victim.mkdir()
    (victim / "scene.toml").write_text('[scene]\nname = "not this plan\'s"\n')
    plan = manifest.load(tmp_path / "plan")
    assert all(Path(manifest.packing_file(t)).parent == plan.root / "cache" for t in plan.tasks)
    # a local sweep's plan, whose scene file is where it says: its packings stay beside it, shared with runs
    short_column(victim)
    plan = manifest.load(tmp_path / "plan")
    assert all(Path(manifest.packing_file(t)).parent == victim / ".runout-cache" for t in plan.tasks)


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


# ---------------------------------------------------------------------------------------------
# FIFOs and numbers


def test_a_fifo_as_the_scene_is_refused_not_waited_on(tmp_path, capsys):
    import os

    path = tmp_path / "scene.toml"
    os.mkfifo(path)
    assert cli_main(["check", str(path)]) == 2
    assert "FIFO" in capsys.readouterr().err


def test_a_fifo_as_a_listed_frame_is_refused_not_waited_on(tmp_path, scene):
    import os

    from toolkit import results

    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    res = results.read(out)
    victim = res.frames[0][1]
    victim.unlink()
    os.mkfifo(victim)
    with pytest.raises(RunoutError, match="FIFO"):
        results.read(out).frame(0)


def test_a_frame_list_naming_a_file_outside_the_run_is_refused(tmp_path, scene):
    from toolkit import results

    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    (out / "frames.pvd").write_text('<DataSet timestep="0" file="../../etc/passwd"/>')
    with pytest.raises(RunoutError, match="outside the run folder"):
        results.read(out)


def test_a_frame_that_links_outside_the_run_is_refused(tmp_path, scene):
    # a listed frames/x.vtu that is a link to a file elsewhere was read as the run's
    import os

    from toolkit import results

    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    first = results.read_pvd(out)[0][1]
    elsewhere = tmp_path / "elsewhere.vtu"
    os.replace(first, elsewhere)
    first.symlink_to(elsewhere)
    with pytest.raises(RunoutError, match="leads outside the run folder"):
        results.read(out)


@pytest.mark.parametrize("which", ["final.csv", "packing file"])
def test_a_particle_file_that_is_not_text_is_named_not_a_traceback(tmp_path, scene, which):
    # a final.csv holding bytes that are not UTF-8 ended in UnicodeDecodeError (its lines were counted as text);
    # read as a particle file it gets the same named error
    from toolkit import particles, results

    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    (out / "final.csv").write_bytes(b"id,x,y,r\n0,\xff\xfe,1,1\n1,2,2,1\n")
    with pytest.raises(RunoutError, match="final.csv.*not UTF-8 text"):
        if which == "final.csv":
            results.read(out)
        else:
            particles.read_csv(out / "final.csv")


@pytest.mark.parametrize("which", ["frame", "final.csv", "packing file"])
def test_a_file_larger_than_runout_reads_is_refused_by_name_before_it_is_read(tmp_path, scene, monkeypatch, which):
    # VTU frames, final.csv and a scene's particle file were read whole, whatever their size (the limits are
    # GiB: lowered here to the file's own size less one byte)
    from toolkit import fileio, particles, results

    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    path = {"frame": results.read_pvd(out)[0][1], "final.csv": out / "final.csv",
            "packing file": out / "final.csv"}[which]
    monkeypatch.setitem(fileio.LIMITS, "frame" if which == "frame" else "csv", path.stat().st_size - 1)
    with pytest.raises(RunoutError, match=f"{path.name}.*is {path.stat().st_size} bytes, more than the"):
        if which == "frame":
            results.read_frame(path)
        elif which == "final.csv":
            results.read(out)
        else:
            particles.read_csv(path)


def test_a_fifo_in_the_packing_cache_is_passed_over(tmp_path, monkeypatch):
    import os

    from toolkit import packing

    sc = small_column(tmp_path / "col", settled=False)
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    os.mkfifo(tmp_path / "cache" / f"packing-{packing.packing_key(sc, 1)}-0000.csv")
    assert packing.cached(sc, 1) is None


@pytest.mark.parametrize("key,text,words", [
    ("material.density", "5e-324", "between 1e-30 and 1e+30"),
    ("material.restitution", "1e-300", "between 1e-30 and 1e+30"),
    ("material.kn", "9" * 400, "too large"),
    ("material.kn", "9" * 5000, "thousands of digits"),
    ("scene.gravity", "[0.0, -1e300]", "between 1e-30 and 1e+30"),
    ("scene.gravity", "[" * 20000 + "]" * 20000, "nest too deep"),
    ("packing.radius", "[1e-300, 2e-300]", "between 1e-30 and 1e+30"),
    ("domain.bounds", "[[-1e300, -1e300], [1e300, 1e300]]", "between 1e-30 and 1e+30"),
    ("packing.seed", "1" + "0" * 29, "must be <= 9223372036854775807"),       # a 30-digit seed passed check
])
def test_numbers_past_what_the_engines_compute_get_a_named_error(tmp_path, capsys, key, text, words):
    # each divided by zero or overflowed in every engine, or ended in a traceback from the parser
    from conftest import SMALL_COLUMN

    table, name = key.split(".")
    base = SMALL_COLUMN.format(seed=1)
    lines = [ln for ln in base.splitlines() if not ln.startswith(f"{name} =")]
    at = lines.index(f"[{table}]") + 1
    lines.insert(at, f"{name} = {text}")
    path = tmp_path / "scene.toml"
    path.write_text("\n".join(lines) + "\n")
    assert cli_main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


# ---------------------------------------------------------------------------------------------
# a user's files beside runout's, no forgery at all


def test_new_force_never_writes_through_a_symlinked_scene(tmp_path, capsys):
    target = tmp_path / "precious.toml"
    target.write_text("mine")
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "scene.toml").symlink_to(target)
    assert cli_main(["new", "column-collapse", str(tmp_path / "s"), "--force"]) == 2
    assert "symbolic link" in capsys.readouterr().err and target.read_text() == "mine"


def test_validate_scene_does_not_overwrite_a_file_without_force(tmp_path, capsys):
    out = tmp_path / "mine.toml"
    out.write_text("mine")
    assert cli_main(["validate", "scene", "--aspect", "2", "-o", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_text() == "mine"
    assert cli_main(["validate", "scene", "--aspect", "2", "-o", str(out), "--force"]) == 0
    assert "[scene]" in out.read_text()


def test_animate_does_not_overwrite_a_file_without_force(tmp_path, scene, capsys):
    run = tmp_path / "run"
    engines.simulate("ref", scene, run, progress=False)
    gif = tmp_path / "flow.gif"
    gif.write_text("mine")
    assert cli_main(["animate", str(run), "-o", str(gif)]) == 2
    assert "--force" in capsys.readouterr().err and gif.read_text() == "mine"


@pytest.mark.parametrize("command", ["sweep", "calibrate", "validate"])
def test_a_study_refuses_a_folder_of_someone_elses_files(tmp_path, command, capsys):
    # sweep -o DIR overwrote a user's sweep.md, sweep.csv and manifest.json; calibrate and validate alike
    from toolkit import calibrate, validate
    from toolkit.sweep import workflow

    out = tmp_path / "mine"
    out.mkdir()
    for name in ("sweep.md", "manifest.json", "calibration.json", "validation.md"):
        (out / name).write_text("mine")
    sc = small_column(tmp_path / "col")
    with pytest.raises(RunoutError, match="not empty and not a runout"):
        if command == "sweep":
            workflow.plan(sc, [("material.friction", [0.3, 0.5])], out_dir=out)
        elif command == "calibrate":
            calibrate.calibrate(sc.path, [calibrate.parse_target("front_q90=0.1")],
                                [calibrate.parse_vary("material.friction=0.2:0.6")], out)
        else:
            validate.run_collapse(out, quick=True)
    assert all((out / n).read_text() == "mine" for n in ("sweep.md", "manifest.json", "calibration.json"))


def test_a_sweep_resumes_in_its_own_folder_and_no_other_kind(tmp_path):
    from toolkit.sweep import workflow

    sc = small_column(tmp_path / "col")
    workflow.plan(sc, [("material.friction", [0.3, 0.5])], out_dir=tmp_path / "sw")
    workflow.plan(sc, [("material.friction", [0.3, 0.5])], out_dir=tmp_path / "sw")   # its own: fine
    from toolkit import validate

    with pytest.raises(RunoutError, match="holds a runout sweep"):
        validate.run_collapse(tmp_path / "sw", quick=True)


def test_a_multi_packing_run_refuses_a_users_report_folder_before_running(tmp_path, scene, capsys):
    # run --seeds 2 -o DIR overwrote a user's DIR/report/report.md, after all the runs
    out = tmp_path / "out"
    (out / "report").mkdir(parents=True)
    (out / "report" / "report.md").write_text("mine")
    assert cli_main(["run", str(scene.path), "--seeds", "2", "-o", str(out), "--no-progress"]) == 2
    assert "report folder" in capsys.readouterr().err
    assert (out / "report" / "report.md").read_text() == "mine" and not (out / "seed-0").exists()


@pytest.mark.parametrize("field,value,words", [
    ("energy", "x", "'energy' must be a table"),
    ("seed", [1], "'seed' must be an integer"),
    ("engine", 5, "'engine' must be text"),
    ("energy", {"t": [0.0, 1.0], "kinetic": [1.0]}, "different lengths"),
    ("energy", {"t": ["a"], "kinetic": [1.0]}, "list of numbers"),
    ("at_rest", "yes", "true or false"),
    ("differences", "none", "list of texts"),
])
def test_a_forged_result_field_is_named_not_a_traceback(tmp_path, scene, capsys, field, value, words):
    # each ended in a traceback inside compare
    runs = []
    for k in (1, 2):
        run = tmp_path / f"r{k}"
        engines.simulate("ref", scene, run, progress=False)
        runs.append(run)
    info = json.loads((runs[0] / "result.json").read_text())
    info[field] = value
    (runs[0] / "result.json").write_text(json.dumps(info))
    rc = cli_main(["compare", f"a={runs[0]}", f"b={runs[1]}", "-o", str(tmp_path / "report")])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and "Traceback" not in err, err


def test_text_ids_in_final_csv_are_named(tmp_path, scene):
    from toolkit import results

    run = tmp_path / "run"
    engines.simulate("ref", scene, run, progress=False)
    text = (run / "final.csv").read_text().splitlines()
    text[1] = "abc," + text[1].split(",", 1)[1]
    (run / "final.csv").write_text("\n".join(text) + "\n")
    with pytest.raises(RunoutError, match="id column"):
        results.read(run)


@pytest.mark.parametrize("pid", [2 ** 70, -5, "12", True])
def test_a_lock_holding_an_impossible_pid_is_taken_over(tmp_path, scene, pid):
    # a lock holding pid 2^70 ended in an OverflowError
    import socket

    out = tmp_path / "run"
    out.mkdir()
    (out / runfolder.LOCK).write_text(json.dumps({"pid": pid, "host": socket.gethostname()}))
    engines.simulate("ref", scene, out, progress=False)
    assert (out / "result.json").is_file() and not (out / runfolder.LOCK).exists()


@pytest.mark.parametrize("kind", ["fifo", "link to /dev/zero", "nested 2 000 deep", "larger than a lock"])
def test_a_lock_that_is_no_file_runout_writes_is_refused_or_taken_over_never_waited_on(tmp_path, scene, kind):
    # a FIFO as the lock hung the run on its read, a link to /dev/zero read until memory ran out and a
    # lock nested deeper than json parses ended in a RecursionError: a lock is read without blocking and
    # bounded; one that is no file runout writes is left in place, named; an unreadable old one is taken over
    import os
    import socket

    out = tmp_path / "run"
    out.mkdir()
    lock = out / runfolder.LOCK
    if kind == "fifo":
        os.mkfifo(lock)
    elif kind == "link to /dev/zero":
        lock.symlink_to("/dev/zero")
    elif kind == "nested 2 000 deep":
        lock.write_text("[" * 2000 + "]" * 2000)          # past json's recursion limit
        os.utime(lock, (1e9, 1e9))          # not written this instant: an unreadable old lock is taken over
    else:
        lock.write_text(json.dumps({"pid": 1, "host": socket.gethostname() + "x" * runfolder.MAX_LOCK}))
    if kind in ("fifo", "link to /dev/zero", "larger than a lock"):
        with pytest.raises(RunoutError, match=r"\.runout\.lock: .*not a lock runout writes; move it away"):
            engines.simulate("ref", scene, out, progress=False)
        assert os.path.lexists(lock) and not (out / "result.json").exists()
    else:
        engines.simulate("ref", scene, out, progress=False)
        assert (out / "result.json").is_file() and not os.path.lexists(lock)


@pytest.mark.parametrize("listed", ["notes.md", "frames/mine.txt", "case/thesis.tex", "report.md"])
def test_a_manifest_listing_a_name_a_run_folder_never_holds_is_refused_whole(tmp_path, scene, listed):
    # a downloaded run folder whose manifest names the user's own file beside the results: a name runout
    # never writes there, so the whole manifest is a forgery and nothing is deleted
    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    (out / listed).parent.mkdir(parents=True, exist_ok=True)
    (out / listed).write_text("mine")
    doc = json.loads((out / runfolder.MANIFEST).read_text())
    forge(out, files=doc["files"] + [listed], dirs=doc["dirs"])
    with pytest.raises(RunoutError, match="never holds; nothing was deleted"):
        engines.simulate("ref", scene, out, progress=False)
    assert (out / listed).read_text() == "mine" and (out / "result.json").is_file()


def test_the_names_of_a_run_folder_are_matched_part_by_part():
    # '*' stays within one name: frames/*.vtu does not reach into a folder below frames/
    names = ("frames/frame_*.vtu", "inputs/**", "case/meshes/*.stl")
    assert runfolder.matches("frames/frame_00001.vtu", names)
    assert not runfolder.matches("frames/sub/frame_00001.vtu", names)
    assert not runfolder.matches("frames/frame_1.txt", names)
    assert runfolder.matches("inputs/a/b/c.csv", names) and runfolder.matches("inputs/x", names)
    assert runfolder.holds_dir("case/meshes", names) and runfolder.holds_dir("inputs/deep", names)
    assert not runfolder.holds_dir("case/post", names)


def test_every_name_a_committed_run_writes_is_on_its_folders_list(tmp_path, scene):
    # the lists are the contract a rerun checks a manifest against: a run's own manifest always passes
    out = tmp_path / "run"
    engines.simulate("ref", scene, out, progress=False)
    listed = json.loads((out / runfolder.MANIFEST).read_text())["files"]
    assert listed and all(runfolder.matches(f, engines.run_files()) for f in listed)


def _a_report(tmp_path, scene):
    runs = []
    for s in (1, 2):
        engines.simulate("ref", scene, tmp_path / f"r{s}", seed=s, progress=False)
        runs.append(tmp_path / f"r{s}")
    from toolkit import compare

    return compare.compare(runs, tmp_path / "report").parent


@pytest.mark.parametrize("field, value, named", [
    ("reference", 5, "reference must be text"),
    ("verdicts", "abc", "verdicts must be a list"),
    ("excluded", [{"run": "x"}], "excluded[0].reason is missing"),
    ("groups", {"g": {"runs": "r1", "engine": ["ref"]}}, "groups['g'].runs must be a list"),
])
def test_a_forged_metrics_file_gets_a_named_error(tmp_path, scene, field, value, named):
    # a downloaded report is a stranger's: a wrong field is named, not met as a KeyError in the summary
    from toolkit import compare
    from toolkit.report import markdown

    report = _a_report(tmp_path, scene)
    data = json.loads((report / "metrics.json").read_text())
    assert markdown.headline_lines(compare.read_metrics(report))      # runout's own file reads
    data[field] = value
    (report / "metrics.json").write_text(json.dumps(data))
    with pytest.raises(RunoutError, match=named.replace("[", r"\[").replace("]", r"\]")):
        compare.read_metrics(report)


def test_a_verdict_row_with_a_wrong_count_is_named_by_its_path(tmp_path, scene):
    from toolkit import compare

    report = _a_report(tmp_path, scene)
    data = json.loads((report / "metrics.json").read_text())
    data["verdicts"] = [{"reference": "a", "group": "b", "paired": True, "holm_m": 1, "dropped": [],
                         "rows": [{**_ROW, "n_a": "3"}]}]
    (report / "metrics.json").write_text(json.dumps(data))
    with pytest.raises(RunoutError, match=r"verdicts\[0\]\.rows\[0\]\.n_a must be a whole number, not text"):
        compare.read_metrics(report)


_ROW = {"metric": "front_q90", "unit": "m", "verdict": "differ", "n_a": 3, "n_b": 3, "tolerance_spec": "5 %",
        "flags": [], "packings_needed": None, "note": "", "difference": 0.1, "interval": [0.05, 0.15],
        "mean_a": 1.0, "mean_b": 1.1, "sd_a": 0.01, "sd_b": 0.01, "p": 0.01, "p_adjusted": 0.02, "p_tost": 0.9}


def test_a_metrics_file_that_is_a_fifo_is_refused_without_blocking(tmp_path):
    import os

    from toolkit import compare

    (tmp_path / "report").mkdir()
    os.mkfifo(tmp_path / "report" / "metrics.json")
    with pytest.raises(RunoutError, match="not a readable comparison"):
        compare.read_metrics(tmp_path / "report")


@pytest.mark.parametrize("engine", ["yade", "liggghts", "lammps"])
def test_an_emitted_case_lists_only_its_engines_names_and_seals_the_packing_copy(tmp_path, scene, engine):
    # the case's own manifest passes its own check (a rerun of emit works), and the scene's packing
    # file, whose name the scene chose, is kept by its sha256 rather than by a pattern
    case = tmp_path / "case"
    engines.emit(engine, scene, case, progress=False)
    doc = json.loads((case / runfolder.MANIFEST).read_text())
    assert all(runfolder.matches(f, engines.case_files()) for f in doc["files"])
    assert list(doc["sealed"]) == ["particles.csv"] and len(doc["sealed"]["particles.csv"]) == 64
    engines.emit(engine, scene, case, progress=False)
    assert (case / "particles.csv").read_bytes() == (scene.path.parent / "particles.csv").read_bytes()


def test_a_forged_sealed_entry_removes_no_file_of_other_bytes(tmp_path, scene):
    # a stranger can name a user's file as sealed, but not give the sha256 of bytes they have not seen
    import hashlib

    case = tmp_path / "case"
    engines.emit("lammps", scene, case, progress=False)
    (case / "mine.csv").write_text("my measurements")
    doc = json.loads((case / runfolder.MANIFEST).read_text())
    doc["sealed"]["mine.csv"] = hashlib.sha256(b"something else").hexdigest()
    (case / runfolder.MANIFEST).write_text(json.dumps(doc))
    engines.emit("lammps", scene, case, progress=False)
    assert (case / "mine.csv").read_text() == "my measurements"


def test_a_packing_cache_inside_the_run_folder_is_not_the_runs(tmp_path):
    # a scene settled inside its own output folder: the cache outlives the run, and the rerun must not
    # find it listed (it was, and the rerun refused its own manifest)
    from conftest import small_column

    sc = small_column(tmp_path / "col", settled=False)
    engines.simulate("ref", sc.with_changes({"run.duration": 0.05}), tmp_path / "col", progress=False,
                     use_nonempty=True)
    doc = json.loads((tmp_path / "col" / runfolder.MANIFEST).read_text())
    assert not [f for f in doc["files"] if ".runout-cache" in f]
    engines.simulate("ref", sc.with_changes({"run.duration": 0.05}), tmp_path / "col", progress=False,
                     use_nonempty=True)


def test_a_yade_runners_temporary_file_left_by_a_killed_run_is_runouts_to_clear():
    # the runner writes out/.NAME.part then renames it: a kill in between leaves it, and an earlier
    # runout recorded it; the rerun may clear it (it is no user's name)
    assert runfolder.matches("case/out/.frame_00003.txt.part", engines.run_files())
    assert not runfolder.matches("case/out/notes.txt", engines.run_files())


@pytest.mark.parametrize("text", ["a = " + "[" * 20000 + "]" * 20000, "a = 1\n" + "#" * (17 << 20), "a = '\xff'"])
def test_a_run_folders_scene_file_past_what_runout_reads_is_named(tmp_path, text):
    # a run whose result.json holds no scene_raw is described by its scene.toml: one nested 20 000 deep ended
    # in a RecursionError, one of 17 MiB was read whole
    from types import SimpleNamespace

    from toolkit import compare

    (tmp_path / "scene.toml").write_bytes(text.encode("latin-1"))
    with pytest.raises(RunoutError, match="scene.toml: not a readable scene file"):
        compare.scene_raw(SimpleNamespace(info={}, path=tmp_path))
