"""Scene parameters mean what they say, in every engine.

* ``material.restitution`` is the head-on restitution a contact shows, no-tension clip included
  (``restitution_model = "exact"``); the textbook mapping stays as ``"linear"``.
* The Coulomb cap is mu*max(Fn, 0): no friction while the dashpot pulls, so the tangential impulse of
  an impact never exceeds mu times the normal one (LIGGGHTS caps at mu*|Fn|: a declared difference).
* Spline curves: ``runout check`` reports how far a cut curve leaves the band of its control points;
  ``kind = "pchip"`` never does.

Analytic references: the damped oscillator (Schwager & Poeschel 2007 for the clipped law), Chung &
Ooi 2011 (oblique impact of a sphere on a plane), rigid-body impulse bounds."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from toolkit import packing, physics
from toolkit.cli import check as check_cli
from toolkit.engines import lammps_family, yade
from toolkit.engines.liggghts import case as lcase
from toolkit.engines.liggghts.differences import differences as lg_differences
from toolkit.errors import SceneError
from toolkit.geometry import ParametricSpline, build, cut_by_tolerance, overshoot
from conftest import run, trajectories, write_scene

R = 0.001          # m
RHO = 2650.0       # kg/m^3
KN = 1.0e4         # N/m
M = 4 / 3 * math.pi * R**3 * RHO
E_VALUES = [0.1, 0.3, 0.5, 0.9]


# ----------------------------------------------------------------------------------------------
# the dashpot mapping, against the damped oscillator integrated numerically


def integrated_restitution(z, no_tension):
    """x'' = -(x + 2 z x'), x(0) = 0, x'(0) = 1, until the overlap (or, clipped, the force) is zero."""
    def rhs(t, u):
        f = u[0] + 2 * z * u[1]
        if no_tension:
            f = max(f, 0.0)
        return [u[1], -f]

    def ends(t, u):
        return (u[0] + 2 * z * u[1]) if no_tension else u[0]

    ends.terminal, ends.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 50.0), [0.0, 1.0], events=ends, rtol=1e-11, atol=1e-13, first_step=1e-6)
    t_end = sol.t_events[0]
    return (-sol.y_events[0][0][1], t_end[0]) if len(t_end) else (0.0, math.inf)


@pytest.mark.parametrize("z", [0.05, 0.3, 0.7071, 0.9, 1.0, 1.3, 4.0])
def test_clipped_restitution_is_the_damped_oscillators(z):
    # the closed form (three branches: under-, critically and overdamped) is the ODE's rebound
    e, t = integrated_restitution(z, no_tension=True)
    assert physics.restitution_of(z, True) == pytest.approx(e, rel=1e-7)
    assert physics.impact_duration(1.0, 1.0, z, True) == pytest.approx(t, rel=1e-7)


@pytest.mark.parametrize("z", [0.05, 0.3, 0.9])
def test_unclipped_restitution_is_the_textbook_one(z):
    # without the clip the contact ends when the overlap does: e = exp(-pi z / sqrt(1 - z^2))
    e, t = integrated_restitution(z, no_tension=False)
    assert physics.restitution_of(z, False) == pytest.approx(e, rel=1e-7)
    assert physics.impact_duration(1.0, 1.0, z, False) == pytest.approx(t, rel=1e-7)


@pytest.mark.parametrize("e", [0.01, 0.05, 0.1, math.exp(-2), 0.3, 0.5, 0.9, 0.999])
def test_exact_mapping_gives_the_requested_clipped_restitution(e):
    # the damping ratio every engine gets makes the clipped law rebound at exactly e
    z = physics.zeta_clipped(e)
    assert physics.restitution_of(z, True) == pytest.approx(e, rel=1e-10)
    assert z > physics.zeta(e)                     # the clip gives back speed: more damping is needed
    assert (z > 1.0) == (e < math.exp(-2))         # below e^-2 (critical damping) it is overdamped


def material(tmp_path, **kw):
    keys = "\n".join(f"{k} = {v}" for k, v in kw.items())
    return write_scene(tmp_path, f"""
    [scene]
    name = "m"
    gravity = [0.0, 0.0]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    {keys}
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.01, -0.01], [0.01, 0.01]]
    """, [(0.0, 0.0, R)])


def test_restitution_model_defaults_to_exact_and_linear_keeps_the_textbook_zeta(tmp_path):
    # "exact": the clip is accounted for; "linear": the textbook zeta, which rebounds faster when clipped
    exact = material(tmp_path / "a", restitution=0.5).material
    linear = material(tmp_path / "b", restitution=0.5, restitution_model='"linear"').material
    free = material(tmp_path / "c", restitution=0.5, no_tension="false").material
    assert exact.restitution_model == "exact"
    assert physics.damping_ratio(exact) == pytest.approx(physics.zeta_clipped(0.5))
    assert physics.restitution(exact) == pytest.approx(0.5)
    assert physics.damping_ratio(linear) == physics.zeta(0.5)
    assert physics.restitution(linear) == pytest.approx(physics.restitution_clipped(0.5)) and \
        physics.restitution(linear) > 0.55
    assert physics.damping_ratio(free) == physics.zeta(0.5)   # unclipped, the textbook mapping is exact


def test_unknown_restitution_model_is_a_named_error(tmp_path):
    with pytest.raises(SceneError, match=r'material.restitution_model.*did you mean "linear"'):
        material(tmp_path, restitution=0.5, restitution_model='"lineer"')


def test_engine_writers_are_given_the_exact_dashpot(tmp_path):
    # YADE's ZETA and LIGGGHTS' gamman tables are the one damping ratio, mapped exactly
    sc = material(tmp_path, restitution=0.3)
    z = physics.zeta_clipped(0.3)
    parts = packing.initial(sc)
    block = yade.parameters(sc, parts, 0)
    assert block["scene"]["ZETA"] == z
    assert "head-on restitution 0.3 with the no-tension clip" in block["about"]["ZETA"]
    types = lcase.atom_types(sc, parts, build(sc))
    gn = lcase.pair_tables(sc, types, build(sc))["gamman"]
    assert gn[0, 0] == pytest.approx(2 * z * math.sqrt(KN / (M / 2)), rel=1e-12)


# ----------------------------------------------------------------------------------------------
# head-on restitution in every engine (Chung & Ooi tests 1-3: two spheres, sphere on a plane)


def head_on(tmp_path, e, wall, gap=2e-6):
    """Two equal spheres closing at 0.2 m/s with no wall, or one sphere hitting a floor at 0.1 m/s,
    ``gap`` (m) apart; no gravity, no friction, the default no-tension clip; dt_fraction 0.002."""
    meff = M if wall else M / 2
    tc = physics.impact_duration(KN, meff, physics.zeta_clipped(e), True)
    parts = ([(0.0, R + gap, R, 0.0, -0.1)] if wall else
             [(-R - gap / 2, 0.0, R, 0.1, 0.0), (R + gap / 2, 0.0, R, -0.1, 0.0)])
    floor = '[[wall]]\nid = "floor"\npoints = [[-0.01, 0.0], [0.01, 0.0]]' if wall else ""
    return write_scene(tmp_path, f"""
    [scene]
    name = "head-on"
    gravity = [0.0, 0.0]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = 0.0
    restitution = {e}
{floor}
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.02], [0.02, 0.02]]
    [run]
    duration = {tc * 2.0 + 4e-5!r}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.002
    output_interval = {tc / 10!r}
    """, parts), tc


def rebound(res, wall):
    t, tr = trajectories(res)
    if wall:
        return -tr["vy"][-1, 0] / tr["vy"][0, 0]
    return (tr["vx"][-1, 1] - tr["vx"][-1, 0]) / (tr["vx"][0, 0] - tr["vx"][0, 1])


@pytest.mark.parametrize("wall", [False, True], ids=["two-spheres", "sphere-on-wall"])
@pytest.mark.parametrize("e", E_VALUES)
def test_head_on_restitution_is_the_requested_one(engine, tmp_path, e, wall):
    # restitution = e means a head-on impact rebounds at e, the no-tension clip included (the half-step
    # dashpot lag at dt_fraction 0.002 is at most 0.89 %, for e = 0.1 at the worst phase; this phase,
    # the same in every engine, is one of the others)
    sc, _ = head_on(tmp_path, e, wall)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    assert rebound(res, wall) == pytest.approx(e, rel=0.005)


@pytest.mark.study  # ~26 s: 12 phases x every restitution, each a run; the single-phase rebounds stay in the suite
@pytest.mark.parametrize("wall", [False, True], ids=["two-spheres", "sphere-on-wall"])
def test_half_step_dashpot_error_over_contact_phases(tmp_path, wall):
    # the README's statement: the half-step lag is a sawtooth in where within a step the contact starts,
    # between -1.7 and +1.5 zeta*omega*dt of the pair; averaged over the phases it stays within 0.5 % at
    # dt_fraction 0.002 for every e asked (the worst single phase: e = 0.1, -0.89 %)
    speed, n = (0.1 if wall else 0.2), 12
    for e in E_VALUES:
        errs = []
        for k in range(n):
            sc, _ = head_on(tmp_path / f"{e}-{k}", e, wall)
            dt, _ = physics.time_step(sc, R)
            sc, _ = head_on(tmp_path / f"{e}-{k}", e, wall, gap=1e-6 + speed * dt * k / n)
            errs.append(rebound(run("ref", sc, tmp_path / f"{e}-{k}" / "out"), wall) / e - 1)
        lag = physics.damping_ratio(sc.material) * math.sqrt(KN / (M if wall else M / 2)) * dt
        print(f"\ne = {e}: {100 * min(errs):+.3f} .. {100 * max(errs):+.3f} %, mean {100 * np.mean(errs):+.3f} %"
              f" (zeta*omega*dt = {lag:.4g})")
        assert abs(np.mean(errs)) < 0.005
        assert -1.8 * lag <= min(errs) and max(errs) <= 1.6 * lag


# ----------------------------------------------------------------------------------------------
# the Coulomb cap: oblique impact of a sphere on a plane (Chung & Ooi test 4)

ANGLES = [10.0, 30.0, 50.0, 70.0, 85.0]   # degrees from the wall's normal
MU = 0.3
E_OBLIQUE = 0.5
SPEED = 0.1                                # m/s


def oblique(tmp_path, theta, no_tension):
    """A sphere hitting a floor at SPEED, theta from the normal; mu = 0.3, e = 0.5, no gravity."""
    th = math.radians(theta)
    z = physics.zeta_clipped(E_OBLIQUE) if no_tension else physics.zeta(E_OBLIQUE)
    tc = physics.impact_duration(KN, M, z, no_tension)
    gap = 2e-7
    return write_scene(tmp_path, f"""
    [scene]
    name = "oblique"
    gravity = [0.0, 0.0]
    [material]
    density = {RHO}
    kn = {KN}
    kt = 5000.0
    friction = {MU}
    restitution = {E_OBLIQUE}
    no_tension = {str(no_tension).lower()}
    [[wall]]
    id = "floor"
    points = [[-0.02, 0.0], [0.02, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.03, -0.01], [0.03, 0.01]]
    [run]
    duration = {gap / (SPEED * math.cos(th)) + 1.3 * tc!r}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.002
    output_interval = {tc / 10!r}
    """, [(0.0, R + gap, R, SPEED * math.sin(th), -SPEED * math.cos(th))])


_SWEEP = {}


def sweep(engine, tmp_path_factory, no_tension):
    """(theta, impulse ratio, rebound spin omega' (rad/s), bound on omega', result info) of each angle,
    run once per engine and clip setting.

    The impulse ratio is |J_t| over the *repulsive* normal impulse, the integral of max(Fn, 0) that
    Coulomb's law caps friction by: the net normal impulse m*dvn plus the dashpot's pull, which is
    known in closed form (physics.pull_impulse; 0 with the clip) since the normal motion on a flat
    wall does not feel the tangential force."""
    key = (engine, no_tension)
    if key not in _SWEEP:
        pull = 0.0 if no_tension else physics.pull_impulse(physics.zeta(E_OBLIQUE))
        rows = []
        for theta in ANGLES:
            folder = tmp_path_factory.mktemp(f"oblique-{engine}-{no_tension}-{theta:g}")
            res = run(engine, oblique(folder, theta, no_tension), folder / "out")
            assert res.status == "ok", res.info["message"]
            _, tr = trajectories(res)
            vn0 = -tr["vy"][0, 0]
            repulsive = tr["vy"][-1, 0] + vn0 + pull * vn0          # per unit mass (m/s)
            jt = tr["vx"][-1, 0] - tr["vx"][0, 0]
            spin_bound = MU * repulsive * R / (physics.inertia_factor(res_scene(folder)) * R * R)
            rows.append((theta, abs(jt) / repulsive, float(tr["omega"][-1, 0]), spin_bound, res.info))
        _SWEEP[key] = rows
    return _SWEEP[key]


def res_scene(folder):
    from toolkit import scene as scene_mod

    return scene_mod.load(folder / "scene.toml")


@pytest.mark.study_in("yade")     # YADE's exact law, a Python callback per step: 30 s for the two sweeps
@pytest.mark.parametrize("no_tension", [True, False], ids=["clipped", "tension"])
def test_oblique_impulse_ratio_never_exceeds_mu(engine, tmp_path, tmp_path_factory, no_tension):
    # Coulomb friction caps the tangential force at mu*max(Fn, 0): the tangential impulse is at most
    # mu times the repulsive normal impulse (and the rebound spin at most the rigid-body bound), equal to
    # it where the sphere slides throughout; while the dashpot pulls there is no friction at all
    rows = sweep(engine, tmp_path_factory, no_tension)
    excess = lammps_family.cap_excess(oblique(tmp_path, ANGLES[0], no_tension)) if engine in ("liggghts", "lammps") else 0.0
    for theta, ratio, spin, bound, info in rows:
        print(f"\n{engine} {theta:g} deg: |J_t| / J_n+ = {ratio:.5f}, omega' {spin:.4f} rad/s (bound {bound:.4f})")
        if excess:   # LIGGGHTS caps at mu*|Fn|: declared, and no larger than declared
            assert any("mu*|Fn|" in d for d in info["differences"])
            assert ratio <= MU * (1 + excess) * 1.002, f"{theta} deg: ratio {ratio:.5f}"
            continue
        assert ratio <= MU * 1.002, f"{theta} deg: tangential/normal impulse {ratio:.5f} > mu = {MU}"
        assert abs(spin) <= bound * 1.002, f"{theta} deg: rebound spin past the rigid-body bound"
    theta, ratio, *_ = rows[-1]
    assert math.tan(math.radians(theta)) > 5 * 3.5 * MU * (1 + E_OBLIQUE)   # slides throughout
    assert ratio == pytest.approx(MU * (1 + excess), rel=0.01)


@pytest.mark.parametrize("no_tension", [True, False], ids=["clipped", "tension"])
def test_oblique_sweep_agrees_with_the_reference(external_engine, tmp_path, tmp_path_factory, no_tension):
    # the same impacts in YADE and LIGGGHTS: impulse ratio and rebound spin within 1 % of the reference's
    # at every angle, with or without tension. LIGGGHTS' mu*|Fn| cap (declared) keeps friction while the
    # dashpot pulls: its friction impulse may differ by up to mu x the pull's impulse, and does when sliding
    ref = sweep("ref", tmp_path_factory, no_tension)
    other = sweep(external_engine, tmp_path_factory, no_tension)
    family = external_engine in ("liggghts", "lammps")
    excess = lammps_family.cap_excess(oblique(tmp_path, ANGLES[0], no_tension)) if family else 0.0
    for (theta, r_ref, w_ref, bound, _), (_, r_x, w_x, _, info) in zip(ref, other):
        print(f"\n{external_engine} {theta:g} deg: ratio {r_x:.5f} (ref {r_ref:.5f}), omega' {w_x:.4f} "
              f"(ref {w_ref:.4f}) rad/s")
        if excess:
            assert any("mu*|Fn|" in d for d in info["differences"])
            # the 1 % every engine is held to (below) plus the declared excess
            assert abs(r_x - r_ref) <= MU * excess * 1.01 + 0.01 * r_ref
            assert abs(w_x - w_ref) <= bound * excess * 1.01 + 0.01 * abs(w_ref)
            continue
        assert r_x == pytest.approx(r_ref, rel=0.01)
        assert w_x == pytest.approx(w_ref, rel=0.01)
    if excess:   # the declared size is what a sliding impact shows, not a loose bound
        (_, r_ref, *_), (_, r_x, *_) = ref[-1], other[-1]
        assert r_x - r_ref == pytest.approx(MU * excess, rel=0.05)


def test_liggghts_declares_its_coulomb_cap_only_with_tension(tmp_path):
    # mu*|Fn| and mu*max(Fn, 0) differ only while the dashpot pulls: no_tension = false, viscous, friction
    pulled = oblique(tmp_path / "a", 30.0, no_tension=False)
    clipped = oblique(tmp_path / "b", 30.0, no_tension=True)
    z = physics.zeta(E_OBLIQUE)
    assert lammps_family.cap_excess(pulled) == pytest.approx(physics.pull_impulse(z) / (1 + physics.restitution_of(z, True)))
    assert any("mu*|Fn|" in d for d in lg_differences(pulled))
    assert lammps_family.cap_excess(clipped) == 0.0
    assert not any("mu*|Fn|" in d for d in lg_differences(clipped))
    assert not any("tangential force" in d for d in yade.differences(pulled))   # YADE's law caps as we do


# ----------------------------------------------------------------------------------------------
# spline overshoot and the shape-preserving pchip kind

FLAT_RUN = [[0.0, 0.25], [0.2, 0.12], [0.35, 0.03], [0.45, 0.0], [0.8, 0.0], [1.2, 0.0]]


def test_interpolating_spline_dips_below_a_flat_run_and_the_report_says_where():
    # a natural cubic spline through a slope that flattens overshoots: the flat run-out dips
    sp = ParametricSpline(FLAT_RUN)
    ts = cut_by_tolerance(sp, 5e-4)
    dist, (x, y), span = overshoot(sp, ts)
    assert dist > 2e-3 and y < 0.0
    assert FLAT_RUN[span][0] <= x <= FLAT_RUN[span + 1][0] and FLAT_RUN[span][1] == FLAT_RUN[span + 1][1] == 0.0


@pytest.mark.parametrize("points", [FLAT_RUN, [[0.0, 0.04], [0.001, 0.005], [0.012, 0.0], [0.03, 0.001],
                                               [0.042, 0.012], [0.04, 0.03], [0.028, 0.04]]],
                         ids=["flat-run", "overhanging-cup"])
def test_pchip_stays_within_the_band_of_its_control_points(points):
    # monotone in each coordinate between two control points: the cut curve never leaves their box
    sp = ParametricSpline(points, kind="pchip")
    assert np.allclose(sp(sp.knots), points, atol=1e-12)            # still through every point
    ts = cut_by_tolerance(sp, 2e-4)
    assert overshoot(sp, ts)[0] == 0.0
    dense = sp(np.linspace(0.0, sp.length_parameter, 20001))
    k = np.clip(np.searchsorted(sp.knots, np.linspace(0.0, sp.length_parameter, 20001), side="right") - 1,
                0, len(points) - 2)
    p = np.asarray(points)
    lo, hi = np.minimum(p[k], p[k + 1]), np.maximum(p[k], p[k + 1])
    assert (dense >= lo - 1e-12).all() and (dense <= hi + 1e-12).all()


def test_pchip_is_smooth_at_its_control_points():
    # C1: the tangent direction is continuous through every interior control point (no kink for grains)
    sp = ParametricSpline(FLAT_RUN, kind="pchip")
    h = 1e-7
    for s in sp.knots[1:-1]:
        a = sp(np.array([s - h, s]))
        b = sp(np.array([s, s + h]))
        ta, tb = np.diff(a, axis=0)[0], np.diff(b, axis=0)[0]
        cos = ta @ tb / (np.linalg.norm(ta) * np.linalg.norm(tb))
        assert cos == pytest.approx(1.0, abs=1e-5)


def scene_with_curve(tmp_path, kind, extra=""):
    pts = ", ".join(f"[{x}, {y}]" for x, y in FLAT_RUN)
    return write_scene(tmp_path, f"""
    [scene]
    name = "flat-run"
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    [[slope]]
    id = "terrain"
    kind = "{kind}"
    points = [{pts}]
    tolerance = 0.0005
    {extra}
    [packing]
    file = "particles.csv"
    """, [(0.1, 0.25, 0.001)])


def test_check_reports_the_overshoot_and_warns_above_the_tolerance(tmp_path, capsys):
    # runout check prints each curve's overshoot and where, and warns when it passes the chord tolerance
    sc = scene_with_curve(tmp_path, "spline")
    info = build(sc).info[0]
    assert info.overshoot > 5e-4 and info.overshoot_at[1] < 0
    check_cli.main(type("Args", (), {"scene": str(sc.path)})())
    out = capsys.readouterr().out
    assert f"overshoot {info.overshoot:.3g} m" in out
    warn = [ln for ln in out.splitlines() if ln.startswith("warning:") and "band of its control points" in ln]
    assert len(warn) == 1 and "'terrain'" in warn[0] and "pchip" in warn[0]


def test_check_reports_no_overshoot_for_pchip(tmp_path, capsys):
    sc = scene_with_curve(tmp_path, "pchip")
    assert build(sc).info[0].overshoot == 0.0
    check_cli.main(type("Args", (), {"scene": str(sc.path)})())
    out = capsys.readouterr().out
    assert "overshoot none" in out and "band of its control points" not in out


def test_pchip_needs_a_tolerance_or_a_segment_count(tmp_path):
    with pytest.raises(SceneError, match=r"slope\[0\]\.tolerance.*pchip curve needs"):
        scene_with_curve(tmp_path, "pchip").with_changes({"slope": [{"id": "t", "kind": "pchip",
                                                                     "points": FLAT_RUN}]})
