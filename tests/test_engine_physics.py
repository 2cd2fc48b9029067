"""One body per behaviour, run against every engine: the same scene must give the same physics.

Analytic references (shared/notes/references.md): linear spring-dashpot restitution and contact
time; rolling and sliding accelerations on an incline."""
from __future__ import annotations

import math

import numpy as np
import pytest

from toolkit import physics
from conftest import run, trajectories, write_scene

R = 0.001          # m
RHO = 2650.0       # kg/m^3
KN = 1.0e4         # N/m


def impact_scene(tmp_path, e, wall: bool, no_tension: bool):
    """Two equal spheres closing at 0.2 m/s head-on, or one sphere hitting a floor at 0.1 m/s;
    no gravity, no friction. The dashpot reads the half-step velocity (central differences), an
    O(dt) lag that costs 2 % of e at dt_fraction 0.01 for e = 0.2: a fine step keeps it below 0.5 %."""
    m = 4 / 3 * math.pi * R**3 * RHO
    meff = m if wall else m / 2
    tc = physics.contact_time(KN, meff, e)
    if wall:
        parts = [(0.0, R + 2e-6, R, 0.0, -0.1)]
    else:
        parts = [(-R - 1e-6, 0.01, R, 0.1, 0.0), (R + 1e-6, 0.01, R, -0.1, 0.0)]
    toml = f"""
    [scene]
    name = "impact"
    gravity = [0.0, 0.0]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = 0.0
    restitution = {e}
    no_tension = {str(no_tension).lower()}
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
    """
    return write_scene(tmp_path, toml, parts), tc, meff


def contact_window(t, gap):
    """Times (s) where the gap between surfaces crosses zero, interpolated between frames."""
    s = np.sign(gap)
    k = np.flatnonzero(np.diff(s) != 0)
    cross = [t[i] - gap[i] * (t[i + 1] - t[i]) / (gap[i + 1] - gap[i]) for i in k]
    return cross[0], cross[-1]


def measured(res, wall: bool):
    t, tr = trajectories(res)
    if wall:
        e = -tr["vy"][-1, 0] / tr["vy"][0, 0]
        gap = tr["y"][:, 0] - R
    else:
        e = (tr["vx"][-1, 1] - tr["vx"][-1, 0]) / (tr["vx"][0, 0] - tr["vx"][0, 1])
        gap = tr["x"][:, 1] - tr["x"][:, 0] - 2 * R
    t0, t1 = contact_window(t, gap)
    return e, t1 - t0


@pytest.mark.parametrize("e", [0.2, 0.5, 0.9])
def test_pair_impact_restitution_and_duration(engine, tmp_path, e):
    # a linear spring-dashpot that may pull gives exactly e and lasts pi/omega_d
    sc, tc, _ = impact_scene(tmp_path, e, wall=False, no_tension=False)
    e_meas, dur = measured(run(engine, sc, tmp_path / "out"), wall=False)
    assert e_meas == pytest.approx(e, rel=0.01)
    assert dur == pytest.approx(tc, rel=0.02)


@pytest.mark.parametrize("e", [0.2, 0.5, 0.9])
def test_pair_impact_with_no_tension_clip(engine, tmp_path, e):
    # clipping the pulling dashpot ends the contact at zero force: e rises to the clipped value
    sc, tc, _ = impact_scene(tmp_path, e, wall=False, no_tension=True)
    e_meas, _ = measured(run(engine, sc, tmp_path / "out"), wall=False)
    assert e_meas == pytest.approx(physics.restitution_clipped(e), rel=0.01)


@pytest.mark.parametrize("e", [0.2, 0.5, 0.9])
def test_bounce_on_wall_restitution(engine, tmp_path, e):
    # against a rigid wall the effective mass is the particle's own: same e, longer contact
    sc, tc, _ = impact_scene(tmp_path, e, wall=True, no_tension=False)
    e_meas, dur = measured(run(engine, sc, tmp_path / "out"), wall=True)
    assert e_meas == pytest.approx(e, rel=0.01)
    assert dur == pytest.approx(tc, rel=0.02)


