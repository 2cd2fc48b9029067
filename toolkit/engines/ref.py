"""The reference 2D DEM as an engine: it runs in-process, stepping :class:`toolkit.dem.solver.Simulation`.

It has no input files; its run folder still carries what reruns it (``inputs/``: a copy of the scene
file, of an explicit packing file, and the initial particles, with a README line). It stops itself
when a guard trips, so its frames need no checking afterwards.
"""
from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__, checkpoint, physics, workers
from ..errors import EngineError
from ..fileio import atomic_write_text
from ..particles import write_csv
from ..schema import BOOL, INT, NUMBER, Map, Opt
from .base import Engine, RunOption, RunWriter, stop_message
from .launch import Interrupted


CHECKPOINT_EVERY = 900.0   # wall seconds between a run's checkpoints unless --checkpoint says otherwise


class Reference(Engine):
    name = "ref"
    # the kernels' threads (the result does not depend on them, bit for bit); how often to checkpoint
    options = ("threads", "checkpoint")
    option_specs = (RunOption("checkpoint", "--checkpoint", "interval",
                              f"wall seconds between the reference's checkpoints (OUT/checkpoint.npz; default "
                              f"{CHECKPOINT_EVERY:g}; 0: only when stopped), from which `runout run --resume` continues an "
                              "interrupted run bit for bit; one is also written when runout is stopped (Ctrl-C, SIGTERM, "
                              "SIGHUP)"),)
    rough_base = True
    resumes = True
    # the scene as the run read it (its packing file beside it, under its own name too: sealed, see _inputs)
    run_files = ("inputs/scene.toml", "inputs/initial.csv", "inputs/README.md", checkpoint.NAME)

    def version(self) -> str:
        return f"runout-ref {__version__}"

    def write(self, scene, particles, case_dir, seed):
        raise EngineError("the reference DEM runs in-process and has no input files; "
                          "use `runout run SCENE --engine ref`")

    def resume_problem(self, scene, seed: int, path: Path, options=None) -> str | None:
        """Why the checkpoint at ``path`` cannot continue this scene's run of ``seed`` (its MAC, members,
        scene, seed, code), or None; its initial packing is checked when it is read."""
        from ..dem.solver import Simulation

        try:
            checkpoint.verify(path, Checkpoints.expected(scene, seed), Simulation.SNAPSHOT_NAMES)
        except checkpoint.CheckpointError as exc:
            return str(exc)
        return None

    def run(self, scene, particles, out_dir, seed, progress=True, folder=None, resume: bool = False,
            **options) -> dict:
        """``resume``: continue from OUT/checkpoint.npz (refused by name unless this run wrote it)."""
        from ..dem.solver import Simulation

        out = Path(out_dir)
        every = options.get("checkpoint")
        keeper = Checkpoints(out / checkpoint.NAME, scene, particles, seed,
                             CHECKPOINT_EVERY if every is None else float(every))
        # read (and refused by name) before anything of the folder changes
        saved = keeper.read(Simulation.SNAPSHOT_NAMES) if resume else None
        if saved is not None and folder is not None:
            for rel in ("result.json", "final.csv"):     # never standing beside a run going on
                folder.discard(rel)
        _inputs(scene, particles, out, seed, folder)
        sim = Simulation(scene, particles, threads=options.get("threads"))
        writer = RunWriter(out, scene, self.name, self.version(), seed)
        writer.watch_enclosure(particles, sim.geometry)
        return run_simulation(scene, particles, writer, progress, sim=sim, checkpoints=keeper, resume=saved)


class Checkpoints:
    """When and where a run writes its checkpoint (toolkit.checkpoint), and what it must match to be
    resumed: the scene, the initial grains, the seed and the code."""

    def __init__(self, path: Path, scene, particles, seed: int, every: float):
        self.path = Path(path)
        self.every = every              # wall seconds; 0: only when stopped by a signal
        self.identity = {**self.expected(scene, seed), "initial_sha256": checkpoint.initial_sha256(particles)}
        self.last = time.perf_counter()
        self.at_step: int | None = None       # the step of the checkpoint on disk now (written or resumed from)
        self.failed: str | None = None        # why the last timed checkpoint could not be written

    @staticmethod
    def expected(scene, seed: int) -> dict:
        """What a checkpoint of this scene's run of ``seed`` must say of itself, but its initial packing."""
        return {"engine": "ref", "scene_sha256": scene.sha256, "seed": int(seed), "code": checkpoint.code_hash()}

    def due(self) -> bool:
        return self.every > 0 and time.perf_counter() - self.last >= self.every

    def write(self, sim, loop: "LoopState", writer: RunWriter, wall: float):
        meta = {"format": checkpoint.FORMAT, **self.identity, "step": sim.steps, "t": sim.t, **loop.record(wall),
                "frames": [[t, name] for t, name in writer.frame_entries()]}
        with workers.holding():         # a worker whose parent has gone finishes this first
            checkpoint.write(self.path, sim.snapshot(copy=False), meta)
        self.last = time.perf_counter()
        self.at_step = sim.steps

    def timed(self, sim, loop: "LoopState", writer: RunWriter, wall: float):
        """A checkpoint on the clock: one that cannot be written (a full disk) is said once, and the run goes
        on (the one before stays, whole)."""
        try:
            self.write(sim, loop, writer, wall)
            self.failed = None
        except OSError as exc:
            if self.failed is None:
                print(f"note: {self.path}: the checkpoint at step {sim.steps} could not be written "
                      f"({exc.strerror or exc}); the run goes on", file=sys.stderr, flush=True)
            self.failed = str(exc.strerror or exc)
            self.last = time.perf_counter()

    def read(self, names: tuple):
        return checkpoint.read(self.path, self.identity, names)

    def discard(self):
        """A finished run needs no checkpoint: removed (it is this run's file)."""
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


