"""The elastic-plastic spring-dashpot rolling law (``material.rolling_model = "epsd"``), one body per
behaviour against every engine: a grain stands on a slope below the rolling cap, rolls down at the
cap beyond it, rocks at the period its springs and inertia give, and the spring makes no energy.

References: Ai, Chen, Rotter & Ooi (2011), Powder Technol. 206, model C; Iwashita & Oda (1998)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from toolkit import physics
from toolkit.errors import SceneError
from conftest import run, trajectories, write_scene

R = 0.001          # m
RHO = 2650.0       # kg/m^3
KN = 1.0e4         # N/m
KT = 5.0e3         # N/m
MU_R = 0.2         # the rolling cap's coefficient
MU = 0.8           # sliding friction: enough that the grain never slides in these tests


def mass():
    return 4 / 3 * math.pi * R**3 * RHO


def material(extra: str = "") -> str:
    return f"""
    [material]
    density = {RHO}
    kn = {KN}
    kt = {KT}
    friction = {MU}
    wall_friction = {MU}
    restitution = 0.5
    rolling_friction = {MU_R}
    rolling_model = "epsd"
    {extra}"""


def incline(tmp_path, tan_theta, duration, interval):
    """One sphere at its static overlap on a straight segment of slope tan_theta."""
    th = math.atan(tan_theta)
    L = 0.2
    delta0 = mass() * 9.81 * math.cos(th) / KN
    sx, sy = 0.25 * L * math.cos(th), -0.25 * L * math.sin(th)
    nx, ny = math.sin(th), math.cos(th)
    parts = [(sx + nx * (R - delta0), sy + ny * (R - delta0), R)]
    toml = f"""
    [scene]
    name = "epsd-incline"
    gravity = [0.0, -9.81]
    {material()}
    [[slope]]
    id = "incline"
    kind = "polyline"
    points = [[0.0, 0.0], [{L * math.cos(th)!r}, {-L * math.sin(th)!r}]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.05, -0.2], [0.25, 0.05]]
    [run]
    duration = {duration}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.1
    output_interval = {interval}
    """
    return write_scene(tmp_path, toml, parts), th


def along(res, th):
    t, tr = trajectories(res)
    return t, tr["x"][:, 0] * math.cos(th) - tr["y"][:, 0] * math.sin(th)


@pytest.mark.study_in("yade")
def test_a_sphere_stands_on_a_slope_below_the_rolling_cap(engine, tmp_path):
    # tan(theta) = 0.9 mu_r: the torque the contact must hold, m g sin(theta) r, is below the cap
    # mu_r r m g cos(theta), so after the springs load (~1e-9 m) nothing moves for a whole second
    sc, th = incline(tmp_path, 0.9 * MU_R, 1.0, 0.05)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    _, s = along(res, th)
    assert np.abs(s - s[0]).max() < 1e-6


def test_a_sphere_rolls_down_a_slope_at_the_rolling_cap(engine, tmp_path):
    # tan(theta) = 2 mu_r: the spring sits at its cap, a = g (sin - mu_r cos) / (1 + I / (m r^2))
    sc, th = incline(tmp_path, 2 * MU_R, 0.08, 0.004)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    t, s = along(res, th)
    a = 2 * np.polyfit(t, s, 2)[0]
    expect = 9.81 * (math.sin(th) - MU_R * math.cos(th)) / (1 + physics.inertia_factor(sc))
    assert a == pytest.approx(expect, rel=0.01)


def rocking(tmp_path, periods=6, stiffness=1.0, damping=0.0):
    """A sphere on a flat floor set rocking in the slow mode of its tangential and rolling springs, at a
    fifth of the rotation the rolling cap allows; no damping acts on that mode but the rolling dashpot
    (``damping``: its ratio to critical). A fine step: the fast tangential-rotational mode, which the start
    excites a little, is resolved too (omega dt = 0.04), so the dashpot's half-step lag costs < 0.5 %."""
    toml_head = f"""
    [scene]
    name = "epsd-rocking"
    gravity = [0.0, -9.81]
    {material(f'damping = "none"{chr(10)}    rolling_stiffness = {stiffness}{chr(10)}    rolling_damping = {damping}')}
    [[wall]]
    id = "floor"
    points = [[-0.01, 0.0], [0.01, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.01], [0.02, 0.02]]
    """
    probe = write_scene(tmp_path, toml_head + "[run]\nduration = 1.0\n", [(0.0, R, R)])
    m = mass()
    kr = float(physics.rolling_stiffness(probe, R))
    slow, _ = physics._wall_modes(probe, R, kr)
    period = 2 * math.pi / math.sqrt(slow)
    assert period == pytest.approx(physics.rocking_period(probe, R))
    theta = 0.2 * MU_R * m * 9.81 * R / kr          # a fifth of the cap's rotation
    w0 = theta * math.sqrt(slow)
    vx0 = -KT * R * w0 / (KT - slow * m)            # the slow mode's shape: (K - lambda M) v = 0
    assert abs(KT * (vx0 / math.sqrt(slow) + R * theta)) < MU * m * 9.81  # and it never slides
    delta0 = m * 9.81 / KN
    toml = toml_head + f"""
    [run]
    duration = {periods * period!r}
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.02
    output_interval = {period / 40!r}
    """
    sc = write_scene(tmp_path, toml, [(0.0, R - delta0, R, vx0, 0.0, w0)])
    return sc, period, w0


