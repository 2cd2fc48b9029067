"""YADE's native model (YADE's own C++ engines, issue 16) against the reference and its declared differences.

Run with the real YADE; skipped only where it is absent. Each YADE run is a few seconds: impacts of one
or two grains, a grain rolling on a flat bed, the contact parameters read back from YADE's interactions,
and the committed native script run by YADE alone."""
from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from toolkit import engines, packing, physics
from toolkit.engines import yade as yade_module
from toolkit.engines import yade_native
from toolkit.errors import RunoutError
from conftest import run, write_scene
from test_engine_physics import KN, R, RHO, impact_scene, measured
from test_yade import contact_scene

Y = yade_module.ENGINE
ROOT = Path(__file__).resolve().parents[1]
needs_yade = pytest.mark.skipif(Y.unavailable() is not None, reason=f"YADE not available: {Y.unavailable()}")


def native(scene, out):
    res = run("yade", scene, out, model="native")
    assert res.info["yade_model"] == "native"
    return res


# ---------------------------------------------------------------------------------------------
# impacts


@needs_yade
@pytest.mark.parametrize("e", [0.2, 0.5, 0.9])
def test_native_pair_impact_gives_the_clipped_restitution(tmp_path, e):
    # YADE's own dashpot solve, aimed at the reference's damping ratio: the clipped linear dashpot's e
    sc, _, _ = impact_scene(tmp_path, e, wall=False, no_tension=True)
    e_meas, _ = measured(native(sc, tmp_path / "out"), wall=False)
    assert e_meas == pytest.approx(physics.restitution_of(physics.damping_ratio(sc.material), True), rel=0.01)


@needs_yade
@pytest.mark.parametrize("wall", [False, True], ids=["pair", "wall"])
def test_native_impact_matches_the_reference_dem(tmp_path, wall):
    # the same scene and dt: restitution and contact time within 1 % of the reference's
    sc, tc, _ = impact_scene(tmp_path, 0.5, wall=wall, no_tension=True)
    e_ref, t_ref = measured(run("ref", sc, tmp_path / "ref"), wall=wall)
    e_x, t_x = measured(native(sc, tmp_path / "native"), wall=wall)
    print(f"\nnative {'wall' if wall else 'pair'}: e {e_x:.5f} (ref {e_ref:.5f}), contact {t_x * 1e6:.3f} us "
          f"(ref {t_ref * 1e6:.3f} us)")
    assert e_x == pytest.approx(e_ref, rel=0.01)
    assert t_x == pytest.approx(t_ref, rel=0.01)


@needs_yade
def test_native_clips_the_pull_where_the_scene_allows_it_as_declared(tmp_path):
    # no_tension = false cannot be followed by YADE's ViscEl law: it declares the clipped e and gives it
    sc, _, _ = impact_scene(tmp_path, 0.5, wall=True, no_tension=False)
    zeta = physics.damping_ratio(sc.material)
    declared = [d for d in Y.differences(sc, None, "native") if d.startswith("no_tension = false")]
    assert len(declared) == 1 and f"{physics.restitution_of(zeta, True):.4g}" in declared[0]
    e_meas, _ = measured(native(sc, tmp_path / "out"), wall=True)
    assert e_meas == pytest.approx(physics.restitution_of(zeta, True), rel=0.01)
    assert abs(e_meas / physics.restitution_of(zeta, False) - 1) > 0.03        # the pull is really gone


# ---------------------------------------------------------------------------------------------
# the contact parameters YADE uses


