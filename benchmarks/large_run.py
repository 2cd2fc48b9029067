"""One large run on several processes: a >= 10^5-grain spline-slope flow under LIGGGHTS and LAMMPS.

    python benchmarks/large_run.py [--scale 10.7] [--steps 400] [--repeats 1] [--engines liggghts,lammps]
                                   [--every-grain] [--out DIR]
    python benchmarks/large_run.py --engine ref [...]   a million grains to rest in the reference
                                                        (benchmarks/large_ref.py says how)

The spline-slope template with its whole geometry (its built slope segments, walls, release region,
domain; segments longer than 0.2 m cut, which LIGGGHTS' mesh needs; the gate open from t = 0) scaled by
``--scale`` and the same grains, so about 886 x scale^2 grains (10.7: ~1.0e5), from the generated
packing (no settling: settling 10^5 grains takes hours on one core, and the window measures stepping
only); a bounded window of ``--steps`` steps, no stop at rest. The same scene, the same window, in:

* LIGGGHTS -np 1 and -np 2: its static decomposition, a grid over the whole domain;
* LAMMPS -np 1, -np 2 with its dynamic load balancing (``fix balance ... shift x``, the default of
  ``runout run --engine lammps --np 2``) and -np 2 static (``-var balance no``).

Each is the deck runout writes (``runout emit``), run with the command ``runout run --engine E --np P``
uses, every chunk of it printing the engine's timing breakdown and grains per process (``post yes``;
benchmarks/engines.py ``timed_deck`` and ``run_deck``).

Reported per run: the engine's own loop time ("Loop time": LIGGGHTS' liggghts_loop_seconds, LAMMPS'
log), particle-steps per second, the speed-up against the same engine's -np 1 measured in the same
run, and the load imbalance: the largest over the mean grains per process at the end of the window
(the "Nlocal: ave max min" line of the log; 1 = balanced, 2 = one process idle at -np 2). For LAMMPS,
what its loop spends the time on (its timing sections, averaged over the processes: Pair, Neigh,
Comm, Modify) and what its region walls cost: the serial deck run again with the wall fixes on an
empty group (benchmarks/engines.py ``lammps_wall_timings``; ``--every-grain`` adds every grain tested
against every wall region, grains x walls tests a step: slow at 10^5 grains).

Measured (2026-12-16 17:50, a 2-core VM shared with other agents, load average 2.1-2.4; LIGGGHTS-PUBLIC
3.8.0, LAMMPS 29 Sep 2021; --scale 10.7 --steps 400 --repeats 3 --every-grain, best of 3, each run's
processes at 88-95 % of their cores in it), 103064 grains:

    run                    loop (s)  particle-steps/s  speed-up  grains per process max/mean (max, min)
    liggghts -np 1          1.95      2.11e7            1.00      1.00
    liggghts -np 2          2.10      1.96e7            0.93      2.00 (103064, 0)
    lammps -np 1            5.20      7.93e6            1.00      1.00
    lammps -np 2 balance    2.82      1.46e7            1.84      1.01 (52210, 50854)
    lammps -np 2 static     5.02      8.20e6            1.03      2.00 (103064, 0)

The static grids (LIGGGHTS', LAMMPS' without fix balance) halve the domain in x and the whole mass sits
in its first 5 %: one process does all the work, and the other only waits (LAMMPS' "Other" time, 49 %
of the static loop). fix balance (shift x every 40 steps) evens the grains to 1.01 and nearly doubles
LAMMPS' speed. What LAMMPS' loop spends its time on is its 83 region walls (Modify 76 % of the serial
loop; the wall variants one serial run each, 7.3 s as written there): with their fixes on an empty
group the loop loses 25 % (the wall contacts and near-group tests), with no wall fix at all 61 % -- 36 %
of the loop is the 83 fixes' own overhead with nothing to do (each still loops over every grain every
step to test its group), a cost that grows as segments x grains whatever the contacts; testing every
grain against every region instead of the near ones takes 91 % of a 7x longer loop.
Serial LAMMPS runs at 0.38 x the particle-steps of serial LIGGGHTS (mesh walls, not timed apart); balanced
-np 2 at 0.69 x serial LIGGGHTS. Outside the loop the whole command adds start-up and the decks' checks
between chunks: 4.8 s for LIGGGHTS -np 1, 7.7 s for LAMMPS -np 1.

The machine is printed: on a shared 2-core machine only ratios measured side by side mean anything.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "benchmarks"))

import engines as bench  # noqa: E402  (benchmarks/engines.py: LAMMPS deck runs and wall costs)
from toolkit import budget, engines, templates  # noqa: E402
from toolkit import scene as scene_mod  # noqa: E402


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


def imbalance(nlocal):
    """max / mean grains per process of an {ave, max, min} (None when unknown)."""
    return nlocal["max"] / nlocal["ave"] if nlocal and nlocal["ave"] > 0 else None


def write_case(engine: str, sc, folder: Path) -> Path:
    """The engine's deck of the scene, written once, every run in it printing its timing breakdown."""
    deck = engines.emit(engine, sc, folder, progress=False)
    deck.write_text(bench.timed_deck(deck.read_text()))
    return deck


