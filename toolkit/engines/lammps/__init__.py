"""LAMMPS (20220106, GRANULAR package) as an engine: a hand-readable case (:mod:`.case`), run serial or
under MPI, with dynamic load balancing (``fix balance``) unless ``balance=False``.

How the case maps the reference's contact law, walls and stop rules onto LAMMPS is in :mod:`.case`;
what it cannot match is listed by ``differences``. Launching, the result layout and the frame guards
are the shared ones (:mod:`toolkit.engines.base`); the command, the progress and the read loop, the
data file, thermo lines and dumps are the LAMMPS family's (:mod:`toolkit.engines.family`,
:mod:`toolkit.engines.lammps_family`).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

from ..base import Outcome, RunOption
from ..launch import Program
from ..family import Exits, FamilyEngine
from . import case as _case

TUNNEL = re.compile(r"tunnelling: (\d+) particles behind wall (\w+) at step (\d+)")


def _parse_version(text: str) -> str | None:
    for line in text.splitlines():
        m = re.search(r"Molecular Massively Parallel Simulator\s*-\s*(.+?)\s*$", line)
        if m:
            return f"LAMMPS {m.group(1)}"
    return None


class Lammps(FamilyEngine):
    name = "lammps"
    label = "LAMMPS"
    log_name = "log.lammps"
    deck_word = "deck"
    loop_field = "lammps_loop_seconds"
    inputs_folder = "lammps_inputs"
    # this LAMMPS has no VTK dump: the frames are named as VMD and OVITO take a LAMMPS trajectory, and
    # `runout import` makes ParaView's .vtu + .pvd of them
    frame_ext = "lammpstrj"
    case_files = tuple("post/frame.*.lammpstrj" if f == "post/frame.*.txt" else f
                       for f in FamilyEngine.case_files) + ("post/restart.*",)
    inputs_title = "LAMMPS cases"
    rerun = "cd {dir} && lmp -in {input}    (or mpirun -np 4 lmp -in {input})"
    options = ("np", "mpirun", "balance")
    option_specs = (RunOption("balance", "--no-balance", "off",
                              "under MPI, no `fix balance`: LAMMPS' static decomposition (default: balanced)"),)
    program = Program("LAMMPS", "RUNOUT_LAMMPS", ("lmp",),
                      "install LAMMPS with its GRANULAR package, e.g. apt-get install lammps", ("-h",),
                      _parse_version)

    rough_base = True       # type-2 atoms under fix freeze (lammps/case.py)
    resumes = True          # from its own restart files (toolkit.engines.restarts)
    run_files = ("checkpoint.npz",)

    def differences(self, scene, particles=None) -> list[str]:
        return _case.differences(scene, particles)

    def write(self, scene, particles, case_dir, seed) -> Path:
        return _case.write_case(scene, particles, Path(case_dir), seed)

    def var_format(self, value):
        return _case.num(value)

    def run_fields(self, options):
        return {"np": int(options.get("np") or 1), "balance": bool(options.get("balance", True))}

    def extra_args(self, options):
        # the deck's `fix balance` is behind this index variable
        return ["-var", "balance", "no"] if options.get("balance", True) is False else []

    def halted(self, scene, case, thermo, dt, last, unstable, fields):
        halted = [e for e in thermo.errors if "toofar" in e]
        if not halted:
            return None
        m = re.search(r"on step (\d+) with value (\S+)", halted[0])
        step = int(m.group(1)) if m else last
        near = _names(case, "near_refresh")
        return Outcome("unstable", "unstable",
                       f"unstable at step {step} (t = {step * dt:.6g} s): a particle moved "
                       f"{float(m.group(2)) if m else math.nan:.3g} m farther within {near.get('steps', '?')} "
                       f"steps than {near.get('speed_factor', _case.SPEED_FACTOR):g} times the fastest grain's "
                       f"speed and gravity allow (the energy grew with no work done); {unstable}",
                       fields=fields)

    def exits(self, scene, case, thermo, dt):
        return _ExitCount(case, thermo, dt)


class _ExitCount(Exits):
    """The deck counts the grains behind each wall face at every check (``count(all,region)``): one found
    there crossed the wall. The frames are read as dumped; post/final.txt is not a frame after such a
    stop."""

    add_hint = True

    def __init__(self, case, thermo, dt):
        self.case, self.dt = case, dt
        self.tunnel = thermo.marker("tunnelling")
        self.keep_final = not self.tunnel

    def unstable(self, post, thermo, last):
        if not self.tunnel:
            return None
        m = TUNNEL.search(self.tunnel)
        names = _names(self.case)
        who = names.get(m.group(2), m.group(2)) if m else "?"
        step = int(m.group(3)) if m else last
        return (f"unstable at step {step} (t = {step * self.dt:.6g} s): {m.group(1) if m else 'a'} particles "
                f"crossed wall '{who}' (tunnelling: found behind it by LAMMPS' exit count)")


def _names(case: Path, key: str = "walls") -> dict:
    """A table of the case's names file (default: deck wall id -> the scene's wall name)."""
    import json

    from ...fileio import LIMITS, read_regular

    try:       # a case may come from anyone: a regular file of bounded size (a FIFO would hang)
        data = json.loads(read_regular(case / _case.NAMES_FILE, LIMITS["json"]))
    except (OSError, ValueError, RecursionError):
        return {}
    return data.get(key, {}) if isinstance(data, dict) else {}


ENGINE = Lammps()
