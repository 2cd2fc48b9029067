"""The reference 2D DEM as an engine: it runs in-process, stepping :class:`toolkit.dem.solver.Simulation`.

It has no input files; its run folder still carries what reruns it (``inputs/``: a copy of the scene
file, of an explicit packing file, and the initial particles, with a README line). It stops itself
when a guard trips, so its frames need no checking afterwards.
"""
from __future__ import annotations

import time
from pathlib import Path

from .. import __version__, physics
from ..errors import EngineError
from ..fileio import atomic_write_text
from ..particles import write_csv
from .base import Engine, RunWriter, stop_message
from .launch import Interrupted, _Signals


class Reference(Engine):
    name = "ref"
    options = ("threads",)  # the kernels' threads; the result does not depend on them, bit for bit
    rough_base = True
    # the scene as the run read it (its packing file beside it, under its own name too: sealed, see _inputs)
    run_files = ("inputs/scene.toml", "inputs/initial.csv", "inputs/README.md")

    def version(self) -> str:
        return f"runout-ref {__version__}"

    def write(self, scene, particles, case_dir, seed):
        raise EngineError("the reference DEM runs in-process and has no input files; "
                          "use `runout run SCENE --engine ref`")

    def run(self, scene, particles, out_dir, seed, progress=True, folder=None, **options) -> dict:
        out = Path(out_dir)
        _inputs(scene, particles, out, seed, folder)
        from ..dem.solver import Simulation

        sim = Simulation(scene, particles, threads=options.get("threads"))
        writer = RunWriter(out, scene, self.name, self.version(), seed)
        writer.watch_enclosure(particles, sim.geometry)
        return run_simulation(scene, particles, writer, progress, sim=sim)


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


def run_simulation(scene, particles, writer: RunWriter, progress=None, sim=None) -> dict:
    """Release, step to rest or to run.duration with the frames, guards and stop rule every engine uses;
    write the result through ``writer``; return result.json's dict. ``sim``: a Simulation of these
    particles to use (to look at its state afterwards)."""
    from ..dem import layout as L
    from ..dem.solver import Simulation, Unstable
    from ..progress import Progress

    sim = Simulation(scene, particles) if sim is None else sim
    writer.info.update(n_particles=sim.n, dt=sim.dt, dt_crit=sim.dt_crit, differences=[], threads=sim.threads)
    plan = physics.schedule(scene, float(particles.r.min()))
    series_t: list[float] = []
    series_ke: list[float] = []
    bar = Progress(plan.total * sim.dt, "ref", enabled=progress)
    t0 = time.perf_counter()

    def frame():
        p, ids = sim.particles()
        writer.frame(sim.t, p, ids, {"contacts": sim.contacts()})

    sim.release()
    try:
        with _Signals():
            status, stop, message = _loop(scene, sim, writer, plan, bar, t0, frame, series_t, series_ke)
    except Unstable as exc:
        status, stop, message = "unstable", "unstable", str(exc)
    except (KeyboardInterrupt, Interrupted) as exc:
        why = str(exc) if isinstance(exc, Interrupted) else "SIGINT"
        writer.finish("failed", "interrupted", f"stopped at step {sim.steps} (t = {sim.t:.6g} s): runout received "
                      f"{why}", steps=sim.steps, simulated_time=sim.t, lost=sim.lost,
                      energy={"t": series_t, "kinetic": series_ke})
        raise
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    final = sim.particles()
    return writer.finish(status, stop, message, final=final, steps=sim.steps, simulated_time=sim.t,
                         wall_seconds=wall, particle_steps_per_second=sim.steps * sim.n / max(wall, 1e-12),
                         lost=sim.lost, energy={"t": series_t, "kinetic": series_ke},
                         rebuilds=int(sim.diag[L.D_REBUILDS]), thread_choice=sim.thread_choice(),
                         **({"sleep": sim.sleep_summary()} if sim.sleep_rule is not None else {}))


def _loop(scene, sim, writer, plan, bar, t0, frame, series_t, series_ke):
    """Step to rest, to run.duration or until every grain has left; (status, stop, message)."""
    from ..dem.solver import Unstable

    total, out_every, sample, drop_step = plan.total, plan.out_every, plan.sample, plan.drop_step
    watch = physics.RestWatch(physics.rest_rule(scene, sim.r_min, sim.r_max, plan))
    stop = "duration"
    problem = physics.step_problem(scene, sim.r_min)
    if problem:
        raise Unstable(f"unstable at step 0 (t = 0 s): {problem}", 0)
    dropped = drop_step < 0

    def drop_when_due():
        nonlocal dropped
        if not dropped and sim.steps >= drop_step:  # at t = 0 it acts from the first step
            sim.set_friction(scene.release.friction, scene.release.wall_friction)
            dropped = True

    drop_when_due()
    sim.step(1)
    drop_when_due()
    sim.arm_energy_guard()
    frame()
    next_out = out_every
    while sim.steps < total:
        target = min(total, next_out, (sim.steps // sample + 1) * sample)
        if sim.steps < drop_step < target:
            target = drop_step
        sim.step(target - sim.steps)
        drop_when_due()
        problem = physics.multi_contact_problem(scene, sim.max_contacts())
        if problem:
            raise Unstable(f"unstable at step {sim.steps} (t = {sim.t:.6g} s): {problem}", sim.steps)
        ke = sim.kinetic_energy()
        series_t.append(sim.t)
        series_ke.append(ke)
        if sim.steps >= next_out:
            frame()
            next_out += out_every
        rate = sim.steps / max(time.perf_counter() - t0, 1e-9)
        bar.update(sim.t, rate, unit=f"steps/s ({rate * sim.n:.3g} particle-steps/s)")
        if sim.steps > watch.rule.after_step and sim.lost >= sim.n:
            stop = "all_lost"
            break
        if watch.check(sim.steps, ke, sim.max_speed()):
            stop = "at_rest"
            break
    if writer.last_frame_time != sim.t:
        frame()
    writer.info["rest"] = watch.record(sim.dt, stop)
    return "ok", stop, stop_message(scene, stop, watch.rule)


ENGINE = Reference()
