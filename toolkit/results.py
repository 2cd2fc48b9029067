"""One result layout for every engine, and its one reader.

A run folder holds:

* ``result.json`` -- format (``runout-result 1``), provenance {runout_version, command, python,
  platform, machine, cpus}, engine, engine_version, engine_model (YADE's exact | native, else null),
  scene, scene_sha256, seed, status (ok | unstable |
  failed), stop (at_rest | duration | all_lost | unstable | failed | interrupted), at_rest, message,
  n_particles, dt, dt_crit, steps, simulated_time, wall_seconds,
  particle_steps_per_second, runout {front_x, front_x_p99, front_x_deposit}, lost, energy {t,
  kinetic, max_speed} (at each check), rest {kinetic_fraction, speed, window, window_steps, quiet_since,
  last_check, ended_by | held_by} (the at-rest rule, toolkit.physics.RestRule), differences [...];
  the reference adds threads and thread_choice {auto, candidates, steps_on, looks, last_looks} (dem/chooser.py) and,
  with run.sleep, sleep {speed, accel, steps, full_steps, of_steps, asleep_at_end} (dem/sleep.py);
* ``final.csv`` -- ``id,x,y,r,vx,vy,omega`` of the particles still in the domain, in input order;
* ``frames/frame_NNNNN.vtu`` + ``frames.pvd`` -- one frame per output interval, for ParaView.

Every file is written to a temporary name and renamed, so a killed run never leaves a file that
looks complete; ``frames.pvd`` is rewritten after each frame and lists only complete frames.
"""
from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .fileio import atomic_write_text
from .particles import Particles, read_csv, write_particles_vtu

STATUSES = ("ok", "unstable", "failed")


class FrameWriter:
    """Writes ``frames/frame_NNNNN.vtu`` and keeps ``frames.pvd`` listing the complete ones."""

    def __init__(self, out_dir):
        self.out = Path(out_dir)
        self.entries: list[tuple[float, str]] = []
        (self.out / "frames").mkdir(parents=True, exist_ok=True)

    def write(self, t: float, p, ids, extra: dict | None = None):
        name = f"frames/frame_{len(self.entries):05d}.vtu"
        write_particles_vtu(self.out / name, p, {"id": np.asarray(ids, dtype=np.int64), **(extra or {})})
        self.entries.append((float(t), name))
        self._write_pvd()

    def resume(self, entries: list[tuple[float, str]]):
        """Go on from the frames a resumed run had written (the later ones are written again)."""
        self.entries = list(entries)
        self._write_pvd()

    def _write_pvd(self):
        lines = ['<?xml version="1.0"?>',
                 '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
        lines += [f'    <DataSet timestep="{tt!r}" group="" part="0" file="{f}"/>' for tt, f in self.entries]
        lines += ["  </Collection>", "</VTKFile>", ""]
        atomic_write_text(self.out / "frames.pvd", "\n".join(lines))


def read_pvd(run_dir) -> list[tuple[float, Path]]:
    """(time, path) of every frame listed in ``frames.pvd``."""
    import re

    from . import fileio
    from .errors import RunoutError

    run_dir = Path(run_dir)
    pvd = run_dir / "frames.pvd"
    if not (pvd.exists() or pvd.is_symlink()):
        return []
    try:
        text = fileio.read_regular(pvd, fileio.LIMITS["json"]).decode("utf-8", errors="replace")
    except (OSError, ValueError) as exc:
        raise RunoutError(f"{pvd}: cannot be read as a frame list ({exc})") from None
    out, inside = [], run_dir.resolve()
    for m in re.finditer(r'timestep="([^"]+)"[^>]*file="([^"]+)"', text):
        rel = m.group(2)
        if rel.startswith("/") or ".." in Path(rel).parts or "\\" in rel:
            raise RunoutError(f"{pvd}: lists the frame {rel[:200]!r}, outside the run folder")
        try:
            t = float(m.group(1))
        except ValueError:
            raise RunoutError(f"{pvd}: a frame's timestep {m.group(1)[:40]!r} is not a number") from None
        try:            # its links followed too: a frame is the run's own file
            (run_dir / rel).resolve().relative_to(inside)
        except (ValueError, OSError, RuntimeError):
            raise RunoutError(f"{pvd}: lists the frame {rel[:200]!r}, which leads outside the run folder "
                              "(through a link)") from None
        out.append((t, run_dir / rel))
    return out


def read_frame(path):
    """Particles and ids of one VTU frame."""
    import meshio

    from .errors import RunoutError
    from .fileio import LIMITS, not_regular, too_large

    odd = not_regular(path) or too_large(path, LIMITS["frame"])
    if odd:
        raise RunoutError(f"{path}: not a readable particle frame (it {odd})")
    try:
        # meshio prints "VTU ASCII files are only meant for debugging" straight to stderr on reading our
        # ASCII frames: a library's remark about a file runout wrote, not the user's business
        with contextlib.redirect_stderr(io.StringIO()):
            m = meshio.read(str(path))
    except (ValueError, KeyError, IndexError) as exc:
        head = Path(path).read_bytes()[:4096]
        if b'NumberOfPoints="0"' in head:  # every grain had left the domain
            return Particles.at_rest([], [], []), np.zeros(0, dtype=int)
        raise RunoutError(f"{path}: not a readable particle frame ({exc})") from None
    pd = m.point_data
    v = pd["velocity"]
    p = Particles(m.points[:, 0].copy(), m.points[:, 1].copy(), pd["radius"].copy(), v[:, 0].copy(),
                  v[:, 1].copy(), pd["omega"].copy())
    ids = pd["id"].astype(int) if "id" in pd else np.arange(len(p))
    return p, ids


@dataclass
class Result:
    """A run of one scene in one engine, as read back from its folder."""
    path: Path
    info: dict
    final: "object"          # Particles
    ids: np.ndarray
    frames: list = field(default_factory=list)   # [(t, Path)]

    @property
    def engine(self) -> str:
        return self.info.get("engine", "?")

    @property
    def status(self) -> str:
        return self.info.get("status", "failed")

    def frame(self, k: int):
        return read_frame(self.frames[k][1])


def read(run_dir) -> Result:
    """Read a run folder written by any engine."""
    from .errors import RunoutError

    run_dir = Path(run_dir)
    rj = run_dir / "result.json"
    from . import fileio

    if not (rj.exists() or rj.is_symlink()):
        raise RunoutError(f"{run_dir}: no result.json (not a run folder, or the run did not finish)")
    try:
        info = json.loads(fileio.read_regular(rj, fileio.LIMITS["json"]))
    except (OSError, ValueError, RecursionError) as exc:   # JSONDecodeError is a ValueError
        raise RunoutError(f"{rj}: not a readable result ({exc})") from None
    if not isinstance(info, dict):
        raise RunoutError(f"{rj}: not a result (a JSON object with engine, status, ... expected)")
    problem = info_problem(info)
    if problem:
        raise RunoutError(f"{rj}: {problem}")
    fc = run_dir / "final.csv"
    odd = fileio.not_regular(fc) or fileio.too_large(fc, fileio.LIMITS["csv"])
    if odd:
        raise RunoutError(f"{fc}: not a readable particle file (it {odd})")
    if fc.is_file() and len(fc.read_bytes().splitlines()) > 1:  # a header alone: every particle was lost
        final = read_csv(fc)
        try:
            ids = np.loadtxt(fc, delimiter=",", skiprows=1, usecols=0, ndmin=1)
        except ValueError as exc:
            raise RunoutError(f"{fc}: its id column is not numbers ({exc})") from None
        if len(ids) != len(final) or not np.all(np.isfinite(ids)) or np.any(ids != np.round(ids)) or np.any(ids < 0):
            raise RunoutError(f"{fc}: its id column must hold one whole number >= 0 per particle")
        ids = ids.astype(int)
    else:
        final, ids = Particles.at_rest([], [], []), np.zeros(0, dtype=int)
    return Result(path=run_dir, info=info, final=final, ids=ids, frames=read_pvd(run_dir))


_TEXT = ("engine", "engine_version", "engine_model", "format", "scene", "scene_sha256", "status", "stop", "message")
_NUMBER = ("n_particles", "dt", "dt_crit", "steps", "simulated_time", "wall_seconds", "particle_steps_per_second",
           "lost")


def _number(v) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))


