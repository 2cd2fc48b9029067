"""Runout metrics from any engine's particles (SI units). Flow runs towards +x."""
from __future__ import annotations

import numpy as np


def front(x, r) -> dict:
    """Front positions (m): ``front_x`` = max(x + r); ``front_x_p99`` = 99th percentile of x + r, so
    one bouncing grain does not decide; ``front_x_deposit`` = the end of the continuous deposit,
    scanning from the back, at the first gap wider than two largest diameters."""
    x, r = np.asarray(x, float), np.asarray(r, float)
    if len(x) == 0:
        return {"front_x": None, "front_x_p99": None, "front_x_deposit": None}
    right = x + r
    return {"front_x": float(right.max()), "front_x_p99": float(np.percentile(right, 99)),
            "front_x_deposit": deposit_end(x, r)}


def deposit_end(x, r, gap_diameters: float = 2.0) -> float:
    """Right end (m) of the continuous deposit: particles sorted by left edge, the scan stops at the
    first gap wider than ``gap_diameters`` largest diameters."""
    x, r = np.asarray(x, float), np.asarray(r, float)
    order = np.argsort(x - r, kind="stable")
    left, right = (x - r)[order], (x + r)[order]
    gap = gap_diameters * 2.0 * float(r.max())
    reach = np.maximum.accumulate(right)
    breaks = np.flatnonzero(left[1:] > reach[:-1] + gap)
    return float(reach[breaks[0]] if len(breaks) else reach[-1])


# ----------------------------------------------------------------------------------------------
# helpers: the bed under the flow and the slope's path


def _bed_at(bed, x):
    """Height (m) of the bed at x: ``bed`` is a number, a callable x -> y, or a polyline (n, 2)."""
    x = np.asarray(x, float)
    if bed is None:
        return np.zeros_like(x)
    if callable(bed):
        return np.asarray(bed(x), float) * np.ones_like(x)
    arr = np.asarray(bed, float)
    if arr.ndim == 0:
        return np.full_like(x, float(arr))
    order = np.argsort(arr[:, 0], kind="stable")
    return np.interp(x, arr[order, 0], arr[order, 1])


def path_pieces(geometry, skip=()) -> list:
    """[(id, vertices (n, 2))] of the curves the flow follows, ordered by x: the slope curves; a scene
    without curves (a column on a floor) uses its walls gentler than 45 degrees (``skip``: wall ids
    left out, e.g. a released gate). Empty when there is neither."""
    pieces = [(c.id, _bed_top(geometry, c.id)) for c in geometry.info if c.kind != "wall"]
    if not pieces:
        for c in geometry.info:
            if c.id in skip:
                continue
            pl = geometry.polyline(c.id)
            d = pl[-1] - pl[0]
            if abs(d[1]) <= abs(d[0]):
                pieces.append((c.id, pl))
    pieces = [(i, p if p[0, 0] <= p[-1, 0] else p[::-1]) for i, p in pieces]
    pieces.sort(key=lambda ip: ip[1][0, 0])
    return pieces


def _bed_top(geometry, curve_id: str) -> np.ndarray:
    """A curve's vertices (m); on a rough base (centres on the curve) lifted by the base grains' radius,
    so that depths are measured from the base's top, as chute and collapse studies measure them."""
    pl = geometry.polyline(curve_id)
    base = getattr(geometry, "base", None)
    if base is not None and len(base):
        mine = base.owner == geometry.owners.index(curve_id)
        if mine.any():
            # the tops lie r_b off the curve along its normal: r_b / cos(theta) straight above it, theta
            # the mean inclination of the segments meeting at each vertex
            d = np.diff(pl, axis=0)
            cos = np.abs(d[:, 0]) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)
            at = np.concatenate([cos[:1], 0.5 * (cos[:-1] + cos[1:]), cos[-1:]])
            pl = pl + np.stack([np.zeros(len(pl)), float(base.r[mine].max()) / np.maximum(at, 0.05)], axis=1)
    return pl


def slope_path(geometry) -> np.ndarray | None:
    """The path the flow follows (m), vertices (n, 2) ordered by x: the pieces of :func:`path_pieces`
    chained in x. None when there is none."""
    pieces = [p for _, p in path_pieces(geometry)]
    if not pieces:
        return None
    pts = [pieces[0]]
    for p in pieces[1:]:
        pts.append(p[1:] if np.allclose(p[0], pts[-1][-1]) else p)
    return np.vstack(pts)


