"""Shared helpers: tiny scenes written to a temporary folder, and the engine parametrization."""
from __future__ import annotations

import contextlib
import fcntl
import os
import re
import shutil
import tempfile
import textwrap
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest

from toolkit import engines, packing, results, templates
from toolkit import scene as scene_mod

TEMPLATES = Path(__file__).resolve().parents[1] / "toolkit" / "templates"

# every name runout writes into a folder must be on that folder's list (toolkit.runfolder): here a name
# that is not fails the test that writes it (a user gets a note), so the lists stay whole
os.environ["RUNOUT_CHECK_WRITES"] = "1"
# the checkpoints' key (toolkit.checkpoint) of this test run, not the user's
os.environ["XDG_CONFIG_HOME"] = tempfile.mkdtemp(prefix="runout-test-config-")


def write_scene(folder: Path, toml: str, particles=None, name="scene.toml"):
    """Write ``toml`` (dedented) and, if given, ``particles`` rows (x, y, r[, vx, vy, omega]) as
    particles.csv beside it; return the loaded Scene."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if particles is not None:
        rows = [tuple(p) + (0.0,) * (6 - len(p)) for p in particles]
        text = "x,y,r,vx,vy,omega\n" + "".join(",".join(repr(float(v)) for v in r) + "\n" for r in rows)
        (folder / "particles.csv").write_text(text)
    path = folder / name
    path.write_text(textwrap.dedent(toml))
    return scene_mod.load(path)


def run(engine: str, scene, out: Path, **options):
    """Run a scene in an engine and read its folder back (the common layout)."""
    engines.simulate(engine, scene, out, progress=False, **options)
    return results.read(out)


def trajectories(res):
    """Times (n,) and x, y, vx, vy, omega arrays (n, particles) from a run's frames, by id."""
    ts, cols = [], {k: [] for k in ("x", "y", "vx", "vy", "omega")}
    for t, path in res.frames:
        p, ids = results.read_frame(path)
        order = np.argsort(ids)
        ts.append(t)
        for k in cols:
            cols[k].append(getattr(p, k)[order])
    return np.asarray(ts), {k: np.asarray(v) for k, v in cols.items()}


EXTERNAL = tuple(engines.with_inputs())          # yade, liggghts, lammps: programs of their own
_ENGINE_FILES = {"test_yade.py", "test_yade_native.py", "test_liggghts.py", "test_lammps.py"}


def _needs_an_engine(item) -> bool:
    """Whether a test runs YADE, LIGGGHTS or LAMMPS: an engine parameter (alone or first of a tuple),
    an engine's own test file, a skip that names one, or its name."""
    params = getattr(getattr(item, "callspec", None), "params", {})
    for v in params.values():
        first = v[0] if isinstance(v, (tuple, list)) and v else v
        if isinstance(first, str) and first in EXTERNAL:
            return True
    if item.path.name in _ENGINE_FILES:
        return True
    for m in item.iter_markers("skipif"):
        if any(w in str(m.kwargs.get("reason", "")) for w in ("YADE", "LIGGGHTS", "LAMMPS")):
            return True
    name = item.name.lower()
    return any(e in name for e in EXTERNAL)


def _engine_of(item) -> str | None:
    """The engine a parametrized test runs in (an engine parameter, alone or first of a tuple), if any."""
    params = getattr(getattr(item, "callspec", None), "params", {})
    for v in params.values():
        first = v[0] if isinstance(v, (tuple, list)) and v else v
        if isinstance(first, str) and first in engines.names():
            return first
    return None


def pytest_collection_modifyitems(config, items):
    # the `engine` marker is set here, so that `make test-fast` (-m "not engine") needs no list kept by hand;
    # `study_in("yade", ...)` makes a test a study only in those engines (YADE's exact law is a Python
    # callback, ~50x slower than the others on a column), so the suite keeps it in the rest
    for item in items:
        if _needs_an_engine(item):
            item.add_marker(pytest.mark.engine)
        case = getattr(getattr(item, "callspec", None), "id", "")
        for m in item.iter_markers("study_in"):
            # an engine, or a case id of the parametrization ("yade-exact": YADE in its exact model)
            if _engine_of(item) in m.args or any(re.search(rf"(^|-){re.escape(a)}(-|$)", case) for a in m.args):
                item.add_marker(pytest.mark.study)


@pytest.fixture(params=engines.with_inputs())
def external_engine(request):
    """YADE and LIGGGHTS in turn, for comparisons against the reference; skipped where not installed."""
    why = engines.get(request.param).unavailable()
    if why is not None:
        pytest.skip(f"engine '{request.param}' not available: {why}")
    return request.param


@pytest.fixture(params=engines.names())
def engine(request):
    """Each engine in turn; skipped, saying why, only where it is not installed."""
    why = engines.get(request.param).unavailable()  # a module that does not import is an error, not a skip
    if why is not None:
        pytest.skip(f"engine '{request.param}' not available: {why}")
    return request.param


