"""What LIGGGHTS and LAMMPS share: the ``read_data`` particle file, the thermo lines, the custom dumps,
and the Coulomb cap of their granular pair styles (:func:`cap_excess`).

Both read ``atom_style sphere`` data (``id type diameter density x y z``, then ``Velocities``), print
thermo rows ``step atoms ...`` and ``Loop time of ...`` lines, and write ``dump custom`` snapshots.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import physics
from ..errors import EngineError
from ..geometry.roughness import Base
from ..particles import Particles
from .codegen import deck_number as num

THERMO = re.compile(r"^\s*(\d+)\s+(\d+)((?:\s+\S+)+)\s*$")
LOOP = re.compile(r"Loop time of (\S+) on (\d+) procs for (\d+) steps with (\d+) atoms")
MARKER = "runout: "


class BaseAtoms:
    """What a LIGGGHTS or LAMMPS plan knows of a rough base (its ``base``: the fixed grains, atoms after
    the grains): how many, and the group the moving grains are in."""
    base: Base

    @property
    def nb(self) -> int:
        """Fixed grains of the rough base: atoms n+1 .. n+nb."""
        return len(self.base)

    @property
    def grains(self) -> str:
        """The group of the moving grains: ``grains`` beside a rough base, else ``all``."""
        return "grains" if self.nb else "all"


def with_base(particles, base) -> Particles:
    """The atoms of a data file beside a rough base: the grains, then the base's fixed grains at rest."""
    zero = np.zeros(len(base))
    return Particles(np.concatenate([particles.x, base.x]), np.concatenate([particles.y, base.y]),
                     np.concatenate([particles.r, base.r]), np.concatenate([particles.vx, zero]),
                     np.concatenate([particles.vy, zero]), np.concatenate([particles.omega, zero]))


def density_for_mass(scene, r, law: str):
    """Per-grain densities (kg/m^3) that make a read_data file give each grain the scene's mass
    (:func:`toolkit.physics.mass`) under the engine's mass law: ``sphere`` 4/3 pi r^3 rho (LAMMPS in
    every dimension, LIGGGHTS in 3D), ``disk`` pi r^2 rho (LIGGGHTS in 2D)."""
    r = np.asarray(r, float)
    volume = math.pi * r**2 if law == "disk" else 4.0 / 3.0 * math.pi * r**3
    return physics.mass(scene, r) / volume


def cap_excess(scene) -> float:
    """Size of the LAMMPS family's mu*|Fn| Coulomb cap (LIGGGHTS' and LAMMPS' alike) against the
    reference's mu*max(Fn, 0), for a scene with tension (0 where they cannot differ), as a fraction of
    the largest friction impulse of a head-on impact, mu*(J + P): P / (J + P), with J the net normal
    impulse and P the pull's.

    The two differ only while the dashpot pulls, at the end of a contact: the reference has no friction
    then, LIGGGHTS and LAMMPS up to mu*|Fn|. The normal motion is the same in both, so the friction impulses differ
    by at most mu*P (a sliding contact gets that much more; a sticking one, whose spring may have turned,
    can get less). Per unit m*vn: J + P = 1 + e_clipped, P = e_clipped - e."""
    mat = scene.material
    frictional = mat.friction > 0 or mat.wall_friction > 0 or any(
        (c.friction or 0) > 0 for c in list(scene.slope) + list(scene.walls))
    if mat.no_tension or not mat.viscous or not frictional or mat.kt <= 0:
        return 0.0
    z = physics.damping_ratio(mat)
    return physics.pull_impulse(z) / (1.0 + physics.restitution_of(z, True))


