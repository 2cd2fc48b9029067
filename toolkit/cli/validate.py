"""``runout validate collapse|effects [--quick] -o DIR`` and ``runout validate scene --aspect A -o FILE``."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from .. import engines
from ..errors import RunoutError
from . import common


def _numbers(text: str, what: str, lo: float, hi: float, example: str) -> list:
    """A comma-separated list of distinct numbers from ``lo`` to ``hi`` (an option's value)."""
    out = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{part!r} is not a number ({what}: e.g. {example})") from None
        if not math.isfinite(v) or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{what} {part}: must be from {lo:g} to {hi:g}")
        out.append(v)
    if len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"{text}: a value is repeated")
    return out


def _aspects(text: str) -> list:
    return _numbers(text, "aspect ratio", 0.1, 20, "0.5,2,8")


INCLINE = ("a reservoir released on a long rough incline at several angles; the thickness h_stop of the layer its "
           "tail leaves, fitted with Pouliquen's law tan(theta) = tan(theta1) + (tan(theta2) - tan(theta1))/(1 + "
           "h_stop/(L d)): OUT/incline.md, incline.json, incline-runs.csv, figures/")


def _counts(text: str) -> list:
    return _numbers(text, "grains across L0", 2, 1000, "20,40")


def _angles(text: str) -> list:
    return _numbers(text, "angle (degrees)", 1, 50, "20,22,24")


def _study_angles() -> str:
    from ..incline import STUDIES

    return "; ".join(f"{k} " + ", ".join(f"{a:g}" for a in v["angles"]) for k, v in STUDIES.items())


def _reservoir(text: str) -> tuple:
    """``L,H``: the reservoir's length and depth in mean diameters (equal values allowed)."""
    parts = text.split(",")
    check = common.positive_number(10000)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{common.shown(text)}: give the length and the depth, e.g. 50,25")
    return tuple(check(p) for p in parts)


def _study_setup(key: str) -> str:
    from ..incline import STUDIES

    def text(v):
        return " x ".join(f"{x:g}" for x in v) if isinstance(v, tuple) else f"{v:g}"

    return "; ".join(f"{k} {text(v[key])}" for k, v in STUDIES.items())


def _one_engine(text: str) -> str:
    known = engines.names()
    if text not in known:
        raise argparse.ArgumentTypeError(f"{common.shown(text)!r} is no engine (choose one of {', '.join(known)})")
    return text


def _fixed_seeds(text: str) -> int:
    """A number of packings; ``auto`` is refused by why: only the collapse study has verdicts (each
    column's runout against the published law) for packings in rounds to settle."""
    if text.strip().partition(":")[0] == "auto":
        raise argparse.ArgumentTypeError(
            "auto: packings in rounds settle verdicts, and of the validations only `validate collapse` has them "
            "(each column's runout against the published law); this study fits laws with 95 % intervals, so "
            "give --seeds K (more packings narrow the intervals)")
    return common.seeds(text)


def _tolerance(text: str) -> float:
    """A relative tolerance for the law: a fraction, e.g. 0.2 for +-20 %."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{common.shown(text)!r} is not a number (a fraction, e.g. 0.2)") from None
    if not math.isfinite(v) or not 0 < v < 10:
        raise argparse.ArgumentTypeError(f"{common.shown(text)}: a fraction of the law, above 0 and below 10")
    return v


def _study_options(q, quick: str, per: str, on: str, rounds: bool = False):
    """The options every study takes: ``quick`` says what --quick cuts, ``per`` what a packing count is per
    (a column, an angle), ``on`` what --set changes; ``rounds``: --seeds takes auto[:MAX]."""
    q.add_argument("--quick", action="store_true", help=quick)
    if rounds:
        q.add_argument("--seeds", type=common.seeds_or_auto, default=None, metavar="K|auto[:MAX]",
                       help=f"packings per {per}; or auto: packings in rounds (3, 5, 8, 12) until each column's "
                            "runout agrees with the experiments' law or differs from it (group-sequential, "
                            "O'Brien-Fleming-type alpha spending), at most MAX per column (default 12)")
    else:
        q.add_argument("--seeds", type=_fixed_seeds, default=None, metavar="K", help=f"packings per {per}")
    q.add_argument("--seed", type=common.seed, default=1, help="the first packing seed (default 1)")
    q.add_argument("--jobs", "-j", type=common.processes, default=None, metavar="J",
                   help="worker processes (default: the number of CPUs)")
    q.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"a scene change on every {on} (e.g. material.rolling_friction=0.3)")
    q.add_argument("--force", action="store_true", help="rerun runs already in OUT (default: keep them)")
    q.add_argument("-o", "--out", required=True, help="output folder")


def _engine_option(q, runs: str):
    """--engine E and every engine's run options (--np, --yade-model, ...)."""
    from .run import add_engine_options

    q.add_argument("--engine", default="ref", type=_one_engine, metavar="E",
                   help=f"the engine that runs every {runs} ({', '.join(engines.names())}; default ref)")
    add_engine_options(q)


