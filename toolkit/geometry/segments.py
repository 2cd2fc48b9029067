"""Wall geometry as straight segments: the slope curves cut into chords plus the straight walls.

Structure of arrays, the form the DEM kernels and the engine writers read. Segment end points are
shared *vertices* (merged where curves or walls meet), so a kernel can give a particle exactly one
contact per wall feature: a face (segment interior) or a vertex (joint or free end).
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field

import numpy as np

from .roughness import Base, build_base
from .spline import ParametricSpline, chord_error, cut_by_tolerance, cut_uniform, overshoot


@dataclass
class CurveInfo:
    id: str
    kind: str           # spline | pchip | polyline | wall
    segments: int
    chord_error: float  # m, largest curve-chord distance (0 for polylines and walls)
    length: float       # m, total chord length
    overshoot: float = 0.0          # m, farthest the cut curve leaves its control points' band (spline.overshoot)
    overshoot_at: tuple | None = None  # (x, y) m, the vertex where it does
    overshoot_span: int = -1        # between control points k and k+1 (-1: none)


@dataclass
class Geometry:
    """Segments (m) of every slope curve and wall.

    seg (S, 4): x0, y0, x1, y1 per segment; seg_vert (S, 2): vertex index of each end;
    seg_friction (S,): Coulomb coefficient; seg_owner (S,): index into ``owners``;
    vert (V, 2): vertex coordinates; vert_friction (V,): mean of the adjacent segments';
    base: the fixed grains of the rough curves (toolkit.geometry.roughness).
    """
    seg: np.ndarray
    seg_vert: np.ndarray
    seg_friction: np.ndarray
    seg_owner: np.ndarray
    vert: np.ndarray
    vert_friction: np.ndarray
    owners: list                       # ids, in order: slope curves, then walls
    info: list = field(default_factory=list)
    base: Base = field(default_factory=Base)

    @property
    def n_segments(self) -> int:
        return len(self.seg)

    def segments_of(self, owner_id: str) -> np.ndarray:
        """Indices of the segments that belong to the curve or wall ``owner_id``."""
        return np.flatnonzero(self.seg_owner == self.owners.index(owner_id))

    def polyline(self, owner_id: str) -> np.ndarray:
        """Vertices (n+1, 2) of one curve or wall, in order."""
        s = self.seg[self.segments_of(owner_id)]
        return np.vstack([s[:, :2], s[-1:, 2:]])

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["segment", "owner", "x0", "y0", "x1", "y1", "friction"])
        for k, (s, o, f) in enumerate(zip(self.seg, self.seg_owner, self.seg_friction)):
            w.writerow([k, self.owners[o], *(repr(float(v)) for v in s), repr(float(f))])
        return buf.getvalue()


def build(scene) -> Geometry:
    """Cut every curve of the scene into segments and merge their shared end points."""
    chains, owners, info, frictions = [], [], [], []
    for c in scene.slope:
        over = (0.0, None, -1)
        if c.kind == "polyline":
            verts, err = np.asarray(c.points, dtype=float), 0.0
        else:
            sp = ParametricSpline(c.points, kind=c.kind)
            ts = cut_by_tolerance(sp, c.tolerance) if c.tolerance is not None else cut_uniform(sp, c.segments)
            verts, err = sp(ts), chord_error(sp, ts)
            verts[0], verts[-1] = c.points[0], c.points[-1]  # exact end points: curves meet exactly
            over = overshoot(sp, ts)
        chains.append(verts)
        owners.append(c.id)
        frictions.append(scene.material.wall_friction if c.friction is None else c.friction)
        info.append(CurveInfo(c.id, c.kind, len(verts) - 1, err, float(np.hypot(*np.diff(verts, axis=0).T).sum()),
                              *over))
    for w in scene.walls:
        verts = np.asarray(w.points, dtype=float)
        chains.append(verts)
        owners.append(w.id)
        frictions.append(scene.material.wall_friction if w.friction is None else w.friction)
        info.append(CurveInfo(w.id, "wall", 1, 0.0, float(np.hypot(*np.diff(verts, axis=0).T).sum())))

    # a scene with no curve or wall has no segments: the same arrays with zero rows
    seg = np.concatenate([np.zeros((0, 4))] + [np.hstack([v[:-1], v[1:]]) for v in chains])
    seg_owner = np.concatenate([np.zeros(0, np.int32)]
                               + [np.full(len(v) - 1, k, dtype=np.int32) for k, v in enumerate(chains)])
    seg_friction = np.concatenate([np.zeros(0)] + [np.full(len(v) - 1, f) for v, f in zip(chains, frictions)])

    # merge end points that coincide (to round-off of the scene's size) into one vertex
    ends = seg.reshape(-1, 2)
    scale = max(1.0, float(np.abs(ends).max(initial=0.0)))
    key = np.round(ends / (1e-9 * scale)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    vert = ends[first]
    seg_vert = inverse.reshape(-1, 2).astype(np.int32)
    vert_friction = np.zeros(len(vert))
    count = np.zeros(len(vert))
    np.add.at(vert_friction, seg_vert.ravel(), np.repeat(seg_friction, 2))
    np.add.at(count, seg_vert.ravel(), 1.0)
    vert_friction /= count
    return Geometry(seg=seg, seg_vert=seg_vert, seg_friction=seg_friction, seg_owner=seg_owner,
                    vert=vert, vert_friction=vert_friction, owners=owners, info=info,
                    base=build_base(scene, chains, owners))


def stl_mesh(geometry: Geometry, segments, z_half: float):
    """meshio Mesh of the given segments extruded from z = -z_half to +z_half: two triangles each.

    The diagonal of each rectangle runs corner to corner; engines that give a particle two contacts
    where it touches both triangles of one rectangle say so in their own notes."""
    import meshio

    pts, tris = [], []
    for k in segments:
        x0, y0, x1, y1 = geometry.seg[k]
        b = len(pts)
        pts += [(x0, y0, -z_half), (x1, y1, -z_half), (x1, y1, z_half), (x0, y0, z_half)]
        tris += [(b, b + 1, b + 2), (b, b + 2, b + 3)]
    return meshio.Mesh(np.asarray(pts, dtype=float).reshape(-1, 3),
                       [("triangle", np.asarray(tris, dtype=np.int64).reshape(-1, 3))])


def write_stl(path, geometry: Geometry, segments, z_half: float, binary: bool = False):
    """Write the extruded segments as an STL file (ASCII by default: diff-able, deterministic)."""
    import meshio

    from ..fileio import atomic_path

    with atomic_path(path) as tmp:
        meshio.write(tmp, stl_mesh(geometry, segments, z_half), file_format="stl", binary=binary)