def one_run(engine: str, deck: Path, run_dir: Path, np_: int, balance) -> dict:
    shutil.rmtree(run_dir, ignore_errors=True)
    shutil.copytree(deck.parent, run_dir)
    r = bench.run_deck(engine, run_dir, deck.name, np=np_, **({} if balance is None else {"balance": balance}))
    ok = r["returncode"] == 0 and not r["error"] and r["loop"] > 0
    return {"ok": ok, "message": r["error"] or (f"exit {r['returncode']}" if not ok else ""), "loop": r["loop"],
            "steps": r["steps"], "nlocal": r["nlocal"], "imbalance": imbalance(r["nlocal"]),
            "sections": r["sections"] or None, "command_s": r["command_s"],
            "cpu_share": r["cpu_s"] / (np_ * r["command_s"]) if r["command_s"] > 0 else None}


VARIANTS = (  # (label, engine, processes, LAMMPS' fix balance)
    ("liggghts -np 1", "liggghts", 1, None),
    ("liggghts -np 2", "liggghts", 2, None),
    ("lammps -np 1", "lammps", 1, True),
    ("lammps -np 2 balance", "lammps", 2, True),
    ("lammps -np 2 static", "lammps", 2, False),
)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if "--engine" in argv or any(a.startswith("--engine=") for a in argv):
        import large_ref

        return large_ref.main(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=float, default=10.7)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--engines", default="liggghts,lammps")
    ap.add_argument("--every-grain", action="store_true",
                    help="also time LAMMPS testing every grain against every wall region (slow)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    names = [e for e in args.engines.split(",") if e]
    for e in names:
        why = engines.unavailable(e)
        if why:
            print(f"{e} not available: {why}")
            return 1
    out = Path(args.out or tempfile.mkdtemp(prefix="runout-large-"))
    out.mkdir(parents=True, exist_ok=True)
    sc = scaled_scene(out, args.scale, args.steps)
    from toolkit import packing

    n = len(packing.initial(sc, progress=False))
    start_load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {start_load}; " + "; ".join(engines.get(e).version() or e for e in names))
    print(f"scene: spline-slope x {args.scale:g} ({n} grains, generated packing), {args.steps} steps", flush=True)
    variants = [v for v in VARIANTS if v[1] in names]
    decks = {e: write_case(e, sc, out / f"{e}-case") for e in names}
    res = {v[0]: [] for v in variants}
    for rep in range(args.repeats):
        for label, eng, np_, balance in variants:     # interleaved, so a load change hits every run alike
            run_dir = out / f"{label.replace(' ', '_')}-{rep}"
            r = one_run(eng, decks[eng], run_dir, np_, balance)
            res[label].append(r)
            print(f"  {label} repeat {rep}: {'ok' if r['ok'] else 'FAILED ' + r['message']}, loop {r['loop']} s, "
                  f"{r['steps']} steps, Nlocal {r['nlocal']}", flush=True)
    failed = [f"{label}: {r['message']}" for label, rs in res.items() for r in rs if not r["ok"]]
    if failed:
        print("runs failed:\n" + "\n".join(failed))
        return 1
    walls = None
    if "lammps" in decks:
        got, pieces = bench.lammps_wall_timings(sc, out / "lammps-walls", every_grain=args.every_grain, no_fixes=True)
        walls = {"pieces": pieces, "runs": got, "line": bench.wall_cost_line(got, pieces)}

    # the best of the repeats: other work on a shared machine only ever slows a run down
    summary = {}
    for label, eng, np_, _ in variants:
        rs = res[label]
        best = min(rs, key=lambda r: r["loop"])
        loop, steps = best["loop"], best["steps"] or args.steps
        summary[label] = {"engine": eng, "np": np_, "loop_s": loop, "loops_s": [r["loop"] for r in rs], "steps": steps,
                          "rate": n * steps / loop, "command_s": best["command_s"], "cpu_share": best["cpu_share"],
                          "imbalance": best["imbalance"], "nlocal": best["nlocal"], "sections": best["sections"]}
    for s_ in summary.values():
        one = next(v for v in summary.values() if v["engine"] == s_["engine"] and v["np"] == 1)
        s_["speedup"] = one["loop_s"] / s_["loop_s"]
    print(f"\nload average at the end {' '.join(f'{v:.1f}' for v in os.getloadavg())} (start {start_load})")
    print(f"\nbest of {args.repeats} repeat(s), each run's numbers from its best repeat:")
    print("| run | loop time (s) | every repeat (s) | particle-steps/s | speed-up vs its -np 1 | grains per process: "
          "max/mean (max, min) | whole command (s) | CPU share |")
    print("|---|---|---|---|---|---|---|---|")
    for label, s_ in summary.items():
        nl = s_["nlocal"]
        imb = (f"{s_['imbalance']:.2f} ({nl['max']:.0f}, {nl['min']:.0f})" if s_["imbalance"] else "-")
        print(f"| {label} | {s_['loop_s']:.3g} | {', '.join(f'{x:.3g}' for x in s_['loops_s'])} | {s_['rate']:.3g} | "
              f"{s_['speedup']:.2f} | {imb} | {s_['command_s']:.3g} | {s_['cpu_share']:.2f} |")
    print("(whole command: start-up, reading 10^5 grains and the deck's checks between its chunks too; CPU share: "
          "the CPU seconds of its processes over processes x wall time, below 1 where they waited for a core)")
    lmp = {k: v for k, v in summary.items() if v["sections"]}
    if lmp:
        print("\nLAMMPS' loop by timing section (% of the loop, mean over the processes; Modify holds the wall fixes):")
        print("| run | " + " | ".join(bench.LAMMPS_SECTIONS[:5]) + " | other |")
        print("|---|" + "---|" * 6)
        for label, s_ in lmp.items():
            sec = s_["sections"]
            cells = [100 * sec.get(k, {}).get("avg", 0.0) / s_["loop_s"] for k in bench.LAMMPS_SECTIONS[:5]]
            print(f"| {label} | " + " | ".join(f"{c:.0f} %" for c in cells) + f" | {100 - sum(cells):.0f} % |")
    if walls:
        print("\n" + walls["line"])
    (out / "large_run.json").write_text(json.dumps({"grains": n, "steps": args.steps, "scale": args.scale,
                                                    "runs": res, "summary": summary, "lammps_walls": walls},
                                                   indent=2))
    print(f"\n(details: {out / 'large_run.json'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
