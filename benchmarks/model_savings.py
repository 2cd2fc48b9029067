"""Model only what a scene needs: what each saving of the reference DEM buys, measured side by side.

    python benchmarks/model_savings.py [--repeats 3] [--steps 5000]

Each line compares the reference DEM with a saving on and off on the same scene and particles
(medians of interleaved repeats; the ratio is measured in the same run):

* rotation off when there is no friction (no torque can act): the default (prm[P_ROTATION] = 0) against
  forcing prm[P_ROTATION] = 1 on the same frictionless column;
* the dashpot off when damping = "none": P_C0 = 0 against P_C0 = 1e-300 (the same trajectory, but the
  dashpot term is evaluated for every contact);
* wall checks far from walls: the column with 4000 extra wall segments far away against without them
  (walls live in a static grid, so segments far from every grain cost nothing per step);
* frames nobody asked for: a run writing one frame at the end against one every 5 ms;
* stopping at rest: run.stop_when_kinetic_below = 1e-4 against a fixed run.duration;
* the spline segmentation: the segments `runout check` reports for the spline-slope template against the
  uniform cut that meets the same tolerance, and whether any single vertex could be dropped.
"""
from __future__ import annotations

import argparse
import copy
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from toolkit import scene as scene_mod  # noqa: E402
from toolkit.dem import layout as L  # noqa: E402
from toolkit.dem.solver import Simulation  # noqa: E402
from toolkit.geometry import ParametricSpline, chord_error, cut_by_tolerance, cut_uniform  # noqa: E402

TEMPLATE = ROOT / "toolkit" / "templates" / "spline-slope" / "scene.toml"


def machine() -> str:
    return (f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
            f"{platform.processor() or platform.platform()}, python {platform.python_version()}")


def changed(sc, **kv):
    raw = copy.deepcopy(sc.raw)
    for key, val in kv.items():
        table, k = key.split("__")
        raw.setdefault(table, {})[k] = val
    return scene_mod.from_dict(raw, sc.path)


def time_steps(make, steps, repeats):
    """Median wall time (s) of ``steps`` steps from release of the Simulation ``make()`` returns."""
    out = []
    for _ in range(repeats):
        sim = make()
        sim.release()
        sim.step(1)
        t0 = time.perf_counter()
        sim.step(steps)
        out.append(time.perf_counter() - t0)
    return out


def side_by_side(pairs, steps, repeats):
    """{label: [times]} for the makers in ``pairs`` (label -> make), repeats interleaved."""
    got = {k: [] for k in pairs}
    for _ in range(repeats):
        for k, make in pairs.items():
            got[k] += time_steps(make, steps, 1)
    return {k: float(np.median(v)) for k, v in got.items()}


