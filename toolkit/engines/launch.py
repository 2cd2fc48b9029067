"""How an engine's program is found and launched (ASE's BaseProfile: command, MPI, version).

:class:`Program` finds an executable (an environment override, then PATH) and asks its version once;
:func:`mpi_command` puts a command under MPI. :func:`launch` runs the program in its own process
group, streams its lines to a log and a callback, stops it on a timeout, and never leaves it behind:
on SIGINT/SIGTERM/SIGHUP of runout the group is killed and the run recorded as interrupted, and a small
watchdog process kills the group if runout itself is killed (SIGKILL runs no handler; a parent-death
signal would only reach the direct child, not the ranks ``mpirun`` starts).
"""
from __future__ import annotations

import collections
import functools
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import EngineError


# ---------------------------------------------------------------------------------------------
# the program


class Program:
    """An engine's executable: ``$ENV`` (a path or a command name) if set, else the first of ``commands``
    on PATH; its version from ``version_args`` through ``parse_version`` (cached per executable)."""

    def __init__(self, label: str, env: str, commands: tuple[str, ...], install: str,
                 version_args: tuple[str, ...], parse_version):
        self.label, self.env, self.commands, self.install = label, env, commands, install
        self.version_args, self.parse_version = version_args, parse_version

    def path(self) -> str | None:
        override = os.environ.get(self.env)
        if override:
            if os.path.isfile(override) and os.access(override, os.X_OK):
                return override
            return shutil.which(override)
        for c in self.commands:
            found = shutil.which(c)
            if found:
                return found
        return None

    def unavailable(self) -> str | None:
        if self.path() is not None:
            return None
        override = os.environ.get(self.env)
        if override:
            return f"{self.env}={override} is not an executable"
        return f"no `{self.commands[0]}` on PATH ({self.install}, or set {self.env})"

    def version(self) -> str:
        exe = self.path()
        if exe is None:
            return f"{self.label} (not installed)"
        return _version(exe, self.version_args, self.parse_version, self.label)


@functools.lru_cache(maxsize=16)
def _version(exe, args, parse, label) -> str:
    try:
        out = subprocess.run([exe, *args], stdin=subprocess.DEVNULL, capture_output=True, text=True,
                             timeout=60, errors="replace")
    except (OSError, subprocess.SubprocessError) as exc:
        return f"{label} (version unknown: {exc})"
    return parse(out.stdout + "\n" + out.stderr) or f"{label} (version unknown)"


def mpi_command(core: list[str], np_: int, mpirun: str | None) -> list[str]:
    """``core`` under an MPI launcher: ``mpirun -np N`` (with --allow-run-as-root as root), or the
    user's template, in which ``{np}`` is the only field."""
    if np_ <= 1 and not mpirun:
        return core
    if mpirun:
        return shlex.split(mpirun.replace("{np}", str(int(np_)))) + core
    launcher = ["mpirun", "-np", str(int(np_))]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        launcher.append("--allow-run-as-root")
    return launcher + core


# ---------------------------------------------------------------------------------------------
# launching


class Interrupted(BaseException):
    """runout got SIGINT, SIGTERM or SIGHUP while an engine ran: the engine was stopped and its run
    recorded as interrupted; the command ends (it is not one engine's failure, it is the user's stop)."""


@dataclass
class Launched:
    argv: list[str]
    cwd: Path
    log: Path
    returncode: int | None = None
    timed_out: bool = False
    interrupted: str | None = None       # the signal's name
    wall: float = 0.0
    tail: collections.deque = field(default_factory=lambda: collections.deque(maxlen=40))

    @property
    def shown(self) -> str:
        return shlex.join(self.argv)

    def last_lines(self, n: int = 8) -> str:
        lines = [ln for ln in self.tail if ln.strip()]
        return "\n".join(lines[-n:])

    def failure(self, engine: str) -> str | None:
        """A named error for a run that did not end by itself with status 0, or None."""
        where = f"`{self.shown}` (in {self.cwd}); log: {self.log}"
        if self.interrupted:
            return f"{engine} was stopped: runout received {self.interrupted}; {where}"
        if self.timed_out:
            return f"{engine} ran past the timeout and was stopped: {where}"
        if self.returncode != 0:
            last = self.last_lines(1)
            return f"{engine} exited with code {self.returncode}: {where}" + (f"; last line: {last}" if last else "")
        return None


