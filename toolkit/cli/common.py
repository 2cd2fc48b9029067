"""Helpers the subcommands share: loading a scene with its warnings shown, the checked types of
their options, and the checks made before any work starts (output folders, the packing cache, the
resource budget)."""
from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path

from .. import scene as scene_mod
# --np, --threads, --jobs: 1 to MAX_PROCESSES; --timeout, --checkpoint: up to MAX_TIMEOUT s (a plan's options
# are held to the same bounds by toolkit.engines.check_options)
from ..engines import MAX_PROCESSES, MAX_TIMEOUT
from ..errors import RunoutError, shown

MAX_SEED = scene_mod.MAX_SEED   # a packing seed: numpy's generators take any, folders and JSON an int64
MAX_SEEDS = 1000           # packings per run or grid point

# the exit status of every command; `runout --help` prints this table and README.md holds it (a test
# keeps the two the same)
EXIT_OK, EXIT_ERROR, EXIT_NOT_OK, EXIT_FAILED, EXIT_UNREACHABLE, EXIT_INTERRUPTED = 0, 2, 3, 4, 5, 130
EXIT_CODES = (
    (EXIT_OK, "done: every run ended ok, the calibration found its value; `check`: `run` would start the scene "
              "(with --allow-large where a limit line says so)"),
    (1, "a bug in runout (a Python traceback): please report it"),
    (EXIT_ERROR, "refused or stopped with a message: bad input (the file, the key and what is wrong), a limit "
                 "`runout check` lists (`check`: one no flag lifts), a folder runout may not write, a file the system "
                 "refused"),
    (EXIT_NOT_OK, "ran, but a run did not end ok (unstable: its result.json says why), a sweep, validation or "
                  "calibration point did not, or a calibration gave no value"),
    (EXIT_FAILED, "`run`, `import`: an engine failed (not installed, crashed, or ran past --timeout), or a case "
                  "imported did not end; its log is named"),
    (EXIT_UNREACHABLE, "`calibrate`: a target lies beyond what the --vary range reaches (the range it did "
                       "reach is printed)"),
    (EXIT_INTERRUPTED, "interrupted (Ctrl-C, SIGTERM): the engines were stopped, finished runs kept; a reference, "
                       "YADE, LIGGGHTS or LAMMPS run left a checkpoint that `--resume` continues"),
)


def exit_table() -> str:
    """EXIT_CODES as the lines of `runout --help`'s epilogue."""
    import textwrap

    return "exit status:\n" + "\n".join(textwrap.fill(text, 100, initial_indent=f"  {code:<4} ",
                                                      subsequent_indent=" " * 7) for code, text in EXIT_CODES)


def load_scene(path):
    sc = scene_mod.load(path)
    for w in sc.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return sc


def progress_flag(args):
    """None lets the bar decide (on a terminal only); --no-progress turns it off."""
    return False if getattr(args, "no_progress", False) else None


# ----------------------------------------------------------------------------------------------
# option types: argparse reports a bad value as "argument --np: ..." and exits 2, no traceback


def _integer(text: str, low: int, high: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shown(text)!r} is not an integer ({what})") from None
    if not low <= v <= high:
        raise argparse.ArgumentTypeError(f"{v}: must be from {low} to {high} ({what})")
    return v


def seed(text: str) -> int:
    """A packing seed: 0 to 2^63 - 1."""
    return _integer(text, 0, MAX_SEED, "a packing seed")


def seeds(text: str) -> int:
    """A number of packings: 1 to MAX_SEEDS."""
    return _integer(text, 1, MAX_SEEDS, "packings")


def seeds_or_auto(text: str):
    """A number of packings (:func:`seeds`), or ``auto`` / ``auto:MAX``: packings in rounds until the
    verdicts settle, at most MAX per engine (default 12) -> ("auto", MAX)."""
    from ..analysis import sequential

    word, sep, rest = text.strip().partition(":")
    if word != "auto":
        if sep:
            raise argparse.ArgumentTypeError(f"{shown(text)!r}: expected a number of packings, auto or auto:MAX")
        return seeds(text)
    return ("auto", most_packings(rest) if sep else sequential.MAX_DEFAULT)


def most_packings(text: str) -> int:
    """The most packings per group of a study in rounds: from its first look (3) to MAX_SEEDS."""
    from ..analysis import sequential

    first = sequential.SCHEDULE[0]
    return _integer(text, first, MAX_SEEDS, f"the most packings of a study in rounds, from its first look ({first})")


def processes(text: str) -> int:
    """A count of processes or threads: 1 to MAX_PROCESSES."""
    return _integer(text, 1, MAX_PROCESSES, "processes or threads")


