"""Reference DEM throughput: particle-steps per second on 1 and 2 threads, with and without spatial
ordering, memory per particle and the scaling slope against N.

    python benchmarks/throughput.py [--quick] [--repeats 3] [--threads 2]
    python benchmarks/throughput.py --contended [--repeats 3] [--seconds 5]

The column-collapse scene at N ~ 10^3 .. 10^6: one settled column (the shared packing of a small
column) tiled k x k into a wide block of the same aspect ratio, so every size has a dense, realistic
contact network; the gate is released and only the stepping is timed (the first step, with the JIT
cache load and the first list build, is not).

"flowing" is the honest figure for a collapse: the timed steps include a list build every I steps,
I being the rebuild interval the smallest column shows while it flows (the larger ones are timed at
the start of their collapse, when they would rebuild less often). "static" is the same without the
forced builds. At every size the reference runs on 1 thread and on --threads threads (repeats
interleaved, medians), and at the largest size also on --threads threads without spatial ordering
(the arrays left in input order, then in a shuffled input order, as a packing from elsewhere may
come). Every ratio is measured side by side in this one run; the machine and its load average at
the start and the end are printed: on a machine shared with other work the thread speed-up is
depressed, and that is reported, not hidden. So is what two threads get from the cores themselves at
the start and at the end (benchmarks/cores.py): a virtual machine's two cores may be one core's two
hardware threads, and which they are can change while it runs.

``--contended``: the reference's default (it chooses its threads as it runs, dem/chooser.py) against
told 1 and told 2 threads, and told 2 under the unbounded spin (``OMP_WAIT_POLICY=active``, the idle-core
policy before), at N ~ 1.1e4 and 9.7e4: on the idle machine, beside one other busy process started
before the run, and beside one started after its thread pool. Each variant is a fresh process (the
pool and its wait policy start as in a real run), repeats interleaved, medians and the spread of the
repeats printed.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))  # this tree's toolkit, not an installed one

import cores  # noqa: E402  (benchmarks/cores.py)
from toolkit import packing  # noqa: E402
from toolkit import scene as scene_mod  # noqa: E402
from toolkit.dem import jit  # noqa: E402
from toolkit.dem import layout as L  # noqa: E402
from toolkit.dem.solver import Simulation  # noqa: E402
from toolkit.packing import Particles  # noqa: E402

TARGETS = {"threads": 1.7, "ordering": 1.3, "bytes": 320, "slope": 1.05}


def machine() -> str:
    import numba

    try:   # the layer that started (numba's config may have been reloaded from the environment since)
        layer = numba.threading_layer()
    except ValueError:
        layer = f"{numba.config.THREADING_LAYER}, not started yet"
    return (f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores ({jit.free_cores()} free to this "
            f"process), {platform.processor() or platform.platform()}, python {platform.python_version()}, "
            f"numba {numba.__version__} (threading layer {layer}, OpenMP wait policy "
            f"{jit.WAIT_POLICY or 'chosen when the pool starts'})")


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} (1, 5, 15 min) on {os.cpu_count()} cores"


def tile_scene(base_dir: Path, k: int):
    """The column-collapse scene built from k x k tiles of one settled column; (scene, particles)."""
    from conftest import small_column

    tile_scene_ = small_column(base_dir / "tile")
    tile = packing.initial(tile_scene_)
    w = 0.033
    h = float((tile.y + tile.r).max()) + 0.0005
    xs, ys, rs = [], [], []
    for a in range(k):
        for b in range(k):
            xs.append(tile.x + a * w)
            ys.append(tile.y + b * h)
            rs.append(tile.r)
    p = Particles.at_rest(np.concatenate(xs), np.concatenate(ys), np.concatenate(rs))
    W, H = k * w, k * h
    raw = dict(tile_scene_.raw)
    raw["wall"] = [{"id": "floor", "points": [[-0.005, 0.0], [6 * W, 0.0]]},
                   {"id": "back", "points": [[0.0, 0.0], [0.0, 1.2 * H]]},
                   {"id": "gate", "points": [[W, 0.0], [W, 1.2 * H]]}]
    raw["packing"] = {"region": [[0.0, 0.0], [W, 0.0], [W, H], [0.0, H]], "radius": [0.001, 0.0015],
                      "settle": False}
    raw["domain"] = {"bounds": [[-0.02, -0.02], [6 * W + 0.02, 1.3 * H]]}
    return scene_mod.from_dict(raw, base_dir / "scene.toml"), p


def shuffled(p: Particles, seed: int = 0) -> Particles:
    k = np.random.default_rng(seed).permutation(len(p))
    return Particles(p.x[k], p.y[k], p.r[k], p.vx[k], p.vy[k], p.omega[k])


def time_steps(scene, parts, steps: int, threads: int, sort_every: int, every: int | None):
    """Wall time (s) of ``steps`` steps from release, a list build forced every ``every`` steps
    (None: only the builds the motion asks for); and the simulation."""
    sim = Simulation(scene, parts, threads=threads, sort_every=sort_every)
    sim.release()
    sim.step(1)  # JIT cache load and the first list build (and reordering), not timed
    chunk = every or steps
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        if every:
            sim.diag[L.D_NEED] = 1.0
        done += sim.step(min(chunk, steps - done))
    return time.perf_counter() - t0, sim


def measure(scene, parts, steps, repeats, variants, every):
    """Median flowing wall time per step of each variant (threads, sort_every, "input"/"shuffled"),
    and static of the first two, repeats interleaved; and the last simulation of the first variant."""
    flow = {v: [] for v in variants}
    static = {v: [] for v in variants}
    first = None
    for _ in range(repeats):
        for v in variants:
            threads, sort_every, which = v
            p = parts if which == "input" else shuffled(parts)
            wall, sim = time_steps(scene, p, steps, threads, sort_every, every)
            flow[v].append(wall / steps)
            if v in variants[:2]:
                static[v].append(time_steps(scene, p, steps, threads, sort_every, None)[0] / steps)
            if v == variants[0]:
                first = sim
            del sim
    return ({v: float(np.median(t)) for v, t in flow.items()},
            {v: float(np.median(t)) for v, t in static.items() if t}, first)


CONTENDED_KS = (6, 18)        # N ~ 1.1e4 and 9.7e4
CONTENDED_SECONDS = 5.0       # wall seconds of stepping timed in each child run
VARIANTS = ("1", "2", "auto", "2-active")  # threads told 1, told 2, left to choose; told 2 spinning on
ENVS = {"2-active": {"OMP_WAIT_POLICY": "active"}}  # the wait policy runout chose on idle cores before


def hog():
    """One other busy process (a pure-Python spin)."""
    import subprocess

    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def child(k: int, variant: str, seconds: float, late: bool) -> None:
    """One timed run in a fresh process (the OpenMP pool and its wait policy start as in a real run):
    ``seconds`` of stepping after the first step, a list build forced at the flowing rate; prints
    the particle-steps per second as JSON. ``late``: the other busy process starts after the pool
    (the machine was idle when the run chose its wait policy)."""
    import json

    with tempfile.TemporaryDirectory() as tmp:
        scene, parts = tile_scene(Path(tmp), k)
        sim = Simulation(scene, parts, threads=None if variant == "auto" else int(variant[0]))
        sim.release()
        sim.step(1)
        other = hog() if late else None
        try:
            if late:
                time.sleep(0.3)
            t0 = time.perf_counter()
            done = 0
            while time.perf_counter() - t0 < seconds:
                sim.diag[L.D_NEED] = 1.0
                done += sim.step(FLOW_INTERVAL)
            wall = time.perf_counter() - t0
        finally:
            if other is not None:
                other.kill()
                other.wait()
        print(json.dumps({"n": sim.n, "rate": sim.n * done / wall, "choice": sim.thread_choice(),
                          "policy": jit.WAIT_POLICY}))


FLOW_INTERVAL = 37   # steps between forced list builds: the rate the small column rebuilds at while it flows
MODES = ("idle", "busy", "late")  # no other work; one busy process from before the run; from after its start


def contended(repeats: int, seconds: float) -> None:
    """The reference's default threads against told 1 and told 2, on the idle machine, beside one
    other busy process started before the run and beside one started after it; each variant a fresh
    process, repeats interleaved."""
    import json
    import subprocess

    print(f"machine: {machine()}")
    print(cores.line())
    print(f"at start: {load()}")
    rates = {}
    for mode in MODES:
        other = hog() if mode == "busy" else None
        try:
            time.sleep(0.5 if other else 0.0)
            for k in CONTENDED_KS:
                for _ in range(repeats):
                    for v in VARIANTS:
                        out = subprocess.run([sys.executable, __file__, "--child",
                                              f"{k},{v},{seconds},{int(mode == 'late')}"],
                                             capture_output=True, text=True, check=True,
                                             env=dict(os.environ, **ENVS.get(v, {}))).stdout
                        got = json.loads(out.strip().splitlines()[-1])
                        rates.setdefault((mode, got["n"], v), []).append(got["rate"])
                        if v == "auto":
                            looks = " ".join(f"{x['chose']}({'/'.join(f'{u:.0f}' for u in x['us_per_step'].values())})"
                                             for x in got["choice"].get("last_looks", []))
                            print(f"  {mode} N = {got['n']}: auto ran {got['choice'].get('steps_on')} steps on "
                                  f"(threads), {got['rate']:.3e} p-steps/s, wait policy {got['policy']}; its looks chose "
                                  f"{looks} (us a step on {got['choice'].get('candidates')} threads)", flush=True)
        finally:
            if other is not None:
                other.kill()
                other.wait()
    print(f"\n{'machine':>8} {'N':>7} " + " ".join(f"{'threads ' + v:>13}" for v in VARIANTS)
          + f" {'auto/1':>7} {'auto/2':>7} {'2/1':>6} {'2-active/1':>10}   (median p-steps/s; spread = max/min of "
          f"the {repeats} repeats of each variant, in the order of the columns)")
    for mode in MODES:
        for n in sorted({key[1] for key in rates}):
            med = {v: float(np.median(rates[(mode, n, v)])) for v in VARIANTS}
            spread = " ".join(f"{max(rates[(mode, n, v)]) / min(rates[(mode, n, v)]):.2f}" for v in VARIANTS)
            print(f"{mode:>8} {n:>7} " + " ".join(f"{med[v]:>13.3e}" for v in VARIANTS)
                  + f" {med['auto'] / med['1']:>7.2f} {med['auto'] / med['2']:>7.2f} {med['2'] / med['1']:>6.2f}"
                  f" {med['2-active'] / med['1']:>10.2f}   spread {spread}")
    print("idle: no other work; busy: one other busy process started before the run; late: started after the run's "
          "thread pool (which chose its wait policy on idle cores)")
    print("targets: busy and late auto/1 >= 0.95 (the default never loses to one thread); idle auto/2 >= 0.95 (it "
          f"keeps the two-thread speed); idle 2/1 >= {TARGETS['threads']}; 2-active/1: the default runout had before (2 "
          "threads, the unbounded spin) against one thread")
    print(f"at end: {load()}")
    print(cores.line())   # the host may have moved this machine's cores meanwhile


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="N ~ 10^3, 10^4 and 10^5 only (a few minutes)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="the parallel figure's threads (default 2)")
    ap.add_argument("--contended", action="store_true",
                    help="the default threads against 1 and 2, idle and beside one busy process (~12 min)")
    ap.add_argument("--seconds", type=float, default=CONTENDED_SECONDS, help="timed seconds per --contended run")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        k, v, sec, late = args.child.split(",")
        return child(int(k), v, float(sec), late == "1")
    if args.contended:
        return contended(args.repeats, args.seconds)
    nthreads = jit.resolve_threads(args.threads)
    ks = [2, 6, 18] if args.quick else [2, 6, 18, 58]
    print(f"machine: {machine()}")
    print(cores.line())
    print(f"at start: {load()}")
    if nthreads < 2:
        print("note: only one thread can run here, so the parallel columns repeat the serial ones")
    rows, order_rows = [], []
    interval = None
    with tempfile.TemporaryDirectory() as tmp:
        for k in ks:
            scene, parts = tile_scene(Path(tmp) / f"k{k}", k)
            n = len(parts)
            steps = int(max(100, min(20000, (1e7 if args.quick else 3e7) / n)))
            if interval is None:  # the smallest column flows for the whole window: its natural rebuild rate
                _, sim = time_steps(scene, parts, steps, 1, 1, None)
                interval = max(int(round(steps / max(int(sim.diag[L.D_REBUILDS]) - 1, 1))), 1)
                print(f"rebuild interval while flowing (N = {n}, {steps} steps): every {interval} steps")
                del sim
            variants = [(1, 1, "input"), (nthreads, 1, "input")]
            if k == ks[-1]:
                variants += [(nthreads, 0, "input"), (nthreads, 0, "shuffled"), (nthreads, 1, "shuffled")]
            reps = args.repeats if n < 5e5 else 1
            flow, static, sim = measure(scene, parts, steps, reps, variants, interval)
            mem = sim.memory_bytes() / n
            rows.append((n, steps, flow[variants[0]], flow[variants[1]], static[variants[0]], static[variants[1]], mem,
                         sim.pp_start[-1] / n))
            r = rows[-1]
            print(f"N = {n:>8}: flowing {n / r[2]:.3e} p-steps/s on 1 thread, {n / r[3]:.3e} on {nthreads} "
                  f"({r[2] / r[3]:.2f}x); static {n / r[4]:.3e} / {n / r[5]:.3e}; {mem:.0f} B/particle; "
                  f"{load()}", flush=True)
            if k == ks[-1]:
                base = flow[(nthreads, 1, "input")]
                for v in variants[1:]:
                    order_rows.append((n, v, flow[v], base / flow[v]))
            del sim
    print(f"\nmachine: {machine()}")
    print(f"{'N':>9} {'steps':>6} {'flowing 1 thread':>17} {f'flowing {nthreads} threads':>19} {'speed-up':>9} "
          f"{'static 1':>10} {f'static {nthreads}':>10} {'B/particle':>11} {'pairs/particle':>15}")
    for n, steps, f1, fT, s1, sT, mem, ppp in rows:
        print(f"{n:>9} {steps:>6} {n / f1:>17.3e} {n / fT:>19.3e} {f1 / fT:>9.2f} {n / s1:>10.3e} {n / sT:>10.3e} "
              f"{mem:>11.0f} {ppp:>15.2f}")
    print("p-steps/s = particle-steps per second; flowing = a list build every "
          f"{interval} steps included; speed-up = {nthreads} threads over 1, same run")
    print(f"\nspatial ordering at N = {order_rows[0][0]} on {nthreads} threads (flowing):")
    for n, (th, every, which), t, ratio in order_rows:
        how = f"reordered every {every} build{'s' if every != 1 else ''}" if every else "never reordered"
        print(f"  {which:>8} input order, {how:<26} {n / t:.3e} p-steps/s  (reordered/this = {1 / ratio:.2f}x)")
    ns = np.array([r[0] for r in rows], float)
    slope = np.polyfit(np.log(ns), np.log([r[3] for r in rows]), 1)[0]
    big = [r for r in rows if r[0] >= 1e4]
    print(f"\nlog-log slope of flowing time per step against N ({nthreads} threads): {slope:.3f} "
          f"(target <= {TARGETS['slope']})")
    if big:
        worst = min(r[2] / r[3] for r in big)
        print(f"{nthreads} threads over 1 at N >= 10^4, flowing: {worst:.2f}x at worst "
              f"(target >= {TARGETS['threads']})")
    if nthreads > 1 and any(r[3] > r[2] for r in rows):
        print(f"warning: {nthreads} threads ran slower than 1 somewhere: the cores were busy with other work "
              "(see the load average); a parallel region then waits for a descheduled thread, so these "
              "parallel figures measure the machine's load, not the kernels")
    print(f"memory: {max(r[6] for r in rows):.0f} B/particle at most (target <= {TARGETS['bytes']})")
    shuffled_never = [t for n, v, t, _ in order_rows if v[1] == 0 and v[2] == "shuffled"]
    shuffled_sorted = [t for n, v, t, _ in order_rows if v[1] == 1 and v[2] == "shuffled"]
    if shuffled_never and shuffled_sorted:
        print(f"ordering at N = {order_rows[0][0]}, shuffled input: {shuffled_never[0] / shuffled_sorted[0]:.2f}x "
              f"(target >= {TARGETS['ordering']} at 10^6)")
    print(f"at end: {load()}")
    print(cores.line())   # the host may have moved this machine's cores meanwhile


if __name__ == "__main__":
    main()
