"""The at-rest rule (issue 31), one body for every engine and both YADE models: a run is called at rest
only when its kinetic energy is low **and** no grain moves, over a window, never at one instant.

The rule itself is toolkit.physics.RestRule: every engine applies it inside its own run (the reference's
loop, the YADE script's monitor, the LIGGGHTS and LAMMPS decks) and result.json's ``rest`` says which part
of it ended or held the run."""
from __future__ import annotations

import math

import numpy as np
import pytest

from toolkit import engines, physics, results
from conftest import run, small_column_run, trajectories, write_scene

R = 0.001          # m
KN = 1.0e4         # N/m
G = 9.81           # m/s^2

# (engine, options): YADE in both of its models
CASES = [("ref", {}), ("yade", {"model": "exact"}), ("yade", {"model": "native"}), ("liggghts", {}),
         ("lammps", {})]


@pytest.fixture(params=CASES, ids=["ref", "yade-exact", "yade-native", "liggghts", "lammps"])
def case(request):
    name, options = request.param
    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")
    return name, options


def drop_scene(folder, damping: str, restitution: float, duration: float, output_interval: float = 0.01):
    """One grain of radius R dropped from 3 mm above the floor of a closed box."""
    toml = f"""
    [scene]
    name = "drop"
    gravity = [0.0, -{G}]
    [material]
    density = 2650.0
    kn = {KN}
    kt = 5000.0
    friction = 0.5
    wall_friction = 0.5
    restitution = {restitution}
    damping = "{damping}"
    [[wall]]
    id = "floor"
    points = [[-0.01, 0.0], [0.01, 0.0]]
    [[wall]]
    id = "left"
    points = [[-0.01, 0.02], [-0.01, 0.0]]
    [[wall]]
    id = "right"
    points = [[0.01, 0.0], [0.01, 0.02]]
    [packing]
    file = "particles.csv"
    [domain]
    bounds = [[-0.02, -0.02], [0.02, 0.04]]
    [run]
    duration = {duration}
    stop_when_kinetic_below = 1e-4
    dt_fraction = 0.2
    output_interval = {output_interval}
    """
    return write_scene(folder, toml, [(0.0, R + 0.003, R)])


def the_rule(sc):
    return physics.rest_rule(sc, R, R)


def test_the_rule_is_stated_in_terms_of_the_scene(tmp_path):
    # the speed is a hop of REST_HOP r_min; a grain in flight stays below it for 2 v / g, half the window
    # at most; the window also covers half a rocking period of the largest grain, and three checks
    sc = drop_scene(tmp_path, "viscous", 0.5, duration=1.0)
    plan = physics.schedule(sc, R)
    rule = physics.rest_rule(sc, R, 1.5 * R, plan)
    assert rule.speed == pytest.approx(math.sqrt(2 * G * physics.REST_HOP * R))
    assert rule.window >= 4 * rule.speed / G
    assert rule.window >= math.pi * math.sqrt(2 * 1.5 * R / G)
    assert rule.window >= physics.REST_CHECKS * plan.sample * plan.dt
    assert rule.window_steps * plan.dt >= rule.window
    off = physics.rest_rule(sc.with_changes({"run.stop_when_kinetic_below": 0.0}), R, R)
    assert not off.on


def test_local_damping_lengthens_the_window(tmp_path):
    # Cundall's damping takes alpha of the weight off a falling grain: it is slower to leave the speed band
    sc = drop_scene(tmp_path, "local", 0.5, duration=1.0)
    alpha = sc.material.local_damping
    rule = physics.rest_rule(sc, R, R)
    assert rule.g_eff == pytest.approx(G * (1 - alpha))
    assert rule.window >= 4 * rule.speed / rule.g_eff


def test_a_watch_is_not_fooled_by_the_apex_of_a_bounce():
    # one instant of low energy and speed (the apex) is not a window of them
    rule = physics.RestRule(fraction=1e-4, speed=0.01, window=0.05, window_steps=50, after_step=0, g_eff=G)
    w = physics.RestWatch(rule)
    assert not w.check(10, 1.0, 1.0)          # the peak
    assert not w.check(20, 1e-6, 0.001)       # the apex: quiet, for less than the window
    assert w.held_by == "window"
    assert not w.check(30, 0.5, 0.7)          # falling again
    assert w.held_by == "kinetic" and w.quiet_since is None
    assert not w.check(40, 1e-6, 0.2)         # little energy, but a grain moves
    assert w.held_by == "speed"
    assert not w.check(50, 1e-6, 0.001)
    assert w.check(100, 1e-6, 0.001)          # quiet from step 50 to 100: the window


