"""Cross-code speed: the same scene at N ~ 10^3, 10^4, 10^5 in every installed engine, side by side.

    python benchmarks/engines.py [--quick] [--repeats 3] [--engines ref,yade,liggghts,lammps] [--threads 2]
                                 [--no-mpi] [--out DIR]

The scene is the column collapse tiled k x k from one settled column (``tile_scene`` of
benchmarks/throughput.py, which also scales the reference DEM to 10^6 and fits its log-log slope), run
from the gate's release for a fixed number of steps (no stop at rest, two frames), with the same dt and
physics in every engine: each gets the same scene file and the same explicit particles.

Each run is one ``runout run SCENE --engine E`` command. Two times come out of it:

* **stepping**: the engine's own loop time -- the reference DEM's step loop (result.json
  ``wall_seconds``), YADE's ``yade_wall_seconds``, LIGGGHTS' "Loop time" (``liggghts_loop_seconds``),
  LAMMPS' "Loop time" (``lammps_loop_seconds``); reported as particle-steps per second;
* **whole command**: the wall time of the command (Python and engine start-up, writing the inputs,
  reading the outputs, frames).

Repeats are interleaved (every variant once, then again) and medians are quoted, with each variant's
ratio to the reference measured in the same run. A variant is one engine with its MPI ranks, its threads
and its extra options:

* the reference runs on 1 thread and on --threads threads (``$RUNOUT_THREADS`` of its command; below
  ``PARALLEL_MIN_PARTICLES`` grains it takes one thread whatever that allows); the --threads one comes
  first and is the row every "vs ref" ratio is to;
* LIGGGHTS runs serially and under ``mpirun -np`` --threads: the same cores as the threaded reference;
* LAMMPS runs serially and under ``-np`` --threads with and without its dynamic load balancing
  (``fix balance``): the tiled column starts in the left sixth of its domain, so a static split of the
  box puts every grain on one process. The cost of its walls is measured too (``lammps_wall_cost``: the
  same deck with the wall fixes emptied, and with every grain tested against every wall region instead
  of only the near ones);
* YADE runs both its models (``yade`` exact, ``yade native``) and, on the same case, a pure-C++ YADE
  script of the scene (``yade pure-C++``, benchmarks/yade_pure.py: one material, no Python in the loop),
  on ``-j1`` and again on ``-j`` --threads (YADE's OpenMP threads, the cores the threaded reference has).

--no-mpi drops the LIGGGHTS and LAMMPS runs under mpirun. The ratios with a target (threaded reference
against its serial self and LIGGGHTS, YADE native against exact and pure-C++) and LAMMPS' balanced
against static split are printed side by side, one line per N. --quick: N ~ 10^4 and 10^5 (above
``PARALLEL_MIN_PARTICLES``, where the threads count), one repeat. The machine and its load average at
the start and the end are printed: on a shared 2-core machine the ratios are more trustworthy than the
absolute numbers, and the parallel ones are depressed by whatever else runs.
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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if not (ROOT / "toolkit").is_dir():   # a copy of this file outside a tree: the tree is the current folder
    ROOT = Path.cwd()
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(1, str(ROOT))   # this tree's toolkit, as the `python -m toolkit` runs below use

from toolkit import engines, physics  # noqa: E402
from toolkit.dem.jit import PARALLEL_MIN_PARTICLES  # noqa: E402
from toolkit.particles import write_csv  # noqa: E402

TARGET_PARTICLE_STEPS = 1.5e7   # per run: long enough to time, short enough for the slow engines


@dataclass(frozen=True)
class Variant:
    """One column of the benchmark: an engine with its MPI ranks, its threads and its extra options."""
    engine: str
    label: str
    ranks: int = 1                  # MPI processes (--np)
    threads: int = 1                # the reference's threads ($RUNOUT_THREADS; the other engines ignore it)
    flags: tuple = ()               # extra `runout run` options, e.g. ("--yade-model", "native")
    yade_j: int = 1                 # YADE's -j (its OpenMP threads): --threads of `runout run --engine yade`
    api: dict = field(default_factory=dict)   # run options with no CLI flag (e.g. balance=False): run via the API

    def folder(self) -> str:
        return self.label.replace(" ", "_")


@dataclass(frozen=True)
class Ratio:
    """A ratio of two variants' particle-steps/s, printed per N beside the others."""
    head: str                       # column heading
    num: str                        # variant labels
    den: str
    target: float | None = None     # the ratio asked for (>=), if any
    threaded: bool = False          # about the reference's threads: meaningless below PARALLEL_MIN_PARTICLES

    def title(self) -> str:
        return f"{self.num} / {self.den}" + (f" (target >= {self.target})" if self.target is not None else "")