def add(sub):
    p = sub.add_parser("validate", help="validate the model against experiments (column collapse, rough incline)",
                       description="Column collapses over aspect ratios a = H0/L0 against the published laws "
                                   "(Lube 2005, Lajeunesse 2005, Balmforth & Kerswell 2005; Staron & Hinch 2005, "
                                   "Zenit 2005): the runout (L_inf - L0)/L0 and final height H_inf/L0 as the papers "
                                   "define them, fitted exponents and prefactors with 95 % intervals; and deposits "
                                   "on a rough incline, h_stop(theta), against Pouliquen's law (Pouliquen 1999, "
                                   "Pouliquen & Forterre 2002). Figures, a Markdown report and JSON.")
    vs = p.add_subparsers(dest="study", required=True, metavar="STUDY")
    for name, what in (("collapse", "a from 0.5 to 8 and one point with twice the grains across L0: "
                        "OUT/validation.md, validation.json, runs.csv, figures/"),
                       ("effects", "what rolling resistance, grain and basal friction, disks vs spheres, grains "
                        "across L0 and polydispersity each do to the prefactor and the exponent: OUT/effects.md, "
                        "effects.json, figures/")):
        q = vs.add_parser(name, help=what, description=what)
        _study_options(q, "fewer columns and packings (minutes on 2 cores)", "column", "column",
                       rounds=name == "collapse")
        if name == "collapse":
            q.add_argument("--tolerance", type=_tolerance, default=None, metavar="REL",
                           help="how close to the experiments' law a column's mean runout must be to agree with it, "
                                "a fraction of the law (default 0.2: the law's own step at its crossover)")
            q.add_argument("--aspects", type=_aspects, default=None, metavar="A1,A2,...",
                           help="nominal aspect ratios instead of the study's (settled they are ~0.82 of it)")
            res = q.add_mutually_exclusive_group()
            res.add_argument("--no-resolution", action="store_true",
                             help="leave out the point with twice the grains across L0")
            res.add_argument("--resolution", type=_counts, default=None, metavar="N1,N2,...",
                             help="instead of the study's resolution points: every aspect again at each of these "
                                  "grain counts across L0 (e.g. --aspects 2,6 --grains-across 10 --resolution 20,40)")
            q.add_argument("--grains-across", type=common.positive_number(1000), default=None, metavar="N",
                           help="mean diameters across L0 (default: 20; 12 with --quick)")
            q.add_argument("--rough-base", type=common.positive_number(10.0), default=None, metavar="F",
                           help="a rough floor: fixed grains of F x the mean radius, touching")
            _engine_option(q, "column")
        q.set_defaults(func=main)
    q = vs.add_parser("incline", help=INCLINE, description=INCLINE)
    _study_options(q, "fewer angles and packings, a smaller reservoir (minutes on 2 cores)", "angle", "run")
    q.add_argument("--angles", type=_angles, default=None, metavar="T1,T2,...",
                   help="inclinations in degrees instead of the study's (" + _study_angles() + ")")
    q.add_argument("--reservoir", type=_reservoir, default=None, metavar="L,H",
                   help="the reservoir's length and depth in mean diameters (default: " + _study_setup("reservoir") + ")")
    q.add_argument("--bed-length", type=common.positive_number(100000), default=None, metavar="L",
                   help="the rough bed's length in mean diameters, at least twice the reservoir's (default: "
                        + _study_setup("length") + ")")
    q.add_argument("--duration", type=common.positive_number(3600), default=None, metavar="T",
                   help="simulated time of each release in s (default: " + _study_setup("duration") + ")")
    _engine_option(q, "release")
    q.set_defaults(func=main_incline)
    s = vs.add_parser("scene", help="write one of the validation's collapse scenes (to calibrate, or to run)",
                      description="Write the validation's column-collapse scene at a nominal aspect ratio.")
    s.add_argument("--aspect", type=float, required=True, help="nominal a = H0/L0 (settled: ~0.82 of it)")
    s.add_argument("--grains-across", type=float, default=None, help="mean diameters across L0 (default 20)")
    s.add_argument("--spread", type=float, default=None, help="radii r_mean x [1 - s, 1 + s] (default 0.2)")
    s.add_argument("--width", type=common.positive_number(10.0), default=None, metavar="L0",
                   help="column width L0 in m (default 0.05)")
    s.add_argument("--rough-base", type=common.positive_number(10.0), default=None, metavar="F",
                   help="a rough floor: fixed grains of F x the mean radius, touching")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a scene change")
    s.add_argument("-o", "--out", required=True, help="scene file to write")
    s.add_argument("--force", action="store_true", help="replace the scene file if it exists")
    s.set_defaults(func=main_scene)


