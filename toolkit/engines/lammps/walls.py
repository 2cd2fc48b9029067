"""The LAMMPS case's walls: each wall segment as its own region (a flat block or a thin prism), the
strips behind the faces that tell a tunnelling grain, and the near groups each region fix acts on.

LAMMPS 20220106 has no segment walls; the module docstring of :mod:`toolkit.engines.lammps.case` says
how the regions follow the reference's two-sided segments and where they cannot (convex joints).
Lengths in m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ... import physics
from ..codegen import deck_ids
from ..codegen import deck_number as num

SLAB = physics.WALL_SLAB          # half-thickness of a tilted wall's prism, in units of the smallest radius
MAX_NEAR = 24                     # near groups at most (LAMMPS allows 32 groups, `all` included)
SPEED_FACTOR = 4.0                # near-box margin: this many times (fastest grain + gravity's gain) x interval

@dataclass
class Piece:
    """One wall segment as LAMMPS sees it."""
    deck: str           # region/fix id
    owner: int          # index into geometry.owners
    segment: int        # geometry segment index
    style: str          # yplane | xplane | block | prism
    args: str           # region arguments (block/prism) or the plane's "lo hi"
    friction: float


@dataclass
class Strip:
    """The part of the plane behind one segment face (the side no grain started on), for the exit count."""
    deck: str
    owner: int
    segment: int
    planes: list        # three (point, normal) half-planes whose intersection is the strip


def reach_box(scene, rmax: float, skin: float):
    """Where grain centres can be: the domain, plus the distance an atom may go past the box before
    LAMMPS removes it at the next neighbour build (skin), plus a radius."""
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    m = rmax + skin
    return xmin - m, ymin - m, xmax + m, ymax + m


def clip_segment(seg, box):
    """Liang-Barsky: the part of the segment inside box (x0, y0, x1, y1), or None."""
    x0, y0, x1, y1 = (float(v) for v in seg)
    bx0, by0, bx1, by1 = box
    dx, dy = x1 - x0, y1 - y0
    t0, t1 = 0.0, 1.0
    for p, q in ((-dx, x0 - bx0), (dx, bx1 - x0), (-dy, y0 - by0), (dy, by1 - y0)):
        if p == 0.0:
            if q < 0.0:
                return None
            continue
        t = q / p
        if p < 0.0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
    if t0 >= t1:
        return None
    a = (x0, y0) if t0 == 0.0 else (x0 + t0 * dx, y0 + t0 * dy)     # unclipped ends stay exact
    b = (x1, y1) if t1 == 1.0 else (x0 + t1 * dx, y0 + t1 * dy)
    return a + b


def grain_sides(geometry, particles) -> dict:
    """Owner index -> +1/-1: the side (left/right of the segments' direction) every initial grain near
    it is on, from the grains whose nearest segment belongs to it; 0 where grains are on both sides;
    missing where none is nearest to it."""
    from ...geometry.distance import distance_to_segment

    seg = geometry.seg
    if len(particles) == 0 or len(seg) == 0:
        return {}
    pts = np.stack([np.asarray(particles.x, float), np.asarray(particles.y, float)], axis=1)
    d = np.stack([distance_to_segment(pts, s[:2], s[2:]) for s in seg], axis=1)
    near = np.argmin(d, axis=1)
    ex, ey = seg[near, 2] - seg[near, 0], seg[near, 3] - seg[near, 1]
    cross = ex * (pts[:, 1] - seg[near, 1]) - ey * (pts[:, 0] - seg[near, 0])
    out = {}
    for o in range(len(geometry.owners)):
        mine = geometry.seg_owner[near] == o
        if not mine.any():
            continue
        s = np.sign(cross[mine])
        out[o] = int(s[0]) if (s == s[0]).all() and s[0] != 0 else 0
    return out


def wall_pieces(scene, geometry, particles, rmax: float, skin: float, rmin: float):
    """(pieces, dropped segment indices): the LAMMPS form of every wall segment a grain can reach."""
    box = reach_box(scene, rmax, skin)
    ids = list(deck_ids(geometry.owners).values())
    sides = grain_sides(geometry, particles)
    half = SLAB * rmin
    zr = 10.0 * rmax                # prism z faces: farther than any radius from the atoms at z = 0
    pieces, dropped = [], []
    count: dict[int, int] = {}
    for k, s in enumerate(geometry.seg):
        o = int(geometry.seg_owner[k])
        mu = float(geometry.seg_friction[k])
        c = clip_segment(s, box)
        if c is None:
            dropped.append(k)
            continue
        count[o] = count.get(o, 0) + 1
        deck = f"{ids[o]}_s{count[o]}"
        x0, y0, x1, y1 = c
        side = sides.get(o)
        spans_x = min(s[0], s[2]) <= box[0] and max(s[0], s[2]) >= box[2]
        spans_y = min(s[1], s[3]) <= box[1] and max(s[1], s[3]) >= box[3]
        if y0 == y1 and spans_x and side in (1, -1):
            above = (side > 0) == (s[2] > s[0])     # left of a rightward segment is above
            style, args = "yplane", f"{num(y0)} NULL" if above else f"NULL {num(y0)}"
        elif x0 == x1 and spans_y and side in (1, -1):
            right = (side > 0) == (s[3] < s[1])     # left of a downward segment is to the right
            style, args = "xplane", f"{num(x0)} NULL" if right else f"NULL {num(x0)}"
        elif y0 == y1:     # a block may be flat: exactly the segment
            style, args = "block", f"{num(min(x0, x1))} {num(max(x0, x1))} {num(y0)} {num(y0)} INF INF"
        elif x0 == x1:
            style, args = "block", f"{num(x0)} {num(x0)} {num(min(y0, y1))} {num(max(y0, y1))} INF INF"
        else:
            (xa, ya), (xb, yb) = sorted(((x0, y0), (x1, y1)), key=lambda p: p[1])
            # the parallelogram (xa -+ w/2, ya) .. (xb -+ w/2, yb): edge a along x, edge b the segment; a
            # prism cannot be flat, so it is 2*half thick across the segment
            w = 2.0 * half * math.hypot(xb - xa, yb - ya) / (yb - ya)
            style, args = "prism", (f"{num(xa - w / 2)} {num(xa + w / 2)} {num(ya)} {num(yb)} "
                                    f"{num(-zr)} {num(zr)} {num(xb - xa)} 0.0 0.0")
        pieces.append(Piece(deck=deck, owner=o, segment=k, style=style, args=args, friction=mu))
    return pieces, dropped


def exit_strips(scene, geometry, particles, pieces, rmax: float):
    """The half-infinite strips behind each segment face (the side opposite the grains); a grain found in
    one crossed the wall. Free ends are pulled in by rmax (grains go round them); a strip that holds an
    initial grain (a wall with grains on both sides, a container that folds back) is left out."""
    sides = grain_sides(geometry, particles)
    gate = geometry.owners.index(scene.release.wall) if scene.release.kind == "gate" else -1
    gx, gy = scene.gravity
    n_at = np.zeros(len(geometry.vert), dtype=int)
    np.add.at(n_at, geometry.seg_vert.ravel(), 1)
    px, py = np.asarray(particles.x, float), np.asarray(particles.y, float)
    strips = []
    for pc in pieces:
        if pc.owner == gate:
            continue
        side = sides.get(pc.owner)
        k = pc.segment
        x0, y0, x1, y1 = (float(v) for v in geometry.seg[k])
        L = math.hypot(x1 - x0, y1 - y0)
        tx, ty = (x1 - x0) / L, (y1 - y0) / L
        lx, ly = -ty, tx                                  # left normal
        if side is None:                                  # no grain near: the side facing up (against g)
            up = -(lx * gx + ly * gy)
            side = 0 if up == 0.0 else (1 if up > 0 else -1)
        if side == 0:
            continue
        bx, by = -side * lx, -side * ly                   # normal pointing behind the face
        a0 = rmax if n_at[geometry.seg_vert[k, 0]] == 1 else 0.0
        a1 = rmax if n_at[geometry.seg_vert[k, 1]] == 1 else 0.0
        if a0 + a1 >= L:
            continue
        planes = [((x0, y0), (bx, by)),                                     # behind the face's line
                  ((x0 + a0 * tx, y0 + a0 * ty), (tx, ty)),                 # past end 0
                  ((x1 - a1 * tx, y1 - a1 * ty), (-tx, -ty))]               # before end 1
        inside = np.ones(len(px), dtype=bool)
        for (qx, qy), (nx, ny) in planes:
            inside &= (px - qx) * nx + (py - qy) * ny > 0.0
        if inside.any():
            continue
        strips.append(Strip(deck=f"x_{pc.deck}", owner=pc.owner, segment=k, planes=planes))
    return strips


def joint_differences(geometry, pieces) -> list[str]:
    """Where two pieces meet at a convex joint, a grain over the vertex touches both (the reference gives
    it one contact): the largest turning angle over which that happens."""
    by_vertex: dict[int, list[tuple[int, int]]] = {}
    for pc in pieces:
        for end in (0, 1):
            by_vertex.setdefault(int(geometry.seg_vert[pc.segment, end]), []).append((pc.segment, end))
    worst = 0.0
    n = 0
    for v, ends in by_vertex.items():
        if len(ends) != 2:
            continue
        (s, e), (t, f) = ends
        # directions away from the vertex along each segment
        da = geometry.seg[s, 2:] - geometry.seg[s, :2] if e == 0 else geometry.seg[s, :2] - geometry.seg[s, 2:]
        db = geometry.seg[t, 2:] - geometry.seg[t, :2] if f == 0 else geometry.seg[t, :2] - geometry.seg[t, 2:]
        ang = math.degrees(math.pi - math.acos(float(np.clip(np.dot(da, db) / np.linalg.norm(da) /
                                                             np.linalg.norm(db), -1, 1))))
        if ang > 1e-9:
            n += 1
            worst = max(worst, ang)
    if n == 0:
        return []
    return [f"wall joints: each segment is its own region, so on the convex side of a joint a grain over the "
            f"vertex touches both segments' ends and gets two contacts (twice the stiffness and dashpot) "
            f"where the reference gives one; this happens within the joint's turning angle ({n} joints, at most "
            f"{worst:.3g} degrees); on the concave side both faces act in both codes"]


@dataclass
class Near:
    """A group of the grains near some region walls: only they are tested against those walls' regions
    (a wall/gran/region fix costs every grain of its group about as much as a whole step without walls,
    near or not; a grain outside the group costs a bit test). Its region grows with the margin m:
    each argument is ``a + b*m``."""
    deck: str
    pieces: list        # indices into Plan.pieces
    style: str          # block (the segments' bounding box) | prism (one tilted segment: the points
                        # within m of its line)
    coef: list          # (a, b) of every numeric region argument

    def args(self, margin) -> str:
        """The region's arguments for a margin (a number, or the deck expression of one)."""
        vals = [num(a + b * margin) for a, b in self.coef] if isinstance(margin, float) else \
            [f"$({num(a)}+({num(b)})*{margin})" if b else num(a) for a, b in self.coef]
        if self.style == "block":
            return " ".join(vals[:4]) + " INF INF"
        return " ".join(vals[:4]) + " INF INF " + vals[4] + " 0.0 0.0"


def move_limit(vmax: float, g: float, interval: float, skin: float) -> float:
    """m: how far a grain may go between two refreshes of the near groups, from the fastest grain's speed
    at the last refresh: SPEED_FACTOR times (that speed plus what gravity adds) over the interval, plus
    the neighbour skin. fix halt stops the run (as unstable) if a grain ever goes farther."""
    return SPEED_FACTOR * (vmax + g * interval) * interval + skin


def near_groups(geometry, pieces, margin: float, gate: int = -1) -> list:
    """Consecutive region pieces in at most MAX_NEAR groups, each with its bounding box plus the margin
    (or its parallelogram, where that is smaller at ``margin``); the gate's pieces, removed before the
    first step, in none."""
    idx = [k for k, pc in enumerate(pieces) if pc.style in ("block", "prism") and pc.owner != gate]
    if not idx or MAX_NEAR <= 0:
        return []
    n = min(len(idx), MAX_NEAR)
    out = []
    for j, chunk in enumerate(np.array_split(np.asarray(idx), n)):
        seg = geometry.seg[[pieces[k].segment for k in chunk]]
        x0, x1 = float(min(seg[:, 0].min(), seg[:, 2].min())), float(max(seg[:, 0].max(), seg[:, 2].max()))
        y0, y1 = float(min(seg[:, 1].min(), seg[:, 3].min())), float(max(seg[:, 1].max(), seg[:, 3].max()))
        style, coef = "block", [(x0, -1.0), (x1, 1.0), (y0, -1.0), (y1, 1.0)]
        if len(chunk) == 1 and x1 > x0 and y1 > y0:
            (xa, ya), (xb, yb) = sorted(((float(seg[0, 0]), float(seg[0, 1])), (float(seg[0, 2]), float(seg[0, 3]))),
                                        key=lambda q: q[1])
            slope = (xb - xa) / (yb - ya)                  # dx/dy along the segment
            across = math.hypot(xb - xa, yb - ya) / (yb - ya)   # horizontal half-width per unit margin
            area_box = (x1 - x0 + 2 * margin) * (y1 - y0 + 2 * margin)
            area_prism = 2 * margin * across * (y1 - y0 + 2 * margin)
            if area_prism < area_box:
                style = "prism"
                coef = [(xa, -(slope + across)), (xa, -(slope - across)), (ya, -1.0), (yb, 1.0),
                        (slope * (yb - ya), 2.0 * slope)]
        out.append(Near(deck=f"near{j + 1}", pieces=[int(k) for k in chunk], style=style, coef=coef))
    return out


