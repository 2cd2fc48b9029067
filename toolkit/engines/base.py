"""What every engine shares: the engine contract and the common result layout.

Like ASE's calculators, an engine is split in two:

* :class:`toolkit.engines.launch.Program` -- how to find and launch an executable (environment
  override, then PATH) and its version, asked once; :func:`toolkit.engines.launch.launch` runs it
  (process group, timeout, watchdog, signals);
* :class:`Engine` -- what the engine is (its name, the folder of its committed inputs, how to rerun a
  case by hand, the run options it accepts) with ``write`` (its inputs), ``run`` and ``differences``.
  :class:`ExternalEngine` holds the whole run of a separate program: write the case, launch it, let the
  engine read its outputs into a :class:`RunWriter`, check the frames with the shared guards, finish.
  An engine module holds only what is its own: its input text and its output parser.
"""
from __future__ import annotations

import math
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import metrics, physics
from ..errors import EngineError
from ..fileio import atomic_write_text, write_json
from ..particles import write_csv
from ..results import FrameWriter, base_info
from .launch import Interrupted, Launched, Program, launch

STOPS = ("at_rest", "duration", "all_lost", "unstable", "failed", "interrupted")


# ---------------------------------------------------------------------------------------------
# the result layout


class RunWriter:
    """result.json, final.csv and frames of one run, the same for every engine.

    ``info`` starts as :func:`toolkit.results.base_info`; engines add their fields, write frames with
    :meth:`frame`, and end with :meth:`finish`, which writes result.json last (a run that dies earlier
    leaves no result.json, never a stale one: the run folder removed the previous one)."""

    def __init__(self, out_dir, scene, engine: str, version: str, seed: int):
        self.out = Path(out_dir)
        self.scene = scene
        self.info = base_info(scene, engine, version, seed)
        self._frames: FrameWriter | None = None
        self.closed = False        # every grain started enclosed by walls (:meth:`watch_enclosure`)

    def watch_enclosure(self, particles, geometry=None):
        """Note whether every grain starts enclosed by walls (toolkit.geometry.enclosure): then a grain
        that leaves the domain went through a wall, and :meth:`finish` says so whatever the engine did.
        ``geometry``: the run's walls where it has built them already (else built here)."""
        from ..geometry import build
        from ..geometry.enclosure import closed_in

        self.closed = closed_in(self.scene, build(self.scene) if geometry is None else geometry, particles)
        self.info["closed_in"] = self.closed

    def frame(self, t: float, particles, ids, extra: dict | None = None):
        if self._frames is None:
            self._frames = FrameWriter(self.out)
        self._frames.write(t, particles, ids, extra)

    def frame_entries(self) -> list[tuple[float, str]]:
        """(time, relative path) of the frames written so far."""
        return list(self._frames.entries) if self._frames else []

    def resume_frames(self, entries: list[tuple[float, str]]):
        """A resumed run's frames so far (its checkpoint's list): frames.pvd lists exactly those again."""
        self._frames = FrameWriter(self.out)
        self._frames.resume(entries)

    @property
    def last_frame_time(self):
        return self._frames.entries[-1][0] if self._frames and self._frames.entries else None

    def finish(self, status: str, stop: str, message: str, final=None, **fields) -> dict:
        """Write the run's outcome. ``status`` in ok | unstable | failed; ``stop`` in :data:`STOPS`;
        ``final`` (Particles, ids) of the particles in the domain at the end (written when ok)."""
        if stop not in STOPS:
            raise ValueError(f"stop reason {stop!r} not in {STOPS}")
        info = self.info
        info.update(fields)
        lost = info.get("lost") or 0
        if status == "ok" and self.closed and lost:
            frac = self.scene.run.dt_fraction
            status, stop, final = "unstable", "unstable", None
            message = (f"unstable: {lost} of {info.get('n_particles')} grains left the domain, though every grain "
                       "started enclosed by walls (the gate left out): they went through a wall (tunnelling); "
                       f"dt = {info.get('dt') or 0:.4g} s = {frac:g} x dt_crit: try run.dt_fraction = "
                       f"{min(frac / 2, 0.2):g}, or walls and grains stiff enough for the loads")
        info.update(status=status, stop=stop, at_rest=stop == "at_rest", message=message)
        if status == "ok" and final is not None:
            p, ids = final
            info["runout"] = metrics.front(p.x, p.r)
            write_csv(self.out / "final.csv", p, ids)
        else:
            info["runout"] = {}
        write_json(self.out / "result.json", info)
        return info