def machine() -> str:
    free = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores ({free} free to "
            f"this process), {platform.processor() or platform.platform()}, python {platform.python_version()}")


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} (1, 5, 15 min) on {os.cpu_count()} cores"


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
    for key in ("liggghts_loop_seconds", "lammps_loop_seconds", "yade_wall_seconds"):
        if info.get(key):
            return float(info[key])
    return float(info["wall_seconds"]) if info.get("wall_seconds") else None


def one_run(scene_path: Path, v: Variant, out: Path, timeout: float = 3600):
    """One run of variant ``v``: a `runout run` command, the Python API for options with no CLI flag,
    or benchmarks/yade_pure.py for ``yade-pure``."""
    if v.engine == "yade-pure":
        return pure_yade_run(scene_path, out, timeout, v.yade_j)
    if v.api:   # not a CLI option: the same run through the Python API
        options = dict(v.api, **({"np": v.ranks} if v.ranks > 1 else {}))
        cmd = [sys.executable, "-c", "import sys; from toolkit import engines, scene; engines.simulate("
               f"{v.engine!r}, scene.load(sys.argv[1]), sys.argv[2], progress=False, **{options!r})",
               str(scene_path), str(out)]
    else:
        cmd = [sys.executable, "-m", "toolkit", "run", str(scene_path), "--engine", v.engine, "-o", str(out),
               "--no-progress", *v.flags]
        if v.ranks > 1:
            cmd += ["--np", str(v.ranks)]
        if v.engine == "yade":
            cmd += ["--threads", str(v.yade_j)]
    env = dict(os.environ, RUNOUT_THREADS=str(v.threads))  # the reference's threads; the others ignore it
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)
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


def pure_yade_run(scene_path: Path, out: Path, timeout: float, threads: int = 1):
    """benchmarks/yade_pure.py on the scene's native YADE case, for the steps of the scene's run, on
    YADE's -j ``threads``."""
    from toolkit import packing, scene as scene_mod
    from toolkit.engines import yade

    sc = scene_mod.load(scene_path)
    parts = packing.initial(sc, progress=False)
    yade.write(sc, parts, out, sc.packing.seed, "native")
    steps = physics.schedule(sc, float(parts.r.min())).total
    cmd = [yade.PROGRAM.path(), "-n", "-x", "-j", str(threads), str(ROOT / "benchmarks" / "yade_pure.py"), str(out), str(steps)]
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


LAMMPS_SECTIONS = ("Pair", "Neigh", "Comm", "Modify", "Output", "Other")


def timed_deck(text: str) -> str:
    """A runout LAMMPS or LIGGGHTS deck whose every ``run`` prints the engine's timing breakdown and
    its grains per process (``post yes``: the decks run in chunks with ``post no``)."""
    import re

    return re.sub(r"^(run\s.*\bpost\s+)no\b", r"\1yes", text, flags=re.M)