def data_text(title: str, particles, types, rho, box) -> str:
    """read_data text: ``title`` (no scene string), the box ((xmin, xmax), (ymin, ymax), (zmin, zmax)),
    per-particle atom types (1-based) and densities (kg/m^3, or kg/m^2 for disks where the deck says so)."""
    n = len(particles)
    (xmin, xmax), (ymin, ymax), (zmin, zmax) = box
    r = np.asarray(particles.r, float)
    lines = [title, "", f"{n} atoms", f"{int(types.n)} atom types", "",
             f"{num(xmin)} {num(xmax)} xlo xhi", f"{num(ymin)} {num(ymax)} ylo yhi",
             f"{num(zmin)} {num(zmax)} zlo zhi", "", "Atoms", ""]
    for i in range(n):
        lines.append(f"{i + 1} {int(types.ptype[i])} {num(2 * r[i])} {num(rho[i])} "
                     f"{num(particles.x[i])} {num(particles.y[i])} 0.0")
    lines += ["", "Velocities", ""]
    for i in range(n):
        lines.append(f"{i + 1} {num(particles.vx[i])} {num(particles.vy[i])} 0.0 0.0 0.0 "
                     f"{num(particles.omega[i])}")
    return "\n".join(lines) + "\n"


VARS_MARKER = "RUNOUT-VARS"


def override_variables(scene, geometry, owner_ids) -> list[tuple[str, float]]:
    """The deck's ``variable NAME index VALUE`` lines a user may override with ``-var NAME VALUE``:
    (name, the scene's value). The Coulomb coefficients only -- the grains' ``friction`` and one
    ``wall_friction_<wall id>`` per wall -- since they change no time step, dashpot, mass or stability
    bound (as YADE's table columns FRICTION and WALL_FRICTION). Every other value is derived into the
    deck's tables (dashpots from kn and restitution per pair of masses, the time step from the
    stiffest mode), so a variable for it would break the model silently. ``owner_ids``: the deck id of
    each of ``geometry.owners``, in order."""
    out = [("friction", float(scene.material.friction))]
    for owner, oid in zip(geometry.owners, owner_ids):
        out.append((f"wall_friction_{oid}", float(geometry.seg_friction[geometry.segments_of(owner)][0])))
    return out


def variable_lines(variables, fmt) -> list[str]:
    """The deck block that defines ``variables`` (:func:`override_variables`) with ``fmt`` (the number
    format the deck's tables use, so a run without -var is the literal deck's) and prints their values,
    read back by ``runout import``."""
    lines = ["# Scene values a run may override from the command line (-var NAME VALUE, e.g. -var friction 0.3):",
             "# the Coulomb coefficients, which change no time step, dashpot, mass or stability bound. Every",
             "# other value is derived into the tables below: change it in the scene and write the case again."]
    lines += [f"variable         {name} index {fmt(value)}" for name, value in variables]
    lines.append(f'print            "{VARS_MARKER} ' + " ".join(f"{name}=${{{name}}}" for name, _ in variables) + '"')
    return lines


def overridden(log_text: str, variables, fmt) -> dict:
    """{name: value as run} of the variables whose value in a run's log is not the scene's (an
    unreadable marker counts as overridden: the run cannot be shown to be the scene's)."""
    line = next((ln for ln in log_text.splitlines() if ln.startswith(VARS_MARKER + " ")), None)
    if line is None:
        return {}
    seen = dict(kv.split("=", 1) for kv in line.split()[1:] if "=" in kv)
    out = {}
    for name, value in variables:
        got = seen.get(name)
        try:
            same = got is not None and float(got) == float(fmt(value))
        except ValueError:
            same = False
        if not same:
            out[name] = got
    return out


# ---- restarts: the engine's own restart files, and the deck's loop state beside them
# post/restart.<step> (the engine's binary restart, written by `restart N post/restart.*`); after each, at
# the check of that step, the deck prints "runout: restart at step STEP peak P quiet0 Q wasfast W dropped
# D": what its run loop carries that the restart file does not. A resumed run reads the restart and gets
# the rest back as -var values (RESUME_VARS), so nothing the engine wrote is ever run as input.
RESTART_MARK = "restart at step"
RESUMED_MARK = "resumed from"
RESUME_VARS = ("restartstep", "r_peak", "r_quiet0", "r_wasfast", "r_dropped")
_RESTART = re.compile(r"restart at step (\d+) peak (\S+) quiet0 (\S+) wasfast (\S+) dropped (\S+)")
RESTARTS_PER_RUN = 10       # about this many restart files over run.duration (a run to rest writes fewer)