_WATCHDOG = (
    "import os, signal, sys, time\n"
    "pg = int(sys.argv[1])\n"
    "data = sys.stdin.buffer.read()\n"          # EOF: runout is gone (or done)
    "if b'done' not in data:\n"
    "    for s in (signal.SIGTERM, signal.SIGKILL):\n"
    "        try:\n"
    "            os.killpg(pg, s)\n"
    "        except OSError:\n"
    "            break\n"
    "        time.sleep(1.0)\n"
)


def _kill_group(pid: int, grace: float = 2.0):
    """SIGTERM the process group, then SIGKILL whatever is left after ``grace`` seconds."""
    try:
        os.killpg(pid, signal.SIGTERM)
    except OSError:
        return
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline:
        try:
            os.killpg(pid, 0)
        except OSError:
            return
        time.sleep(0.05)
    try:
        os.killpg(pid, signal.SIGKILL)
    except OSError:
        pass


class _Signals:
    """While an engine runs in the main thread, SIGTERM and SIGHUP raise :class:`Interrupted` there, so
    the launcher's cleanup kills the engine's process group."""

    def __enter__(self):
        self.saved = {}
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGTERM, signal.SIGHUP):
                self.saved[s] = signal.signal(s, self._raise)
        return self

    @staticmethod
    def _raise(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    def __exit__(self, *exc):
        for s, h in self.saved.items():
            signal.signal(s, h)
        return False


def launch(argv, cwd, log, *, timeout: float | None = None, on_line=None, env: dict | None = None,
           append: bool = False) -> Launched:
    """Run ``argv`` in ``cwd`` (stdin from /dev/null, stdout and stderr merged), in its own process group.

    Every line goes to ``log`` (after what it holds, with ``append``: a resumed run's) and to
    ``on_line(line)``. Past ``timeout`` seconds the group is stopped
    (TERM, then KILL). Returns a :class:`Launched`; raises :class:`EngineError` if it cannot start."""
    cwd, log = Path(cwd), Path(log)
    out = Launched(argv=list(argv), cwd=cwd, log=log)
    run_env = dict(os.environ if env is None else env)
    run_env.pop("DISPLAY", None)
    run_env.setdefault("PYTHONUNBUFFERED", "1")
    t0 = time.perf_counter()
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a" if append else "w", errors="replace") as fh, _Signals():
        try:
            proc = subprocess.Popen(out.argv, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, bufsize=1, errors="replace",
                                    start_new_session=True, env=run_env)
        except OSError as exc:
            raise EngineError(f"cannot start `{out.shown}` (in {cwd}): {exc.strerror or exc}") from None
        watchdog = subprocess.Popen([sys.executable, "-c", _WATCHDOG, str(proc.pid)], stdin=subprocess.PIPE,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    start_new_session=True, close_fds=True)
        timer = None
        if timeout is not None:
            def _timeout():
                out.timed_out = True
                _kill_group(proc.pid)
            timer = threading.Timer(float(timeout), _timeout)
            timer.daemon = True
            timer.start()
        try:
            assert proc.stdout is not None      # stdout=PIPE
            for line in proc.stdout:
                line = line.rstrip("\n")
                fh.write(line + "\n")
                out.tail.append(line)
                if on_line is not None:
                    on_line(line)
            out.returncode = proc.wait()
        except Interrupted as exc:
            out.interrupted = str(exc)
        except KeyboardInterrupt:
            out.interrupted = "SIGINT"
        finally:
            if timer is not None:
                timer.cancel()
            if proc.poll() is None:
                _kill_group(proc.pid)
                proc.wait()
            _done(watchdog)
    if out.returncode is None:
        out.returncode = proc.returncode
    out.wall = time.perf_counter() - t0
    return out


def _done(watchdog):
    try:
        watchdog.stdin.write(b"done")
        watchdog.stdin.close()
    except OSError:
        pass
    try:
        watchdog.wait(timeout=5)
    except subprocess.TimeoutExpired:
        watchdog.kill()