# every engine, YADE in its native model: for studies run end to end, where the exact model's per-step
# Python would take minutes (the same scene reaches both models through the same writer)
ENGINES_NATIVE_YADE = [(n, {"model": "native"} if n == "yade" else {}) for n in engines.names()]
ENGINES_NATIVE_YADE_IDS = ["-".join([n, *o.values()]) for n, o in ENGINES_NATIVE_YADE]


SMALL_COLUMN = """
[scene]
name = "small-column"
gravity = [0.0, -9.81]
shape = "sphere"
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
friction = 0.5
wall_friction = 0.5
restitution = 0.5
rolling_friction = 0.1
[[wall]]
id = "floor"
points = [[-0.005, 0.0], [0.30, 0.0]]
[[wall]]
id = "back"
points = [[0.0, 0.0], [0.0, 0.12]]
[[wall]]
id = "gate"
points = [[0.033, 0.0], [0.033, 0.12]]
[packing]
region = [[0.0, 0.0], [0.033, 0.0], [0.033, 0.1], [0.0, 0.1]]
radius = [0.0010, 0.0015]
seed = {seed}
[release]
kind = "gate"
wall = "gate"
[domain]
bounds = [[-0.02, -0.02], [0.32, 0.15]]
[run]
duration = 1.5
stop_when_kinetic_below = 1e-4
dt_fraction = 0.2
output_interval = 0.05
"""


# settled small-column packings, one file per seed, and small-column runs, shared by the whole test
# run across xdist's workers (see small_column and small_column_run)
_SHARED_PACKINGS: Path | None = None
_SHARED_RUNS: Path | None = None


def _run_wide(tmp_path_factory, name: str) -> Path:
    """A folder of this test run shared by all of xdist's workers (their base folders are side by side
    in one folder of this run alone), or of this session without xdist."""
    base = tmp_path_factory.getbasetemp()
    folder = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / name
    folder.mkdir(exist_ok=True)
    return folder


@contextlib.contextmanager
def _locked(path: Path):
    """An exclusive lock on ``path`` (the other workers wait); released when the block ends or raises."""
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield


@pytest.fixture(scope="session", autouse=True)
def _shared_folders(tmp_path_factory):
    """The test run's shared settled packings and small-column runs (see small_column_run)."""
    global _SHARED_PACKINGS, _SHARED_RUNS
    _SHARED_PACKINGS = _run_wide(tmp_path_factory, "small-column-packings")
    _SHARED_RUNS = _run_wide(tmp_path_factory, "small-column-runs")
    yield
    _SHARED_PACKINGS = _SHARED_RUNS = None


def _share_settled_packing(sc, seed: int):
    """Put the settled packing of ``seed`` in the scene's own cache (.runout-cache beside it), settled
    once a test run (by whichever xdist worker asks first): settling is deterministic and keyed by what
    it depends on, so the copy is the very file the test would have settled itself (about 2 s each, in
    some 40 tests)."""
    if _SHARED_PACKINGS is None or "RUNOUT_CACHE" in os.environ:   # a test's own cache stays its own
        return
    key = packing.packing_key(sc, seed)
    with _locked(_SHARED_PACKINGS / f"{key}-{seed}.lock"):     # one worker settles, the others wait
        found = sorted(_SHARED_PACKINGS.glob(f"packing-{key}-*.csv"))
        if not found:
            os.environ["RUNOUT_CACHE"] = str(_SHARED_PACKINGS)
            try:
                packing.initial(sc, seed, progress=False)
            finally:
                del os.environ["RUNOUT_CACHE"]
            found = sorted(_SHARED_PACKINGS.glob(f"packing-{key}-*.csv"))
            if not found:  # the key hashes the settling code: it changed between the key and the write
                raise RuntimeError(f"settling wrote no packing under key {key}: was toolkit/ edited while the "
                                   "tests ran? (the cache key hashes the settling code)")
    own = packing.cache_dir(sc)
    own.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(found[0], own / found[0].name)


def small_column(folder: Path, seed: int = 1, settled: bool = True):
    """A column collapse of about 300 grains (a ~ 1.8 after settling), gate release. ``settled``: its
    packing already settled in its cache (from the test run's shared one); False for tests of settling."""
    sc = write_scene(folder, SMALL_COLUMN.format(seed=seed))
    if settled:
        _share_settled_packing(sc, seed)
    return sc



