"""``runout sweep SCENE --vary KEY=V1,V2 [...] [--seeds K] [--jobs J] -o OUT``, or ``--study dissertation``;
on a cluster ``--plan DIR`` [``--emit-slurm``], ``--run DIR --shard I/N`` and ``--collect DIR``."""
from __future__ import annotations

import sys

from .. import engines, sweep
from ..errors import RunoutError
from . import common
from .run import add_engine_options, engine_options


def add(sub):
    special = "; ".join(f"{k}: {v}" for k, v in sweep.SPECIAL_KEYS.items())
    p = sub.add_parser(
        "sweep", help="run a grid of scene changes x seeds in parallel (here or on a cluster); table (CSV, "
                      "Markdown) and plots",
        description="Run the cartesian product of the --vary lists, each point with --seeds packings, in "
                    "--jobs processes; write OUT/sweep.csv, OUT/sweep.md (mean, std, min, max over the "
                    "seeds of each metric), OUT/runs.csv, OUT/plots/<metric>_vs_<key>.png and "
                    "OUT/verdicts.json: runout compare's verdicts of every point against the base scene's "
                    "point (else the first point). "
                    "Values are TOML literals; a bare word is a string. Special keys: " + special + ". "
                    "--study dissertation varies the dissertation's parameters one at a time around the "
                    "standard scene. On a cluster: --plan DIR writes the manifest and settles every packing "
                    "once; --run DIR --shard I/N runs one slice (finished runs are kept); --collect DIR "
                    "writes the tables and verdicts of whatever finished.")
    p.add_argument("scene", nargs="?", default=None,
                   help="scene file or template name (optional with --vary template=... / scene=... or --study)")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a scene key (material.friction) or special key, and its values; repeat for a grid")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a change applied to every grid point (e.g. run.duration=0.5)")
    p.add_argument("--study", choices=sorted(sweep.STUDIES), default=None,
                   help="a ready study: " + "; ".join(f"{k}: {v['what']}" for k, v in sweep.STUDIES.items()))
    p.add_argument("--quick", action="store_true",
                   help="with --study: two values per parameter and fewer seeds (a few minutes on 2 cores)")
    p.add_argument("--engine", default="ref", choices=engines.names())
    p.add_argument("--seeds", type=common.seeds_or_auto, default=None, metavar="K|auto[:MAX]",
                   help="packings per grid point: seeds packing.seed .. packing.seed+K-1 (default 2; a "
                        "study sets its own); or auto: packings in rounds (3, 5, 8, 12 per point) until every "
                        "point's headline verdicts against its table's reference point are equivalent or "
                        "differ, at most MAX (default 12), judged as a group-sequential study (O'Brien-Fleming "
                        "alpha spending); only the points still open run the next round")
    p.add_argument("--seed", type=common.seed, default=None, help="the first packing seed")
    p.add_argument("--jobs", "-j", type=common.processes, default=None, metavar="J",
                   help="worker processes of the local executor (default: the number of CPUs)")
    p.add_argument("--force", action="store_true", help="rerun runs already in OUT (default: keep them)")
    p.add_argument("--use-nonempty", action="store_true",
                   help="write into a folder that is not a runout sweep, beside its files (none of the "
                        "names the sweep writes may be taken)")
    add_engine_options(p, keys=("timeout", "model"))   # one process per run: no MPI or threads here
    p.add_argument("--allow-large", action="store_true",
                   help="plan grid points past the resource limits (memory, particle-steps, steps, frames, "
                        "disk) that are otherwise refused before any run (docs/safety.md)")
    p.add_argument("--tolerance", action="append", default=[], metavar="METRIC=VALUE",
                   help="a metric's tolerance for the verdicts, as runout compare takes it: a percentage of "
                        "the reference point's mean (front_q95=3%%) or an absolute value in its unit")
    p.add_argument("-o", "--out", default=None, help="output folder (a sweep run here, start to end)")
    cl = p.add_argument_group("cluster: plan, run shards anywhere, collect")
    mode = cl.add_mutually_exclusive_group()
    mode.add_argument("--plan", metavar="DIR", default=None,
                      help="only plan: DIR/manifest.json (one entry per run) and every packing settled once "
                           "into DIR/cache")
    mode.add_argument("--run", metavar="DIR", default=None,
                      help="run the runs of the plan in DIR (or one --shard of them); finished runs are kept")
    mode.add_argument("--collect", metavar="DIR", default=None,
                      help="the tables, plots and verdicts of whatever finished in DIR; names what is missing")
    cl.add_argument("--shard", default=None, metavar="I/N",
                    help="with --run: the I-th of N slices (every N-th run from the I-th; 1 <= I <= N)")
    cl.add_argument("--executor", choices=sweep.EXECUTORS, default="local",
                    help="local: a process pool here (--jobs); dask: a running Dask scheduler "
                         "(pip install 'runout[dask]')")
    cl.add_argument("--scheduler", default=None, metavar="ADDRESS", help="with --executor dask: tcp://host:port")
    cl.add_argument("--scheduler-file", default=None, metavar="F",
                    help="with --executor dask: the file `dask scheduler --scheduler-file F` wrote")
    cl.add_argument("--emit-slurm", action="store_true",
                    help="with --plan: also DIR/slurm/shards.sbatch (a job array, one shard per task), "
                         "collect.sbatch (after the array, afterany) and submit.sh")
    cl.add_argument("--shards", type=common.processes, default=None, metavar="N",
                    help="with --emit-slurm: array tasks (default: one per 8 runs)")
    cl.add_argument("--throttle", type=common.processes, default=None, metavar="M",
                    help="with --emit-slurm: at most M array tasks at once (--array=0-(N-1)%%M)")
    cl.add_argument("--sbatch", action="append", default=[], metavar="OPTION",
                    help="with --emit-slurm: an #SBATCH option for both jobs, e.g. --sbatch=--partition=short "
                         "(repeat)")
    p.set_defaults(func=main)


