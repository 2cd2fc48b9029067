"""An external engine's own restart files, kept as runout's checkpoint (``runout run --resume``).

The engine writes its restart as it goes and prints a marker line once the files are whole; when runout
reads that line it seals them, with the values the marker carries, into ``OUT/checkpoint.npz``
(:mod:`toolkit.checkpoint`: MAC-ed under this user's key, of this scene, seed, initial packing, runout code
and engine version) together with the sha256 of every dump up to that step. The engine's files are then
removed: the checkpoint holds them. On ``--resume`` the checkpoint is verified before anything of the
folder changes; its files are put back, the dumps the interrupted run wrote after its step are removed (the
resumed run writes them again), and the engine is told to go on from it. No string from a restart, or from
the checkpoint, reaches a deck or a script: only numbers runout formats.

* LIGGGHTS and LAMMPS (:class:`DeckRestarts`) write ``post/restart.<step>`` by themselves (the deck's
  ``restart`` command) and, after the check of that step, print their run loop's values (``runout: restart
  at step ...``, :func:`toolkit.engines.lammps_family.restart_marker`), which go back as ``-var`` numbers.
  A resumed run is not bit for bit the run that was not stopped: they rebuild their neighbour lists on a
  restart step and at a run's setup, which reorders its force sums. It is the same physics, and the same
  deck with the same restarts gives the same run.
* YADE (:class:`YadeRestarts`): the runner pauses between two steps, saves the scene (``O.save``,
  ``out/restart.<step>.yade.gz``) and its own bookkeeping (``out/restart.<step>.json``: the rest rule's
  values, the frames and energy so far, the rolling springs of the exact model), and loads the scene back
  from that file before it goes on, as a resumed run does: so a resumed run is the run never stopped, bit
  for bit (``RUNOUT-RESTART step S frames F``).
"""
from __future__ import annotations

import contextlib
import re
import sys
from pathlib import Path

import numpy as np

from .. import checkpoint, workers
from ..fileio import read_regular
from ..runfolder import sha256_of_file
from . import lammps_family as lf

MAX_RESTART = 16 << 30       # bytes: larger than any restart this machine's runs write


def expected(engine: str, scene, seed: int, program: str, **more) -> dict:
    """What a checkpoint of ``engine``'s run of this scene and seed must say of itself (``more``: what
    else the engine's run depends on, e.g. YADE's model)."""
    return {"engine": engine, "scene_sha256": scene.sha256, "seed": int(seed), "code": checkpoint.code_hash(),
            "program": program, **more}


def keeper(cls, engine: str, program: str, scene, seed: int, out, dt: float, particles=None, **more) -> "Restarts":
    """The ``cls`` keeper of ``engine``'s run of this scene and seed in the run folder ``out`` (its case in
    OUT/case, its checkpoint OUT/checkpoint.npz); ``particles``: the run's initial grains, where known;
    ``more``: what else the identity holds (see :func:`expected`)."""
    out = Path(out)
    return cls(out / checkpoint.NAME, out / "case", expected(engine, scene, seed, program, **more), dt,
               None if particles is None else checkpoint.initial_sha256(particles))


