"""The reference DEM on threads: the same result bit for bit on 1 and 2 threads, whatever the cell
reordering does to the arrays the outputs stay in input order, and no parallel loop silently runs
serially."""
from __future__ import annotations

import json

import inspect
import os
import re
import warnings

import numba
import numpy as np
import pytest

from conftest import TEMPLATES
from test_ref_dem import box_scene, random_box_particles
from toolkit import packing, templates
from toolkit import scene as scene_mod
from toolkit.dem import jit
from toolkit.dem import layout as L
from toolkit.dem.chooser import ThreadChooser
from toolkit.dem.solver import Simulation, Unstable
from toolkit.errors import RunoutError
from toolkit.particles import write_csv

JIT_OFF = bool(int(os.environ.get("NUMBA_DISABLE_JIT", "0") or 0))
needs_two_threads = pytest.mark.skipif(jit.max_threads() < 2 and not JIT_OFF,
                                       reason="numba can start only one thread here (NUMBA_NUM_THREADS=1)")
STEPS = 240          # steps per template run: enough for several list builds at the forced rate below
REBUILD_EVERY = 40   # forced list builds (each one also reorders the arrays), on top of the natural ones


def released(name):
    """A template's scene and its generated (unsettled) packing, released as run() releases it."""
    sc = scene_mod.load(TEMPLATES / name / "scene.toml")
    return sc, packing.generate(sc)


def short_run(sc, parts, threads, sort_every=1):
    sim = Simulation(sc, parts, threads=threads, sort_every=sort_every)
    sim.release()
    if sc.release.kind == "friction_drop":  # the lowered friction, as from t = 0
        sim.set_friction(sc.release.friction, sc.release.wall_friction)
    for _ in range(STEPS // REBUILD_EVERY):
        sim.diag[L.D_NEED] = 1.0
        sim.step(REBUILD_EVERY)
    return sim


@needs_two_threads
@pytest.mark.parametrize("name", templates.names())
def test_one_and_two_threads_give_the_same_final_csv(name, tmp_path):
    # the contact pass splits the work by strips of cells whose sums never depend on the split, so
    # the thread count must not change a single bit of any template's state
    sc, parts = released(name)
    one, two = short_run(sc, parts, 1), short_run(sc, parts, 2)
    assert one.threads == 1 and two.threads == 2
    assert two.iprm[L.I_NSTRIP] >= 4 and two.diag[L.D_SORTS] >= STEPS // REBUILD_EVERY  # real work to split
    for sim, path in ((one, tmp_path / "one.csv"), (two, tmp_path / "two.csv")):
        write_csv(path, *sim.particles())
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "two.csv").read_bytes()
    assert np.array_equal(one.contacts(), two.contacts())
    assert one.total_energy() == two.total_energy()


