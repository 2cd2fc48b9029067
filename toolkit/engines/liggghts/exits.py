"""The exit checks of a LIGGGHTS case: the deck lines they need, and reading what they wrote.

A grain that leaves domain.bounds between two frames, or passes through a wall between two steps,
must not read as "lost" (issue 12). LIGGGHTS itself drops an atom that leaves its box at the next
re-neighbouring and says nothing of where it went, so:

* the box reaches :func:`margin` beyond domain.bounds; after every chunk of the run the deck removes the
  grains outside the domain, writing each one's position and where the previous check saw it to
  ``post/exit.<step>.txt`` (:class:`Records` tests those paths against the walls);
* the chunk is cut short so that the fastest grain cannot cross the margin in it, and to one step while
  a grain moves more than FAST_STEP x rmin per step (or dt_fraction > 1: every contact multiplies a
  grain's speed within a step); while one is that fast every grain's path since the last check is
  tested in the deck against every fixed wall segment (:func:`crossings_text`), and the run stops
  (``post/crossed.<step>.txt``); ``post/fast.txt`` keeps the fast grains of the last check;
* a grain lost at the box's edge all the same (it moved more than the margin within one chunk) stops
  the run, and is followed from ``post/fast.txt``.

No scene string is written: wall segments appear as numbers only, named back by the geometry.
"""
from __future__ import annotations

import numpy as np

from .. import lammps_family as lf
from ..codegen import deck_number as num

CROSSINGS = "data/crossings.in"   # the per-wall path tests (the deck's block 8 includes it)
MARGIN_RADII = 30.0     # margin (m) at least this many rmax ...
MARGIN_FRACTION = 0.05  # ... and at least this fraction of the domain's larger side
FAST_STEP = 0.25        # x rmin: a grain moving more than this in one step may jump a wall: checks every step


def margin(scene, rmax: float) -> float:
    """How far (m) the LIGGGHTS box reaches beyond domain.bounds on every side."""
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    return max(MARGIN_RADII * rmax, MARGIN_FRACTION * max(xmax - xmin, ymax - ymin))


def deck_lines(scene, pl) -> list[str]:
    """Block 8: what the exit checks need (their commands are in the run loop, block 9)."""
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    fast = FAST_STEP * pl.rmin / pl.dt          # m/s
    return [
        "# ---- 8. exit checks (see the header)",
        "fix              lastx all property/atom lastx scalar no no no 0.0",
        "fix              lasty all property/atom lasty scalar no no no 0.0",
        "variable         xnow atom x",
        "variable         ynow atom y",
        f"region           outside block {num(xmin)} {num(xmax)} {num(ymin)} {num(ymax)} INF INF side out",
        f"variable         fast equal c_v2max>{num(fast * fast)}   # some grain moves {FAST_STEP:g} rmin in a step",
        "# steps until the fastest grain could cross the margin (1 while one is fast)",
        f"variable         reach equal {num(pl.margin / pl.dt)}/sqrt(c_v2max*(c_v2max>0)+1e-30)",
        "variable         len equal (v_fast==0)*(v_reach>=1)*floor(v_reach)+((v_fast!=0)||(v_reach<1))"
        if scene.run.dt_fraction <= 1.0 else
        "variable         len equal 1   # dt_fraction > 1: any contact multiplies a grain's speed within a step",
        f"include          {CROSSINGS}",
        "",
    ]


def crossings_text(scene, geometry) -> str:
    """The path tests of the exit checks: for each fixed wall segment a-b, whether the straight path
    of each grain from where the last check saw it (f_lastx, f_lasty) to where it is crosses it."""
    gate = set(geometry.segments_of(scene.release.wall)) if scene.release.kind == "gate" else set()
    fixed = [k for k in range(geometry.n_segments) if k not in gate]
    lines = ["# path tests of the exit checks (see the input's header): variable cross<k> is 1 for a grain whose",
             "# path since the last check crosses wall segment k (its ends on either side of the segment, and",
             "# the segment's ends on either side of the path); `through` is 1 for a grain that crossed any.",
             "variable         pathx atom x-f_lastx",
             "variable         pathy atom y-f_lasty"]

    def n(v):
        return f"({num(v)})"

    for k in fixed:
        ax, ay, bx, by = (float(v) for v in geometry.seg[k])
        ex, ey = bx - ax, by - ay
        lines += [
            f"variable         cross{k}p atom {n(ex)}*(f_lasty-{n(ay)})-{n(ey)}*(f_lastx-{n(ax)})",
            f"variable         cross{k}q atom {n(ex)}*(y-{n(ay)})-{n(ey)}*(x-{n(ax)})",
            f"variable         cross{k}a atom v_pathx*({n(ay)}-f_lasty)-v_pathy*({n(ax)}-f_lastx)",
            f"variable         cross{k}b atom v_pathx*({n(by)}-f_lasty)-v_pathy*({n(bx)}-f_lastx)",
            f"variable         cross{k} atom (v_cross{k}p*v_cross{k}q<0)*(v_cross{k}a*v_cross{k}b<0)",
        ]
    total = "+".join(f"v_cross{k}" for k in fixed) if fixed else "0"
    lines.append(f"variable         through atom ({total})>0")
    return "\n".join(lines) + "\n"