class Restarts:
    """Seals an engine's restarts as they come (:meth:`seen`), and puts one back (:meth:`put_back`).
    What each engine has of its own: :meth:`marker` (the values of its marker line), :meth:`files` (the
    files of one restart, by checkpoint member), :meth:`dump_files` (its dumps up to a restart),
    :meth:`record` (what else the checkpoint keeps), and what :meth:`put_back` hands it."""

    ARRAYS: tuple[str, ...] = ("restart",)      # the checkpoint's members: one per file of a restart
    OUTPUTS: tuple[str, ...] = ()                # what a finished run writes, removed on resume
    # outputs of the run so far that its next check overwrites: kept with a restart as they were at its step
    # (an empty member: there was none) and put back with it, so a resumed run reads what it would have read
    KEPT: dict[str, str] = {}                    # checkpoint member -> the file in the case

    def __init__(self, path: Path, case: Path, identity: dict, dt: float, initial: str | None = None):
        self.path = Path(path)
        self.case = Path(case)
        # what the checkpoint must say of itself; ``initial``: the initial grains' sha256, where known
        self.identity = identity if initial is None else {**identity, "initial_sha256": initial}
        self.dt = dt
        self.at_step: int | None = None       # the step of the checkpoint on disk now
        self.failed: str | None = None
        self.before: dict = {"wall_seconds": 0.0, "resumed": []}     # the segments before this process
        self._hashes: dict = {}              # dump name -> (size, mtime_ns, sha256), hashed once

    # ---- what each engine has of its own
    def marker(self, text: str) -> dict | None:
        """The values (a ``step`` among them) of a restart's marker line, or None."""
        raise NotImplementedError

    def files(self, step: int) -> dict[str, Path]:
        """{checkpoint member: file} of the restart at ``step`` as the engine writes it."""
        raise NotImplementedError

    def all_restart_files(self) -> list[Path]:
        """Every restart file the engine wrote in the case (this run's)."""
        raise NotImplementedError

    def dump_files(self, values: dict) -> tuple[list[Path], list[Path]]:
        """(the case's dumps up to the restart of ``values``, the ones after it)."""
        raise NotImplementedError

    def record(self, values: dict, **context) -> dict:
        """What else the checkpoint keeps of the run so far (JSON)."""
        return {}

    def kept_as_of(self, member: str, data: bytes, step: int) -> bool:
        """Whether ``data``, the KEPT file ``member`` as read after the restart of ``step``, is whole and of
        that step or before (the engine goes on while runout reads it)."""
        return False

    def resume_args(self, meta: dict, state: dict) -> list[str]:
        """The engine's arguments to go on from the restart put back (``state``: the run's, filled in)."""
        raise NotImplementedError

    # ---- shared
    def seen(self, text: str, wall: float, **context):
        """A marker line: a restart's seal if it is one."""
        values = self.marker(text)
        if values is None:
            return
        step = values["step"]
        try:
            data = {name: np.frombuffer(read_regular(f, MAX_RESTART), dtype=np.uint8)
                    for name, f in self.files(step).items()}
            data.update({name: np.frombuffer(self._kept(name, step), dtype=np.uint8) for name in self.KEPT})
            meta = {"format": checkpoint.FORMAT, **self.identity, **values, "t": step * self.dt,
                    **self.record(values, **context), "dumps": self.dumps(values),
                    "wall_seconds": self.before["wall_seconds"] + wall, "resumed": self.before["resumed"]}
            with workers.holding():         # a worker whose parent has gone finishes this first
                checkpoint.write(self.path, data, meta)
        except (OSError, ValueError) as exc:
            if self.failed is None:
                print(f"note: {self.path}: the restart at step {step} could not be kept "
                      f"({getattr(exc, 'strerror', None) or exc}); the run goes on", file=sys.stderr, flush=True)
            self.failed = str(exc)
            return
        self.failed = None
        self.at_step = step
        for f in self.all_restart_files():
            if 0 <= _step(f.name) <= step:      # kept in the checkpoint now (not a temporary being written)
                with contextlib.suppress(OSError):
                    f.unlink()

    def _kept(self, member: str, step: int) -> bytes:
        try:
            data = read_regular(self.case / self.KEPT[member], MAX_RESTART)
        except (OSError, ValueError):
            return b""
        return data if self.kept_as_of(member, data, step) else b""

    def dumps(self, values: dict) -> dict:
        """{name: sha256} of the case's dumps up to the restart (frames, exit records): the resumed run
        reads them back as its own, so they are sealed with the restart."""
        out = {}
        for f in self.dump_files(values)[0]:
            st = f.lstat()
            known = self._hashes.get(f.name)
            if known is None or known[:2] != (st.st_size, st.st_mtime_ns):
                known = (st.st_size, st.st_mtime_ns, sha256_of_file(f))
                self._hashes[f.name] = known
            out[f.name] = known[2]
        return out

    def read(self) -> tuple[dict, dict]:
        """The checkpoint's record and files, refused by name unless this run wrote it and the case's
        dumps up to its step are the ones it sealed."""
        arrays, meta = checkpoint.read(self.path, self.identity, self.ARRAYS)
        step = int(meta["step"])
        now = {f.name: None if f.is_symlink() or not f.is_file() else sha256_of_file(f)
               for f in self.dump_files(meta)[0]}
        sealed = meta["dumps"]
        if now != sealed:
            gone = sorted(set(sealed) - set(now))
            other = sorted(k for k in now if k in sealed and now[k] != sealed[k])
            extra = sorted(set(now) - set(sealed))
            what = "; ".join(f"{words}: {', '.join(names[:3])}{' ...' if len(names) > 3 else ''}"
                             for words, names in (("missing", gone), ("changed", other), ("not the run's", extra))
                             if names)
            raise checkpoint.CheckpointError(f"{self.path}: the case's dumps up to step {step} are not those the run "
                                             f"wrote ({what}); run without --resume to start over")
        return meta, arrays

    def put_back(self, meta: dict, arrays: dict, state: dict) -> list[str]:
        """Put the checkpoint's restart back into the case; remove what the interrupted run wrote after
        it. Returns the engine's arguments to go on from it."""
        from ..fileio import atomic_path

        step = int(meta["step"])
        for f in self.dump_files(meta)[1] + self.all_restart_files():
            with contextlib.suppress(OSError):
                f.unlink()
        for name in self.OUTPUTS:
            with contextlib.suppress(FileNotFoundError):
                (self.case / name).unlink()
        puts = {**self.files(step), **{name: self.case / rel for name, rel in self.KEPT.items()}}
        for name, f in puts.items():
            data = arrays[name].tobytes()
            if name in self.KEPT and not data:
                with contextlib.suppress(FileNotFoundError):
                    f.unlink()
                continue
            with atomic_path(f) as tmp:
                Path(tmp).write_bytes(data)
        self.before = {"wall_seconds": float(meta["wall_seconds"]),
                       "resumed": list(meta["resumed"]) + [{"step": step, "t": step * self.dt}]}
        self.at_step = step
        return self.resume_args(meta, state)

    def discard(self):
        """A finished run needs no checkpoint, nor restart files: removed (they are this run's)."""
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        for f in self.all_restart_files():
            with contextlib.suppress(OSError):
                f.unlink()


