"""Stability checks on a finished run's frames, for engines that cannot be stopped from inside.

The reference DEM stops itself when a guard trips (``toolkit.dem.solver``). YADE and LIGGGHTS run
as separate processes; their frames are read back into the common layout and checked here with the
same guards and thresholds: a non-finite value, an overlap above half the smaller radius, a particle
crossing an active wall between two frames (tunnelling), the total energy (kinetic + gravitational +
elastic) growing with no work done. A run that trips one ends ``unstable`` with the cause, the frame
and the particle (:class:`toolkit.engines.base.ExternalEngine`); what the engine wrote is kept, but
no ``final.csv`` is written (no deposit from a blown-up run, as in the reference).

Grains that vanish between two frames are checked too, as a second line behind the engines' own
exit checks: a grain last seen flying free at a wall fast enough to pass half a radius into it (the
overlap bound every engine stops at), and whose straight path reaches that wall within the frame
interval, went through it. The energy guard keeps its reference when grains leave, less the least they
can have taken (their potential energy at the domain's lowest corner), so a blow-up that throws grains
out is still seen; and the engine's kinetic-energy samples between frames may never pass all the energy
the grains had at the first frame.
"""
from __future__ import annotations

import numpy as np

from . import physics
from .physics import MAX_OVERLAP
from .geometry import build
from .geometry.distance import distance_to_segment
from .results import read_frame, read_pvd

# Looser than the reference's 5 % of the available energy: an engine's frames may hold half-step
# velocities beside full-step positions, so the kinetic/elastic split of a frame taken mid-contact is off
# by O(omega*dt); a blow-up still passes this by orders of magnitude within a few frames.
ENERGY_TOLERANCE = 0.25


def check_frames(scene, run_dir, kinetic: dict | None = None) -> str | None:
    """The first guard a run's frames trip, as a message; None if none does.

    ``kinetic``: the engine's kinetic-energy samples between frames ({"t": [s], "kinetic": [J]}, as
    result.json's "energy"), none of which may pass all the energy the grains had at the first frame."""
    frames = read_pvd(run_dir)
    if not frames:
        return None
    geo = build(scene)
    gate = set(geo.segments_of(scene.release.wall)) if scene.release.kind == "gate" else set()
    walls = np.asarray([k for k in range(geo.n_segments) if k not in gate], dtype=int)
    seg = geo.seg[walls]
    gx, gy = scene.gravity
    kn = scene.material.kn
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    floor_per_kg = min(-(gx * cx + gy * cy) for cx in (xmin, xmax) for cy in (ymin, ymax))
    reference, tolerance, first = None, 0.0, None
    prev = None

    def wall(s):
        return f"wall '{geo.owners[geo.seg_owner[walls[s]]]}' segment {int(walls[s])}"

    for k, (t, path) in enumerate(frames):
        p, ids = read_frame(path)
        where = f"frame {k} (t = {t:.6g} s)"
        if prev is not None:
            gone = vanished_through_wall(scene, prev, (ids, p), t - prev[0], seg)
            if gone is not None:
                i, s, vn = gone
                return (f"unstable between frames {k - 1} and {k} (t = {t:.6g} s): particle {i} vanished, last seen "
                        f"flying at {wall(s)} at {vn:.3g} m/s, fast enough to pass half its radius into it, and "
                        f"reaching it within the frame interval: it went through the wall (tunnelling)")
        if len(p) == 0:  # every grain has left: nothing more to check
            break
        arr = np.vstack([p.x, p.y, p.vx, p.vy, p.omega])
        if not np.isfinite(arr).all():
            i = int(ids[np.flatnonzero(~np.isfinite(arr).all(axis=0))[0]])
            return f"unstable at {where}: a position or velocity became NaN/inf, particle {i}"
        m = physics.mass(scene, p.r)
        elastic, worst, most = _overlaps(p, seg, kn)
        problem = physics.multi_contact_problem(scene, most)
        if problem:
            return f"unstable at {where}: {problem}"
        if worst is not None and worst[0] > MAX_OVERLAP:
            other = f"particle {int(ids[worst[2]])}" if worst[2] >= 0 else "a wall"
            return (f"unstable at {where}: an overlap exceeded {MAX_OVERLAP:.0%} of the smaller radius "
                    f"({worst[0]:.0%}), particle {int(ids[worst[1]])} and {other}")
        if prev is not None:
            crossed = _crossing((prev[1], prev[2].x, prev[2].y), (ids, p.x, p.y), seg)
            if crossed is not None:
                i, s = crossed
                return (f"unstable between frames {k - 1} and {k} (t = {t:.6g} s): a particle crossed a wall "
                        f"(tunnelling), particle {i} through {wall(s)}")
        inertia = physics.inertia(scene, p.r, m)
        energy = float(np.sum(0.5 * m * (p.vx**2 + p.vy**2) + 0.5 * inertia * p.omega**2
                              - m * (gx * p.x + gy * p.y))) + elastic
        if reference is None:
            reference = energy
            available = max(energy - float(m.sum()) * floor_per_kg, 0.0)
            tolerance = ENERGY_TOLERANCE * available + 1e-300
            first = (t, available)
        else:
            # grains that left took energy with them: at least the potential energy of the domain's lowest
            # corner (what they had when last seen may have gone to others before they left)
            reference -= float(np.sum(prev[3][~np.isin(prev[1], ids)])) * floor_per_kg
            if energy > reference + tolerance:
                return (f"unstable at {where}: the total energy grew by more than {ENERGY_TOLERANCE:.0%} of the "
                        "available energy with no work done")
        prev = (t, ids, p, m)
    if first is not None:
        return _kinetic_above(kinetic, first[1], tolerance, first[0])
    return None