def test_a_bouncing_grain_is_never_called_at_rest_in_flight(case, tmp_path):
    # no damping, e = 0.9 ... no dissipation at all here: the grain bounces for ever, and at each apex its
    # kinetic energy is nearly zero (the old one-instant rule called that "at rest", 3 mm up)
    name, options = case
    sc = drop_scene(tmp_path, "none", 0.9, duration=0.3)
    res = run(name, sc, tmp_path / "out", **options)
    assert res.info["status"] == "ok", res.info["message"]
    assert res.info["stop"] == "duration", res.info["message"]
    assert res.info["rest"]["held_by"] in ("kinetic energy above the threshold", "a grain faster than the speed bound",
                                           "quiet, but for less than the window")


def test_a_grain_that_settles_is_called_at_rest_within_the_window(case, tmp_path):
    # viscous contacts, e = 0.5: the bounces die out and the grain rests on the floor; the run stops
    # within a window (plus a check) of the last frame where it still moved
    name, options = case
    sc = drop_scene(tmp_path, "viscous", 0.5, duration=1.0, output_interval=0.002)
    rule = the_rule(sc)
    res = run(name, sc, tmp_path / "out", **options)
    assert res.info["stop"] == "at_rest", res.info["message"]
    t, tr = trajectories(res)
    y, vy = tr["y"][:, 0], tr["vy"][:, 0]
    # settled: on the floor, slow, and its kinetic energy below the fraction of its peak from then on
    moving = np.flatnonzero((np.abs(vy) >= rule.speed) | (y > R + physics.REST_HOP * R))
    te, ke = np.asarray(res.info["energy"]["t"]), np.asarray(res.info["energy"]["kinetic"])
    high = np.flatnonzero(ke >= rule.fraction * np.maximum.accumulate(ke))
    t_settled = max(t[moving[-1] + 1] if len(moving) else t[0], te[high[-1] + 1] if len(high) else te[0])
    stop = res.info["simulated_time"]
    check = physics.schedule(sc, R).sample * res.info["dt"]
    print(f"\n{name} {options}: settled by {t_settled:.4f} s, at rest at {stop:.4f} s (window {rule.window:.4f} s)")
    assert y[-1] == pytest.approx(R, abs=0.01 * R)                  # on the floor, not in flight
    assert stop <= t_settled + rule.window + 2 * check + 0.002      # (+ a frame interval)
    assert stop >= rule.window
    assert res.info["rest"]["ended_by"].startswith("rest: ")


@pytest.mark.study_in("yade-exact")
def test_a_pile_that_has_stopped_is_called_at_rest_within_a_window_of_the_energy_rule(case):
    # a collapsed column whose grains all stop: the energy part of the rule alone (the old rule) would
    # have stopped it at the first check below the threshold; the new one stops within a window of the
    # first check where every grain is slow too (the run the engine tests judge against the reference)
    name, options = case
    sc, folder = small_column_run(name, 1, **options)
    res = results.read(folder)
    assert res.info["stop"] == "at_rest", res.info["message"]
    en = res.info["energy"]
    rest = res.info["rest"]
    t, ke = np.asarray(en["t"]), np.asarray(en["kinetic"])
    peak = np.maximum.accumulate(ke)
    low = np.flatnonzero(ke < rest["kinetic_fraction"] * peak)
    t_energy = t[low[0]]
    stop = res.info["simulated_time"]
    print(f"\n{name} {options}: energy alone at {t_energy:.4f} s, at rest at {stop:.4f} s, quiet since "
          f"{rest['quiet_since']}")
    assert stop >= t_energy + rest["window"] - 1e-9
    assert stop <= rest["quiet_since"] + rest["window"] + 2 * physics.schedule(sc, 0.001).sample * res.info["dt"]
    assert rest["last_check"]["max_speed"] < rest["speed"]
