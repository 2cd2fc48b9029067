"""Which grains start inside walls that close them in: a scene where no grain can leave the domain
except through a wall.

The domain is cut into square cells of the smallest radius; the cells a wall segment passes through
are blocked, so a gap narrower than about one cell (a radius: no grain passes it) closes, and a wider
one may stay open -- the safe side: an open box only lets a grain that leaves count as lost; the free
cells are joined to their four neighbours (a diagonal chain of blocked cells is a wall); a part that
reaches no edge of the domain is enclosed. A gate is left out: it opens at the release. In a scene whose grains
all start enclosed, a grain that leaves the domain went through a wall, whatever the engine says
(LAMMPS reports it as lost), so a run counts it as tunnelling.
"""
from __future__ import annotations

import math

import numpy as np

MAX_CELLS = 4_000_000    # the grid's size is bounded: larger domains get coarser cells


def start_components(scene, geometry, x, y, rmin: float, resolve: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(component id of each grain's start, whether that component is enclosed), ids into the second
    array; an id of -1 is a grain outside the domain. ``resolve=False``: a grain on a wall's cell gets
    -2 instead of the part of the nearest free cell (which costs a distance transform of the grid)."""
    from scipy import ndimage

    (x0, y0), (x1, y1) = scene.domain.bounds
    w, h = x1 - x0, y1 - y0
    cell = max(float(rmin), math.sqrt(w * h / MAX_CELLS), 1e-12)
    nx, ny = max(int(math.ceil(w / cell)), 1), max(int(math.ceil(h / cell)), 1)
    blocked = np.zeros((nx, ny), bool)
    gate = scene.release.wall if scene.release.kind == "gate" else None
    for k, s in enumerate(geometry.seg):
        if gate is not None and geometry.owners[geometry.seg_owner[k]] == gate:
            continue
        n = int(math.ceil(math.hypot(s[2] - s[0], s[3] - s[1]) / (cell / 4))) + 1
        t = np.linspace(0.0, 1.0, n + 1)
        i = np.floor((s[0] + t * (s[2] - s[0]) - x0) / cell).astype(np.int64)
        j = np.floor((s[1] + t * (s[3] - s[1]) - y0) / cell).astype(np.int64)
        keep = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        blocked[i[keep], j[keep]] = True
    labels, count = ndimage.label(~blocked)
    edge = set(np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))) - {0}
    enclosed = np.array([lab not in edge for lab in range(count + 1)])
    enclosed[0] = False
    gi = np.floor((np.asarray(x, float) - x0) / cell).astype(np.int64)
    gj = np.floor((np.asarray(y, float) - y0) / cell).astype(np.int64)
    inside = (gi >= 0) & (gi < nx) & (gj >= 0) & (gj < ny)
    comp = np.full(len(gi), -1, np.int64)
    ci, cj = gi[inside], gj[inside]
    if resolve:
        # a grain whose cell is a wall's takes the part of the free cell nearest to its centre: the
        # nearest to its cell would tie between the two sides of a wall through it (and pick one at random)
        _, (ni, nj) = ndimage.distance_transform_edt(blocked, return_indices=True)
        ni, nj = ni[ci, cj], nj[ci, cj]
        px, py = np.asarray(x, float)[inside], np.asarray(y, float)[inside]
        for k in np.flatnonzero(blocked[ci, cj]):
            wi = np.arange(max(ci[k] - 2, 0), min(ci[k] + 3, nx))
            wj = np.arange(max(cj[k] - 2, 0), min(cj[k] + 3, ny))
            wi, wj = np.meshgrid(wi, wj, indexing="ij")
            free = ~blocked[wi, wj]
            if free.any():
                d2 = (x0 + (wi + 0.5) * cell - px[k]) ** 2 + (y0 + (wj + 0.5) * cell - py[k]) ** 2
                best = np.argmin(np.where(free, d2, np.inf))
                ni[k], nj[k] = wi.flat[best], wj.flat[best]
        comp[inside] = labels[ni, nj]
    else:
        comp[inside] = np.where(blocked[ci, cj], -2, labels[ci, cj])
    return comp, enclosed


def closed_in(scene, geometry, particles) -> bool:
    """Whether every grain starts enclosed by walls (:func:`start_components`): none can leave the
    domain but through a wall. False for an empty packing."""
    if len(particles) == 0:
        return False
    args = (scene, geometry, particles.x, particles.y, float(np.min(particles.r)))
    comp, enclosed = start_components(*args, resolve=False)
    free = comp >= 0
    if np.any(comp == -1) or not np.all(enclosed[comp[free]]):
        return False        # (most scenes, open to the sky: no distance transform needed)
    comp, enclosed = start_components(*args)
    return bool(np.all(comp >= 0) and np.all(enclosed[np.maximum(comp, 0)]))


def strays(scene, geometry, particles) -> int:
    """Grains that start outside the enclosure the others are in (0 when most grains are not
    enclosed, or all are): they fall out of the domain, or sit in another box."""
    if len(particles) == 0:
        return 0
    comp, enclosed = start_components(scene, geometry, particles.x, particles.y, float(np.min(particles.r)))
    ok = comp >= 0
    if not ok.any():
        return 0            # every grain outside the domain: no enclosure to stray from
    main = np.bincount(comp[ok]).argmax()
    if not enclosed[main]:
        return 0
    return int(np.sum(comp != main))


def stray_words(n: int) -> str:
    """Why ``n`` stray grains (:func:`strays`) keep a scene from running: one sentence for check and run."""
    one = n == 1
    return (f"{n} grain{'' if one else 's'} start{'s' if one else ''} outside the walls that close the others in: "
            f"{'it falls' if one else 'they fall'} out of the domain or {'sits' if one else 'sit'} apart, and a grain "
            "that leaves the closed box could no longer be told from one that tunnelled through a wall (move the "
            "packing region, or its file's grains, inside the box)")
