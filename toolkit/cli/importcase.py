"""``runout import CASE_DIR -o RUN_DIR``: a case run by hand, read into a run folder ``compare`` accepts."""
from __future__ import annotations

from .. import engines
from . import common


def add(sub):
    p = sub.add_parser(
        "import", help="read a case folder run by hand (YADE, LIGGGHTS, LAMMPS) into a run folder",
        description="A case folder that runout wrote (runout emit, or a run's case/) and that was run by hand, "
                    "on this machine or elsewhere (copy the whole folder back), read into a run folder as if "
                    "runout had run it: result.json, final.csv, frames/. `runout compare` then takes it beside "
                    "runout's own runs. The case's runout-case.json names the engine and the packing seed, its "
                    "scene.toml the scene (it must be unchanged); LIGGGHTS and LAMMPS are read from their own "
                    "log (log.liggghts, log.lammps) and post/, YADE from out/.")
    p.add_argument("case", help="the case folder (holds runout-case.json and scene.toml)")
    p.add_argument("-o", "--out", required=True, help="run folder to write")
    p.add_argument("--use-nonempty", action="store_true",
                   help="write into a non-empty folder runout did not create (its files are kept untouched)")
    p.set_defaults(func=main)


def main(args):
    common.check_writable(args.out)
    info = engines.import_case(args.case, args.out, use_nonempty=args.use_nonempty)
    from ..errors import shown

    name = info["engine"] + (f" {info['engine_model']}" if info.get("engine_model") else "")
    print(f"[{name}] {info['status']} ({info['stop']}): {shown(info['message'])}")   # it may quote the log
    print(f"imported {args.case} -> {args.out}")
    return {"ok": common.EXIT_OK, "unstable": common.EXIT_NOT_OK}.get(info["status"], common.EXIT_FAILED)