def run_deck(engine: str, folder: Path, deck_name: str, np: int = 1, timeout: float = 3600, **options) -> dict:
    """Run the deck ``folder/deck_name`` of LAMMPS or LIGGGHTS with the command ``runout run --engine
    E`` uses (under mpirun for ``np`` > 1; ``options`` as the engine's, e.g. LAMMPS' balance=False: its
    ``fix balance`` off) and read its log: ``loop`` (s, "Loop time" summed over the deck's runs) and
    ``steps``, ``sections`` ({Pair, Neigh, Comm, Modify, Output, Other: {min, avg, max}} s over the
    processes, summed over the runs: LAMMPS' table form; Modify holds the wall fixes) and ``nlocal``
    (grains per process at the end of the last run: ave, max, min), the whole command's wall time
    ``command_s`` (start-up and the deck's work between its runs too) and the CPU seconds its processes
    used, ``cpu_s`` (below np x command_s: the processes waited for a core). The deck prints these from
    :func:`timed_deck` only."""
    import re

    eng = engines.get(engine)
    cmd = eng.command(eng.program.path(), Path(deck_name), dict(options, np=np))
    log = folder / cmd[cmd.index("-log") + 1]
    log.unlink(missing_ok=True)
    import resource

    before, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    proc = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=timeout)
    command_s = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    text = log.read_text(errors="replace") if log.is_file() else proc.stdout
    sections = {}
    for name, mn, avg, mx in re.findall(r"^(\w+)\s*\|\s*(\S+)\s*\|\s*(\S+)\s*\|\s*(\S+)\s*\|", text, re.M):
        if name in LAMMPS_SECTIONS:
            acc = sections.setdefault(name, {"min": 0.0, "avg": 0.0, "max": 0.0})
            for k, v in (("min", mn), ("avg", avg), ("max", mx)):
                acc[k] += float(v)
    nl = re.findall(r"^Nlocal:\s+(\S+)\s+ave\s+(\S+)\s+max\s+(\S+)\s+min", text, re.M)
    errors = re.findall(r"^ERROR.*$", text + "\n" + proc.stderr, re.M)
    loops = re.findall(r"Loop time of (\S+) on \d+ procs for (\d+) steps", text)
    return {"loop": sum(float(t) for t, _ in loops), "steps": sum(int(n) for _, n in loops), "sections": sections,
            "nlocal": dict(zip(("ave", "max", "min"), map(float, nl[-1]))) if nl else None,
            "command_s": command_s, "cpu_s": cpu_s, "returncode": proc.returncode, "error": errors[0] if errors else ""}


def lammps_wall_timings(scene, folder: Path, every_grain: bool = True, np: int = 1,
                        no_fixes: bool = False) -> tuple[dict, int]:
    """LAMMPS' deck of a scene (a Scene or its file) run three ways with its timing breakdown: as
    written (``near groups``: each wall fix acts on the grains near its wall), with every grain tested
    against every wall region (``every grain``; left out when not ``every_grain``: grains x walls
    tests a step), and with the wall fixes on an empty group (``no wall work``; the few steps keep the
    grains in the domain); with ``no_fixes`` also without any wall fix (``no wall fixes``: an emptied
    fix still passes over every grain each step to test its group). Returns ({variant: run_deck's
    dict}, the number of wall fixes)."""
    import re
    import shutil

    from toolkit import packing, scene as scene_mod
    from toolkit.engines.lammps import case as lcase

    sc = scene if isinstance(scene, scene_mod.Scene) else scene_mod.load(scene)
    deck = engines.emit("lammps", sc, folder / "as_written", progress=False, use_nonempty=True)
    text = timed_deck(deck.read_text())
    variants = {"near groups": text}
    if every_grain:
        variants["every grain"] = re.sub(r"^(fix\s+\S+) near\d+ wall/gran/region", r"\1 all wall/gran/region",
                                         text, flags=re.M)
    # (and no exit count: grains sink through the floor it no longer holds)
    variants["no wall work"] = re.sub(r'^if "\$\{n_.*$', "", re.sub(r"^(fix\s+\S+) (?:near\d+|all) (wall/gran)",
                                                                  r"\1 nowall \2", text, flags=re.M),
                                      flags=re.M).replace("# ---- 4. walls", "# ---- 4. walls\ngroup            nowall empty", 1)
    if no_fixes:
        variants["no wall fixes"] = re.sub(r'^if "\$\{n_.*$', "", re.sub(r"^fix\s+\S+ \S+ wall/gran.*$", "", text,
                                                                       flags=re.M), flags=re.M)
    got = {}
    for name, t in variants.items():
        d = folder / name.replace(" ", "_")
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(deck.parent, d, ignore=shutil.ignore_patterns(".runout*"))
        (d / deck.name).write_text(t)
        got[name] = run_deck("lammps", d, deck.name, np=np)
    return got, len(lcase.plan(sc, packing.initial(sc, progress=False)).pieces)