@pytest.mark.parametrize("stiffness", [1.0, 2.0])
def test_a_rocking_sphere_oscillates_at_the_period_of_its_springs(engine, tmp_path, stiffness):
    # the slow eigenmode of M = diag(m, I), K = [[kt, kt r], [kt r, kt r^2 + k_r]]: the grain rocks
    # about its contact point, held by the rolling spring k_r = rolling_stiffness kt r^2
    sc, period, _ = rocking(tmp_path, stiffness=stiffness)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    t, tr = trajectories(res)
    w = tr["omega"][:, 0]
    k = np.flatnonzero(np.diff(np.sign(w)) != 0)
    zeros = t[k] - w[k] * (t[k + 1] - t[k]) / (w[k + 1] - w[k])
    assert len(zeros) >= 8
    measured = 2 * np.mean(np.diff(zeros))
    assert measured == pytest.approx(period, rel=0.02)


def test_the_rolling_spring_makes_no_energy(engine, tmp_path):
    # an undamped rocking grain keeps its amplitude: the spring gives back what it stored, no more
    sc, _, w0 = rocking(tmp_path, periods=10)
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    t, tr = trajectories(res)
    w = np.abs(tr["omega"][:, 0])
    n = len(w) // 5
    assert w[-n:].max() <= w[:n].max() * 1.01
    assert w[-n:].max() >= 0.9 * w0  # and it still rocks


def sc_vx0(sc):
    """The grain's initial vx (m/s), from the scene's particles file."""
    return float(np.loadtxt(sc.path.parent / "particles.csv", delimiter=",", skiprows=1)[3])


def test_the_rolling_dashpot_damps_the_rocking_as_the_linear_model_says(engine, tmp_path):
    # M q'' + C q' + K q = 0 for q = (x, theta), C = diag(0, c_r), c_r = 0.2 x 2 sqrt((I + m r^2) k_r):
    # the spin follows the exact solution exp(A t) q0 of the damped two-degree-of-freedom system
    sc, period, w0 = rocking(tmp_path, periods=6, damping=0.2)
    m = mass()
    inertia = physics.inertia_factor(sc) * m * R**2
    kr = float(physics.rolling_stiffness(sc, R))
    cr = 0.2 * 2 * math.sqrt((inertia + m * R**2) * kr)
    Mi = np.diag([1 / m, 1 / inertia])
    K = np.array([[KT, KT * R], [KT * R, KT * R**2 + kr]])
    C = np.array([[0.0, 0.0], [0.0, cr]])
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ K, -Mi @ C]])
    res = run(engine, sc, tmp_path / "out")
    assert res.status == "ok", res.info["message"]
    t, tr = trajectories(res)
    q0 = np.array([0.0, 0.0, sc_vx0(sc), w0])
    exact = np.array([(expm(A * tk) @ q0)[3] for tk in t])
    assert np.abs(exact[-40:]).max() < 0.2 * w0  # the dashpot matters: the rocking has decayed 5x
    assert np.abs(tr["omega"][:, 0] - exact).max() < 0.01 * w0


@pytest.mark.parametrize("key,value,why", [
    ("rolling_model", '"viscous"', "one of"),
    ("rolling_stiffness", "-1.0", "rolling_stiffness"),
    ("rolling_stiffness", "0.0", "rolling_stiffness"),
    ("rolling_damping", "-0.1", "rolling_damping"),
])
def test_bad_rolling_keys_are_named_errors(tmp_path, key, value, why):
    # a scene with a wrong rolling key is refused, naming the key, not run with a guess
    text = material().replace('rolling_model = "epsd"', f"{key} = {value}" if key == "rolling_model"
                              else f'rolling_model = "epsd"\n    {key} = {value}')
    toml = f"""
    [scene]
    name = "bad"
    {text}
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.01], [0.02, 0.02]]
    """
    with pytest.raises(SceneError, match=f"material.{key}") as err:
        write_scene(tmp_path, toml, [(0.0, R, R)])
    assert why in str(err.value)