def info_problem(info: dict) -> str | None:
    """What is wrong with the fields of a result.json that runout reads (their types; the energy series of
    equal lengths), or None. A result folder may come from anyone: a wrong field is named here, not met as
    a traceback deep inside the comparison."""
    for k in _TEXT:
        if k in info and info[k] is not None and not isinstance(info[k], str):
            return f"'{k}' must be text, not {type(info[k]).__name__}"
    if "seed" in info and (isinstance(info["seed"], bool) or not isinstance(info["seed"], int)):
        return f"'seed' must be an integer, not {type(info['seed']).__name__}"
    for k in _NUMBER:
        if k in info and not _number(info[k]):
            return f"'{k}' must be a number, not {type(info[k]).__name__}"
    if "at_rest" in info and not isinstance(info["at_rest"], bool):
        return "'at_rest' must be true or false"
    for k in ("runout", "energy", "rest", "provenance"):
        if k in info and info[k] is not None and not isinstance(info[k], dict):
            return f"'{k}' must be a table"
    if isinstance(info.get("runout"), dict) and not all(_number(v) for v in info["runout"].values()):
        return "'runout' must hold numbers"
    energy = info.get("energy") or {}
    lengths = set()
    for k, v in energy.items():
        if not isinstance(v, list) or not all(_number(x) for x in v):
            return f"'energy.{k}' must be a list of numbers"
        lengths.add(len(v))
    if len(lengths) > 1:
        return f"the 'energy' series have different lengths ({', '.join(map(str, sorted(lengths)))})"
    diffs = info.get("differences", [])
    if not isinstance(diffs, list) or not all(isinstance(d, str) for d in diffs):
        return "'differences' must be a list of texts"
    return None


def base_info(scene, engine: str, engine_version: str, seed: int) -> dict:
    """The fields of result.json every engine fills the same way; ``provenance``: runout's version,
    the command and the machine (:func:`toolkit.provenance.here`); ``engine_model``: the model of an
    engine that has several (YADE's exact or native), set by the engine."""
    from .provenance import RESULT_FORMAT, here

    return {"format": RESULT_FORMAT, "provenance": here(),
            "engine": engine, "engine_version": engine_version, "engine_model": None, "scene": scene.name,
            "scene_sha256": scene.sha256, "seed": int(seed), "status": "failed", "stop": "failed",
            "at_rest": False, "message": "",
            "n_particles": 0, "dt": None, "dt_crit": None, "steps": 0, "simulated_time": 0.0,
            "wall_seconds": 0.0, "particle_steps_per_second": 0.0, "runout": {}, "lost": 0,
            "energy": {"t": [], "kinetic": []}, "differences": [],
            "scene_raw": scene.raw}  # the scene's keys, so a comparison can name the ones that differ
