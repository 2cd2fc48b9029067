"""Statics of the epsd rolling law: does a 0.04 m layer stand on a 20-degree slope in every engine?

    python benchmarks/statics_layer.py [--engines ref,liggghts,lammps,yade] [--duration 5] [-o DIR]

The layer: the friction-drop template's slope and material (friction 0.5, wall friction 0.9), rolling
friction ``--mu-r`` (0.4) with ``rolling_model = "epsd"``, 0.04 m thick (measured vertically) over its
middle, with a back face rising gently from the slope and a front face at 30 degrees (a layer cut off
square at its ends slumps at the ends first, whatever the rolling law). The packing is generated and
settled by the reference, then run there for ``--prepare`` s (0.5) so that the layer finds its own
equilibrium (a settled packing restarts with no spring loaded; its marginal front slumps once, by
about 0.7 mean diameters, then stands); that state is every engine's start. Each engine then runs
``--duration`` s with no release, and the mass centre's largest distance from its start is printed,
in mean diameters (the issue's bound: 0.1). The same packing with the constant torque is run in the
reference for contrast.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from toolkit import engines, physics, results  # noqa: E402
from toolkit import scene as scene_mod  # noqa: E402

TEMPLATE = ROOT / "toolkit" / "templates" / "friction-drop" / "scene.toml"
TAN20 = 0.364


def layer_region(thick=0.04, back=0.08, top_end=0.24, front_deg=30.0):
    """The layer's outline (m): along the slope y = 0.364 (1 - x) from x = back, a horizontal back face,
    a top parallel to the slope, a front face at front_deg."""
    ys = lambda x: TAN20 * (1.0 - x)  # noqa: E731
    top_start = back + thick / TAN20
    toe = top_end + thick / (math.tan(math.radians(front_deg)) - TAN20)
    return [(back, ys(back)), (toe, ys(toe)), (top_end, ys(top_end) + thick), (top_start, ys(top_start) + thick)]


def scene_text(mu_r, model, duration, packing, interval):
    s = TEMPLATE.read_text()
    s = re.sub(r"rolling_model = .*?\n(?=\S)", "", s, flags=re.S)
    s = re.sub(r"rolling_friction = 0\.6.*?\n(?=\S)", f'rolling_friction = {mu_r}\nrolling_model = "{model}"\n',
               s, flags=re.S)
    s = re.sub(r"\[packing\].*?\n\[release\]", "[packing]\n" + packing + "\n\n[release]", s, flags=re.S)
    # no release within the run: the friction drop comes at its very end
    s = re.sub(r"\nat = [^\n]*", f"\nat = {duration * 0.999!r}", s)
    s = re.sub(r"\nduration = [^\n]*", f"\nduration = {duration!r}", s)
    s = re.sub(r"\nstop_when_kinetic_below = [^\n]*", "\nstop_when_kinetic_below = 0.0", s)
    s = re.sub(r"\noutput_interval = [^\n]*", f"\noutput_interval = {interval!r}", s)
    return s.replace('name = "friction-drop"', 'name = "statics-layer"')


def centre_drift(run_dir, sc, before):
    """Largest distance (m) of the mass centre from its first frame over the frames before ``before`` s,
    and the mean diameter (m)."""
    res = results.read(run_dir)
    cs, d = [], None
    for t, path in res.frames:
        if t >= before:
            break
        p, _ = results.read_frame(path)
        m = physics.mass(sc, p.r)
        cs.append(((m * p.x).sum() / m.sum(), (m * p.y).sum() / m.sum()))
        d = 2.0 * float(np.mean(p.r)) if d is None else d
    cs = np.asarray(cs)
    return float(np.hypot(*(cs - cs[0]).T).max()), d, res.status


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--engines", default="ref,liggghts,lammps,yade")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--prepare", type=float, default=0.5)
    ap.add_argument("--mu-r", type=float, default=0.4)
    ap.add_argument("-o", "--out", default=None, help="keep the runs here (default: a temporary folder)")
    args = ap.parse_args(argv)
    from model_savings import machine

    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.out) if args.out else Path(tmp)
        prep = base / "prepare"
        prep.mkdir(parents=True, exist_ok=True)
        region = "[" + ", ".join(f"[{x:.4f}, {y:.4f}]" for x, y in layer_region()) + "]"
        packing = f"region = {region}\nradius = [0.0010, 0.0015]\nseed = 1\nsettle = true"
        (prep / "scene.toml").write_text(scene_text(args.mu_r, "epsd", args.prepare + 0.01, packing, 0.05))
        sc = scene_mod.load(prep / "scene.toml")
        engines.simulate("ref", sc, prep / "run", progress=False)
        t, path = results.read(prep / "run").frames[-2]
        p, _ = results.read_frame(path)
        rows = "x,y,r\n" + "".join(f"{float(x)!r},{float(y)!r},{float(r)!r}\n" for x, y, r in zip(p.x, p.y, p.r))
        print(f"layer: {len(p.r)} grains, mu_r = {args.mu_r:g}, settled by the reference then run {t:.3g} s to "
              f"its own equilibrium; each engine runs {args.duration:g} s from there")
        cases = [(e, "epsd") for e in args.engines.split(",")] + [("ref", "constant")]
        for engine, model in cases:
            folder = base / f"{engine}-{model}"
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "particles.csv").write_text(rows)
            (folder / "scene.toml").write_text(scene_text(args.mu_r, model, args.duration, 'file = "particles.csv"',
                                                          args.duration / 20))
            s = scene_mod.load(folder / "scene.toml")
            why = engines.get(engine).unavailable()
            if why is not None:
                print(f"  {engine:<9} {model:<9} skipped: {why}")
                continue
            t0 = time.perf_counter()
            try:
                engines.simulate(engine, s, folder / "run", progress=False)
            except Exception as exc:  # an engine that fails is reported, the others still run
                print(f"  {engine:<9} {model:<9} failed: {exc}")
                continue
            drift, dmean, status = centre_drift(folder / "run", s, args.duration * 0.999)
            print(f"  {engine:<9} {model:<9} {status}: centre moved at most {drift:.3g} m = {drift / dmean:.3g} "
                  f"mean diameters in {args.duration:g} s ({time.perf_counter() - t0:.0f} s wall)", flush=True)


if __name__ == "__main__":
    main()