class PathAxis:
    """The flow's path as a coordinate axis: ``s(x)`` (m) is the arc length along the path polyline,
    from its first vertex, to the point of the path at abscissa x (vertical projection).

    Vertical projection keeps s monotone in x, so a mass quantile of s is s of the mass quantile of x,
    and no grain's coordinate jumps between two branches of the path at a convex bend (as the nearest
    point does). Beyond its ends the path is continued straight along its first and last segments. At
    a vertical step of the path s jumps by the step's height: the mass has to travel down it. Where x
    runs backwards along a piece (an overhang) that part counts as vertical. Without a path the axis
    is x itself on a bed at y = 0. ``stretches``: (id, s_start, s_end) of each piece, in order."""

    def __init__(self, pieces=None):
        pieces = [(str(i), np.asarray(p, float)) for i, p in (pieces or [])]
        self.stretches = []
        if not pieces:
            self.xp = np.array([0.0, 1.0])
            self.yp = np.zeros(2)
            self.sp = np.array([0.0, 1.0])
            return
        xs, ys, ss = [], [], []
        s = 0.0
        for pid, p in pieces:
            x = np.maximum.accumulate(p[:, 0])
            if xs and np.isclose(x[0], xs[-1]) and np.isclose(p[0, 1], ys[-1]):
                x, y = x[1:], p[1:, 1]
                prev = (xs[-1], ys[-1])
            else:
                y = p[:, 1]
                prev = None
            start = s
            for xi, yi in zip(x, y):
                if prev is not None:
                    s += float(np.hypot(xi - prev[0], yi - prev[1]))
                xs.append(float(xi))
                ys.append(float(yi))
                ss.append(s)
                prev = (xi, yi)
            self.stretches.append((pid, start, s))
        self.xp, self.yp, self.sp = np.asarray(xs), np.asarray(ys), np.asarray(ss)

    @classmethod
    def of_geometry(cls, geometry, skip=()) -> "PathAxis":
        return cls(path_pieces(geometry, skip))

    def _slopes(self):
        dx = np.diff(self.xp)
        ds = np.diff(self.sp)
        dy = np.diff(self.yp)
        ok = dx > 0
        first = np.flatnonzero(ok)[0] if ok.any() else None
        last = np.flatnonzero(ok)[-1] if ok.any() else None
        if first is None:
            return (1.0, 0.0), (1.0, 0.0)
        return (ds[first] / dx[first], dy[first] / dx[first]), (ds[last] / dx[last], dy[last] / dx[last])

    def s(self, x) -> np.ndarray:
        """Path coordinate (m) of abscissae x (m)."""
        x = np.asarray(x, float)
        (a0, _), (a1, _) = self._slopes()
        out = np.interp(x, self.xp, self.sp)
        out = np.where(x < self.xp[0], self.sp[0] - (self.xp[0] - x) * a0, out)
        return np.where(x > self.xp[-1], self.sp[-1] + (x - self.xp[-1]) * a1, out)

    def x(self, s) -> np.ndarray:
        """Abscissa (m) of path coordinates s (m): the inverse of :meth:`s` (at a vertical step, its x)."""
        s = np.asarray(s, float)
        (a0, _), (a1, _) = self._slopes()
        out = np.interp(s, self.sp, self.xp)
        out = np.where(s < self.sp[0], self.xp[0] - (self.sp[0] - s) / a0, out)
        return np.where(s > self.sp[-1], self.xp[-1] + (s - self.sp[-1]) / a1, out)

    def bed(self, x) -> np.ndarray:
        """Height (m) of the path at abscissae x (m), continued straight beyond its ends."""
        x = np.asarray(x, float)
        (_, b0), (_, b1) = self._slopes()
        out = np.interp(x, self.xp, self.yp)
        out = np.where(x < self.xp[0], self.yp[0] - (self.xp[0] - x) * b0, out)
        return np.where(x > self.xp[-1], self.yp[-1] + (x - self.xp[-1]) * b1, out)

    @property
    def vertices(self) -> np.ndarray:
        return np.stack([self.xp, self.yp], axis=1)


