"""Sleeping grains (run.sleep, toolkit/dem/sleep.py): a grain quiet for long enough leaves the step until
a moving grain wakes it. What must hold: a pile at rest sleeps where it stands, with its energy whole;
nothing changes until a grain has been quiet long enough; a gate removed, a friction dropped or a grain
striking a sleeper wakes it; 1 and 2 threads agree bit for bit; the other engines say they do not sleep."""
from __future__ import annotations

import os

import numpy as np
import pytest

from conftest import small_column
from toolkit import engines, packing, physics
from toolkit import scene as scene_mod
from toolkit.dem import jit
from toolkit.dem import layout as L
from toolkit.dem.solver import Simulation
from toolkit.errors import SceneError

JIT_OFF = bool(int(os.environ.get("NUMBA_DISABLE_JIT", "0") or 0))


def pile(tmp_path, seed=1):
    """The small column's settled packing (about 300 grains at rest behind its closed gate)."""
    sc = small_column(tmp_path / "col", seed)
    return sc, packing.initial(sc, seed)


def positions(sim):
    p, _ = sim.particles()
    return np.stack([p.x, p.y])


def test_a_pile_at_rest_falls_asleep_where_it_stands_and_keeps_its_energy(tmp_path):
    # a settled grain is quiet: it sleeps at rest, and the elastic energy of the contacts between
    # sleepers is held as it was, so the total is the one the same steps give without sleeping
    sc, parts = pile(tmp_path)
    awake = Simulation(sc, parts, threads=1, sleep=False)
    asleep = Simulation(sc, parts, threads=1, sleep=True)
    for sim in (awake, asleep):
        sim.step(3000)
    assert asleep.asleep() > 0.5 * asleep.n and awake.asleep() == 0
    assert np.max(np.abs(positions(asleep) - positions(awake))) < 0.01 * asleep.r_min
    assert asleep.total_energy() == pytest.approx(awake.total_energy(), rel=1e-3)
    assert asleep.diag[L.D_FROZEN] > 0.0          # the sleepers' contacts still hold their energy
    assert asleep.diag[L.D_FULLSTEPS] < 3000 / asleep.sleep_rule.steps + 2


def test_the_potential_energy_of_a_sleeping_run_is_its_grains_m_g_h(tmp_path):
    # between full steps the sleepers' share is a constant the last full step summed: it must stay
    # their m g h while they sleep, wake, fall and sleep again (the energy balance is read from it)
    sc, parts = pile(tmp_path)
    sim = Simulation(sc, parts, threads=1, sleep=True)

    def m_g_h():
        # at x(t), as the step takes it: an awake grain has since moved on by dt v(t+dt/2)
        st, grains = sim.state, (sim.state[L.INVM] > 0.0) & (sim.alive > 0)
        back = np.where(sim.iw[L.SLEEP] >= 0, sim.prm[L.P_DT], 0.0)
        x, y = st[L.X] - back * st[L.VX], st[L.Y] - back * st[L.VY]
        gx, gy = sim.prm[L.P_GX], sim.prm[L.P_GY]
        return float(np.sum(-(gx * x[grains] + gy * y[grains]) / st[L.INVM][grains]))

    sim.step(3000)
    assert sim.asleep() > 0.5 * sim.n and sim.prm[L.P_FULL] == 0.0    # read between full steps
    assert sim.diag[L.D_PE] == pytest.approx(m_g_h(), rel=1e-12)
    sim.release()
    slept = []
    for _ in range(20):
        sim.step(777)                  # the gate gone: every grain woken, the front falls, grains sleep again
        assert sim.diag[L.D_PE] == pytest.approx(m_g_h(), rel=1e-12)
        slept.append(sim.asleep())
    assert max(slept) > 0


def test_nothing_changes_until_a_grain_has_been_quiet_long_enough(tmp_path):
    # a grain sleeps only after sleep_rule.steps quiet steps in a row: until then every contact is
    # computed as without sleeping, bit for bit
    sc, parts = pile(tmp_path)
    k = physics.sleep_rule(sc, float(parts.r.min()), Simulation(sc, parts, threads=1).dt).steps
    a = Simulation(sc, parts, threads=1, sleep=False)
    b = Simulation(sc, parts, threads=1, sleep=True)
    for sim in (a, b):
        sim.release()
        sim.step(k - 1)
    assert b.asleep() == 0
    assert np.array_equal(positions(a), positions(b)) and a.total_energy() == b.total_energy()