def _kinetic_above(kinetic, available, tolerance, t0) -> str | None:
    """The first kinetic-energy sample after ``t0`` above ``available`` + ``tolerance`` (J), as a message.

    Every grain's potential energy is at least its value at the domain's lowest corner, and grains that
    leave take at least that much with them, so the kinetic energy of those still in can never pass
    the available energy of all of them at ``t0`` (total minus that lowest potential): a sample above it
    is energy made between frames, even where the grains that got it left before the next frame."""
    if not kinetic:
        return None
    t = np.asarray(kinetic.get("t", []), float)
    ke = np.asarray(kinetic.get("kinetic", []), float)
    over = np.flatnonzero((t > t0) & ~(ke <= available + tolerance))
    if len(over) == 0:
        return None
    j = int(over[0])
    return (f"unstable at t = {t[j]:.6g} s: the total energy grew by more than {ENERGY_TOLERANCE:.0%} of the "
            f"available energy with no work done (kinetic energy {ke[j]:.4g} J, all the energy available at "
            f"t = {t0:.6g} s {available:.4g} J; seen in the kinetic-energy samples between frames)")


def vanished_through_wall(scene, prev, now, interval, seg):
    """(id, segment index, normal speed m/s) of a grain present in ``prev`` and gone from ``now`` that
    was last seen clear of a segment, flying at it fast enough to pass MAX_OVERLAP of its radius into it
    (a head-on contact stops a grain of normal speed v at the depth v*sqrt(m/kn)), and that its straight
    path reaches within ``interval`` seconds; None if there is none.

    ``prev``: (t, ids, Particles, masses) of the earlier frame; ``now``: (ids, Particles)."""
    ids0, p0 = prev[1], prev[2]
    ids1 = now[0]
    gone = np.flatnonzero(~np.isin(ids0, ids1))
    if len(gone) == 0 or len(seg) == 0:
        return None
    x, y, vx, vy, r = p0.x[gone], p0.y[gone], p0.vx[gone], p0.vy[gone], p0.r[gone]
    m = physics.mass(scene, r)
    bound = MAX_OVERLAP * r * np.sqrt(scene.material.kn / m)
    pts = np.stack([x, y], axis=1)
    for s, (ax, ay, bx, by) in enumerate(seg):
        ex, ey = bx - ax, by - ay
        length = float(np.hypot(ex, ey))
        vn = np.abs(vx * ey - vy * ex) / length
        clear = distance_to_segment(pts, (ax, ay), (bx, by)) > r
        hit = clear & (vn >= bound) & _segments_cross(x, y, x + vx * interval, y + vy * interval, ax, ay, bx, by)
        if hit.any():
            j = int(np.flatnonzero(hit)[0])
            return int(ids0[gone[j]]), s, float(vn[j])
    return None


