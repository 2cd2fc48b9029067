"""Parametric cubic curves and their cutting into straight segments (the dissertation's Annex V).

The curve is x(s), y(s) with s the cumulative chord length through the control points, so steep,
vertical and folding-back profiles work, not only y = f(x). Two kinds:

* ``spline``: an interpolating cubic spline with natural end conditions (zero curvature at both ends),
  as in a hand-drawn slope that leaves its end points straight. Smooth (C2), but it overshoots: a flat
  run between two points at the same height dips below them where the curve before it bends.
* ``pchip``: a monotone piecewise cubic (Fritsch-Carlson, scipy's PchipInterpolator) in each
  coordinate against s. Only C1, but shape preserving: between two control points each coordinate
  stays within their range, so a flat run stays flat and nothing dips below the lowest point.

:func:`overshoot` measures how far a cut curve leaves the band of its control points.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator

KINDS = ("spline", "pchip")


class ParametricSpline:
    """A cubic curve of ``kind`` (spline | pchip) through ``points`` (m), parametrised by chord length
    s in [0, L]."""

    def __init__(self, points, kind: str = "spline"):
        if kind not in KINDS:
            raise ValueError(f"unknown curve kind {kind!r} (known: {', '.join(KINDS)})")
        p = np.asarray(points, dtype=float)
        self.points = p
        self.kind = kind
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        self.knots = s
        if len(p) == 2:  # a straight line: linear is exact (and what both kinds give)
            self._x = lambda t: np.interp(t, s, p[:, 0])
            self._y = lambda t: np.interp(t, s, p[:, 1])
        elif kind == "pchip":
            self._x, self._y = PchipInterpolator(s, p[:, 0]), PchipInterpolator(s, p[:, 1])
        else:
            bc = "natural"
            self._x, self._y = CubicSpline(s, p[:, 0], bc_type=bc), CubicSpline(s, p[:, 1], bc_type=bc)

    @property
    def length_parameter(self) -> float:
        return float(self.knots[-1])

    def __call__(self, t) -> np.ndarray:
        """Points (n, 2) at parameters t."""
        t = np.asarray(t, dtype=float)
        return np.stack([self._x(t), self._y(t)], axis=-1)

    def arc_length(self, n: int = 4000) -> tuple[np.ndarray, np.ndarray]:
        """Dense (t, cumulative arc length) table."""
        t = np.linspace(0.0, self.length_parameter, n * (len(self.knots) - 1) + 1)
        xy = self(t)
        return t, np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])


def _chord_error(spline, a, b, n=64):
    """Largest distance (m) between the curve on [a, b] and its chord, and where it is."""
    t = np.linspace(a, b, n + 1)
    xy = spline(t)
    return _distance_to_chord(xy, xy[0], xy[-1]), t


def _distance_to_chord(xy, p0, p1):
    d = p1 - p0
    L2 = float(d @ d)
    if L2 == 0.0:
        dist = np.hypot(*(xy - p0).T)
    else:
        u = np.clip(((xy - p0) @ d) / L2, 0.0, 1.0)
        dist = np.hypot(*(xy - (p0 + u[:, None] * d)).T)
    return dist


def cut_by_tolerance(spline: ParametricSpline, tolerance: float, samples_per_span: int = 400):
    """Parameters (n+1,) of the vertices of the chain with the fewest chords that stay within
    ``tolerance`` (m) of the curve: many segments where it bends, few where it is straight.

    Greedy farthest reach on a dense sampling: from each vertex, the next is the farthest sample whose
    chord still meets the tolerance (found by doubling then bisection). Where the chord error grows with
    the chord's length, as on a smooth curve, no chain meeting the tolerance has fewer segments. Each
    chord is then checked at a finer sampling and split at its worst point if it misses."""
    n_spans = len(spline.knots) - 1
    t = np.linspace(0.0, spline.length_parameter, n_spans * samples_per_span + 1)
    xy = spline(t)
    goal = 0.98 * tolerance  # room for what falls between the samples

    def fits(i, j):
        return float(_distance_to_chord(xy[i:j + 1], xy[i], xy[j]).max()) <= goal

    last = len(t) - 1
    verts = [0]
    while verts[-1] < last:
        i = verts[-1]
        step, good = 1, i + 1
        while good + step <= last and fits(i, good + step):
            good += step
            step *= 2
        lo, hi = good, min(good + step, last + 1)   # fits(lo); hi does not fit (or is past the end)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if fits(i, mid):
                lo = mid
            else:
                hi = mid
        verts.append(lo)
    ts = [t[k] for k in verts]
    out = [ts[0]]
    for a, b in zip(ts[:-1], ts[1:]):
        out += _split_until_within(spline, a, b, tolerance)
    return np.asarray(out)


def _split_until_within(spline, a, b, tolerance, depth=0):
    """End parameters of the chords covering [a, b] within tolerance (b alone if its chord fits)."""
    dist, t = _chord_error(spline, a, b, n=256)
    k = int(np.argmax(dist))
    if dist[k] <= tolerance or depth > 30:
        return [b]
    return (_split_until_within(spline, a, t[k], tolerance, depth + 1)
            + _split_until_within(spline, t[k], b, tolerance, depth + 1))


def cut_uniform(spline: ParametricSpline, segments: int):
    """Parameters of the vertices of ``segments`` chords equally spaced in arc length."""
    t, s = spline.arc_length()
    targets = np.linspace(0.0, s[-1], segments + 1)
    return np.interp(targets, s, t)


def chord_error(spline: ParametricSpline, ts, samples_per_span: int = 400) -> float:
    """Largest distance (m) between the curve and the chain with vertices at parameters ``ts``,
    measured densely: each span of curve is compared with its own chord."""
    worst = 0.0
    for a, b in zip(ts[:-1], ts[1:]):
        xy = spline(np.linspace(a, b, samples_per_span + 1))
        worst = max(worst, float(_distance_to_chord(xy, xy[0], xy[-1]).max()))
    return worst


def overshoot(spline: ParametricSpline, ts) -> tuple[float, tuple[float, float], int]:
    """How far the chain with vertices at parameters ``ts`` leaves the band of its control points:
    (largest distance in m, the vertex where it is, the span k: between control points k and k+1).

    The band of a span is the box spanned by its two control points; a vertex outside the box of the
    span it lies in dips below (or rises above, or runs past) both points. A chord stays in the box of
    its end vertices, so the chain's largest excursion is at a vertex."""
    ts = np.asarray(ts, dtype=float)
    xy = spline(ts)
    p = spline.points
    k = np.clip(np.searchsorted(spline.knots, ts, side="right") - 1, 0, len(p) - 2)
    lo, hi = np.minimum(p[k], p[k + 1]), np.maximum(p[k], p[k + 1])
    out = np.maximum(np.maximum(lo - xy, xy - hi), 0.0)
    dist = np.hypot(out[:, 0], out[:, 1])
    dist[dist <= 1e-12 * max(1.0, float(np.abs(p).max()))] = 0.0   # round-off of the evaluation, not a shape
    i = int(np.argmax(dist))
    return float(dist[i]), (float(xy[i, 0]), float(xy[i, 1])), int(k[i])
