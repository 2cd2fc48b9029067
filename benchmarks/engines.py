"""Cross-code speed: the same scene at N ~ 10^3, 10^4, 10^5 in every installed engine, side by side.

    python benchmarks/engines.py [--quick] [--repeats 3] [--engines ref,yade,liggghts] [--out DIR]

The scene is the column collapse tiled k x k from one settled column (``tile_scene`` of
benchmarks/throughput.py, which also scales the reference DEM to 10^6 and fits its log-log slope), run
from the gate's release for a fixed number of steps (no stop at rest, two frames), with the same dt and
physics in every engine: each gets the same scene file and the same explicit particles.

Each run is one ``runout run SCENE --engine E`` command. Two times come out of it:

* **stepping**: the engine's own loop time -- the reference DEM's step loop (result.json
  ``wall_seconds``), YADE's ``yade_wall_seconds``, LIGGGHTS' "Loop time" (``liggghts_loop_seconds``);
  reported as particle-steps per second;
* **whole command**: the wall time of the command (Python and engine start-up, writing the inputs,
  reading the outputs, frames).

Repeats are interleaved (every engine once, then again) and medians are quoted, with each engine's
ratio to the reference measured in the same run. LIGGGHTS also runs under ``mpirun -np 2``. YADE runs
both its models (``yade`` exact, ``yade native``) and, on the same case, a pure-C++ YADE script of the
scene (``yade pure-C++``, benchmarks/yade_pure.py: one material, no Python in the loop). --quick:
N ~ 10^3 and 10^4, one repeat. The machine is printed: on a shared 2-core machine the ratios are more
trustworthy than the absolute numbers.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from toolkit import engines, physics  # noqa: E402
from toolkit.particles import write_csv  # noqa: E402

TARGET_PARTICLE_STEPS = 1.5e7   # per run: long enough to time, short enough for the slow engines


def machine() -> str:
    return (f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
            f"{platform.processor() or platform.platform()}, python {platform.python_version()}")


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def dump_toml(raw: dict) -> str:
    """The scene's raw dict as TOML (tables, arrays of tables, numbers, strings, arrays)."""
    out = []
    for key, val in raw.items():
        if isinstance(val, dict):
            out.append(f"[{key}]")
            out += [f"{k} = {toml_value(v)}" for k, v in val.items()]
            out.append("")
        elif isinstance(val, list) and val and isinstance(val[0], dict):
            for item in val:
                out.append(f"[[{key}]]")
                out += [f"{k} = {toml_value(v)}" for k, v in item.items()]
                out.append("")
    return "\n".join(out)


def write_case(folder: Path, k: int, steps_for) -> tuple[Path, int, int, float]:
    """scene.toml + particles.csv for the k x k tiled column, run for a fixed number of steps."""
    from throughput import tile_scene

    sc, parts = tile_scene(folder, k)
    n = len(parts)
    dt, _ = physics.time_step(sc, float(parts.r.min()))
    steps = steps_for(n)
    raw = dict(sc.raw)
    raw["packing"] = {"file": "particles.csv"}
    raw["run"] = {"duration": steps * dt * (1 + 1e-9), "stop_when_kinetic_below": 0.0,
                  "dt_fraction": sc.run.dt_fraction, "output_interval": steps * dt * 0.5}
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(folder / "particles.csv", parts)
    (folder / "scene.toml").write_text(dump_toml(raw))
    return folder / "scene.toml", n, steps, dt


def stepping_seconds(info: dict) -> float | None:
    for key in ("liggghts_loop_seconds", "yade_wall_seconds"):
        if info.get(key):
            return float(info[key])
    return float(info["wall_seconds"]) if info.get("wall_seconds") else None