def stop_message(scene, stop: str, rule: "physics.RestRule | None" = None) -> str:
    """The words of a stop that is not a failure (every engine says the same); ``rule``: the run's
    rest rule (:func:`toolkit.physics.rest_rule`)."""
    if stop == "at_rest":
        if rule is None:
            return f"at rest: kinetic energy below {scene.run.stop_when_kinetic_below:g} x its peak"
        return "at rest: " + rule.words()
    if stop == "all_lost":
        return "every particle left the domain"
    if stop == "duration":
        return f"reached run.duration = {scene.run.duration:g} s while still moving (not at rest)"
    return stop


# ---------------------------------------------------------------------------------------------
# engines


def integrates_every_grain(scene) -> list[str]:
    """The difference every other engine declares when the scene lets the reference's grains sleep
    (run.sleep, toolkit/dem/sleep.py): none of them has that, so each integrates every grain to the end."""
    if not scene.run.sleep:
        return []
    return ["run.sleep: the reference lets quiet grains sleep (not moved, their contacts with other sleepers "
            "and with walls not computed, until a moving grain wakes them); this engine integrates every grain "
            "every step"]


@dataclass(frozen=True)
class RunOption:
    """A run option an engine may declare (its key in ``Engine.options``) and how a user gives it: the
    CLI builds its flags from these, naming the engines that take each one."""

    key: str                   # the option's name in the options dict an engine is run with
    flag: str                  # its command-line flag
    # count (a whole number >= 1) | launcher ({np} template) | seconds | interval (seconds, 0: never) |
    # choice | off
    kind: str
    help: str
    choices: tuple = ()        # kind choice: the values allowed
    for_inputs: bool = False   # it changes the inputs written (emit takes it too)

    @property
    def dest(self) -> str:
        """The attribute argparse stores it under."""
        return self.flag.lstrip("-").replace("-", "_")


# options more than one engine takes; an engine adds its own in ``Engine.option_specs``
COMMON_OPTIONS = (
    RunOption("np", "--np", "count", "MPI processes (default 1)"),
    RunOption("mpirun", "--mpirun", "launcher", 'launcher template under MPI, e.g. "srun -n {np}" (default: mpirun)'),
    RunOption("threads", "--threads", "count",
              "threads of one run: the reference's kernel threads (default: the free cores, one below 4000 "
              "grains; results identical bit for bit) and YADE's -j (default 1); with --jobs J the default is "
              "the free cores / J"),
    RunOption("timeout", "--timeout", "seconds", "seconds an external engine may run"),
)


