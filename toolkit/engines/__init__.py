"""Engines behind one small interface, dispatched by name (like meshio's format registry).

Each engine module defines ``ENGINE``, an instance of :class:`toolkit.engines.base.Engine`, which
declares its own facts (name, committed-input folder, how to rerun a case, the options it accepts) and
provides ``unavailable()``, ``version()``, ``differences(scene)``, ``write(scene, particles, case_dir,
seed)`` and ``run(scene, particles, out_dir, seed, progress, **options)``. Adding an engine is one module
and one line in :data:`REGISTRY`; the CLI, ``make inputs``, the comparison and the sweeps read
everything else from the engine itself.

:func:`simulate` and :func:`emit` are the entry points the CLI, the comparison and the benchmarks use.
"""
from __future__ import annotations

import importlib
from pathlib import Path

from ..errors import EngineError, RunoutError

REGISTRY = {
    "ref": "toolkit.engines.ref",
    "yade": "toolkit.engines.yade",
    "liggghts": "toolkit.engines.liggghts",
    "lammps": "toolkit.engines.lammps",
}


def names() -> list[str]:
    return list(REGISTRY)


def run_options() -> list:
    """[(RunOption, [the engines that take it])] over every engine's declared options, common ones first:
    what the CLI builds its engine flags from. ``timeout`` is every external engine's."""
    from .base import COMMON_OPTIONS, ExternalEngine

    specs = {o.key: o for o in COMMON_OPTIONS}
    for n in names():
        for o in get(n).option_specs:
            specs.setdefault(o.key, o)
    out = []
    for key, spec in specs.items():
        takers = [n for n in names() if key in get(n).options
                  or (key == "timeout" and isinstance(get(n), ExternalEngine))]
        if takers:
            out.append((spec, takers))
    return out


def case_files() -> tuple[str, ...]:
    """The names a case folder holds, any engine's (patterns, :mod:`toolkit.runfolder`): a case folder's
    manifest that lists another is refused whole and nothing is deleted."""
    from .base import CASE_FILES

    return tuple(dict.fromkeys([*CASE_FILES, *(p for n in names() for p in get(n).case_files)]))


def run_files() -> tuple[str, ...]:
    """The names a run folder holds, any engine's: a folder run in one engine may be rerun in another."""
    from .base import RUN_FILES, ExternalEngine

    logs = [f"{n}.log" for n in names() if isinstance(get(n), ExternalEngine)]   # the program's printed output
    return tuple(dict.fromkeys([*RUN_FILES, *logs, *(p for n in names() for p in get(n).run_files),
                                *(f"case/{p}" for p in case_files())]))


def get(name: str):
    """The engine called ``name``."""
    if name not in REGISTRY:
        raise EngineError(f"unknown engine '{name}' (known: {', '.join(REGISTRY)})")
    return importlib.import_module(REGISTRY[name]).ENGINE


def unavailable(name: str) -> str | None:
    """Why engine ``name`` cannot run here (None when it can); a module that fails to import counts."""
    try:
        return get(name).unavailable()
    except ImportError as exc:
        return f"its module does not import ({exc})"


def installed() -> list[str]:
    """Names of the engines that can run on this machine."""
    return [n for n in REGISTRY if unavailable(n) is None]


def with_inputs() -> list[str]:
    """Engines that write input files (every one but the in-process reference)."""
    return [n for n in REGISTRY if get(n).inputs_folder is not None]


MAX_PROCESSES = 4096       # the most processes or threads a run option asks for (--np, --threads, --jobs)
MAX_TIMEOUT = 30 * 86400   # s: the longest --timeout or --checkpoint interval


def _seconds(out: dict, key: str, zero: bool, more: str = ""):
    """Option ``key`` of ``out``, if given, must be a finite number of seconds, > 0 (>= 0 when ``zero``), up
    to MAX_TIMEOUT."""
    import math

    t = out.get(key)
    if t is None:
        return
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0 or (t == 0 and not zero) \
            or t > MAX_TIMEOUT:
        raise RunoutError(f"--{key} {t!r}: must be a finite number of seconds {'>=' if zero else '>'} 0 and at most "
                          f"{MAX_TIMEOUT}{more}")


