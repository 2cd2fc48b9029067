"""One body per behaviour, run against every engine: the same scene must give the same physics.

Analytic references (shared/notes/references.md): linear spring-dashpot restitution and contact
time; Chung & Ooi's two-sphere impacts (identical spheres head-on, with spin, of different sizes: no
wall in the scene); rolling and sliding accelerations on an incline."""
from __future__ import annotations

import math

import numpy as np
import pytest

from toolkit import physics
from conftest import run, trajectories, write_scene

R = 0.001          # m
RHO = 2650.0       # kg/m^3
KN = 1.0e4         # N/m


def impact_scene(tmp_path, e, wall: bool, no_tension: bool, model: str = "exact"):
    """Two equal spheres closing at 0.2 m/s head-on in a scene with no wall, or one sphere hitting a
    floor at 0.1 m/s; no gravity, no friction. The dashpot reads the half-step velocity (central
    differences), an O(dt) lag that costs 2 % of e at dt_fraction 0.01 for e = 0.2: a fine step keeps
    it below 0.5 %."""
    m = 4 / 3 * math.pi * R**3 * RHO
    meff = m if wall else m / 2
    tc = physics.contact_time(KN, meff, e)
    if wall:
        parts = [(0.0, R + 2e-6, R, 0.0, -0.1)]
    else:
        parts = [(-R - 1e-6, 0.01, R, 0.1, 0.0), (R + 1e-6, 0.01, R, -0.1, 0.0)]
    floor = '[[wall]]\n    id = "floor"\n    points = [[-0.01, 0.0], [0.01, 0.0]]' if wall else ""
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
    restitution_model = "{model}"
    {floor}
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
def test_pair_impact_with_the_linear_restitution_model_and_the_clip(engine, tmp_path, e):
    # restitution_model = "linear" keeps the textbook zeta: clipping the pulling dashpot ends the
    # contact at zero force, so e rises to the clipped value (the default "exact" gives e itself)
    sc, tc, _ = impact_scene(tmp_path, e, wall=False, no_tension=True, model="linear")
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


# ----------------------------------------------------------------------------------------------
# two spheres, no wall (Chung & Ooi 2011, tests 1, 7 and 8)


def two_spheres(tmp_path, r1, r2, v, w1=0.0, w2=0.0, mu=0.3, e=0.5):
    """Spheres of radii r1 (left) and r2 closing head-on at v each (m/s), spinning w1, w2 (rad/s) about z;
    no gravity, no wall; dt_fraction 0.002."""
    m1, m2 = (4 / 3 * math.pi * r**3 * RHO for r in (r1, r2))
    meff = m1 * m2 / (m1 + m2)
    z = physics.zeta_clipped(e)
    tc = physics.impact_duration(KN, meff, z, True)
    gap = 2e-7
    parts = [(-r1 - gap / 2, 0.0, r1, v, 0.0, w1), (r2 + gap / 2, 0.0, r2, -v, 0.0, w2)]
    sc = write_scene(tmp_path, f"""
    [scene]
    name = "two-spheres"
    gravity = [0.0, 0.0]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = {mu}
    restitution = {e}
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.02], [0.02, 0.02]]
    [run]
    duration = {gap / (2 * v) + 1.5 * tc!r}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.002
    output_interval = {tc / 20!r}
    """, parts)
    return sc, (m1, m2), tc


def test_two_spheres_of_different_sizes(engine, tmp_path):
    # Chung & Ooi test 8: r and 2r head-on. Momentum is kept, the rebound is e and the contact lasts as
    # long as the clipped oscillator of m_eff = m1 m2 / (m1 + m2) says
    sc, (m1, m2), tc = two_spheres(tmp_path, R, 2 * R, 0.1, mu=0.0)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert not any("wall" in d for d in res.info["differences"])          # nothing wall-like was added
    t, tr = trajectories(res)
    p0 = m1 * tr["vx"][0, 0] + m2 * tr["vx"][0, 1]
    p1 = m1 * tr["vx"][-1, 0] + m2 * tr["vx"][-1, 1]
    assert p1 == pytest.approx(p0, abs=1e-4 * m1 * 0.1)     # to the frames' digits (LIGGGHTS dumps 6)
    e = (tr["vx"][-1, 1] - tr["vx"][-1, 0]) / (tr["vx"][0, 0] - tr["vx"][0, 1])
    assert e == pytest.approx(0.5, rel=0.005)
    # the force ends at tc (its zero); the overlap left then, 2 zeta e v_rel / omega_n, closes at the
    # rebound speed e v_rel: the surfaces part 2 zeta / omega_n later
    z, wn = physics.zeta_clipped(0.5), math.sqrt(KN * (m1 + m2) / (m1 * m2))
    t0, t1 = contact_window(t, tr["x"][:, 1] - tr["x"][:, 0] - 3 * R)
    assert t1 - t0 == pytest.approx(tc + 2 * z / wn, rel=0.01)


def test_two_spheres_spinning_the_same_way_slide_and_exchange_mu_times_the_normal_impulse(engine, tmp_path):
    # Chung & Ooi test 7: equal spheres, equal spins. Their surfaces slide past each other throughout
    # (slip 2 w r > 7 mu (1+e) v): the tangential impulse is mu J_n (rigid bodies), so each centre leaves
    # sideways at mu J_n / m and each spin drops by mu J_n r / I. The Cundall spring needs a few steps
    # to reach the cap as the contact opens, and the arm is r - delta/2: both a little less, never more
    v, w0, mu, e = 0.1, 300.0, 0.3, 0.5
    assert 2 * w0 * R > 1.5 * 7 * mu * (1 + e) * v
    sc, (m, _), tc = two_spheres(tmp_path, R, R, v, w0, w0, mu=mu, e=e)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    _, tr = trajectories(res)
    jn = m * (tr["vx"][0, 0] - tr["vx"][-1, 0])                            # on the left sphere
    assert jn == pytest.approx(m / 2 * (1 + e) * 2 * v, rel=0.005)
    assert tr["vy"][-1, 0] == pytest.approx(-tr["vy"][-1, 1], rel=1e-9)
    assert 0.97 * mu * jn / m <= abs(tr["vy"][-1, 0]) <= mu * jn / m
    dw = w0 - np.asarray(tr["omega"][-1])
    assert dw[0] == pytest.approx(dw[1], rel=1e-9)
    assert 0.97 * mu * jn * R / (0.4 * m * R * R) <= dw[0] <= mu * jn * R / (0.4 * m * R * R)


def test_two_spheres_spinning_opposite_ways_roll_on_each_other(engine, tmp_path):
    # equal and opposite spins: the surfaces move together at the contact, no friction acts, and the
    # spheres leave with their spins and no sideways speed
    sc, _, _ = two_spheres(tmp_path, R, R, 0.1, 300.0, -300.0, mu=0.3)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    _, tr = trajectories(res)
    assert np.allclose(tr["omega"][-1], [300.0, -300.0], rtol=1e-9)
    assert np.abs(tr["vy"][-1]).max() < 1e-9 * 0.1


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
