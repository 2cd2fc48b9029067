"""``runout emit SCENE --engine E -o DIR``: write an engine's inputs without running it."""
from __future__ import annotations

import sys

from .. import budget, engines
from . import common
from .common import load_scene, progress_flag
from .run import add_engine_options, engine_options


def add(sub):
    p = sub.add_parser("emit", help="write the inputs of an external engine (YADE scene folder, LIGGGHTS or "
                                    "LAMMPS case)")
    p.add_argument("scene")
    p.add_argument("--engine", required=True, choices=engines.with_inputs())
    p.add_argument("-o", "--out", required=True, help="case folder to write")
    p.add_argument("--seed", type=common.seed, default=None, help="packing seed (default: packing.seed)")
    p.add_argument("--use-nonempty", action="store_true",
                   help="write into a non-empty folder runout did not create (its files are kept untouched)")
    p.add_argument("--no-progress", action="store_true")
    add_engine_options(p, inputs_only=True)
    p.set_defaults(func=main)


def main(args):
    sc = load_scene(args.scene)
    est = common.preflight(sc, [args.out], args.seed, runs=False)  # writable folders; the budget is run's
    for r in budget.refusals(sc, est):      # the inputs are written; the user hears what run would say
        print(f"warning: runout run refuses this scene: {r.words()}", file=sys.stderr)
    options = {k: v for k, v in engine_options(args).items() if v is not None}
    path = engines.emit(args.engine, sc, args.out, args.seed, progress=progress_flag(args),
                        use_nonempty=args.use_nonempty, **options)
    engine = engines.get(args.engine)
    for d in engine.differences(sc, None, **engine.input_options(engines.check_options(args.engine, options))):
        print(f"difference: {d}")
    print(f"wrote {path}")
    print(f"run it: {engines.get(args.engine).rerun.format(dir=args.out, input=path.name)}")
    return 0