class Engine:
    """An engine's facts and its three verbs. Subclasses set the class attributes and override what
    they do differently.

    * ``name`` -- the registry name (``runout run --engine NAME``);
    * ``inputs_folder``/``inputs_title`` -- where ``make inputs`` commits the inputs of every shipped
      scene (None: the engine has no input files);
    * ``rerun`` -- how to run an emitted case by hand (``{dir}`` and ``{input}`` are filled in);
      ``inputs_rerun`` -- how to run one scene of the committed inputs, from their folder (default:
      ``rerun``); ``inputs_notes`` -- more on that, for their index README;
    * ``options`` -- the run options it accepts, beyond the common ``timeout`` (keys of
      :data:`COMMON_OPTIONS` or of its own ``option_specs``, :class:`RunOption`);
    * ``write_options`` -- those of them that change the inputs it writes (a model choice): passed to
      ``write`` and ``differences`` as keywords;
    * ``program`` -- its :class:`Program` (None: runs in-process);
    * ``case_files`` / ``run_files`` -- the names (patterns, :mod:`toolkit.runfolder`) it and its program
      write into a case folder / the top of a run folder, beyond every engine's (:data:`CASE_FILES`,
      :data:`RUN_FILES`): a folder's manifest that lists another name is refused, nothing deleted.
    """

    name = "?"
    inputs_folder: str | None = None
    inputs_title = ""
    rerun = ""
    inputs_rerun = ""
    inputs_notes = ""
    options: tuple[str, ...] = ()
    option_specs: tuple[RunOption, ...] = ()
    resumes = False          # continues an interrupted run from its checkpoint (runout run --resume)
    write_options: tuple[str, ...] = ()
    program: Program | None = None
    case_files: tuple[str, ...] = ()
    run_files: tuple[str, ...] = ()

    def unavailable(self) -> str | None:
        return None if self.program is None else self.program.unavailable()

    def version(self) -> str:
        return self.program.version() if self.program is not None else "?"

    def differences(self, scene, particles=None) -> list[str]:
        """What this engine does not reproduce exactly for ``scene`` (with sizes); [] when nothing."""
        return []

    # a rough base's fixed grains (toolkit.geometry.roughness): which engines build them
    rough_base = False

    def refuses(self, scene) -> str | None:
        """Why this engine cannot run ``scene`` at all (None: it can): a scene it would run as another
        scene is refused by name, never run with the difference hidden."""
        rough = [c.id for c in scene.slope if c.roughness is not None]
        if rough and not self.rough_base:
            return (f"engine '{self.name}' does not build a rough base yet (slope {', '.join(rough)}: roughness); "
                    "the reference DEM (--engine ref) does")
        return None

    def write(self, scene, particles, case_dir, seed) -> Path:
        """Write a self-contained case into ``case_dir``; return the path of its main input."""
        raise EngineError(f"engine '{self.name}' has no input files to write")

    def shared_inputs(self) -> dict[str, str]:
        """Files (name -> text) the same for every scene: committed once at the top of ``inputs_folder``,
        the scene folders beside them (``write(..., bundle=False)``) holding data only. Empty: each case
        is self-contained."""
        return {}

    def run(self, scene, particles, out_dir, seed, progress=True, **options) -> dict:
        raise NotImplementedError

    def accepts(self, options: dict) -> dict:
        """The options this engine takes (others are dropped: `--np` means nothing to the reference)."""
        return {k: v for k, v in options.items() if k in self.options or k == "timeout"}

    def input_options(self, options: dict) -> dict:
        """The options of ``options`` that ``write`` and ``differences`` take (see ``write_options``)."""
        return {k: options[k] for k in self.write_options if options.get(k) is not None}