def _refuse(args, what, *names):
    given = [n for n in names if getattr(args, n.lstrip("-").replace("-", "_")) not in (None, False, [])]
    if given:
        raise RunoutError(f"{what} takes no {', '.join(given)}")


def _executor(args) -> dict:
    sweep.executors.check(args.executor, args.scheduler, args.scheduler_file)
    return {"executor": args.executor, "scheduler": args.scheduler, "scheduler_file": args.scheduler_file}


def _done(res) -> int:
    bad = [r for r in res["rows"] if r["status"] != "ok"]
    print(f"table: {res['md']} and {res['csv']}; {len(res['plots'])} plots in {res['out'] / 'plots'}; "
          f"verdicts: {res['verdicts_json']}")
    missing = len(res.get("missing") or ())
    if bad:
        print(f"{len(bad)} of {len(res['rows'])} runs did not end ok" + (f" ({missing} not finished)" if missing
                                                                          else "") + " (see the table)")
    return 0 if not bad else 3


def main(args):
    if args.emit_slurm and not args.plan:
        raise RunoutError("--emit-slurm goes with --plan DIR (the scripts run that plan's shards)")
    if not args.emit_slurm:
        _refuse(args, "without --emit-slurm, runout sweep", "--shards", "--throttle", "--sbatch")
    if args.shard and not args.run:
        raise RunoutError("--shard goes with --run DIR")
    if args.run or args.collect:
        _refuse(args, "--run / --collect (the plan holds the grid)", "scene", "--vary", "--set", "--study",
                "--quick", "--seeds", "--seed", "--timeout", "--allow-large", "--tolerance", "--out",
                "--use-nonempty")
    if args.collect:
        _refuse(args, "--collect", "--force", "--jobs", "--scheduler", "--scheduler-file")
        return _done(sweep.collect(args.collect))
    if args.run:
        ex = _executor(args)
        p = sweep.load_plan(args.run)
        shard = sweep.parse_shard(args.shard) if args.shard else None
        rows = sweep.execute(p, ex["executor"], jobs=args.jobs, shard=shard, force=args.force,
                             scheduler=ex["scheduler"], scheduler_file=ex["scheduler_file"])
        bad = [r for r in rows if r["status"] != "ok"]
        print(f"{len(rows) - len(bad)} of {len(rows)} runs ended ok; tables: runout sweep --collect {args.run}")
        return 0 if not bad else 3

    out = args.plan or args.out
    if out is None:
        raise RunoutError("give -o OUT (a sweep run here) or --plan DIR (a plan for shards)")
    if args.plan and args.out:
        raise RunoutError("--plan DIR is the output folder: give no -o")
    if args.emit_slurm:
        for o in args.sbatch:            # before planning and settling, not after
            sweep.executors.sbatch_option(o)
    else:
        _executor(args)
    common.check_writable(out)
    from ..analysis import verdicts

    fixed = {}
    for spec in args.set:
        k, (v,) = sweep.parse_assignment(spec, "--set", single=True)
        fixed[k] = v
    options = {k: v for k, v in engine_options(args).items() if v is not None}
    design = None
    if isinstance(args.seeds, tuple):
        from ..analysis import sequential

        if args.plan:
            raise RunoutError("--seeds auto decides each round from the last round's verdicts, so it runs the "
                              "sweep itself (here, or on a cluster with --executor dask): give -o OUT, not --plan "
                              "(or plan a fixed number with --seeds K)")
        design = sequential.design(args.seeds[1])
        args.seeds = design.looks[0]
    if args.study:
        if args.vary or args.scene:
            raise RunoutError("--study runs its own grid around its own scene: give no SCENE and no --vary")
        base, groups, k, title = sweep.study_plan(args.study, args.quick)
        grid = {"base": base, "groups": groups, "title": title, "seeds": args.seeds or k}
    else:
        if args.quick:
            raise RunoutError("--quick goes with --study")
        if not args.vary:
            raise RunoutError("nothing to vary: give --vary KEY=V1,V2,... (or --study dissertation)")
        grid = {"base": args.scene, "axes": [sweep.parse_assignment(v) for v in args.vary],
                "seeds": args.seeds if args.seeds is not None else 2}
    grid.update(out_dir=out, engine=args.engine, first_seed=args.seed, fixed=fixed, options=options,
                allow_large=args.allow_large, use_nonempty=args.use_nonempty,
                tolerances=dict(verdicts.parse_tolerance(t) for t in args.tolerance))
    if args.plan:
        _refuse(args, "--plan (shards run it later)", "--force", "--scheduler", "--scheduler-file")
        if args.executor != "local":
            raise RunoutError("--plan only plans (and settles here): give --executor to --run")
        p = sweep.plan(grid.pop("base"), own_cache=True, **grid)
        n = sweep.settle(p, jobs=args.jobs)
        print(f"planned {len(p.tasks)} runs in {p.root} (manifest.json); {n} packings settled into {p.cache}")
        if args.emit_slurm:
            shards = args.shards or max(1, -(-len(p.tasks) // 8))
            if shards > len(p.tasks):   # an array task with no run would only queue and exit
                print(f"note: --shards {shards} for {len(p.tasks)} runs: {len(p.tasks)} array tasks of one run each "
                      "(more would run nothing)", file=sys.stderr)
                shards = max(len(p.tasks), 1)
            from ..sweep.executors import slurm_resources

            need = slurm_resources(p.tasks, shards, args.jobs or 1)
            paths = sweep.emit_slurm(p.root, shards, args.throttle, args.sbatch, jobs=args.jobs or 1, resources=need)
            print(f"SLURM: bash {paths['submit.sh']} submits {paths['shards.sbatch'].name} ({shards} array tasks) "
                  f"and then {paths['collect.sbatch'].name}")
        else:
            print(f"run: runout sweep --run {p.root} --shard I/N (I = 1..N), anywhere; then runout sweep "
                  f"--collect {p.root}")
        return 0
    if design is not None:
        from ..sweep.rounds import sweep_in_rounds

        grid.pop("seeds")
        res = sweep_in_rounds(grid.pop("base"), design, jobs=args.jobs, force=args.force, **grid, **_executor(args))
        for line in res["summary"]:
            print(line)
        return _done(res)
    return _done(sweep.sweep(grid.pop("base"), jobs=args.jobs, force=args.force, **grid, **_executor(args)))
