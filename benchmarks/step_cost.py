"""Where the steps of a sleeping run go: ``python benchmarks/step_cost.py FOLDER [--at 0.2,0.6,1.0]``.

    python benchmarks/large_run.py --engine ref --grains 1e5 --out DIR
    python benchmarks/step_cost.py DIR --at 0.2,0.6,1.0 [--steps 600]

FOLDER holds a settled scene (``scene.toml`` and the grains it names), as ``large_run.py --engine ref``
leaves it. The scene is released as ``runout run`` releases it and run to each time of ``--at``; there
``--steps`` single steps are timed one by one, each classed by what the kernels did in it:

* **plain**: the awake grains and their contacts only (run.sleep's sleepers left out);
* **full**: every contact computed, the sleepers changed (every ``sleep_rule.steps`` steps, and the
  step after a wake was asked for anywhere);
* **build**: the pair and wall lists rebuilt (a grain moved half the skin), every grain's;
* **full+build**: both.

For each class: the steps, the median wall time of one, and its share of the sampled time. What a step
of each kind costs against a plain one says which part of the work still grows with the grains that
sleep. The numbers are wall time on this machine, beside whatever else runs on it: the load is printed.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

KINDS = ("plain", "full", "build", "full+build")


def sample(sim, steps: int) -> dict:
    """``steps`` single steps of ``sim``, timed: {kind: [seconds of each step]}."""
    from toolkit.dem import layout as L

    out: dict = {k: [] for k in KINDS}
    for _ in range(steps):
        builds, fulls = sim.diag[L.D_REBUILDS], sim.diag[L.D_FULLSTEPS]
        t = time.perf_counter()
        sim.step(1)
        took = time.perf_counter() - t
        built, full = sim.diag[L.D_REBUILDS] > builds, sim.diag[L.D_FULLSTEPS] > fulls
        out["full+build" if built and full else "build" if built else "full" if full else "plain"].append(took)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", help="a folder holding a settled scene.toml (large_run.py --engine ref --out)")
    ap.add_argument("--at", default="0.2,0.6,1.0", help="simulated times (s) to sample at, comma-separated")
    ap.add_argument("--steps", type=int, default=600, help="single steps timed at each time")
    args = ap.parse_args(argv)
    try:
        times = sorted(float(t) for t in args.at.split(","))
    except ValueError:
        ap.error(f"--at {args.at!r}: simulated times in s, comma-separated")
    if args.steps < 1 or not times or times[0] < 0.0:
        ap.error("--steps must be at least 1 and --at times not negative")
    path = Path(args.folder) / "scene.toml"
    if not path.is_file():
        ap.error(f"{path}: no scene here (make one with large_run.py --engine ref --out {args.folder})")
    from throughput import load, machine

    from toolkit import packing
    from toolkit import scene as scene_mod
    from toolkit.dem.solver import Simulation

    sc = scene_mod.load(path)
    sim = Simulation(sc, packing.initial(sc, progress=False))
    if sim.sleep_rule is None:
        ap.error(f"{path}: run.sleep is off: there is no sleeper to leave out")
    print(f"machine: {machine()}")
    print(f"at start: {load()}")
    print(f"scene: {path.parent.name}/scene.toml, {sim.n} grains, dt {sim.dt:.3g} s, "
          f"a full step every {sim.sleep_rule.steps} steps and after a wake; {args.steps} single steps timed at each time")
    sim.release()
    for t_at in times:
        t0 = time.perf_counter()
        sim.step(max(int(round((t_at - sim.t) / sim.dt)), 0))
        reach = time.perf_counter() - t0
        awake = sim.n - sim.asleep()
        took = sample(sim, args.steps)
        total = sum(sum(v) for v in took.values())
        plain = float(np.median(took["plain"])) if took["plain"] else float("nan")
        print(f"t = {t_at:.2f} s ({reach:.0f} s to reach it): {awake} of {sim.n} grains awake "
              f"({100.0 * awake / sim.n:.0f} %); {args.steps} steps in {total:.2f} s")
        for k in KINDS:
            v = took[k]
            if v:
                med = float(np.median(v))
                print(f"  {k:10s} {len(v):5d} steps, {1e3 * med:8.3f} ms each (median; {med / plain:5.2f} plain steps), "
                      f"{100.0 * sum(v) / total:5.1f} % of the time")
    print(f"at end: {load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
