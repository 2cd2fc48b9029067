"""One large run on several processes: a >= 10^5-grain spline-slope flow under LIGGGHTS -np 1 and -np 2.

    python benchmarks/large_run.py [--scale 10.7] [--steps 400] [--repeats 1] [--out DIR]

The spline-slope template with its whole geometry (its built slope segments, walls, release region,
domain; segments longer than 0.2 m cut, which LIGGGHTS' mesh needs; the gate open from t = 0) scaled by
``--scale`` and the same grains, so about 886 x scale^2 grains (10.7: ~1.0e5), from the generated
packing (no settling: settling 10^5 grains takes hours on one core, and the window measures stepping
only); a bounded window of ``--steps`` steps, no stop at rest, two frames.
Reported per process count: LIGGGHTS' own loop time ("Loop time", result.json liggghts_loop_seconds),
particle-steps per second, the speed-up against -np 1 measured in the same run, and the load
imbalance of LIGGGHTS' static decomposition: the largest over the mean particles per process
(LIGGGHTS' "Nlocal: ave max min" line at the end of its log; 1 = balanced, 2 = one process idle at -np 2).

Measured (2026-12-16, a shared 2-core VM at load average ~9, LIGGGHTS-PUBLIC 3.8.0; --scale 10.7
--steps 400 --repeats 2, medians): 103064 grains; -np 1 loop 10.3 s (4.0e6 particle-steps/s); -np 2 loop
23.8 s, speed-up 0.43, imbalance 2.00 (Nlocal 103064 max, 0 min): the static grid halves the domain in x,
and the whole mass sits in the first 5 % of it, so one process does all the work and the other only
adds communication.

LAMMPS (-np 2 with and without fix balance) is not measured: no LAMMPS engine in toolkit/engines yet.
The machine is printed: on a shared 2-core machine only ratios measured side by side mean anything.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from toolkit import budget, engines, templates  # noqa: E402
from toolkit import scene as scene_mod  # noqa: E402

NLOCAL = re.compile(r"^Nlocal:\s+(\S+) ave (\S+) max (\S+) min", re.M)


MAX_PIECE = 0.2   # m: LIGGGHTS refuses mesh triangles thinner than its curvature angle (a 5 m segment
                  # extruded 9 mm wide is 0.1 degrees), so long segments are cut into pieces <= this


def _scaled_polyline(vertices, scale: float) -> list:
    """The vertices times ``scale``, each segment cut into equal pieces of at most MAX_PIECE."""
    pts = [np.asarray(vertices[0], float) * scale]
    for a, b in zip(vertices[:-1], vertices[1:]):
        a, b = np.asarray(a, float) * scale, np.asarray(b, float) * scale
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / MAX_PIECE)))
        pts += [a + (b - a) * (i / k) for i in range(1, k + 1)]
    return [[float(x), float(y)] for x, y in pts]


def scaled_scene(folder: Path, scale: float, steps: int):
    """The spline-slope scene with every length of its geometry times ``scale``, for ``steps`` steps:
    the template's own segments (its curve as built) scaled, as polylines."""
    from toolkit.geometry import segments

    base = scene_mod.load(templates.path("spline-slope"))
    geo = segments.build(base)
    raw = json.loads(json.dumps(base.raw))
    for curve in raw.get("slope", []):
        curve.update(kind="polyline", points=_scaled_polyline(geo.polyline(curve["id"]), scale))
        curve.pop("tolerance", None)
    # a [[wall]] is one segment, too thin a triangle once 2 m long: the back wall becomes a polyline
    # curve, and the gate goes (the window starts with the gate open: the mass leaves at rest)
    for wall in raw.pop("wall", []):
        if wall["id"] != raw.get("release", {}).get("wall"):
            raw["slope"].append({"id": wall["id"], "kind": "polyline",
                                 "points": _scaled_polyline(geo.polyline(wall["id"]), scale)})
    raw.pop("release", None)
    raw["packing"]["region"] = [[x * scale, y * scale] for x, y in raw["packing"]["region"]]
    raw["packing"]["settle"] = False
    raw["domain"]["bounds"] = [[x * scale, y * scale] for x, y in raw["domain"]["bounds"]]
    sc = scene_mod.from_dict(raw, folder / "scene.toml")
    duration = steps * budget.estimate(sc).dt
    return sc.with_changes({"run.duration": duration, "run.output_interval": duration,
                            "run.stop_when_kinetic_below": 0.0})