def _fixed(specs) -> dict:
    from .. import sweep

    fixed = {}
    for spec in specs:
        k, (v,) = sweep.parse_assignment(spec, "--set", single=True)
        fixed[k] = v
    return fixed


def main(args):
    from .. import validate

    common.check_writable(args.out)
    fixed = _fixed(args.set)
    if args.study == "collapse":
        engine, options = _engine_and_options(args)
        seeds, design = _collapse_seeds(args)
        data = validate.run_collapse(args.out, quick=args.quick, seeds=seeds, first_seed=args.seed, design=design,
                                     tolerance=args.tolerance if args.tolerance is not None else
                                     validate.agreement.TOLERANCE,
                                     jobs=args.jobs, fixed=fixed, force=args.force, aspects=args.aspects,
                                     resolution=_resolution(args),
                                     grains_across=args.grains_across, base_roughness=args.rough_base,
                                     engine=engine, options=options)
        f = data["fits"].get("all")
        if f:
            print(f"runout = {f['prefactor']:.3g} a^{f['exponent']:.3g} (exponent 95 % interval "
                  f"[{f['exponent_ci'][0]:.3g}, {f['exponent_ci'][1]:.3g}]); experiments 1.2 a, 1.9 a^(2/3) at large a")
        else:
            from ..analysis.fits import MIN_SPAN

            print(f"no runout law fitted: it needs three measured columns whose settled a span at least {MIN_SPAN:g}x")
        for line in validate.agreement.summary_lines(data["law"]) if data.get("law") else []:
            print(line)
        for r in data.get("resolution") or []:
            words = ", ".join(f"{k} {s['verdict']}" for k, s in (r.get("steps") or {}).items())
            print(f"a = {r['nominal']:g}, {r['grains_across'][0]:.3g} -> {r['grains_across'][1]:.3g} across: {words} "
                  f"(equivalent: converged within {100 * validate.CONVERGED:g} %)")
    else:
        data = validate.run_effects(args.out, quick=args.quick, seeds=args.seeds, first_seed=args.seed,
                                    jobs=args.jobs, fixed=fixed, force=args.force)
    print(f"report: {data['report']} ({data['wall_seconds']:.0f} s)")
    bad = [r for r in data["runs"] if not r.get("collapse")]
    if bad:
        print(f"{len(bad)} of {len(data['runs'])} runs could not be measured (see the report)")
    return 0 if not bad else 3


