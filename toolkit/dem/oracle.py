"""The contact law in plain NumPy, all pairs O(N^2): the oracle the numba kernels are tested against.

Slow and obvious on purpose: dense pair matrices, no lists, no cells. Same model as law.py
(see toolkit.physics): linear spring-dashpot normal force (clipped at zero with no_tension),
Cundall's incremental tangential spring capped by Coulomb friction, rolling resistance as a constant
torque or an elastic-plastic spring-dashpot (``epsd``).
"""
from __future__ import annotations

import numpy as np


def _law(delta, vn, vt, meff, shear, kn, kt, c0, mu, no_tension, dt):
    fn = kn * delta + c0 * np.sqrt(meff) * vn
    if no_tension:
        fn = np.maximum(fn, 0.0)
    shear = shear + vt * dt
    ft = -kt * shear
    fmax = mu * np.maximum(fn, 0.0)
    slip = np.abs(ft) > fmax
    ft = np.where(slip, np.sign(ft) * fmax, ft)
    shear = np.where(slip, -ft / kt if kt > 0 else 0.0, shear)
    return fn, ft, shear


def _rolling(wrel, fn, reff, mur, dt, inv_inertia_sum):
    m = np.minimum(mur * reff * np.abs(fn), np.abs(wrel) / (dt * inv_inertia_sum))
    return -np.sign(wrel) * np.where(mur > 0, m, 0.0)


def _rocking_inverse(invm, invi, r):
    return invi * invm / (invm + r * r * invi)


def _spring(mk, wrel, fn, reff, mur, kr, cr, dt):
    """The epsd rolling torque on the first body and the new spring (Ai et al. 2011, model C)."""
    mk = mk - kr * wrel * dt
    cap = mur * reff * np.maximum(fn, 0.0)
    full = np.abs(mk) >= cap
    mk = np.where(full, np.sign(mk) * cap, mk)
    return np.where(full, mk, mk - cr * wrel), mk


def pair_forces(x, y, vx, vy, w, r, invm, invi, shear, kn, kt, c0, mu, mur, no_tension, dt, roll=None,
                krf=1.0, etar=0.0):
    """Forces (N), torques (N m) and the new tangential springs of all particle pairs (and, given
    ``roll``, the epsd rolling springs: then ``(fx, fy, tq, shear, roll)``).

    shear: (N, N) matrix, entry [i, j] for i < j is the pair's spring (m); roll likewise the rolling
    spring (N m, the torque on i)."""
    n = len(x)
    i, j = np.triu_indices(n, 1)
    dx, dy = x[j] - x[i], y[j] - y[i]
    d = np.hypot(dx, dy)
    rs = r[i] + r[j]
    touch = d < rs
    i, j, dx, dy, d, rs = i[touch], j[touch], dx[touch], dy[touch], d[touch], rs[touch]
    nx, ny = dx / d, dy / d
    dvx, dvy = vx[i] - vx[j], vy[i] - vy[j]
    vn = dvx * nx + dvy * ny
    delta = rs - d
    ai, aj = r[i] - 0.5 * delta, r[j] - 0.5 * delta  # arms to the middle of the overlap
    vt = -dvx * ny + dvy * nx + w[i] * ai + w[j] * aj
    meff = 1.0 / (invm[i] + invm[j])
    fn, ft, s = _law(delta, vn, vt, meff, shear[i, j], kn, kt, c0, mu, no_tension, dt)
    new = np.zeros_like(shear)
    new[i, j] = s
    fxi, fyi = -fn * nx - ft * ny, -fn * ny + ft * nx
    fx, fy, tq = np.zeros(n), np.zeros(n), np.zeros(n)
    np.add.at(fx, i, fxi)
    np.add.at(fy, i, fyi)
    np.add.at(fx, j, -fxi)
    np.add.at(fy, j, -fyi)
    reff = r[i] * r[j] / rs
    if roll is not None:
        kr = krf * kt * reff**2
        cr = etar * 2.0 * np.sqrt(kr / (_rocking_inverse(invm[i], invi[i], r[i])
                                        + _rocking_inverse(invm[j], invi[j], r[j])))
        m, mk = _spring(roll[i, j], w[i] - w[j], fn, reff, mur, kr, cr, dt)
        new_roll = np.zeros_like(roll)
        new_roll[i, j] = mk
    else:
        m = _rolling(w[i] - w[j], fn, reff, mur, dt, invi[i] + invi[j]) if mur > 0 else 0.0 * fn
    np.add.at(tq, i, ai * ft + m)
    np.add.at(tq, j, aj * ft - m)
    return (fx, fy, tq, new) if roll is None else (fx, fy, tq, new, new_roll)


def wall_forces(x, y, vx, vy, w, r, invm, invi, seg, seg_mu, vert, vert_mu, vert_segs, seg_vert, shear,
                kn, kt, c0, mur, no_tension, dt, roll=None, krf=1.0, etar=0.0):
    """Forces of all particle-wall features: faces (segment interiors), then vertices.

    shear: (N, S + V) matrix of the springs; vert_segs[v]: segments meeting at vertex v; roll (same
    shape): the epsd rolling springs (N m), returned last when given."""
    n, nseg = len(x), len(seg)
    fx, fy, tq = np.zeros(n), np.zeros(n), np.zeros(n)
    new = np.zeros_like(shear)
    new_roll = None if roll is None else np.zeros_like(roll)
    px = np.stack([x, y], axis=1)
    feats = []
    us = []
    for s in range(nseg):
        a, b = seg[s, :2], seg[s, 2:]
        e = b - a
        u = ((px - a) @ e) / (e @ e)
        us.append(u)
        inside = (u > 0) & (u < 1)
        feats.append((s, a + np.clip(u, 0, 1)[:, None] * e, inside, seg_mu[s]))
    for v in range(len(vert)):
        ok = np.ones(n, dtype=bool) if vert_segs[v] else np.zeros(n, dtype=bool)
        for s in vert_segs[v]:
            ok &= (us[s] <= 0) if seg_vert[s, 0] == v else (us[s] >= 1)
        feats.append((nseg + v, np.broadcast_to(vert[v], px.shape), ok, vert_mu[v]))
    for f, c, ok, mu in feats:
        d = np.hypot(*(c - px).T)
        touch = ok & (d < r)
        k = np.flatnonzero(touch)
        if len(k) == 0:
            continue
        nx, ny = (c[k, 0] - x[k]) / d[k], (c[k, 1] - y[k]) / d[k]
        vn = vx[k] * nx + vy[k] * ny
        arm = r[k] - 0.5 * (r[k] - d[k])
        vt = -vx[k] * ny + vy[k] * nx + w[k] * arm
        fn, ft, s = _law(r[k] - d[k], vn, vt, 1.0 / invm[k], shear[k, f], kn, kt, c0, mu, no_tension, dt)
        new[k, f] = s
        fx[k] += -fn * nx - ft * ny
        fy[k] += -fn * ny + ft * nx
        if roll is not None:
            kr = krf * kt * r[k] ** 2
            cr = etar * 2.0 * np.sqrt(kr / _rocking_inverse(invm[k], invi[k], r[k]))
            m, mk = _spring(roll[k, f], w[k], fn, r[k], mur, kr, cr, dt)
            new_roll[k, f] = mk
        else:
            m = _rolling(w[k], fn, r[k], mur, dt, invi[k]) if mur > 0 else 0.0
        tq[k] += arm * ft + m
    return (fx, fy, tq, new) if roll is None else (fx, fy, tq, new, new_roll)
