"""The one place the JIT flags and the threads are set.

``cache=True`` pays the compile time once per machine; ``fastmath`` stays off so the kernels agree
with the NumPy oracle to round-off. ``NUMBA_DISABLE_JIT=1`` turns every kernel back into plain Python
(slow, but readable, debuggable and covered by the same tests; ``prange`` is then ``range``).

Threading layer: OpenMP, pinned here before any parallel region starts. Numba would otherwise pick
TBB on this machine (YADE's libraries pull libtbb in), and a parallel region then costs 12-290 us to
launch against 1.9-2.3 us under OpenMP (measured here, numba 0.68, 2 threads, an empty 64-element
prange); the step loop opens two regions per step, and a step of 10^4 grains takes ~150 us.
``NUMBA_THREADING_LAYER`` in the environment still wins, for a machine without libgomp.

Wait policy, chosen once when the thread pool starts (libgomp reads ``OMP_WAIT_POLICY`` and
``GOMP_SPINCOUNT`` once; either in the environment wins): on idle cores (a 0.1 s look at /proc/stat,
:func:`idle_cores`) the threads spin a bounded while between parallel regions (``GOMP_SPINCOUNT`` =
SPIN_COUNT, libgomp's own default, ~1-3 ms: it bridges the gaps between a step's regions) and then
sleep; on busy cores they sleep at once (``passive``). A run left to its default picks its thread
count as it goes (dem/chooser.py), so a thread left idle when one thread is chosen must give its core
back: under ``active`` (the policy on idle cores before) it spins on for minutes. The old default
there (2 threads, spinning) did 0.61x the 1-thread speed, the chooser with the bounded spin 0.88-0.98x
(``python benchmarks/throughput.py --contended``, 2 cores, N = 1.1e4 / 9.7e4, one busy process started
after the pool). Sleeping threads at once on idle cores cost 2 threads 0.22x / 0.60x the 1-thread speed
at N = 1.2e3 / 1.1e4 (waking a sleeping thread twice a step costs more than a 10^4-grain step saves).
``WAIT_POLICY`` says which one this process took.
"""
from __future__ import annotations

import os

import numba
from numba import njit

JIT_OPTIONS = {"cache": True, "fastmath": False, "nogil": True, "error_model": "numpy", "boundscheck": False}

# the names numba 0.5x-0.6x takes (threading layers, and its selection rules): anything else makes
# numba raise a ValueError at the first parallel region, deep inside a run
NUMBA_LAYERS = ("default", "safe", "forksafe", "threadsafe", "omp", "tbb", "workqueue")
_asked = os.environ.get("NUMBA_THREADING_LAYER")
if _asked is None:
    numba.config.THREADING_LAYER = "omp"
elif _asked.strip().lower() not in NUMBA_LAYERS:
    import sys

    print(f"note: NUMBA_THREADING_LAYER={_asked!r} is not a threading layer numba knows "
          f"({', '.join(NUMBA_LAYERS)}): the reference DEM uses omp", file=sys.stderr)
    os.environ["NUMBA_THREADING_LAYER"] = "omp"     # numba reads its environment again as it compiles
    numba.config.THREADING_LAYER = "omp"

THREADS_ENV = "RUNOUT_THREADS"   # caps the reference DEM's threads (e.g. when runs share the cores)


