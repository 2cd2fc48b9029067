"""Plane geometry of the scene's polylines, numpy only: where a chain of segments touches or crosses
itself, and a polygon's area. The scene's validation and `runout check` use it on the curves as given
and as cut."""
from __future__ import annotations

def polyline_crossing(points, closed: bool = False, max_pairs: int = 50_000_000):
    """The first pair (i, j), i < j, of segments of the chain through ``points`` (segment k joins
    points k and k+1; with ``closed`` the last joins the last point to the first) that touch or cross
    without being neighbours, or None.

    Segments are swept in order of their low end along the chain's longer axis, so a slope that runs
    along x (or a wall along y) costs about O(n log n); a chain folded onto itself more than
    ``max_pairs`` candidate pairs deep is not searched further (None)."""
    import numpy as np

    p = np.asarray(points, dtype=float)
    q = np.roll(p, -1, axis=0) if closed else p[1:]
    a = p if closed else p[:-1]
    n = len(a)
    if n < 3:
        return None
    axis = int(np.ptp(p[:, 1]) > np.ptp(p[:, 0]))
    lo, hi = np.minimum(a, q), np.maximum(a, q)
    order = np.argsort(lo[:, axis], kind="stable")
    sorted_lo = lo[order, axis]
    scale = max(float(np.abs(p).max()), 1e-300)
    eps = 1e-12 * scale
    tol = eps * scale          # orientations are lengths squared

    def orient(o, u, w):
        return (u[..., 0] - o[..., 0]) * (w[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (w[..., 0] - o[..., 0])

    other = 1 - axis
    best, work = None, 0
    for pos, i in enumerate(order):
        end = int(np.searchsorted(sorted_lo, hi[i, axis] + eps, side="right"))
        work += end - pos - 1
        if work > max_pairs:
            return best
        js = order[pos + 1:end]
        js = js[(lo[js, other] <= hi[i, other] + eps) & (hi[js, other] >= lo[i, other] - eps)]
        gap = np.abs(js - i)   # neighbours share an end point by construction
        js = js[(gap > 1) & ~(closed & (gap == n - 1))]
        if len(js) == 0:
            continue
        d1, d2 = orient(a[i], q[i], a[js]), orient(a[i], q[i], q[js])
        d3, d4 = orient(a[js], q[js], a[i]), orient(a[js], q[js], q[i])
        proper = (((d1 > tol) & (d2 < -tol)) | ((d1 < -tol) & (d2 > tol))) & \
                 (((d3 > tol) & (d4 < -tol)) | ((d3 < -tol) & (d4 > tol)))
        touching = np.zeros(len(js), dtype=bool)
        for d, pt in ((d1, a[js]), (d2, q[js])):       # an end of j on segment i
            touching |= (np.abs(d) <= tol) & _within(pt, a[i], q[i], eps)
        for d, pt in ((d3, a[i]), (d4, q[i])):         # an end of i on segment j
            touching |= (np.abs(d) <= tol) & _within(np.broadcast_to(pt, (len(js), 2)), a[js], q[js], eps)
        hit = js[proper | touching]
        if len(hit):
            pair = (min(int(i), int(hit.min())), max(int(i), int(hit.min())))
            best = pair if best is None or pair < best else best
    return best


def _within(pt, a, b, eps):
    """Whether points ``pt`` lie in the bounding boxes of segments a-b (with a margin eps)."""
    import numpy as np

    return ((pt[..., 0] >= np.minimum(a[..., 0], b[..., 0]) - eps) & (pt[..., 0] <= np.maximum(a[..., 0], b[..., 0]) + eps)
            & (pt[..., 1] >= np.minimum(a[..., 1], b[..., 1]) - eps) & (pt[..., 1] <= np.maximum(a[..., 1], b[..., 1]) + eps))


def polygon_area(pts) -> float:
    return 0.5 * abs(sum(pts[i][0] * pts[i - 1][1] - pts[i - 1][0] * pts[i][1] for i in range(len(pts))))