class ExternalEngine(Engine):
    """An engine that runs as a separate program on a case folder (see the module docstring).

    Subclasses provide :meth:`write`, :meth:`command`, and :meth:`read` (turn the case's outputs into
    frames through the writer and return an :class:`Outcome`); optionally :meth:`parse_line` (progress)
    and :meth:`engine_dirs` (sub-folders the program writes into); ``log_name``: the log the program
    writes in the case by itself (LAMMPS' ``log.lammps``), read back when a case run by hand is imported."""

    log_name: str | None = None

    def initial(self, case: Path):
        """The initial packing (Particles, in the case's order) as the case's own input holds it."""
        raise NotImplementedError

    def command(self, exe: str, script: Path, options: dict) -> list[str]:
        raise NotImplementedError

    def engine_dirs(self) -> tuple[str, ...]:
        return ()

    def parse_line(self, state: dict, line: str):
        """Called for every line the program prints; returns (simulated time s, particle-steps/s) to
        show, or None."""
        return None

    def read(self, scene, case: Path, state: dict, launched: Launched, writer: RunWriter) -> "Outcome":
        raise NotImplementedError

    def run_fields(self, options: dict) -> dict:
        """Extra result.json fields for these options (e.g. the MPI process count)."""
        return {}

    def restarts(self, scene, seed: int, out: Path, dt: float, particles=None, options=None):
        """The keeper of this run's restarts (:class:`toolkit.engines.restarts.Restarts`), None where the
        engine writes none (``resumes`` False); ``particles``: the run's initial grains, which its
        checkpoint must be of; ``options``: the run's (a model among them)."""
        return None

    def resume_problem(self, scene, seed: int, path: Path, options=None) -> str | None:
        """Why the checkpoint at ``path`` cannot continue this scene's run of ``seed`` with ``options``,
        or None."""
        from .. import checkpoint

        keeper = self.restarts(scene, seed, path.parent, 0.0, options=self.accepts(options or {}))
        if keeper is None:
            return f"engine '{self.name}' does not resume a run"
        try:
            checkpoint.verify(path, keeper.identity, keeper.ARRAYS)
        except checkpoint.CheckpointError as exc:
            return str(exc)
        return None

    def run(self, scene, particles, out_dir, seed, progress=True, folder=None, resume: bool = False,
            **options) -> dict:
        """``resume``: continue from the engine's restart kept in OUT/checkpoint.npz (refused by name
        unless this run wrote it)."""
        from ..progress import Progress

        out = Path(out_dir)
        options = self.accepts(options)
        rmin = float(min(particles.r)) if len(particles) else 0.0
        inputs = self.input_options(options)
        plan = physics.schedule(scene, rmin) if len(particles) else None
        keeper = self.restarts(scene, seed, out, plan.dt if plan else 0.0, particles, options)
        # read (and refused by name) before anything of the folder changes
        saved = keeper.read() if resume and keeper is not None else None
        if saved is not None and folder is not None:
            for rel in ("result.json", "final.csv"):     # never standing beside a run going on
                folder.discard(rel)
        writer = RunWriter(out, scene, self.name, self.version(), seed)
        writer.info.update(n_particles=len(particles), dt=plan.dt if plan else None,
                           dt_crit=plan.dt_crit if plan else None,
                           differences=self.differences(scene, particles, **inputs), **self.run_fields(options))
        writer.watch_enclosure(particles)
        assert self.program is not None, f"engine '{self.name}' is external: it needs its Program"
        exe = self.program.path()
        if exe is None:
            info = writer.finish("failed", "failed", f"engine '{self.name}' is not available: {self.unavailable()}")
            raise EngineError(info["message"])
        case = out / "case"
        script = self.write(scene, particles, case, seed, **inputs)
        write_scene_copy(scene, case)
        write_case_record(self.name, scene, case, seed, inputs)
        for rel in self.engine_dirs():
            if folder is not None:
                folder.engine_dir(f"case/{rel}")
            else:
                (case / rel).mkdir(parents=True, exist_ok=True)
        state = {"t0": time.perf_counter(), "n": len(particles), "dt": plan.dt if plan else 0.0,
                 "rest": physics.rest_rule(scene, rmin, float(max(particles.r)), plan) if plan else None}
        if keeper is not None:
            state["restarts"] = keeper
            if saved is not None:
                options = {**options, "resume_args": keeper.put_back(*saved, state)}
        argv = self.command(exe, script, options)
        writer.info["command"] = shlex.join(argv)
        bar = Progress(scene.run.duration, self.name, enabled=progress)

        def on_line(line):
            shown = self.parse_line(state, line)
            if shown is not None:
                bar.update(*shown)

        log = out / f"{self.name}.log"     # (toolkit.engines.run_files lists it)
        if folder is not None:
            folder.record(log)
        try:
            launched = launch(argv, case, log, timeout=options.get("timeout"), on_line=on_line,
                              append=saved is not None)
        finally:
            bar.close()
        if keeper is not None and keeper.before["resumed"]:       # the segments before this one
            writer.info["resumed"] = keeper.before["resumed"]
        writer.info["wall_seconds"] = launched.wall + (float(keeper.before["wall_seconds"]) if keeper is not None else 0.0)
        writer.info["log"] = log.name
        where = ""
        if keeper is not None and keeper.at_step is not None:
            where = (f"; its restart at step {keeper.at_step} is in {keeper.path.name}: the same `runout run` with "
                     "--resume continues it")
        if launched.interrupted:
            writer.finish("failed", "interrupted", (launched.failure(self.name) or f"{self.name} was interrupted") + where)
            exc = Interrupted(launched.interrupted)
            if where:
                setattr(exc, "note", f"{self.name}'s restart at step {keeper.at_step} is in {keeper.path}: the same "
                        "command with --resume continues it")
            raise exc
        if launched.timed_out:
            timed = launched.failure(self.name) or f"{self.name} ran past the timeout"
            return writer.finish("failed", "failed", timed.replace("the timeout", f"the timeout of {options.get('timeout'):g} s")
                                 + where)
        info = self.collect(scene, out, case, state, launched, writer, plan)
        if keeper is not None and info.get("status") in ("ok", "unstable"):
            keeper.discard()
        return info

    def collect(self, scene, out: Path, case: Path, state: dict, launched: Launched, writer: RunWriter,
                plan) -> dict:
        """Read a finished case into the run folder ``out`` (result.json last): the engine's outputs, the
        frames' stability check, the rest record. ``run`` calls it after the engine; ``import_case`` on
        a case someone ran by hand."""
        from ..guards import check_frames

        try:
            outcome = self.read(scene, case, state, launched, writer)
        except (OSError, ValueError, KeyError, IndexError, EngineError) as exc:
            problem = launched.failure(self.name) or f"{self.name}'s outputs cannot be read ({exc})"
            return writer.finish("failed", "failed", problem)
        if outcome.status == "ok" and writer.last_frame_time is not None:
            why = check_frames(scene, out, outcome.fields.get("energy", writer.info.get("energy")))
            if why is not None:
                outcome.status, outcome.stop, outcome.final = "unstable", "unstable", None
                outcome.message = (f"{why}; dt = {writer.info.get('dt') or 0:.4g} s = {scene.run.dt_fraction:g} "
                                   f"x dt_crit: try run.dt_fraction = {min(scene.run.dt_fraction / 2, 0.2):g} "
                                   f"(found in the frames after the run: {self.name} was not stopped)")
        if outcome.status == "ok" and state["rest"] is not None and plan is not None:
            outcome.fields["rest"] = rest_record(state["rest"], plan.dt, outcome.stop,
                                                 outcome.fields.get("energy", writer.info.get("energy")))
        return writer.finish(outcome.status, outcome.stop, outcome.message, outcome.final, **outcome.fields)


    def check_import(self, scene, case: Path, options: dict) -> dict:
        """Refuse (RunoutError) a case run by hand that is not this scene's run, before any file is
        written; returns the options the run was made with (an engine may read them from its outputs)."""
        return options

    def case_log(self, case: Path) -> str:
        """The text of a case's log (``log_name``), "" where it has none; read once however often asked
        (check_import and import_case both need it). A symbolic link is refused: a case may come from
        anyone, and its outputs are read only as files of its own."""
        from ..errors import RunoutError, shown
        from ..fileio import LIMITS, read_regular

        if not self.log_name:
            return ""
        log = Path(case) / self.log_name
        if log.is_symlink():
            raise RunoutError(f"{shown(log)}: a symbolic link; a case's outputs are read only as files of its own")
        try:
            st = log.stat()
        except OSError:
            return ""
        key = (str(log), st.st_mtime_ns, st.st_size)
        if getattr(self, "_case_log", (None, ""))[0] != key:
            try:
                text = read_regular(log, LIMITS["log"]).decode("utf-8", "replace")
            except (OSError, ValueError):
                text = ""           # unreadable: the read says the run is not usable
            self._case_log = (key, text)
        return self._case_log[1]

    def import_case(self, scene, particles, case: Path, out: Path, seed: int, options: dict,
                    record: dict) -> dict:
        """A case run by hand (outside runout) read into the run folder ``out``, as :meth:`run`
        would have: its printed output is read from its log (``log_name``) where the engine has one.
        ``record``: the case's runout-case.json (what wrote it), kept in result.json's ``imported``."""
        rmin = float(min(particles.r)) if len(particles) else 0.0
        inputs = self.input_options(options)
        writer = RunWriter(out, scene, self.name, "as run by hand (see the log)", seed)
        plan = physics.schedule(scene, rmin) if len(particles) else None
        writer.info.update(n_particles=len(particles), dt=plan.dt if plan else None,
                           dt_crit=plan.dt_crit if plan else None,
                           differences=self.differences(scene, particles, **inputs), **self.run_fields(options))
        writer.watch_enclosure(particles)
        state = {"t0": time.perf_counter(), "n": len(particles), "dt": plan.dt if plan else 0.0,
                 "rest": physics.rest_rule(scene, rmin, float(max(particles.r)), plan) if plan else None}
        log = case / self.log_name if self.log_name else case / "(no log)"
        text = self.case_log(case)
        if text:
            for line in text.splitlines():
                self.parse_line(state, line)
            head = text.split("\n", 1)[0].strip()
            if head:
                from ..errors import shown

                writer.info["engine_version"] = shown(head[:200])
        launched = Launched(argv=["(run by hand)"], cwd=case, log=log, returncode=0)
        writer.info.update(command="(run by hand)", log=str(log),
                           imported={"case": str(case), "record": record})
        if "np" in writer.info:
            writer.info["np"] = None     # the case does not say how it was launched
        return self.collect(scene, out, case, state, launched, writer, plan)


