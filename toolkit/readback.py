"""Reading back a file anyone may have put there: regular files only (a FIFO or a device would block the
read for ever), opened without blocking, bounded by the kind's limit (bytes).

No import of the rest of the package, so that every module -- the run folder's lock reader among them --
can use it; :mod:`toolkit.fileio` re-exports it beside its writers.
"""
from __future__ import annotations

import os
import stat

MB = 1 << 20
LIMITS = {"scene": 16 * MB, "json": 256 * MB, "frame": 4096 * MB, "csv": 4096 * MB, "log": 4096 * MB}


def not_regular(path) -> str | None:
    """Why ``path`` cannot be read as a file runout reads back (a FIFO or a device would block the read
    for ever; a folder is not a file), or None (a regular file, or nothing there: the caller says so)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode):
        return None
    kind = ("a folder" if stat.S_ISDIR(mode) else "a FIFO (named pipe)" if stat.S_ISFIFO(mode)
            else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode)
            else "not a regular file")
    return f"is {kind}, not a regular file"


def too_large(path, limit: int) -> str | None:
    """Why ``path`` is more than a reader takes (``limit`` bytes), or None (within it, or nothing there)
    -- for a file read by a library that opens it by name (meshio, csv); :func:`read_regular` bounds its own."""
    try:
        size = os.stat(path).st_size
    except OSError:
        return None
    return f"is {size} bytes, more than the {limit} runout reads of such a file" if size > limit else None


def read_regular(path, limit: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them. Raises OSError as open() does
    (a missing file), and ValueError saying what is wrong for anything that is not a regular file or is
    larger than ``limit`` -- opened without blocking, so a FIFO cannot hang the reader."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(not_regular(path) or "not a regular file")
        if st.st_size > limit:
            raise ValueError(f"is {st.st_size} bytes, more than the {limit} runout reads of such a file")
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(1 << 24, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise ValueError(f"grew past the {limit} bytes runout reads of such a file")
        return b"".join(chunks)
    finally:
        os.close(fd)