def path_coordinate(path, px, py) -> np.ndarray:
    """Arc length (m) along the polyline ``path`` (n, 2) of the nearest point to each (px, py)."""
    path = np.asarray(path, float)
    px, py = np.atleast_1d(np.asarray(px, float)), np.atleast_1d(np.asarray(py, float))
    a, b = path[:-1], path[1:]
    d = b - a
    seg_len = np.hypot(d[:, 0], d[:, 1])
    s0 = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    rel = np.stack([px[:, None] - a[None, :, 0], py[:, None] - a[None, :, 1]], axis=-1)   # (P, S, 2)
    u = np.clip((rel * d[None]).sum(-1) / np.maximum(seg_len**2, 1e-300), 0.0, 1.0)
    dist = np.hypot(rel[..., 0] - u * d[None, :, 0], rel[..., 1] - u * d[None, :, 1])
    k = np.argmin(dist, axis=1)
    return s0[k] + u[np.arange(len(px)), k] * seg_len[k]


def _weights(r, m):
    return np.asarray(m, float) if m is not None else np.asarray(r, float) ** 3


# ----------------------------------------------------------------------------------------------
# runout


def centre_of_mass(x, y, m) -> tuple[float, float]:
    """Centre of mass (m) of particles at (x, y) with masses m (kg, or any proportional weights)."""
    m = np.asarray(m, float)
    return float(np.dot(m, x) / m.sum()), float(np.dot(m, y) / m.sum())


def travel_angle(x0, y0, r0, x, y, r, gap_diameters: float = 2.0) -> dict:
    """Travel angle (Heim's ratio) from the released mass (x0, y0, r0) to the deposit (x, y, r), m.

    H (m) is the drop from the highest point of the released mass (the highest grain top) to the
    farthest point of the deposit; L (m) is measured from the crown, the rearmost grain whose top lies
    within one largest diameter of the highest top (a flat-topped column has no single highest grain,
    and its crown is at the back). The farthest point of the deposit is its end
    (:func:`deposit_end`, so a grain bounced ahead does not count) at the bottom of the lowest grain
    within one largest diameter of that end. Returns H, L, H_over_L and the angle in degrees."""
    x0, y0, r0, x, y, r = (np.asarray(a, float) for a in (x0, y0, r0, x, y, r))
    top = y0 + r0
    cand = np.flatnonzero(top >= top.max() - 2.0 * r0.max())
    h = cand[np.argmin(x0[cand])]
    end = deposit_end(x, r, gap_diameters)
    near = np.flatnonzero(((x + r) >= end - 2.0 * r.max()) & ((x - r) <= end))
    tip = near[np.argmin((y - r)[near])]
    H = float(top.max() - (y[tip] - r[tip]))
    L = float(end - x0[h])
    ratio = H / L if L > 0 else None
    return {"H": H, "L": L, "H_over_L": ratio,
            "travel_angle_deg": float(np.degrees(np.arctan2(H, L))) if L > 0 else None}


def runout(x0, y0, r0, x, y, r, path=None, m0=None, m=None) -> dict:
    """Runout of a flow from its released state (x0, y0, r0) to its deposit (x, y, r), all in m.

    * ``front_x``, ``front_x_p99``, ``front_x_deposit`` of the deposit (:func:`front`);
    * ``front_travel``: how far the robust (99th percentile) front moved in x;
    * ``along_path``: how far the robust front moved along ``path`` (a polyline (n, 2), e.g.
      :func:`slope_path`), measured between the nearest path points of the front grains;
      None without a path;
    * the travel angle (:func:`travel_angle`);
    * ``com_dx``, ``com_dy``, ``com_travel``: displacement of the centre of mass (m), weighted by the
      masses m0, m (kg) or by r**3 when they are not given.
    """
    x0, y0, r0, x, y, r = (np.asarray(a, float) for a in (x0, y0, r0, x, y, r))
    out = front(x, r)
    f0 = float(np.percentile(x0 + r0, 99))
    out["front_x_initial"] = f0
    out["front_travel"] = out["front_x_p99"] - f0
    out["along_path"] = None
    if path is not None:
        i0 = int(np.argmin(np.abs(x0 + r0 - f0)))
        i1 = int(np.argmin(np.abs(x + r - out["front_x_p99"])))
        s0 = path_coordinate(path, x0[i0] + r0[i0], y0[i0])[0]
        s1 = path_coordinate(path, x[i1] + r[i1], y[i1])[0]
        out["along_path"] = float(s1 - s0)
    out.update(travel_angle(x0, y0, r0, x, y, r))
    cx0, cy0 = centre_of_mass(x0, y0, _weights(r0, m0))
    cx1, cy1 = centre_of_mass(x, y, _weights(r, m))
    out.update(com_dx=cx1 - cx0, com_dy=cy1 - cy0, com_displacement=float(np.hypot(cx1 - cx0, cy1 - cy0)))
    return out


