"""Particle state and its files: the explicit CSV (``x,y,r[,vx,vy,omega]``) and VTK points."""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SceneError, _NOVALUE
from .fileio import atomic_open, atomic_path


@dataclass
class Particles:
    """Particle state (SI): centres x, y (m), radii r (m), velocities vx, vy (m/s), spin omega (rad/s)."""
    x: np.ndarray
    y: np.ndarray
    r: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    omega: np.ndarray

    def __len__(self):
        return len(self.x)

    @classmethod
    def at_rest(cls, x, y, r):
        x, y, r = (np.asarray(a, dtype=float).copy() for a in (x, y, r))
        z = np.zeros_like(x)
        return cls(x, y, r, z.copy(), z.copy(), z.copy())

    def copy(self) -> "Particles":
        return Particles(*(a.copy() for a in (self.x, self.y, self.r, self.vx, self.vy, self.omega)))


COLUMNS = ("x", "y", "r", "vx", "vy", "omega")


HEADER_NAME = r"[A-Za-z_][A-Za-z0-9_ ]{0,15}"   # what a column name can look like; anything else is not shown


def read_csv(path, label: str | None = None) -> Particles:
    """Read ``x,y,r[,vx,vy,omega]`` (header required; an ``id`` column is allowed and ignored).

    UTF-8, with or without a byte-order mark (spreadsheets write one). Errors name the file, the line
    and the column, and never repeat a whole line of the file: a file that is not a particle file
    (a scene may name any file) is refused at its first line without showing it."""
    import re

    from .fileio import LIMITS, not_regular, too_large

    path = Path(path)
    label = label or path.name
    name = path.name
    odd = not_regular(path) or too_large(path, LIMITS["csv"])
    if odd:
        raise SceneError(label, "packing.file", str(path), f"cannot read it: it {odd}")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise SceneError(label, "packing.file", str(path), f"cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise SceneError(name, f"byte {exc.start}", _NOVALUE, "not UTF-8 text: a particle file is a UTF-8 CSV") from None
    except csv.Error as exc:  # a field past csv's size limit, a NUL byte
        raise SceneError(name, "", _NOVALUE, f"not a CSV file of particles ({exc})") from None
    if not rows:
        raise SceneError(name, "header", None, "the file is empty: need a header x,y,r[,vx,vy,omega]")
    header = [h.strip() for h in rows[0]]
    for h in header:
        if not re.fullmatch(HEADER_NAME, h):
            raise SceneError(name, "line 1", _NOVALUE, "is not a header of columns: a particle file starts with one, "
                             "x,y,r[,vx,vy,omega] (an id column is allowed)")
        if h not in COLUMNS and h != "id":
            raise SceneError(name, "header", h, f"unknown column (allowed: id, {', '.join(COLUMNS)})")
    for h in header:
        if header.count(h) > 1:
            raise SceneError(name, "header", ",".join(header), f"column '{h}' appears {header.count(h)} times")
    for h in ("x", "y", "r"):
        if h not in header:
            raise SceneError(name, "header", ",".join(header), f"missing column '{h}'")
    fast = _parse_whole(header, rows[1:])
    if fast is not None:
        return fast
    # something is wrong in the body: find the first bad line and say what it is
    data = {h: [] for h in COLUMNS}
    for k, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise SceneError(name, f"line {k}", _NOVALUE, f"has {len(row)} fields, the header {len(header)}")
        for h, cell in zip(header, row):
            if h == "id":
                continue
            try:
                v = float(cell)
            except ValueError:
                shown = cell.strip() if len(cell.strip()) <= 24 else cell.strip()[:21] + "..."
                raise SceneError(name, f"line {k}, column {h}", shown, "not a number") from None
            if not np.isfinite(v):
                raise SceneError(name, f"line {k}, column {h}", cell, "must be finite")
            if h == "r" and v <= 0:
                raise SceneError(name, f"line {k}, column r", cell, "a radius must be > 0 (m)")
            data[h].append(v)
    n = len(data["x"])
    if n == 0:
        raise SceneError(name, "rows", 0, "no particles in the file")
    arr = {h: np.asarray(data[h], dtype=float) if data[h] else np.zeros(n) for h in COLUMNS}
    return Particles(**arr)


def _parse_whole(header, body) -> Particles | None:
    """The particles of a body without faults, converted in one go (numpy's string conversion is
    Python's float(), bit for bit, and 10x the per-cell loop: 0.8 s for 10^5 rows); None where any
    row or cell is wrong, for the per-cell loop to report."""
    body = [row for row in body if row and any(c.strip() for c in row)]
    if not body or any(len(row) != len(header) for row in body):
        return None
    try:
        a = np.array(body, dtype=float)
    except ValueError:  # a cell that is not a number (an id column too: ids are numbers where we write them)
        return None
    cols = {h: a[:, k] for k, h in enumerate(header) if h != "id"}
    if not np.isfinite(a).all() or not (cols["r"] > 0).all():
        return None
    n = len(body)
    return Particles(**{h: np.ascontiguousarray(cols[h]) if h in cols else np.zeros(n) for h in COLUMNS})


def count_rows(path) -> int:
    """Lines after the header (an upper bound of the particles), counted without parsing: the size of
    an explicit packing known before it is read."""
    from .fileio import not_regular

    odd = not_regular(path)
    if odd:
        raise SceneError(Path(path).name, "packing.file", str(path), f"cannot read it: it {odd}")
    n, last = 0, b"\n"
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            n += chunk.count(b"\n")
            last = chunk[-1:]
    return max(n + (last != b"\n") - 1, 0)


def csv_text(p: Particles, ids=None) -> str:
    """``id,x,y,r,vx,vy,omega`` with full float precision (repr: read back bit for bit)."""
    ids = np.arange(len(p)) if ids is None else ids
    lines = ["id,x,y,r,vx,vy,omega\n"]
    for row in zip(ids, p.x, p.y, p.r, p.vx, p.vy, p.omega):
        lines.append(f"{int(row[0])}," + ",".join(repr(float(v)) for v in row[1:]) + "\n")
    return "".join(lines)


def write_csv(path, p: Particles, ids=None):
    """:func:`csv_text`, written atomically."""
    with atomic_open(path, "w") as fh:
        fh.write(csv_text(p, ids))


def write_particles_vtu(path, p, extra: dict | None = None):
    """Particles as a VTK unstructured grid of vertices (z = 0) with point data."""
    import meshio

    n = len(p.x)
    pts = np.zeros((n, 3))
    pts[:, 0], pts[:, 1] = p.x, p.y
    data = {"radius": np.asarray(p.r, float),
            "velocity": np.stack([p.vx, p.vy, np.zeros(n)], axis=1),
            "omega": np.asarray(p.omega, float)}
    data.update({k: np.asarray(v) for k, v in (extra or {}).items()})
    mesh = meshio.Mesh(pts, [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))], point_data=data)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        # meshio's binary reader refuses a grid of zero points: a frame after every grain has left is ASCII.
        # Uncompressed: meshio's zlib took 0.27 s a frame of 10^5 grains against 0.015 s (files 1.4x the
        # size, ~123 B a grain, within budget.FRAME_DISK_BYTES), and frames are written inside the run
        meshio.write(tmp, mesh, file_format="vtu", binary=n > 0, compression=None)
