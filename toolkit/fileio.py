"""Files written atomically: a temporary name beside the target, renamed only when complete.

Inside an open :class:`toolkit.runfolder.RunFolder` every file written here is recorded in the folder's
manifest, and a file runout did not write is never replaced.

A killed run therefore never leaves a file that looks complete. JSON goes through :func:`write_json`,
which turns numpy values into plain ones and non-finite floats into null."""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from . import runfolder
# reading back, where the writers are (toolkit.readback: a file anyone may have put there)
from .readback import LIMITS, MB, not_regular, read_regular, too_large  # noqa: F401


def folder_name(text: str, limit: int = 200) -> str:
    """``text`` as one folder or file name: every character outside [A-Za-z0-9._=,+-] becomes '_', cut
    to ``limit`` characters (sweep points, calibration candidates and validation runs are named so)."""
    import re

    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)[:limit]


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None, claim: bool = True):
    """A temporary file name beside ``path`` for writers that want a name (meshio, matplotlib);
    renamed onto ``path`` only if the block succeeds. ``claim=False``: a file of no run folder even
    where one is open around it (the settled-packing cache, which outlives every run)."""
    path = Path(path)
    if claim:
        _claim(path)      # before anything is created: a refused target leaves no trace
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.",
                               suffix=f".part{path.suffix}" if suffix is None else suffix)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600: give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(path, mode="w", claim: bool = True):
    """Open a temporary file beside ``path``; rename it onto ``path`` only if the block succeeds
    (``claim``: see :func:`atomic_path`)."""
    with atomic_path(path, suffix=".part", claim=claim) as tmp, open(tmp, mode) as fh:
        yield fh


def _claim(path):
    """Inside an open run folder, refuse to replace a file runout did not write, and record this one."""
    folder = runfolder.active_for(path)
    if folder is not None:
        folder.before_write(path)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path, text: str):
    with atomic_open(path, "w") as fh:
        fh.write(text)


def atomic_write_bytes(path, data: bytes):
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def write_json(path, data: dict):
    atomic_write_text(path, json.dumps(_plain(data), indent=2) + "\n")


def _plain(obj):
    """JSON-safe copy: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj
