"""``runout run SCENE [--engine E|all] [--seeds K] -o OUT``: run a scene, write the common layout."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from .. import engines, runfolder
from .. import scene as scene_mod
from ..errors import EngineError, RunoutError
from . import common
from .common import load_scene, progress_flag


def add(sub):
    p = sub.add_parser("run", help="run a scene in an engine (ref by default) or in all installed ones")
    p.add_argument("scene")
    p.add_argument("--engine", default="ref", type=engine_list, metavar="E[,E...]|all",
                   help=f"the engine ({', '.join(engines.names())}), several (ref,lammps: the first is the "
                        "reference of the comparison) or all installed (default ref)")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument("--seeds", type=common.seeds_or_auto, default=1, metavar="K|auto[:MAX]",
                   help="run K packings (seeds packing.seed .. packing.seed+K-1), each in OUT/seed-S; or auto: "
                        "packings in rounds (3, 5, 8, 12 per engine) until every headline verdict against the "
                        "reference is equivalent or differ, at most MAX (default 12), judged as a group-sequential "
                        "study (O'Brien-Fleming alpha spending: the error rates hold over the looks); a rerun "
                        "keeps the runs that finished")
    p.add_argument("--tolerance", action="append", default=[], metavar="METRIC=VALUE",
                   help="a metric's tolerance in the comparison (as in `runout compare`); repeatable")
    p.add_argument("--metrics", default=None, metavar="A,B,...",
                   help="the headline family of the comparison (as in `runout compare`); with --seeds auto, "
                        "the verdicts the rounds run to settle")
    p.add_argument("--seed", type=common.seed, default=None, help="the (first) packing seed")
    add_engine_options(p)
    p.add_argument("--jobs", "-j", type=common.processes, default=1, metavar="J",
                   help="runs at once, each in its own process (engines x packings; default 1). Each run "
                        "then keeps to one core: YADE at -j1, LIGGGHTS serial unless --np is given")
    p.add_argument("--allow-large", action="store_true",
                   help="run past the resource limits (memory, particle-steps, steps, frames, disk) that are "
                        "otherwise refused before starting (docs/safety.md)")
    p.add_argument("--resume", action="store_true",
                   help="go on with what an earlier run of this command left: a run that ended (ok or unstable) is "
                        "kept, an interrupted reference run continues from its checkpoint bit for bit (--checkpoint), "
                        "a YADE run from its runner's last restart bit for bit, a LIGGGHTS or LAMMPS run from its "
                        "last restart file (the same physics, not bit for bit), any other runs from the start")
    p.add_argument("--use-nonempty", action="store_true",
                   help="write into a non-empty folder runout did not create (its files are kept untouched)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=main)


def add_engine_options(p, keys=None, inputs_only: bool = False):
    """The engines' run options as flags, built from what each engine declares
    (:func:`toolkit.engines.run_options`), each help naming the engines that take it. ``keys``: only
    these options; ``inputs_only``: only those that change the inputs written (emit)."""
    kinds = {"count": common.processes, "launcher": common.launcher, "seconds": common.timeout,
             "interval": common.interval}
    for spec, takers in engines.run_options():
        if (keys is not None and spec.key not in keys) or (inputs_only and not spec.for_inputs):
            continue
        text = f"{spec.help} [{', '.join(takers)}]"
        if spec.kind == "off":
            p.add_argument(spec.flag, dest=spec.dest, action="store_const", const=False, default=None, help=text)
        elif spec.kind == "choice":
            p.add_argument(spec.flag, dest=spec.dest, choices=spec.choices, default=None, help=text)
        else:
            p.add_argument(spec.flag, dest=spec.dest, type=kinds[spec.kind], default=None, help=text)


def engine_options(args) -> dict:
    """{option key: value} of the engine flags given (None: not given)."""
    return {spec.key: getattr(args, spec.dest, None) for spec, _ in engines.run_options()}


def engine_list(text: str):
    """``all``, or engine names separated by commas (each known, none twice) -> "all" | [names]."""
    import argparse

    if text.strip() == "all":
        return "all"
    names = [t.strip() for t in text.split(",")]
    known = engines.names()
    for n in names:
        if n not in known:
            raise argparse.ArgumentTypeError(f"{common.shown(n)!r} is no engine (choose from {', '.join(known)}, "
                                             "or all)")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{common.shown(text)!r}: an engine named twice")
    return names


def run_dirs(scene, out: Path, names, seeds: int, first_seed):
    """(engine, seed, folder) of every run asked for."""
    first = scene.packing.seed if first_seed is None else first_seed
    for name in names:
        base = out / name if len(names) > 1 else out
        for k in range(seeds):
            yield name, first + k, (base / f"seed-{first + k}" if seeds > 1 else base)


def main(args):
    from ..analysis import verdicts

    sc = load_scene(args.scene)
    if args.engine == "all":
        names = engines.installed()
        for n in engines.names():
            if n not in names:
                print(f"skipping engine '{n}': {engines.unavailable(n)}", file=sys.stderr)
    else:
        names = list(args.engine)
    tolerances = dict(verdicts.parse_tolerance(t) for t in args.tolerance)
    headline = verdicts.check_headline(args.metrics.split(",")) if args.metrics is not None else None
    out = Path(args.out)
    options = engine_options(args)
    if args.jobs > 1:
        _note_oversubscription(options, args.jobs)
    for name in names:       # a bad option is refused before any work starts
        engines.check_options(name, options)
    if isinstance(args.seeds, tuple):
        return _in_rounds(sc, out, names, args.seeds[1], options, tolerances, headline, args)
    problem = scene_mod.seeds_problem(sc.packing.seed if args.seed is None else args.seed, args.seeds)
    if problem:
        raise RunoutError(f"--seeds {args.seeds}: {problem}")
    common.preflight(sc, [out] + [f for _, _, f in run_dirs(sc, out, names, args.seeds, args.seed)], args.seed,
                     allow_large=args.allow_large)
    todo = list(run_dirs(sc, out, names, args.seeds, args.seed))
    problem = None if len(todo) < 2 or args.use_nonempty else runfolder.foreign_problem(out / "report",
                                                                                          "report folder")
    if problem:       # before any run, not after them all
        raise RunoutError(problem)
    if args.jobs > 1 and len(todo) > 1:
        done = _parallel(sc, todo, options, args)
    else:
        done = []
        for name, seed, folder in todo:
            print(f"[{name}] seed {seed} -> {folder}")
            done.append((name, folder, *_one(name, sc, seed, folder, options, progress_flag(args),
                                             args.use_nonempty, args.resume)))
    worst = 0
    runs = []
    said: set = set()
    for name, folder, info, error in done:
        if error is not None:    # one engine failing must not stop the others (result.json says failed)
            print(f"[{name}] failed: {error}", file=sys.stderr)
            worst = max(worst, common.EXIT_FAILED)
            if (folder / "result.json").is_file():
                runs.append(folder)
            continue
        runs.append(folder)
        _show(name, folder, info, print_folder=args.jobs > 1, said=said)
        worst = max(worst, {"ok": common.EXIT_OK, "unstable": common.EXIT_NOT_OK}.get(info["status"], common.EXIT_FAILED))
    if len(runs) > 1:
        from .. import compare
        from ..report import markdown

        with runfolder.RunFolder(out / "report", compare.REPORT_FILES, allow_foreign=args.use_nonempty, what="report folder"):
            report = compare.compare(runs, out / "report", tolerances=tolerances, headline=headline)
        for line in markdown.headline_lines(compare.read_metrics(report.parent)):
            print(line)
        print(f"comparison: {report}")
    return worst


def _in_rounds(sc, out: Path, names, most: int, options, tolerances, headline, args):
    """``--seeds auto[:MAX]``: the packings in rounds until the headline verdicts settle
    (:mod:`toolkit.rounds`). The exit status is the runs' (as for --seeds K): a verdict left open at the
    last look is an answer the summary line gives, not an error."""
    from .. import rounds
    from ..analysis import sequential

    if len(names) < 2:
        raise RunoutError(f"--seeds auto runs packings until the verdicts between engines settle, and there is "
                          f"{'only ' + names[0] if names else 'no engine'} to run: give --engine all (with two or "
                          "more installed) or a list, e.g. --engine ref,lammps")
    design = sequential.design(most)
    first = sc.packing.seed if args.seed is None else args.seed
    problem = scene_mod.seeds_problem(first, design.max)
    if problem:
        raise RunoutError(f"--seeds auto:{design.max}: {problem}")
    folders = [rounds.run_dir(out, e, first + k) for e in names for k in range(design.max)]
    common.preflight(sc, [out] + folders, args.seed, allow_large=args.allow_large)
    problem = None if args.use_nonempty else runfolder.foreign_problem(out / "report", "report folder")
    if problem:
        raise RunoutError(problem)
    print(f"{', '.join(names)} in rounds against {names[0]}: {sequential.summary(design.looks, design.alpha)}",
          flush=True)
    result = rounds.run_rounds(sc, out, names, first, design, jobs=args.jobs, options=options, tolerances=tolerances,
                               headline=headline, use_nonempty=args.use_nonempty)
    for line in rounds.summary_lines(result):
        print(line)
    if result["report"] is not None:
        print(f"comparison: {result['report']}")
    if result["failed"]:
        for r in result["failed"]:
            print(f"[{r['label']}] seed {r['seed']} {r['status']}: {r['message']}", file=sys.stderr)
        return common.EXIT_FAILED if any(r["status"] == "failed" for r in result["failed"]) else common.EXIT_NOT_OK
    return common.EXIT_OK


def _note_oversubscription(options: dict, jobs: int):
    """One budget for the cores: ``jobs`` runs at once, each with at most the free cores / jobs as the
    reference's threads unless told (set in each worker by _child_init); threads or MPI ranks asked for
    beyond that budget are said to oversubscribe (a parallel region or an MPI rank waiting for a descheduled peer costs far more
    than an idle core)."""
    from ..dem.jit import free_cores

    # the share is a cap ($RUNOUT_THREADS), not a count: the reference keeps its one-thread rule for
    # small scenes; YADE's -j is 1 unless told
    for key in ("threads", "np"):
        if options.get(key) is not None and options[key] * jobs > free_cores():
            print(f"note: --jobs {jobs} x --{key} {options[key]} = {options[key] * jobs} on {free_cores()} free "
                  "cores: the runs oversubscribe them and each runs slower", file=sys.stderr)


def _one(name, scene, seed, folder, options, progress, use_nonempty, resume=False):
    """(result.json's dict, None) of one run, or (None, the error's words)."""
    try:
        return engines.simulate(name, scene, folder, seed=seed, progress=progress, use_nonempty=use_nonempty,
                                resume=resume, **options), None
    except EngineError as exc:
        return None, str(exc)


def _show(name, folder, info, print_folder=False, said: set | None = None):
    """A run's outcome in two or three lines, and the engine's declared differences: each once per
    engine in a command (``said`` holds those already printed), not once per packing."""
    ro = info.get("runout") or {}
    dep = ro.get("front_x_deposit")
    where = f" {folder}" if print_folder else ""
    if info.get("kept"):
        print(f"[{name}]{where} kept ({info['status']}, {info['stop']}): it ended before this --resume")
    print(f"[{name}]{where} {info['status']} ({info['stop']}): {info['message']}")
    print(f"[{name}] {info['n_particles']} particles, {info['steps']} steps, "
          f"{info['simulated_time']:.4g} s simulated in {info['wall_seconds']:.3g} s "
          f"({info['particle_steps_per_second']:.3g} particle-steps/s), lost {info['lost']}"
          + (f", deposit front {dep:.4g} m" if dep is not None else ""))
    threads = _threads_line(info.get("thread_choice"))
    if threads:
        print(f"[{name}] {threads}")
    for r in info.get("resumed") or []:
        print(f"[{name}] resumed at step {r['step']} (t = {r['t']:.4g} s)" +
              (" from its checkpoint, bit for bit" if info.get("engine") == "ref" else
               " from its runner's restart, bit for bit" if info.get("engine") == "yade" else
               " from the engine's restart file: the same physics, not bit for bit"))
    said = set() if said is None else said
    again = 0
    for d in info.get("differences", []):
        if (name, d) in said:
            again += 1
            continue
        said.add((name, d))
        print(f"[{name}] difference: {d}")
    if again:
        print(f"[{name}] (and the {again} difference{'s' if again > 1 else ''} above)")


def _threads_line(choice) -> str | None:
    """What the reference's thread chooser did (dem/chooser.py), from result.json; None if it did not choose
    (or the field is not what the reference writes)."""
    if not isinstance(choice, dict) or choice.get("auto") is not True or not isinstance(choice.get("steps_on"), dict):
        return None
    steps = {k: v for k, v in choice["steps_on"].items()
             if isinstance(k, str) and k.isdigit() and len(k) < 6 and isinstance(v, int) and not isinstance(v, bool)
             and v >= 0}
    total = sum(steps.values())
    if not total or len(steps) != len(choice["steps_on"]):
        return None
    share = ", ".join(f"{v / total:.0%} of the steps on {k} thread{'s' if k != '1' else ''}"
                      for k, v in sorted(steps.items(), key=lambda kv: -kv[1]))
    return f"threads chosen as it ran (the faster in timed windows): {share}"


def _child_init(jobs: int = 1):
    """A worker takes SIGTERM as a plain stop (the parent's handler it inherited would report a stop of
    its own): the parent terminates its workers when it is stopped, and an engine a worker started is
    killed by its own watchdog when the worker goes. Its reference runs (and settling) get the free
    cores / ``jobs`` threads at most."""
    import signal

    from ..dem.jit import share_cores

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    share_cores(jobs)


def _parallel(sc, todo, options, args):
    """The runs in ``args.jobs`` worker processes: the packings are settled first (once each), then every
    (engine, packing) run; each worker keeps to one core."""
    from concurrent.futures import as_completed

    from .. import packing, workers
    from ..engines.launch import Interrupted, _Signals

    # workers from a fork server (toolkit.workers): this process may have started OpenMP's threads already
    seeds = sorted({seed for _, seed, _ in todo})
    print(f"{len(todo)} runs ({len(seeds)} packings) in {args.jobs} processes", flush=True)
    t0 = time.perf_counter()
    done = []
    with _Signals(), workers.pool(args.jobs, _child_init, (args.jobs,)) as pool:
        try:
            settling = {pool.submit(packing.initial, sc, s, True, False): s for s in seeds}
            for f in as_completed(settling):    # a log that is not a terminal hears of each one
                f.result()
                print(f"packing {settling[f]} ready ({time.perf_counter() - t0:.0f} s)", flush=True)
            futures = {pool.submit(_one, name, sc, seed, folder, options, False, args.use_nonempty, args.resume):
                       (name, seed, folder) for name, seed, folder in todo}
            for f in as_completed(futures):
                name, seed, folder = futures[f]
                info, error = f.result()
                print(f"[{name}] seed {seed} done -> {folder} ({time.perf_counter() - t0:.0f} s)", flush=True)
                done.append((name, folder, info, error))
        except (KeyboardInterrupt, Interrupted) as exc:
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()     # each worker stops its engine and records the interruption
            pool.shutdown(wait=True, cancel_futures=True)
            from ..checkpoint import NAME

            left = [folder for _, _, folder in todo if (folder / NAME).is_file()]
            if left:
                setattr(exc, "note", f"{len(left)} run{'s' if len(left) > 1 else ''} left a checkpoint in "
                        f"{'their folders' if len(left) > 1 else left[0]}: the same command with --resume continues "
                        f"{'them' if len(left) > 1 else 'it'}")
            raise
    order = {folder: k for k, (_, _, folder) in enumerate(todo)}
    return sorted(done, key=lambda d: order[d[1]])