# ----------------------------------------------------------------------------------------------
# mass-based runout: what a verdict can rest on (no single grain decides it)

QUANTILES = (0.50, 0.90, 0.95, 0.99)
"""Mass fractions of the fronts ``front_q50`` ... ``front_q99``; 0.99 is a handful of grains in a
flow of a few hundred and stays descriptive."""


def mass_quantile(values, weights, q):
    """Mass-weighted quantile(s) q in [0, 1] of ``values`` (m) with ``weights`` (kg, or proportional).

    Each grain's mass sits at its value; after sorting, grain i stands at the cumulative fraction
    (mass of the grains before it + half its own) / total, and q is interpolated linearly between
    grains (the first or last grain's value beyond them). With equal weights this is the usual
    median of an even count (the mean of the middle two)."""
    v, w = np.asarray(values, float), np.asarray(weights, float)
    if len(v) == 0 or not w.sum() > 0:
        return np.full(np.shape(q), np.nan) if np.ndim(q) else float("nan")
    order = np.argsort(v, kind="stable")
    v, w = v[order], w[order]
    cum = (np.cumsum(w) - 0.5 * w) / w.sum()
    out = np.interp(q, cum, v)
    return out if np.ndim(q) else float(out)


def release_origin(axis: "PathAxis", x0, r0, gate=None) -> float:
    """Path coordinate s0 (m) the runout is measured from: the foot (lower end) of the released gate
    ``gate`` (vertices (n, 2)), else the initial front, the farthest edge max(x0 + r0) of the released
    grains (a friction drop, or no release)."""
    if gate is not None:
        g = np.asarray(gate, float)
        return float(axis.s(g[int(np.argmin(g[:, 1])), 0]))
    return float(axis.s(float(np.max(np.asarray(x0, float) + np.asarray(r0, float)))))