def test_a_gate_removed_and_a_friction_drop_wake_every_grain(tmp_path):
    # what held a sleeper (the gate, the old friction) may hold it no more
    sc, parts = pile(tmp_path)
    sim = Simulation(sc, parts, threads=1, sleep=True)
    sim.step(2000)
    assert sim.asleep() > 0
    sim.release()
    assert sim.asleep() == 0 and sim.diag[L.D_FROZEN] == 0.0
    sim.step(2000)
    assert sim.asleep() > 0          # the column's back, left behind the flow, sleeps again
    sim.set_friction(0.3)
    assert sim.asleep() == 0


def test_a_grain_striking_a_sleeping_pile_wakes_the_grains_it_hits_and_stays_on_top(tmp_path):
    # a contact with a grain moving against a sleeper faster than the sleep speed wakes it: the pile
    # takes the blow, and the falling grain neither passes through it nor is stopped dead by it
    sc, parts = pile(tmp_path)
    top = int(np.argmax(parts.y))
    x, y, r = float(parts.x[top]), float(parts.y[top]), float(parts.r[top])
    drop = packing.Particles.at_rest(np.append(parts.x, x), np.append(parts.y, y + 0.03), np.append(parts.r, r))
    sim = Simulation(sc, drop, threads=1, sleep=True)
    fall = int(np.sqrt(2 * (0.03 - 2 * r) / 9.81) / sim.dt)     # to the pile's top
    sim.step(fall - 50)
    before = sim.asleep()
    assert before > 0.5 * sim.n
    woke = 0
    for _ in range(60):
        sim.step(10)
        woke = max(woke, before - sim.asleep())
    assert woke > 0
    sim.step(20000)
    p, _ = sim.particles()
    assert p.y[-1] > y                                   # on the pile, not inside it


@pytest.mark.skipif(jit.max_threads() < 2 and not JIT_OFF, reason="numba can start only one thread here")
def test_one_and_two_threads_give_the_same_sleeping_run(tmp_path):
    # each grain's transition depends on itself, each strip's wakes are counted per strip, and the
    # full steps follow from their sums in order: the thread count changes no bit
    sc, parts = pile(tmp_path)
    out = []
    for threads in (1, 2):
        sim = Simulation(sc, parts, threads=threads, sleep=True)
        sim.step(1500)
        slept = sim.asleep()
        sim.release()
        for _ in range(10):
            sim.diag[L.D_NEED] = 1.0         # list builds (which reorder the arrays) amid sleeping
            sim.step(5000)
        out.append((positions(sim), sim.total_energy(), slept, sim.asleep(), sim.diag[L.D_FULLSTEPS],
                    sim.iprm[L.I_NSTRIP]))
    (p1, e1, s1, a1, f1, _), (p2, e2, s2, a2, f2, n2) = out
    assert n2 >= 4 and s1 > 0 and a1 > 0
    assert np.array_equal(p1, p2) and e1 == e2 and (s1, a1, f1) == (s2, a2, f2)


def test_passing_over_dormant_ranks_changes_no_bit(tmp_path):
    # a sleeper whose listed partners all sleep has no pair that counts or changes until a full step,
    # a list build or a wake: passing over its rank whole (the pile asleep under the rolling spring)
    # gives the same run as visiting every listed pair each step (marking afresh every step)
    sc, parts = pile(tmp_path)
    raw = {k: dict(v) if isinstance(v, dict) else v for k, v in sc.raw.items()}
    raw["material"]["rolling_model"] = "epsd"
    sc = scene_mod.from_dict(raw, sc.path)
    skipped, visited = (Simulation(sc, parts, threads=1, sleep=True) for _ in range(2))
    for sim in (skipped, visited):
        sim.step(8000)
    assert skipped.asleep() > 0.9 * skipped.n
    dormant = int(np.count_nonzero(skipped.iw[L.CNT_W][:int(skipped.iprm[L.I_NRANK])] == 1))
    assert skipped.prm[L.P_MARKED] == 1.0 and dormant > 0.5 * skipped.n
    for _ in range(3):
        for sim in (skipped, visited):
            sim.diag[L.D_NEED] = 1.0           # a list build (reordering the ranks) amid the sleepers
        skipped.step(500)
        for _ in range(500):
            visited.prm[L.P_MARKED] = 0.0
            visited.step(1)
    assert np.array_equal(skipped.state, visited.state) and skipped.total_energy() == visited.total_energy()
    assert np.array_equal(skipped.pp_s, visited.pp_s) and np.array_equal(skipped.pp_m, visited.pp_m)


