"""Reference DEM throughput: particle-steps per second and memory per particle against N.

    python benchmarks/throughput.py [--quick] [--repeats 3]

The column-collapse scene at N ~ 10^3 .. 10^6: one settled column (the shared packing of a small
column) tiled k x k into a wide block of the same aspect ratio, so every size has a dense, realistic
contact network; the gate is released and only the stepping is timed (the first step, with the JIT
cache load, is not). Prints the table, the log-log slope of time per step against N, and the
machine. Medians of several repeats (these machines are noisy). One core: the kernels are serial.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from toolkit import packing  # noqa: E402
from toolkit import scene as scene_mod  # noqa: E402
from toolkit.dem import layout as L  # noqa: E402
from toolkit.dem.solver import Simulation  # noqa: E402
from toolkit.packing import Particles  # noqa: E402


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


def measure(scene, parts, steps: int, repeats: int):
    """Median wall time (s) of ``steps`` steps from release, and the time (s) of one list rebuild."""
    times, rebuild = [], []
    for _ in range(repeats):
        sim = Simulation(scene, parts)
        sim.release()
        sim.step(1)  # JIT cache load and first list build, not timed
        t0 = time.perf_counter()
        sim.step(steps)
        times.append(time.perf_counter() - t0)
        k = 20
        t0 = time.perf_counter()
        for _ in range(k):  # the same steps with a rebuild forced before each
            sim.diag[L.D_NEED] = 1.0
            sim.step(1)
        rebuild.append((time.perf_counter() - t0) / k - times[-1] / steps)
    return float(np.median(times)), max(float(np.median(rebuild)), 0.0), sim


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="only N ~ 10^3 and 10^4 (a minute)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    ks = [2, 6] if args.quick else [2, 6, 18, 58]
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, {platform.processor() or ''}"
          f" python {platform.python_version()}; reference DEM on one core")
    print(f"{'N':>9} {'steps':>6} {'s/step':>10} {'particle-steps/s':>17} {'s/rebuild':>10} "
          f"{'flowing p-steps/s':>18} {'bytes/particle':>15} {'pairs/particle':>15} {'rebuilds':>8}")
    rows = []
    interval = None
    with tempfile.TemporaryDirectory() as tmp:
        for k in ks:
            scene, parts = tile_scene(Path(tmp), k)
            n = len(parts)
            steps = int(max(100, min(20000, 3e7 / n)))
            rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            wall, t_rebuild, sim = measure(scene, parts, steps, args.repeats if n < 5e5 else 1)
            per_step = wall / steps
            mem = sim.memory_bytes() / n
            if interval is None:  # the smallest column flows for long enough to show the rebuild rate
                interval = steps / max(int(sim.diag[L.D_REBUILDS]), 1)
            flowing = per_step + t_rebuild / interval
            rows.append((n, flowing))
            print(f"{n:>9} {steps:>6} {per_step:>10.3e} {n / per_step:>17.3e} {t_rebuild:>10.3e} "
                  f"{n / flowing:>18.3e} {mem:>15.0f} {sim.pp_start[-1] / n:>15.2f} "
                  f"{int(sim.diag[L.D_REBUILDS]):>8}", flush=True)
            del sim
            _ = rss0
    ns, ts = np.array(rows).T
    slope = np.polyfit(np.log(ns), np.log(ts), 1)[0]
    print(f"flowing = a step plus a list rebuild every {interval:.0f} steps (the rate of the smallest column, "
          "which flows for the whole timed window; larger ones are timed at the start of their collapse)")
    print(f"log-log slope of flowing time per step against N: {slope:.3f} (target <= 1.05)")
    at1e4 = [n / t for n, t in rows if 5e3 < n < 2e4]
    if at1e4:
        print(f"at N ~ 10^4, flowing: {at1e4[0]:.3g} particle-steps/s (target >= 2e7; LIGGGHTS 3.8 ~ 1e7 on this scene, "
              "shared/notes/liggghts-2d.md)")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(f"peak resident memory of this process: {peak / 2**20:.0f} MiB")


if __name__ == "__main__":
    main()