@dataclass
class LoopState:
    """What the run loop carries from one window of steps to the next, beside the Simulation's arrays:
    all a checkpoint holds besides them."""

    next_out: int                        # the step of the next frame
    dropped: bool                        # the friction drop done (or none due)
    series_t: list = field(default_factory=list)    # the kinetic-energy series (s, J)
    series_ke: list = field(default_factory=list)
    wall_before: float = 0.0             # wall seconds of the run before this process resumed it
    resumed: list = field(default_factory=list)     # [{"step", "t"}] where it was resumed
    watch: dict = field(default_factory=dict)       # RestWatch's state

    def record(self, wall: float) -> dict:
        """The checkpoint's record of the loop, ``wall`` the run's wall seconds so far."""
        return {"next_out": self.next_out, "dropped": self.dropped, "series_t": self.series_t,
                "series_ke": self.series_ke, "wall_seconds": wall, "resumed": self.resumed, "watch": self.watch}

    @classmethod
    def from_record(cls, meta: dict, where) -> "LoopState":
        from ..schema import problem

        why = problem(meta, _LOOP_SHAPE)
        if why or len(meta["series_t"]) != len(meta["series_ke"]):
            raise checkpoint.CheckpointError(f"{where}: its record is not runout's ({why or 'energy series of two lengths'})")
        return cls(next_out=meta["next_out"], dropped=meta["dropped"], series_t=list(meta["series_t"]),
                   series_ke=list(meta["series_ke"]), wall_before=float(meta["wall_seconds"]),
                   resumed=list(meta["resumed"]), watch=dict(meta["watch"]))


def _inputs(scene, particles, out_dir: Path, seed: int, folder=None):
    """inputs/: the scene as this run read it (not the file it came from, which a sweep point changes
    and a cluster shard may not have), its packing file, and the grains it started from."""
    from ..fileio import atomic_open
    from .base import write_scene_copy
    from .codegen import SCENE_COPY

    inputs = out_dir / "inputs"
    write_scene_copy(scene, inputs)
    if scene.packing.file is not None:
        # also under its own name, where the run folder's scene finds it (calibrate and validate freeze
        # packings as inputs/NAME of the run)
        dest = inputs / scene.packing.file.name
        if not dest.exists():
            from ..runfolder import seal

            seal(dest)
            with atomic_open(dest, "wb") as fh:
                fh.write(scene.packing.file.read_bytes())
    write_csv(inputs / "initial.csv", particles)
    atomic_write_text(inputs / "README.md",
                      f"# Reference DEM run (packing seed {int(seed)})\n\n"
                      f"Rerun it with `runout run {SCENE_COPY} --seed {int(seed)} -o rerun` in this folder. "
                      f"`initial.csv` holds the grains it started from (the shared, settled packing).\n")