def restart_every(sched) -> int:
    """Steps between restart files: a whole number of checks (both decks end a chunk on every multiple
    of the sample, so a restart step is a check's step), about a tenth of run.duration."""
    checks = max(sched.total // sched.sample, 1)
    return sched.sample * max(1, round(checks / RESTARTS_PER_RUN))


def resume_variable_lines(dropped: int) -> list[str]:
    """The deck block of a resumed run's values (``-var``), with the defaults of a run from the start."""
    return ["# A run resumed from its restart file post/restart.STEP (`runout run --resume` does it; by hand, take the",
            "# values from the log's last 'runout: restart at step' line): -var restartstep STEP -var r_peak P",
            "# -var r_quiet0 Q -var r_wasfast W -var r_dropped D. The defaults are a run from the start.",
            "variable         restartstep index -1",
            "variable         r_peak index 0.0",
            "variable         r_quiet0 index -1",
            "variable         r_wasfast index 0",
            f"variable         r_dropped index {int(dropped)}",
            f'if "${{restartstep}} >= 0" then "print \'{MARKER}{RESUMED_MARK} post/restart.${{restartstep}}\'"']


def resume_readme(program: str, deck: str) -> str:
    """The case README's paragraph on going on from a restart file by hand."""
    return ("It writes post/restart.<step> as it goes. To go on from one after a stop, pass the values of the log's\n"
            "last 'runout: restart at step STEP peak P quiet0 Q wasfast W dropped D' line:\n"
            f"    {program} -in {deck} -var restartstep STEP -var r_peak P -var r_quiet0 Q -var r_wasfast W -var r_dropped D\n"
            "(`runout run --resume` does this for a run runout started, and reads the whole run back).\n")


def restart_marker_line() -> str:
    """The deck's line after a check whose step has a restart file (``ckhere``: that step is one)."""
    return (f'if "${{ckhere}} > 0" then "print \'{MARKER}{RESTART_MARK} ${{now}} peak ${{peak}} quiet0 ${{quiet0}} '
            f'wasfast ${{wasfast}} dropped ${{dropped}}\'"')


def restart_marker(text: str) -> dict | None:
    """The step and loop values of a "restart at step" marker (without "runout: "), or None: numbers
    only, each checked, as they go back into the deck on resume."""
    m = _RESTART.fullmatch(text.strip())
    if m is None:
        return None
    try:
        step, peak, quiet0, wasfast, dropped = int(m.group(1)), float(m.group(2)), float(m.group(3)), \
            float(m.group(4)), float(m.group(5))
    except ValueError:
        return None
    if not (math.isfinite(peak) and peak >= 0 and quiet0 == int(quiet0) and -1 <= quiet0 <= step
            and wasfast in (0.0, 1.0) and dropped in (0.0, 1.0)):
        return None
    return {"step": step, "peak": peak, "quiet0": int(quiet0), "wasfast": int(wasfast), "dropped": int(dropped)}


def resume_args(values: dict) -> list[str]:
    """``-var`` switches of a run resumed at ``values`` (:func:`restart_marker`'s)."""
    out = ["-var", "restartstep", str(int(values["step"])), "-var", "r_peak", repr(float(values["peak"]))]
    for key in ("quiet0", "wasfast", "dropped"):
        out += ["-var", f"r_{key}", str(int(values[key]))]
    return out


def read_data(path: Path) -> Particles:
    """The particles of a read_data file :func:`data_text` wrote (ids 1..N in order): the initial
    packing of a case, read back when the case is imported. EngineError names what is wrong."""
    from ..fileio import LIMITS, read_regular

    try:
        lines = read_regular(path, LIMITS["csv"]).decode("ascii", "replace").splitlines()
    except (OSError, ValueError) as exc:
        raise EngineError(f"{path}: not readable ({exc})") from None

    def section(name: str, width: int) -> np.ndarray:
        try:
            start = next(i for i, ln in enumerate(lines) if ln.strip() == name) + 1
        except StopIteration:
            raise EngineError(f"{path}: no '{name}' section") from None
        rows: list[list[float]] = []
        for ln in lines[start:]:
            if not ln.strip():
                if rows:
                    break
                continue
            parts = ln.split()
            if len(parts) < width or not parts[0].lstrip("-").isdigit():
                break
            try:
                rows.append([float(x) for x in parts[:width]])
            except ValueError:
                raise EngineError(f"{path}: '{name}': not numbers: {ln[:80]!r}") from None
        a = np.array(rows, float).reshape(-1, width)
        if not np.all(np.isfinite(a)) or not np.array_equal(a[:, 0], np.arange(1, len(a) + 1)):
            raise EngineError(f"{path}: '{name}': ids must run 1..N in order, with finite numbers")
        return a

    atoms = section("Atoms", 7)            # id type diameter density x y z
    vel = section("Velocities", 7)         # id vx vy vz wx wy wz
    if len(vel) != len(atoms) or not np.all(atoms[:, 2] > 0):
        raise EngineError(f"{path}: {len(atoms)} atoms, {len(vel)} velocities, or a diameter <= 0")
    return Particles(atoms[:, 4].copy(), atoms[:, 5].copy(), atoms[:, 2] / 2.0, vel[:, 1].copy(), vel[:, 2].copy(),
                     vel[:, 6].copy())


@dataclass
class Thermo:
    """What a run printed, parsed line by line: thermo rows, loop timings, ERROR lines, runout markers."""
    rows: dict = field(default_factory=dict)        # step -> tuple of the numbers after `atoms`
    atoms: dict = field(default_factory=dict)       # step -> atom count
    loops: list = field(default_factory=list)       # (seconds, procs, steps, atoms)
    errors: list = field(default_factory=list)
    markers: list = field(default_factory=list)

    def feed(self, line: str):
        """Parse one line; returns the step of a thermo row, else None."""
        m = THERMO.match(line)
        if m:
            step = int(m.group(1))
            self.atoms[step] = int(m.group(2))
            self.rows[step] = tuple(_float(v) for v in m.group(3).split())
            return step
        m = LOOP.search(line)
        if m:
            self.loops.append((float(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4))))
        elif line.lstrip().startswith("ERROR"):
            self.errors.append(line.strip())
        elif line.startswith(MARKER):
            self.markers.append(line[len(MARKER):].strip())
        return None

    def marker(self, word: str) -> str | None:
        for m in reversed(self.markers):
            if word in m:
                return m
        return None

    def steps(self) -> list[int]:
        return sorted(self.rows)

    def loop_rate(self) -> tuple[float, float]:
        """(loop seconds, particle-steps/s) from the engine's own loop timings."""
        s = sum(lp[0] for lp in self.loops)
        ps = sum(lp[2] * lp[3] for lp in self.loops)
        return s, (ps / s if s > 0 else 0.0)


