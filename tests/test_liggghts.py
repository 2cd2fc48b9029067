"""LIGGGHTS-specific checks (issue 5): the emitted case, the friction drop, a small column collapse
serial and under MPI against the reference DEM's seed-to-seed spread, no loss through mesh walls,
and the runner's failure reports. The analytic impact / bounce / incline checks are the shared ones
in test_engine_physics.py (fixture ``engine``)."""
from __future__ import annotations

import json
import math
import stat
from pathlib import Path

import numpy as np
import pytest

from conftest import TEMPLATES, run, small_column, small_column_run, trajectories, write_scene
from toolkit import engines, packing, physics, results
from toolkit import scene as scene_mod

lg = engines.get("liggghts")
WHY = lg.unavailable()
needs_liggghts = pytest.mark.skipif(WHY is not None, reason=f"LIGGGHTS not available: {WHY}")


def _files(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("template", sorted(p.parent.name for p in TEMPLATES.glob("*/scene.toml")))
def test_emitted_case_is_deterministic_and_complete(tmp_path, template):
    # writing needs no LIGGGHTS: same scene and grains -> the same bytes, twice
    sc = scene_mod.load(TEMPLATES / template / "scene.toml")
    grains = packing.generate(sc, sc.packing.seed)
    a = lg.write(sc, grains, tmp_path / "a", sc.packing.seed)
    lg.write(sc, grains, tmp_path / "b", sc.packing.seed)
    fa, fb = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert fa == fb
    assert a.name == "in.runout" and a.is_file()   # no scene string names a file either
    assert "data/particles.data" in fa and "README" in fa and (tmp_path / "a" / "post").is_dir()
    meshes = [k for k in fa if k.startswith("meshes/") and k.endswith(".stl")]
    assert len(meshes) == len(sc.slope) + len(sc.walls)
    assert fa[meshes[0]].startswith(b"solid")  # ASCII STL
    text = fa[a.name].decode()
    assert text.startswith("# LIGGGHTS")
    assert "pair_style       gran model hooke/stiffness tangential history" in text
    # per-particle density gives the scene's mass exactly (3D sphere: 4/3 pi r^3 rho)
    rows = _atoms(fa["data/particles.data"].decode())
    d, rho = rows[:, 2], rows[:, 3]
    m = 4.0 / 3.0 * math.pi * (d / 2) ** 3 * rho
    assert np.allclose(m, physics.mass(sc, grains.r), rtol=1e-14)
    names = json.loads(fa["names.json"])
    assert names["scene"] == sc.name and sorted(names["walls"].values()) == sorted(o.id for o in sc.slope + sc.walls)
    if sc.release.kind == "gate":
        gate = {v: k for k, v in names["walls"].items()}[sc.release.wall]
        assert f"unfix            mesh_{gate}" in text
    if sc.release.kind == "friction_drop":
        assert "data/properties-drop.in" in fa


def _atoms(data: str) -> np.ndarray:
    lines = data.splitlines()
    k = lines.index("Atoms") + 2
    end = lines.index("Velocities") - 1
    return np.array([[float(v) for v in ln.split()] for ln in lines[k:end]])


def test_radius_bins_keep_the_dashpot_within_one_percent(tmp_path):
    sc = small_column(tmp_path, 1)
    grains = packing.generate(sc, 1)
    from toolkit.engines.liggghts import case

    types = case.atom_types(sc, grains, __import__("toolkit.geometry", fromlist=["build"]).build(sc))
    err = case.dashpot_error(sc, types)
    print(f"\n{types.k} particle types for r in [{grains.r.min():.4g}, {grains.r.max():.4g}] m: "
          f"dashpot within {100 * err:.3f} %")
    assert err <= 0.01
    assert any("binned by radius" in d for d in lg.differences(sc, grains))


@needs_liggghts
def test_friction_drop_takes_effect(tmp_path):
    # a grain rolls (mu = 0.9) down a 20-degree mesh segment; at t = 0.02 s the wall friction drops to
    # 0.02 and it must slide from then on: a = g (sin - mu cos), not the rolling g sin / 1.4
    th, R, RHO, KN = math.radians(20.0), 0.001, 2650.0, 1.0e4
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
    res = run("liggghts", sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    t, tr = trajectories(res)
    s = tr["x"][:, 0] * math.cos(th) - tr["y"][:, 0] * math.sin(th)
    early, late = t <= 0.02 + 1e-9, t >= 0.03
    a_roll = 2 * np.polyfit(t[early], s[early], 2)[0]
    a_slide = 2 * np.polyfit(t[late], s[late], 2)[0]
    print(f"\nbefore the drop a = {a_roll:.5g} (rolling {9.81 * math.sin(th) / 1.4:.5g}); "
          f"after a = {a_slide:.5g} (sliding {9.81 * (math.sin(th) - 0.02 * math.cos(th)):.5g}) m/s^2")
    assert a_roll == pytest.approx(9.81 * math.sin(th) / 1.4, rel=0.02)
    assert a_slide == pytest.approx(9.81 * (math.sin(th) - 0.02 * math.cos(th)), rel=0.01)


def _deposit(info):
    return info["runout"]["front_x_deposit"]


@needs_liggghts
@pytest.mark.study
def test_small_column_serial_mpi_and_reference_spread(tmp_path, column_reference):
    """About 300 grains collapse to rest in LIGGGHTS serially and with np = 2 (read back from the common
    layout); compared with the reference DEM over the same three packings.

    Tolerances, stated honestly: the collapse is chaotic, so two codes (or two MPI decompositions, or
    two restart cadences) do not follow the same grain paths; they must agree in distribution, judged
    by means over the three packings, never by one run against another: (1) serial vs np = 2 and (2)
    LIGGGHTS vs reference, each: the mean deposit fronts differ by less than three standard errors of
    the difference (Welch, from both sides' seed-to-seed spreads), and by less than 15 %."""
    seeds = (1, 2, 3)
    ref, lig = {}, {}
    for s in seeds:
        ref[s] = results.read(column_reference[s]).info
        lig[s] = results.read(small_column_run("liggghts", s)[1]).info    # seed 1's is the rest rule's too
        assert lig[s]["status"] == "ok", lig[s]["message"]
        assert lig[s]["message"].startswith("at rest"), lig[s]["message"]
    np2 = {}
    for s in seeds:
        mpi = run("liggghts", small_column(tmp_path / f"seed-{s}", s), tmp_path / f"seed-{s}" / "lig-np2", np=2)
        assert mpi.status == "ok", mpi.info["message"]
        assert mpi.info["message"].startswith("at rest")
        assert len(mpi.final) + mpi.info["lost"] == mpi.info["n_particles"]
        assert len(mpi.frames) >= 5
        np2[s] = mpi.info

    r = np.array([_deposit(ref[s]) for s in seeds])
    g = np.array([_deposit(lig[s]) for s in seeds])
    m = np.array([_deposit(np2[s]) for s in seeds])
    print("\nseed  ref: deposit  p99    t_rest | liggghts: deposit  p99    t_rest  lost")
    for s in seeds:
        print(f"{s:>4}  {_deposit(ref[s]):.4f}  {ref[s]['runout']['front_x_p99']:.4f}  "
              f"{ref[s]['simulated_time']:.3f} | {_deposit(lig[s]):.4f}  {lig[s]['runout']['front_x_p99']:.4f}  "
              f"{lig[s]['simulated_time']:.3f}  {lig[s]['lost']}")
    for s in seeds:
        print(f"seed {s} np=2: deposit {_deposit(np2[s]):.4f}, p99 {np2[s]['runout']['front_x_p99']:.4f}, "
              f"t_rest {np2[s]['simulated_time']:.3f} s")

    def welch(a, b, what):
        se = math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
        print(f"{what}: means {a.mean():.4f} and {b.mean():.4f} (sd {a.std(ddof=1):.4f}, {b.std(ddof=1):.4f}); "
              f"difference {b.mean() - a.mean():+.4f} (3 SE = {3 * se:.4f})")
        assert abs(b.mean() - a.mean()) <= 3 * se, what
        assert abs(b.mean() - a.mean()) <= 0.15 * a.mean(), what

    welch(g, m, "liggghts serial vs np = 2")
    welch(r, g, "reference vs liggghts")


@needs_liggghts
@pytest.mark.study
def test_spline_slope_loses_no_particle_through_the_mesh(tmp_path, settled_templates):
    # the template's own settled packing (cached beside it; run settings are not part of its key)
    sc = scene_mod.load(TEMPLATES / "spline-slope" / "scene.toml").with_changes({"run.duration": 0.6})
    res = run("liggghts", sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert res.info["lost"] == 0
    assert len(res.final) == res.info["n_particles"]
    # every grain is still above the slope (none slipped through a mesh triangle)
    from toolkit.geometry import build

    curve = build(sc).polyline("slope")
    below = res.final.y - np.interp(res.final.x, curve[:, 0], curve[:, 1])
    print(f"\n{len(res.final)} grains, lowest centre {below.min() * 1e3:.3f} mm above the slope, "
          f"front {res.info['runout']['front_x']:.3f} m, "
          f"{res.info['particle_steps_per_second']:.3g} particle-steps/s")
    assert below.min() > 0.0


def _fake_liggghts(tmp_path, body: str) -> str:
    exe = tmp_path / "fake-liggghts"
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


@needs_liggghts
def test_a_case_writes_paraviews_frames_holding_the_grains_runout_reads():
    # a LIGGGHTS user opens the case's own frames in ParaView: post/frame_<step>.vtu, written by
    # LIGGGHTS' custom/vtk dump beside the text frames runout reads, are the same grains at the same steps
    import meshio

    _, run_dir = small_column_run("liggghts")
    post = run_dir / "case" / "post"
    vtu = sorted(post.glob("frame_*.vtu"), key=lambda p: int(p.stem.split("_")[1]))
    txt = sorted(post.glob("frame.*.txt"), key=lambda p: int(p.name.split(".")[1]))
    assert len(vtu) == len(txt) >= 3
    for v, t in ((vtu[0], txt[0]), (vtu[-1], txt[-1])):
        assert v.stem.split("_")[1] == t.name.split(".")[1]
        m = meshio.read(v)
        rows = np.loadtxt(t, skiprows=9)   # a LAMMPS dump: nine header lines, then id type radius x y ...
        rows = rows[np.argsort(rows[:, 0])]
        assert np.array_equal(m.point_data["id"], rows[:, 0].astype(int))
        assert np.allclose(m.points[:, 0], rows[:, 3], rtol=1e-5) and np.allclose(m.points[:, 1], rows[:, 4], rtol=1e-5)
        assert np.allclose(m.point_data["radius"], rows[:, 2], rtol=1e-5)


def test_runner_reports_liggghts_errors(tmp_path, monkeypatch):
    exe = _fake_liggghts(tmp_path, 'echo "LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0)"\n'
                                   'echo "ERROR: Unknown command: bogus (./src/input.cpp:250)"\nexit 1\n')
    monkeypatch.setenv("RUNOUT_LIGGGHTS", exe)
    assert lg.unavailable() is None
    info = engines.simulate("liggghts", _one_grain(tmp_path), tmp_path / "out", progress=False)
    assert info["status"] == "failed"
    assert "ERROR: Unknown command: bogus" in info["message"]


def test_runner_reports_nan_as_unstable(tmp_path, monkeypatch):
    exe = _fake_liggghts(tmp_path, 'echo "    Step    Atoms    ket   erot"\n'
                                   'echo "       0        1   0.0   0.0"\necho "     100        1   nan   nan"\n'
                                   'echo "runout: finished at step 100"\n')
    monkeypatch.setenv("RUNOUT_LIGGGHTS", exe)
    info = engines.simulate("liggghts", _one_grain(tmp_path), tmp_path / "out", progress=False)
    assert info["status"] == "unstable"
    assert "NaN" in info["message"] and "step 100" in info["message"]


def test_missing_binary_is_reported(tmp_path, monkeypatch):
    monkeypatch.setenv("RUNOUT_LIGGGHTS", str(tmp_path / "no-such-liggghts"))
    assert "not an executable" in lg.unavailable()


@needs_liggghts
def test_disk_bounce_has_disk_mass(tmp_path):
    # a disk scene runs in `dimension 2`: the per-particle density must give the disk's mass
    # pi r^2 t rho, which sets the contact time pi / omega_d against a mesh wall
    R, t_disk, e = 0.001, 0.002, 0.5
    m = math.pi * R**2 * t_disk * 2650.0
    tc = physics.contact_time(1.0e4, m, e)
    sc = write_scene(tmp_path, f"""
    [scene]
    name = "disk-bounce"
    gravity = [0.0, 0.0]
    shape = "disk"
    thickness = {t_disk}
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5000.0
    friction = 0.0
    restitution = {e}
    no_tension = false
    [[wall]]
    id = "floor"
    points = [[-0.01, 0.0], [0.01, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.02], [0.02, 0.02]]
    [run]
    duration = {tc * 3.0 + 3e-5!r}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.002
    output_interval = {tc / 50!r}
    """, [(0.0, R + 2e-6, R, 0.0, -0.1)])
    res = run("liggghts", sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert any("dimension 2" in d for d in res.info["differences"])
    t, tr = trajectories(res)
    e_meas = -tr["vy"][-1, 0] / tr["vy"][0, 0]
    gap = tr["y"][:, 0] - R
    k = np.flatnonzero(np.diff(np.sign(gap)) != 0)
    cross = [t[i] - gap[i] * (t[i + 1] - t[i]) / (gap[i + 1] - gap[i]) for i in k]
    print(f"\ndisk: e {e_meas:.5f}, contact {1e6 * (cross[-1] - cross[0]):.3f} us (analytic {1e6 * tc:.3f})")
    assert e_meas == pytest.approx(e, rel=0.01)
    assert cross[-1] - cross[0] == pytest.approx(tc, rel=0.02)