def imbalance(run_dir: Path):
    """(max / mean particles per process, the Nlocal numbers) from the run's LIGGGHTS log."""
    for log in sorted(Path(run_dir).rglob("log.liggghts")):
        m = NLOCAL.findall(log.read_text(errors="replace"))
        if m:
            ave, mx, mn = (float(v) for v in m[-1])
            return (mx / ave if ave > 0 else None), {"ave": ave, "max": mx, "min": mn}
    return None, None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=float, default=10.7)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--nps", default="1,2")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    why = engines.unavailable("liggghts")
    if why:
        print(f"LIGGGHTS not available: {why}")
        return 1
    out = Path(args.out or tempfile.mkdtemp(prefix="runout-large-"))
    out.mkdir(parents=True, exist_ok=True)
    sc = scaled_scene(out, args.scale, args.steps)
    from toolkit import packing

    n = len(packing.initial(sc, progress=False))
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {' '.join(f'{v:.1f}' for v in os.getloadavg())}; {engines.get('liggghts').version()}")
    print(f"scene: spline-slope x {args.scale:g} ({n} grains, generated packing), {args.steps} steps")
    nps = [int(v) for v in args.nps.split(",")]
    res = {p: [] for p in nps}
    for rep in range(args.repeats):
        for p in nps:                       # interleaved, so a load change hits every count alike
            run_dir = out / f"np{p}-{rep}"
            info = engines.simulate("liggghts", sc, run_dir, progress=False, np=p)
            ratio, nl = imbalance(run_dir)
            res[p].append({"status": info["status"], "message": info.get("message", ""), "loop": info.get("liggghts_loop_seconds"),
                           "wall": info.get("wall_seconds"), "steps": info.get("steps"), "imbalance": ratio,
                           "nlocal": nl})
            print(f"  -np {p} repeat {rep}: {info['status']}, loop {info.get('liggghts_loop_seconds')} s, "
                  f"command {info.get('wall_seconds')} s, Nlocal {nl}", flush=True)
    import statistics

    failed = [f"-np {p}: {r['message']}" for p in nps for r in res[p] if r["status"] != "ok"]
    if failed:
        print("runs failed:\n" + "\n".join(failed))
        return 1
    loop1 = statistics.median(r["loop"] for r in res[nps[0]] if r["loop"])
    print(f"\n| -np | loop time (s) | particle-steps/s | speed-up vs -np {nps[0]} | imbalance (max/mean grains) |")
    print("|---|---|---|---|---|")
    summary = {}
    for p in nps:
        loop = statistics.median(r["loop"] for r in res[p] if r["loop"])
        steps = res[p][0]["steps"] or args.steps
        imb = res[p][0]["imbalance"]
        summary[p] = {"loop_s": loop, "rate": n * steps / loop, "speedup": loop1 / loop, "imbalance": imb}
        print(f"| {p} | {loop:.3g} | {n * steps / loop:.3g} | {loop1 / loop:.2f} | "
              f"{imb:.2f} |" if imb else f"| {p} | {loop:.3g} | {n * steps / loop:.3g} | {loop1 / loop:.2f} | - |")
    (out / "large_run.json").write_text(json.dumps({"grains": n, "steps": args.steps, "runs": res,
                                                    "summary": summary}, indent=2))
    print(f"\n(details: {out / 'large_run.json'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