def wall_cost_line(got: dict, n_pieces: int) -> str:
    """One line from :func:`lammps_wall_timings`: what the wall fixes cost of the loop."""
    def modify(name):
        return got[name]["sections"].get("Modify", {}).get("avg", 0.0)

    l0, l2, m2 = got["near groups"]["loop"], got["no wall work"]["loop"], modify("no wall work")
    line = (f"LAMMPS walls ({n_pieces} wall fixes; loop without wall work {l2:.2f} s): "
            f"{modify('near groups') - m2:.2f} s of a {l0:.2f} s loop with near groups "
            f"({100 * (modify('near groups') - m2) / l0:.0f} %)")
    if "every grain" in got:
        l1 = got["every grain"]["loop"]
        line += (f", {modify('every grain') - m2:.2f} s of {l1:.2f} s testing every grain against every "
                 f"wall region ({100 * (modify('every grain') - m2) / l1:.0f} %)")
    if "no wall fixes" in got:
        m3 = modify("no wall fixes")
        line += (f"; the {n_pieces} emptied fixes themselves (each passing over every grain a step) "
                 f"{m2 - m3:.2f} s more than none ({100 * (m2 - m3) / l0:.0f} % of the loop as written): "
                 f"the walls in all {modify('near groups') - m3:.2f} s ({100 * (modify('near groups') - m3) / l0:.0f} %)")
    return line


def lammps_wall_cost(scene_path: Path, folder: Path) -> str:
    """What LAMMPS' walls cost on this scene (:func:`lammps_wall_timings`), in one line."""
    return wall_cost_line(*lammps_wall_timings(scene_path, folder))


def ref_label(threads: int) -> str:
    return f"ref {threads} thread{'s' if threads > 1 else ''}"


def make_variants(names: list[str], par: int, mpi: bool) -> list[Variant]:
    """Every column, the threaded reference first (the row every "vs ref" ratio is to)."""
    out = [Variant("ref", ref_label(par), threads=par)]
    if par > 1:
        out.append(Variant("ref", ref_label(1)))
    out += [Variant(n, n) for n in names if n != "ref"]
    if "liggghts" in names and mpi and par > 1:
        out.append(Variant("liggghts", f"liggghts np={par}", ranks=par))
    if "lammps" in names and mpi and par > 1:
        out += [Variant("lammps", f"lammps np={par}", ranks=par),
                Variant("lammps", f"lammps np={par} static", ranks=par, api={"balance": False})]
    if "yade" in names:
        out += [Variant("yade", "yade native", flags=("--yade-model", "native")),
                Variant("yade-pure", "yade pure-C++")]
        if par > 1:  # the three again on YADE's -jN: the same cores as the threaded reference
            out += [Variant("yade", f"yade j{par}", yade_j=par),
                    Variant("yade", f"yade native j{par}", flags=("--yade-model", "native"), yade_j=par),
                    Variant("yade-pure", f"yade pure-C++ j{par}", yade_j=par)]
    return out