class DeckRestarts(Restarts):
    """LIGGGHTS' and LAMMPS' ``post/restart.<step>`` and their deck's loop values."""

    # what came after the step goes (the exit records of its own check stay: the resumed deck removes
    # those grains, which its restart still holds, without recording them again)
    OUTPUTS = ("post/final.txt", "post/fast.txt")
    # LIGGGHTS' fast grains at a check, followed to name the wall a grain that vanished within the next
    # chunk went through (liggghts/exits.py): the ones of the restart's check, or of an earlier one
    KEPT = {"fast": "post/fast.txt"}
    ARRAYS = ("restart", *KEPT)

    def kept_as_of(self, member, data, step):
        # a dump custom snapshot: "ITEM: TIMESTEP", its step, "ITEM: NUMBER OF ATOMS", n, 4 lines of box,
        # the columns' line, then n rows. A later check may have rewritten it, or be rewriting it, by the
        # time runout reads it (LIGGGHTS goes on after its marker): then none is kept, and a resumed run
        # has none until its first check, as before fast.txt was kept
        lines = data.decode("ascii", "replace").split("\n")
        try:
            whole = lines[0] == "ITEM: TIMESTEP" and data.endswith(b"\n") and len(lines) == 9 + int(lines[3]) + 1
            return whole and 0 <= int(lines[1]) <= step
        except (IndexError, ValueError):
            return False

    def marker(self, text):
        return lf.restart_marker(text)

    def files(self, step):
        return {"restart": self.case / "post" / f"restart.{step}"}

    def all_restart_files(self):
        return [f for _, f in restart_files(self.case / "post")]

    def dump_files(self, values):
        step = int(values["step"])
        every = dump_files(self.case / "post")
        return [f for f in every if _step(f.name) <= step], [f for f in every if _step(f.name) > step]

    def record(self, values, thermo=None, **context):
        return {"thermo": thermo_record(thermo, values["step"])}

    def resume_args(self, meta, state):
        state["thermo"] = thermo_from(meta["thermo"])
        return lf.resume_args(meta)


