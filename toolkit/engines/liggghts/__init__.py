"""LIGGGHTS-PUBLIC 3.8 as an engine: a hand-readable case (:mod:`.case`), run serial or under MPI.

The case models the reference DEM's contact law (see :mod:`.case` for how the per-contact dashpot is
mapped onto LIGGGHTS' per-type-pair tables) and lists what it cannot match under ``differences``.
Launching, the result layout and the frame guards are the shared ones (:mod:`toolkit.engines.base`).
"""
from __future__ import annotations

import math
import time
from pathlib import Path


from ... import physics
from .. import lammps_family as lf
from ..base import ExternalEngine, Outcome, Program, mpi_command, stop_message
from . import case as _case
from . import exits


def _parse_version(text: str) -> str | None:
    for line in text.splitlines():
        if "LIGGGHTS" in line and "Version" in line:
            return line.split("Version", 1)[1].split(",")[0].strip() or line.strip()
    return None


class Liggghts(ExternalEngine):
    name = "liggghts"
    inputs_folder = "liggghts_inputs"
    inputs_title = "LIGGGHTS cases"
    rerun = "cd {dir} && liggghts -in {input}    (or mpirun -np 4 liggghts -in {input})"
    options = ("np", "mpirun")
    program = Program("LIGGGHTS", "RUNOUT_LIGGGHTS", ("liggghts",),
                      "install LIGGGHTS-PUBLIC, e.g. apt-get install liggghts", ("-h",), _parse_version)

    def differences(self, scene, particles=None) -> list[str]:
        return _case.differences(scene, particles)

    def write(self, scene, particles, case_dir, seed) -> Path:
        return _case.write_case(scene, particles, Path(case_dir), seed)

    def engine_dirs(self):
        return ("post",)

    def run_fields(self, options):
        return {"np": int(options.get("np") or 1)}

    def command(self, exe, script, options):
        core = [exe, "-in", script.name, "-log", "log.liggghts"]
        import shutil

        if shutil.which("stdbuf"):    # line-buffered output, so progress and errors arrive as they happen
            core = ["stdbuf", "-oL", "-eL"] + core
        return mpi_command(core, int(options.get("np") or 1), options.get("mpirun"))

    def parse_line(self, state, line):
        thermo = state.setdefault("thermo", lf.Thermo())
        step = thermo.feed(line)
        if step is None:
            return None
        el = time.perf_counter() - state["t0"]
        return step * state["dt"], step * state["n"] / max(el, 1e-9)

    def read(self, scene, case, state, launched, writer) -> Outcome:
        thermo = state.get("thermo", lf.Thermo())
        steps = thermo.steps()
        dt = state["dt"]
        # kinetic energy: translation + rotation (erotate/sphere assumes 0.4 m r^2; see the case)
        factor = physics.erotate_sphere_factor(scene)
        writer.info["energy"] = {"t": [s * dt for s in steps],
                                 "kinetic": [thermo.rows[s][0] + factor * thermo.rows[s][1] for s in steps],
                                 "max_speed": [math.sqrt(max(thermo.rows[s][2], 0.0)) if len(thermo.rows[s]) > 2
                                               else math.nan for s in steps]}
        loop_s, rate = thermo.loop_rate()
        last = steps[-1] if steps else 0
        fields = dict(steps=last, simulated_time=last * dt, liggghts_loop_seconds=loop_s,
                      particle_steps_per_second=rate)
        bad = [s for s in steps if not all(math.isfinite(v) for v in thermo.rows[s])]
        if thermo.errors:
            return Outcome("failed", "failed", f"LIGGGHTS stopped with: {thermo.errors[0]} "
                                               f"(log: {launched.log})", fields=fields)
        if bad:
            return Outcome("unstable", "unstable",
                           f"unstable: the kinetic energy became NaN/inf at step {bad[0]} (t = {bad[0] * dt:.6g} s); "
                           f"dt = {dt:.4g} s = {scene.run.dt_fraction:g} x dt_crit: try a smaller run.dt_fraction",
                           fields=fields)
        failure = launched.failure("LIGGGHTS")
        if failure:
            return Outcome("failed", "failed", failure, fields=fields)
        if thermo.marker("finished") is None:
            return Outcome("failed", "failed", f"LIGGGHTS ended before the end of its input (log: {launched.log})",
                           fields=fields)
        post = case / "post"
        records = exits.Records(scene, dt)
        stop = "at_rest" if thermo.marker("at rest") else "all_lost" if thermo.marker("left the domain") else "duration"
        final = post / "final.txt"
        p_final = None
        last_written = None
        entries = lf.dumps(post) + ([(None, final)] if final.is_file() else [])
        for _, path in entries:
            s, cols = lf.read_dump(path)
            p, ids = records.inside(*lf.dump_particles(cols))
            if path == final:
                p_final = (p, ids)
                if s == last_written:
                    continue
            writer.frame(s * dt, p, ids)
            last_written = s
        n_final = len(p_final[1]) if p_final is not None else (thermo.atoms[last] if steps else writer.info["n_particles"])
        lost = int(writer.info["n_particles"] - n_final)
        fields = dict(fields, lost=lost)
        why = records.stopped(post, thermo) or records.left_through_a_wall(post)
        if why:
            return Outcome("unstable", "unstable", why, fields=fields)
        message = stop_message(scene, stop, state.get("rest")) + (f"; {lost} particles left the domain (lost)" if lost else "")
        return Outcome("ok", stop, message, final=p_final, fields=fields)


ENGINE = Liggghts()