def run_simulation(scene, particles, writer: RunWriter, progress=None, sim=None, checkpoints=None,
                   resume=None) -> dict:
    """Release, step to rest or to run.duration with the frames, guards and stop rule every engine uses;
    write the result through ``writer``; return result.json's dict. ``sim``: a Simulation of these
    particles to use (to look at its state afterwards). ``checkpoints``: where and how often to write a
    checkpoint (:class:`Checkpoints`; None: never); ``resume``: the (arrays, meta) of the checkpoint read
    there to continue from (None: from the start)."""
    from ..dem import layout as L
    from ..dem.solver import Simulation
    from ..progress import Progress

    sim = Simulation(scene, particles) if sim is None else sim
    writer.info.update(n_particles=sim.n, dt=sim.dt, dt_crit=sim.dt_crit, differences=[], threads=sim.threads)
    plan = physics.schedule(scene, float(particles.r.min()))
    watch = physics.RestWatch(physics.rest_rule(scene, sim.r_min, sim.r_max, plan))
    loop = _resumed(sim, watch, writer, checkpoints, resume) if resume is not None else None
    bar = Progress(plan.total * sim.dt, "ref", enabled=progress)
    t0 = time.perf_counter()

    def frame():
        p, ids = sim.particles()
        writer.frame(sim.t, p, ids, {"contacts": sim.contacts()})

    if loop is None:
        sim.release()
    clock = _Clock(t0, sim.steps, 0.0 if loop is None else loop.wall_before)
    # around the result too: a signal noted is acted on once result.json is written
    with _Deferred() as signals:
        status, stop, message, loop = _outcome(scene, sim, writer, plan, bar, frame, watch, loop, clock, checkpoints,
                                               signals)
        loop = loop if loop is not None else (clock.loop or LoopState(0, False))
        wall = clock.wall()
        final = sim.particles()
        info = writer.finish(status, stop, message, final=final, steps=sim.steps, simulated_time=sim.t,
                             wall_seconds=wall, particle_steps_per_second=sim.steps * sim.n / max(wall, 1e-12),
                             lost=sim.lost, energy={"t": loop.series_t, "kinetic": loop.series_ke},
                             rebuilds=int(sim.diag[L.D_REBUILDS]), thread_choice=sim.thread_choice(),
                             **({"resumed": loop.resumed} if loop.resumed else {}),
                             **({"sleep": sim.sleep_summary()} if sim.sleep_rule is not None else {}))
        if checkpoints is not None:
            checkpoints.discard()
        if signals.pending:      # it came as the run ended: the run is whole, and the command stops
            raise Interrupted(signals.pending)
    return info


def _outcome(scene, sim, writer, plan, bar, frame, watch, loop, clock, checkpoints, signals):
    """_loop, with an unstable run turned into its outcome and an interrupted one recorded (and raised
    on): (status, stop, message, loop state)."""
    from ..dem.solver import Unstable

    try:
        return _loop(scene, sim, writer, plan, bar, frame, watch, loop, clock, checkpoints, signals)
    except Unstable as exc:
        return "unstable", "unstable", str(exc), None
    except (KeyboardInterrupt, Interrupted) as exc:
        why = str(exc) if isinstance(exc, Interrupted) else "SIGINT"
        where = ""
        if checkpoints is not None and checkpoints.at_step is not None:
            where = (f"; its state at step {checkpoints.at_step} is in {checkpoints.path.name}: the same `runout run` "
                     "with --resume continues it")
            setattr(exc, "note", f"the reference's state at step {checkpoints.at_step} is in {checkpoints.path}: the "
                    "same command with --resume continues it")
        series = clock.loop or LoopState(0, False)
        writer.finish("failed", "interrupted", f"stopped at step {sim.steps} (t = {sim.t:.6g} s): runout received "
                      f"{why}{where}", steps=sim.steps, simulated_time=sim.t, lost=sim.lost,
                      energy={"t": series.series_t, "kinetic": series.series_ke},
                      **({"resumed": series.resumed} if series.resumed else {}))
        raise
    finally:
        bar.close()


@dataclass
class _Clock:
    """The run's wall time across the processes that ran it; ``loop``: the loop's state as it stands,
    for the record of a run stopped in the middle."""

    t0: float
    steps0: int
    before: float
    loop: "LoopState | None" = None

    def wall(self) -> float:
        return self.before + time.perf_counter() - self.t0


def _resumed(sim, watch, writer, checkpoints, saved) -> "LoopState":
    """The loop's state from the run's checkpoint (``saved``: its arrays and meta), the Simulation and the
    rest watch restored from it."""
    if checkpoints is None:
        raise ValueError("resume without a checkpoint")
    arrays, meta = saved
    where = checkpoints.path
    loop = LoopState.from_record(meta, where)
    frames = meta.get("frames")
    if not isinstance(frames, list) or not all(
            isinstance(f, list) and len(f) == 2 and isinstance(f[0], (int, float)) and not isinstance(f[0], bool)
            and f[1] == f"frames/frame_{k:05d}.vtu" for k, f in enumerate(frames)):
        raise checkpoint.CheckpointError(f"{where}: its frame list is not runout's")
    try:
        sim.restore(arrays)
        watch.restore(loop.watch)
    except ValueError as exc:
        raise checkpoint.CheckpointError(f"{where}: not a state of this run ({exc})") from None
    if sim.steps != meta.get("step"):
        raise checkpoint.CheckpointError(f"{where}: its step count and its state disagree")
    writer.resume_frames([(float(t), name) for t, name in frames])
    checkpoints.at_step = sim.steps
    loop.resumed.append({"step": sim.steps, "t": sim.t})
    return loop