def one_run(scene_path: Path, engine: str, out: Path, np_: int = 1, timeout: float = 3600, extra=()):
    if engine == "yade-pure":
        return pure_yade_run(scene_path, out, timeout)
    cmd = [sys.executable, "-m", "toolkit", "run", str(scene_path), "--engine", engine, "-o", str(out),
           "--no-progress", *extra]
    if np_ > 1:
        cmd += ["--np", str(np_)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    whole = time.perf_counter() - t0
    rj = out / "result.json"
    if not rj.is_file():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["?"]
        return {"status": "failed", "message": tail[0][:200], "whole_s": whole}
    info = json.loads(rj.read_text())
    stepping = stepping_seconds(info)
    return {"status": info["status"], "message": info.get("message", ""), "whole_s": whole,
            "stepping_s": stepping, "steps": info.get("steps"), "n": info.get("n_particles"),
            "psps": (info["steps"] * info["n_particles"] / stepping) if stepping and info.get("steps") else None}


def pure_yade_run(scene_path: Path, out: Path, timeout: float):
    """benchmarks/yade_pure.py on the scene's native YADE case, for the steps of the scene's run."""
    from toolkit import packing, scene as scene_mod
    from toolkit.engines import yade

    sc = scene_mod.load(scene_path)
    parts = packing.initial(sc, progress=False)
    yade.write(sc, parts, out, sc.packing.seed, "native")
    steps = physics.schedule(sc, float(parts.r.min())).total
    cmd = [yade.PROGRAM.path(), "-n", "-x", "-j", "1", str(ROOT / "benchmarks" / "yade_pure.py"), str(out), str(steps)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=out)
    whole = time.perf_counter() - t0
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("PURE-YADE ")]
    if not line:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["?"]
        return {"status": "failed", "message": tail[0][:200], "whole_s": whole}
    r = json.loads(line[-1].split(" ", 1)[1])
    return {"status": "ok", "message": "", "whole_s": whole, "stepping_s": r["stepping_s"], "steps": r["steps"],
            "n": r["n"], "psps": r["steps"] * r["n"] / r["stepping_s"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="N ~ 10^3 and 10^4 only, one repeat")
    ap.add_argument("--repeats", type=int, default=None, help="default 3 (1 with --quick)")
    ap.add_argument("--engines", default=None, help="comma list (default: every installed engine)")
    ap.add_argument("--no-mpi", action="store_true", help="skip LIGGGHTS under mpirun -np 2")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    args = ap.parse_args(argv)
    repeats = args.repeats or (1 if args.quick else 3)
    names = args.engines.split(",") if args.engines else engines.installed()
    if "ref" not in names:
        names = ["ref"] + names
    ks = [2, 6] if args.quick else [2, 6, 18]
    variants = [(n, 1) for n in names]
    if "liggghts" in names and not args.no_mpi:
        variants.append(("liggghts", 2))
    if "yade" in names:
        variants += [("yade", 1, ("--yade-model", "native")), ("yade-pure", 1)]
    else:
        print("YADE not installed: no native / pure-C++ YADE columns")

    def label(v):
        if v[0] == "yade-pure":
            return "yade pure-C++"
        if len(v) > 2:
            return f"{v[0]} {v[2][-1]}"
        return v[0] if v[1] == 1 else f"{v[0]} np={v[1]}"

    print(f"machine: {machine()}")
    print(f"engines: {', '.join(f'{n} ({engines.get(n).version()})' for n in names)}; repeats {repeats} (medians), "
          "interleaved")
    print("scene: column collapse tiled k x k (benchmarks/throughput.py tile_scene), from release, fixed steps, "
          "same dt and physics in every engine")
    tmp = tempfile.TemporaryDirectory()
    base = Path(args.out) if args.out else Path(tmp.name)
    table = []
    for k in ks:
        scene_path, n, steps, dt = write_case(base / f"k{k}", k,
                                              lambda n: int(max(200, min(20000, TARGET_PARTICLE_STEPS / n))))
        print(f"\nN = {n} (k = {k}), {steps} steps of dt = {dt:.4g} s", flush=True)
        got = {label(v): [] for v in variants}
        for rep in range(repeats):
            for v in variants:
                r = one_run(scene_path, v[0], base / f"k{k}" / f"{label(v).replace(' ', '_')}-{rep}", v[1],
                            extra=v[2] if len(v) > 2 else ())
                got[label(v)].append(r)
                shown = (f"{r['psps']:.3e} p-steps/s stepping {r['stepping_s']:.2f} s" if r.get("psps")
                         else r["message"][:100])
                print(f"  repeat {rep + 1}: {label(v):<14} {r['status']:<8} {shown}; whole command {r['whole_s']:.2f} s",
                      flush=True)
        ref_ps = np.median([r["psps"] for r in got["ref"] if r.get("psps")] or [np.nan])
        ref_whole = np.median([r["whole_s"] for r in got["ref"]])
        for lab, rs in got.items():
            ok = [r for r in rs if r.get("psps")]
            ps = float(np.median([r["psps"] for r in ok])) if ok else float("nan")
            step_s = float(np.median([r["stepping_s"] for r in ok])) if ok else float("nan")
            whole = float(np.median([r["whole_s"] for r in rs]))
            table.append({"N": n, "engine": lab, "steps": steps, "psps": ps, "stepping_s": step_s,
                          "us_per_step": 1e6 * step_s / steps if ok else float("nan"), "whole_s": whole,
                          "ratio_stepping": ps / ref_ps, "ratio_whole": whole / ref_whole,
                          "status": ",".join(sorted({r["status"] for r in rs}))})
    print(f"\nmachine: {machine()}")
    print(f"{'N':>7} {'engine':<14} {'steps':>6} {'us/step':>10} {'p-steps/s':>11} {'vs ref':>8} "
          f"{'whole cmd s':>12} {'vs ref':>8}  status")
    for row in table:
        print(f"{row['N']:>7} {row['engine']:<14} {row['steps']:>6} {row['us_per_step']:>10.1f} {row['psps']:>11.3e} "
              f"{row['ratio_stepping']:>8.3f} {row['whole_s']:>12.2f} {row['ratio_whole']:>8.3f}  {row['status']}")
    print("vs ref: the engine's median over the reference DEM's median, measured in the same run "
          "(> 1 = more particle-steps/s; for the whole command > 1 = slower)")
    yade_ratios(table)
    print("scaling of the reference DEM to N ~ 10^6 and its log-log slope: python benchmarks/throughput.py")
    if args.out:
        (base / "engines.json").write_text(json.dumps({"machine": machine(), "rows": table}, indent=2))
    tmp.cleanup()


def yade_ratios(table):
    """YADE native against the exact model and the pure-C++ script, per N (issue 16's targets)."""
    for n in sorted({row["N"] for row in table}):
        ps = {row["engine"]: row["psps"] for row in table if row["N"] == n}
        if {"yade", "yade native", "yade pure-C++"} <= set(ps):
            print(f"N = {n}: YADE native {ps['yade native'] / ps['yade']:.2f}x the exact model's particle-steps/s "
                  f"(target >= 5), {ps['yade native'] / ps['yade pure-C++']:.2f}x the pure-C++ script's "
                  f"(target >= 0.5)")


if __name__ == "__main__":
    main()
