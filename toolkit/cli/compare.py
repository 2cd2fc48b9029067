"""``runout compare RUN_DIR ... -o REPORT [--across-scenes] [--tolerance METRIC=VALUE]``: verdicts
(equivalent | differ | inconclusive) on the means of groups of runs."""
from __future__ import annotations

from pathlib import Path

from ..errors import RunoutError
from .common import load_scene, most_packings


def add(sub):
    p = sub.add_parser("compare", help="compare runs of one scene (engines, seeds) and write a report",
                       description="Compare runs of one scene across engines: for every metric the difference "
                       "of the groups' means with its 95 %% confidence interval (Welch's t, or paired where both "
                       "ran the same packings) and a verdict: equivalent (within the metric's tolerance, two "
                       "one-sided tests), differ (significant after Holm's adjustment and beyond the tolerance) "
                       "or inconclusive (with the packings per group that would settle it). A RUN_DIR is a run "
                       "folder (it holds result.json) or a folder holding runs below it (e.g. the OUT of "
                       "`runout run --engine all --seeds K`). Runs are grouped by engine; LABEL=RUN_DIR puts "
                       "runs into groups of your own instead.")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folder, folder of runs, or LABEL=folder")
    p.add_argument("-o", "--out", required=True, metavar="REPORT", help="report folder (report.md, metrics.json, PNGs)")
    p.add_argument("--across-scenes", action="store_true",
                   help="allow runs of different scenes (a parameter study); the report lists the keys that differ")
    p.add_argument("--scene", action="append", default=[], metavar="SCENE",
                   help="scene file to take the keys of runs whose result.json lacks them (repeatable)")
    p.add_argument("--use-nonempty", action="store_true",
                   help="write into a non-empty folder runout did not create (its files are kept untouched)")
    p.add_argument("--tolerance", action="append", default=[], metavar="METRIC=VALUE",
                   help="a metric's tolerance: a percentage of the reference mean (front_q50=3%%) or an "
                        "absolute value in its unit (depth_max=0.002); repeatable (defaults: docs/results.md)")
    p.add_argument("--metrics", default=None, metavar="A,B,...",
                   help="the headline family for your question: these metrics are judged under their own Holm "
                        "adjustment and lead the report (default: front_q90, com_travel, h_over_l, deposit_area)")
    p.add_argument("--sequential", type=most_packings, default=None, metavar="MAX",
                   help="judge the runs as a study in rounds of at most MAX packings per group: looks at 3, 5, 8, "
                        "12 ... packings (seed order) each at the alpha it spends (O'Brien-Fleming), a verdict once "
                        "reached standing; the design `runout run --seeds auto:MAX` judges by")
    p.set_defaults(func=main)


def parse_runs(items):
    """A list of folders, or {label: [folders]} when every item is LABEL=folder."""
    labelled, plain = {}, []
    for it in items:
        if "=" in it and not Path(it).exists():
            label, _, folder = it.partition("=")
            if not label or not folder:
                raise RunoutError(f"{it}: expected LABEL=RUN_DIR")
            labelled.setdefault(label, []).append(folder)
        else:
            plain.append(it)
    if labelled and plain:
        raise RunoutError("give every run as LABEL=RUN_DIR or none: " + ", ".join(plain) + " has no label")
    return labelled or plain


def refuse_report_among_inputs(out: Path, runs):
    """The report folder is never one of the compared folders, inside one or around one: a rerun of the
    report clears what the last one wrote there, and that would be a run's result."""
    folders = [f for fs in runs.values() for f in fs] if isinstance(runs, dict) else list(runs)
    o = out.resolve()
    for f in folders:
        r = Path(f).resolve()
        if o == r or r in o.parents or o in r.parents:
            where = "one of" if o == r else "inside" if r in o.parents else "around"
            raise RunoutError(f"-o {out}: the report folder would be {where} "
                              f"the compared run folders ({f}); write the report elsewhere")


def main(args):
    from .. import compare
    from ..analysis import sequential, verdicts
    from ..report import markdown

    from ..runfolder import RunFolder

    tolerances = dict(verdicts.parse_tolerance(s) for s in args.tolerance)
    headline = verdicts.check_headline(args.metrics.split(",")) if args.metrics is not None else None
    scenes = [load_scene(s) for s in args.scene]
    runs = parse_runs(args.runs)
    refuse_report_among_inputs(Path(args.out), runs)
    with RunFolder(args.out, compare.REPORT_FILES, allow_foreign=args.use_nonempty, what="report folder"):
        report = compare.compare(runs, Path(args.out), across_scenes=args.across_scenes,
                                 scenes=scenes, tolerances=tolerances, headline=headline,
                                 design=sequential.design(args.sequential) if args.sequential else None)
    for line in markdown.headline_lines(compare.read_metrics(report.parent)):
        print(line)
    print(f"report: {report}")
    return 0