def mass_runout(axis: "PathAxis", origin: float, x, y, r, m, x0, y0, r0, start=None, start_m=None) -> dict:
    """Runout of the deposited mass (SI units), every distance along ``axis`` from ``origin`` (m).

    ``x, y, r, m``: the deposited grains (in the domain at the end; m in kg); ``x0, y0, r0``: every
    released grain at the start; ``start``: (x, y) at the start of the deposited grains, in their
    order (for the centre of mass of the same mass; default the released grains with ``start_m``).

    * ``front_q50``, ``front_q90``, ``front_q95``, ``front_q99``: s below which that fraction of the
      deposited mass lies (:func:`mass_quantile` of the grain centres' s), minus ``origin``;
    * ``com_travel``: how far the centre of mass of the deposited grains moved along the path: the
      mass mean of s at the end minus the same grains' at the start;
    * ``com_h_over_l``: drop of that centre of mass over its horizontal travel (the energy line: mu for
      a rigid block sliding from rest to rest);
    * ``h_over_l`` (Heim's ratio) = ``H_q95`` / ``L_q95``: the drop from the top of the released mass
      (its highest grain top) to the bed under the q95 front, over the horizontal distance from the
      rear of the released mass (the back of its rearmost grain: on a slope its uphill end, against a
      back wall the wall) to that front; ``travel_angle`` = atan(h_over_l) in degrees. (The rear, not
      the x of the highest grain: on a flat-topped column that grain may sit anywhere along the top,
      and L would jump by the column's width from one packing to the next);
    * ``deposit_length``: s of the q95 front minus s of the q05 one (the extent of 90 % of the mass);
    * ``mass_behind_release``: fraction of the deposited mass with s < ``origin``; with more than one
      stretch in ``axis.stretches``, ``mass_fraction:<id>``: the fraction ahead of the release on each
      stretch (the mass beyond the path's ends counts to its first or last stretch)."""
    x, y, r, m = (np.asarray(a, float) for a in (x, y, r, m))
    x0, y0, r0 = (np.asarray(a, float) for a in (x0, y0, r0))
    out = {}
    if len(x) == 0:
        return out
    s = axis.s(x)
    qs = mass_quantile(s, m, np.asarray(QUANTILES + (0.05,)))
    for q, v in zip(QUANTILES, qs):
        out[f"front_q{round(100 * q)}"] = float(v - origin)
    s95, s05 = float(qs[2]), float(qs[-1])
    out["deposit_length"] = s95 - s05
    if start is not None:
        sx, sy = (np.asarray(a, float) for a in start)
        sm = m
    else:
        sx, sy = x0, y0
        sm = np.asarray(start_m, float) if start_m is not None else r0**3
    out["com_travel"] = float(np.dot(m, s) / m.sum() - np.dot(sm, axis.s(sx)) / sm.sum())
    cx0, cy0 = centre_of_mass(sx, sy, sm)
    cx1, cy1 = centre_of_mass(x, y, m)
    out["com_h_over_l"] = float((cy0 - cy1) / (cx1 - cx0)) if cx1 - cx0 > 0 else None
    x_tip = float(axis.x(s95))
    H = float((y0 + r0).max() - axis.bed(x_tip))
    L = x_tip - float((x0 - r0).min())
    out.update(H_q95=H, L_q95=L, h_over_l=H / L if L > 0 else None,
               travel_angle=float(np.degrees(np.arctan2(H, L))) if L > 0 else None)
    total = m.sum()
    ahead = s >= origin
    out["mass_behind_release"] = float(m[~ahead].sum() / total)
    if len(axis.stretches) > 1:
        bounds = [b for _, _, b in axis.stretches[:-1]]
        k = np.searchsorted(np.asarray(bounds), s, side="right")
        for j, (pid, _, _) in enumerate(axis.stretches):
            out[f"mass_fraction:{pid}"] = float(m[ahead & (k == j)].sum() / total)
    return out


def mass_distribution(axis: "PathAxis", origin: float, x, m, edges) -> np.ndarray:
    """Fraction of the mass m of grains at abscissae x (m) in each bin of path coordinate s - origin
    between ``edges`` (m); mass outside the edges is not counted."""
    s = axis.s(np.asarray(x, float)) - origin
    hist, _ = np.histogram(s, bins=np.asarray(edges, float), weights=np.asarray(m, float))
    total = float(np.sum(m))
    return hist / total if total > 0 else hist


# ----------------------------------------------------------------------------------------------
# deposit