def make_ratios(par: int) -> list[Ratio]:
    first = ref_label(par)
    return [Ratio("thr/1", first, ref_label(1), 1.7, threaded=True),
            Ratio("thr/lig", first, "liggghts", 2.0, threaded=True),
            Ratio("thr/ligNP", first, f"liggghts np={par}", 1.5, threaded=True),
            Ratio("nat/exact", "yade native", "yade", 5.0),
            Ratio("nat/pure", "yade native", "yade pure-C++", 0.5),
            Ratio(f"nat/ex j{par}", f"yade native j{par}", f"yade j{par}", 5.0),
            Ratio(f"nat/pu j{par}", f"yade native j{par}", f"yade pure-C++ j{par}", 0.5),
            Ratio("bal/static", f"lammps np={par}", f"lammps np={par} static")]


def ratio_rows(table, ratios: list[Ratio]) -> list[dict]:
    """Per N, every ratio whose two variants ran (nan where one failed; None where it means nothing)."""
    rows = []
    for n in sorted({row["N"] for row in table}):
        ps = {row["engine"]: row["psps"] for row in table if row["N"] == n}
        got = {"N": n}
        for r in ratios:
            if r.num == r.den or r.num not in ps or r.den not in ps:
                continue
            got[r.head] = None if r.threaded and n < PARALLEL_MIN_PARTICLES else ps[r.num] / ps[r.den]
        rows.append(got)
    return rows


