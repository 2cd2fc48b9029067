"""YADE-specific tests of the YADE bridge (issue 4), with the real YADE; skipped only where it is absent.

The shared physics tests (tests/test_engine_physics.py) check YADE against the analytic values; here:
YADE against the reference DEM on the same impacts, the contact parameters read back from YADE's own
interactions, a small column collapse against the reference's seed-to-seed spread, deterministic
emitted scripts, and the failure paths."""
from __future__ import annotations

import json
import math
import shutil
import stat
import subprocess
from pathlib import Path

import numpy as np
import pytest

from toolkit import engines, physics, results
from toolkit.engines import yade as yade_module
from toolkit.errors import EngineError
from conftest import TEMPLATES, run, small_column_run, write_scene
from test_engine_physics import KN, R, RHO

Y = yade_module.ENGINE

needs_yade = pytest.mark.skipif(Y.unavailable() is not None, reason=f"YADE not available: {Y.unavailable()}")


# ---------------------------------------------------------------------------------------------
# YADE against the reference DEM


# (the impact against the reference is tests/test_engine_physics.py::test_impact_matches_the_reference_dem)


# ---------------------------------------------------------------------------------------------
# the contact parameters YADE really uses


def contact_scene(tmp_path):
    """Two unequal spheres pressed together, the larger also resting on a floor whose friction (0.8)
    is above the grains' (0.3): ViscElMat alone would take the smaller angle."""
    r1, r2 = 0.0010, 0.0015
    parts = [(0.0, r2 + r1 + r2 - 2e-6, r1), (0.0, r2 - 1e-6, r2)]
    toml = f"""
    [scene]
    name = "contacts"
    gravity = [0.0, 0.0]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 4000.0
    friction = 0.3
    wall_friction = 0.8
    restitution = 0.4
    rolling_friction = 0.1
    [[wall]]
    id = "floor"
    points = [[-0.01, 0.0], [0.01, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.02], [0.02, 0.02]]
    [run]
    duration = 2e-5
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.1
    output_interval = 1e-5
    """
    return write_scene(tmp_path, toml, parts), (r1, r2)