def first_crossing(x0, y0, x1, y1, seg):
    """(row, segment index) of the first straight path (x0, y0) -> (x1, y1) through a segment, or None.

    For paths between an engine's checks (steps to a few hundred steps apart), as the reference and
    YADE test them; frames far apart use :func:`_crossing`, which also asks for both ends beside the face."""
    x0, y0, x1, y1 = (np.asarray(a, float) for a in (x0, y0, x1, y1))
    for s, (ax, ay, bx, by) in enumerate(seg):
        hit = _segments_cross(x0, y0, x1, y1, ax, ay, bx, by)
        if hit.any():
            return int(np.flatnonzero(hit)[0]), s
    return None


def _segments_cross(px, py, qx, qy, ax, ay, bx, by):
    """Whether each path p -> q crosses the segment a-b (proper crossings: touching does not count)."""
    d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    d2 = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
    d3 = (qx - px) * (ay - py) - (qy - py) * (ax - px)
    d4 = (qx - px) * (by - py) - (qy - py) * (bx - px)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def _overlaps(p, seg, kn):
    """Elastic normal energy (J) of all overlaps, the worst (ratio, index i, index j or -1 for a wall), the
    largest number of contacts of one particle."""
    from scipy.spatial import cKDTree

    pts = np.stack([p.x, p.y], axis=1)
    elastic, worst = 0.0, None
    contacts = np.zeros(len(pts), dtype=int)
    if len(pts) > 1:
        pairs = cKDTree(pts).query_pairs(2.0 * float(p.r.max()), output_type="ndarray")
        if len(pairs):
            i, j = pairs.T
            d = np.hypot(p.x[i] - p.x[j], p.y[i] - p.y[j])
            ov = np.maximum(p.r[i] + p.r[j] - d, 0.0)
            np.add.at(contacts, i, ov > 0)
            np.add.at(contacts, j, ov > 0)
            elastic += float(np.sum(0.5 * kn * ov**2))
            ratio = ov / np.minimum(p.r[i], p.r[j])
            a = int(np.argmax(ratio))
            worst = (float(ratio[a]), int(i[a]), int(j[a]))
    for s in seg:
        d = distance_to_segment(pts, s[:2], s[2:])
        ov = np.maximum(p.r - d, 0.0)
        contacts += ov > 0
        elastic += float(np.sum(0.5 * kn * ov**2))
        ratio = ov / p.r
        a = int(np.argmax(ratio))
        if worst is None or ratio[a] > worst[0]:
            worst = (float(ratio[a]), a, -1)
    return elastic, worst, int(contacts.max(initial=0))


def _crossing(prev, now, seg):
    """(particle id, segment index) of a particle whose straight path between frames crosses a segment
    while beside its face at both ends."""
    ids0, x0, y0 = prev
    ids1, x1, y1 = now
    common, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
    px, py, qx, qy = x0[i0], y0[i0], x1[i1], y1[i1]
    for s, (ax, ay, bx, by) in enumerate(seg):
        ex, ey = bx - ax, by - ay
        u0 = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
        u1 = ((qx - ax) * ex + (qy - ay) * ey) / (ex * ex + ey * ey)
        # through the face itself, as in the reference's guard: a grain going round a free end is not
        hit = _segments_cross(px, py, qx, qy, ax, ay, bx, by) & (u0 > 0) & (u0 < 1) & (u1 > 0) & (u1 < 1)
        if hit.any():
            return int(common[np.flatnonzero(hit)[0]]), s
    return None