def depth_profile(x, y, r, bed=0.0, bin_width=None, diameters: float = 3.0, head: float = 0.2,
                  tail: float = 0.2, gap_diameters: float = 2.0, origin=None, min_solid: float = 0.5) -> dict:
    """Deposit depth profile h(x) (m) on bins of ``diameters`` mean diameters (or ``bin_width`` m).

    h of a bin is the largest height of a grain's top above the bed under it (y + r - bed(x), grains
    binned by centre; ``bed``: a number, a callable x -> y or a polyline (n, 2), m); an empty bin has
    h = 0. A bin is
    *in the deposit* when the grains centred in it hold a solid thickness sum(pi r^2) / bin width of at
    least ``min_solid`` mean diameters (half a diameter: a full layer of touching grains holds pi/4 of
    one), so isolated grains and thin scatters are not deposit, wherever they lie. ``area`` (m^2,
    volume per unit width) is the sum of h x bin width over the deposit's bins, ``final_height`` and
    ``depth_max`` the largest h among them, ``depth_mean`` their mean h. Along the deposit, by
    cumulative area from the rear, the *tail* holds the first ``tail`` fraction, the *head* the last
    ``head`` fraction, the *body* the rest. Returns the bin ``edges`` and ``centres``, ``h``, ``solid``
    (m), a ``part`` label per bin (tail | body | head | outside), the boundaries ``x_rear`` (the rear
    of the grains, min x - r), ``x_tail_end``, ``x_head_start``, ``x_front`` (:func:`deposit_end`,
    descriptive). ``origin`` (m, at or behind the rear) fixes where the bins start, so several
    deposits share bins."""
    x, y, r = (np.asarray(a, float) for a in (x, y, r))
    w = float(bin_width) if bin_width else diameters * 2.0 * float(r.mean())
    x_rear = float((x - r).min())
    x_front = deposit_end(x, r, gap_diameters)
    x0 = x_rear if origin is None else min(float(origin), x_rear)
    nb = max(int(np.ceil(((x + r).max() - x0) / w - 1e-9)), 1)
    edges = x0 + w * np.arange(nb + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    k = np.clip(((x - x0) / w).astype(int), 0, nb - 1)
    top = np.full(nb, -np.inf)
    # each grain's top above the bed under it, not under the bin's centre: a bin across a step of
    # the terrain would otherwise measure the step's height as depth
    np.maximum.at(top, k, y + r - _bed_at(bed, x))
    h = np.maximum(np.where(np.isfinite(top), top, 0.0), 0.0)
    solid = np.bincount(k, np.pi * r * r, minlength=nb) / w
    inside = solid >= min_solid * 2.0 * float(r.mean())
    area_bins = np.where(inside, h * w, 0.0)
    area = float(area_bins.sum())
    cum = np.concatenate([[0.0], np.cumsum(area_bins)])
    x_tail_end = float(np.interp(tail * area, cum, edges)) if area > 0 else x_rear
    x_tail_end = max(x_tail_end, x_rear)
    x_head_start = float(np.interp((1.0 - head) * area, cum, edges)) if area > 0 else x_front
    part = np.where(~inside, "outside",
                    np.where(centres < x_tail_end, "tail", np.where(centres > x_head_start, "head", "body")))
    depth_max = float(h[inside].max()) if inside.any() else 0.0
    return {"edges": edges, "centres": centres, "h": h, "solid": solid, "part": part.tolist(), "bin_width": w,
            "x_rear": x_rear, "x_tail_end": x_tail_end, "x_head_start": x_head_start,
            "x_front": x_front, "area": area, "final_height": depth_max, "depth_max": depth_max,
            "depth_mean": float(h[inside].mean()) if inside.any() else 0.0}


# ----------------------------------------------------------------------------------------------
# velocity profiles


def velocity_profile(x, y, r, vx, vy, station: float, half_width=None, bed=0.0, layer=None) -> dict:
    """Velocity (m/s) against height above the bed (m) at one station x = ``station`` (m).

    Grains with |x - station| <= ``half_width`` (default two mean diameters) are sorted into layers of
    ``layer`` m (default one mean diameter) by the height of their centre above the bed; each layer
    gives its mean vx, mean speed and grain count. Empty layers are left out."""
    x, y, r, vx, vy = (np.asarray(a, float) for a in (x, y, r, vx, vy))
    d = 2.0 * float(r.mean()) if len(r) else 1.0
    half_width = 2.0 * d if half_width is None else half_width
    layer = d if layer is None else layer
    sel = np.abs(x - station) <= half_width
    z = y[sel] - _bed_at(bed, np.array([station]))[0]
    empty = {"station": float(station), "z": np.zeros(0), "vx": np.zeros(0), "speed": np.zeros(0),
             "count": np.zeros(0, dtype=int)}
    if not sel.any():
        return empty
    k = np.floor(np.maximum(z, 0.0) / layer).astype(int)
    n = k.max() + 1
    cnt = np.bincount(k, minlength=n)
    svx = np.bincount(k, vx[sel], minlength=n)
    ssp = np.bincount(k, np.hypot(vx[sel], vy[sel]), minlength=n)
    keep = cnt > 0
    return {"station": float(station), "z": ((np.arange(n) + 0.5) * layer)[keep],
            "vx": svx[keep] / cnt[keep], "speed": ssp[keep] / cnt[keep], "count": cnt[keep]}


# ----------------------------------------------------------------------------------------------
# segregation


def segregation(x, y, r, bed=0.0, bin_width=None, diameters: float = 3.0, gap_diameters: float = 2.0) -> dict:
    """Size segregation of a deposit (radii in m).

    Vertical: each grain's relative height is the height of its centre above the bed over the local
    depth h(x) of its bin (:func:`depth_profile`); ``r_upper`` / ``r_lower`` are the mean radii of the
    grains in the upper / lower third, ``upper_over_lower`` their ratio (> 1: large grains on top, as
    in inverse grading). Horizontal: along the continuous deposit (rear to :func:`deposit_end`),
    ``r_front`` / ``r_tail`` are the mean radii in the front / rear third of its length,
    ``front_over_tail`` their ratio (> 1: large grains carried to the front)."""
    x, y, r = (np.asarray(a, float) for a in (x, y, r))
    prof = depth_profile(x, y, r, bed=bed, bin_width=bin_width, diameters=diameters,
                         gap_diameters=gap_diameters)
    w, edges = prof["bin_width"], prof["edges"]
    k = np.clip(((x - edges[0]) / w).astype(int), 0, len(prof["h"]) - 1)
    depth = prof["h"][k]
    zeta = (y - _bed_at(bed, x)) / np.where(depth > 0, depth, np.nan)
    upper, lower = zeta > 2.0 / 3.0, zeta < 1.0 / 3.0
    x_rear, x_front = prof["x_rear"], prof["x_front"]
    third = (x_front - x_rear) / 3.0
    front_sel = (x >= x_front - third) & (x <= x_front)
    tail_sel = x <= x_rear + third

    def mean(sel):
        return float(r[sel].mean()) if sel.any() else None

    def ratio(a, b):
        return a / b if a is not None and b else None

    ru, rl, rf, rt = mean(upper), mean(lower), mean(front_sel), mean(tail_sel)
    return {"r_upper": ru, "r_lower": rl, "upper_over_lower": ratio(ru, rl),
            "r_front": rf, "r_tail": rt, "front_over_tail": ratio(rf, rt)}


# ----------------------------------------------------------------------------------------------
# energy


def kinetic_energy(m, inertia, vx, vy, omega) -> dict:
    """Translational and rotational kinetic energy (J) of grains of mass m (kg), moment of inertia
    ``inertia`` (kg m^2), velocity (vx, vy) (m/s) and spin omega (rad/s)."""
    m, inertia, vx, vy, omega = (np.asarray(a, float) for a in (m, inertia, vx, vy, omega))
    tr = 0.5 * float(np.dot(m, vx * vx + vy * vy))
    rot = 0.5 * float(np.dot(inertia, omega * omega))
    return {"translational": tr, "rotational": rot, "total": tr + rot}


def time_to_rest(t, kinetic, fraction: float = 0.01):
    """Time (s) after the kinetic-energy peak from which the kinetic energy (J) stays below
    ``fraction`` of its peak; None if it never settles there within the series."""
    t, ke = np.asarray(t, float), np.asarray(kinetic, float)
    if len(ke) == 0 or not np.isfinite(ke).any() or np.nanmax(ke) <= 0:
        return None
    ip = int(np.nanargmax(ke))
    above = np.flatnonzero(ke[ip:] >= fraction * ke[ip])
    last = ip + above[-1]
    return float(t[last + 1]) if last + 1 < len(t) else None


def energy_summary(t, kinetic, fraction: float = 0.01) -> dict:
    """Peak kinetic energy (J), its time (s) and the time to rest (s, :func:`time_to_rest`)."""
    t, ke = np.asarray(t, float), np.asarray(kinetic, float)
    if len(ke) == 0:
        return {"kinetic_peak": None, "t_kinetic_peak": None, "time_to_rest": None}
    ip = int(np.nanargmax(ke))
    return {"kinetic_peak": float(ke[ip]), "t_kinetic_peak": float(t[ip]),
            "time_to_rest": time_to_rest(t, ke, fraction)}


def potential_energy_released(m, y0, y1, gravity=(0.0, -9.81), x0=None, x1=None) -> float:
    """Gravitational potential energy (J) released when grains of mass m (kg) move from height y0
    to y1 (m): sum of m * g * (y0 - y1) for gravity (0, -g) (m/s^2); with x0, x1 a general gravity
    vector counts its x part too."""
    m, y0, y1 = (np.asarray(a, float) for a in (m, y0, y1))
    gx, gy = gravity
    e = -gy * np.dot(m, y0 - y1)
    if x0 is not None and x1 is not None and gx:
        e += -gx * np.dot(m, np.asarray(x0, float) - np.asarray(x1, float))
    return float(e)
