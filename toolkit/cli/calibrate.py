"""``runout calibrate SCENE --target METRIC=VALUE[±SIGMA] --vary KEY=LO:HI --seeds K [--jobs J] -o DIR``."""
from __future__ import annotations

from .. import calibrate, engines
from . import common


def add(sub):
    p = sub.add_parser(
        "calibrate", help="find the scene values that reproduce target metrics (noisy DEM, common packings)",
        description="Vary KEY over LO:HI until the runs' metrics meet the targets. Every candidate runs on the "
                    "same K packings (common random numbers); a local linear response surface fitted to every "
                    "evaluation gives Gauss-Newton steps (noise-tolerant: no decision rests on one noisy sign); "
                    "each round's candidates run in parallel; a rerun of the same command reuses the runs it "
                    "finds in DIR (resume). Writes DIR/calibration.json (the values, their uncertainty from the "
                    "seed spread through the local slope, every evaluation) and DIR/calibration.png. Metrics: "
                    "the comparison's names (front_q95, com_travel, h_over_l, ...) and, for a gate collapse, "
                    "collapse_runout, collapse_height, collapse_aspect.")
    p.add_argument("scene", help="scene file or template name")
    p.add_argument("--target", action="append", default=[], metavar="METRIC=VALUE[±SIGMA]",
                   help="a metric and the value to reach, with its standard uncertainty (±0.01, ±5%%; "
                        "+/- also accepted); repeatable")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=LO:HI",
                   help="a scene key (material.rolling_friction) or a sweep special key (friction, stiffness) "
                        "and its range; repeatable")
    p.add_argument("--seeds", type=common.seeds, default=3, metavar="K", help="packings per candidate (default 3)")
    p.add_argument("--seed", type=common.seed, default=None, help="the first packing seed (default: the scene's)")
    p.add_argument("--budget", type=common.processes, default=calibrate.BUDGET, metavar="N",
                   help=f"most candidates to evaluate (default {calibrate.BUDGET})")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a change to the scene first")
    p.add_argument("--engine", default="ref", choices=engines.names())
    p.add_argument("--jobs", "-j", type=common.processes, default=None, metavar="J",
                   help="worker processes (default: the number of CPUs)")
    p.add_argument("--timeout", type=common.timeout, default=None, help="seconds an external engine may run")
    p.add_argument("--force", action="store_true", help="rerun runs already in DIR (default: reuse them)")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.set_defaults(func=main)


def main(args):
    from .. import sweep

    targets = [calibrate.parse_target(t) for t in args.target]
    keys = [calibrate.parse_vary(v) for v in args.vary]
    fixed = {}
    for spec in args.set:
        k, (v,) = sweep.parse_assignment(spec, "--set", single=True)
        fixed[k] = v
    common.check_writable(args.out)
    options = {"timeout": args.timeout} if args.timeout is not None else {}
    result = calibrate.calibrate(args.scene, targets, keys, args.out, seeds=args.seeds, first_seed=args.seed,
                                 jobs=args.jobs, budget=args.budget, fixed=fixed, engine=args.engine,
                                 options=options, force=args.force)
    for line in calibrate.summary_lines(result):
        print(line)
    print(f"calibration: {args.out}/calibration.json, plot {result.get('plot', '-')}")
    if result.get("status") == "unreachable":
        return common.EXIT_UNREACHABLE
    return 0 if result.get("values") else 3