def check_options(name: str, options: dict) -> dict:
    """The run options engine ``name`` accepts, validated; an option it does not take is dropped."""
    engine = get(name)
    out = engine.accepts({k: v for k, v in options.items() if v is not None})
    for key in ("np", "threads"):
        v = out.get(key)
        if key in out and (not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= MAX_PROCESSES):
            raise RunoutError(f"--{key} {v!r}: must be a whole number from 1 to {MAX_PROCESSES}")
    for key in ("balance", "restarts"):     # the switches (off-kind flags): true or false only
        if key in out and not isinstance(out[key], bool):
            raise RunoutError(f"the {key} option {out[key]!r}: must be true or false")
    _seconds(out, "timeout", zero=False)
    _seconds(out, "checkpoint", zero=True, more=" (0: no checkpoints)")
    if out.get("mpirun") is not None:
        _check_mpirun(out["mpirun"])
    return out


def _check_mpirun(template: str):
    import re
    import shlex

    fields = re.findall(r"\{([^{}]*)\}", template)
    if any(f != "np" for f in fields) or template.count("{") != template.count("}"):
        raise RunoutError(f'--mpirun "{template}": the only field allowed is {{np}} (e.g. "srun -n {{np}}")')
    try:
        if not shlex.split(template):
            raise ValueError("empty")
    except ValueError as exc:
        raise RunoutError(f'--mpirun "{template}": not a command line ({exc})') from None


def simulate(name: str, scene, out_dir, seed: int | None = None, progress: bool = True,
             use_nonempty: bool = False, resume: bool = False, **options) -> dict:
    """Run ``scene`` in engine ``name`` from its shared initial packing; returns result.json's dict.

    ``out_dir`` becomes a run folder (:class:`toolkit.runfolder.RunFolder`): locked while the run
    writes, cleared of what the previous run wrote (and of nothing else).

    ``resume``: a run of this scene, seed and engine that ended there (ok or unstable) is kept as it is
    (its result returned, with ``kept`` true); an interrupted one that left a checkpoint
    (:mod:`toolkit.checkpoint`: the reference's, or a LIGGGHTS restart, :mod:`.restarts`) goes on from it;
    anything else runs from the start."""
    from .. import packing, physics
    from ..fileio import atomic_write_text
    from ..geometry import build, start
    from ..runfolder import RunFolder
    from .base import RunWriter

    engine = get(name)
    why = engine.unavailable()
    if why is not None:
        raise EngineError(f"engine '{name}' is not available: {why}")
    options = check_options(name, options)
    refused = engine.refuses(scene)
    if refused:
        raise EngineError(f"{scene.label}: {refused}")
    seed = scene.packing.seed if seed is None else seed
    how = _resumable(engine, scene, seed, Path(out_dir), options, resume) if resume else "start"
    if how == "kept":
        from .. import results

        return {**results.read(out_dir).info, "kept": True}
    with RunFolder(out_dir, run_files(), allow_foreign=use_nonempty, what="run folder",
                   keep=how == "checkpoint") as folder:
        particles = packing.initial(scene, seed, progress=progress)
        out = Path(out_dir)
        geometry = build(scene)
        # the walls beside every run, so metrics and pictures need no engine-specific file
        atomic_write_text(out / "segments.csv", geometry.to_csv())
        refused = start.refusals(scene, geometry, particles)
        if refused:
            writer = RunWriter(out, scene, name, engine.version(), seed)
            writer.info.update(n_particles=len(particles))
            return writer.finish("failed", "failed", f"{'; '.join(refused)} (not started)")
        if engine.program is not None and len(particles):
            # what no engine can run right is refused before starting one (the reference does it itself)
            problem = physics.step_problem(scene, float(particles.r.min()))
            if problem:
                writer = RunWriter(out, scene, name, engine.version(), seed)
                writer.info.update(n_particles=len(particles),
                                   differences=engine.differences(scene, particles, **engine.input_options(options)),
                                   **engine.run_fields(options))
                return writer.finish("unstable", "unstable", f"unstable at step 0 (t = 0 s): {problem} (not started)")
        more = {"resume": True} if how == "checkpoint" else {}
        return engine.run(scene, particles, out, seed, progress=progress, folder=folder, **more, **options)