def _collapse_seeds(args):
    """(packings per column, None) for --seeds K, or (None, its design) for --seeds auto[:MAX]."""
    if not isinstance(args.seeds, tuple):
        return args.seeds, None
    from ..analysis import sequential

    return None, sequential.design(args.seeds[1])


def _resolution(args):
    """The resolution points (nominal a, grains across) of --no-resolution / --resolution; None: the study's."""
    if args.no_resolution:
        return ()
    if args.resolution is None:
        return None
    from .. import validate

    spec = validate.STUDIES["collapse"]["quick" if args.quick else "full"]
    aspects, main = args.aspects or spec[0], args.grains_across or spec[2]
    if main in args.resolution:
        raise RunoutError(f"--resolution {main:g}: the columns' own grain count (--grains-across); give the others")
    return tuple((a, n) for a in aspects for n in args.resolution)


def _engine_and_options(args):
    """The engine a validation runs in and its run options, refused before any work where it cannot run."""
    from .run import engine_options

    why = engines.unavailable(args.engine)
    if why:
        raise RunoutError(f"validate {args.study} --engine {args.engine}: {why}")
    return args.engine, engines.check_options(args.engine, engine_options(args))


def main_incline(args):
    from .. import incline

    common.check_writable(args.out)
    engine, options = _engine_and_options(args)
    setup = {k: v for k, v in (("reservoir", args.reservoir), ("length", args.bed_length),
                                ("duration", args.duration)) if v is not None}
    data = incline.run_incline(args.out, quick=args.quick, seeds=args.seeds, first_seed=args.seed, jobs=args.jobs,
                               fixed=_fixed(args.set), force=args.force, angles=args.angles, engine=engine,
                               options=options, setup=setup)
    f = data["fits"].get("h_top")
    if f:
        ci = lambda k: (f" [{f[k + '_ci'][0]:.3g}, {f[k + '_ci'][1]:.3g}]" if f.get(k + "_ci") else "")  # noqa: E731
        loose = [k for k, ok in f["determined"].items() if not ok]
        print(f"h_stop/d = L (tan theta2 - tan theta)/(tan theta - tan theta1): theta1 {f['theta1']:.3g}{ci('theta1')} deg, "
              f"theta2 {f['theta2']:.3g}{ci('theta2')} deg, L {f['L']:.3g}{ci('L')} (95 %); glass beads 20.9 and 32.8 deg"
              + (f"; not determined by these runs: {', '.join(loose)}" if loose else ""))
    else:
        print("Pouliquen's law not fitted: fewer than 4 layers at 3 angles (see the report)")
    print(f"report: {data['report']} ({data['wall_seconds']:.0f} s)")
    bad = [r for r in data["runs"] if not r.get("deposit")]
    if bad:
        print(f"{len(bad)} of {len(data['runs'])} runs could not be measured (see the report)")
    return 0 if not bad else 3


def main_scene(args):
    from .. import scene as scene_mod
    from .. import validate

    kw = {}
    if args.grains_across is not None:
        kw["grains_across"] = args.grains_across
    if args.spread is not None:
        kw["spread"] = args.spread
    if args.width is not None:
        kw["L0"] = args.width
    if args.rough_base is not None:
        kw["base_roughness"] = args.rough_base
    raw = validate.collapse_raw(args.aspect, **kw)
    out = Path(args.out)
    try:
        sc = scene_mod.from_dict(raw, out)
        fixed = _fixed(args.set)
        if fixed:
            sc = sc.with_changes(fixed)
    except scene_mod.SceneError as exc:
        raise RunoutError(str(exc)) from None
    common.output_file(out, args.force, "scene file")
    validate.write_scene(sc.raw, out, header=f"# column collapse of the validation study, nominal a = {args.aspect:g} "
                                             f"(settled about {validate.SETTLED_FRACTION * args.aspect:.3g}); "
                                             "written by runout validate scene")
    print(f"scene: {out}")
    return 0
