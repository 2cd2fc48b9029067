"""Worker processes that die with the runout that started them.

Every pool of runout (sweeps, multi-packing runs, calibrations, settling) is made here: from a fork
server (this process may have started OpenMP's threads, and GNU OpenMP does not survive a fork), and
each worker watches the runout that started it. A worker whose runout is gone (SIGKILL, a crashed node
daemon, a closed terminal) is sent SIGTERM at once, stopping its run the way a user's Ctrl-C does (its
engine's watchdog stops the engine), and exits 2 s later whatever it was doing (later only to finish
a checkpoint it is writing), so it never takes a new run from the pool's queue; nor does a worker
whose run a signal stopped. On Linux the kernel also sends SIGTERM when the worker's own parent (the
fork server) dies (PR_SET_PDEATHSIG).
"""
from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

WATCH_PERIOD = 0.25   # s between two looks at the parent
GRACE = 2.0           # s a worker has to record its interrupted run before it exits
HOLD_MAX = 600.0      # s more it may take to finish writing a checkpoint it has begun


_PARENT: dict = {"pid": None, "gone": False, "holding": 0}


def pool(max_workers: int, initializer=None, initargs=()):
    """A ProcessPoolExecutor of ``max_workers`` fork-server workers that die with this process;
    ``initializer(*initargs)`` runs in each worker after the watch is set up. Every task it is given
    first checks that this process still runs."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    class Pool(ProcessPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):     # map() submits through here too
            return super().submit(_guarded, fn, *args, **kwargs)

    return Pool(max_workers=max_workers, mp_context=multiprocessing.get_context("forkserver"),
                initializer=_init, initargs=(os.getpid(), initializer, tuple(initargs)))


def _init(parent: int, initializer, initargs):
    die_with(parent)
    if initializer is not None:
        initializer(*initargs)


def _guarded(fn, *args, **kwargs):
    """A task in a worker: never started once the runout that queued it is gone."""
    if _PARENT["gone"] or (_PARENT["pid"] is not None and not alive(_PARENT["pid"])):
        _PARENT["gone"] = True
        os._exit(1)
    try:
        return fn(*args, **kwargs)
    except BaseException as exc:
        if not isinstance(exc, Exception):
            # stopped by a signal (SIGTERM, SIGINT): the pool's queue may hold further tasks, and a worker
            # told to stop must not start them
            _PARENT["gone"] = True
        raise


def die_with(parent: int):
    """In a worker: end this process when process ``parent`` ends (see the module docstring)."""
    _PARENT["pid"] = parent
    _pdeathsig(signal.SIGTERM)
    threading.Thread(target=_watch, args=(parent,), name="runout-parent-watch", daemon=True).start()


def _watch(parent: int):
    while alive(parent):
        time.sleep(WATCH_PERIOD)
    _PARENT["gone"] = True
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(GRACE)
    t0 = time.monotonic()
    while _PARENT.get("holding", 0) > 0 and time.monotonic() - t0 < HOLD_MAX:
        time.sleep(WATCH_PERIOD)     # a checkpoint being written is finished first (toolkit.checkpoint)
    os._exit(1)


@contextlib.contextmanager
def holding():
    """While a worker writes what its run continues from (a checkpoint), its exit after its parent has gone
    waits for it (at most HOLD_MAX s beyond GRACE)."""
    _PARENT["holding"] = _PARENT.get("holding", 0) + 1
    try:
        yield
    finally:
        _PARENT["holding"] -= 1


def alive(pid: object) -> bool:
    """Whether process ``pid`` runs on this machine (a zombie counts as gone: its runout has ended; a pid
    that no process can have, as a forged lock may hold, is not running)."""
    if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
    except OSError:
        return True


def _pdeathsig(sig: int):
    """Ask Linux for ``sig`` when this process's parent dies; nothing elsewhere."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(sig), 0, 0, 0)    # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
