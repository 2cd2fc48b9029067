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


def slope_path(geometry) -> np.ndarray | None:
    """The path the flow follows (m), vertices (n, 2) ordered by x: the slope curves chained in x;
    a scene without curves (a column on a floor) uses its walls gentler than 45 degrees. None when
    there is neither."""
    pieces = [geometry.polyline(c.id) for c in geometry.info if c.kind != "wall"]
    if not pieces:
        for c in geometry.info:
            pl = geometry.polyline(c.id)
            d = pl[-1] - pl[0]
            if abs(d[1]) <= abs(d[0]):
                pieces.append(pl)
    if not pieces:
        return None
    pieces = [p if p[0, 0] <= p[-1, 0] else p[::-1] for p in pieces]
    pieces.sort(key=lambda p: p[0, 0])
    pts = [pieces[0]]
    for p in pieces[1:]:
        pts.append(p[1:] if np.allclose(p[0], pts[-1][-1]) else p)
    return np.vstack(pts)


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
    out.update(com_dx=cx1 - cx0, com_dy=cy1 - cy0, com_travel=float(np.hypot(cx1 - cx0, cy1 - cy0)))
    return out


# ----------------------------------------------------------------------------------------------
# deposit


def depth_profile(x, y, r, bed=0.0, bin_width=None, diameters: float = 3.0, head: float = 0.2,
                  tail: float = 0.2, gap_diameters: float = 2.0, origin=None) -> dict:
    """Deposit depth profile h(x) (m) on bins of ``diameters`` mean diameters (or ``bin_width`` m).

    h of a bin is the top of its highest grain (y + r, grains binned by centre) above the bed
    (``bed``: a number, a callable x -> y or a polyline (n, 2), m); an empty bin has h = 0. The
    deposit runs from its rear (min x - r) to :func:`deposit_end`; along it, by cumulative area
    (volume per unit width, m^2) from the rear, the *tail* holds the first ``tail`` fraction, the
    *head* the last ``head`` fraction, the *body* the rest. Returns the bin ``edges`` and ``centres``,
    ``h``, a ``part`` label per bin (tail | body | head | outside), the boundaries ``x_rear``,
    ``x_tail_end``, ``x_head_start``, ``x_front``, the ``area`` (m^2) and ``final_height`` = max h.
    ``origin`` (m, at or behind the rear) fixes where the bins start, so several deposits share bins."""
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
    np.maximum.at(top, k, y + r)
    h = np.where(np.isfinite(top), top - _bed_at(bed, centres), 0.0)
    h = np.maximum(h, 0.0)
    inside = (edges[1:] > x_rear) & (centres <= x_front)
    area_bins = np.where(inside, h * w, 0.0)
    area = float(area_bins.sum())
    cum = np.concatenate([[0.0], np.cumsum(area_bins)])
    x_tail_end = float(np.interp(tail * area, cum, edges)) if area > 0 else x_rear
    x_tail_end = max(x_tail_end, x_rear)
    x_head_start = float(np.interp((1.0 - head) * area, cum, edges)) if area > 0 else x_front
    part = np.where(~inside, "outside",
                    np.where(centres < x_tail_end, "tail", np.where(centres > x_head_start, "head", "body")))
    return {"edges": edges, "centres": centres, "h": h, "part": part.tolist(), "bin_width": w,
            "x_rear": x_rear, "x_tail_end": x_tail_end, "x_head_start": x_head_start,
            "x_front": x_front, "area": area, "final_height": float(h[inside].max() if inside.any() else 0.0)}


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