@needs_yade
def test_native_contact_parameters_read_back_from_yade(tmp_path):
    # per-grain materials in series give kn, ks exactly; YADE's dashpot solve lands on 2*zeta*sqrt(m*kn);
    # the floor's friction (0.8, above the grains' 0.3) comes from the MatchMaker
    sc, (r1, r2) = contact_scene(tmp_path)
    out = tmp_path / "out"
    native(sc, out)
    rows = [ln.split()[1:] for ln in (out / "yade.log").read_text().splitlines() if ln.startswith("RUNOUT-CONTACT")]
    assert len(rows) == 2
    m1, m2 = (float(physics.mass(sc, r)) for r in (r1, r2))
    zeta = physics.damping_ratio(sc.material)
    walls = set()
    for _id1, _id2, wall, kn, ks, cn, tan_phi, _fn in rows:
        kn, ks, cn, tan_phi = map(float, (kn, ks, cn, tan_phi))
        meff = m1 * m2 / (m1 + m2) if wall == "-" else m2
        assert kn == pytest.approx(KN, rel=1e-12)      # two radii: two wall classes, each exact
        assert ks == pytest.approx(4000.0, rel=1e-12)
        assert cn == pytest.approx(2 * zeta * math.sqrt(meff * KN), rel=1e-8)   # the solve: ~1e-9
        assert tan_phi == pytest.approx(0.3 if wall == "-" else 0.8, rel=1e-12)
        walls.add(wall)
    assert walls == {"-", "floor"}


def test_yade_dashpot_solve_is_aimed_at_the_damping_ratio():
    # YADE stops its Newton solve at 1 % error in e: the en it is given makes it land on zeta anyway
    for zeta in (0.05, 0.2154537619662468, 0.2552756, 0.5, 0.7):
        en, err = yade_native.en_for_zeta(zeta)
        for m, kn in ((1.1e-5, 1e4), (3.7e-5, 8.9e3)):
            got = yade_native.yade_dashpot(en, m, kn) / (2 * math.sqrt(m * kn))
            assert got == pytest.approx(zeta * (1 + err), rel=1e-8)
        assert abs(err) < 1e-2


def test_wall_radius_classes_bound_the_wall_stiffness():
    # YADE's wall stiffness is 2*young*r: classes as wide as the 1 % tolerance, exact for discrete radii
    classes, err = yade_native.radius_classes(np.linspace(0.001, 0.0015, 500))
    s = (1 + yade_native.WALL_KN_TOLERANCE) / (1 - yade_native.WALL_KN_TOLERANCE)
    assert err <= yade_native.WALL_KN_TOLERANCE and len(classes) <= math.ceil(math.log(1.5) / math.log(s * s)) + 1
    for lo, hi in classes:
        for r in (lo, hi):
            assert abs(2 * r / (r + math.sqrt(lo * hi)) - 1) <= err + 1e-15
    classes, err = yade_native.radius_classes([0.001, 0.002, 0.001])
    assert classes == [(0.001, 0.001), (0.002, 0.002)] and err == 0.0


# ---------------------------------------------------------------------------------------------
# rolling resistance


def rolling_scene(tmp_path, v0):
    """One sphere rolling at v0 on a flat floor. mu = 0.9 keeps it rolling without slip under the viscous
    torque too: at spin w it needs mu >= mu_r (w / omega_c) / 1.4, 0.64 at the start here."""
    m = 4 / 3 * math.pi * R**3 * RHO
    delta0 = m * 9.81 / KN
    toml = f"""
    [scene]
    name = "rolling"
    gravity = [0.0, -9.81]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = 0.9
    wall_friction = 0.9
    restitution = 0.5
    rolling_friction = 0.1
    [[wall]]
    id = "floor"
    points = [[-0.01, 0.0], [0.1, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.02], [0.12, 0.02]]
    [run]
    duration = 0.9
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.2
    output_interval = 0.05
    """
    return write_scene(tmp_path, toml, [(0.0, R - delta0, R, v0, 0.0, -v0 / R)])