@pytest.mark.xfail(strict=True, reason="known: a sleeper whose support goes without moving against it faster than the "
                   "sleep speed is not woken (a wake on the net force at full steps made a settled pile flap "
                   "between asleep and awake: physics.SleepRule)")
def test_a_sleeper_whose_support_is_gone_wakes_and_falls(tmp_path):
    # a support may creep away slower than the sleep speed and wake nothing; here the whole pile under
    # the top grain is taken away at once, and the grain should fall
    sc, parts = pile(tmp_path)
    sim = Simulation(sc, parts, threads=1, sleep=True)
    sim.step(3000)
    ids = sim.iw[L.ID]
    top = int(np.argmax(np.where(ids < sim.n, sim.state[L.Y], -np.inf)))     # the highest grain, kernel index
    assert sim.iw[L.SLEEP][top] < 0
    sim.alive[(ids < sim.n) & (np.arange(len(ids)) != top)] = 0              # its whole pile gone
    sim.diag[L.D_NEED] = 1.0
    y0 = sim.state[L.Y][top]
    sim.step(sim.sleep_rule.steps + 2)
    assert sim.iw[L.SLEEP][top] >= 0 and sim.state[L.VY][top] < 0.0 and sim.state[L.Y][top] < y0


def sleeping_ids(sim):
    """The input ids of the grains asleep now (the kernels keep their own order)."""
    ids = sim.iw[L.ID]
    return set(ids[(sim.iw[L.SLEEP] < 0) & (ids < sim.n)].tolist())


@pytest.mark.nojit
def test_the_sleep_kernels_run_as_plain_python(tmp_path):
    # NUMBA_DISABLE_JIT=1 runs the same kernels as Python: sleeping, the frozen energy and the wake of
    # a friction drop, in a crowded box under gravity whose rule is widened so that every grain is
    # "quiet" and sleeps at the first full step (10 steps in)
    from test_ref_dem import box_scene, random_box_particles

    parts = random_box_particles(overlap=0.0, speed=0.0, pitch=0.0027)
    sc = box_scene(tmp_path, parts, g=-9.81)
    sim = Simulation(sc, packing.initial(sc), threads=1, sleep=True)
    sim.prm[L.P_SLEEPK] = 10
    sim.prm[L.P_VSLEEP2] = sim.prm[L.P_ASLEEP2] = 1e12
    sim.step(12)
    first, before = sleeping_ids(sim), positions(sim)
    assert len(first) == sim.n and sim.diag[L.D_FROZEN] > 0.0
    frozen = sim.diag[L.D_FROZEN]
    sim.step(5)                                  # no full step: nothing moves, the energy held aside kept
    assert np.array_equal(positions(sim), before) and sim.diag[L.D_FROZEN] == frozen
    assert np.all(sim.iw[L.CNT_W][:int(sim.iprm[L.I_NRANK])] == 1)     # every rank dormant, passed over
    sim.set_friction(0.3)
    assert not sleeping_ids(sim)
    sim.step(2)
    assert np.max(np.abs(positions(sim) - before)) > 0.0


def test_a_run_says_what_sleeping_did_and_the_other_engines_that_they_do_not_sleep(tmp_path):
    # result.json's sleep: the rule, how many steps computed every contact, the sleepers at the end
    sc = small_column(tmp_path / "col").with_changes({"run.sleep": True})
    info = engines.simulate("ref", sc, tmp_path / "run", progress=False)
    s = info["sleep"]
    assert info["status"] == "ok" and s["asleep_at_end"] > 0 and 0 < s["full_steps"] < s["of_steps"] == info["steps"]
    for name in ("yade", "liggghts", "lammps"):
        assert any(d.startswith("run.sleep:") for d in engines.get(name).differences(sc)), name
        assert not any(d.startswith("run.sleep:") for d in engines.get(name).differences(small_column(tmp_path / "c2")))


def test_run_sleep_is_true_or_false(tmp_path):
    sc = small_column(tmp_path / "col")
    with pytest.raises(SceneError, match=r"run\.sleep.*must be true or false"):
        scene_mod.from_dict({**sc.raw, "run": {**sc.raw["run"], "sleep": "yes"}}, tmp_path / "bad.toml")
