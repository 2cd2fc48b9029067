"""What the epsd rolling spring costs the reference DEM per step, measured side by side.

    python benchmarks/rolling_cost.py [--repeats 5] [--steps 4000] [--tiles 2]

The column collapse tiled ``--tiles`` x ``--tiles`` with ``rolling_model = "epsd"``, run from release
for ``--steps`` steps twice per repeat (interleaved): once as it is, once with the kernels told to use
the constant torque instead (``prm[P_EPSD] = 0``: the same scene, step and contacts, only the rolling
law differs). Prints the medians and their ratio; the target (issue #24) is a ratio <= 1.15.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from toolkit.dem import layout as L  # noqa: E402
from toolkit.dem.solver import Simulation  # noqa: E402


def main(argv=None):
    from model_savings import changed, machine, side_by_side
    from throughput import tile_scene

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--tiles", type=int, default=2)
    args = ap.parse_args(argv)
    print(f"machine: {machine()}; reference DEM on one core; medians of {args.repeats} interleaved repeats")
    with tempfile.TemporaryDirectory() as tmp:
        sc, parts = tile_scene(Path(tmp), args.tiles)
        sc = changed(sc, material__rolling_model="epsd")

        def make(epsd):
            def build():
                s = Simulation(sc, parts, threads=1)
                assert s.prm[L.P_EPSD] == 1.0 and s.prm[L.P_MUR] > 0
                s.prm[L.P_EPSD] = 1.0 if epsd else 0.0
                return s
            return build
        t = side_by_side({"epsd": make(True), "constant": make(False)}, args.steps, args.repeats)
        print(f"scene: the column collapse tiled {args.tiles} x {args.tiles} (N = {len(parts)}), mu_r = "
              f"{sc.material.rolling_friction:g}, {args.steps} steps from release at dt = "
              f"{Simulation(sc, parts, threads=1).dt:.4g} s")
        for k, v in t.items():
            print(f"  {k:<9} {v:8.3f} s  ({v / args.steps / len(parts) * 1e9:6.1f} ns per particle-step)")
        print(f"per-step cost of the rolling spring: epsd / constant = {t['epsd'] / t['constant']:.3f} "
              f"(target <= 1.15)")


if __name__ == "__main__":
    main()
