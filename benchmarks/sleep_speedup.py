"""What sleeping grains buy on a whole run to rest: the reference with run.sleep off and on, from the
same state, side by side.

    python benchmarks/sleep_speedup.py [--sizes 6,18] [--rolling constant,epsd] [--threads 1] [--duration 4]

The scene is throughput.py's and contact_cost.py's: a settled small column tiled k x k (N ~ 1.1e4 at
k = 6, 9.7e4 at k = 18; a block of aspect ratio about 3), its tiles come down onto each other under the
closed gate. From that one state both variants release the gate and run to rest (the rest rule every
run uses, at most --duration s) through the reference's own run loop (frames every 0.05 s, the energy
series, every guard). The two variants run **at the same time**, each in its own process on --threads
threads, so what else the machine does slows both alike; on a 2-core machine, one thread each.

Then, from that state, the pile brought to rest with sleep on: the cost of one step asleep and, all
grains woken, awake (one after the other, in one process).

Printed per size: each variant's wall time of the run loop, steps, steps to rest, the speed-up, the
grains asleep at the end, the share of full steps (every contact computed), and for scale the run's
front: the x below which 95 % of the mass lies (one packing, for scale, not a verdict; the verdicts over
8 packings are docs/reference-dem.md's sleep sweep). The machine and its load are printed.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

OUT_EVERY = 0.05   # s between frames, as the templates write them
REST_STEPS = 3000  # steps timed on the pile at rest


def child(folder: str, sleep: str, threads: str, duration: str, rolling: str) -> None:
    """One variant's whole run from the state in ``folder``; prints its record as JSON."""
    import os

    os.environ["RUNOUT_THREADS"] = threads
    from toolkit import metrics, physics, results
    from toolkit import scene as scene_mod
    from toolkit.dem.solver import Simulation
    from toolkit.engines.base import RunWriter
    from toolkit.engines.ref import run_simulation
    from toolkit.particles import Particles

    folder = Path(folder)
    sc = scene_mod.load(folder / f"scene-{rolling}.toml")
    raw = {k: dict(v) if isinstance(v, dict) else v for k, v in sc.raw.items()}
    raw["run"] = {**raw.get("run", {}), "duration": float(duration), "output_interval": OUT_EVERY,
                  "sleep": sleep == "on"}
    sc = scene_mod.from_dict(raw, folder / f"scene-{rolling}.toml")
    a = np.load(folder / "grains.npz")
    parts = Particles(a["x"], a["y"], a["r"], a["vx"], a["vy"], a["w"])
    out = folder / f"run-{rolling}-{sleep}"
    sim = Simulation(sc, parts, threads=int(threads))
    t0 = time.perf_counter()
    info = run_simulation(sc, parts, RunWriter(out, sc, "ref", "bench", 1), progress=False, sim=sim)
    wall = time.perf_counter() - t0
    p = results.read(out).final
    q95 = float(metrics.mass_quantile(p.x, physics.mass(sc, p.r), 0.95))
    print(json.dumps({"sleep": sleep, "n": sim.n, "wall": wall, "loop": info["wall_seconds"], "steps": info["steps"],
                      "stop": info["stop"], "t": info["simulated_time"], "sleep_record": info.get("sleep"),
                      "front_q95": q95}))


