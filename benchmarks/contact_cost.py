"""The contact law's cost: nanoseconds per contact of the reference's contact pass, this tree against
another revision of it, measured side by side in one run.

    python benchmarks/contact_cost.py [--against REV] [--sizes 6,18] [--repeats 5] [--rolling constant,epsd]

The scene is throughput.py's: a settled small column tiled k x k (N ~ 1.1e4 at k = 6, 9.7e4 at k = 18),
its gate closed, stepped by this tree until the tiles have come down onto each other (1.4 pair
contacts a grain, or SETTLE_MAX steps); each timed process starts from that state and takes STIR steps to load its
springs. Then only the contact pass is timed (pairs and walls, forces at the present state, no list
build, no step), on one thread, in a fresh process per variant and repeat, the trees interleaved;
medians and the spread (max/min) of the repeats are printed, with the ratio of the two trees'
medians. ``--against REV`` extracts that revision's ``toolkit/`` with ``git archive`` into a temporary
folder (default: HEAD, so a change in the working tree is measured against the last commit).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SETTLE = 4000   # steps between looks at whether the tiles, stacked 0.5 mm apart, have come down
SETTLE_MAX = 40000
STIR = 50       # steps of each timed process before timing: its springs loaded
PASSES = 200    # contact passes per timing


def child(tree: str, folder: str, rolling: str) -> None:
    """Time the contact pass of the scene in ``folder`` with the toolkit of ``tree``; print JSON."""
    sys.path.insert(0, tree)
    os.environ["RUNOUT_THREADS"] = "1"
    from toolkit import scene as scene_mod
    from toolkit.dem import layout as L
    from toolkit.dem.solver import Simulation
    from toolkit.particles import Particles

    sc = scene_mod.load(Path(folder) / f"scene-{rolling}.toml")
    a = np.load(Path(folder) / "grains.npz")
    sim = Simulation(sc, Particles(a["x"], a["y"], a["r"], a["vx"], a["vy"], a["w"]), threads=1)
    sim.step(STIR)
    sim.build_lists()
    sim.evaluate_forces(rebuild=False)   # compiled and warm
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(PASSES // 5):
            sim.evaluate_forces(rebuild=False)
        times.append((time.perf_counter() - t0) / (PASSES // 5))
    nc = sim.iw[L.CONTACTS].astype(np.int64)
    pairs = int(sim.sacc[:int(sim.iprm[L.I_NSTRIP]), L.S_TOUCH].sum())
    walls = int(nc.sum()) - 2 * pairs
    print(json.dumps({"n": sim.n, "pass": float(min(times)), "contacts": pairs + walls,
                      "listed": int(sim.pp_start[-1]), "tree": tree}))


def scene_folder(folder: Path, k: int) -> int:
    """Write the tiled column (its scene with each rolling law, and its grains) into folder; N."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    sys.path.insert(0, str(ROOT))
    from throughput import tile_scene

    from toolkit.engines.codegen import toml_text

    from toolkit.dem.solver import Simulation

    sc, parts = tile_scene(folder, k)
    from toolkit.dem import layout as L

    sim = Simulation(sc, parts)
    # the tiles come down onto each other (a taller stack takes longer): until 1.4 pair contacts a grain
    while sim.steps < SETTLE_MAX:
        sim.step(SETTLE)
        if sim.sacc[:int(sim.iprm[L.I_NSTRIP]), L.S_TOUCH].sum() >= 1.4 * sim.n:
            break
    touch = sim.sacc[:int(sim.iprm[L.I_NSTRIP]), L.S_TOUCH].sum()
    print(f"N = {sim.n}: the tiles came down in {sim.steps} steps ({touch / sim.n:.2f} pair contacts a grain)", flush=True)
    parts, _ = sim.particles()
    for rolling in ("constant", "epsd"):
        raw = {key: dict(v) if isinstance(v, dict) else v for key, v in sc.raw.items()}
        raw["material"]["rolling_model"] = rolling
        (folder / f"scene-{rolling}.toml").write_text(toml_text(raw))
    np.savez(folder / "grains.npz", x=parts.x, y=parts.y, r=parts.r, vx=parts.vx, vy=parts.vy, w=parts.omega)
    return len(parts)


def extract(rev: str, into: Path) -> Path:
    """The toolkit of revision rev, extracted into ``into``; that tree's root."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "toolkit"], capture_output=True, check=True).stdout
    into.mkdir(parents=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", default="HEAD", help="the revision to compare with (default HEAD)")
    ap.add_argument("--sizes", default="6,18", help="tiles across, k (N ~ 300 k^2; default 6,18)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rolling", default="constant,epsd", help="rolling laws to time (default both)")
    ap.add_argument("--child", nargs=3, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(*args.child)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from throughput import load, machine

    print(f"machine: {machine()}")
    print(f"at start: {load()}")
    rollings = args.rolling.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        old = extract(args.against, Path(tmp) / "old")
        trees = {"this tree": str(ROOT), args.against: str(old)}
        rows = []
        for k in (int(s) for s in args.sizes.split(",")):
            folder = Path(tmp) / f"k{k}"
            folder.mkdir()
            n = scene_folder(folder, k)
            for rolling in rollings:
                got = {name: [] for name in trees}
                info = {}
                for rep in range(args.repeats):
                    # the order alternates: the first process of a pair met a different cache and clock
                    for name, tree in list(trees.items())[::1 if rep % 2 == 0 else -1]:
                        out = subprocess.run([sys.executable, __file__, "--child", tree, str(folder), rolling],
                                             capture_output=True, text=True, check=True, cwd=tmp).stdout
                        rec = json.loads(out.strip().splitlines()[-1])
                        got[name].append(rec["pass"])
                        info[name] = rec
                med = {name: float(np.median(t)) for name, t in got.items()}
                spread = {name: max(t) / min(t) for name, t in got.items()}
                c = info["this tree"]["contacts"]
                rows.append((n, rolling, c, info["this tree"]["listed"], med, spread))
                print(f"N = {n}, rolling {rolling}: " + ", ".join(
                    f"{name} {med[name] * 1e6:.0f} us ({med[name] / info[name]['contacts'] * 1e9:.1f} ns/contact, "
                    f"spread {spread[name]:.2f})" for name in trees) + f"; {load()}", flush=True)
    print(f"\nmachine: {machine()}")
    print(f"{'N':>7} {'rolling':>9} {'contacts':>9} {'listed':>8} {'this tree ns/c':>15} "
          f"{args.against + ' ns/c':>15} {'speed-up':>9}")
    for n, rolling, c, listed, med, spread in rows:
        print(f"{n:>7} {rolling:>9} {c:>9} {listed:>8} {med['this tree'] / c * 1e9:>15.1f} "
              f"{med[args.against] / c * 1e9:>15.1f} {med[args.against] / med['this tree']:>9.2f}")
    print("ns/c: the contact pass's time (pairs and walls, one thread, median of the repeats' best of five) per "
          "contact in it; speed-up: the other revision's time over this tree's, same run (target >= 1.3)")
    print(f"at end: {load()}")


if __name__ == "__main__":
    main()