@needs_yade
def test_native_rolling_grain_stops_where_its_viscous_law_says(tmp_path):
    # reference: constant torque, s = v0^2 (1 + I/(m r^2)) / (2 mu_r g); native: viscous torque equal to
    # it at spin OMEGA_C, so s_native / s_ref = 2 r OMEGA_C / v0 (the declared factor)
    v0 = 0.1
    sc = rolling_scene(tmp_path, v0)
    ref = run("ref", sc, tmp_path / "ref")
    nat = native(sc, tmp_path / "native")
    s_ref, s_nat = float(ref.final.x[0]), float(nat.final.x[0])
    s_analytic = v0**2 * 1.4 / (2 * 0.1 * 9.81)
    wc = yade_native.omega_c(sc, packing.initial(sc, progress=False))
    factor = 2 * R * wc / v0
    tau = 1.4 * R * wc / (0.1 * 9.81)
    reached = 1 - math.exp(-0.9 / tau)              # of the viscous law's whole distance, by the end
    print(f"\nstop: ref {s_ref * 1e3:.3f} mm (analytic {s_analytic * 1e3:.3f}), native {s_nat * 1e3:.3f} mm "
          f"(declared {factor:.3f} x ref x {reached:.4f})")
    assert s_ref == pytest.approx(s_analytic, rel=0.02)
    assert s_nat == pytest.approx(factor * s_ref * reached, rel=0.01)
    assert any("rolling resistance is viscous" in d for d in nat.info["differences"])


# ---------------------------------------------------------------------------------------------
# the model option and the committed script


def test_yade_model_option_is_checked(tmp_path):
    assert engines.check_options("yade", {"model": "native"}) == {"model": "native"}
    assert engines.check_options("ref", {"model": "native"}) == {}          # only YADE takes it
    with pytest.raises(RunoutError, match="--yade-model"):
        engines.check_options("yade", {"model": "fast"})
    from toolkit.cli import parser

    args = parser().parse_args(["emit", "s.toml", "--engine", "yade", "-o", "x", "--yade-model", "native"])
    assert args.yade_model == "native"


def test_case_holds_both_models_and_returns_the_chosen(tmp_path, monkeypatch):
    monkeypatch.setenv("RUNOUT_YADE", str(tmp_path / "no-such-yade"))     # writing needs no YADE
    sc, _ = contact_scene(tmp_path / "scene")
    parts = packing.initial(sc, 1, progress=False)
    path = Y.write(sc, parts, tmp_path / "case", 1, model="native")
    assert path.name == yade_native.SCRIPT
    assert Y.write(sc, parts, tmp_path / "case2", 1).name == yade_module.SCRIPT
    for name in (yade_module.SCRIPT, yade_native.SCRIPT, yade_module.COMMON):
        text = (path.parent / name).read_text()
        compile(text, name, "exec")
        assert "import toolkit" not in text and "from toolkit" not in text
    assert "the NATIVE model" in path.read_text()
    assert set(json.loads((path.parent / "parameters.json").read_text())["native"]) >= {"EN", "WALL_CLASSES"}
    readme = (path.parent / "README.md").read_text()
    assert "native model" in readme and "rolling resistance is viscous" in readme


def _short_copy(scene_folder, to, steps=200, every=100):
    """A copy of a committed scene folder cut to ``steps`` steps (frames every ``every``)."""
    shutil.copytree(scene_folder, to)
    data = json.loads((to / "parameters.json").read_text())
    data["scene"].update(TOTAL_STEPS=steps, OUT_EVERY=every)
    (to / "parameters.json").write_text(json.dumps(data))
    return to


@needs_yade
def test_committed_native_runner_runs_a_scene_folder(tmp_path):
    # what a YADE user gets: the committed runner given a committed scene folder, run by YADE alone on two
    # threads with VTK output, writing where it is told
    case = _short_copy(ROOT / "yade_scripts" / "column-collapse", tmp_path / "case")
    runner = ROOT / "yade_scripts" / yade_native.SCRIPT
    assert "the NATIVE model" in runner.read_text()
    proc = subprocess.run([Y.program.path(), "-n", "-x", "-j", "2", str(runner), str(case), "outdir", "--vtk"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    out = tmp_path / "outdir"                           # OUTDIR is relative to where yade runs
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["steps"] == 200
    assert all((out / name).is_file() for _, _, name in summary["frames"])
    energy = (out / "yade_energy.txt").read_text().splitlines()
    assert len(energy) == 3 and "kinetic" in energy[-1]          # header + the frames at steps 100, 200
    assert "YADE-ENERGY" in proc.stdout and "unbalanced=" in proc.stdout
    assert list((out / "vtk").glob("*.vtu")) or list((out / "vtk").glob("*.vtm"))