def _resumable(engine, scene, seed: int, out: Path, options: dict, resume) -> str:
    """How ``runout run --resume`` (``resume`` True) takes the run folder ``out``: "kept" (a run of this
    scene, seed, engine and model ended there, ok or unstable), "checkpoint" (one was interrupted and
    left a checkpoint this engine continues from) or "start". ``resume = "checkpoint"`` (a sweep's task,
    whose own record says whether it ended): only the checkpoint is looked for. A checkpoint that cannot
    be resumed (another scene, code or account) is said, and the run starts over."""
    from .. import results
    from ..errors import RunoutError

    if resume == "checkpoint":
        return "checkpoint" if engine.resumes and _checkpoint_ok(engine, scene, seed, out, options) else "start"

    try:
        info = results.read(out).info
    except RunoutError:
        info = None
    ours = (info is not None and info.get("engine") == engine.name and info.get("seed") == seed
            and info.get("scene_sha256") == scene.sha256
            and all(info.get(k) == v for k, v in (engine.run_fields(options) if hasattr(engine, "run_fields") else {}).items()))
    if ours and info is not None and info.get("status") in ("ok", "unstable"):
        return "kept"
    if engine.resumes and _checkpoint_ok(engine, scene, seed, out, options):
        return "checkpoint"
    return "start"


def _checkpoint_ok(engine, scene, seed: int, out: Path, options: dict | None = None) -> bool:
    """Whether ``out`` holds a checkpoint ``engine`` continues with ``options`` (its MAC, scene, seed, code
    and model checked); why not said on stderr when there is one."""
    import sys

    from .. import checkpoint

    path = out / checkpoint.NAME
    if not (path.exists() or path.is_symlink()):
        return False
    why = engine.resume_problem(scene, seed, path, options)
    if why:
        print(f"note: {why}: not resumed, the run starts from t = 0", file=sys.stderr, flush=True)
    return why is None


def emit(name: str, scene, case_dir, seed: int | None = None, progress: bool = True,
         use_nonempty: bool = False, bundle: bool = True, **options) -> Path:
    """Write engine ``name``'s inputs for ``scene`` (no run) into the case folder ``case_dir``;
    ``options``: run options, of which those that change the inputs (e.g. YADE's ``model``) are used.
    ``bundle=False``: leave out the engine's shared inputs (its runners), written once beside the case."""
    from .. import packing
    from ..geometry import build, start
    from ..runfolder import RunFolder
    from .base import write_case_record, write_scene_copy

    engine = get(name)
    if engine.inputs_folder is None:
        engine.write(scene, None, case_dir, seed)   # raises: says how this engine is run instead
    inputs = engine.input_options(check_options(name, options))
    refused = engine.refuses(scene)
    if refused:
        raise EngineError(f"{scene.label}: {refused}")
    seed = scene.packing.seed if seed is None else seed
    with RunFolder(case_dir, case_files(), allow_foreign=use_nonempty, what="case folder"):
        particles = packing.initial(scene, seed, progress=progress)
        refused = start.refusals(scene, build(scene), particles)
        if refused:     # what `runout run` refuses: a case run by hand would have no runout to refuse it
            raise EngineError(f"{scene.label}: {'; '.join(refused)}; no case written")
        if not bundle and engine.shared_inputs():
            inputs["bundle"] = False
        script = engine.write(scene, particles, Path(case_dir), seed, **inputs)
        write_scene_copy(scene, case_dir)
        write_case_record(name, scene, case_dir, seed, {k: v for k, v in inputs.items() if k != "bundle"})
        return script