@pytest.mark.nojit
def test_outputs_stay_in_input_order_when_the_arrays_are_reordered(tmp_path):
    # free flight (no contact, no gravity) is exact arithmetic per grain, so a run that reorders its
    # arrays must hand back exactly what one that never does hands back, id by id
    rng = np.random.default_rng(1)
    k = rng.permutation(48)  # input order unrelated to space
    rows = [(0.003 + 0.004 * (i % 8), 0.003 + 0.0045 * (i // 8), 0.0008, *(0.01 * rng.normal(size=2)), 5.0)
            for i in k]
    sc = box_scene(tmp_path, rows, kn=1e4)
    parts = packing.initial(sc)
    runs = []
    for sort_every in (1, 0):
        sim = Simulation(sc, parts, sort_every=sort_every)
        for _ in range(4):
            sim.diag[L.D_NEED] = 1.0
            sim.step(25)
        runs.append(sim)
    moved, kept = runs
    assert moved.diag[L.D_SORTS] == 4 and not np.array_equal(moved.iw[L.ID], np.arange(len(rows)))
    (p1, ids1), (p0, ids0) = moved.particles(), kept.particles()
    assert np.array_equal(ids1, np.arange(len(rows))) and np.array_equal(ids0, ids1)
    for field in ("x", "y", "vx", "vy", "omega"):
        assert np.array_equal(getattr(p1, field), getattr(p0, field)), field
    np.testing.assert_allclose(p1.x, parts.x + moved.t * parts.vx, rtol=0, atol=1e-12)  # and it did fly


@pytest.mark.nojit
def test_forces_and_contacts_per_grain_do_not_depend_on_the_reordering(tmp_path):
    # the same packing evaluated in input order and in cell order: every grain gets its own contacts
    # and, to round-off, its own force
    sc = box_scene(tmp_path, random_box_particles())
    parts = packing.initial(sc)
    got = []
    for sort_every in (1, 0):
        sim = Simulation(sc, parts, max_overlap=10.0, sort_every=sort_every)
        sim.evaluate_forces()
        where, _ = sim._input_order(only_alive=False)
        got.append((sim.contacts(), sim.state[L.FX][where], sim.state[L.FY][where], sim.state[L.TQ][where]))
    (c1, *f1), (c0, *f0) = got
    assert c1.sum() > 100 and np.array_equal(c1, c0)
    for a, b in zip(f1, f0):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())


@pytest.mark.nojit
def test_tangential_and_rolling_springs_survive_a_rebuild_that_reorders(tmp_path):
    # a contact's springs are its memory of sliding and rolling: a list build that permutes the arrays
    # under it (and may list a pair under the other grain) must hand every pair its own values
    # (the epsd law: the one that keeps rolling springs)
    sc = box_scene(tmp_path, random_box_particles(), mur=0.3, extra='rolling_model = "epsd"')
    sim = Simulation(sc, packing.initial(sc), max_overlap=10.0, sort_every=0)
    sim.build_lists()  # in input order: ranks are not indices
    rng = np.random.default_rng(7)
    sim.pp_s[: sim.pp_start[-1]] = rng.normal(0, 1e-6, sim.pp_start[-1])
    sim.pw_s[: sim.pw_start[-1]] = rng.normal(0, 1e-6, sim.pw_start[-1])
    sim.pp_m[: sim.pp_start[-1]] = rng.normal(0, 1e-6, sim.pp_start[-1])
    sim.pw_m[: sim.pw_start[-1]] = rng.normal(0, 1e-6, sim.pw_start[-1])

    def springs():
        ids, order = sim.iw[L.ID], sim.iw[L.ORDER]
        pairs, walls = {}, {}
        for q in range(sim.iprm[L.I_NRANK]):
            i = order[q]
            for k in range(sim.pp_start[q], sim.pp_start[q + 1]):
                # (the rolling spring is kept as the torque on the grain of lower id: owner-free too)
                pairs[frozenset((int(ids[i]), int(ids[sim.pp_j[k]])))] = (sim.pp_s[k], sim.pp_m[k])
            for k in range(sim.pw_start[q], sim.pw_start[q + 1]):
                walls[(int(ids[i]), int(sim.pw_f[k]))] = (sim.pw_s[k], sim.pw_m[k])
        return pairs, walls

    before = springs()
    sim.iprm[L.I_SORT_EVERY] = 1
    sim.build_lists()  # the same contacts, the arrays now permuted into cell order
    assert sim.diag[L.D_SORTS] == 1 and not np.array_equal(sim.iw[L.ID], np.arange(sim.n))
    assert len(before[0]) > 50 and len(before[1]) > 5
    assert springs() == before


def _argument(name, sim):
    """A real value for a kernel parameter, found by its name (they are named after the solver's arrays)."""
    g, n = sim.geometry, sim.n
    special = {"colour": 0, "seg": g.seg, "seg_vert": g.seg_vert, "vert": g.vert, "nline": sim.iprm[L.I_NLINE],
               "src": sim.state[L.X].copy(), "dst": np.zeros(n), "perm": np.arange(n, dtype=np.int32),
               "inv": np.zeros(n, np.int32), "value": -1, "ntask": 2, "stepping": True}
    return special[name] if name in special else getattr(sim, name)


@pytest.mark.slow  # compiles every parallel kernel afresh: ~15 s
@pytest.mark.skipif(JIT_OFF, reason="needs the JIT: it checks what numba makes of each prange loop")
@pytest.mark.study
def test_no_parallel_loop_runs_serially(tmp_path):
    # numba runs a prange loop it cannot parallelise (an early return, an assertion) serially, with
    # only a NumbaPerformanceWarning: compile every parallel kernel afresh with that warning an error,
    # and count that each prange of the source became a parallel loop
    from numba.core.errors import NumbaPerformanceWarning

    sc = box_scene(tmp_path, random_box_particles())
    parts = packing.initial(sc)
    assert len(jit.PARALLEL_KERNELS) >= 8
    options = dict(jit.JIT_OPTIONS, cache=False)
    for kern in jit.PARALLEL_KERNELS:
        sim = Simulation(sc, parts, max_overlap=10.0, threads=min(2, jit.max_threads()))
        sim.evaluate_forces()  # lists that fit the state, as every kernel expects
        fn = kern.py_func
        args = [_argument(p, sim) for p in inspect.signature(fn).parameters]
        fresh = numba.njit(parallel=True, **options)(fn)
        with warnings.catch_warnings():
            warnings.simplefilter("error", NumbaPerformanceWarning)
            fresh(*args)
        loops = len(re.findall(r"\bprange\(", inspect.getsource(fn)))
        found = fresh.get_metadata(fresh.signatures[0])["parfor_diagnostics"].initial_parfors
        assert loops >= 1 and len(found) >= loops, f"{fn.__name__}: {len(found)} parallel loops of {loops}"


@pytest.mark.skipif(JIT_OFF, reason="no threading layer without the JIT")
def test_threads_run_on_openmp(tmp_path):
    # TBB (pulled in by YADE's libraries) costs 12-290 us a parallel region here against 2 us for OpenMP
    if "NUMBA_THREADING_LAYER" in os.environ:
        pytest.skip("NUMBA_THREADING_LAYER chosen by the environment")
    sc = box_scene(tmp_path, random_box_particles())
    had = {k: os.environ.get(k) for k in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    Simulation(sc, packing.initial(sc), max_overlap=10.0, threads=min(2, jit.max_threads())).step(2)
    assert numba.threading_layer() == "omp"
    # the wait policy is the reference's own: engines started later do not inherit it
    assert {k: os.environ.get(k) for k in had} == had


@pytest.mark.nojit
def test_default_threads_are_the_free_cores_capped_by_the_environment(monkeypatch):
    # one budget of cores: what the process may run on, less what $RUNOUT_THREADS leaves it
    monkeypatch.delenv(jit.THREADS_ENV, raising=False)
    assert jit.default_threads(10**6) == min(len(os.sched_getaffinity(0)), jit.max_threads())
    assert jit.default_threads(100) == 1   # a small scene: waking threads costs more than it saves
    monkeypatch.setenv(jit.THREADS_ENV, "1")
    assert jit.default_threads(10**6) == 1
    monkeypatch.setenv(jit.THREADS_ENV, "two")
    with pytest.raises(RunoutError, match="RUNOUT_THREADS"):
        jit.default_threads(10**6)
    with pytest.raises(RunoutError, match="threads"):
        jit.resolve_threads(0)
    cores = len(os.sched_getaffinity(0))
    assert jit.cores_per_job(1) == cores and jit.cores_per_job(2 * cores) == 1  # jobs share, never oversubscribe


@pytest.mark.nojit
def test_a_grain_that_leaves_is_dropped_from_the_order_and_the_outputs(tmp_path):
    # lost grains move to the end of the arrays at the next reordering; the outputs skip them by id
    rows = [(0.01, 0.02, 0.001, 0.0, 0.0), (0.045, 0.02, 0.001, 3.0, 0.0), (0.02, 0.02, 0.001, 0.0, 0.0)]
    sc = box_scene(tmp_path, rows)
    sim = Simulation(sc, packing.initial(sc), sort_every=1)
    sim.step(int(0.02 / sim.dt))
    p, ids = sim.particles()
    assert sim.lost == 1 and list(ids) == [0, 2] and sim.iprm[L.I_NRANK] == 2
    assert np.array_equal(p.x, [0.01, 0.02])


@pytest.mark.nojit
def test_a_guard_names_grains_by_their_input_ids(tmp_path):
    # the arrays are in cell order when the guard trips: the message must still name the grains the
    # user gave (here the last two, which the cell order puts first)
    rows = [(0.03, 0.025, 0.001), (0.005, 0.005, 0.001), (0.0058, 0.005, 0.001)]
    sc = box_scene(tmp_path, rows)
    sim = Simulation(sc, packing.initial(sc), sort_every=1)
    with pytest.raises(Unstable, match=r"particle 1 and particle 2 \(overlap"):
        sim.step(1)
    assert list(sim.iw[L.ID]) == [1, 2, 0]


@pytest.mark.nojit
def test_lists_that_outgrow_their_arrays_are_grown_and_found_whole(tmp_path):
    # a build that finds more pairs or wall contacts than there is room for must grow the arrays and
    # build again, losing nothing
    sc = box_scene(tmp_path, random_box_particles())
    parts = packing.initial(sc)
    roomy = Simulation(sc, parts, max_overlap=10.0)
    roomy.build_lists()
    tight = Simulation(sc, parts, max_overlap=10.0)
    tight._alloc_pairs(8)
    tight._alloc_walls(2)
    tight.evaluate_forces()
    assert tight.pp_start[-1] == roomy.pp_start[-1] > 8 and tight.pw_start[-1] == roomy.pw_start[-1] > 2
    assert np.array_equal(tight.pw_f[: tight.pw_start[-1]], roomy.pw_f[: roomy.pw_start[-1]])
    assert np.array_equal(tight.pp_j[: tight.pp_start[-1]], roomy.pp_j[: roomy.pp_start[-1]])


def test_the_wall_list_starts_with_room_for_the_grains_near_walls_and_grows_as_they_land(tmp_path):
    # memory: a grain far from every wall needs no wall slot (a wide deposit on a floor was 21 B a
    # grain of unused slots); a list grown as grains land must step exactly as a roomy one
    rows = [(0.0012 + 0.0024 * a, 0.012 + 0.0024 * b, 0.001, 0.0, 0.0, 0.0) for a in range(16) for b in range(5)]
    sc = box_scene(tmp_path, rows, g=-9.81)
    parts = packing.initial(sc)
    lean = Simulation(sc, parts, threads=1)
    roomy = Simulation(sc, parts, threads=1)
    roomy._alloc_walls(roomy.n + 16)
    start = lean.pw_f.shape[0]
    assert start < lean.n // 2 + 16          # the cloud hangs in the box: only the left column is near a wall
    for sim in (lean, roomy):
        sim.step(int(0.08 / sim.dt))        # the grains fall 10 mm and lie on the floor
    assert lean.pw_start[-1] > start         # more wall contacts than the start's room: the list grew
    assert np.array_equal(lean.state, roomy.state) and np.array_equal(lean.iw, roomy.iw)


@needs_two_threads
def test_the_state_a_failed_step_leaves_is_the_same_on_one_and_two_threads(tmp_path):
    # a failure ends its own strip's pass only and the step is still taken, so what a failed step
    # leaves (and what the message names) cannot depend on how the strips were shared out
    parts = random_box_particles(overlap=1.6, seed=5, speed=0.0)
    sc = box_scene(tmp_path, parts)
    out = []
    for threads in (1, 2):
        sim = Simulation(sc, packing.initial(sc), threads=threads, sort_every=1)
        with pytest.raises(Unstable) as exc:
            sim.step(3)
        p, ids = sim.particles()
        out.append((str(exc.value), sim.steps, p, ids, sim.iprm[L.I_NSTRIP]))
    (m1, s1, p1, i1, n1), (m2, s2, p2, i2, n2) = out
    assert n1 >= 4 and np.count_nonzero(sim.sacc[:n2, L.S_STATUS]) >= 2   # several strips failed
    assert m1 == m2 and s1 == s2 and np.array_equal(i1, i2)
    for a, b in zip((p1.x, p1.y, p1.vx, p1.vy, p1.omega), (p2.x, p2.y, p2.vx, p2.vy, p2.omega)):
        assert np.array_equal(a, b, equal_nan=True)


@needs_two_threads
def test_a_run_that_switches_threads_every_step_matches_the_one_thread_run(tmp_path):
    # the chooser may change the count between any two windows; no strip's sum depends on the split,
    # so a run switching 2, 1, 2, 1 ... step by step must end bit for bit where the 1-thread run does
    sc, parts = released("spline-slope")
    one = short_run(sc, parts, 1)
    sim = Simulation(sc, parts, threads=2)
    sim.chooser = ThreadChooser(2, probe_s=0.0, hold_s=0.0)  # every window a probe of one step
    sim.release()
    used = set()
    for _ in range(STEPS // REBUILD_EVERY):
        sim.diag[L.D_NEED] = 1.0
        for _ in range(REBUILD_EVERY):
            used.add(sim.chooser.threads())
            sim.step(1)
    assert used == {1, 2} and sim.thread_choice()["looks"] >= 10
    write_csv(tmp_path / "one.csv", *one.particles())
    write_csv(tmp_path / "auto.csv", *sim.particles())
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "auto.csv").read_bytes()
    assert one.total_energy() == sim.total_energy()


class Clock:
    """A wall clock the test moves by hand (s)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def feed(chooser, clock, cost, steps=1000):
    """Run ``steps`` steps through ``chooser`` at ``cost[threads]`` wall seconds a step."""
    done = 0
    while done < steps:
        n, k = chooser.threads(), chooser.window(steps - done)
        clock.t += k * cost[n]
        chooser.record(k, k * cost[n])
        done += k


@pytest.mark.nojit
@pytest.mark.parametrize("faster", [1, 2])
def test_the_chooser_keeps_the_count_that_ran_faster(faster):
    # a busy machine makes one thread faster, an idle one two: the run must find which from its own steps
    clock = Clock()
    chooser = ThreadChooser(2, clock=clock, probe_s=0.01, hold_s=1.0)
    cost = {faster: 1e-4, 3 - faster: 2e-4}
    feed(chooser, clock, cost, steps=2000)
    assert chooser.looks >= 1 and chooser.choice == faster
    assert chooser.steps_on[faster] > 5 * chooser.steps_on[3 - faster]  # little time spent on the slower


@pytest.mark.nojit
def test_the_chooser_looks_again_when_the_machine_changes():
    # other work comes and goes: after its hold the chooser times both counts again and follows
    clock = Clock()
    chooser = ThreadChooser(2, clock=clock, probe_s=0.01, hold_s=0.5)
    feed(chooser, clock, {1: 2e-4, 2: 1e-4}, steps=3000)
    assert chooser.choice == 2
    feed(chooser, clock, {1: 1e-4, 2: 3e-4}, steps=10000)
    assert chooser.choice == 1


@pytest.mark.nojit
def test_the_chooser_reports_its_last_looks_with_the_step_costs_it_compared():
    # a choice that looks wrong afterwards is judged by what it saw: each look's step cost per count
    from toolkit.dem.chooser import KEPT_LOOKS

    clock = Clock()
    chooser = ThreadChooser(2, clock=clock, probe_s=0.01, hold_s=0.05)
    feed(chooser, clock, {1: 2e-4, 2: 1e-4}, steps=40000)
    got = chooser.summary()
    assert got["looks"] > KEPT_LOOKS and len(got["last_looks"]) == KEPT_LOOKS
    last = got["last_looks"][-1]
    assert last["us_per_step"] == {"2": 100.0, "1": 200.0} and last["chose"] == 2
    assert [x["at_s"] for x in got["last_looks"]] == sorted(x["at_s"] for x in got["last_looks"])
    json.dumps(got, allow_nan=False)


@pytest.mark.nojit
def test_the_first_window_is_not_a_timing():
    # the first step loads the JIT cache and builds the lists: timing it would make its count look slow
    clock = Clock()
    chooser = ThreadChooser(2, clock=clock, probe_s=0.01, hold_s=1.0)
    assert chooser.window(100) == 1
    chooser.record(1, 5.0)
    feed(chooser, clock, {1: 2e-4, 2: 1e-4}, steps=2000)
    assert chooser.choice == 2


@pytest.mark.nojit
def test_a_run_told_its_threads_does_not_choose(tmp_path, monkeypatch):
    # --threads N means N: the chooser runs only for a run left to the default, and stops once told
    monkeypatch.delenv(jit.THREADS_ENV, raising=False)
    sc, parts = released("spline-slope")
    assert Simulation(sc, parts, threads=1).chooser is None
    assert Simulation(sc, parts, threads=1).thread_choice() == {"auto": False, "threads": 1}
    auto = Simulation(sc, parts)
    assert (auto.chooser is not None) == (jit.default_threads(len(parts)) > 1)
    auto.threads = 1
    assert auto.chooser is None and auto.threads == 1


@pytest.mark.nojit
def test_the_run_summary_says_how_the_threads_were_chosen_and_ignores_a_forged_field():
    # result.json is read back from anywhere: only the chooser's own shape is printed, never its text
    from toolkit.cli.run import _threads_line
    line = _threads_line({"auto": True, "candidates": [2, 1], "steps_on": {"2": 900, "1": 100}, "looks": 3})
    assert "90% of the steps on 2 threads" in line and "10% of the steps on 1 thread" in line
    for forged in (None, [], {"auto": False, "threads": 2}, {"auto": True, "steps_on": {"2": "x"}},
                   {"auto": True, "steps_on": {"\x1b[2J": 5}}, {"auto": True, "steps_on": {"2": True}}):
        assert _threads_line(forged) is None


def test_the_kernels_compile_cache_is_named_for_every_dem_source():
    # numba re-checks only a kernel's own file: a cache shared across versions of the callees would run
    # old code after a change elsewhere in dem/ (a git pull), so the folder is keyed on all of them
    import hashlib
    import os
    from pathlib import Path

    import numba

    from toolkit.dem import jit

    h = hashlib.sha256()
    for f in sorted((Path(jit.__file__).parent).glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    assert jit.kernel_sources_hash() == h.hexdigest()
    assert Path(jit.cache_folder()).name == f"numba-{h.hexdigest()[:16]}"
    # set in the environment too, so numba's reload of its configuration keeps it
    numba.core.config.reload_config()
    assert numba.config.CACHE_DIR == os.environ["NUMBA_CACHE_DIR"]


def test_the_compile_cache_falls_back_to_a_temporary_folder_without_a_writable_home(tmp_path):
    # numba's own fallback is the folder beside the sources: the stale one
    import subprocess
    import sys

    (tmp_path / "a-file").write_text("")     # a home below a file cannot be made, not even by root
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(HOME=str(tmp_path / "a-file" / "home"), TMPDIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", "from toolkit.dem import jit; print(jit.cache_folder())"],
                         env=env, capture_output=True, text=True, check=True).stdout.strip()
    assert out.startswith(str(tmp_path / "runout-")) and out.endswith(f"numba-{jit.kernel_sources_hash()[:16]}")
