"""Grains and layers at rest on a slope: what holds them (rolling friction against the slope's tangent), what
the constant rolling torque does and does not hold, and settling that refuses a mass flowing away.

On a geometrically flat wall the grains touching it are bearings: a layer on it stands only if its rolling
friction mu_r exceeds tan(slope), whatever its sliding friction (measured with the friction-drop layer: at
20 deg it flows with mu_r 0.1 and 0.3, in the reference, LIGGGHTS and YADE alike, and stands with rotation
blocked)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import TEMPLATES, write_scene
from toolkit import packing, physics
from toolkit import scene as scene_mod
from toolkit.dem.settle import MAX_DRIFT, settle
from toolkit.dem.solver import Simulation
from toolkit.errors import SceneError

R = 0.00125      # m


def face_scene(tmp_path, theta_deg, mur, parts, model="constant"):
    """A flat face, gravity tilted by theta (so the face is a slope of theta), explicit grains."""
    th = math.radians(theta_deg)
    toml = f"""
    [scene]
    name = "face"
    gravity = [{9.81 * math.sin(th)!r}, {-9.81 * math.cos(th)!r}]
    shape = "sphere"
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    friction = 0.5
    wall_friction = 0.9
    restitution = 0.5
    rolling_friction = {mur}
    rolling_model = "{model}"
    [[slope]]
    id = "face"
    kind = "polyline"
    points = [[0.0, 0.0], [0.3, 0.0]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.01, -0.01], [0.31, 0.05]]
    [run]
    duration = 1.0
    stop_when_kinetic_below = 0.0
    dt_fraction = 0.2
    output_interval = 0.01
    """
    return write_scene(tmp_path, toml, parts), th


def grain_on_face(tmp_path, theta_deg, mur, model="constant"):
    """One grain (r = R) resting on the face, ready to step."""
    sc, th = face_scene(tmp_path, theta_deg, mur, [(0.05, R, R)], model)
    return sc, th, Simulation(sc, packing.initial(sc), threads=1)


def test_rolling_friction_below_the_slope_slows_a_rolling_grain_to_the_analytic_rate(tmp_path):
    # rolling without slip against a constant torque mu_r r N: a = g (sin th - mu_r cos th) / (1 + I/(m r^2))
    sc, th, sim = grain_on_face(tmp_path, 20.0, 0.1)
    v = []
    for _ in range(4):
        sim.step(int(round(0.05 / sim.dt)))
        v.append(float(sim.particles()[0].vx[0]))
    a = np.polyfit(np.arange(4) * 0.05, v, 1)[0]
    k = physics.inertia_factor(sc)
    assert a == pytest.approx(9.81 * (math.sin(th) - 0.1 * math.cos(th)) / (1 + k), rel=0.01)


def test_grain_with_rolling_friction_above_the_slope_tangent_stays_but_for_the_torques_lag(tmp_path):
    # mu_r > tan th: no rolling. The constant torque acts on last step's spin and only stops it ("model A" of
    # Ai et al. 2011, as YADE's exact model and LIGGGHTS' cdt), so under the steady torque T = m g sin th r
    # the grain turns at T dt / I: it creeps at v = g sin th dt / (I/(m r^2)), an O(dt) lag, not a roll
    sc, th, sim = grain_on_face(tmp_path, 10.0, 0.3)
    sim.step(int(round(0.5 / sim.dt)))
    p, _ = sim.particles()
    dx, v = float(p.x[0]) - 0.05, float(p.vx[0])
    assert math.tan(th) < 0.3
    lag = 9.81 * math.sin(th) * sim.dt / physics.inertia_factor(sc)
    assert v == pytest.approx(lag, rel=0.05)
    assert dx < 0.05 * R   # rolling freely it would have gone 0.6 m


def test_the_rolling_spring_holds_the_grain_the_constant_torque_lets_creep(tmp_path):
    # the same grain under the epsd law: the springs take the steady force m g sin th (and its torque) at
    # a displacement of about that / kt (7e-9 m; 3e-8 with the overshoot of loading from rest) and hold
    # it there: no lag, no creep (the constant torque's grain creeps 1.7e-5 m in the same 0.5 s)
    sc, th, sim = grain_on_face(tmp_path, 10.0, 0.3, model="epsd")
    sim.step(int(round(0.25 / sim.dt)))
    p0, _ = sim.particles()
    sim.step(int(round(0.25 / sim.dt)))
    p, _ = sim.particles()
    assert abs(float(p.x[0]) - 0.05) < 1e-7
    # (it rocks in place: no dashpot acts on rocking, so the loading's overshoot rings at ~1e-9 m)
    assert abs(float(p.x[0]) - float(p0.x[0])) < 2e-9


@pytest.mark.study   # 30-75 s: make test-studies (in .ci/run), so the suite keeps its 12 min
def test_a_thick_layer_that_creeps_under_the_constant_torque_stands_under_the_spring(tmp_path):
    # a 0.02 m layer of ~240 grains settled on the 20 deg slope, then run 0.5 s under its own physics:
    # under the constant torque the whole layer creeps (half its grains move over 0.01 mean diameters),
    # under the spring it stands (half of them move under 0.001). The median, not the mass centre: a
    # packing may leave a few grains perched on its surface that roll off once released (on an AMD Zen 5
    # with numba 0.68, 12 of 237 went over a diameter under the spring and moved the centre by 0.4 d
    # while the bulk stood), and that is the surface shedding, not the layer creeping
    # (benchmarks/statics_layer.py runs a 0.04 m layer for 5 s in every engine)
    raw = scene_mod.load(TEMPLATES / "friction-drop" / "scene.toml").raw
    assert raw["material"]["rolling_model"] == "epsd"
    moved = {}
    for model in ("epsd", "constant"):
        raw = {**raw, "material": {**raw["material"], "rolling_model": model}}
        sc = scene_mod.from_dict(raw, tmp_path / f"layer-{model}.toml")
        p = settle(sc, packing.generate(sc))
        sim = Simulation(sc, p, threads=1)
        sim.step(int(round(0.5 / sim.dt)))
        q, _ = sim.particles()
        moved[model] = float(np.median(np.hypot(q.x - p.x, q.y - p.y))) / (2 * float(np.mean(p.r)))
    assert moved["epsd"] < 0.001 and moved["constant"] > 0.01, moved


def small_layer(tmp_path, mur):
    """About 60 grains (r 1-1.5 mm) in a layer on the friction-drop template's 20-degree slope."""
    raw = scene_mod.load(TEMPLATES / "friction-drop" / "scene.toml").raw
    raw["material"]["rolling_friction"] = mur
    raw["packing"]["region"] = [[0.10, 0.3276], [0.14, 0.31304], [0.14, 0.32804], [0.10, 0.3426]]
    return scene_mod.from_dict(raw, tmp_path / "layer.toml")