CASE_RECORD = "runout-case.json"     # beside every case's inputs: what wrote it, for `runout import`
# the names every run folder and every case folder holds, whatever the engine (Engine.run_files and
# case_files add each engine's); the scene's packing file, copied at its own relative path, is on no
# list: it is written sealed (toolkit.runfolder.seal)
RUN_FILES = ("result.json", "final.csv", "segments.csv", "frames.pvd", "frames/frame_*.vtu")
CASE_FILES = ("scene.toml", CASE_RECORD)
CASE_FORMAT = "runout-case 1"


def case_shape():
    """runout-case.json's declared shape (toolkit.schema); what its values may be (an engine of the
    registry, that engine's options) is `runout import`'s to check."""
    from ..schema import INT, TEXT, OneOf

    return {"format": OneOf(CASE_FORMAT), "engine": TEXT, "options?": {}, "seed": INT, "scene_sha256": TEXT,
            "runout_version?": TEXT}


def write_case_record(engine: str, scene, case_dir, seed: int, inputs: dict) -> Path:
    """runout-case.json: the engine, its input options (YADE's model), the packing seed and the scene's
    sha256 -- what `runout import` needs to read the case back after a run by hand."""
    from .. import __version__

    path = Path(case_dir) / CASE_RECORD
    write_json(path, {"format": CASE_FORMAT, "engine": engine, "options": dict(inputs), "seed": int(seed),
                      "scene_sha256": scene.sha256, "runout_version": __version__})
    return path