def timeout(text: str) -> float:
    """Seconds, finite and > 0 (nan, inf and negative refused: leave the option out for no limit)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shown(text)!r} is not a number of seconds") from None
    if not math.isfinite(v) or not 0 < v <= MAX_TIMEOUT:
        raise argparse.ArgumentTypeError(f"{shown(text)}: must be a number of seconds above 0 and at most "
                                         f"{MAX_TIMEOUT} (leave --timeout out for no limit)")
    return v


def interval(text: str) -> float:
    """Seconds between two events, finite and >= 0 (0: never)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shown(text)!r} is not a number of seconds") from None
    if not math.isfinite(v) or not 0 <= v <= MAX_TIMEOUT:
        raise argparse.ArgumentTypeError(f"{shown(text)}: must be a number of seconds from 0 (never) to {MAX_TIMEOUT}")
    return v


def positive_number(high: float):
    """A finite number in (0, high]."""
    def check(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{shown(text)!r} is not a number") from None
        if not math.isfinite(v) or not 0 < v <= high:
            raise argparse.ArgumentTypeError(f"{shown(text)}: must be above 0 and at most {high:g}")
        return v
    return check


def launcher(text: str) -> str:
    """An MPI launcher template: a command line whose only field is {np} (e.g. ``srun -n {np}``).

    Checked here, once, as the engine runner reads it (``{np}`` replaced by the count, then split
    as a shell would): any other brace, an unbalanced quote or a control character is refused."""
    bad = next((ch for ch in text if not ch.isprintable()), None)
    if bad is not None:
        raise argparse.ArgumentTypeError(f"{shown(text)!r}: holds the control character {shown(bad)!r}")
    rest = text.replace("{np}", "")
    if "{" in rest or "}" in rest:
        k = min(x for x in (rest.find("{"), rest.find("}")) if x >= 0)
        raise argparse.ArgumentTypeError(f"{shown(text)!r}: the only field allowed is {{np}} (the process "
                                         f"count), not {shown(rest[k:k + 12])!r}")
    try:
        words = shlex.split(text.replace("{np}", "2"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{shown(text)!r}: not a command line ({exc})") from None
    if not words:
        raise argparse.ArgumentTypeError("an empty launcher: give a command, e.g. \"srun -n {np}\"")
    return text


# ----------------------------------------------------------------------------------------------
# before any work


def output_file(path, force: bool, what: str = "output file") -> Path:
    """``path`` for a command's single output file (-o FILE): refused when it exists, unless ``force``,
    and always when it is a symbolic link or not a file (runout never writes through a link)."""
    p = Path(path)
    if p.is_symlink():
        raise RunoutError(f"{p}: is a symbolic link; the {what} is not written through it (move it away)")
    if p.exists() and not p.is_file():
        raise RunoutError(f"{p}: exists and is not a file; give another {what}")
    if p.exists() and not force:
        raise RunoutError(f"{p}: exists; not overwritten (pass --force to replace it)")
    check_writable(p.parent if str(p.parent) else Path("."), f"the {what}'s folder")
    return p


def check_writable(folder, what: str = "output folder"):
    """Raise RunoutError unless files can be written in ``folder`` (made if missing)."""
    from ..packing import writable_problem

    problem = writable_problem(folder)
    if problem:
        raise RunoutError(f"{what}: {shown(problem)}")


def preflight(scene, out_dirs, seed: int | None = None, allow_large: bool = False, runs: bool = True):
    """What ``run`` checks before settling or running anything: every output folder and the packing
    cache can be written, and none of :func:`toolkit.budget.refusals` holds (the costs, lifted by
    ``--allow-large``; a time step no engine runs right, lifted by nothing) -- the list ``runout check``
    prints. ``runs=False`` (build, emit: nothing is run here) checks only the folders. Returns the
    budget's estimate."""
    from .. import budget, packing

    outs = list(dict.fromkeys(Path(d) for d in out_dirs))
    seed = scene.packing.seed if seed is None else seed
    for d in outs:
        check_writable(d)
    est = budget.estimate(scene, seed)
    from ..engines import run_files

    found = [r for r in budget.refusals(scene, est, outs[0] if outs else None, writes=run_files())
             if runs and not (allow_large and r.lifted_by == budget.OVERRIDE)]
    if found:
        raise budget.BudgetError(f"{scene.label}: refused before starting: " + "; ".join(r.words() for r in found)
                                 + " (docs/safety.md lists the limits; `runout check` shows them)")
    if packing.needs_settling(scene) and packing.cached(scene, seed, look_only=True) is None:
        problem = packing.cache_problem(scene)
        if problem:
            raise RunoutError(f"packing cache: {shown(problem)}: the settled packing could not be kept; set "
                              "RUNOUT_CACHE to a folder you can write (nothing was started)")
    return est