def test_epsd_without_a_tangential_spring_is_refused(tmp_path):
    # k_r is rolling_stiffness * kt * r_eff^2: with kt = 0 the spring would be silently absent
    toml = f"""
    [scene]
    name = "bad"
    {material().replace(f"kt = {KT}", "kt = 0.0")}
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.01], [0.02, 0.02]]
    """
    with pytest.raises(SceneError, match="material.kt"):
        write_scene(tmp_path, toml, [(0.0, R, R)])


def test_the_rolling_spring_shortens_the_critical_step():
    # the rolling spring stiffens the grain's rotation: its fast mode sets a shorter critical step
    from toolkit import scene as scene_mod
    import dataclasses
    base = scene_mod.Material(density=RHO, kn=KN, kt=KT, friction=MU, wall_friction=MU, restitution=0.5,
                              damping="viscous", local_damping=0.0, rolling_friction=MU_R, no_tension=True)

    class S:
        shape, thickness = "sphere", None

        def __init__(self, mat):
            self.material = mat
    const = physics.critical_time_step(S(base), R)
    spring = physics.critical_time_step(S(dataclasses.replace(base, rolling_model="epsd")), R)
    assert spring["tangential"] == pytest.approx(0.79 * const["tangential"], rel=0.01)
    assert spring["dt_crit"] < const["dt_crit"]


def test_a_grain_rocks_about_its_rim_with_the_parallel_axis_inertia():
    # rocking turns the grain about its contact point: I + m r^2, 7/5 m r^2 for a sphere, 3/2 for a disk
    class S:
        def __init__(self, shape):
            self.shape, self.thickness = shape, 0.01
            self.material = type("M", (), {"density": RHO})()
    for shape, factor in (("sphere", 1.4), ("disk", 1.5)):
        m = float(physics.mass(S(shape), R))
        assert float(physics.rocking_inertia(S(shape), R)) == pytest.approx(factor * m * R**2)


def test_check_states_the_rolling_spring_and_its_periods(tmp_path, capsys):
    # a user choosing k_r sees what it means for the scene's grains before running
    from toolkit.cli import main as cli_main
    sc, _, _ = rocking(tmp_path)
    assert cli_main(["check", str(sc.path)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("rolling resistance:"))
    assert "epsd" in line and "k_r" in line
    assert f"period {physics.rocking_period(sc, R):.3g} s" in line


def test_each_engine_input_carries_the_spring_or_declares_it_absent(tmp_path):
    # the mapping, read without running anything: LIGGGHTS epsd2 (k_r = kt r_eff^2, no dashpot) at the
    # defaults and epsd3 otherwise; LAMMPS sds with k_roll = f kt; YADE native says it has no such law
    from toolkit import packing
    from toolkit.engines import yade_native
    from toolkit.engines.lammps import case as lmp
    from toolkit.engines.liggghts import case as lig
    sc, _, _ = rocking(tmp_path / "a")
    parts = packing.initial(sc)
    assert lig.rolling_model(sc.material) == "epsd2"
    assert lmp.rolling_parameters(sc, parts) == (KT, 0.0, MU_R)
    assert any('"epsd" is not in YADE' in d for d in yade_native.differences(sc, parts))
    stiff, _, _ = rocking(tmp_path / "b", stiffness=2.0, damping=0.3)
    assert lig.rolling_model(stiff.material) == "epsd3"
    assert lig.epsd3_stiffness(stiff.material) * KN * MU_R**2 == pytest.approx(2.0 * KT)
    kr, gamma, mur = lmp.rolling_parameters(stiff, packing.initial(stiff))
    assert kr == 2.0 * KT and gamma > 0 and mur == MU_R


def test_a_spring_liggghts_cannot_be_given_is_refused_naming_the_bound(tmp_path):
    # epsd3's rollingStiffness (f kt / (kn mu_r^2)) below 1 is refused by LIGGGHTS 3.8 in SI units: say so
    # before writing a deck that would stop with a C++ error
    from toolkit.engines.liggghts import case as lig
    from toolkit.errors import EngineError
    sc, _, _ = rocking(tmp_path, stiffness=0.01, damping=0.1)
    with pytest.raises(EngineError, match="rollingStiffness"):
        lig.check_rolling(sc)