@pytest.mark.parametrize("wall", [False, True], ids=["pair", "wall"])
def test_impact_matches_the_reference_dem(external_engine, tmp_path, wall):
    # the same scene and dt in both engines: restitution and contact time within 1 % of the reference's
    sc, tc, _ = impact_scene(tmp_path, 0.5, wall=wall, no_tension=True)
    e_ref, t_ref = measured(run("ref", sc, tmp_path / "ref"), wall=wall)
    e_x, t_x = measured(run(external_engine, sc, tmp_path / external_engine), wall=wall)
    print(f"\n{external_engine} {'wall' if wall else 'pair'}: e {e_x:.5f} (ref {e_ref:.5f}), "
          f"contact {t_x * 1e6:.3f} us (ref {t_ref * 1e6:.3f} us, linear dashpot {tc * 1e6:.3f} us)")
    assert e_x == pytest.approx(e_ref, rel=0.01)
    assert t_x == pytest.approx(t_ref, rel=0.01)


def incline_scene(tmp_path, shape, theta_deg, mu):
    """One grain resting (at its static overlap) on a straight segment inclined at theta."""
    th = math.radians(theta_deg)
    L = 0.2
    thickness = 2 * R
    m = math.pi * R**2 * thickness * RHO if shape == "disk" else 4 / 3 * math.pi * R**3 * RHO
    delta0 = m * 9.81 * math.cos(th) / KN
    # a point at 1/4 down the segment, lifted by r - delta0 along the normal
    sx, sy = 0.25 * L * math.cos(th), -0.25 * L * math.sin(th)
    nx, ny = math.sin(th), math.cos(th)
    parts = [(sx + nx * (R - delta0), sy + ny * (R - delta0), R)]
    toml = f"""
    [scene]
    name = "incline"
    gravity = [0.0, -9.81]
    shape = "{shape}"
    {f'thickness = {thickness}' if shape == 'disk' else ''}
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = {mu}
    wall_friction = {mu}
    restitution = 0.5
    [[slope]]
    id = "incline"
    kind = "polyline"
    points = [[0.0, 0.0], [{L * math.cos(th)!r}, {-L * math.sin(th)!r}]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.05, -0.2], [0.25, 0.05]]
    [run]
    duration = 0.08
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.1
    output_interval = 0.004
    """
    return write_scene(tmp_path, toml, parts), th


def along_slope_acceleration(res, th):
    t, tr = trajectories(res)
    s = tr["x"][:, 0] * math.cos(th) - tr["y"][:, 0] * math.sin(th)
    a2, _, _ = np.polyfit(t, s, 2)
    return 2 * a2


@pytest.mark.parametrize("shape", ["sphere", "disk"])
def test_sliding_on_incline(engine, tmp_path, shape):
    # tan(theta) > (1 + m r^2 / I) mu: the grain slides with a = g (sin theta - mu cos theta)
    sc, th = incline_scene(tmp_path, shape, 30.0, 0.05)
    assert math.tan(th) > (1 + 1 / physics.inertia_factor(sc)) * 0.05
    a = along_slope_acceleration(run(engine, sc, tmp_path / "out"), th)
    assert a == pytest.approx(9.81 * (math.sin(th) - 0.05 * math.cos(th)), rel=0.01)


@pytest.mark.parametrize("shape", ["sphere", "disk"])
def test_rolling_on_incline(engine, tmp_path, shape):
    # below the slip bound the grain rolls without slip: a = g sin(theta) / (1 + I / (m r^2))
    sc, th = incline_scene(tmp_path, shape, 20.0, 0.5)
    a = along_slope_acceleration(run(engine, sc, tmp_path / "out"), th)
    assert a == pytest.approx(9.81 * math.sin(th) / (1 + physics.inertia_factor(sc)), rel=0.01)
