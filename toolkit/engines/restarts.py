"""An external engine's own restart files, kept as runout's checkpoint (``runout run --resume``).

LIGGGHTS and LAMMPS write ``post/restart.<step>`` by themselves (its deck's ``restart`` command) and, after the
check of that step, prints its run loop's values (``runout: restart at step ...``,
:func:`toolkit.engines.lammps_family.restart_marker`). When runout reads that line it seals the two
together into ``OUT/checkpoint.npz`` (:mod:`toolkit.checkpoint`: MAC-ed under this user's key, of this
scene, seed and runout code): the restart file's bytes, the loop's values and the thermo rows so far.
The restart file itself is then removed: the checkpoint holds it.

On ``--resume`` the checkpoint is verified before anything of the folder changes; its restart is put
back as ``post/restart.<step>``, the dumps the interrupted run wrote after that step are removed (the
resumed run writes them again), and the deck gets the loop's values as ``-var`` numbers. A restart
file is the engine's binary data; no string from it, or from the checkpoint, reaches the deck.

A resumed run is not bit for bit the run that was not stopped: LIGGGHTS and LAMMPS rebuild their
neighbour lists on a restart step and at a run's setup, which reorders its force sums. It is the same
physics, and the same deck with the same restarts gives the same run.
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


def expected(engine: str, scene, seed: int, program: str) -> dict:
    """What a checkpoint of ``engine``'s run of this scene and seed must say of itself."""
    return {"engine": engine, "scene_sha256": scene.sha256, "seed": int(seed), "code": checkpoint.code_hash(),
            "program": program}


class Restarts:
    """Seals the engine's restarts as they come (:meth:`seen`), and puts one back (:meth:`put_back`)."""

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

    def seen(self, text: str, thermo: "lf.Thermo", wall: float):
        """A marker line (without "runout: "): a restart's seal it is one."""
        values = lf.restart_marker(text)
        if values is None:
            return
        step = values["step"]
        file = self.case / "post" / f"restart.{step}"
        try:
            data = np.frombuffer(read_regular(file, MAX_RESTART), dtype=np.uint8)
            meta = {"format": checkpoint.FORMAT, **self.identity, **values, "t": step * self.dt,
                    "thermo": thermo_record(thermo, step), "dumps": self.dumps(step),
                    "wall_seconds": self.before["wall_seconds"] + wall, "resumed": self.before["resumed"]}
            with workers.holding():         # a worker whose parent has gone finishes this first
                checkpoint.write(self.path, {"restart": data}, meta)
        except (OSError, ValueError) as exc:
            if self.failed is None:
                print(f"note: {self.path}: the restart at step {step} could not be kept "
                      f"({getattr(exc, 'strerror', None) or exc}); the run goes on", file=sys.stderr, flush=True)
            self.failed = str(exc)
            return
        self.failed = None
        self.at_step = step
        for s, old in restart_files(self.case / "post"):
            if s <= step:           # kept in the checkpoint now
                with contextlib.suppress(OSError):
                    old.unlink()

    def dumps(self, upto: int) -> dict:
        """{name: sha256} of the case's dumps of the steps up to ``upto`` (frames, exit records): the
        resumed run reads them back as its own, so they are sealed with the restart."""
        out = {}
        for f in dump_files(self.case / "post"):
            if _step(f.name) > upto:
                continue
            st = f.lstat()
            known = self._hashes.get(f.name)
            if known is None or known[:2] != (st.st_size, st.st_mtime_ns):
                known = (st.st_size, st.st_mtime_ns, sha256_of_file(f))
                self._hashes[f.name] = known
            out[f.name] = known[2]
        return out

    def read(self) -> tuple[dict, np.ndarray]:
        """The checkpoint's record and restart, refused by name unless this run wrote it and the case's
        dumps up to its step are the ones it sealed."""
        arrays, meta = checkpoint.read(self.path, self.identity, ("restart",))
        step = int(meta["step"])
        now = {}
        for f in dump_files(self.case / "post"):
            if _step(f.name) <= step:
                now[f.name] = None if f.is_symlink() or not f.is_file() else sha256_of_file(f)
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
        return meta, arrays["restart"]

    def put_back(self, meta: dict, data: np.ndarray, state: dict) -> list[str]:
        """Put the checkpoint's restart back into the case and the thermo rows into ``state``; remove
        what the interrupted run wrote after it. Returns the deck's ``-var`` switches."""
        step = int(meta["step"])
        post = self.case / "post"
        # what came after the step (the exit records of its own check stay: the resumed deck removes those
        # grains, which its restart still holds, without recording them again)
        for f in dump_files(post):
            if _step(f.name) > step:
                with contextlib.suppress(OSError):
                    f.unlink()
        for _, f in restart_files(post):
            with contextlib.suppress(OSError):
                f.unlink()
        for name in ("final.txt", "fast.txt"):
            with contextlib.suppress(FileNotFoundError):
                (post / name).unlink()
        from ..fileio import atomic_path

        with atomic_path(post / f"restart.{step}") as tmp:
            Path(tmp).write_bytes(data.tobytes())
        state["thermo"] = thermo_from(meta["thermo"])
        self.before = {"wall_seconds": float(meta["wall_seconds"]),
                       "resumed": list(meta["resumed"]) + [{"step": step, "t": step * self.dt}]}
        self.at_step = step
        return lf.resume_args(meta)

    def discard(self):
        """A finished run needs no checkpoint, nor restart files: removed (they are this run's)."""
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        for _, f in restart_files(self.case / "post"):
            with contextlib.suppress(OSError):
                f.unlink()


DUMPS = ("frame.*", "frame_*", "exit.*.txt", "crossed.*.txt")     # post/ files named by their step


def _step(name: str) -> int:
    m = re.search(r"(\d+)\.\w+$", name)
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
