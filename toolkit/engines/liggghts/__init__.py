"""LIGGGHTS-PUBLIC 3.8 as an engine: a hand-readable case (:mod:`.case`), run serial or under MPI.

The case models the reference DEM's contact law (see :mod:`.case` for how the per-contact dashpot is
mapped onto LIGGGHTS' per-type-pair tables) and lists what it cannot match under ``differences``.
Launching, the result layout and the frame guards are the shared ones (:mod:`toolkit.engines.base`);
the command, the progress and the read loop the LAMMPS family's (:mod:`toolkit.engines.family`).
"""
from __future__ import annotations

import math
from pathlib import Path

from ..launch import Program
from ..family import Exits, FamilyEngine
from . import case as _case
from . import differences as _differences
from . import exits


def _parse_version(text: str) -> str | None:
    for line in text.splitlines():
        if "LIGGGHTS" in line and "Version" in line:
            return line.split("Version", 1)[1].split(",")[0].strip() or line.strip()
    return None


class _Records(Exits):
    """LIGGGHTS' exit records (:mod:`.exits`): a frame keeps the grains still inside the domain; a grain
    that left through a wall, or a stop the deck made at a check, is why the run went unstable."""

    def __init__(self, scene, dt):
        self.records = exits.Records(scene, dt)

    def inside(self, p, ids):
        return self.records.inside(p, ids)

    def unstable(self, post, thermo, last):
        return self.records.stopped(post, thermo) or self.records.left_through_a_wall(post)


class Liggghts(FamilyEngine):
    name = "liggghts"
    label = "LIGGGHTS"
    log_name = "log.liggghts"
    loop_field = "liggghts_loop_seconds"
    # post/frame_<step>.vtu (and LIGGGHTS' own frame_boundingBox_<step>.vtr): the frames again, for ParaView
    case_files = (*FamilyEngine.case_files, "data/properties.in", "data/properties-drop.in", "data/crossings.in",
                  "meshes/*.stl", "post/frame_*.vtu", "post/frame_boundingBox_*.vtr", "post/restart.*")
    inputs_folder = "liggghts_inputs"
    inputs_title = "LIGGGHTS cases"
    rerun = "cd {dir} && liggghts -in {input}    (or mpirun -np 4 liggghts -in {input})"
    options = ("np", "mpirun")
    program = Program("LIGGGHTS", "RUNOUT_LIGGGHTS", ("liggghts",),
                      "install LIGGGHTS-PUBLIC, e.g. apt-get install liggghts", ("-h",), _parse_version)

    rough_base = True       # a type of heavy atoms outside every integrating fix (liggghts/case.py)
    resumes = True          # from its own restart files (toolkit.engines.restarts)
    run_files = ("checkpoint.npz",)

    def differences(self, scene, particles=None) -> list[str]:
        return _differences.differences(scene, particles)

    def write(self, scene, particles, case_dir, seed) -> Path:
        return _case.write_case(scene, particles, Path(case_dir), seed)

    def var_format(self, value):
        return _case.table_number(value)

    def max_speed(self, value):
        return math.sqrt(max(value, 0.0))      # the deck's thermo column is the largest v^2

    def exits(self, scene, case, thermo, dt):
        return _Records(scene, dt)


ENGINE = Liggghts()
