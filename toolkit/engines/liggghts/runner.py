"""Run a LIGGGHTS case (serial or under an MPI launcher), follow its thermo output, read its dumps."""
from __future__ import annotations

import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

from ...errors import EngineError

THERMO = re.compile(r"^\s*(\d+)\s+(\d+)\s+(\S+)\s+(\S+)\s*$")
LOOP = re.compile(r"Loop time of (\S+) on (\d+) procs for (\d+) steps with (\d+) atoms")
ERROR = re.compile(r"^(ERROR.*)$", re.M)


def binary() -> str | None:
    """The liggghts executable: $RUNOUT_LIGGGHTS, else `liggghts` on PATH."""
    env = os.environ.get("RUNOUT_LIGGGHTS")
    if env:
        p = shutil.which(env) or (env if os.path.isfile(env) and os.access(env, os.X_OK) else None)
        return p
    return shutil.which("liggghts")


def command(exe: str, script: str, np_: int = 1, mpirun: str | None = None) -> list[str]:
    """argv: [launcher...] [stdbuf -oL] liggghts -in SCRIPT -log log.liggghts (line-buffered output)."""
    core = [exe, "-in", script, "-log", "log.liggghts"]
    if shutil.which("stdbuf"):
        core = ["stdbuf", "-oL", "-eL"] + core
    if np_ > 1 or mpirun:
        if mpirun:
            launcher = shlex.split(mpirun.format(np=np_))
        else:
            launcher = ["mpirun", "-np", str(np_)]
            if hasattr(os, "geteuid") and os.geteuid() == 0:
                launcher.append("--allow-run-as-root")
        return launcher + core
    return core


class Outcome:
    def __init__(self):
        self.lines: list[str] = []
        self.thermo: dict[int, tuple[int, float, float]] = {}   # step -> (atoms, ke, erot)
        self.loops: list[tuple[float, int, int, int]] = []      # (seconds, procs, steps, atoms)
        self.returncode: int | None = None
        self.timed_out = False
        self.wall = 0.0

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def errors(self) -> list[str]:
        return [ln.strip() for ln in self.lines if ln.lstrip().startswith("ERROR")]

    def marker(self, word) -> str | None:
        for ln in reversed(self.lines):
            if ln.startswith("runout: ") and word in ln:
                return ln[len("runout: "):].strip()
        return None


def launch(argv, cwd: Path, timeout=None, on_thermo=None) -> Outcome:
    """Run argv in cwd, stdin from /dev/null, stdout+stderr merged and read line by line."""
    out = Outcome()
    t0 = time.perf_counter()
    try:
        proc = subprocess.Popen(argv, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True,
                                errors="replace")
    except OSError as exc:
        raise EngineError(f"cannot start {argv[0]}: {exc}") from None
    deadline = None if timeout is None else t0 + float(timeout)
    import threading

    killer = None
    if deadline is not None:
        def _kill():
            out.timed_out = True
            try:
                os.killpg(proc.pid, signal.SIGTERM)
                time.sleep(2)
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        killer = threading.Timer(float(timeout), _kill)
        killer.daemon = True
        killer.start()
    try:
        for line in proc.stdout:
            line = line.rstrip("\n")
            out.lines.append(line)
            m = THERMO.match(line)
            if m:
                step, atoms = int(m.group(1)), int(m.group(2))
                ke, er = _float(m.group(3)), _float(m.group(4))
                out.thermo[step] = (atoms, ke, er)
                if on_thermo:
                    on_thermo(step, atoms, ke, er)
                continue
            m = LOOP.search(line)
            if m:
                out.loops.append((float(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4))))
        out.returncode = proc.wait()
    finally:
        if killer is not None:
            killer.cancel()
        if proc.poll() is None:
            with _suppress():
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    out.wall = time.perf_counter() - t0
    return out


class _suppress:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return exc[0] is not None and issubclass(exc[0], (ProcessLookupError, PermissionError))


def _float(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return math.nan


def read_dump(path: Path):
    """(timestep, columns dict) of one LAMMPS custom dump snapshot."""
    with open(path) as fh:
        head = [next(fh) for _ in range(9)]
        step = int(head[1])
        n = int(head[3])
        cols = head[8].split()[2:]
        data = np.loadtxt(fh, ndmin=2) if n > 0 else np.zeros((0, len(cols)))
    if data.shape[0] != n:
        raise EngineError(f"{path}: {data.shape[0]} rows, the header says {n} atoms (truncated dump)")
    return step, {c: data[:, k] if n else np.zeros(0) for k, c in enumerate(cols)}


def dumps(post: Path) -> list[tuple[int, Path]]:
    found = []
    for p in post.glob("frame.*.txt"):
        try:
            found.append((int(p.name.split(".")[1]), p))
        except (IndexError, ValueError):
            continue
    return sorted(found)