def kernel_sources_hash() -> str:
    """sha256 of every module of dem/ together: the kernels' code as compiled."""
    import hashlib
    from pathlib import Path

    h = hashlib.sha256()
    for f in sorted(Path(__file__).parent.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


# numba keys a cached kernel on its own file's time stamp only, and a kernel holds the code of the kernels
# it calls from other files: after a change to integration.py alone (a `git pull`, an edit) the cached
# step loop of kernels.py kept the old integration and ran it, silently (seen here: a changed kernel ran
# the old code, a NaN at step 1). So the cache lives in a folder named for all of dem/'s sources: any
# change compiles afresh (~60 s once). NUMBA_CACHE_DIR in the environment still wins.
def cache_folder() -> str:
    """Where the compiled kernels go: ``$XDG_CACHE_HOME/runout/numba-<hash>`` (else ~/.cache), or a
    folder of this user's under the temporary directory where that cannot be written (no home, a
    read-only one): numba's own fallback is the folder beside the sources, the stale one."""
    import tempfile
    from pathlib import Path

    name = f"numba-{kernel_sources_hash()[:16]}"
    places = []
    try:
        places.append(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "runout" / name)
    except (RuntimeError, KeyError):     # no home directory for this user
        pass
    places.append(Path(tempfile.gettempdir()) / f"runout-{os.getuid() if hasattr(os, 'getuid') else 'user'}" / name)
    for place in places:
        try:
            place.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(place, os.W_OK | os.X_OK):
            return str(place)
    return str(places[-1])


if not os.environ.get("NUMBA_CACHE_DIR"):
    # in the environment too: numba reloads its configuration from it when a NUMBA_* variable changes
    # (the threading layer above), which would otherwise reset the folder
    os.environ["NUMBA_CACHE_DIR"] = cache_folder()
    numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

PARALLEL_KERNELS = []            # every kernel with a prange loop, for the test that none runs serially


def kernel(fn):
    """Compile ``fn`` as a serial numba kernel (arrays and scalars in, no Python objects)."""
    return njit(**JIT_OPTIONS)(fn)


def inline_kernel(fn):
    """A small helper kernel inlined into its callers: a call passing arrays costs ~0.1-0.3 us,
    which a per-particle helper pays N times a pass (inlining the wall scan halved the list count)."""
    return njit(inline="always", **JIT_OPTIONS)(fn)


def parallel_kernel(fn):
    """Compile ``fn`` as a numba kernel whose ``prange`` loops run on the threads.

    Its prange bodies must have one exit (no ``return`` or ``break`` out of them, no assertion):
    numba otherwise runs the loop serially with only a NumbaPerformanceWarning."""
    k = njit(parallel=True, **JIT_OPTIONS)(fn)
    PARALLEL_KERNELS.append(k)
    return k


def free_cores() -> int:
    """Cores this process may run on (its CPU affinity, not the machine's count)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not Linux
        return max(os.cpu_count() or 1, 1)


def cores_per_job(jobs: int) -> int:
    """Cores each of ``jobs`` concurrent runs may use so that together they fit the free cores: the
    one budget for the reference's threads, YADE's -j and LIGGGHTS' MPI ranks (set it as
    $RUNOUT_THREADS in each worker; nested oversubscription costs far more than idle cores)."""
    return max(free_cores() // max(int(jobs), 1), 1)


def share_cores(jobs: int) -> None:
    """In one of ``jobs`` worker processes: cap the reference's threads at the free cores / jobs
    ($RUNOUT_THREADS; a lower cap already set stays, a run told its threads keeps them)."""
    from ..errors import RunoutError

    try:
        cap = threads_cap()
    except RunoutError:  # not a number: the share replaces it (an initializer must not fail the pool)
        cap = None
    share = cores_per_job(jobs)
    os.environ[THREADS_ENV] = str(share if cap is None else min(share, cap))


def max_threads() -> int:
    """The most threads numba can start in this process (NUMBA_NUM_THREADS, fixed at import)."""
    return max(int(numba.config.NUMBA_NUM_THREADS), 1)


PARALLEL_MIN_PARTICLES = 4000    # below this, by default, one thread (see default_threads)


def default_threads(n_particles: int | None = None) -> int:
    """Threads a simulation uses when not told: the free cores, capped by $RUNOUT_THREADS; one for
    fewer than PARALLEL_MIN_PARTICLES grains, where a step (< 100 us) is too short to pay for
    waking the other threads twice -- and on a loaded machine a woken thread may wait
    for its core for hundreds of microseconds."""
    if n_particles is not None and n_particles < PARALLEL_MIN_PARTICLES:
        return 1
    n = free_cores()
    cap = threads_cap()
    if cap is not None:
        n = min(n, cap)
    return min(n, max_threads())


def threads_cap() -> int | None:
    """$RUNOUT_THREADS as a number of threads (>= 1), or None where it is not set."""
    cap = os.environ.get(THREADS_ENV, "").strip()
    if not cap:
        return None
    try:
        return max(int(cap), 1)
    except ValueError:
        from ..errors import RunoutError
        raise RunoutError(f"${THREADS_ENV} = {cap!r}: must be a whole number of threads (>= 1)") from None


def resolve_threads(threads, n_particles: int | None = None) -> int:
    """The thread count to run with: ``threads`` if given (>= 1, at most what numba can start),
    else :func:`default_threads`."""
    if threads is None:
        return default_threads(n_particles)
    from ..errors import RunoutError
    if int(threads) != threads or threads < 1:
        raise RunoutError(f"threads = {threads!r}: must be a whole number >= 1")
    return min(int(threads), max_threads())


_pool_started = False
WAIT_POLICY = None    # the OpenMP wait policy the thread pool started with (see the module docstring)


IDLE_SAMPLE_S = 0.1   # how long idle_cores watches the machine


def idle_cores() -> bool:
    """Whether the machine has cores to spare for spinning threads: the cores busy while it watches
    for IDLE_SAMPLE_S (this process runs nothing meanwhile) below the free cores - 1.5, i.e. all
    but this process's own core nearly idle on 2 cores. The 1-minute load average, used before (and
    still the fallback where /proc/stat cannot be read), counts work that ended a minute ago: a run
    started right after another one slept its threads and ran 2 threads at 0.2-0.6x one (N = 1.2e3 /
    1.1e4, idle machine)."""
    from ..machine import busy_cores

    busy = busy_cores(IDLE_SAMPLE_S)
    if busy is not None:
        return busy < free_cores() - 1.5
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        return False
    return load < free_cores() - 0.5


SPIN_COUNT = 300000   # GOMP_SPINCOUNT on idle cores: libgomp's own default when no policy is set, ~1-3 ms


def _start_pool() -> None:
    """Start numba's thread pool (loading libgomp, which reads OMP_WAIT_POLICY and GOMP_SPINCOUNT
    once, then) with the wait policy above, without leaving it in the environment the other engines
    are started from."""
    global _pool_started
    if _pool_started:
        return
    global WAIT_POLICY
    names = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")
    set_here = not any(k in os.environ for k in names)
    if set_here:
        if idle_cores():
            os.environ["GOMP_SPINCOUNT"] = str(SPIN_COUNT)
            WAIT_POLICY = f"spin {SPIN_COUNT} then sleep"
        else:
            os.environ["OMP_WAIT_POLICY"] = "passive"
            WAIT_POLICY = "passive"
    else:
        WAIT_POLICY = " ".join(f"{k}={os.environ[k]}" for k in names if k in os.environ) + " (from the environment)"
    try:
        numba.get_num_threads()  # launches the threading layer
    finally:
        if set_here:
            for k in names:
                os.environ.pop(k, None)
    _pool_started = True


def use_threads(n: int) -> None:
    """Run the parallel kernels launched from this Python thread on ``n`` threads."""
    _start_pool()
    numba.set_num_threads(n)