def small_column_run(engine: str, seed: int = 1, **options):
    """The small column of ``seed`` run to its end in ``engine`` with ``options``, once a test run: the
    first test to ask runs it (the others wait on a lock, in any xdist worker), later ones read the same
    folder. Each run is deterministic from its scene and packing, so which test ran it changes no
    number. Returns (scene, run folder); read the folder, never write into it."""
    assert _SHARED_RUNS is not None, "small_column_run needs the session's shared folder (a test, not import time)"
    tag = "-".join([engine, str(seed)] + [f"{k}={options[k]}" for k in sorted(options)])
    folder = _SHARED_RUNS / tag
    with _locked(_SHARED_RUNS / f"{tag}.lock"):
        done = folder / "done"
        if done.exists():           # never rewritten: other tests may be reading it
            return scene_mod.load(folder / "scene" / "scene.toml"), folder / "run"
        sc = small_column(folder / "scene", seed)
        engines.simulate(engine, sc, folder / "run", progress=False, **options)
        done.write_text("")
    return sc, folder / "run"


# the small column at about half its height (about 160 grains) and a coarser step: the scene of the
# tests of many runs whose numbers are judged against each other, not against physics (plans, shards,
# clusters, the verdicts' fixture)
SHORT_COLUMN = (SMALL_COLUMN.replace("[0.033, 0.1], [0.0, 0.1]]", "[0.033, 0.055], [0.0, 0.055]]")
                .replace("dt_fraction = 0.2", "dt_fraction = 0.3").replace("output_interval = 0.05", "output_interval = 0.1"))


def short_column(folder: Path, seed: int = 1, settled: bool = False):
    """The short column (SHORT_COLUMN) of ``seed``; ``settled``: its packing settled in its cache (from
    the test run's shared one), else not settled yet."""
    sc = write_scene(folder, SHORT_COLUMN.format(seed=seed))
    if settled:
        _share_settled_packing(sc, seed)
    return sc


COLUMN_REFERENCE_SEEDS = (1, 2, 3, 4)


@pytest.fixture(scope="session")
def column_reference():
    """The reference DEM's small-column runs of packings 1-4 (shared by the test run) for the engine tests
    that judge an engine against their seed-to-seed spread: seed -> run folder (read it, never write)."""
    out = {}
    for s in COLUMN_REFERENCE_SEEDS:
        _, folder = small_column_run("ref", s)
        info = results.read(folder).info
        assert info["status"] == "ok", info["message"]
        out[s] = folder
    return MappingProxyType(out)


# ---------------------------------------------------------------------------------------------
# independent runs on every core: the reference runs a scene of under 4000 grains on one thread
# (toolkit.dem.jit.default_threads), so a fixture that makes many such runs one after the other
# leaves the other cores idle. Each run is deterministic from its scene and packing, so where it
# runs changes no number.


def in_processes(fn, jobs) -> list:
    """``fn(*args)`` for each args tuple in ``jobs``, one spawned process per core this process may
    use (in this process where that is one); the results in the order of ``jobs``. ``fn`` must be a
    module-level function of this file (spawned processes import it by name)."""
    import concurrent.futures
    import multiprocessing

    jobs = list(jobs)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    workers = min(len(jobs), cores)
    if workers <= 1:
        return [fn(*args) for args in jobs]
    # spawn, not fork: a forked child inherits numba's OpenMP threads in whatever state they are
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        return list(pool.map(fn, *zip(*jobs)))


def settle_packing(scene_path: str, seed: int) -> None:
    """Settle a scene's packing of ``seed`` into its cache (a job for in_processes)."""
    packing.initial(scene_mod.load(scene_path), seed, progress=False)


def simulate_ref(scene_path: str, out: str, seed: int, changes: dict | None = None) -> dict:
    """The reference run of a scene file from its packing of ``seed``, with ``changes`` (scene keys)
    applied to the run only (the packing is the unchanged scene's); result.json's dict."""
    sc = scene_mod.load(scene_path)
    if not changes:
        return engines.simulate("ref", sc, Path(out), seed=seed, progress=False)
    from toolkit.engines import ref as ref_engine

    engine = getattr(ref_engine, "ENGINE", ref_engine)   # the engine object, or the module of old
    return engine.run(sc.with_changes(changes), packing.initial(sc, seed, progress=False), Path(out), seed,
                      progress=False)


@pytest.fixture(scope="session")
def settled_templates(tmp_path_factory):
    """Every shipped template's packing settled in its cache beside the template (where the committed
    inputs, `runout run` and the tests find it): those not cached yet, on every core at once, the
    largest first, by whichever xdist worker asks first (the others wait, then find them cached).
    Returns the template names."""
    with _locked(_run_wide(tmp_path_factory, "templates") / "settle.lock"):
        todo = []
        for name in templates.names():
            sc = scene_mod.load(templates.path(name))
            if packing.needs_settling(sc) and packing.cached(sc, sc.packing.seed, look_only=True) is None:
                todo.append((len(packing.generate(sc)), str(sc.path), sc.packing.seed))
        in_processes(settle_packing, [(path, seed) for _, path, seed in sorted(todo, reverse=True)])
    return tuple(templates.names())
