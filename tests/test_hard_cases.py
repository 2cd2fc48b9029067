"""Hard cases for numerical stability, run against every installed engine (the ``engine`` fixture).

Each case is a scene with its expected outcome. An engine must either run it correctly or stop with
``status = "unstable"`` and a message naming the cause -- never a silent wrong answer. A case that an
engine cannot represent exactly (it lists the relevant line under result.json "differences") may be
skipped for that engine, saying so.

What is expected where (docs/model.md): an isolated pair is stable up to dt_fraction
1/sqrt(2) ~ 0.7, dense packings are run at 0.1-0.3 and the scene warns above 0.5.

Two guards every engine shares (toolkit.physics, applied by the reference as it runs and to the
others' frames afterwards, toolkit.guards) turn the former silent wrong answers into named causes:

* above dt_fraction 0.5 a grain with two or more contacts is past its stability bound (a settled
  packing rearranges from 0.55 on, the Coulomb cap hiding the growth from the energy guard);
* a dashpot read at the half-step velocity is refused when zeta*omega*dt of the lightest pair passes
  0.25 (e = 0.05 at dt_fraction 0.2 would give half the restitution).

Explicit packings with overlaps of 20 % of a radius are *released*, not refused: ``check`` warns,
and the stored spring energy (1/2 kn delta^2 per contact, about 2000 m g r of a 1 mm grain at kn = 1e4)
becomes kinetic energy -- grains leave at metres per second. The test asserts that no energy is
created on the way and that every grain that leaves is counted as lost.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from toolkit import engines, fileio, packing, physics, results
from toolkit.particles import Particles
from toolkit.errors import SceneError
from toolkit.geometry import build as build_geometry
from conftest import write_scene

CAUSE_WORDS = ("energy grew", "overlap exceeded", "NaN", "nan", "tunnelling", "crossed", "time step above",
               "time step too coarse")
RHO = 2650.0


def _mass(r):
    return 4.0 / 3.0 * math.pi * np.asarray(r, float) ** 3 * RHO


def run(engine, scene, out):
    """Run and read back; a run whose final.csv holds no particle (every grain left) reads as empty."""
    info = engines.simulate(engine, scene, out, progress=False)
    try:
        return results.read(out)
    except SceneError:   # results.read refuses a header-only final.csv
        return results.Result(path=Path(out), info=info, final=Particles.at_rest([], [], []),
                              ids=np.zeros(0, dtype=int), frames=results.read_pvd(out))


def assert_unstable_with_cause(res):
    info = res.info
    assert info["status"] == "unstable", f"expected 'unstable', got {info['status']}: {info['message']}"
    assert any(w in info["message"] for w in CAUSE_WORDS), f"no named cause in: {info['message']}"


def kinetic0(rows):
    rows = np.asarray(rows, float)
    m = _mass(rows[:, 2])
    return float(0.5 * np.sum(m * (rows[:, 3] ** 2 + rows[:, 4] ** 2)))


def ke_series(res):
    e = res.info.get("energy", {})
    return np.asarray(e.get("t", []), float), np.asarray(e.get("kinetic", []), float)


def inside_polygon(x, y, poly):
    """Ray casting: whether each (x, y) lies inside the closed polygon (n, 2)."""
    x, y = np.atleast_1d(x), np.atleast_1d(y)
    inside = np.zeros(len(x), dtype=bool)
    px, py = poly[:, 0], poly[:, 1]
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    for ax, ay, bx, by in zip(px, py, qx, qy):
        cond = (ay > y) != (by > y)
        xc = ax + (y - ay) * (bx - ax) / np.where(by != ay, by - ay, 1e-300)
        inside ^= cond & (x < xc)
    return inside


# ----------------------------------------------------------------------------------------------
# a settled packing in a box, shared by the cases below (settled once by the reference DEM)

BOX = """
[scene]
name = "{name}"
gravity = [0.0, {g}]
[material]
density = 2650.0
kn = {kn}
kt = {kt}
friction = {mu}
restitution = {e}
damping = "{damping}"
[[wall]]
id = "floor"
points = [[-0.002, 0.0], [0.2, 0.0]]
[[wall]]
id = "back"
points = [[0.0, 0.0], [0.0, 0.05]]
[[wall]]
id = "gate"
points = [[0.04, 0.0], [0.04, 0.05]]
[packing]
{packing}
[release]
kind = "{release}"
{gate}
[domain]
bounds = [[-0.01, -0.01], [0.21, 0.06]]
[run]
duration = {duration}
stop_when_kinetic_below = 0.0
dt_fraction = {dtf}
output_interval = {oi}
"""


def box_toml(name="box", g=-9.81, kn=1e4, kt=5e3, mu=0.5, e=0.5, damping="viscous", release="none",
             duration=0.1, dtf=0.2, oi=0.05, packing_spec='file = "particles.csv"'):
    gate = 'wall = "gate"' if release == "gate" else ""
    return BOX.format(name=name, g=g, kn=kn, kt=kt, mu=mu, e=e, damping=damping, release=release, gate=gate,
                      duration=duration, dtf=dtf, oi=oi, packing=packing_spec)


@pytest.fixture(scope="module")
def settled(tmp_path_factory):
    """About 110 grains (r 1-1.5 mm) settled under gravity in the 4 cm box: rows (x, y, r)."""
    folder = tmp_path_factory.mktemp("settled")
    spec = ('region = [[0.0, 0.0], [0.04, 0.0], [0.04, 0.03], [0.0, 0.03]]\nradius = [0.001, 0.0015]\n'
            'seed = 1\nsettle = true')
    sc = write_scene(folder, box_toml(packing_spec=spec))
    p = packing.initial(sc)
    return [(float(a), float(b), float(c)) for a, b, c in zip(p.x, p.y, p.r)]


# ----------------------------------------------------------------------------------------------
# time-step fraction swept up to and past 1


@pytest.mark.study_in("yade-0.1")     # the smallest step under YADE's exact law (a Python callback a step): 11 s
@pytest.mark.parametrize("dtf", [0.1, 0.3, 0.5, 0.6, 0.7, 0.8, 1.0, 1.5, 2.5])
def test_dt_fraction_sweep_on_a_packing_at_rest(engine, tmp_path, settled, dtf, request):
    # up to 0.5 (where the scene starts to warn) a packing at rest stays at rest; past 1 the explicit
    # scheme must be caught; in between: right, or caught -- never a silently wrong answer
    sc = write_scene(tmp_path, box_toml(dtf=dtf, duration=0.1), settled)
    if dtf > 0.5:
        assert any("dt_fraction" in w for w in sc.warnings)        # the scene says it is risky
    res = run(engine, sc, tmp_path / "out")
    if dtf >= 1.0:
        assert_unstable_with_cause(res)
        return
    if dtf > 0.5 and res.status == "unstable":
        assert_unstable_with_cause(res)
        return
    rows = np.asarray(settled)
    if physics.step_problem(sc, float(rows[:, 2].min())):
        # the dashpot of e = 0.5 (damping ratio 0.255, clip included) is under-resolved at 0.5: refused by name
        assert res.status == "unstable" and "too coarse for the dashpot" in res.info["message"]
        return
    assert res.status == "ok", res.info["message"]
    assert res.info["lost"] == 0 and len(res.final) == len(rows)
    moved = np.hypot(res.final.x - rows[res.ids, 0], res.final.y - rows[res.ids, 1])
    assert moved.max() < 0.1 * rows[:, 2].min(), f"a packing at rest moved by {moved.max():.3g} m"


# ----------------------------------------------------------------------------------------------
# stiffness ratio and a 100x stiffer contact at the same dt fraction; e = 0.05 in a dense collapse

VARIANTS = {
    "kn/kt=2 (default)": {},
    "kn/kt=1": {"kt": 1e4},
    "kn/kt=10": {"kt": 1e3},
    "kn x100": {"kn": 1e6, "kt": 5e5},
    "e=0.05": {"e": 0.05, "dtf": 0.06},  # damping ratio 1.95: the default 0.2 is refused (dashpot too coarse)
}


@pytest.fixture(scope="module")
def collapse_fronts():
    return {}


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.study_in("yade")
def test_column_collapse_with_hard_contact_parameters(engine, tmp_path, settled, variant, collapse_fronts):
    # the same released column: every variant must run at dt_fraction 0.2 (e = 0.05 at 0.06, where its
    # dashpot is resolved), keep its grains in the box,
    # create no energy, and (the early collapse being free-fall dominated) move its mass as far
    kw = dict(kn=1e4, kt=5e3, e=0.5)
    kw.update(VARIANTS[variant])
    sc = write_scene(tmp_path, box_toml(release="gate", duration=0.25, oi=0.05, **kw), settled)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert res.info["lost"] == 0
    rows = np.asarray(settled)
    p = res.final
    assert (p.y - p.r > -0.5 * p.r).all() and (p.x + p.r > -0.5 * p.r).all()   # nothing through floor/back
    m = _mass(rows[:, 2])
    released = float(np.sum(m * 9.81 * rows[:, 1]))    # the most gravity can give (all to y = 0)
    t, ke = ke_series(res)
    assert np.isfinite(ke).all() and ke.max() < released
    front = res.info["runout"]["front_x_deposit"]
    assert 0.04 < front < 0.2
    # compared by the mass centre, not by the end of the deposit: four packings perturbed by 1e-12 of a
    # position put that end 0.073-0.097 m (one grain decides it) and the mass centre 0.028-0.031 m
    com = float(np.sum(_mass(p.r) * p.x) / np.sum(_mass(p.r)))
    if variant == "kn/kt=2 (default)":
        collapse_fronts[engine] = com
    elif engine in collapse_fronts:
        assert com == pytest.approx(collapse_fronts[engine], rel=0.15)


# ----------------------------------------------------------------------------------------------
# polydispersity rmax/rmin = 10 in a dense packing


def dense_bidisperse(seed=4, width=0.03, height=0.02, big=0.003, small=0.0003):
    """Random sequential addition: large grains to ~50 % area, then small ones in the gaps."""
    rng = np.random.default_rng(seed)
    pts = []

    def fits(x, y, r):
        if x - r < 0 or x + r > width or y - r < 0 or y + r > height:
            return False
        if not pts:
            return True
        a = np.asarray(pts)
        return bool(np.all(np.hypot(a[:, 0] - x, a[:, 1] - y) >= a[:, 2] + r))

    for r, target, tries in ((big, 0.5, 4000), (small, 0.2, 20000)):
        area = 0.0
        for _ in range(tries):
            if area >= target * width * height:
                break
            x, y = rng.random() * width, rng.random() * height
            if fits(x, y, r):
                pts.append((x, y, r))
                area += math.pi * r * r
    return pts


@pytest.mark.study_in("yade")
def test_polydisperse_dense_packing_rmax_over_rmin_10(engine, tmp_path):
    # a tenfold size range: the step is set by the smallest grain, cells by the largest; nothing may
    # leak through the walls or between the big grains' contacts, and no energy may be created
    rows = dense_bidisperse()
    r = np.asarray(rows)[:, 2]
    assert r.max() / r.min() == pytest.approx(10.0)
    # walls and domain tall enough that a smallest grain squeezed out of the dense mass (it can be flung
    # at ~1.5 m/s, above the free-fall speed of the column: the big grains' weight does the work) falls
    # back into the box instead of leaving over the top: then every grain lost is a leak
    toml = (box_toml(name="poly", duration=0.12, oi=0.03).replace("[0.0, 0.05]]", "[0.0, 0.3]]")
            .replace("[0.04, 0.05]]", "[0.04, 0.3]]").replace("[0.21, 0.06]]", "[0.21, 0.35]]"))
    sc = write_scene(tmp_path, toml, rows)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert res.info["lost"] == 0
    p = res.final
    tol = 0.5 * p.r
    assert (p.y - p.r > -tol).all() and (p.x - p.r > -tol).all() and (p.x + p.r < 0.04 + tol).all()
    a = np.asarray(rows)
    m = _mass(a[:, 2])
    t, ke = ke_series(res)
    assert np.isfinite(ke).all() and ke.max() < float(np.sum(m * 9.81 * a[:, 1]))
    ov = packing.overlaps(p, 0.2)
    assert len(ov) == 0, f"{len(ov)} overlaps deeper than 20 % of the smaller radius at the end"


# ----------------------------------------------------------------------------------------------
# a high-speed impact on a thin wall

THIN = """
[scene]
name = "thin-wall"
gravity = [0.0, 0.0]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
friction = 0.0
restitution = 0.8
[[wall]]
id = "thin"
points = [[0.0, -0.02], [0.0, 0.02]]
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.06, -0.05], [0.06, 0.05]]
[run]
duration = {duration!r}
stop_when_kinetic_below = 0.0
dt_fraction = 0.2
output_interval = {oi!r}
"""


@pytest.mark.parametrize("speed", [8.0, 40.0, 500.0])
def test_high_speed_impact_on_a_thin_wall_does_not_tunnel(engine, tmp_path, speed):
    # 8 m/s: a 30 % overlap, a clean bounce; 40 m/s: deeper than half a radius; 500 m/s: a step longer
    # than a diameter. The grain must come back or the run must stop naming the cause; it may never
    # end up behind the wall
    r = 0.001
    duration = 0.02 / speed + 4e-4
    sc = write_scene(tmp_path, THIN.format(duration=duration, oi=duration / 4),
                     [(-r - 1e-4, 0.0, r, speed, 0.0)])
    res = run(engine, sc, tmp_path / "out")
    if res.status == "unstable":
        assert_unstable_with_cause(res)
        assert speed > 8.0, "an 8 m/s impact (30 % overlap) must simply bounce"
        return
    assert res.status == "ok", res.info["message"]
    p = res.final
    assert len(p) == 1, "the grain left the domain: it went through the wall"
    assert p.x[0] < 0 and p.vx[0] < 0, f"the grain is behind the wall (x = {p.x[0]:.4g} m, vx = {p.vx[0]:.4g} m/s)"
    if speed == 8.0:
        assert -p.vx[0] / speed == pytest.approx(0.8, rel=0.05)


# ----------------------------------------------------------------------------------------------
# walls: near-vertical and overhanging spline walls, a sharp concave kink, a convex crest

CONTAINER = """
[scene]
name = "spline-container"
gravity = [0.0, 0.0]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
friction = 0.0
restitution = 1.0
damping = "none"
[[slope]]
id = "cup"
kind = "spline"
# left side near vertical (1 mm over 35 mm), right side curling back over the floor (overhang)
points = [[0.0, 0.04], [0.001, 0.005], [0.012, 0.0], [0.03, 0.001], [0.042, 0.012], [0.04, 0.03], [0.028, 0.04]]
tolerance = 0.0002
[[wall]]
id = "lid"
points = [[0.028, 0.04], [0.0, 0.04]]
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.02, -0.02], [0.07, 0.07]]
[run]
duration = 0.15
stop_when_kinetic_below = 0.0
dt_fraction = 0.05
output_interval = 0.005
"""


def gas(rng, n, box, r, speed):
    """n grains of radius r at random non-overlapping places in box ((x0, y0), (x1, y1)), random
    directions at ``speed`` m/s."""
    (x0, y0), (x1, y1) = box
    rows = []
    while len(rows) < n:
        x, y = x0 + r + rng.random() * (x1 - x0 - 2 * r), y0 + r + rng.random() * (y1 - y0 - 2 * r)
        if all(math.hypot(x - a, y - b) > 2.5 * r for a, b, *_ in rows):
            th = rng.random() * 2 * math.pi
            rows.append((x, y, r, speed * math.cos(th), speed * math.sin(th)))
    return rows


def energy_kept(res, ke0, tol=0.005):
    """Frictionless e = 1: the kinetic energy never exceeds its start, and at the moments without
    contacts (the largest values of the last third) it is back at its start, within ``tol``."""
    t, ke = ke_series(res)
    assert len(ke) > 10 and np.isfinite(ke).all()
    assert ke.max() <= ke0 * (1 + tol), f"kinetic energy grew by {ke.max() / ke0 - 1:.3%}"
    late = ke[int(len(ke) * 2 / 3):]
    assert late.max() == pytest.approx(ke0, rel=tol), f"energy lost: {late.max() / ke0 - 1:.3%}"


def test_gas_in_a_near_vertical_and_overhanging_spline_container(engine, tmp_path):
    # grains fly straight at the near-vertical side, under the overhang and into the concave corners:
    # none may leave the container, and without friction and damping the energy is kept
    rng = np.random.default_rng(7)
    rows = gas(rng, 12, ((0.006, 0.006), (0.03, 0.034)), 0.001, 0.4)
    sc = write_scene(tmp_path, CONTAINER, rows)
    geo = build_geometry(sc)
    poly = np.vstack([geo.polyline("cup"), geo.polyline("lid")[1:-1]])
    xs = poly[:, 0]
    assert np.any(np.diff(xs[np.argmax(xs):len(geo.polyline('cup'))]) < 0)   # the right side overhangs
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert res.info["lost"] == 0 and len(res.final) == len(rows)
    for t, path in res.frames:
        p, _ = results.read_frame(path)
        assert inside_polygon(p.x, p.y, poly).all(), f"a grain is outside the container at t = {t:.3g} s"
    energy_kept(res, kinetic0(rows))


def test_elastic_gas_in_a_box_keeps_its_energy(engine, tmp_path):
    # e = 1, no friction, no damping: energy conserved within 0.5 % (compared where no contacts act)
    rng = np.random.default_rng(3)
    rows = gas(rng, 20, ((0.001, 0.001), (0.039, 0.039)), 0.001, 0.3)
    toml = box_toml(name="gas", g=0.0, mu=0.0, e=1.0, damping="none", duration=0.15, dtf=0.05, oi=0.005)
    toml = toml.replace('[[wall]]\nid = "floor"', '[[wall]]\nid = "lid"\npoints = [[0.0, 0.04], [0.04, 0.04]]\n'
                        '[[wall]]\nid = "floor"')
    sc = write_scene(tmp_path, toml, rows)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert res.info["lost"] == 0
    energy_kept(res, kinetic0(rows))


KINK = """
[scene]
name = "kink"
gravity = [0.0, -9.81]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
friction = {mu}
restitution = {e}
damping = "{damping}"
[[slope]]
id = "ground"
kind = "polyline"
points = {points}
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.05, -0.05], [0.08, 0.05]]
[run]
duration = {duration}
stop_when_kinetic_below = {stop}
dt_fraction = 0.1
output_interval = 0.01
"""


def test_sharp_concave_kink_holds_a_grain_at_its_wedge_point(engine, tmp_path):
    # a 30 degree V notch: a grain dropped in comes to rest touching both faces, its centre
    # r / sin(15 deg) above the apex -- not snagged on the vertex, not pushed out of the notch
    half = math.radians(15.0)
    r = 0.001
    h = 0.01
    points = f"[[{-h * math.tan(half)!r}, {h!r}], [0.0, 0.0], [{h * math.tan(half)!r}, {h!r}]]"
    sc = write_scene(tmp_path, KINK.format(mu=0.3, e=0.5, damping="viscous", points=points, duration=0.6,
                                           stop=1e-6), [(0.0003, 0.008, r)])
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    p = res.final
    assert len(p) == 1
    assert p.x[0] == pytest.approx(0.0, abs=0.02 * r)
    assert p.y[0] == pytest.approx(r / math.sin(half), abs=0.02 * r)


def test_convex_crest_keeps_a_gliding_grain_s_energy(engine, tmp_path):
    # frictionless over a 10 degree crest: the grain pivots on the vertex and slides down; with e = 1 and
    # no damping its kinetic plus potential energy at the end equals that at the start within 0.5 %
    r, v0 = 0.001, 0.04
    m = float(_mass(r))
    delta0 = m * 9.81 / 1e4
    th = math.radians(10.0)
    points = f"[[-0.03, 0.0], [0.0, 0.0], [0.05, {-0.05 * math.tan(th)!r}]]"
    start = (-0.003, r - delta0, r, v0, 0.0)
    sc = write_scene(tmp_path, KINK.format(mu=0.0, e=1.0, damping="none", points=points, duration=0.22, stop=0.0),
                     [start])
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    p = res.final
    assert len(p) == 1 and p.x[0] > 0.005                      # over the crest and down the slope
    e0 = 0.5 * m * v0**2 + m * 9.81 * start[1]
    e1 = 0.5 * m * (p.vx[0] ** 2 + p.vy[0] ** 2) + m * 9.81 * p.y[0]
    drop = m * 9.81 * (start[1] - p.y[0])
    assert drop > 10 * 0.5 * m * v0**2                          # most of the energy came from the descent
    assert e1 - e0 == pytest.approx(0.0, abs=0.005 * (0.5 * m * v0**2 + drop))
    # the surface followed: the grain is still on the slope (one radius above the face)
    nx, ny = math.sin(th), math.cos(th)
    dist = p.x[0] * nx + p.y[0] * ny
    assert dist == pytest.approx(r, abs=0.05 * r)


# ----------------------------------------------------------------------------------------------
# initial overlaps of 20 % of a radius


def overlapping_patch(r=0.001, overlap=0.2):
    """A hexagonal patch whose neighbours overlap by ``overlap`` radii, resting on the floor."""
    d = 2 * r * (1 - overlap / 2)
    rows = []
    for j in range(4):
        for i in range(6):
            rows.append((0.005 + i * d + (d / 2 if j % 2 else 0), r * (1 - overlap) + j * d * math.sqrt(3) / 2, r))
    return rows


def test_initial_overlaps_of_20_percent_are_warned_about_and_released_without_creating_energy(engine, tmp_path):
    # documented behaviour: not refused; `check` warns; the spring energy is released (violently) and
    # no energy appears from nowhere; grains that leave are counted as lost
    rows = overlapping_patch()
    sc = write_scene(tmp_path, box_toml(name="overlaps", duration=0.1, oi=0.01), rows)
    p0 = packing.initial(sc)
    warnings = packing.check_warnings(sc, p0, build_geometry(sc))
    assert any("initial overlaps" in w for w in warnings)
    pairs = packing.overlaps(p0, 0.0)
    d = np.hypot(p0.x[pairs[:, 0]] - p0.x[pairs[:, 1]], p0.y[pairs[:, 0]] - p0.y[pairs[:, 1]])
    delta = p0.r[pairs[:, 0]] + p0.r[pairs[:, 1]] - d
    assert delta.max() / p0.r.max() == pytest.approx(0.2, rel=0.01)
    wall_delta = np.maximum(p0.r - p0.y, 0.0)
    stored = 0.5 * 1e4 * (np.sum(delta**2) + np.sum(wall_delta**2))
    res = run(engine, sc, tmp_path / "out")
    if res.status != "ok":                                      # refusing is allowed, with a named cause
        assert_unstable_with_cause(res)
        return
    a = np.asarray(rows)
    m = _mass(a[:, 2])
    gravity_bound = float(np.sum(m * 9.81 * (a[:, 1] + 0.01)))  # down to the domain's floor
    t, ke = ke_series(res)
    assert np.isfinite(ke).all()
    assert ke.max() <= 1.02 * (stored + gravity_bound), "kinetic energy above what the springs stored"
    assert res.info["lost"] == len(rows) - len(res.final)
    assert len(packing.overlaps(res.final, 0.05)) == 0          # the overlaps are gone


# ----------------------------------------------------------------------------------------------
# very low restitution (0.05)


@pytest.mark.parametrize("no_tension", [False, True])
def test_very_low_restitution_pair_impact(engine, tmp_path, no_tension):
    # e = 0.05 (damping ratio 0.69, clipped 1.95): at a fine step the measured restitution is 0.05 (5 %)
    from test_engine_physics import impact_scene, measured

    sc, tc, _ = impact_scene(tmp_path, 0.05, wall=False, no_tension=no_tension)
    sc = sc.with_changes({"run.dt_fraction": 0.005})
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    e_meas, _ = measured(res, wall=False)
    assert e_meas == pytest.approx(0.05, rel=0.05)


def test_very_low_restitution_at_the_default_step_is_refused(engine, tmp_path):
    # e = 0.05 at dt_fraction 0.2: the half-step dashpot would be far off (zeta*omega*dt = 0.83 for the
    # clipped law's damping ratio 1.95): the run must be refused with the cause and the fraction to use
    from test_engine_physics import impact_scene

    sc, tc, _ = impact_scene(tmp_path, 0.05, wall=False, no_tension=True)
    sc = sc.with_changes({"run.dt_fraction": 0.2, "run.output_interval": tc / 10})
    res = run(engine, sc, tmp_path / "out")
    assert_unstable_with_cause(res)
    assert "time step too coarse for the dashpot" in res.info["message"]
    assert "try run.dt_fraction" in res.info["message"]


def test_very_low_restitution_just_inside_the_dashpot_bound(engine, tmp_path):
    # at the largest accepted step (zeta*omega*dt just under 0.25) the run goes ahead; its restitution is
    # off by the half-step lag (about -1.3*zeta*omega*dt) but within the ~35 % the bound stands for
    from test_engine_physics import impact_scene, measured

    sc, tc, _ = impact_scene(tmp_path, 0.05, wall=False, no_tension=True)
    sc = sc.with_changes({"run.dt_fraction": 0.06, "run.output_interval": tc / 10})
    assert physics.step_problem(sc, 0.001) is None
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    e_meas, _ = measured(res, wall=False)
    assert e_meas == pytest.approx(0.05, rel=0.35)


def test_frames_guard_names_a_crossing_but_not_a_grain_going_round_a_wall_end(tmp_path):
    # external engines are checked on their frames: straight through a face is tunnelling, round the
    # free end of a wall is not (grains roll off the end of a floor)
    from toolkit import guards, results
    from toolkit.packing import Particles

    sc = write_scene(tmp_path, """
    [scene]
    name = "frames"
    gravity = [0.0, 0.0]
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    [[wall]]
    id = "floor"
    points = [[0.0, 0.0], [0.1, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.2, -0.2], [0.2, 0.2]]
    """, [(0.05, 0.002, 0.001)])

    def frames(folder, path):
        fw = results.FrameWriter(folder)
        for k, (x, y) in enumerate(path):
            fw.write(0.01 * k, Particles.at_rest([x], [y], [0.001]), [0])
        fileio.write_json(folder / "result.json", {"status": "ok"})
        return folder

    through = frames(tmp_path / "through", [(0.05, 0.002), (0.05, -0.002)])
    assert "tunnelling" in guards.check_frames(sc, through)
    round_end = frames(tmp_path / "round", [(0.0985, 0.0011), (0.104, -0.003)])  # chord cuts the floor
    assert guards.check_frames(sc, round_end) is None


# ----------------------------------------------------------------------------------------------
# what happens between frames and between checks: grains through a floor, leaks, vanished grains

FLOOR = """
[scene]
name = "floor"
gravity = [0.0, -9.81]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
friction = 0.3
restitution = {e!r}
damping = "{damping}"
[[wall]]
id = "floor"
points = [[-0.03, 0.0], [0.03, 0.0]]
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.04, {bottom!r}], [0.04, {top!r}]]
[run]
duration = {duration!r}
stop_when_kinetic_below = {stop!r}
dt_fraction = {dtf!r}
output_interval = {oi!r}
"""


def floor_toml(e=0.5, damping="viscous", bottom=-0.01, top=0.03, duration=1e-4, stop=0.0, dtf=0.2, oi=None):
    return FLOOR.format(e=e, damping=damping, bottom=bottom, top=top, duration=duration, stop=stop, dtf=dtf,
                        oi=duration if oi is None else oi)


def assert_tunnelled_through(res, wall):
    assert_unstable_with_cause(res)
    assert "tunnelling" in res.info["message"] and f"wall '{wall}'" in res.info["message"], res.info["message"]


FAST = {  # (speed m/s, height above the floor m, domain bottom m): dt is 1.0e-5 s here
    "500 m/s, lands below the floor": (500.0, 0.003, -0.01),
    "2000 m/s, jumps every wall-grid cell of the floor": (2000.0, 0.01, -0.05),
    "2000 m/s, out of the domain in one step": (2000.0, 0.01, -0.005),
    "5000 m/s, 5 cm in one step": (5000.0, 0.01, -0.005),
}


@pytest.mark.parametrize("case", list(FAST))
def test_a_fast_grain_through_a_floor_is_a_tunnelling_naming_the_floor(engine, tmp_path, case):
    # a step longer than the contact zone carries the grain past the floor without a contact force:
    # whether it lands below the floor or out of the domain, it went through the wall, never "lost"
    speed, height, bottom = FAST[case]
    sc = write_scene(tmp_path, floor_toml(bottom=bottom), [(0.0, height, 0.001, 0.0, -speed)])
    res = run(engine, sc, tmp_path / "out")
    assert_tunnelled_through(res, "floor")


def test_a_grain_that_tunnels_and_leaves_between_two_frames_and_checks_is_named(engine, tmp_path):
    # 2000 m/s from 0.3 m: through the floor at step ~15 and out of the domain the next step, long
    # before the next frame (0.01 s) and before any periodic check (the run is 40 steps): only what
    # follows each grain to where it left can tell
    dt = 1.0074145257835398e-05
    sc = write_scene(tmp_path, floor_toml(top=0.35, duration=40 * dt, oi=0.01), [(0.0, 0.3, 0.001, 0.0, -2000.0)])
    res = run(engine, sc, tmp_path / "out")
    assert_tunnelled_through(res, "floor")


def test_no_dashpot_at_dt_fraction_2_5_never_loses_grains_through_the_floor_silently(engine, tmp_path):
    # three rows of grains on a floor, no damping, 2.5 x the critical step: the contacts blow up and
    # throw grains through the floor. The run must stop unstable with a cause, and if any grain went
    # below the floor or left the domain, the cause is the floor (the former "ok, at rest" with most
    # grains fallen through it)
    rows = [(-0.024 + 0.002 * i + 0.001 * (j % 2), 0.001 + 0.00173 * j, 0.001) for j in range(3) for i in range(24)]
    sc = write_scene(tmp_path, floor_toml(e=1.0, damping="none", duration=0.1, stop=1e-4, dtf=2.5, oi=0.02), rows)
    res = run(engine, sc, tmp_path / "out")
    assert_unstable_with_cause(res)
    below = any((results.read_frame(path)[0].y < 0).any() for _, path in res.frames)
    if below or res.info["lost"]:
        assert_tunnelled_through(res, "floor")


def test_walls_whose_ids_differ_only_in_punctuation_stay_two_walls(engine, tmp_path):
    # `x-floor` and `x_floor` have the same letters: each keeps its own mesh (LIGGGHTS) or boxes (YADE),
    # and each holds the grain dropped on it
    toml = floor_toml(duration=0.05, oi=0.01).replace(
        '[[wall]]\nid = "floor"\npoints = [[-0.03, 0.0], [0.03, 0.0]]',
        '[[wall]]\nid = "x-floor"\npoints = [[-0.03, 0.0], [-0.001, 0.0]]\n'
        '[[wall]]\nid = "x_floor"\npoints = [[0.001, 0.0], [0.03, 0.0]]')
    rows = [(-0.015, 0.002, 0.001), (0.015, 0.002, 0.001)]
    sc = write_scene(tmp_path, toml, rows)
    assert [w.id for w in sc.walls] == ["x-floor", "x_floor"]
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert res.info["lost"] == 0 and len(res.final) == 2
    assert np.allclose(res.final.y, 0.001, atol=0.0002)          # resting on its wall, one radius up


def test_liggghts_case_keeps_a_mesh_for_each_of_two_walls_that_differ_only_in_punctuation(tmp_path):
    # written without LIGGGHTS: two mesh files, two mesh fixes, both in the wall fix, names.json maps back
    import json

    toml = floor_toml().replace(
        '[[wall]]\nid = "floor"\npoints = [[-0.03, 0.0], [0.03, 0.0]]',
        '[[wall]]\nid = "x-floor"\npoints = [[-0.03, 0.0], [-0.001, 0.0]]\n'
        '[[wall]]\nid = "x_floor"\npoints = [[0.001, 0.0], [0.03, 0.0]]')
    sc = write_scene(tmp_path, toml, [(-0.015, 0.002, 0.001)])
    deck = engines.get("liggghts").write(sc, packing.initial(sc), tmp_path / "case", 1)
    names = json.loads((tmp_path / "case" / "names.json").read_text())["walls"]
    assert sorted(names.values()) == ["x-floor", "x_floor"] and len(set(names)) == 2
    text = deck.read_text()
    for ident in names:
        assert (tmp_path / "case" / "meshes" / f"{ident}.stl").is_file()
        assert f"fix              mesh_{ident} all mesh/surface file meshes/{ident}.stl" in text
    wall_fix = next(ln for ln in text.splitlines() if ln.startswith("fix              walls "))
    assert "n_meshes 2" in wall_fix and all(f"mesh_{ident}" in wall_fix for ident in names)


@pytest.mark.nojit
def test_reference_kernels_see_a_step_that_jumps_every_wall_grid_cell_of_the_floor(tmp_path):
    # the kernels' own check (also as plain Python, `make test-nojit`): a 20 mm step starts and ends
    # in cells that do not list the floor; the path test still finds it
    from toolkit.dem.solver import Simulation, Unstable

    sc = write_scene(tmp_path, floor_toml(bottom=-0.05), [(0.0, 0.01, 0.001, 0.0, -2000.0)])
    sim = Simulation(sc, packing.initial(sc))
    with pytest.raises(Unstable, match="tunnelling.*wall 'floor' segment 0"):
        sim.step(3)
    assert sim.steps == 1


GUARD_FLOOR = """
[scene]
name = "frames"
gravity = [0.0, -9.81]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
[[wall]]
id = "floor"
points = [[0.0, 0.0], [0.1, 0.0]]
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.01, -0.01], [0.11, 0.05]]
"""


def guarded(tmp_path, frames, kinetic=None):
    """check_frames on synthetic frames: [(t, [(id, x, y, vx, vy), ...]), ...] of 1 mm grains."""
    from toolkit import guards

    sc = write_scene(tmp_path, GUARD_FLOOR, [(0.05, 0.001, 0.001)])
    fw = results.FrameWriter(tmp_path / "run")
    for t, rows in frames:
        rows = np.asarray(rows, float).reshape(-1, 5)
        p = Particles(rows[:, 1], rows[:, 2], np.full(len(rows), 0.001), rows[:, 3], rows[:, 4], np.zeros(len(rows)))
        fw.write(t, p, rows[:, 0].astype(int))
    return guards.check_frames(sc, tmp_path / "run", kinetic)


def test_frames_guard_names_a_grain_that_vanished_flying_through_a_wall(tmp_path):
    # last seen 2 mm above the floor at 500 m/s straight at it (an impact far past half a radius), gone
    # one frame later: it went through the floor, not round it
    why = guarded(tmp_path, [(0.0, [(0, 0.05, 0.003, 0.0, -500.0), (1, 0.02, 0.001, 0.0, 0.0)]),
                             (1e-4, [(1, 0.02, 0.001, 0.0, 0.0)])])
    assert why is not None and "vanished" in why and "wall 'floor'" in why and "tunnelling" in why


@pytest.mark.parametrize("vx, vy", [(0.0, -1.0), (0.0, 500.0), (500.0, 0.0)])
def test_frames_guard_lets_a_grain_vanish_that_could_have_left_another_way(tmp_path, vx, vy):
    # 1 m/s down: it would bounce (30 % of the overlap bound's speed) and may leave elsewhere; 500 m/s up or
    # along the floor: its path never meets the floor
    why = guarded(tmp_path, [(0.0, [(0, 0.05, 0.003, vx, vy), (1, 0.02, 0.001, 0.0, 0.0)]),
                             (0.01, [(1, 0.02, 0.001, 0.0, 0.0)])])
    assert why is None


def test_frames_guard_sees_energy_made_between_frames_by_grains_that_left(tmp_path):
    # two grains at rest; one has gone by the next frame, the other rests: the frames alone look fine,
    # but the kinetic-energy samples in between show 100 x all the energy there was
    frames = [(0.0, [(0, 0.02, 0.001, 0.0, 0.0), (1, 0.06, 0.001, 0.0, 0.0)]), (0.02, [(1, 0.06, 0.001, 0.0, 0.0)])]
    assert guarded(tmp_path / "a", frames) is None
    m = float(_mass(0.001))
    available = 2 * m * 9.81 * 0.011                    # both down to the domain's floor
    why = guarded(tmp_path / "b", frames, {"t": [0.005, 0.01], "kinetic": [0.0, 100 * available]})
    assert why is not None and "energy grew" in why and "between frames" in why


def test_frames_guard_takes_the_energy_of_grains_that_left_off_the_reference(tmp_path):
    # a blow-up that throws one grain out and speeds the other up: the grain that left takes only
    # what it had when last seen (nothing), so the other's new kinetic energy is energy made
    why = guarded(tmp_path, [(0.0, [(0, 0.02, 0.001, 0.0, 0.0), (1, 0.06, 0.001, 0.0, 0.0)]),
                             (0.02, [(1, 0.06, 0.01, 3.0, 0.0)])])
    assert why is not None and "energy grew" in why


@pytest.mark.nojit
def test_two_grains_at_one_point_stop_as_an_overlap_not_a_division_by_zero(tmp_path):
    # d = 0 between two grains: the overlap (r_i + r_j over the smaller radius, 2) stops the step
    # before the normal's 1/d is taken -- also as plain Python, where 1/0 would raise
    from toolkit.dem.solver import Simulation, Unstable

    sc = write_scene(tmp_path, floor_toml(), [(0.0, 0.01, 0.001, 0.0, 0.0), (0.0, 0.01, 0.001, 0.0, 0.0)])
    sim = Simulation(sc, packing.initial(sc))
    with pytest.raises(Unstable, match="overlap"):
        sim.step(2)