@needs_yade
def test_contact_parameters_read_back_from_yade(tmp_path):
    sc, (r1, r2) = contact_scene(tmp_path)
    out = tmp_path / "out"
    run("yade", sc, out)
    log = (out / "yade.log").read_text()
    rows = [line.split()[1:] for line in log.splitlines() if line.startswith("RUNOUT-CONTACT")]
    assert len(rows) == 2, log
    m1, m2 = (float(physics.mass(sc, r)) for r in (r1, r2))
    zeta = physics.damping_ratio(sc.material)
    seen = set()
    for id1, id2, wall, kn, ks, cn, tan_phi, _fn in rows:
        kn, ks, cn, tan_phi = map(float, (kn, ks, cn, tan_phi))
        print(f"contact {id1}-{id2} ({wall}): kn {kn!r} ks {ks!r} cn {cn!r} tan(phi) {tan_phi!r}")
        assert kn == pytest.approx(KN, rel=1e-12)        # in series: 2 kn with 2 kn gives kn
        assert ks == pytest.approx(4000.0, rel=1e-12)
        if wall == "-":                                   # the unequal pair
            meff = m1 * m2 / (m1 + m2)
            assert cn == pytest.approx(2 * zeta * math.sqrt(meff * KN), rel=1e-12)
            assert tan_phi == pytest.approx(0.3, rel=1e-12)
        else:                                             # the larger grain on the floor
            assert wall == "floor"
            assert cn == pytest.approx(2 * zeta * math.sqrt(m2 * KN), rel=1e-12)
            assert tan_phi == pytest.approx(0.8, rel=1e-12)
        seen.add(wall)
    assert seen == {"-", "floor"}
    # the same numbers for every contact of every frame
    for f in sorted((out / "case" / "out").glob("contacts_*.txt")):
        for c in yade_module.read_contacts(f):
            assert c["kn"] == pytest.approx(KN, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# a small column collapse against the reference's seed-to-seed spread


@needs_yade
@pytest.mark.study      # YADE's exact law on three columns: about 2 min a packing
def test_small_column_runs_to_rest_within_reference_spread(column_reference):
    """About 300 grains collapse to rest in YADE's exact model, compared with the reference DEM over the same
    three packings. The collapse is chaotic, so two codes (or two restart cadences) do not follow the same
    grain paths; they must agree in distribution, judged by means over the packings, never by one run
    against another's scatter: the mean deposit fronts differ by less than three standard errors of the
    difference (Welch, from both sides' seed-to-seed spreads), and by less than 15 %."""
    seeds = (1, 2, 3)
    ref = np.array([results.read(column_reference[s]).info["runout"]["front_x_deposit"] for s in seeds])
    fronts = []
    for s in seeds:
        _, out = small_column_run("yade", s, model="exact")        # seed 1's is the rest-rule test's too
        res = results.read(out)
        info = res.info
        assert res.status == "ok", info["message"]
        assert info["message"].startswith("at rest"), info["message"]
        assert len(res.frames) >= 3 and len(res.final) == info["n_particles"] - info["lost"]
        fronts.append(info["runout"]["front_x_deposit"])
        print(f"seed {s}: deposit front yade {fronts[-1]:.4f} m, reference {ref[s - 1]:.4f} m ({info['steps']} steps to "
              f"rest at {info['simulated_time']:.3f} s, {info['particle_steps_per_second']:.3g} particle-steps/s)")
    y = np.array(fronts)
    se = math.sqrt(ref.var(ddof=1) / len(ref) + y.var(ddof=1) / len(y))
    print(f"means {ref.mean():.4f} (reference) and {y.mean():.4f} (yade); difference {y.mean() - ref.mean():+.4f} "
          f"(3 SE = {3 * se:.4f})")
    assert abs(y.mean() - ref.mean()) <= 3 * se
    assert abs(y.mean() - ref.mean()) <= 0.15 * ref.mean()


# ---------------------------------------------------------------------------------------------
# emitted scripts


@pytest.mark.parametrize("template", sorted(p.parent.name for p in TEMPLATES.glob("*/scene.toml")))
def test_emitted_case_is_deterministic(tmp_path, template):
    # same scene and grains -> the same bytes, twice; the grains unsettled, as the other engines' tests:
    # writing does not depend on settling (which cost ~3 min of the suite where packings were not cached)
    from toolkit import packing
    from toolkit import scene as scene_mod

    sc = scene_mod.load(TEMPLATES / template / "scene.toml")
    grains = packing.generate(sc, sc.packing.seed)
    a = yade_module.write(sc, grains, tmp_path / "a", sc.packing.seed)
    b = yade_module.write(sc, grains, tmp_path / "b", sc.packing.seed)
    names = sorted(p.name for p in a.parent.iterdir())
    assert names == sorted(p.name for p in b.parent.iterdir())
    assert {"runout_yade.py", "runout_yade_common.py", "parameters.json", "particles.txt", "walls.txt",
            "README.md"} <= set(names)
    for n in names:
        assert (a.parent / n).read_bytes() == (b.parent / n).read_bytes(), n
    text = a.read_text()
    assert "import toolkit" not in text and "from toolkit" not in text      # self-contained
    compile(text, str(a), "exec")


ROOT = Path(__file__).resolve().parents[1]


def _committed_layout(tmp_path, scene="column-collapse", steps=200):
    """yade_scripts/'s runners and one of its scene folders, cut to ``steps`` steps, under tmp_path."""
    for name in yade_module.runner_files():
        shutil.copy(ROOT / "yade_scripts" / name, tmp_path / name)
    folder = tmp_path / scene
    shutil.copytree(ROOT / "yade_scripts" / scene, folder)
    data = json.loads((folder / "parameters.json").read_text())
    data["scene"].update(TOTAL_STEPS=steps, OUT_EVERY=100)
    (folder / "parameters.json").write_text(json.dumps(data))
    return folder


@needs_yade
def test_committed_exact_runner_runs_a_scene_folder_from_inside_it(tmp_path):
    # the command each committed scene's README gives: the runner one level up, the folder itself
    folder = _committed_layout(tmp_path)
    proc = subprocess.run([Y.program.path(), "-n", "-x", "-j", "1", "../runout_yade.py", "."], cwd=folder,
                          capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((folder / "out" / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["steps"] == 200 and summary["n_particles"] > 0


@needs_yade
@pytest.mark.skipif(shutil.which("yade-batch") is None, reason="yade-batch not installed beside yade")
def test_yade_batch_sweeps_a_coefficient_of_a_scene_folder_from_a_table(tmp_path):
    # the yade-batch way the index README gives: one runner, a two-line table, one job each; the table's
    # friction reaches YADE's contacts (their tan(phi)), the rest stays as parameters.json says
    _committed_layout(tmp_path)
    (tmp_path / "mu.table").write_text("scene out FRICTION\n'column-collapse' 'mu02' 0.2\n'column-collapse' 'mu08' 0.8\n")
    proc = subprocess.run(["yade-batch", "--job-threads=1", "--jobs=1", "mu.table", "runout_yade.py"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0 and "FAILED" not in proc.stdout, proc.stdout[-2000:] + proc.stderr[-2000:]
    for out, mu in (("mu02", 0.2), ("mu08", 0.8)):
        summary = json.loads((tmp_path / out / "summary.json").read_text())
        assert summary["status"] == "ok" and summary["steps"] == 200 and summary["table"] == {"FRICTION": mu}
        rows = [ln.split() for ln in (tmp_path / out / "contacts_00001.txt").read_text().splitlines()[1:]]
        pairs = [float(r[6]) for r in rows if r[2] == "-"]          # grain-grain contacts: tan(phi) = mu
        assert pairs and all(t == pytest.approx(mu, rel=1e-12) for t in pairs)


@needs_yade
@pytest.mark.skipif(shutil.which("yade-batch") is None, reason="yade-batch not installed beside yade")
@pytest.mark.parametrize("table", ["scene out MU_R\n'column-collapse' 'o' 0.4\n",
                                   "scene out FRICTION\n'column-collapse' 'o' *\n"])
def test_a_yade_batch_table_that_would_break_the_model_is_refused(tmp_path, table):
    # rolling resistance sets the native model's stability bound and the exact model's law, so a table may
    # not change it; a `*` cell YADE cannot evaluate: each job stops naming the table, never a traceback
    _committed_layout(tmp_path)
    (tmp_path / "bad.table").write_text(table)
    subprocess.run(["yade-batch", "--job-threads=1", "--jobs=1", "bad.table", "runout_yade.py"], cwd=tmp_path,
                   capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    logs = "".join(p.read_text() for p in tmp_path.glob("runout_yade.py.*.log"))
    assert "RUNOUT-ERROR the yade-batch table" in logs and "Traceback" not in logs, logs[-2000:]
    assert not (tmp_path / "o").exists()


@needs_yade
@pytest.mark.parametrize("damage, said", [("drop KN", "'scene' has no KN"), ("not json", "is not JSON"),
                                          ("no folder", "holds no parameters.json")])
def test_a_broken_scene_folder_stops_the_runner_with_what_is_wrong(tmp_path, damage, said):
    # a hand-edited folder must not die in a traceback from deep inside YADE (or run something else)
    folder = _committed_layout(tmp_path)
    path = folder / "parameters.json"
    if damage == "drop KN":
        data = json.loads(path.read_text())
        del data["scene"]["KN"]
        path.write_text(json.dumps(data))
    elif damage == "not json":
        path.write_text(path.read_text()[:-20])
    else:
        path.unlink()
    proc = subprocess.run([Y.program.path(), "-n", "-x", "-j", "1", "runout_yade.py", folder.name], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2 and "RUNOUT-ERROR " in proc.stdout and said in proc.stdout, proc.stdout[-1000:]
    assert not (folder / "out").exists()


def test_emit_without_yade_still_writes(tmp_path, monkeypatch):
    # writing the inputs needs no YADE
    monkeypatch.setenv("RUNOUT_YADE", str(tmp_path / "no-such-yade"))
    sc, _ = contact_scene(tmp_path / "scene")
    from toolkit import packing

    path = Y.write(sc, packing.initial(sc, 1, progress=False), tmp_path / "case", 1)
    assert path.name == "runout_yade.py" and (path.parent / "particles.txt").is_file()


# ---------------------------------------------------------------------------------------------
# failures


def test_missing_yade_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("RUNOUT_YADE", str(tmp_path / "no-such-yade"))
    assert "RUNOUT_YADE" in Y.unavailable()
    sc, _ = contact_scene(tmp_path / "scene")
    from toolkit import packing

    with pytest.raises(EngineError, match="not available"):
        Y.run(sc, packing.initial(sc, 1, progress=False), tmp_path / "out", 1, progress=False)
    assert results.read(tmp_path / "out").status == "failed"


def test_failing_yade_names_command_exit_code_and_log(tmp_path, monkeypatch):
    fake = tmp_path / "fake-yade"
    fake.write_text("#!/bin/sh\necho 'pretending to be yade'\nexit 3\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("RUNOUT_YADE", str(fake))
    sc, _ = contact_scene(tmp_path / "scene")
    from toolkit import packing

    info = Y.run(sc, packing.initial(sc, 1, progress=False), tmp_path / "out", 1, progress=False)
    msg = info["message"]
    assert str(fake) in msg and "exited with code 3" in msg and str(tmp_path / "out" / "yade.log") in msg
    assert "pretending to be yade" in (tmp_path / "out" / "yade.log").read_text()
    info = results.read(tmp_path / "out").info
    assert info["status"] == "failed" and "exited with code 3" in info["message"]


@needs_yade
def test_grain_through_the_floor_is_unstable(tmp_path):
    # 100 m/s at half the critical step: 2.5 mm per step against a 1 mm grain -- it goes through
    parts = [(0.0, 0.003, R, 0.0, -100.0)]
    toml = f"""
    [scene]
    name = "leak"
    gravity = [0.0, -9.81]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = 0.0
    restitution = 0.9
    [[wall]]
    id = "floor"
    points = [[-0.01, 0.0], [0.01, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.02], [0.02, 0.02]]
    [run]
    duration = 0.002
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.5
    output_interval = 0.0005
    """
    sc = write_scene(tmp_path, toml, parts)
    info = engines.simulate("yade", sc, tmp_path / "out", progress=False)
    print(info["message"])
    assert info["status"] == "unstable"
    assert "floor" in info["message"]
    assert not (tmp_path / "out" / "final.csv").exists()


# ---------------------------------------------------------------------------------------------
# differences


def test_differences_name_what_yade_cannot_do(tmp_path):
    base = """
    [scene]
    name = "d"
    gravity = [0.0, -9.81]
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    friction = 0.5
    restitution = 0.5
    no_tension = {nt}
    [[slope]]
    id = "s"
    kind = "polyline"
    points = {pts}
    friction = 0.4
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-1.0, -1.0], [3.0, 1.0]]
    """
    parts = [(0.5, 0.1, 0.001)]
    bent_down = write_scene(tmp_path / "a", base.format(nt="false", pts="[[0.0, 0.0], [1.0, 0.0], [2.0, -0.5]]"),
                            parts)
    bent_up = write_scene(tmp_path / "b", base.format(nt="true", pts="[[0.0, 0.0], [1.0, 0.0], [2.0, 0.5]]"), parts)
    da, db = Y.differences(bent_down), Y.differences(bent_up)
    assert any("convex wall joint" in d for d in da) and not any("convex wall joint" in d for d in db)
    # with tension allowed YADE's law caps friction at mu*max(Fn, 0), as the reference does: no difference
    assert not any("no_tension" in d for d in da + db)
    assert any("boxes" in d for d in da)


@needs_yade
def test_simultaneous_runs_do_not_collide(tmp_path):
    # YADE opens a TCP prompt and an XML-RPC port at start-up; two runs at once must both finish
    from concurrent.futures import ThreadPoolExecutor

    scenes = [contact_scene(tmp_path / f"scene-{k}")[0] for k in range(2)]
    with ThreadPoolExecutor(2) as pool:
        infos = list(pool.map(lambda k: engines.simulate("yade", scenes[k], tmp_path / f"out-{k}", progress=False),
                              range(2)))
    assert [i["status"] for i in infos] == ["ok", "ok"]
    ports = [[ln for ln in (tmp_path / f"out-{k}" / "yade.log").read_text().splitlines() if "TCP python prompt" in ln]
             for k in range(2)]
    print(ports)