def _float(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return math.nan


def read_dump(path: Path):
    """(timestep, columns dict) of one ``dump custom`` snapshot."""
    with open(path) as fh:
        head = [next(fh) for _ in range(9)]
        step = int(head[1])
        n = int(head[3])
        cols = head[8].split()[2:]
        data = np.loadtxt(fh, ndmin=2) if n > 0 else np.zeros((0, len(cols)))
    if data.shape[0] != n:
        raise EngineError(f"{path}: {data.shape[0]} rows, the header says {n} atoms (truncated dump)")
    return step, {c: data[:, k] if n else np.zeros(0) for k, c in enumerate(cols)}


def dumps(post: Path, stem: str = "frame", ext: str = "txt") -> list[tuple[int, Path]]:
    """The ``<stem>.<step>.<ext>`` snapshots in ``post``, by step."""
    found = []
    for p in post.glob(f"{stem}.*.{ext}"):
        try:
            found.append((int(p.name.split(".")[1]), p))
        except (IndexError, ValueError):
            continue
    return sorted(found)


def dump_particles(cols, spin: str = "omegaz"):
    """(Particles, ids 0..) of a dump with id radius x y vx vy and the z spin column ``spin``."""
    order = np.argsort(cols["id"], kind="stable")
    g = {k: v[order] for k, v in cols.items()}
    p = Particles(g["x"].copy(), g["y"].copy(), g["radius"].copy(), g["vx"].copy(), g["vy"].copy(),
                  g[spin].copy())
    return p, g["id"].astype(np.int64) - 1