class Records:
    """What the deck's exit checks wrote (block 8 of the case): grains that crossed a wall between two
    checks (post/crossed.<step>.txt), grains that left domain.bounds (post/exit.<step>.txt), grains lost
    at the box's edge (a marker); each file gives a grain's position and where the previous check saw it,
    and the path between is tested here against the fixed wall segments."""

    def __init__(self, scene, dt):
        from ...geometry import build

        self.scene, self.dt = scene, dt
        geo = build(scene)
        gate = set(geo.segments_of(scene.release.wall)) if scene.release.kind == "gate" else set()
        self.walls = np.asarray([k for k in range(geo.n_segments) if k not in gate], dtype=int)
        self.geo = geo

    def _wall(self, s) -> str:
        k = int(self.walls[s])
        return f"wall '{self.geo.owners[self.geo.seg_owner[k]]}' segment {k}"

    def _paths(self, path):
        step, cols = lf.read_dump(path)
        return step, cols["id"].astype(np.int64) - 1, cols["f_lastx"], cols["f_lasty"], cols["x"], cols["y"]

    def _hint(self) -> str:
        frac = self.scene.run.dt_fraction
        return f"; dt = {self.dt:.4g} s = {frac:g} x dt_crit: try run.dt_fraction = {min(frac / 2, 0.2):g}"

    def stopped(self, post, thermo) -> str | None:
        """Why the deck stopped itself: a grain crossed a wall, or left the box faster than the checks follow."""
        from ...guards import first_crossing

        lost = thermo.marker("at the box edge")
        if lost:
            return self._lost_at_the_edge(post, lost)
        if not thermo.marker("tunnelling"):
            return None
        files = lf.dumps(post, "crossed")
        if not files:
            return "unstable: a grain crossed a wall between two exit checks (tunnelling)" + self._hint()
        step, ids, x0, y0, x1, y1 = self._paths(files[-1][1])
        seg = self.geo.seg[self.walls]
        hit = first_crossing(x0, y0, x1, y1, seg)
        if hit is None:   # the same test on the same numbers (written in full): only at round-off's edge
            return (f"unstable at step {step} (t = {step * self.dt:.6g} s): a particle crossed a wall between two exit "
                    f"checks (tunnelling), particle {int(ids[0])}" + self._hint())
        i, s = hit
        return (f"unstable at step {step} (t = {step * self.dt:.6g} s): a particle crossed a wall between two exit "
                f"checks (tunnelling), particle {int(ids[i])} through {self._wall(s)}" + self._hint())

    def _lost_at_the_edge(self, post, marker: str) -> str:
        """Grains gone past the box's margin within one chunk: the fast grains of the last check
        (post/fast.txt) that are gone, followed in a straight line, may show the wall they went through."""
        from ...guards import first_crossing

        how_many = marker.split(" grains")[0].replace("lost ", "")
        step = int(marker.rsplit("step", 1)[1].split()[0])
        fast, final = post / "fast.txt", post / "final.txt"
        if fast.is_file() and final.is_file():
            s0, cols = lf.read_dump(fast)
            ids = cols["id"].astype(np.int64) - 1
            gone = ~np.isin(ids, lf.read_dump(final)[1]["id"].astype(np.int64) - 1)
            t = (step - s0) * self.dt
            x, y, vx, vy = (cols[k][gone] for k in ("x", "y", "vx", "vy"))
            hit = first_crossing(x, y, x + vx * t, y + vy * t, self.geo.seg[self.walls])
            if hit is not None:
                i, s = hit
                return (f"unstable at step {step} (t = {step * self.dt:.6g} s): a particle left the simulation box "
                        f"within one exit check, its path from the last check going through a wall (tunnelling), "
                        f"particle {int(ids[gone][i])} through {self._wall(s)}" + self._hint())
        return (f"unstable at step {step} (t = {step * self.dt:.6g} s): {how_many} grain(s) left the simulation box "
                "between two exit checks, moving more than the box's margin beyond domain.bounds within one chunk: "
                "where they went cannot be told (tunnelling cannot be ruled out)" + self._hint())

    def left_through_a_wall(self, post) -> str | None:
        """A grain that left domain.bounds along a path through a wall (found after the run)."""
        from ...guards import first_crossing

        seg = self.geo.seg[self.walls]
        for step, path in lf.dumps(post, "exit"):
            s_, ids, x0, y0, x1, y1 = self._paths(path)
            hit = first_crossing(x0, y0, x1, y1, seg)
            if hit is not None:
                i, s = hit
                return (f"unstable at step {step} (t = {step * self.dt:.6g} s): a particle left the domain through a "
                        f"wall (tunnelling), particle {int(ids[i])} through {self._wall(s)}" + self._hint() +
                        " (found in the exit checks' records after the run: LIGGGHTS was not stopped)")
        return None

    def inside(self, p, ids):
        """The grains of a dump that are inside domain.bounds (those outside are removed at the next check)."""
        (xmin, ymin), (xmax, ymax) = self.scene.domain.bounds
        keep = (p.x >= xmin) & (p.x <= xmax) & (p.y >= ymin) & (p.y <= ymax)
        if keep.all():
            return p, ids
        from ...particles import Particles

        return Particles(p.x[keep], p.y[keep], p.r[keep], p.vx[keep], p.vy[keep], p.omega[keep]), ids[keep]
