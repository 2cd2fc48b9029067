"""A rough base: fixed grains glued along a curve (slope[i].roughness). They are geometry -- never
moved, in no metric or mass -- and a grain meets one as it meets a grain of infinite mass."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import write_scene
from toolkit import engines, packing, results
from toolkit import scene as scene_mod
from toolkit.dem import layout as L
from toolkit.dem.solver import Simulation
from toolkit.errors import EngineError, SceneError
from toolkit.geometry import build
from toolkit.geometry.roughness import lay

RB = 0.001        # m, base grains
R = 0.001         # m, the grain on them
SPACING = 0.0022  # m, so the pocket between two base grains holds a grain at sin(alpha) = 1.1 / 2


def rough_scene(tmp_path, parts, theta_deg=0.0, friction=0.0, duration=0.5, spacing=SPACING, extra="",
                gravity=9.81, roughness=None):
    """A horizontal floor with a rough base, gravity tilted by theta (so the base is a slope of theta)."""
    th = math.radians(theta_deg)
    rough = roughness or f"{{ radius = {RB!r}, spacing = {spacing!r} }}"
    toml = f"""
    [scene]
    name = "rough"
    gravity = [{gravity * math.sin(th)!r}, {-gravity * math.cos(th)!r}]
    shape = "sphere"
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    friction = {friction!r}
    wall_friction = {friction!r}
    restitution = 0.5
    rolling_friction = 0.0
    {extra}
    [[slope]]
    id = "floor"
    kind = "polyline"
    points = [[0.0, 0.0], [0.1, 0.0]]
    roughness = {rough}
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.01, -0.01], [0.11, 0.05]]
    [run]
    duration = {duration!r}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.2
    output_interval = 0.01
    """
    return write_scene(tmp_path, toml, parts)


def pocket(sc, k=20):
    """(x, y) of a grain of radius R resting in the pocket between base grains k and k + 1."""
    b = build(sc).base
    half = 0.5 * (b.x[k + 1] - b.x[k])
    return 0.5 * (b.x[k] + b.x[k + 1]), math.sqrt((R + RB) ** 2 - half ** 2)


def test_base_grains_are_laid_one_spacing_apart_half_a_spacing_in_from_the_ends():
    # 0.1 m at 0.0022 m: 45 grains, the 0.001 m left over shared by both ends
    pts = lay(np.array([[0.0, 0.0], [0.04, 0.0], [0.1, 0.0]]), 0.0022)
    assert len(pts) == 45
    assert np.allclose(np.diff(pts[:, 0]), 0.0022) and np.allclose(pts[:, 1], 0.0)
    assert pts[0, 0] == pytest.approx(0.1 - pts[-1, 0])


def test_base_grains_follow_a_bent_curve_at_equal_arc_length():
    # along an L: every neighbour one spacing apart measured along the curve
    pts = lay(np.array([[0.0, 0.0], [0.05, 0.0], [0.05, 0.05]]), 0.005)
    s = np.array([p[0] if p[1] == 0.0 else 0.05 + p[1] for p in pts])
    assert np.allclose(np.diff(s), 0.005)


def stepped_in_pocket(folder, theta_deg: float, seconds: float = 0.5):
    """A grain of radius R placed in a pocket of a base inclined at ``theta_deg`` and stepped for
    ``seconds``: (where it started (x, y), the grain afterwards, lost ones included)."""
    x, y = pocket(rough_scene(folder, [(0.0, 0.0, R)], theta_deg=theta_deg))
    sc = rough_scene(folder, [(x, y, R)], theta_deg=theta_deg)
    sim = Simulation(sc, packing.initial(sc), threads=1)
    sim.step(int(seconds / sim.dt))
    p, _ = sim.particles(only_alive=False)
    return (x, y), p


def test_a_frictionless_grain_stays_in_its_pocket_below_the_pocket_angle(tmp_path):
    # a frictionless grain between two fixed grains stands while the slope is below the pocket's
    # angle alpha, sin(alpha) = (spacing / 2) / (R + RB): 33.4 degrees here
    (x, y), p = stepped_in_pocket(tmp_path, 30.0)
    assert math.hypot(p.x[0] - x, p.y[0] - y) < 0.05 * R


def test_a_frictionless_grain_leaves_its_pocket_above_the_pocket_angle(tmp_path):
    (x, y), p = stepped_in_pocket(tmp_path, 37.0)
    assert p.x[0] - x > 2 * SPACING       # downhill, over the next base grains (and off the floor's end)


def test_a_head_on_impact_on_a_base_grain_rebounds_exactly_as_on_a_wall(tmp_path):
    # the base grain has infinite mass: the contact's m_eff is the moving grain's, as at a wall, so the
    # rebound is the wall's to round-off (both near the restitution 0.5; ten steps a contact)
    def rebound(scene, x, y):
        (tmp_path / "particles.csv").write_text(f"x,y,r,vx,vy,omega\n{float(x)!r},{float(y)!r},{R!r},0.0,-0.1,0.0\n")
        sc_ = scene_mod.load(scene)
        sim = Simulation(sc_, packing.initial(sc_), threads=1)
        sim.step(int(0.02 / sim.dt))
        p, _ = sim.particles()
        return p.vx[0], p.vy[0] / 0.1

    sc = rough_scene(tmp_path, [(0.0, 0.0, R)], gravity=0.0)
    bx = build(sc).base.x[20]
    on_base = rebound(sc.path, bx, RB + R + 0.0002)
    smooth = (tmp_path / "scene.toml").read_text().replace("roughness = ", "# roughness = ")
    (tmp_path / "smooth.toml").write_text(smooth)
    on_wall = rebound(tmp_path / "smooth.toml", bx, R + 0.0002)
    assert on_base[1] == pytest.approx(on_wall[1], abs=1e-9) and on_base[1] == pytest.approx(0.5, abs=0.03)
    assert abs(on_base[0]) < 1e-12


def test_base_grains_never_move_and_are_not_particles(tmp_path):
    # geometry, not grains: the run reports only the grains given, and the base rows stay put
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)], theta_deg=37.0)
    x, y = pocket(sc)
    sc = rough_scene(tmp_path, [(x, y, R)], theta_deg=37.0, friction=0.5)
    sim = Simulation(sc, packing.initial(sc), threads=1)
    b = build(sc).base
    sim.step(2000)
    p, ids = sim.particles()
    assert len(p) == 1 and list(ids) == [0] and sim.n == 1 and sim.n_all == 1 + len(b)
    base = sim.state[L.INVM] == 0.0
    order = np.argsort(sim.iw[L.ID][base])
    assert np.array_equal(sim.state[L.X][base][order], b.x) and np.array_equal(sim.state[L.Y][base][order], b.y)
    assert np.all(sim.state[L.VX][base] == 0.0) and np.all(sim.state[L.W][base] == 0.0)


def test_a_run_on_a_rough_base_writes_only_the_grains_and_their_mass(tmp_path):
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)])
    x, y = pocket(sc)
    sc = rough_scene(tmp_path, [(x, y, R), (x + SPACING, y, R)], duration=0.05)
    info = engines.simulate("ref", sc, tmp_path / "run", progress=False)
    res = results.read(tmp_path / "run")
    assert info["status"] == "ok" and info["n_particles"] == 2 and len(res.final) == 2


def test_a_rough_base_run_is_bit_identical_on_one_and_two_threads(tmp_path):
    # the base grains enter the strips like grains: the sums stay in one order whatever the count
    rows = [(0.005 + 0.0021 * i, 0.003 + 0.0021 * j, 0.001, 0.0, 0.0, 0.0) for i in range(30) for j in range(6)]
    sc = rough_scene(tmp_path, rows, theta_deg=20.0, friction=0.5, duration=0.05)
    out = []
    for threads in (1, 2):
        sim = Simulation(sc, packing.initial(sc), threads=threads)
        sim.step(int(0.05 / sim.dt))
        p, _ = sim.particles()
        out.append(np.stack([p.x, p.y, p.vx, p.vy, p.omega]))
    assert np.array_equal(out[0], out[1])


@pytest.mark.nojit
def test_a_grain_rests_on_a_rough_base_in_plain_python(tmp_path):
    # the kernels' base-grain branches, also as plain Python (`make test-nojit`)
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)])
    x, y = pocket(sc)
    sc = rough_scene(tmp_path, [(x, y + 0.0001, R)], friction=0.5)
    sim = Simulation(sc, packing.initial(sc), threads=1)
    sim.step(300)
    p, _ = sim.particles()
    assert abs(p.x[0] - x) < 1e-6 and y - 0.01 * R < p.y[0] < y + 0.0001


@pytest.mark.parametrize("mu_base", [0.0, 0.3])
def test_the_base_friction_is_its_own(tmp_path, mu_base):
    # a grain pressed onto the top of a base grain and sliding across it: the tangential force is the
    # Coulomb limit of the base's own coefficient, not the grains' 0.5
    rough = f"{{ radius = {RB!r}, spacing = {SPACING!r}, friction = {mu_base!r} }}"
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)], roughness=rough, friction=0.5, gravity=0.0)
    bx = build(sc).base.x[20]
    delta = 1e-5
    sc = rough_scene(tmp_path, [(bx, RB + R - delta, R, 1.0, 0.0)], roughness=rough, friction=0.5, gravity=0.0)
    sim = Simulation(sc, packing.initial(sc), threads=1)
    sim.step(3)                               # the spring kt v dt passes mu fn at once: at the limit
    sim.evaluate_forces()
    k = int(np.flatnonzero(sim.iw[L.ID] == 0)[0])
    f = np.array([sim.state[L.FX, k], sim.state[L.FY, k]])
    n = np.array([sim.state[L.X, k] - bx, sim.state[L.Y, k]])
    n /= np.hypot(*n)
    fn, ft = float(f @ n), float(f @ np.array([-n[1], n[0]]))
    assert fn > 0 and abs(ft) == pytest.approx(mu_base * fn, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("rough, words", [
    ("{ radius = -0.001, spacing = 0.002 }", "radius"),
    ("{ radius = 0.001, spacing = 0.0001 }", "at least half the radius"),
    ("{ radius = 0.001, spacing = 1e-9 }", "spacing"),
    ("{ radius = 0.001 }", "spacing"),
    ("{ radius = 0.001, spacing = 0.002, size = 3 }", "size"),
    ("0.001", "must be a table"),
])
def test_a_bad_roughness_is_a_named_error(tmp_path, rough, words):
    with pytest.raises(SceneError, match="roughness") as e:
        rough_scene(tmp_path, [(0.05, 0.003, R)], roughness=rough)
    assert words in str(e.value)


BUILDERS = [n for n in engines.names() if engines.get(n).rough_base]
# every engine that builds a base, YADE in both its models
BUILDS = [(n, {}) for n in BUILDERS] + ([("yade", {"model": "native"})] if "yade" in BUILDERS else [])


@pytest.fixture(params=BUILDS, ids=lambda b: "-".join([b[0], *b[1].values()]))
def rough_engine(request):
    """Each engine that builds a rough base (and its options), in turn; skipped, saying why, only where it
    is not installed."""
    name, options = request.param
    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")
    return name, options


def pocket_run(folder, engine, theta_deg, seconds=0.5):
    """The pocket grain of ``stepped_in_pocket`` run in ``engine`` (a name, or (name, options)) instead:
    (start (x, y), final grains)."""
    engine, options = (engine, {}) if isinstance(engine, str) else engine
    x, y = pocket(rough_scene(folder, [(0.0, 0.0, R)], theta_deg=theta_deg))
    sc = rough_scene(folder, [(x, y, R)], theta_deg=theta_deg, duration=seconds)
    info = engines.simulate(engine, sc, folder / engine, progress=False, **options)
    assert info["status"] == "ok", info["message"]
    return (x, y), results.read(folder / engine).final


@pytest.mark.parametrize("theta, stays", [(30.0, True), (37.0, False)])
def test_every_engine_holds_a_grain_in_its_pocket_below_the_pocket_angle_and_no_steeper(tmp_path, rough_engine, theta,
                                                                                        stays):
    # the same fixed grains in every engine: a frictionless grain stands in the pocket below its angle
    # (33.4 degrees) and rolls out above it -- the reference's answer, to 1e-3 R where it stands
    (x, y), final = pocket_run(tmp_path, rough_engine, theta)
    if stays:
        assert len(final) == 1 and math.hypot(final.x[0] - x, final.y[0] - y) < 0.05 * R
        (_, _), ref = pocket_run(tmp_path / "ref", "ref", theta)
        # (LIGGGHTS dumps 6 significant digits: 2e-4 R here)
        assert final.x[0] == pytest.approx(ref.x[0], abs=1e-3 * R) and final.y[0] == pytest.approx(ref.y[0], abs=1e-3 * R)
    else:
        assert len(final) == 0 or final.x[0] - x > 2 * SPACING     # down the base (and off the floor's end)


def test_every_engine_rebounds_a_grain_from_a_base_grain_as_from_a_wall(tmp_path, rough_engine):
    # the fixed grain's mass is infinite in every engine (LAMMPS: fix freeze), so the restitution is the
    # wall's, 0.5, and a head-on impact gives no sideways push
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)], gravity=0.0)
    bx = float(build(sc).base.x[20])
    sc = rough_scene(tmp_path, [(bx, RB + R + 0.0002, R, 0.0, -0.1)], gravity=0.0, duration=0.02)
    name, options = rough_engine
    engines.simulate(name, sc, tmp_path / name, progress=False, **options)
    final = results.read(tmp_path / name).final
    assert len(final) == 1 and final.vy[0] / 0.1 == pytest.approx(0.5, abs=0.03) and abs(final.vx[0]) < 1e-9


def test_a_rough_base_run_writes_only_the_grains_in_every_engine(tmp_path, rough_engine):
    # the base grains are geometry: two grains given, two grains read back, none lost
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)])
    x, y = pocket(sc)
    sc = rough_scene(tmp_path, [(x, y, R), (x + SPACING, y, R)], duration=0.05)
    name, options = rough_engine
    info = engines.simulate(name, sc, tmp_path / "run", progress=False, **options)
    res = results.read(tmp_path / "run")
    assert info["status"] == "ok" and info["n_particles"] == 2 and len(res.final) == 2 and info["lost"] == 0


def test_the_lammps_deck_gives_the_base_its_own_friction_and_the_drop_its_rule(tmp_path):
    # pair_coeff 1 2 is the grain-base contact: the base's own coefficient, kept when the grains' drops,
    # the wall friction when a drop gives one (the base is the bed) -- the reference's rule
    from toolkit.engines.lammps import case as lcase

    rough = f"{{ radius = {RB!r}, spacing = {SPACING!r}, friction = 0.4 }}"
    drop = '[release]\nkind = "friction_drop"\nat = 0.01\nfriction = 0.2\n'
    sc = rough_scene(tmp_path, [(0.05, 0.003, R)], friction=0.5, roughness=rough, extra="", duration=0.05)
    text = (tmp_path / "scene.toml").read_text().replace("[packing]", drop + "[packing]")
    (tmp_path / "scene.toml").write_text(text)
    sc = scene_mod.load(tmp_path / "scene.toml")
    parts = packing.initial(sc)
    deck = lcase.input_text(sc, lcase.plan(sc, parts), 1)
    # the base's own, then the one after the drop twice: for a run resumed past the drop (before its first
    # setup, see test_engine_restarts.py) and at the drop
    pairs = [ln for ln in deck.splitlines() if ln.startswith("pair_coeff       1 2")]
    assert len(pairs) == 3 and all(" 0.4" in ln.split("linear_history")[1] for ln in pairs)
    assert pairs[1] == pairs[2]
    assert "fix              fixbase base freeze" in deck and "neigh_modify     exclude type 2 2" in deck
    wall = text.replace("friction = 0.2\n", "friction = 0.2\nwall_friction = 0.1\n")
    (tmp_path / "scene.toml").write_text(wall)
    sc = scene_mod.load(tmp_path / "scene.toml")
    deck = lcase.input_text(sc, lcase.plan(sc, parts), 1)
    pairs = [ln for ln in deck.splitlines() if ln.startswith("pair_coeff       1 2")]
    assert " 0.4" in pairs[0].split("linear_history")[1] and pairs[1] == pairs[2]
    assert " 0.1" in pairs[1].split("linear_history")[1]


@pytest.mark.parametrize("wall, after", [(None, 0.4), (0.1, 0.1)])
def test_every_writer_gives_the_base_its_own_friction_and_the_drop_its_rule(tmp_path, wall, after):
    # the grain-base coefficient as the reference sets it: the base's own 0.4, kept when the grains' drops
    # to 0.2, the wall friction when the drop gives one -- in LIGGGHTS' type tables and YADE's parameters
    from toolkit.engines import yade
    from toolkit.engines.liggghts import case as gcase
    from toolkit.geometry import build as build_geometry

    rough = f"{{ radius = {RB!r}, spacing = {SPACING!r}, friction = 0.4 }}"
    drop = '[release]\nkind = "friction_drop"\nat = 0.01\nfriction = 0.2\n' + (f"wall_friction = {wall!r}\n" if wall else "")
    rough_scene(tmp_path, [(0.05, 0.003, R)], friction=0.5, roughness=rough, duration=0.05)
    text = (tmp_path / "scene.toml").read_text().replace("[packing]", drop + "[packing]")
    (tmp_path / "scene.toml").write_text(text)
    sc = scene_mod.load(tmp_path / "scene.toml")
    parts = packing.initial(sc)
    pl = gcase.plan(sc, parts)
    b = pl.types.base_type - 1
    before = gcase.pair_tables(sc, pl.types, build_geometry(sc))["coefficientFriction"]
    drop_ = gcase.pair_tables(sc, pl.types, build_geometry(sc), sc.release.friction,
                              sc.release.wall_friction)["coefficientFriction"]
    assert before[0, b] == 0.4 and drop_[0, b] == after and drop_[0, 0] == 0.2
    scene_p = yade.parameters(sc, parts, 1)["scene"]
    assert scene_p["BASE_FRICTION"] == 0.4 and scene_p["DROP_BASE_FRICTION"] == after


def test_every_shipped_engine_builds_a_rough_base():
    # the four engines read the same fixed grains: a comparison on a rough floor compares like with like
    assert set(BUILDERS) == set(engines.names())


def test_an_engine_without_a_rough_base_refuses_it_by_name_before_any_work(tmp_path, monkeypatch):
    # a scene it would run as another scene (a smooth floor) is refused, never run with it hidden; the
    # fake engine of tests/fake_engine.py builds none
    monkeypatch.setitem(engines.REGISTRY, "fake", "fake_engine")
    sc = rough_scene(tmp_path, [(0.05, 0.003, R)])
    assert "rough base" in engines.get("fake").refuses(sc)
    with pytest.raises(EngineError, match="does not build a rough base"):
        engines.simulate("fake", sc, tmp_path / "fake", progress=False)
    assert not (tmp_path / "fake").exists()


def test_a_scene_without_roughness_has_no_base():
    sc = scene_mod.load(engines_template("column-collapse"))
    assert len(build(sc).base) == 0


def engines_template(name):
    from toolkit import templates

    return templates.path(name)


def test_a_friction_drop_reaches_the_base_as_it_reaches_what_the_base_follows(tmp_path):
    # the base is the bed: wall_friction sets it; where its coefficient is the grains' by default, a drop
    # of the grains' friction alone sets it too; its own coefficient stays unless wall_friction is given
    sc = rough_scene(tmp_path, [(0.05, 0.003, R)], friction=0.5)
    sim = Simulation(sc, packing.initial(sc), threads=1)
    sim.set_friction(friction=0.2)
    assert sim.prm[L.P_MUB] == 0.2
    sim.set_friction(wall_friction=0.1)
    assert sim.prm[L.P_MUB] == 0.1
    own = rough_scene(tmp_path / "own", [(0.05, 0.003, R)], friction=0.5,
                      roughness=f"{{ radius = {RB!r}, spacing = {SPACING!r}, friction = 0.4 }}")
    sim = Simulation(own, packing.initial(own), threads=1)
    sim.set_friction(friction=0.2)
    assert sim.prm[L.P_MUB] == 0.4


def test_an_overlap_with_a_base_grain_is_named_as_one(tmp_path):
    # the message names the base grain and its curve, not a particle id the run does not have
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)], gravity=0.0)
    bx = build(sc).base.x[20]
    sc = rough_scene(tmp_path, [(bx, RB + R - 0.0012, R)], gravity=0.0)
    sim = Simulation(sc, packing.initial(sc), threads=1)
    with pytest.raises(Exception, match="base grain 20 of the rough curve 'floor'"):
        sim.step(5)


@pytest.mark.parametrize("name", [n for n in BUILDERS if n != "ref"])
def test_a_rough_case_run_by_hand_imports_as_its_grains(tmp_path, name):
    # the case's data file holds the base after the grains: a run by hand reads back as the two grains it
    # moved, bit for bit the run runout makes
    import json
    import subprocess

    from test_import import BY_HAND

    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)])
    x, y = pocket(sc)
    sc = rough_scene(tmp_path, [(x, y, R), (x + SPACING, y, R)], duration=0.05, friction=0.5)
    engines.emit(name, sc, tmp_path / "case", progress=False)
    done = subprocess.run(BY_HAND[name], cwd=tmp_path / "case", capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    engines.import_case(tmp_path / "case", tmp_path / "imported")
    engines.simulate(name, sc, tmp_path / "runout", progress=False)
    imported = json.loads((tmp_path / "imported" / "result.json").read_text())
    assert imported["n_particles"] == 2 and imported["lost"] == 0
    assert (tmp_path / "imported" / "final.csv").read_bytes() == (tmp_path / "runout" / "final.csv").read_bytes()


def test_base_grains_that_overlap_each_other_are_never_a_contact(tmp_path, rough_engine):
    # a spacing below the base diameter (allowed down to half a radius) overlaps neighbouring base grains by
    # 0.7 of a radius: no engine may count that as a contact (an overlap beyond its limit would stop the
    # run as unstable); a grain set on the base comes to rest on it
    spacing = 0.0013
    rough = f"{{ radius = {RB!r}, spacing = {spacing!r} }}"
    sc = rough_scene(tmp_path, [(0.0, 0.0, R)], roughness=rough)
    b = build(sc).base
    x = 0.5 * (b.x[20] + b.x[21])
    y = math.sqrt((R + RB) ** 2 - (0.5 * spacing) ** 2) + 0.0001
    sc = rough_scene(tmp_path, [(x, y, R)], roughness=rough, friction=0.5, duration=0.2)
    name, options = rough_engine
    info = engines.simulate(name, sc, tmp_path / name, progress=False, **options)
    final = results.read(tmp_path / name).final
    assert info["status"] == "ok", info["message"]
    assert len(final) == 1 and abs(final.x[0] - x) < 0.01 * R and abs(final.y[0] - (y - 0.0001)) < 0.01 * R