def test_settling_refuses_a_layer_that_rolls_down_its_slope(tmp_path):
    # mu_r 0.1 < tan 20 deg: the grains on the wall roll and the layer flows, damped or not: never at rest
    sc = small_layer(tmp_path, 0.1)
    with pytest.raises(SceneError) as err:
        settle(sc, packing.generate(sc), max_time=1.0)
    msg = str(err.value)
    assert msg.startswith("layer.toml: packing")
    assert "not stable" in msg and "still moving" in msg
    assert "rolling_friction = 0.1 is below the tangent" in msg


def test_settling_refuses_a_grain_that_only_looked_still_under_the_settling_damping(tmp_path):
    # on a 0.25 deg face with no rolling friction, local damping 0.5 keeps the rolling grain below the rest
    # speed long enough to be called at rest; under the scene's own physics it rolls off, past MAX_DRIFT diameters
    sc, _ = face_scene(tmp_path, 0.25, 0.0, [(0.05, R, R)])
    with pytest.raises(SceneError) as err:
        settle(sc, packing.initial(sc))
    msg = str(err.value)
    assert "(without local damping)" in msg and f"at most {MAX_DRIFT:g} allowed" in msg
    moved = float(msg.split(" mean diameters")[0].split("(")[-1])
    assert moved > MAX_DRIFT


