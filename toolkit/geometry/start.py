"""Where grains may not start: the packings ``run`` and ``emit`` refuse before any engine is involved,
and ``check`` lists among the refusals no flag lifts.

- A stray (:mod:`toolkit.geometry.enclosure`): a grain outside the walls that close the others in.
- A grain inside a wall: a segment cuts it deeper than ``physics.MAX_OVERLAP`` of its radius. That is
  the overlap every engine stops as unstable; at the first step its wall force (kn times the overlap)
  flings it or pushes it through the wall, depending on which side its centre is on, and the answer
  would not be the scene's.
"""
from __future__ import annotations

import numpy as np

from ..physics import MAX_OVERLAP
from .distance import distance_to_segment
from .enclosure import stray_words, strays


def nearest_wall(geometry, particles, reach: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Each grain's distance to the nearest segment within reach of it (m; inf beyond ``reach`` in x,
    default the largest radius), and that segment's owner index into ``geometry.owners``."""
    x, y, r = (np.asarray(v, float) for v in (particles.x, particles.y, particles.r))
    # each segment looks only at the grains whose x is within reach of its own (x sorted once): a
    # million grains on a long slope would otherwise cost grains x segments distances
    order = np.argsort(x, kind="stable")
    xs, reach = x[order], float(r.max()) if reach is None else float(reach)
    nearest = np.full(len(x), np.inf)
    owner = np.zeros(len(x), dtype=int)
    for k, s in enumerate(geometry.seg):
        lo, hi = np.searchsorted(xs, [min(s[0], s[2]) - reach, max(s[0], s[2]) + reach], side="left")
        idx = order[lo:hi]
        if len(idx) == 0:
            continue
        d = distance_to_segment(np.stack([x[idx], y[idx]], axis=1), s[:2], s[2:])
        closer = d < nearest[idx]
        nearest[idx[closer]], owner[idx[closer]] = d[closer], geometry.seg_owner[k]
    return nearest, owner


def inside_walls(geometry, particles) -> tuple[int, int, str]:
    """(how many grains a wall segment cuts deeper than MAX_OVERLAP of their radius, the first such
    grain's index, the id of the curve or wall that cuts it); (0, -1, "") when none."""
    if len(particles) == 0 or geometry.n_segments == 0:
        return 0, -1, ""
    nearest, owner = nearest_wall(geometry, particles)
    deep = np.flatnonzero(nearest < (1.0 - MAX_OVERLAP) * np.asarray(particles.r, float))
    if len(deep) == 0:
        return 0, -1, ""
    return len(deep), int(deep[0]), geometry.owners[owner[deep[0]]]


def inside_words(n: int, first: int, wall: str) -> str:
    """Why ``n`` grains inside a wall (:func:`inside_walls`) keep a scene from running: one sentence."""
    one = n == 1
    return (f"{n} grain{'' if one else 's'} start{'s' if one else ''} inside a wall, cut deeper than "
            f"{MAX_OVERLAP:.0%} of {'its' if one else 'their'} radius (e.g. grain {first}, by '{wall}'): every "
            "engine stops such an overlap as unstable, and its first step would fling the grain or push it "
            "through the wall (move the packing's grains out of the walls)")


def refusals(scene, geometry, particles) -> list[str]:
    """The sentences that refuse this packing in this scene's walls (empty: it may start)."""
    out = []
    n = strays(scene, geometry, particles)
    if n:
        out.append(stray_words(n))
    n, first, wall = inside_walls(geometry, particles)
    if n:
        out.append(inside_words(n, first, wall))
    return out
