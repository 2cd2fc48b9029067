"""The reference DEM: kernels against the NumPy oracle, energy, stability guards, walls, outputs."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from toolkit import packing
from toolkit.dem import layout as L
from toolkit.dem import oracle
from toolkit.dem.solver import Simulation, Unstable
from conftest import small_column, write_scene

BOX = """
[scene]
name = "box"
gravity = [0.0, {g}]
[material]
density = 2650.0
kn = {kn}
kt = {kt}
friction = {mu}
wall_friction = {mu}
restitution = {e}
damping = "{damping}"
rolling_friction = {mur}
no_tension = {no_tension}
{extra}
[[slope]]
id = "box"
kind = "polyline"
points = [[0.0, 0.0], [0.03, 0.0], [0.04, 0.006], [0.04, 0.03], [0.0, 0.03], [0.0, 0.0]]
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.01, -0.01], [0.05, 0.04]]
[run]
duration = 1.0
stop_when_kinetic_below = 0.0
dt_fraction = {dtf}
output_interval = 0.1
"""



def ref_run(scene, particles, out, sim=None):
    """One reference run of these particles into ``out`` (the engine's own loop and result writer)."""
    from toolkit.engines import ref
    from toolkit.engines.base import RunWriter

    return ref.run_simulation(scene, particles, RunWriter(out, scene, "ref", "test", 1), progress=False, sim=sim)


def box_scene(tmp_path, parts, g=0.0, kn=1e4, kt=5e3, mu=0.5, e=0.5, damping="viscous", mur=0.0,
              no_tension="true", dtf=0.2, extra=""):
    return write_scene(tmp_path, BOX.format(g=g, kn=kn, kt=kt, mu=mu, e=e, damping=damping, mur=mur,
                                            no_tension=no_tension, dtf=dtf, extra=extra), parts)


def random_box_particles(overlap=0.15, seed=3, speed=0.05, pitch=0.0024):
    """A crowded box: grains on a jittered grid, grown by up to ``overlap``, random velocities/spins."""
    rng = np.random.default_rng(seed)
    rows = []
    for a in range(int(0.037 / pitch)):
        for b in range(int(0.027 / pitch)):
            r = 0.001 + 0.0004 * rng.random()
            x = 0.0013 + a * pitch + rng.normal(0, 0.0002)
            y = 0.0013 + b * pitch + rng.normal(0, 0.0002)
            if y < 0.006 * (x - 0.03) / 0.01 + 0.0015:  # below the sloped corner of the box
                continue
            rows.append((x, y, r * (1 + overlap * rng.random()), *(speed * rng.normal(size=2)),
                         100 * rng.normal()))
    return rows


def listed_springs(sim):
    """The tangential springs of the pair and wall lists as dense matrices: pairs [min(i, j), max(i, j)]
    (a pair's spring does not depend on which particle owns it), walls [i, feature]; kernel indices."""
    n, g = sim.n, sim.geometry
    S, Sw = np.zeros((n, n)), np.zeros((n, g.n_segments + len(g.vert)))
    order = sim.iw[L.ORDER]
    for q in range(sim.iprm[L.I_NRANK]):
        i = order[q]
        for k in range(sim.pp_start[q], sim.pp_start[q + 1]):
            j = sim.pp_j[k]
            S[min(i, j), max(i, j)] = sim.pp_s[k]
        for k in range(sim.pw_start[q], sim.pw_start[q + 1]):
            Sw[i, sim.pw_f[k]] = sim.pw_s[k]
    return S, Sw


@pytest.mark.nojit
@pytest.mark.parametrize("no_tension,mur,threads,sort_every", [("true", 0.0, 1, 1), ("false", 0.3, 1, 0),
                                                               ("false", 0.3, 2, 1)])
def test_kernels_agree_with_numpy_oracle(tmp_path, no_tension, mur, threads, sort_every):
    # the fast path (serial or on threads, reordered or not) must compute exactly the model the plain
    # O(N^2) version states
    sc = box_scene(tmp_path, random_box_particles(), mur=mur, no_tension=no_tension)
    sim = Simulation(sc, packing.initial(sc), max_overlap=10.0, threads=threads, sort_every=sort_every)
    sim.evaluate_forces()  # lists built; give every listed contact some tangential history
    assert sim.iprm[L.I_NSTRIP] >= 4  # the strips of both colours take part
    rng = np.random.default_rng(5)
    sim.pp_s[: sim.pp_start[-1]] = rng.normal(0, 2e-6, sim.pp_start[-1])
    sim.pw_s[: sim.pw_start[-1]] = rng.normal(0, 2e-6, sim.pw_start[-1])
    S, Sw = listed_springs(sim)
    sim.evaluate_forces(rebuild=False)
    st, p, g = sim.state, sim.prm, sim.geometry
    args = (st[L.X], st[L.Y], st[L.VX], st[L.VY], st[L.W], st[L.R], st[L.INVM], st[L.INVI])
    law = (p[L.P_KN], p[L.P_KT], p[L.P_C0])
    fx, fy, tq, S1 = oracle.pair_forces(*args, S, *law, p[L.P_MU], p[L.P_MUR], no_tension == "true", p[L.P_DT])
    vsegs = [list(np.flatnonzero((g.seg_vert == v).any(axis=1))) for v in range(len(g.vert))]
    wx, wy, wt, Sw1 = oracle.wall_forces(*args, g.seg, sim.seg_mu, g.vert, sim.vert_mu, vsegs, g.seg_vert, Sw,
                                         *law, p[L.P_MUR], no_tension == "true", p[L.P_DT])
    scale = np.abs(fx + wx).max()
    assert scale > 0 and (S1 != 0).sum() > 50 and (Sw1 != 0).sum() > 5  # many real contacts
    np.testing.assert_allclose(st[L.FX], fx + wx, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(st[L.FY], fy + wy, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(st[L.TQ], tq + wt, rtol=1e-12, atol=1e-12 * np.abs(tq + wt).max())
    S2, Sw2 = listed_springs(sim)  # (a touching pair missing from the lists would show here too)
    np.testing.assert_allclose(S2, S1, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(Sw2, Sw1, rtol=1e-12, atol=1e-20)


def listed_rolling_springs(sim):
    """The epsd rolling springs as dense matrices like :func:`listed_springs`: pairs [a, b] with a < b
    (kernel indices) hold the torque on a (the kernels keep the torque on the grain of lower id)."""
    n, g = sim.n, sim.geometry
    M, Mw = np.zeros((n, n)), np.zeros((n, g.n_segments + len(g.vert)))
    order, ids = sim.iw[L.ORDER], sim.iw[L.ID]
    for q in range(sim.iprm[L.I_NRANK]):
        i = order[q]
        for k in range(sim.pp_start[q], sim.pp_start[q + 1]):
            j = sim.pp_j[k]
            on_low_id = sim.pp_m[k]
            a, b = min(i, j), max(i, j)
            M[a, b] = on_low_id if ids[a] < ids[b] else -on_low_id
        for k in range(sim.pw_start[q], sim.pw_start[q + 1]):
            Mw[i, sim.pw_f[k]] = sim.pw_m[k]
    return M, Mw


@pytest.mark.nojit
@pytest.mark.parametrize("threads,sort_every,etar", [(1, 0, 0.0), (2, 1, 0.3)])
def test_kernels_agree_with_numpy_oracle_on_the_rolling_spring(tmp_path, threads, sort_every, etar):
    # the epsd rolling law (spring, cap, dashpot below the cap) in the kernels is the one the oracle
    # states, whichever grain owns a pair after a reordering
    sc = box_scene(tmp_path, random_box_particles(), mur=0.3, no_tension="true",
                   extra=f'rolling_model = "epsd"\nrolling_stiffness = 1.5\nrolling_damping = {etar}')
    sim = Simulation(sc, packing.initial(sc), max_overlap=10.0, threads=threads, sort_every=sort_every)
    sim.evaluate_forces()
    rng = np.random.default_rng(6)
    npp, nw = sim.pp_start[-1], sim.pw_start[-1]
    sim.pp_s[:npp] = rng.normal(0, 2e-6, npp)
    sim.pw_s[:nw] = rng.normal(0, 2e-6, nw)
    # springs from well below their cap to well above it (then the cap and no dashpot)
    sim.pp_m[:npp] = rng.normal(0, 2e-4, npp)
    sim.pw_m[:nw] = rng.normal(0, 2e-4, nw)
    S, Sw = listed_springs(sim)
    M, Mw = listed_rolling_springs(sim)
    sim.evaluate_forces(rebuild=False)
    st, p, g = sim.state, sim.prm, sim.geometry
    args = (st[L.X], st[L.Y], st[L.VX], st[L.VY], st[L.W], st[L.R], st[L.INVM], st[L.INVI])
    law = (p[L.P_KN], p[L.P_KT], p[L.P_C0])
    fx, fy, tq, S1, M1 = oracle.pair_forces(*args, S, *law, p[L.P_MU], p[L.P_MUR], True, p[L.P_DT], roll=M,
                                            krf=1.5, etar=etar)
    vsegs = [list(np.flatnonzero((g.seg_vert == v).any(axis=1))) for v in range(len(g.vert))]
    wx, wy, wt, Sw1, Mw1 = oracle.wall_forces(*args, g.seg, sim.seg_mu, g.vert, sim.vert_mu, vsegs, g.seg_vert,
                                              Sw, *law, p[L.P_MUR], True, p[L.P_DT], roll=Mw, krf=1.5, etar=etar)
    a, b = np.nonzero(M1)
    assert len(a) > 50 and (Mw1 != 0).sum() > 5
    reff = st[L.R][a] * st[L.R][b] / (st[L.R][a] + st[L.R][b])
    elastic = M[a, b] - 1.5 * p[L.P_KT] * reff**2 * (st[L.W][a] - st[L.W][b]) * p[L.P_DT]
    capped = np.abs(M1[a, b]) < np.abs(elastic) * (1 - 1e-9)
    assert capped.sum() > 10 and (~capped).sum() > 10  # both regimes: below the cap and at it
    np.testing.assert_allclose(st[L.TQ], tq + wt, rtol=1e-12, atol=1e-12 * np.abs(tq + wt).max())
    np.testing.assert_allclose(st[L.FX], fx + wx, rtol=1e-12, atol=1e-12 * np.abs(fx + wx).max())
    M2, Mw2 = listed_rolling_springs(sim)
    np.testing.assert_allclose(M2, M1, rtol=1e-12, atol=1e-22)
    np.testing.assert_allclose(Mw2, Mw1, rtol=1e-12, atol=1e-22)


@pytest.mark.nojit
def test_nbs_finds_the_same_pairs_as_all_pairs(tmp_path):
    # Munjiza's cells must miss no pair within the cutoff, whatever the size range (rmax/rmin = 10)
    rng = np.random.default_rng(2)
    rows = [(0.04 * rng.random(), 0.03 * rng.random(), 0.0002 + 0.0018 * rng.random()) for _ in range(150)]
    sc = box_scene(tmp_path, rows)
    sim = Simulation(sc, packing.initial(sc), max_overlap=10.0)
    sim.evaluate_forces()
    order = sim.iw[L.ORDER]
    got = {tuple(sorted((int(order[q]), int(sim.pp_j[k])))) for q in range(sim.iprm[L.I_NRANK])
           for k in range(sim.pp_start[q], sim.pp_start[q + 1])}
    assert len(got) == sim.pp_start[-1]  # and each pair once
    st = sim.state
    skin = sim.prm[L.P_SKIN]
    want = set()
    for i in range(sim.n):
        for j in range(i + 1, sim.n):
            if math.hypot(st[L.X, i] - st[L.X, j], st[L.Y, i] - st[L.Y, j]) < st[L.R, i] + st[L.R, j] + skin:
                want.add((i, j))
    assert got == want


def test_energy_conserved_without_damping_or_friction(tmp_path):
    # a conservative system: leapfrog keeps the total energy up to O(dt^2) errors made where contacts
    # open and close mid-step (measured: 0.75 % at dt_fraction 0.1, 0.06 % at 0.05, 0.04 % at 0.025)
    sc = box_scene(tmp_path, random_box_particles(overlap=0.0, speed=0.3, pitch=0.0034), mu=0.0, e=1.0,
                   damping="none", dtf=0.05)
    sim = Simulation(sc, packing.initial(sc))
    energies = []
    for _ in range(100):
        sim.step(100)
        energies.append(sim.total_energy())
    e = np.asarray(energies)
    assert sim.steps == 10000
    assert sim.diag[L.D_REBUILDS] > 10  # the grains really moved and collided
    assert np.abs(e - e[0]).max() / e[0] < 1e-3


@pytest.mark.study   # ~30-40 s: make test-studies
def test_dt_fraction_02_is_stable_on_a_hard_packing(tmp_path):
    # 100x stiffer grains settled in a column: the same fraction of the (smaller) critical step holds
    sc = small_column(tmp_path).with_changes({"material.kn": 1e6, "material.kt": 5e5, "run.duration": 0.15})
    info = ref_run(sc, packing.initial(sc), tmp_path / 'out')
    assert info["status"] == "ok", info["message"]


def test_dt_fraction_25_is_caught_as_unstable_with_its_cause(tmp_path):
    # beyond the critical step the explicit scheme blows up: the run must say so, not return junk
    sc = small_column(tmp_path)
    parts = packing.initial(sc)
    hot = sc.with_changes({"run.dt_fraction": 2.5, "run.duration": 0.2})
    info = ref_run(hot, parts, tmp_path / 'out')
    assert info["status"] == "unstable"
    assert "try run.dt_fraction" in info["message"]
    assert any(w in info["message"] for w in ("energy grew", "overlap exceeded", "NaN", "tunnelling",
                                              "time step too coarse", "time step above"))
    assert not (tmp_path / "out" / "final.csv").exists()          # no deposit from a blown-up run
    saved = json.loads((tmp_path / "out" / "result.json").read_text())
    assert saved["status"] == "unstable"
    assert not list((tmp_path / "out").rglob("*.part"))           # nothing half-written left


THIN_WALL = """
[scene]
name = "thin-wall"
gravity = [0.0, 0.0]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
friction = 0.3
restitution = 0.8
[[wall]]
id = "thin"
points = [[0.0, -0.02], [0.0, 0.02]]
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.05, -0.05], [0.05, 0.05]]
[run]
duration = {duration}
stop_when_kinetic_below = 0.0
dt_fraction = 0.2
output_interval = 0.001
"""


def test_fast_particle_does_not_tunnel_through_a_thin_wall(tmp_path):
    # 5 m/s into a zero-thickness segment: the contact must catch it and send it back
    sc = write_scene(tmp_path, THIN_WALL.format(duration=0.004), [(-0.0015, 0.0, 0.001, 5.0, 0.0)])
    sim = Simulation(sc, packing.initial(sc))
    sim.step(int(0.004 / sim.dt))
    p, _ = sim.particles()
    assert p.x[0] < 0 and p.vx[0] < 0


def test_particle_jumping_a_wall_in_one_step_is_reported_as_tunnelling(tmp_path):
    # at 500 m/s a step is 5 mm, more than a diameter: the guard must name the crossing
    sc = write_scene(tmp_path, THIN_WALL.format(duration=0.0001), [(-0.0025, 0.0, 0.001, 500.0, 0.0)])
    sim = Simulation(sc, packing.initial(sc))
    with pytest.raises(Unstable, match="tunnelling.*wall 'thin'"):
        sim.step(20)


JOINT = """
[scene]
name = "joint"
gravity = [0.0, -9.81]
[material]
density = 2650.0
kn = 1.0e5
kt = 5.0e4
friction = 0.0
restitution = 1.0
damping = "none"
[[slope]]
id = "ground"
kind = "polyline"
points = {points}
[packing]
file = "particles.csv"
[domain]
bounds = [[-0.05, -0.1], [0.1, 0.05]]
[run]
duration = 1.0
stop_when_kinetic_below = 0.0
dt_fraction = 0.1
"""


def glide(tmp_path, points, start, v, seconds):
    """Energy (J) each step and the largest contact count of a grain gliding frictionless."""
    sc = write_scene(tmp_path, JOINT.format(points=points), [(*start, 0.001, v, 0.0)])
    sim = Simulation(sc, packing.initial(sc))
    energy, contacts, xs = [], [], []
    for _ in range(int(seconds / sim.dt)):
        sim.step(1)
        energy.append(sim.total_energy())
        contacts.append(int(sim.ncontact[0]))
        xs.append(sim.state[L.X, 0])
    return np.asarray(energy), np.asarray(contacts), np.asarray(xs)


def test_convex_joint_gives_no_extra_kick(tmp_path):
    # over a crest the grain pivots on the shared vertex: one contact, energy unchanged
    m = 4 / 3 * math.pi * 0.001**3 * 2650.0
    delta0 = m * 9.81 / 1e5
    e, c, x = glide(tmp_path, "[[-0.03, 0.0], [0.0, 0.0], [0.05, -0.0044]]", (-0.002, 0.001 - delta0), 0.04, 0.15)
    assert x[-1] > 0.002                       # it passed the crest
    assert c.max() == 1                        # face, then vertex, then face: never two at once
    assert np.abs(e - e[0]).max() < 1e-3 * (0.5 * m * 0.04**2)


def test_concave_kink_gives_no_snag(tmp_path):
    # into a valley the grain touches the two faces, never the vertex from the inside
    m = 4 / 3 * math.pi * 0.001**3 * 2650.0
    delta0 = m * 9.81 / 1e5
    e, c, x = glide(tmp_path, "[[-0.03, 0.0], [0.0, 0.0], [0.05, 0.0087]]", (-0.003, 0.001 - delta0), 0.04, 0.2)
    assert x.max() > 0.0002 and x[-1] < 0      # it climbed onto the ramp (v^2/2g up) and slid back
    assert c.max() == 2                        # both faces at the bottom of the valley, no vertex
    assert np.abs(e - e[0]).max() < 2e-2 * (0.5 * m * 0.04**2)


@pytest.mark.nojit
def test_a_short_run_writes_the_common_layout(tmp_path):
    # the layout every engine shares: result.json, final.csv and ParaView frames
    rows = [(0.01 + 0.0025 * k, 0.0012, 0.001) for k in range(4)]
    sc = box_scene(tmp_path, rows, g=-9.81)
    sc = sc.with_changes({"run.duration": 0.002, "run.output_interval": 0.001})
    info = ref_run(sc, packing.initial(sc), tmp_path / 'out')
    out = tmp_path / "out"
    assert info["status"] == "ok" and info["n_particles"] == 4
    for key in ("engine", "engine_version", "scene", "scene_sha256", "status", "message", "n_particles", "dt",
                "dt_crit", "steps", "simulated_time", "wall_seconds", "particle_steps_per_second", "runout",
                "lost", "energy"):
        assert key in json.loads((out / "result.json").read_text())
    assert (out / "final.csv").read_text().startswith("id,x,y,r,vx,vy,omega\n")
    assert (out / "frames.pvd").is_file() and len(list((out / "frames").glob("*.vtu"))) >= 3


def test_particles_leaving_the_domain_are_counted_as_lost(tmp_path):
    # a grain off the end of the slope is removed and reported, not an error
    rows = [(0.02, 0.02, 0.001, 0.0, 0.0), (0.045, 0.02, 0.001, 3.0, 0.0)]
    sc = box_scene(tmp_path, rows, g=-9.81).with_changes({"run.duration": 0.05})
    info = ref_run(sc, packing.initial(sc), tmp_path / 'out')
    assert info["status"] == "ok" and info["lost"] == 1


@pytest.mark.study   # ~30-40 s: make test-studies
def test_column_collapse_template_runs_to_rest_from_the_cli(tmp_path):
    # the main job: `runout new` then `runout run` ends at rest, well before run.duration
    subprocess.run([sys.executable, "-m", "toolkit", "new", "column-collapse", str(tmp_path / "c")], check=True)
    proc = subprocess.run([sys.executable, "-m", "toolkit", "run", str(tmp_path / "c" / "scene.toml"), "-o",
                           str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    info = json.loads((tmp_path / "out" / "result.json").read_text())
    assert info["status"] == "ok" and info["message"].startswith("at rest")
    assert info["simulated_time"] < 1.5
    assert 0.1 < info["runout"]["front_x_deposit"] < 0.4


def test_friction_drop_at_time_zero_acts_from_the_first_step(tmp_path):
    # `at = 0` (the default) means the mass starts on the lowered friction, as YADE and LIGGGHTS run it
    sc = write_scene(tmp_path, JOINT.format(points="[[-0.03, 0.0], [0.05, 0.0]]").replace(
        'damping = "none"', 'damping = "none"\nwall_friction = 0.9') + '\n[release]\nkind = "friction_drop"\n'
        'wall_friction = 0.2\n', [(0.0, 0.001, 0.001)])
    sc = sc.with_changes({"run.duration": 0.001})
    sim = Simulation(sc, packing.initial(sc))
    ref_run(sc, packing.initial(sc), tmp_path / "out", sim=sim)
    assert np.all(sim.seg_mu == 0.2) and np.all(sim.vert_mu == 0.2)


def test_a_run_where_every_grain_leaves_can_be_read_back(tmp_path):
    # the last frame then holds no particle: ParaView, metrics and the frame guards must still read it
    from toolkit import results

    rows = [(0.045, 0.02, 0.001, 3.0, 0.0)]
    sc = box_scene(tmp_path, rows, g=0.0).with_changes({"run.duration": 0.01, "run.output_interval": 0.001})
    info = ref_run(sc, packing.initial(sc), tmp_path / 'out')
    assert info["lost"] == 1 and info["message"] == "every particle left the domain"
    res = results.read(tmp_path / "out")
    p, ids = res.frame(len(res.frames) - 1)
    assert len(p) == 0 and len(ids) == 0


def test_settling_that_goes_unstable_is_a_named_scene_error(tmp_path):
    # grains far too soft for their weight overlap past half a radius while settling: say so, no traceback
    from toolkit.errors import SceneError

    sc = small_column(tmp_path).with_changes({"material.kn": 5.0, "material.kt": 2.5})
    with pytest.raises(SceneError, match="settling under gravity went unstable"):
        packing.initial(sc)