def print_ratios(rows: list[dict], ratios: list[Ratio]):
    shown = [r for r in ratios if any(r.head in row for row in rows)]
    if not shown:
        return
    print("\nratios of particle-steps/s, same run (medians):")
    for r in shown:
        print(f"  {r.head:>10}: {r.title()}")
    print(f"{'N':>7} " + " ".join(f"{r.head:>10}" for r in shown))
    for row in rows:
        cells = []
        for r in shown:
            v = row.get(r.head, "absent")
            cells.append(f"{'-':>10}" if v == "absent" else f"{'serial':>10}" if v is None else f"{v:>10.2f}")
        print(f"{row['N']:>7} " + " ".join(cells))
    for row in rows:
        if row["N"] < PARALLEL_MIN_PARTICLES and any(r.threaded and r.head in row for r in shown):
            print(f"N = {row['N']}: below {PARALLEL_MIN_PARTICLES} grains the reference takes one thread whatever "
                  "$RUNOUT_THREADS allows (its threads rows are serial runs; 'serial' above)")
    if any(r.head not in row for row in rows for r in shown):
        print("'-': one of the two variants did not run at that N")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="N ~ 10^4 and 10^5 only, one repeat")
    ap.add_argument("--repeats", type=int, default=None, help="default 3 (1 with --quick)")
    ap.add_argument("--engines", default=None, help="comma list (default: every installed engine)")
    ap.add_argument("--threads", type=int, default=2,
                    help="the reference's threads and LIGGGHTS' and LAMMPS' MPI ranks (default 2)")
    ap.add_argument("--no-mpi", action="store_true", help="skip LIGGGHTS and LAMMPS under mpirun")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    ap.add_argument("--particle-steps", type=float, default=TARGET_PARTICLE_STEPS,
                    help=f"particle-steps per run (default {TARGET_PARTICLE_STEPS:g}, which YADE's exact model "
                         "takes about a minute for; without YADE, 1e8 times long windows, where the frames "
                         "written at the start and end weigh less)")
    args = ap.parse_args(argv)
    repeats = args.repeats or (1 if args.quick else 3)
    names = args.engines.split(",") if args.engines else engines.installed()
    if "ref" not in names:
        names = ["ref"] + names
    ks = [6, 18] if args.quick else [2, 6, 18]
    par = max(args.threads, 1)
    variants = make_variants(names, par, not args.no_mpi)
    ratios = make_ratios(par)
    first = variants[0].label

    print(f"machine: {machine()}")
    start_load = load()
    print(f"at start: {start_load}")
    print(f"engines: {', '.join(f'{n} ({engines.get(n).version()})' for n in names)}; repeats {repeats} (medians), "
          "interleaved")
    print(f"variants: {', '.join(v.label for v in variants)}")
    if "yade" not in names:
        print("YADE not among the engines: no native / pure-C++ YADE columns")
    print("scene: column collapse tiled k x k (benchmarks/throughput.py tile_scene), from release, fixed steps, "
          "same dt and physics in every engine")
    tmp = tempfile.TemporaryDirectory()
    base = Path(args.out).resolve() if args.out else Path(tmp.name)   # absolute: the runs start in ROOT
    table = []
    walls = []
    for k in ks:
        scene_path, n, steps, dt = write_case(base / f"k{k}", k,
                                              lambda n: int(max(200, min(20000, args.particle_steps / n))))
        print(f"\nN = {n} (k = {k}), {steps} steps of dt = {dt:.4g} s", flush=True)
        got = {v.label: [] for v in variants}
        for rep in range(repeats):
            for v in variants:
                r = one_run(scene_path, v, base / f"k{k}" / f"{v.folder()}-{rep}")
                got[v.label].append(r)
                shown = (f"{r['psps']:.3e} p-steps/s stepping {r['stepping_s']:.2f} s" if r.get("psps")
                         else r["message"][:100])
                print(f"  repeat {rep + 1}: {v.label:<20} {r['status']:<8} {shown}; whole command "
                      f"{r['whole_s']:.2f} s", flush=True)
        if "lammps" in names:
            walls.append(f"N = {n}: " + lammps_wall_cost(scene_path, base / f"k{k}" / "lammps-walls"))
            print(f"  {walls[-1]}", flush=True)
        ref_ps = np.median([r["psps"] for r in got[first] if r.get("psps")] or [np.nan])
        ref_whole = np.median([r["whole_s"] for r in got[first]])
        for v in variants:
            rs = got[v.label]
            ok = [r for r in rs if r.get("psps")]
            ps = float(np.median([r["psps"] for r in ok])) if ok else float("nan")
            step_s = float(np.median([r["stepping_s"] for r in ok])) if ok else float("nan")
            whole = float(np.median([r["whole_s"] for r in rs]))
            table.append({"N": n, "engine": v.label, "ranks": v.ranks, "threads": v.threads, "steps": steps,
                          "psps": ps, "stepping_s": step_s,
                          "us_per_step": 1e6 * step_s / steps if ok else float("nan"), "whole_s": whole,
                          "ratio_stepping": ps / ref_ps, "ratio_whole": whole / ref_whole,
                          "status": ",".join(sorted({r["status"] for r in rs}))})
    print(f"\nmachine: {machine()}")
    print(f"{'N':>7} {'engine':<20} {'steps':>6} {'us/step':>10} {'p-steps/s':>11} {'vs ref':>8} "
          f"{'whole cmd s':>12} {'vs ref':>8}  status")
    for row in table:
        print(f"{row['N']:>7} {row['engine']:<20} {row['steps']:>6} {row['us_per_step']:>10.1f} {row['psps']:>11.3e} "
              f"{row['ratio_stepping']:>8.3f} {row['whole_s']:>12.2f} {row['ratio_whole']:>8.3f}  {row['status']}")
    print(f"vs ref: the engine's median over the median of '{first}', measured in the same run "
          "(> 1 = more particle-steps/s; for the whole command > 1 = slower)")
    if any(v.engine == "lammps" and v.ranks > 1 for v in variants):
        print(f"'lammps np={par}' balances dynamically along x (fix balance); 'lammps np={par} static' splits the "
              "box evenly")
    print("scaling of the reference DEM to N ~ 10^6 and its log-log slope: python benchmarks/throughput.py")
    rrows = ratio_rows(table, ratios)
    print_ratios(rrows, ratios)
    for line in walls:
        print(line)
    end_load = load()
    print(f"at end: {end_load}")
    if args.out:
        (base / "engines.json").write_text(json.dumps(
            {"machine": machine(), "rows": table,
             "ratios": {"columns": {r.head: r.title() for r in ratios}, "rows": rrows},
             "lammps_walls": walls, "load_start": start_load, "load_end": end_load}, indent=2))
    tmp.cleanup()


if __name__ == "__main__":
    main()