def report(title, times, base, saved, unit="s", extra=""):
    t0, t1 = times[base], times[saved]
    print(f"{title:<44} {base}: {t0:8.3f} {unit}   {saved}: {t1:8.3f} {unit}   saving x{t0 / t1:5.2f}  {extra}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=5000)
    args = ap.parse_args(argv)
    from throughput import tile_scene

    print(f"machine: {machine()}; reference DEM on one core; medians of {args.repeats} interleaved repeats")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sc, parts = tile_scene(tmp, 2)
        n = len(parts)
        print(f"scene: the column collapse tiled 2 x 2 (N = {n}), {args.steps} steps from release\n")

        # rotation
        fl = changed(sc, material__friction=0.0, material__wall_friction=0.0, material__rolling_friction=0.0)

        def rot(force):
            def make():
                s = Simulation(fl, parts)
                assert s.prm[L.P_ROTATION] == 0.0
                if force:
                    s.prm[L.P_ROTATION] = 1.0
                return s
            return make
        t = side_by_side({"rotation forced on": rot(True), "rotation off": rot(False)}, args.steps, args.repeats)
        report("no friction: rotation skipped", t, "rotation forced on", "rotation off", "s")

        # dashpot
        nd = changed(sc, material__damping="none")

        def dash(on):
            def make():
                s = Simulation(nd, parts)
                assert s.prm[L.P_C0] == 0.0
                if on:
                    s.prm[L.P_C0] = 1e-300
                return s
            return make
        t = side_by_side({"dashpot evaluated": dash(True), "dashpot off": dash(False)}, args.steps, args.repeats)
        report('damping = "none": dashpot skipped', t, "dashpot evaluated", "dashpot off")

        # walls far away
        raw = copy.deepcopy(sc.raw)
        (xmin, ymin), (xmax, ymax) = raw["domain"]["bounds"]
        far_x = np.linspace(xmax - 0.45 * (xmax - xmin), xmax - 0.01, 4001)
        far_y = ymin + 0.5 * (ymax - ymin) + 0.002 * np.sin(far_x * 3000)
        raw["slope"] = raw.get("slope", []) + [{"id": "far", "kind": "polyline",
                                                "points": [[float(a), float(b)] for a, b in zip(far_x, far_y)]}]
        far = scene_mod.from_dict(raw, sc.path)
        t = side_by_side({"+4000 far segments": lambda: Simulation(far, parts), "without": lambda: Simulation(sc, parts)},
                         args.steps, args.repeats)
        report("wall segments far from every grain", t, "+4000 far segments", "without",
               extra="(~1.0 = they cost nothing per step)")

        # frames
        dur = args.steps * Simulation(sc, parts).dt
        many = changed(sc, run__duration=dur, run__output_interval=0.005, run__stop_when_kinetic_below=0.0)
        few = changed(sc, run__duration=dur, run__output_interval=10 * dur, run__stop_when_kinetic_below=0.0)
        got = {"a frame every 5 ms": [], "one frame": []}
        for rep in range(args.repeats):
            for lab, s in (("a frame every 5 ms", many), ("one frame", few)):
                t0 = time.perf_counter()
                Simulation(s, parts).run(tmp / f"frames-{rep}-{lab[:3]}", progress=False)
                got[lab].append(time.perf_counter() - t0)
        t = {k: float(np.median(v)) for k, v in got.items()}
        nfr = len(list((tmp / "frames-0-a f" / "frames").glob("*.vtu")))
        report("frames nobody asked for", t, "a frame every 5 ms", "one frame", extra=f"({nfr} frames vs 2)")

        # stopping at rest
        rest = changed(sc, run__duration=2.5, run__stop_when_kinetic_below=1e-4)
        fixed = changed(sc, run__duration=2.5, run__stop_when_kinetic_below=0.0)
        t0 = time.perf_counter()
        a = Simulation(rest, parts).run(None, progress=False)
        ta = time.perf_counter() - t0
        t0 = time.perf_counter()
        b = Simulation(fixed, parts).run(None, progress=False)
        tb = time.perf_counter() - t0
        fa, fb = a["runout"]["front_x_deposit"], b["runout"]["front_x_deposit"]
        report("stop at rest vs the fixed 2.5 s", {"fixed": tb, "at rest": ta}, "fixed", "at rest",
               extra=f"(stopped at {a['simulated_time']:.3g} s; deposit front {fa:.4f} vs {fb:.4f} m, "
                     f"{abs(fa - fb) / fb:.2%} apart)")

    # segments
    print()
    tpl = scene_mod.load(TEMPLATE)
    for c in tpl.slope:
        if c.kind == "polyline" or c.tolerance is None:
            continue
        sp = ParametricSpline(np.asarray(c.points, float), kind=c.kind)
        ts = cut_by_tolerance(sp, c.tolerance)
        err = chord_error(sp, ts)
        nu = 1
        while chord_error(sp, cut_uniform(sp, nu)) > c.tolerance:
            nu += 1
        droppable = sum(chord_error(sp, np.delete(ts, k)) <= c.tolerance for k in range(1, len(ts) - 1))
        print(f"{c.kind} '{c.id}' of the spline-slope template, tolerance {c.tolerance:g} m: {len(ts) - 1} segments "
              f"(chord error {err:.3g} m); a uniform cut needs {nu} to meet it; vertices that could be dropped "
              f"alone while still meeting it: {droppable}")
    out = subprocess.run([sys.executable, "-m", "toolkit", "check", str(TEMPLATE)], capture_output=True, text=True)
    line = next((ln for ln in out.stdout.splitlines() if re.search(r"\bslope\b.*segments", ln)), out.stdout[-200:])
    print(f"`runout check` says: {line.strip()}")


if __name__ == "__main__":
    main()