def _loop(scene, sim, writer, plan, bar, frame, watch, loop, clock, checkpoints, signals):
    """Step to rest, to run.duration or until every grain has left; (status, stop, message, loop state).
    ``loop``: the state a resumed run continues from (None: from the start)."""
    from ..dem.solver import Unstable

    total, out_every, sample, drop_step = plan.total, plan.out_every, plan.sample, plan.drop_step
    stop = "duration"
    problem = physics.step_problem(scene, sim.r_min)
    if problem:
        raise Unstable(f"unstable at step 0 (t = 0 s): {problem}", 0)

    def drop_when_due():
        if not loop.dropped and sim.steps >= drop_step:  # at t = 0 it acts from the first step
            sim.set_friction(scene.release.friction, scene.release.wall_friction)
            loop.dropped = True

    if loop is None:
        loop = LoopState(next_out=out_every, dropped=drop_step < 0)
        clock.loop = loop
        drop_when_due()
        sim.step(1)
        drop_when_due()
        sim.arm_energy_guard()
        frame()
    clock.loop = loop
    while sim.steps < total:
        target = min(total, loop.next_out, (sim.steps // sample + 1) * sample)
        if sim.steps < drop_step < target:
            target = drop_step
        sim.step(target - sim.steps)
        drop_when_due()
        problem = physics.multi_contact_problem(scene, sim.max_contacts())
        if problem:
            raise Unstable(f"unstable at step {sim.steps} (t = {sim.t:.6g} s): {problem}", sim.steps)
        ke = sim.kinetic_energy()
        loop.series_t.append(sim.t)
        loop.series_ke.append(ke)
        if sim.steps >= loop.next_out:
            frame()
            loop.next_out += out_every
        rate = (sim.steps - clock.steps0) / max(time.perf_counter() - clock.t0, 1e-9)
        bar.update(sim.t, rate, unit=f"steps/s ({rate * sim.n:.3g} particle-steps/s)")
        if sim.steps > watch.rule.after_step and sim.lost >= sim.n:
            stop = "all_lost"
            break
        if watch.check(sim.steps, ke, sim.max_speed()):
            stop = "at_rest"
            break
        # a state from which the next window starts: the place to keep it, and to stop when asked to
        if checkpoints is not None and (signals.pending or checkpoints.due()):
            loop.watch = watch.state()
            with signals.held():
                if signals.pending:
                    checkpoints.write(sim, loop, writer, clock.wall())
                else:
                    checkpoints.timed(sim, loop, writer, clock.wall())
        if signals.pending:
            raise Interrupted(signals.pending)
    if writer.last_frame_time != sim.t:
        frame()
    writer.info["rest"] = watch.record(sim.dt, stop)
    return "ok", stop, stop_message(scene, stop, watch.rule), loop


class _Deferred:
    """SIGINT, SIGTERM and SIGHUP, in the main thread, noted rather than raised: the loop stops at the
    end of its window, where the state is whole and a checkpoint can hold it. A second Ctrl-C raises at
    once (the user insists) when the kernels next return, except while a checkpoint is being written
    (:meth:`held`). A SIGTERM or
    SIGHUP after the first signal is kept for later: programs send those (a parent stopping its workers
    after the terminal's Ctrl-C reached them all, a watchdog, a batch system at its time limit), so once
    the run is recorded it is raised again under the handler in force before (a worker then ends as
    its parent asked)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.pending: str | None = None
        self.saved: dict = {}
        self.later: list = []
        self.writing = False

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self.saved[s] = signal.signal(s, self._note)
        return self

    def _note(self, signum, frame):
        name = signal.Signals(signum).name
        if self.pending is not None:
            # the handler runs in the main thread whichever thread took the signal: while a checkpoint is
            # written it only notes it, so the checkpoint of this stop is whole
            if signum == signal.SIGINT and not self.writing:
                raise Interrupted(name)
            if signum != signal.SIGINT:
                self.later.append(signum)
            return
        self.pending = name

    @contextlib.contextmanager
    def held(self):
        """While a checkpoint is written: the signals wait (this thread's mask), and a second Ctrl-C that
        reaches another thread is only noted."""
        if not self.saved:
            yield
            return
        self.writing = True
        before = signal.pthread_sigmask(signal.SIG_BLOCK, self.SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, before)
            self.writing = False

    def __exit__(self, *exc):
        for s, h in self.saved.items():
            signal.signal(s, h)
        for s in dict.fromkeys(self.later):
            signal.raise_signal(s)
        return False


_LOOP_SHAPE = {"next_out": INT, "dropped": BOOL, "series_t": [NUMBER], "series_ke": [NUMBER],
               "wall_seconds": NUMBER, "resumed": [{"step": INT, "t": NUMBER}], "watch": Map(Opt(NUMBER))}


ENGINE = Reference()