def import_case(case_dir, out_dir, use_nonempty: bool = False) -> dict:
    """A case folder runout wrote (``emit``, or a run's ``case/``) and someone ran by hand, read into the
    run folder ``out_dir`` as if runout had run it: result.json, final.csv, frames, segments.csv, which
    ``compare`` accepts. The case's runout-case.json names the engine, its options and the packing
    seed; its scene.toml must still have the sha256 recorded there. Every field is checked: a case may
    come from anyone. Returns result.json's dict."""
    import json

    from .. import fileio
    from .. import scene as scene_mod
    from ..errors import shown
    from ..geometry import build
    from ..runfolder import RunFolder
    from ..schema import problem
    from .base import CASE_FORMAT, CASE_RECORD, case_shape
    from .codegen import SCENE_COPY

    case = Path(case_dir)
    rec_path = case / CASE_RECORD
    if not (rec_path.exists() or rec_path.is_symlink()):
        raise RunoutError(f"{shown(case)}: no {CASE_RECORD}: not a case folder written by runout (cases written "
                          f"before runout recorded it can be written again with `runout emit`)")
    try:
        rec = json.loads(fileio.read_regular(rec_path, fileio.LIMITS["json"]))
    except (OSError, ValueError, RecursionError) as exc:
        raise RunoutError(f"{shown(rec_path)}: not readable ({shown(exc)})") from None

    def bad(key, what):
        return RunoutError(f"{shown(rec_path)}: {key}: {what}")

    why = problem(rec, case_shape())
    if why:
        raise RunoutError(f"{shown(rec_path)}: {why}" + (f" (this runout reads {CASE_FORMAT!r})"
                                                          if why.startswith("format") else ""))
    name = rec["engine"]
    if name not in REGISTRY:
        raise bad("engine", f"must be one of {', '.join(names())}")
    engine = get(name)
    if engine.program is None:
        raise bad("engine", f"'{name}' runs no case folder: nothing to import")
    seed = rec["seed"]
    if not 0 <= seed < 2**63:
        raise bad("seed", "must be a whole number >= 0")
    opts = rec.get("options", {})
    odd = [k for k in opts if k not in engine.write_options]
    if odd:   # only what changes the inputs is recorded; anything else is not runout's
        raise bad("options", f"{shown(odd[0])} is not an input option of {name} "
                             f"({', '.join(engine.write_options) or 'it has none'})")
    try:
        options = check_options(name, opts)
    except RunoutError as exc:
        raise bad("options", str(exc)) from None
    sha = rec.get("scene_sha256")
    if not isinstance(sha, str):
        raise bad("scene_sha256", "must be text")
    scene = scene_mod.load(case / SCENE_COPY)
    refused = engine.refuses(scene)
    if refused:     # a case by hand of a scene the engine does not build is not that scene's run
        raise RunoutError(f"{shown(case / SCENE_COPY)}: {refused}")
    if scene.sha256 != sha:
        raise RunoutError(f"{shown(case / SCENE_COPY)}: its sha256 {scene.sha256[:12]} is not the {shown(sha[:12])} "
                          f"{CASE_RECORD} records: the scene was changed after the case was written, so the "
                          "case's inputs are not this scene's")
    out = Path(out_dir)
    o, c = out.resolve(), case.resolve()
    if o == c or c in o.parents or o in c.parents:
        # a run folder around the case would clear the case's files as the last run's
        raise RunoutError(f"-o {shown(out)}: the run folder must lie outside the case folder {shown(case)} "
                          "and not around it")
    options = engine.check_import(scene, case, options)
    particles = engine.initial(case)     # the case's own packing (not settled again: it may differ)
    if len(particles) == 0:
        raise RunoutError(f"{shown(case)}: the case's packing holds no grain")
    with RunFolder(out, run_files(), allow_foreign=use_nonempty, what="run folder"):
        fileio.atomic_write_text(out / "segments.csv", build(scene).to_csv())
        return engine.import_case(scene, particles, case, out, seed, options, rec)