def resting(folder: str, threads: str, rolling: str) -> None:
    """The cost of a step once the pile has come to rest: sleep on from the released state until its
    kinetic energy is a 1e-5th of its peak and no more grains fall asleep (or 4e5 steps), then
    REST_STEPS steps timed with sleep on and, from the same state with every grain woken, with sleep
    off; prints the record as JSON."""
    import os

    os.environ["RUNOUT_THREADS"] = threads
    from toolkit import scene as scene_mod
    from toolkit.dem import layout as L
    from toolkit.dem.solver import Simulation
    from toolkit.particles import Particles

    folder = Path(folder)
    sc = scene_mod.load(folder / f"scene-{rolling}.toml")
    a = np.load(folder / "grains.npz")
    parts = Particles(a["x"], a["y"], a["r"], a["vx"], a["vy"], a["w"])
    sim = Simulation(sc, parts, threads=int(threads), sleep=True)
    sim.release()
    sim.step(1)
    before, peak = -1, 0.0
    while sim.steps < 400_000:
        sim.step(10_000)
        peak = max(peak, sim.kinetic_energy())
        # come down (its kinetic energy a 1e-5th of its peak), and no grain fell asleep in the last window
        if sim.kinetic_energy() < 1e-5 * peak and sim.asleep() == before:
            break
        before = sim.asleep()
    snap = sim.snapshot()
    out = {"n": sim.n, "steps": sim.steps, "asleep": sim.asleep()}
    for sleep in (True, False):
        b = Simulation(sc, parts, threads=int(threads), sleep=sleep)
        b.restore(snap)
        if not sleep:
            b.prm[L.P_SLEEP] = 0.0
            b.prm[L.P_FULL] = 1.0
            b.iw[L.SLEEP][:b.n] = 0
        b.step(100)
        t0 = time.perf_counter()
        b.step(REST_STEPS)
        out["us_" + ("on" if sleep else "off")] = (time.perf_counter() - t0) / REST_STEPS * 1e6
        if sleep:
            nrank = int(b.iprm[L.I_NRANK])
            out["dormant"] = int(np.count_nonzero(b.iw[L.CNT_W][:nrank] == 1)) if b.prm[L.P_MARKED] else None
    print(json.dumps(out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="6,18", help="tiles across, k (N ~ 300 k^2; default 6,18)")
    ap.add_argument("--threads", default="1", help="threads of each variant (default 1: two variants, two cores)")
    ap.add_argument("--duration", default="4", help="run.duration (s): the runs stop at rest before it")
    ap.add_argument("--rolling", default="constant,epsd",
                    help="rolling laws (default both: the constant torque has no static regime, the spring has)")
    ap.add_argument("--child", nargs=5, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return resting(args.child[0], args.child[2], args.child[4]) if args.child[1] == "rest" else child(*args.child)
    from contact_cost import scene_folder
    from throughput import load, machine

    print(f"machine: {machine()}")
    print(f"at start: {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        for k in (int(s) for s in args.sizes.split(",")):
            folder = Path(tmp) / f"k{k}"
            folder.mkdir()
            n = scene_folder(folder, k)
            for rolling in args.rolling.split(","):
                one(folder, n, rolling, args, tmp)
    print(f"at end: {load()}")


def one(folder, n, rolling, args, tmp):
    """Sleep off and on, at the same time, from the state in ``folder``; their lines printed."""
    procs = {v: subprocess.Popen([sys.executable, __file__, "--child", str(folder), v, args.threads,
                                  args.duration, rolling], stdout=subprocess.PIPE, text=True, cwd=tmp)
             for v in ("off", "on")}
    rec = {}
    for v, proc in procs.items():
        out, _ = proc.communicate()
        if proc.returncode:
            raise SystemExit(f"the sleep-{v} run failed (exit {proc.returncode})")
        rec[v] = json.loads(out.strip().splitlines()[-1])
    off, on = rec["off"], rec["on"]
    sl = on["sleep_record"] or {}
    print(f"N = {n}, rolling {rolling}: sleep off {off['loop']:.1f} s ({off['steps']} steps, {off['stop']} at {off['t']:.3g} s), "
          f"on {on['loop']:.1f} s ({on['steps']} steps, {on['stop']} at {on['t']:.3g} s): "
          f"speed-up {off['loop'] / on['loop']:.2f}x (target >= 3 at 10^5)", flush=True)
    print(f"  sleep on: {sl.get('full_steps')} full steps of {sl.get('of_steps')}, "
          f"{sl.get('asleep_at_end')} of {n} grains asleep at the end; front_q95 {off['front_q95']:.4g} m off, "
          f"{on['front_q95']:.4g} m on (one packing: scale, not a verdict)", flush=True)
    rest = subprocess.run([sys.executable, __file__, "--child", str(folder), "rest", args.threads, args.duration,
                           rolling], capture_output=True, text=True, cwd=tmp, check=True).stdout
    r = json.loads(rest.strip().splitlines()[-1])
    dormant = "" if r["dormant"] is None else f", {r['dormant']} ranks passed over whole"
    print(f"  at rest ({r['steps']} steps in, {r['asleep']} of {r['n']} asleep{dormant}): {r['us_on']:.0f} us a step "
          f"asleep against {r['us_off']:.0f} us awake ({r['us_off'] / r['us_on']:.2f}x), {args.threads} thread(s), "
          "one after the other", flush=True)


if __name__ == "__main__":
    main()