def write_scene_copy(scene, case_dir) -> Path:
    """scene.toml beside a case's inputs (:func:`toolkit.engines.codegen.scene_copy_text`), and an
    explicit packing file at the same relative path, so the copy loads, with the same sha256, from the
    case alone. A packing file that cannot go there (an absolute or ``..`` path, or a name the engine's
    inputs already use) is left out, and the copy's header says so. The copy is written sealed
    (:func:`toolkit.runfolder.seal`: a rerun removes it only while it holds these bytes)."""
    from pathlib import PurePosixPath

    from ..fileio import atomic_open
    from .codegen import SCENE_COPY, scene_copy_text

    case = Path(case_dir)
    left_out = None
    spec = scene.packing.file
    if spec is not None:
        rel = PurePosixPath(str((scene.raw.get("packing") or {}).get("file", "")).replace("\\", "/"))
        target = case / rel
        ours = {SCENE_COPY, CASE_RECORD, "log.lammps", "log.liggghts", "README", "README.md"}
        if rel.is_absolute() or ".." in rel.parts or not rel.parts or target.exists() or target.is_symlink() \
                or rel.as_posix() in ours or rel.parts[0] in ("post", "out"):   # (written later, by the engine)
            left_out = "its packing file was not copied beside it (an absolute or outside path, or a name this case uses)"
        else:
            from ..runfolder import seal

            seal(target)
            with atomic_open(target, "wb") as fh:
                fh.write(Path(spec).read_bytes())
    path = case / SCENE_COPY
    atomic_write_text(path, scene_copy_text(scene, left_out))
    return path


def rest_record(rule, dt: float, stop: str, energy: dict | None) -> dict:
    """result.json's ``rest`` of an external run: the rule replayed over the checks the engine printed
    (kinetic energy and fastest grain at each), saying which part held the run or that it ended it.
    The engine's own decision (its at-rest marker) is the ``stop``; the replay reads printed numbers."""
    watch = physics.RestWatch(rule)
    energy = energy or {}
    t, ke = energy.get("t") or [], energy.get("kinetic") or []
    vmax = energy.get("max_speed") or [math.nan] * len(t)
    for ti, k, v in zip(t, ke, vmax):
        watch.check(int(round(ti / dt)), float(k), math.nan if v is None else float(v))
    return watch.record(dt, stop)


@dataclass
class Outcome:
    """How an external run ended, as its engine read it."""
    status: str                  # ok | unstable | failed
    stop: str                    # one of STOPS
    message: str
    final: tuple | None = None   # (Particles, ids) at the end
    fields: dict = field(default_factory=dict)


