"""LAMMPS-specific checks (issue 15): the emitted case (complete, deterministic, no scene string in the
deck, runs standalone), the Tsuji mapping and its refusal, masses, impacts equal to the reference to
four digits where the model is the same, the rolling stop against the reference and the analytic
distance, the friction drop, the exit count, the near groups, a small column collapse serial and under
MPI against the reference's seed-to-seed spread, and the runner's failure reports. The analytic impact
/ incline checks and the hard cases are the shared engine-parametrized bodies."""
from __future__ import annotations

import json
import math
import stat
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import TEMPLATES, run, small_column, small_column_run, trajectories, write_scene
from test_engine_physics import impact_scene, measured
import test_codegen_safety as safety
from toolkit import engines, packing, physics, results
from toolkit import scene as scene_mod
from toolkit.engines import codegen
from toolkit.engines.lammps import case, walls
from toolkit.geometry import build

lm = engines.get("lammps")
WHY = lm.unavailable()
needs_lammps = pytest.mark.skipif(WHY is not None, reason=f"LAMMPS not available: {WHY}")
R, RHO, KN = 0.001, 2650.0, 1.0e4


def _files(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _atoms(data: str) -> np.ndarray:
    lines = data.splitlines()
    k = lines.index("Atoms") + 2
    end = lines.index("Velocities") - 1
    return np.array([[float(v) for v in ln.split()] for ln in lines[k:end]])


# ----------------------------------------------------------------------------------------------
# the case (no LAMMPS needed)


@pytest.mark.parametrize("template", sorted(p.parent.name for p in TEMPLATES.glob("*/scene.toml")))
def test_emitted_case_is_deterministic_and_complete(tmp_path, template):
    # same scene and grains -> the same bytes; every segment a grain can reach is a wall fix
    sc = scene_mod.load(TEMPLATES / template / "scene.toml")
    grains = packing.generate(sc, sc.packing.seed)
    a = lm.write(sc, grains, tmp_path / "a", sc.packing.seed)
    lm.write(sc, grains, tmp_path / "b", sc.packing.seed)
    fa, fb = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert fa == fb
    assert a.name == "in.runout" and a.is_file()
    assert {"data/particles.data", "README", codegen.NAMES_FILE, "post/README"} <= set(fa)
    text = fa[a.name].decode()
    assert text.startswith("# LAMMPS")
    assert "pair_style       granular" in text and "damping tsuji" in text
    names = json.loads(fa[codegen.NAMES_FILE])
    assert names["scene"] == sc.name
    pl = case.plan(sc, grains)
    fixes = [ln for ln in text.splitlines() if ln.startswith("fix") and "wall/gran" in ln]
    assert len({ln.split()[1] for ln in fixes}) == len(pl.pieces) == len(names["segments"])
    assert len(pl.pieces) + len(pl.dropped) == build(sc).n_segments
    rows = _atoms(fa["data/particles.data"].decode())
    m = 4.0 / 3.0 * math.pi * (rows[:, 2] / 2) ** 3 * rows[:, 3]   # read_data's mass in 2D as in 3D
    assert np.allclose(m, physics.mass(sc, grains.r), rtol=1e-14)


def test_disk_mass_and_inertia_are_the_disk_s(tmp_path):
    # a disk of thickness t: mass pi r^2 t rho through the atom's density, inertia through nve/sphere disc
    sc = write_scene(tmp_path, """
    [scene]
    name = "disks"
    shape = "disk"
    thickness = 0.003
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    [[wall]]
    id = "floor"
    points = [[-0.01, 0.0], [0.01, 0.0]]
    [packing]
    file = "particles.csv"
    """, [(0.0, 0.002, 0.001), (0.004, 0.003, 0.0015)])
    grains = packing.initial(sc)
    deck = lm.write(sc, grains, tmp_path / "case", 0)
    rows = _atoms((tmp_path / "case" / "data" / "particles.data").read_text())
    m = 4.0 / 3.0 * math.pi * (rows[:, 2] / 2) ** 3 * rows[:, 3]
    assert np.allclose(m, math.pi * grains.r**2 * 0.003 * 2650.0, rtol=1e-14)
    text = deck.read_text()
    assert "fix              integrate all nve/sphere disc" in text   # I = 0.5 m r^2
    assert "variable         kin equal c_ket+1.25*c_erot" in text


@pytest.mark.parametrize("field", safety.FIELDS)
def test_no_scene_string_reaches_the_deck(field, tmp_path):
    # LAMMPS joins '&' lines before stripping comments and has `shell` and `python`: below the loader's
    # validation, every hostile string in every string field must leave the deck, the data file and the
    # README the same but for the derived [A-Za-z0-9_] ids; the names go to names.json only
    # (the packing file stays: the deck's header names the scene's sha256, which reads it)
    sc = write_scene(tmp_path, safety.SCENE, [(0.0, 0.0015, 0.001), (-0.004, 0.0015, 0.001)])
    parts = packing.Particles.at_rest([0.0, -0.004], [0.0015, 0.0015], [0.001, 0.001])

    def texts(s):
        scn = safety._with(sc, field, s)
        pl = case.plan(scn, parts)
        ids = dict(zip(build(scn).owners, pl.owner_ids))
        return [case.input_text(scn, pl, 1), case.data_text(scn, parts, pl, 1), case.readme_text()], ids, scn, pl

    ref, ref_ids, _, _ = texts("plain")
    want = safety._normal(ref, ref_ids)
    for s in safety.hostile_strings():
        if field != "scene.name" and s == "":
            continue
        got, ids, scn, pl = texts(s)
        assert all(codegen.is_deck_id(i) for i in ids.values())
        assert safety._normal(got, ids) == want, f"the deck changed with {s!r}"
        assert all(t.isascii() for t in got)
    names = json.loads(case.names_json(scn, pl, 1))
    assert names["scene"] == scn.name and set(names["walls"].values()) == set(build(scn).owners)


@needs_lammps
def test_lammps_reads_hostile_cases_without_running_them(tmp_path):
    # LAMMPS itself reads and runs each case (a few steps): nothing appears outside the case folder
    sc = write_scene(tmp_path / "scene", safety.SCENE, [(0.0, 0.0015, 0.001), (-0.004, 0.0015, 0.001)])
    parts = packing.Particles.at_rest([0.0, -0.004], [0.0015, 0.0015], [0.001, 0.001])
    for k, s in enumerate(safety.WORST):
        scratch = tmp_path / f"scratch{k}"
        deck = lm.write(safety._all_fields(sc, s, k), parts, scratch / "case", 1)
        argv = lm.command(lm.program.path(), deck, {})
        proc = subprocess.run(argv, cwd=deck.parent, capture_output=True, text=True, timeout=120,
                              stdin=subprocess.DEVNULL)
        assert proc.returncode == 0 and "runout: finished" in proc.stdout, (s, proc.stdout[-2000:])
        assert [p.name for p in scratch.iterdir()] == ["case"] and not list(scratch.rglob("pwned*")), s
        assert json.loads((deck.parent / codegen.NAMES_FILE).read_text())["scene"] == s


@pytest.mark.parametrize("e", [0.01, 0.05, 0.075, 0.1, 0.2, 0.5, 0.9, 0.999, 0.9999])
def test_tsuji_coefficient_gives_the_scene_s_dashpot(e):
    # pair granular's alpha(c) = 2 zeta: the dashpot 2 zeta sqrt(m_eff kn) for every contact; past
    # alpha(0) = 1.2728 (zeta 0.636) the coefficient is negative, where the polynomial keeps rising
    for z in (physics.zeta(e), physics.zeta_clipped(e)):
        c = case.tsuji_coefficient(z)
        assert case.tsuji_alpha(c) == pytest.approx(2 * z, rel=1e-12, abs=1e-14)
        assert (c < 0) == (2 * z > case.TSUJI[0])


@needs_lammps
@pytest.mark.parametrize("no_tension", [False, True])
def test_damping_beyond_tsuji_s_fit_equals_the_reference(tmp_path, no_tension):
    # e = 0.05: zeta 0.69 (textbook) or 1.6 (exact clipped) needs alpha > 1.2728, a negative coefficient;
    # LAMMPS evaluates the polynomial there as anywhere, so the impact is the reference's
    sc, _, _ = impact_scene(tmp_path, 0.05, wall=False, no_tension=no_tension)
    sc = sc.with_changes({"run.dt_fraction": 0.005})
    assert case.plan(sc, packing.initial(sc)).tsuji < 0
    e_ref, _ = measured(run("ref", sc, tmp_path / "ref"), wall=False)
    e_l, _ = measured(run("lammps", sc, tmp_path / "lammps"), wall=False)
    assert e_l == pytest.approx(e_ref, abs=1e-4)


def test_wall_pieces_fit_the_segments(tmp_path):
    # tilted segments become prisms whose centre line is the segment, axis-aligned ones flat blocks
    sc = scene_mod.load(TEMPLATES / "spline-slope" / "scene.toml")
    grains = packing.generate(sc, 1)
    geo = build(sc)
    pl = case.plan(sc, grains)
    for pc in pl.pieces:
        x0, y0, x1, y1 = geo.seg[pc.segment]
        v = [float(t) for t in pc.args.split() if t != "INF"]
        if pc.style == "prism":
            xlo, xhi, ylo, yhi, _, _, xy = v[:7]
            assert (ylo, yhi) == (min(y0, y1), max(y0, y1))
            lo_x = x0 if y0 < y1 else x1
            hi_x = x1 if y0 < y1 else x0
            assert (xlo + xhi) / 2 == pytest.approx(lo_x, abs=1e-15)
            assert (xlo + xhi) / 2 + xy == pytest.approx(hi_x, abs=1e-15)
            across = (xhi - xlo) * abs(y1 - y0) / math.hypot(x1 - x0, y1 - y0)
            assert across == pytest.approx(2 * walls.SLAB * float(grains.r.min()), rel=1e-6)
        elif pc.style == "block":
            assert v[0] == min(x0, x1) and v[1] == max(x0, x1) and v[2] == min(y0, y1) and v[3] == max(y0, y1)
    assert any("wall joints" in d for d in lm.differences(sc, grains))


# ----------------------------------------------------------------------------------------------
# physics against the reference


@needs_lammps
@pytest.mark.parametrize("wall", [False, True], ids=["pair", "wall"])
@pytest.mark.parametrize("no_tension", [False, True])
def test_head_on_impact_equals_the_reference_to_four_digits(tmp_path, wall, no_tension):
    # the same Hooke spring, per-contact dashpot, clip and velocity Verlet step: the same numbers
    sc, _, _ = impact_scene(tmp_path, 0.5, wall=wall, no_tension=no_tension)
    e_ref, t_ref = measured(run("ref", sc, tmp_path / "ref"), wall=wall)
    e_l, t_l = measured(run("lammps", sc, tmp_path / "lammps"), wall=wall)
    print(f"\n{'wall' if wall else 'pair'} no_tension={no_tension}: e {e_l:.7f} (ref {e_ref:.7f}), "
          f"contact {t_l * 1e6:.5f} us (ref {t_ref * 1e6:.5f} us)")
    assert e_l == pytest.approx(e_ref, abs=1e-4)
    assert t_l == pytest.approx(t_ref, rel=1e-4)


@needs_lammps
def test_a_floor_across_the_whole_domain_is_a_plane_wall_with_the_same_bounce(tmp_path):
    # no grain can reach the ends of a floor that crosses the domain: the cheap one-sided yplane wall is
    # exact there, and the bounce is the reference's
    sc, _, _ = impact_scene(tmp_path, 0.5, wall=True, no_tension=True)
    sc = sc.with_changes({"wall": [{"id": "floor", "points": [[-0.5, 0.0], [0.5, 0.0]]}]})
    pl = case.plan(sc, packing.initial(sc))
    assert [pc.style for pc in pl.pieces] == ["yplane"] and pl.pieces[0].args == "0.0 NULL"
    e_ref, t_ref = measured(run("ref", sc, tmp_path / "ref"), wall=True)
    e_l, t_l = measured(run("lammps", sc, tmp_path / "lammps"), wall=True)
    assert e_l == pytest.approx(e_ref, abs=1e-4) and t_l == pytest.approx(t_ref, rel=1e-4)


def oblique_scene(tmp_path, theta_deg, mu):
    """A sphere falling at 0.1 m/s onto a plate tilted by theta (a prism region), no gravity."""
    th = math.radians(theta_deg)
    L = 0.02
    pts = f"[[{-L * math.cos(th)!r}, {L * math.sin(th)!r}], [{L * math.cos(th)!r}, {-L * math.sin(th)!r}]]"
    tc = physics.contact_time(KN, 4 / 3 * math.pi * R**3 * RHO, 0.5)
    return write_scene(tmp_path, f"""
    [scene]
    name = "oblique"
    gravity = [0.0, 0.0]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = {mu}
    wall_friction = {mu}
    restitution = 0.5
    [[wall]]
    id = "plate"
    points = {pts}
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.03, -0.03], [0.03, 0.03]]
    [run]
    duration = {tc * 3 + 3e-5!r}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.002
    output_interval = {tc / 50!r}
    """, [(math.sin(th) * (R + 2e-6), math.cos(th) * (R + 2e-6), R, 0.0, -0.1)])


@needs_lammps
@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_oblique_impact_on_a_tilted_wall_matches_the_reference(tmp_path, mu):
    # frictionless: the same numbers (four digits); with friction the only difference is the declared
    # slip arm (r vs r - delta/2), of relative size delta/(2r) ~ 2e-3 at this impact's overlap
    sc = oblique_scene(tmp_path, 30.0, mu)
    out = {}
    for eng in ("ref", "lammps"):
        _, tr = trajectories(run(eng, sc, tmp_path / eng))
        out[eng] = np.array([tr["vx"][-1, 0], tr["vy"][-1, 0], tr["omega"][-1, 0] * R])
    print(f"\nmu = {mu}: ref (vx, vy, omega r) {out['ref']}, lammps {out['lammps']}")
    tol = 1e-4 if mu == 0 else 2e-3
    assert np.allclose(out["lammps"], out["ref"], rtol=0, atol=tol * 0.1)


def rolling_scene(tmp_path, shape, mur, v0=0.1):
    """A grain rolling without slip at v0 on a flat bed, with rolling resistance mu_r; the analytic stop
    distance of a constant torque mu_r r m g is v0^2 (1 + I/(m r^2)) / (2 mu_r g)."""
    f = 0.5 if shape == "disk" else 0.4
    m = math.pi * R**2 * 2 * R * RHO if shape == "disk" else 4 / 3 * math.pi * R**3 * RHO
    d0 = m * 9.81 / KN
    sc = write_scene(tmp_path, f"""
    [scene]
    name = "roll"
    gravity = [0.0, -9.81]
    shape = "{shape}"
    {'thickness = 0.002' if shape == 'disk' else ''}
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = 0.5
    wall_friction = 0.5
    rolling_friction = {mur}
    [[wall]]
    id = "bed"
    points = [[-0.05, 0.0], [0.3, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.06, -0.02], [0.32, 0.05]]
    [run]
    duration = {2.5 * v0 * (1 + f) / (mur * 9.81)!r}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.2
    output_interval = 0.002
    """, [(0.0, R - d0, R, v0, 0.0, -v0 / R)])
    return sc, v0**2 * (1 + f) / (2 * mur * 9.81)


@needs_lammps
@pytest.mark.parametrize("shape", ["sphere", "disk"])
def test_rolling_grain_stops_where_the_reference_s_does(tmp_path, shape):
    # rolling sds' slider is the reference's torque cap; its spring only adds an elastic roll of
    # mu_r |Fn| / k_roll (nanometres here): the stop distance agrees to 1e-3, and both with the analytic one
    sc, s_an = rolling_scene(tmp_path, shape, 0.05)
    stops = {}
    for eng in ("ref", "lammps"):
        res = run(eng, sc, tmp_path / eng)
        assert res.status == "ok", res.info["message"]
        t, tr = trajectories(res)
        stops[eng] = tr["x"][-1, 0]
        assert abs(tr["x"][-1, 0] - tr["x"][-5, 0]) < 1e-6        # at rest, not rocking
    print(f"\n{shape}: stop at {stops['lammps']:.6f} m (ref {stops['ref']:.6f}, analytic {s_an:.6f})")
    assert stops["ref"] == pytest.approx(s_an, rel=2e-3)
    assert stops["lammps"] == pytest.approx(stops["ref"], rel=1e-3)


@needs_lammps
def test_friction_drop_takes_effect(tmp_path):
    # a grain rolls (mu = 0.9) down a 20-degree segment (a prism); at t = 0.02 s the wall friction drops
    # to 0.02 (the wall fix is replaced) and it must slide from then on: a = g (sin - mu cos)
    th = math.radians(20.0)
    m = 4 / 3 * math.pi * R**3 * RHO
    d0 = m * 9.81 * math.cos(th) / KN
    sx, sy, nx, ny = 0.05 * math.cos(th), -0.05 * math.sin(th), math.sin(th), math.cos(th)
    sc = write_scene(tmp_path, f"""
    [scene]
    name = "drop"
    gravity = [0.0, -9.81]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = 0.9
    wall_friction = 0.9
    [[slope]]
    id = "incline"
    kind = "polyline"
    points = [[0.0, 0.0], [{0.2 * math.cos(th)!r}, {-0.2 * math.sin(th)!r}]]
    [packing]
    file = "particles.csv"
    [release]
    kind = "friction_drop"
    at = 0.02
    wall_friction = 0.02
    [domain]
    bounds = [[-0.05, -0.2], [0.25, 0.05]]
    [run]
    duration = 0.08
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.1
    output_interval = 0.004
    """, [(sx + nx * (R - d0), sy + ny * (R - d0), R)])
    res = run("lammps", sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    t, tr = trajectories(res)
    s = tr["x"][:, 0] * math.cos(th) - tr["y"][:, 0] * math.sin(th)
    early, late = t <= 0.02 + 1e-9, t >= 0.03
    a_roll = 2 * np.polyfit(t[early], s[early], 2)[0]
    a_slide = 2 * np.polyfit(t[late], s[late], 2)[0]
    assert a_roll == pytest.approx(9.81 * math.sin(th) / 1.4, rel=0.02)
    assert a_slide == pytest.approx(9.81 * (math.sin(th) - 0.02 * math.cos(th)), rel=0.01)


@needs_lammps
def test_a_grain_tunnelling_out_between_frames_is_caught(tmp_path):
    # 60 m/s down through a floor (a step longer than a radius), one frame at the start and one at the
    # end: the grain has left the domain before the second frame, but the exit count saw it below the floor
    sc = write_scene(tmp_path, """
    [scene]
    name = "tunnel"
    gravity = [0.0, 0.0]
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    restitution = 0.8
    [[wall]]
    id = "floor"
    points = [[-0.05, 0.0], [0.05, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.06, -0.05], [0.06, 0.05]]
    [run]
    duration = 0.002
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.2
    output_interval = 0.002
    """, [(0.0, 0.0011, 0.001, 0.0, -60.0)])
    res = run("lammps", sc, tmp_path / "out")
    assert res.status == "unstable", res.info["message"]
    assert "tunnelling" in res.info["message"] and "'floor'" in res.info["message"]


TWO_ROLLING = """units si
atom_style sphere
atom_modify map array ${sorting}
dimension 2
boundary f f p
newton off
comm_modify vel yes
read_data two.data
neighbor 0.0005 bin
neigh_modify delay 0 every 1 check yes
pair_style granular
pair_coeff * * hooke 1.0e4 0.5 damping tsuji tangential linear_history 5.0e3 0.0 0.0 rolling sds 5.0e3 0.0 1.0
fix integrate all nve/sphere
fix inplane all enforce2d
variable fx atom (3-2*id)*{fx!r}
variable fy atom (3-2*id)*{fy!r}
fix press all addforce v_fx v_fy 0.0
compute spin all property/atom omegaz
variable w1 equal c_spin[1]
timestep 1.0e-6
thermo_style custom step v_w1
thermo_modify format float %.17g
thermo 100
run 20000
"""


@needs_lammps
def test_lammps_reverses_a_rolling_spring_when_an_atom_sort_hands_the_contact_over(tmp_path):
    """Why the rolling case turns the atom sort off: two grains pressed together (no friction, a rolling
    spring only: the spin oscillates) drift up through LAMMPS' sort bins; once a re-sort puts them in the
    other order the contact is the other grain's, its rolling history negated, and the spin departs
    from the unsorted run by most of its swing. (If a LAMMPS release fixes this, this fails: the
    deck may sort again.)"""
    r, kn, delta, dy = 0.001, 1.0e4, 1.0e-7, 0.0006
    d = 2 * r - delta
    dx = -math.sqrt(d * d - dy * dy)
    (tmp_path / "two.data").write_text(
        "two grains\n\n2 atoms\n1 atom types\n\n-0.01 0.01 xlo xhi\n-0.01 0.2 ylo yhi\n-0.004 0.004 zlo zhi\n\n"
        f"Atoms\n\n1 1 {2 * r!r} 2650.0 0.0 0.002 0.0\n2 1 {2 * r!r} 2650.0 {dx!r} {0.002 + dy!r} 0.0\n\n"
        "Velocities\n\n1 0.0 0.05 0.0 0.0 0.0 10.0\n2 0.0 0.05 0.0 0.0 0.0 0.0\n")
    f = kn * delta          # the contact's own repulsion, pressed back: the pair stays in contact
    (tmp_path / "in.two").write_text(TWO_ROLLING.replace("{fx!r}", repr(f * dx / d)).replace("{fy!r}", repr(f * dy / d)))
    spins = {}
    for tag, sorting in (("sorted", "sort 1000 0.0"), ("unsorted", "sort 0 0.0")):
        out = subprocess.run([lm.program.path(), "-in", "in.two", "-var", "sorting", sorting, "-log", f"{tag}.log"],
                             cwd=tmp_path, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stdout[-2000:]
        rows = [w for w in (ln.split() for ln in out.stdout.splitlines())
                if len(w) == 2 and w[0].isdigit() and w[1][-1].isdigit()]     # thermo rows: step, spin
        spins[tag] = np.array([[float(v) for v in w] for w in rows])
    a, b = spins["sorted"], spins["unsorted"]
    assert a.shape == b.shape and a.shape[0] > 100
    assert np.ptp(b[:, 1]) > 9.0                                   # the rolling spring swings the spin
    assert np.abs(a[:, 1] - b[:, 1]).max() > 5.0


def test_a_rolling_case_turns_lammps_atom_sort_off(tmp_path):
    # the sort would reverse rolling springs (above); without rolling resistance LAMMPS keeps its default
    sc = small_column(tmp_path, 1)
    grains = packing.initial(sc)
    rolling = lm.write(sc, grains, tmp_path / "rolling", 1).read_text().splitlines()
    plain = lm.write(sc.with_changes({"material.rolling_friction": 0.0}), grains, tmp_path / "plain", 1).read_text()
    assert "atom_modify      map array sort 0 0.0" in rolling
    assert "atom_modify      map array" in plain.splitlines() and "sort 0" not in plain


@needs_lammps
def test_near_groups_change_no_number(tmp_path, monkeypatch):
    # testing only the grains near each wall region is an optimisation: the frames must be bit-identical
    sc = small_column(tmp_path, 1).with_changes({"run.duration": 0.15})
    a = run("lammps", sc, tmp_path / "near")
    monkeypatch.setattr(walls, "MAX_NEAR", 0)
    b = run("lammps", sc, tmp_path / "all")
    assert a.status == b.status == "ok"
    assert len(a.frames) == len(b.frames) > 2
    assert np.array_equal(a.final.x, b.final.x) and np.array_equal(a.final.vy, b.final.vy)


def _front(folder):
    """The runout front below which 90 % of the deposited mass lies (m): decided by the mass, not by
    the one grain that ends a continuous deposit (which flips between single realisations)."""
    from toolkit import compare, results

    return compare.run_metrics(results.read(folder)).scalars["front_q90"]


@needs_lammps
@pytest.mark.study
def test_small_column_serial_and_reference_spread(column_reference):
    """About 300 grains collapse to rest in LAMMPS; compared with the reference DEM over the same three
    packings on the mass front front_q90: means within three standard errors and 15 %."""
    seeds = (1, 2, 3)
    r, g = [], []
    for s in seeds:
        _, folder = small_column_run("lammps", s)          # seed 1's is the rest rule's too
        info = results.read(folder).info
        assert info["status"] == "ok" and info["at_rest"], info["message"]
        r.append(_front(column_reference[s]))
        g.append(_front(folder))
    r, g = np.array(r), np.array(g)
    se = math.sqrt(r.var(ddof=1) / len(r) + g.var(ddof=1) / len(g))
    print(f"\nref front_q90 {r}, lammps {g}; difference {g.mean() - r.mean():+.4f} (3 SE = {3 * se:.4f})")
    assert abs(g.mean() - r.mean()) <= 3 * se
    assert abs(g.mean() - r.mean()) <= 0.15 * r.mean()


def _one_check_interval(sc, grains):
    """The scene cut to one check interval (the steps between two `fix balance` looks and the first
    near-group refresh), and that number of steps."""
    pl = case.plan(sc, grains)
    return sc.with_changes({"run.duration": (pl.sample - 0.5) * pl.dt}), pl.sample


def _lamda_rounded(sc, grains):
    """The grains after LAMMPS' x -> lamda -> x round trip in the case's box (Domain::x2lamda and
    lamda2x, which Balance::shift applies to every atom at each rebalance): up to an ulp per coordinate."""
    (xlo, ylo), (xhi, yhi) = sc.domain.bounds

    def trip(v, lo, hi):
        prd = hi - lo
        return prd * ((1.0 / prd) * (np.asarray(v, float) - lo)) + lo

    return [(x, y, r, vx, vy, w) for x, y, r, vx, vy, w in zip(trip(grains.x, xlo, xhi), trip(grains.y, ylo, yhi),
                                                            grains.r, grains.vx, grains.vy, grains.omega)]


@needs_lammps
def test_np2_keeps_serial_positions_over_one_check_interval(tmp_path):
    """MPI changes the rounding, not the physics: the small column under -np 2 (fix balance on) is where
    the serial run is to 1e-9 m (a millionth of a radius) after one check interval (494 steps). A longer
    window is no test: the collapse multiplies a difference by about 1e4 per interval (1e-17 m at the
    start, 5e-5 m after 2000 steps), so whole runs are compared as ensembles (measured, 12 round-off
    realisations each, front_q90: serial 0.0696 +- 0.0024 m, -np 2 0.0698 +- 0.0019 m)."""
    sc = small_column(tmp_path, 1)
    short, n = _one_check_interval(sc, packing.initial(sc))
    serial = run("lammps", short, tmp_path / "serial")
    mpi = run("lammps", short, tmp_path / "np2", np=2)
    assert serial.status == mpi.status == "ok", mpi.info["message"]
    assert serial.info["steps"] == mpi.info["steps"] == n
    assert np.array_equal(serial.ids, mpi.ids)
    assert np.abs(mpi.final.x - serial.final.x).max() <= 1e-9
    assert np.abs(mpi.final.y - serial.final.y).max() <= 1e-9


@needs_lammps
def test_np2_differs_from_serial_only_by_fix_balance_s_coordinate_rounding(tmp_path):
    """What -np 2 changes: fix balance moves every atom through lamda coordinates (an ulp per coordinate);
    serial LAMMPS started from those rounded coordinates follows -np 2 to 1e-14 m over one check interval
    (measured 2e-16 m, the order of summation), while from the scene's own it is 1e-12 m away. (The
    round trip is redone here as Debian's build does it, without fused multiply-adds.)"""
    sc = small_column(tmp_path, 1)
    grains = packing.initial(sc)
    short, n = _one_check_interval(sc, grains)
    mpi = run("lammps", short, tmp_path / "np2", np=2)
    toml = (tmp_path / "scene.toml").read_text()
    packing_block = toml[toml.index("[packing]"):toml.index("[release]")]
    rounded_sc = write_scene(tmp_path / "rounded", toml.replace(packing_block, '[packing]\nfile = "particles.csv"\n'),
                             _lamda_rounded(sc, grains))
    rounded_short, _ = _one_check_interval(rounded_sc, grains)
    rounded = run("lammps", rounded_short, tmp_path / "serial-rounded")
    serial = run("lammps", short, tmp_path / "serial")
    assert rounded.info["steps"] == mpi.info["steps"] == n
    assert np.abs(mpi.final.x - rounded.final.x).max() <= 1e-14
    assert np.abs(mpi.final.y - rounded.final.y).max() <= 1e-14
    assert np.abs(mpi.final.x - serial.final.x).max() > 1e-14     # the rounding is what differs


@needs_lammps
def test_emitted_case_runs_standalone(tmp_path):
    # `lmp -in in.<id>` in the folder, as a user would: it runs to its end and leaves its final dump
    sc = small_column(tmp_path, 1).with_changes({"run.duration": 0.05})
    deck = engines.emit("lammps", sc, tmp_path / "case", progress=False)
    out = subprocess.run([lm.program.path(), "-in", deck.name], cwd=deck.parent, stdin=subprocess.DEVNULL,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:]
    assert "runout: finished" in out.stdout
    assert (deck.parent / "post" / "final.txt").is_file() and (deck.parent / "log.lammps").is_file()


# ----------------------------------------------------------------------------------------------
# the runner


def _fake(tmp_path, body: str) -> str:
    exe = tmp_path / "fake-lmp"
    exe.write_text("#!/bin/sh\n" + body)
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    return str(exe)


def _one_grain(tmp_path):
    return write_scene(tmp_path, """
    [scene]
    name = "one"
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    [[wall]]
    id = "floor"
    points = [[-0.01, 0.0], [0.01, 0.0]]
    [packing]
    file = "particles.csv"
    [run]
    duration = 0.01
    """, [(0.0, 0.002, 0.001)])


def test_runner_reports_lammps_errors(tmp_path, monkeypatch):
    exe = _fake(tmp_path, 'echo "Large-scale Atomic/Molecular Massively Parallel Simulator - 29 Sep 2021"\n'
                          'echo "ERROR: Unknown command: bogus (src/input.cpp:232)"\nexit 1\n')
    monkeypatch.setenv("RUNOUT_LAMMPS", exe)
    assert lm.unavailable() is None
    info = engines.simulate("lammps", _one_grain(tmp_path), tmp_path / "out", progress=False)
    assert info["status"] == "failed"
    assert "ERROR: Unknown command: bogus" in info["message"]


def test_runner_reports_nan_as_unstable(tmp_path, monkeypatch):
    exe = _fake(tmp_path, 'echo "   Step   Atoms   c_ket   c_erot"\n'
                          'echo "      0       1     0.0      0.0"\necho "    100       1     nan      nan"\n'
                          'echo "runout: finished at step 100"\n')
    monkeypatch.setenv("RUNOUT_LAMMPS", exe)
    info = engines.simulate("lammps", _one_grain(tmp_path), tmp_path / "out", progress=False)
    assert info["status"] == "unstable"
    assert "NaN" in info["message"] and "step 100" in info["message"]


def test_missing_binary_is_reported(tmp_path, monkeypatch):
    monkeypatch.setenv("RUNOUT_LAMMPS", str(tmp_path / "no-such-lmp"))
    assert "not an executable" in lm.unavailable()
    monkeypatch.delenv("RUNOUT_LAMMPS")
    monkeypatch.setenv("PATH", str(tmp_path))
    assert "apt-get install lammps" in lm.unavailable()


def test_a_case_written_before_its_frames_were_lammpstrj_is_read_by_its_text_frames(tmp_path):
    # LAMMPS' frames are post/frame.<step>.lammpstrj now; a case emitted and run by hand before that
    # holds post/frame.<step>.txt, and importing it must still find its frames
    lmp = engines.get("lammps")
    post = tmp_path / "post"
    post.mkdir()
    for s in (0, 100):
        (post / f"frame.{s}.txt").write_text("")
    assert [s for s, _ in lmp.frame_dumps(post)] == [0, 100]
    for s in (0, 50, 100):
        (post / f"frame.{s}.lammpstrj").write_text("")
    assert [p.suffix for _, p in lmp.frame_dumps(post)] == [".lammpstrj"] * 3