def test_settling_keeps_a_layer_held_by_rolling_friction(tmp_path):
    # mu_r 0.5 > tan 20 deg: the same layer stands, its centre well within MAX_DRIFT diameters of the heap it fell to
    sc = small_layer(tmp_path, 0.5)
    p = settle(sc, packing.generate(sc))
    m = physics.mass(sc, p.r)
    x_centre = float(np.dot(m, p.x) / m.sum())
    assert 0.10 < x_centre < 0.14 + MAX_DRIFT * 2 * float(np.mean(p.r))
    assert np.all(p.vx == 0.0)


def test_settling_with_sleepers_packs_the_grains_as_settling_awake_does(tmp_path):
    # a sleeper is a grain already at rest: leaving it out of the step changes which grain ends where by
    # a grain or so (settling a loose packing is chaotic), never the packing's height (here 0.11 d apart;
    # benchmarks/large_ref.py settles a million-grain block so)
    from conftest import short_column

    sc = short_column(tmp_path)
    start = packing.generate(sc)
    awake, asleep = settle(sc, start), settle(sc, start, sleep=True)
    d = 2 * float(np.mean(start.r))
    assert len(asleep) == len(awake) == len(start)
    assert np.all(asleep.vx == 0.0) and np.all(asleep.omega == 0.0)
    m = physics.mass(sc, start.r)
    height = [float(np.dot(m, q.y) / m.sum()) for q in (awake, asleep)]
    assert abs(height[0] - height[1]) < 0.25 * d
    assert float(np.abs(asleep.y - awake.y).max()) < 2 * d       # the same packing, not a reshuffled one
    assert not np.array_equal(asleep.y, awake.y)                 # and the sleepers were left out


@pytest.mark.parametrize("name", ["friction-drop", "friction-drop-wedge"])
def test_friction_drop_templates_hold_by_rolling_and_slide_after_the_drop(name):
    # before the drop: no grain on the flat slope can roll (mu_r > tan) or slide (wall friction > tan);
    # after it the wall friction is below tan, so the layer slides, and above 0 it stops on the flat
    sc = scene_mod.load(TEMPLATES / name / "scene.toml")
    pts = np.asarray(sc.raw["slope"][0]["points"])
    tan = max(abs(np.diff(pts[:, 1]) / np.diff(pts[:, 0])))
    assert sc.material.rolling_friction > tan and sc.material.wall_friction > tan
    assert 0.0 < sc.release.wall_friction < tan


@pytest.mark.study   # ~30-40 s: make test-studies
def test_a_sweep_point_whose_packing_flows_away_is_a_failed_row_not_the_end_of_the_sweep(tmp_path):
    # a sweep over rolling friction crosses tan(slope): below it the layer flows away while settling; that
    # point is reported failed with the reason, the others still run
    import os
    import re

    from toolkit import sweep

    text = (TEMPLATES / "friction-drop" / "scene.toml").read_text()
    text = re.sub(r"region = \[\[.*\]\]", "region = [[0.10, 0.3276], [0.14, 0.31304], [0.14, 0.32804], "
                  "[0.10, 0.3426]]", text)
    text = re.sub(r"duration = [0-9.]+", "duration = 0.12", text)
    path = tmp_path / "layer.toml"
    path.write_text(text)
    with open(os.devnull, "w") as quiet:
        made = sweep.sweep(str(path), [("material.rolling_friction", [0.1, 0.6])], out_dir=tmp_path / "sw",
                           seeds=1, jobs=1, stream=quiet)
    rows = sorted(made["rows"], key=lambda r: r["label"])
    assert len(rows) == 2
    low, high = (rows if "0.1" in rows[0]["label"] else rows[::-1])
    assert low["status"] == "failed" and "not stable" in low["message"], low
    assert high["status"] == "ok", high
