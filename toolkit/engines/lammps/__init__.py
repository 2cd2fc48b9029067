"""LAMMPS (20220106, GRANULAR package) as an engine: a hand-readable case (:mod:`.case`), run serial or
under MPI, with dynamic load balancing (``fix balance``) unless ``balance=False``.

How the case maps the reference's contact law, walls and stop rules onto LAMMPS is in :mod:`.case`;
what it cannot match is listed by ``differences``. Launching, the result layout and the frame guards
are the shared ones (:mod:`toolkit.engines.base`); the data file, thermo lines and dumps are the
LAMMPS family's (:mod:`toolkit.engines.lammps_family`).
"""
from __future__ import annotations

import math
import re
import shutil
import time
from pathlib import Path

from .. import lammps_family as lf
from ..base import ExternalEngine, Outcome, Program, RunOption, mpi_command, stop_message
from . import case as _case

TUNNEL = re.compile(r"tunnelling: (\d+) particles behind wall (\w+) at step (\d+)")


def _parse_version(text: str) -> str | None:
    for line in text.splitlines():
        m = re.search(r"Molecular Massively Parallel Simulator\s*-\s*(.+?)\s*$", line)
        if m:
            return f"LAMMPS {m.group(1)}"
    return None


class Lammps(ExternalEngine):
    name = "lammps"
    inputs_folder = "lammps_inputs"
    inputs_title = "LAMMPS cases"
    rerun = "cd {dir} && lmp -in {input}    (or mpirun -np 4 lmp -in {input})"
    options = ("np", "mpirun", "balance")
    option_specs = (RunOption("balance", "--no-balance", "off",
                              "under MPI, no `fix balance`: LAMMPS' static decomposition (default: balanced)"),)
    program = Program("LAMMPS", "RUNOUT_LAMMPS", ("lmp",),
                      "install LAMMPS with its GRANULAR package, e.g. apt-get install lammps", ("-h",),
                      _parse_version)

    def differences(self, scene, particles=None) -> list[str]:
        return _case.differences(scene, particles)

    def write(self, scene, particles, case_dir, seed) -> Path:
        return _case.write_case(scene, particles, Path(case_dir), seed)

    def engine_dirs(self):
        return ("post",)

    def run_fields(self, options):
        return {"np": int(options.get("np") or 1), "balance": bool(options.get("balance", True))}

    def command(self, exe, script, options):
        core = [exe, "-in", script.name, "-log", "log.lammps"]
        if options.get("balance", True) is False:
            core += ["-var", "balance", "no"]       # the deck's `fix balance` is behind this index variable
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
        factor = _case.physics.erotate_sphere_factor(scene)
        writer.info["energy"] = {"t": [s * dt for s in steps],
                                 "kinetic": [thermo.rows[s][0] + factor * thermo.rows[s][1] for s in steps],
                                 "max_speed": [thermo.rows[s][2] if len(thermo.rows[s]) > 2 else math.nan
                                               for s in steps]}
        loop_s, rate = thermo.loop_rate()
        last = steps[-1] if steps else 0
        fields = dict(steps=last, simulated_time=last * dt, lammps_loop_seconds=loop_s,
                      particle_steps_per_second=rate)
        bad = [s for s in steps if not all(math.isfinite(v) for v in thermo.rows[s])]
        unstable = f"dt = {dt:.4g} s = {scene.run.dt_fraction:g} x dt_crit: try a smaller run.dt_fraction"
        halted = [e for e in thermo.errors if "toofar" in e]
        if halted:
            m = re.search(r"on step (\d+) with value (\S+)", halted[0])
            step = int(m.group(1)) if m else last
            near = _names(case, "near_refresh")
            return Outcome("unstable", "unstable",
                           f"unstable at step {step} (t = {step * dt:.6g} s): a particle moved "
                           f"{float(m.group(2)) if m else math.nan:.3g} m farther within {near.get('steps', '?')} "
                           f"steps than {near.get('speed_factor', _case.SPEED_FACTOR):g} times the fastest grain's "
                           f"speed and gravity allow (the energy grew with no work done); {unstable}",
                           fields=fields)
        if thermo.errors:
            return Outcome("failed", "failed", f"LAMMPS stopped with: {thermo.errors[0]} (log: {launched.log})",
                           fields=fields)
        if bad:
            return Outcome("unstable", "unstable",
                           f"unstable: the kinetic energy became NaN/inf at step {bad[0]} (t = {bad[0] * dt:.6g} s); "
                           f"{unstable}", fields=fields)
        failure = launched.failure("LAMMPS")
        if failure:
            return Outcome("failed", "failed", failure, fields=fields)
        if thermo.marker("finished") is None:
            return Outcome("failed", "failed", f"LAMMPS ended before the end of its deck (log: {launched.log})",
                           fields=fields)
        tunnel = thermo.marker("tunnelling")
        post = case / "post"
        final = post / "final.txt"
        p_final = None
        last_written = None
        entries = lf.dumps(post) + ([(None, final)] if final.is_file() and not tunnel else [])
        for _, path in entries:
            s, cols = lf.read_dump(path)
            p, ids = lf.dump_particles(cols)
            if path == final:
                p_final = (p, ids)
                if s == last_written:
                    continue
            writer.frame(s * dt, p, ids)
            last_written = s
        if tunnel:
            m = TUNNEL.search(tunnel)
            names = _names(case)
            who = names.get(m.group(2), m.group(2)) if m else "?"
            step = int(m.group(3)) if m else last
            return Outcome("unstable", "unstable",
                           f"unstable at step {step} (t = {step * dt:.6g} s): {m.group(1) if m else 'a'} particles "
                           f"crossed wall '{who}' (tunnelling: found behind it by LAMMPS' exit count); {unstable}",
                           fields=fields)
        stop = "at_rest" if thermo.marker("at rest") else "all_lost" if thermo.marker("left the domain") else "duration"
        n_final = len(p_final[1]) if p_final is not None else (thermo.atoms[last] if steps else writer.info["n_particles"])
        lost = int(writer.info["n_particles"] - n_final)
        message = stop_message(scene, stop, state.get("rest")) + (f"; {lost} particles left the domain (lost)" if lost else "")
        return Outcome("ok", stop, message, final=p_final, fields=dict(fields, lost=lost))


def _names(case: Path, key: str = "walls") -> dict:
    """A table of the case's names file (default: deck wall id -> the scene's wall name)."""
    import json

    try:
        return json.loads((case / _case.NAMES_FILE).read_text()).get(key, {})
    except (OSError, ValueError):
        return {}


ENGINE = Lammps()