# YADE's runners: after the restart of step S is whole, "RUNOUT-RESTART step S frames F" (F: the frames written
# up to S, frame_00000.txt .. frame_<F-1>.txt, each with its contacts_*.txt)
YADE_MARK = "RUNOUT-RESTART"
_YADE_RESTART = re.compile(r"RUNOUT-RESTART step (\d{1,12}) frames (\d{1,9})")
YADE_FILES = {"restart": "restart.{step}.yade.gz", "state": "restart.{step}.json"}


def yade_marker(text: str) -> dict | None:
    """The step and frame count of a YADE runner's restart line, or None: two whole numbers only."""
    m = _YADE_RESTART.fullmatch(text.strip())
    if m is None:
        return None
    step, frames = int(m.group(1)), int(m.group(2))
    return {"step": step, "frames": frames} if step > 0 else None


class YadeRestarts(Restarts):
    """A YADE runner's ``out/restart.<step>.yade.gz`` (O.save) and ``out/restart.<step>.json`` (its own
    bookkeeping), resumed by the runner's ``--resume``."""

    ARRAYS = ("restart", "state")
    OUTPUTS = ("out/energy.txt", "out/summary.json", "out/yade_energy.txt")

    def marker(self, text):
        return yade_marker(text)

    def files(self, step):
        return {name: self.case / "out" / pattern.format(step=step) for name, pattern in YADE_FILES.items()}

    def all_restart_files(self):
        # with the temporary names the runner writes them under (O.save's and its bookkeeping's), which a
        # run killed as it saved leaves behind
        out = self.case / "out"
        return sorted(f for f in out.glob("*restart.*")
                      if re.fullmatch(r"restart\.\d+\.(yade\.gz|json)|\.part\.restart\.\d+\.yade\.gz|\.restart\.\d+\.json\.part",
                                      f.name))

    def dump_files(self, values):
        frames = int(values["frames"])
        before, after = [], []
        for f in sorted((self.case / "out").glob("*_*.txt")):
            m = re.fullmatch(r"(frame|contacts)_(\d+)\.txt", f.name)
            if m:
                (before if int(m.group(2)) < frames else after).append(f)
        return before, after

    def resume_args(self, meta, state):
        return ["--resume"]


DUMPS = ("frame.*", "frame_*", "exit.*.txt", "crossed.*.txt")     # post/ files named by their step


def _step(name: str) -> int:
    """The step in a dump's or restart's name (post/frame.S.txt, restart.S, restart.S.yade.gz), -1: none."""
    m = re.fullmatch(r"restart\.(\d+)(\.yade\.gz|\.json)?", name) or re.search(r"(\d+)\.\w+$", name)
    return int(m.group(1)) if m else -1


def dump_files(post: Path) -> list[Path]:
    return sorted({f for pattern in DUMPS for f in post.glob(pattern) if _step(f.name) >= 0})


def restart_files(post: Path) -> list[tuple[int, Path]]:
    out = []
    for f in post.glob("restart.*"):
        m = re.fullmatch(r"restart\.(\d+)", f.name)
        if m:
            out.append((int(m.group(1)), f))
    return sorted(out)


def thermo_record(thermo: "lf.Thermo", upto: int) -> dict:
    """The rows, loop timings and markers of ``thermo`` up to step ``upto``, as JSON."""
    return {"rows": [[s, thermo.atoms[s], *thermo.rows[s]] for s in thermo.steps() if s <= upto],
            "loops": [list(lp) for lp in thermo.loops], "markers": list(thermo.markers)}


def thermo_from(record: dict) -> "lf.Thermo":
    th = lf.Thermo()
    for row in record["rows"]:
        s = int(row[0])
        th.atoms[s] = int(row[1])
        th.rows[s] = tuple(float(v) for v in row[2:])
    th.loops = [tuple(lp) for lp in record["loops"]]
    th.markers = [str(m) for m in record["markers"]]
    return th
