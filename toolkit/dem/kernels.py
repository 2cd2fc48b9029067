"""Numba kernels of the reference 2D DEM: arrays in, arrays out, no Python objects.

The contact law is the one stated in :mod:`toolkit.physics` (linear spring-dashpot, Cundall's
incremental tangential spring with a Coulomb cap, rolling resistance as a constant torque or an
elastic-plastic spring-dashpot); time integration is the
explicit central-difference (leapfrog) scheme of dynamic relaxation: velocities live at half steps.

Contact detection: at each list build the live particles are ordered by cell -- a stable counting
sort by *line* (a column of cells, or a row, whichever axis the grains span more of), then by cell
along the line -- which keeps the previous order where nothing moved, so the sort costs O(N). Each
particle is checked against the later ones of its own cell and the next cell of its line, and three
cells of the next line -- every pair once, no search, memory O(N + lines). Cells are as wide as the
largest diameter plus a skin and the result is a Verlet list of pairs closer than r_i + r_j + skin,
rebuilt only when some particle has moved more than skin/2. So a wide size range (rmax/rmin = 10,
about a hundred small grains per cell) costs more at a rebuild but not at every step. A pair is
listed under its owner, the particle that comes first in the order; its tangential spring does not
depend on which one owns it, so springs carry over by looking a pair up under either particle.

Threads without races, and without any dependence of the result on their number: the lines are
cut into up to MAX_STRIPS strips of about equal particle count, at least one line wide, so a pair
joins a strip to itself or to the next one. The contact pass runs the even strips in parallel, then
the odd ones: no two threads ever add to the same particle, each particle's forces are summed in
the same order whatever the thread count, and the pair list needs no extra per-pair storage. The
odd pass also takes the leapfrog step of the grains whose forces are then complete, so a step is
two parallel regions, and each thread steps grains it has just summed (:func:`contact_pass`). The
runs of strips are cut by measured work, not by count (:func:`strip_work`), and the line passes of
a list build by particle count: the lines above a collapsing column and beyond its front are empty.
Measured against the alternatives on one thread (CPU time of the pair pass, column collapse, this
2-core machine): 95 / 827 us at N = 1.1e4 / 9.7e4 with strips; per-thread force buffers 106 / 1020
us (+11 / +23 %: zeroing and reducing 24 B per particle and thread, which grows with the threads
and breaks bit-identity), a full (gather) list 127 / 1105 us (+34 %: every pair computed twice,
and each spring stored twice). Each strip is summed on its own, so the contact pass hands each
thread a run of strips of one colour: one call per thread, not per strip (a call costs ~0.3 us in
reference counts). Every sum over particles (energies, counters) is taken per strip or per fixed
chunk of CHUNK particles and then added up in order, and each failure is recorded where it happens
(ending its strip's pass, not the others') and reported after the loop: 1 thread and N threads give
bit-identical states. A prange body has
one exit (numba would run it serially otherwise).

Spatial ordering: every ``I_SORT_EVERY`` builds the particle arrays themselves are permuted into
the cell order, so a strip's grains and their partners lie close in memory; the particles' ids
travel with them and every output is given back in input order (:meth:`Simulation.particles`).

Walls are faces (segment interiors) and vertices (segment ends, shared at joints). A particle gets a
vertex contact only when the vertex is the nearest point of every active segment meeting there, so a
joint gives exactly one contact: a face or its vertex, never both, and no concave-kink snag.
"""
from __future__ import annotations

import math

import numpy as np
from numba import prange

from .jit import inline_kernel, kernel, parallel_kernel
from .layout import (BAD_ENERGY, BAD_NAN, BAD_OVERLAP, BAD_TUNNEL, CHUNK, CNT_P, CNT_W, CONTACTS, CROSS, C_BAD,
                     C_FACE, D_ELASTIC, D_ELOST, D_KE, D_KEROT, D_LOST, D_MAXOV, D_NEED, D_NPAIRS, D_NWALL, D_PE,
                     D_REBUILDS, D_SORTS, D_STEPS, D_WHAT, D_WHO, FX, FY, GROW_PAIRS, GROW_WALLS, ID, INVI, INVM,
                     I_AXIS, I_NCX, I_NCY, I_NLINE, I_NRANK, I_NSEG, I_NSTRIP, I_SORT_EVERY, I_THREADS, I_WNCX,
                     I_WNCY, MAX_STRIPS, NC_ACC, NROWS, NSACC_CLEAR, OK, OLD_RANK, ORDER, PREV, P_ALPHA, P_C0,
                     P_CELL, P_DT, P_EPSD, P_EREF, P_ETAR, P_ETOL, P_GX, P_GY, P_KN, P_KRF, P_KT, P_MAXOV, P_MU, P_MUR, P_NOTENSION,
                     P_ROTATION, P_SKIN, P_WCELL, P_WXMIN, P_WYMIN, P_XMAX, P_XMIN, P_YMAX, P_YMIN, R, RANK, S_BAD,
                     S_ELASTIC, S_ELOST, S_KE, S_KEROT, S_LOST, S_MAXOV, S_PE, S_REBUILD, S_STATUS, S_TOUCH, S_WHAT,
                     S_WHO, S_WORST, TQ, VX, VY, W, X, X0, Y, Y0)


# ---------------------------------------------------------------------------------------------
# the contact law, shared by particle pairs and walls


@kernel
def contact_law(delta, vn, vt, meff, shear, kn, kt, c0, mu, no_tension, dt):
    """Normal and tangential force (N) of one contact, and the updated tangential spring (m).

    delta: overlap (m); vn: approach speed (m/s); vt: sliding speed of the first body's contact point
    relative to the second's, along t (m/s); shear: the spring's stretch so far (m)."""
    fn = kn * delta
    if c0 > 0.0:
        fn += c0 * math.sqrt(meff) * vn
    if no_tension and fn < 0.0:
        fn = 0.0
    shear += vt * dt
    ft = -kt * shear
    fmax = mu * fn if fn > 0.0 else 0.0  # Coulomb: no friction while the dashpot pulls (mu*max(Fn, 0))
    if abs(ft) > fmax:
        ft = fmax if ft > 0.0 else -fmax
        shear = -ft / kt if kt > 0.0 else 0.0
    return fn, ft, shear


@kernel
def rolling_torque(wrel, fn, reff, mur, dt, inv_inertia_sum):
    """Constant rolling-resistance torque (N m) on the first body, opposing the relative spin wrel,
    clipped to what stops the relative spin within the step (so it never reverses it)."""
    if mur <= 0.0 or wrel == 0.0:
        return 0.0
    m = mur * reff * abs(fn)
    stop = abs(wrel) / (dt * inv_inertia_sum)
    if m > stop:
        m = stop
    return -m if wrel > 0.0 else m


@kernel
def rolling_spring(mk, wrel, fn, reff, mur, kr, cr, dt):
    """Elastic-plastic spring-dashpot rolling torque (N m) on the first body and the spring's new
    torque (N m) (Iwashita & Oda 1998; Ai et al. 2011, model C).

    The spring mk turns against the relative rotation of the step, wrel*dt (rad), with stiffness kr
    (N m/rad) and is capped at mu_r*r_eff*max(Fn, 0): a grain stands on a slope below the cap and rolls
    at it. The dashpot cr (N m s) acts only below the cap (off at full mobilisation, where the torque
    is the slider's)."""
    mk -= kr * wrel * dt
    cap = mur * reff * fn if fn > 0.0 else 0.0
    if abs(mk) >= cap:
        mk = cap if mk > 0.0 else -cap
        return mk, mk
    return mk - cr * wrel, mk


@kernel
def rocking_inverse_inertia(invm, invi, r):
    """1 / (I + m r^2) (1/(kg m^2)): a grain's inverse inertia about its contact point, from 1/m, 1/I
    and r; 0 for a grain that cannot move."""
    den = invm + r * r * invi
    return invi * invm / den if den > 0.0 else 0.0


@kernel
def rolling_dashpot(kr, etar, irinv):
    """Rolling dashpot cr (N m s) at ratio etar of critical, 2*sqrt(I_r kr), with 1/I_r = irinv the
    sum of the grains' rocking inverse inertias (Ai et al. 2011)."""
    if etar <= 0.0 or irinv <= 0.0:
        return 0.0
    return etar * 2.0 * math.sqrt(kr / irinv)


# ---------------------------------------------------------------------------------------------
# forces

# Indices in the hot loops are unsigned: numba then skips the negative-index wraparound test on
# every array access, which was a third of the pair loop (76 against 115 us for 10^4 grains).
U = np.uint64


@kernel
def fail(sacc, sn, status, who, what, maxov):
    """Record why strip sn failed (the first failure of a strip is kept); returns the status."""
    if sacc[sn, S_STATUS] == OK:
        sacc[sn, S_STATUS] = status
        sacc[sn, S_WHO] = who
        sacc[sn, S_WHAT] = what
        sacc[sn, S_MAXOV] = maxov
    return status


@kernel
def strip_pairs(t0, t1, colour, strip_start, state, alive, iw, pp_start, pp_j, pp_s, pp_m, prm, sacc):
    """Add the forces and torques of the listed pairs owned by the strips 2t + colour, t0 <= t < t1,
    strip by strip; returns the status of the first strip that failed. A failure ends its strip's
    pass, not the others': what was summed then depends on the strip alone, not on how the strips
    were shared out.

    Sums each strip's elastic energy (J) into its row of sacc and records its largest overlap ratio
    (and who, if too large)."""
    order, ncontact = iw[ORDER], iw[NC_ACC]
    x, y, vx, vy, w, r = state[X], state[Y], state[VX], state[VY], state[W], state[R]
    invm, invi = state[INVM], state[INVI]
    fx, fy, tq = state[FX], state[FY], state[TQ]
    dt, kn, kt, c0, mu, mur = prm[P_DT], prm[P_KN], prm[P_KT], prm[P_C0], prm[P_MU], prm[P_MUR]
    epsd, krf, etar = prm[P_EPSD] > 0.0, prm[P_KRF], prm[P_ETAR]
    ids = iw[ID]
    no_tension = prm[P_NOTENSION] > 0.0
    rotation = prm[P_ROTATION] > 0.0
    maxov = prm[P_MAXOV]
    status = OK
    for t in range(t0, t1):
        sn = 2 * t + colour
        elastic = 0.0
        worst = 0.0
        touch = 0
        bad = False
        for q in range(U(strip_start[sn]), U(strip_start[sn + 1])):
            if bad:
                break
            i = U(order[q])
            if not alive[i]:
                continue
            for k in range(U(pp_start[q]), U(pp_start[q + 1])):
                j = U(pp_j[k])
                if not alive[j]:
                    continue
                dx = x[j] - x[i]
                dy = y[j] - y[i]
                rs = r[i] + r[j]
                d2 = dx * dx + dy * dy
                if d2 >= rs * rs:
                    pp_s[k] = 0.0  # contact lost: the tangential spring starts afresh next time
                    pp_m[k] = 0.0  # and so does the rolling one
                    continue
                d = math.sqrt(d2)
                nx = dx / d
                ny = dy / d
                delta = rs - d
                ratio = delta / min(r[i], r[j])
                if ratio > worst:
                    worst = ratio
                    if ratio > maxov:
                        status = fail(sacc, sn, BAD_OVERLAP, i, j, ratio)
                        bad = True
                        break
                dvx = vx[i] - vx[j]
                dvy = vy[i] - vy[j]
                vn = dvx * nx + dvy * ny
                vt = -dvx * ny + dvy * nx
                if rotation:
                    # the contact point is the middle of the overlap (as in YADE and LIGGGHTS): arms r - delta/2
                    ai = r[i] - 0.5 * delta
                    aj = r[j] - 0.5 * delta
                    vt += w[i] * ai + w[j] * aj
                meff = 1.0 / (invm[i] + invm[j])
                fn, ft, s = contact_law(delta, vn, vt, meff, pp_s[k], kn, kt, c0, mu, no_tension, dt)
                pp_s[k] = s
                # force on i: -fn n + ft t, with t = (-ny, nx); on j the opposite
                fxi = -fn * nx - ft * ny
                fyi = -fn * ny + ft * nx
                fx[i] += fxi
                fy[i] += fyi
                fx[j] -= fxi
                fy[j] -= fyi
                if rotation:
                    tq[i] += ai * ft
                    tq[j] += aj * ft
                    if mur > 0.0:
                        reff = r[i] * r[j] / rs
                        if epsd:
                            # the spring is kept as the torque on the grain of lower id, so it does not
                            # depend on which grain owns the pair in the list (owners change at rebuilds)
                            sg = 1.0 if ids[i] < ids[j] else -1.0
                            kr = krf * kt * reff * reff
                            cr = 0.0
                            if etar > 0.0:  # the two divisions stay off the hot path without a dashpot
                                cr = rolling_dashpot(kr, etar, rocking_inverse_inertia(invm[i], invi[i], r[i])
                                                     + rocking_inverse_inertia(invm[j], invi[j], r[j]))
                            m, mk = rolling_spring(sg * pp_m[k], w[i] - w[j], fn, reff, mur, kr, cr, dt)
                            pp_m[k] = sg * mk
                            if kr > 0.0:
                                elastic += 0.5 * mk * mk / kr
                        else:
                            m = rolling_torque(w[i] - w[j], fn, reff, mur, dt, invi[i] + invi[j])
                        tq[i] += m
                        tq[j] -= m
                ncontact[i] += 1
                ncontact[j] += 1
                touch += 1
                elastic += 0.5 * kn * delta * delta
                if kt > 0.0:
                    elastic += 0.5 * kt * s * s
        sacc[sn, S_TOUCH] = touch
        sacc[sn, S_ELASTIC] += elastic
        sacc[sn, S_WORST] = max(sacc[sn, S_WORST], worst)
    return status


@kernel
def nearest_on_segment(px, py, ax, ay, bx, by):
    """Parameter u of the projection of p on a-b (unclipped) and the signed distance (m) of p from
    the segment's line (positive on the left of a->b)."""
    ex = bx - ax
    ey = by - ay
    L2 = ex * ex + ey * ey
    u = ((px - ax) * ex + (py - ay) * ey) / L2
    side = (ex * (py - ay) - ey * (px - ax)) / math.sqrt(L2)
    return u, side


@kernel
def strip_walls(t0, t1, colour, strip_start, state, alive, iw, pw_start, pw_f, pw_s, pw_m, pw_side, seg, seg_vert,
                seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc):
    """Add the forces of the particle-wall feature pairs (faces and vertices) of the strips
    2t + colour, t0 <= t < t1, as :func:`strip_pairs` does for pairs; returns the status.

    Features f < nseg are segment faces, f >= nseg the vertex f - nseg. pw_side keeps the side of
    each face a particle was last seen on, to catch a particle that crossed a face between steps."""
    order, ncontact = iw[ORDER], iw[NC_ACC]
    nseg = iprm[I_NSEG]
    x, y, vx, vy, w, r = state[X], state[Y], state[VX], state[VY], state[W], state[R]
    invm, invi = state[INVM], state[INVI]
    fx, fy, tq = state[FX], state[FY], state[TQ]
    dt, kn, kt, c0, mur = prm[P_DT], prm[P_KN], prm[P_KT], prm[P_C0], prm[P_MUR]
    epsd, krf, etar = prm[P_EPSD] > 0.0, prm[P_KRF], prm[P_ETAR]
    no_tension = prm[P_NOTENSION] > 0.0
    rotation = prm[P_ROTATION] > 0.0
    maxov = prm[P_MAXOV]
    status = OK
    for t in range(t0, t1):
        sn = 2 * t + colour
        elastic = 0.0
        worst = 0.0
        bad = False
        for q in range(U(strip_start[sn]), U(strip_start[sn + 1])):
            if bad:
                break
            i = U(order[q])
            if not alive[i]:
                continue
            for k in range(U(pw_start[q]), U(pw_start[q + 1])):
                f = pw_f[k]
                if f < nseg:
                    if not seg_active[f]:
                        pw_s[k] = 0.0
                        pw_m[k] = 0.0
                        continue
                    u, sd = nearest_on_segment(x[i], y[i], seg[f, 0], seg[f, 1], seg[f, 2], seg[f, 3])
                    side = 1 if sd > 0.0 else (-1 if sd < 0.0 else 0)
                    if u <= 0.0 or u >= 1.0:
                        pw_side[k] = side  # beside the face: free to change sides around its end
                        pw_s[k] = 0.0
                        pw_m[k] = 0.0
                        continue
                    if pw_side[k] != 0 and side != 0 and side != pw_side[k]:
                        status = fail(sacc, sn, BAD_TUNNEL, i, f, 0.0)
                        bad = True
                        break
                    if side != 0:
                        pw_side[k] = side
                    cx = seg[f, 0] + u * (seg[f, 2] - seg[f, 0])
                    cy = seg[f, 1] + u * (seg[f, 3] - seg[f, 1])
                    mu = seg_mu[f]
                else:
                    v = f - nseg
                    cx = vert[v, 0]
                    cy = vert[v, 1]
                    # the vertex counts only if it is the nearest point of every active adjacent segment
                    usable = False
                    for p in range(vs_ptr[v], vs_ptr[v + 1]):
                        s_ = vs_idx[p]
                        if not seg_active[s_]:
                            continue
                        u, sd = nearest_on_segment(x[i], y[i], seg[s_, 0], seg[s_, 1], seg[s_, 2], seg[s_, 3])
                        if seg_vert[s_, 0] == v:
                            if u > 0.0:
                                usable = False
                                break
                        elif u < 1.0:
                            usable = False
                            break
                        usable = True
                    if not usable:
                        pw_s[k] = 0.0
                        pw_m[k] = 0.0
                        continue
                    mu = vert_mu[v]
                dx = cx - x[i]
                dy = cy - y[i]
                d2 = dx * dx + dy * dy
                if d2 >= r[i] * r[i]:
                    pw_s[k] = 0.0
                    pw_m[k] = 0.0
                    continue
                d = math.sqrt(d2)
                if d == 0.0:
                    status = fail(sacc, sn, BAD_TUNNEL, i, f, 0.0)
                    bad = True
                    break
                nx = dx / d
                ny = dy / d
                delta = r[i] - d
                ratio = delta / r[i]
                if ratio > worst:
                    worst = ratio
                    if ratio > maxov:
                        status = fail(sacc, sn, BAD_OVERLAP, i, -1 - f, ratio)
                        bad = True
                        break
                vn = vx[i] * nx + vy[i] * ny
                vt = -vx[i] * ny + vy[i] * nx
                if rotation:
                    arm = r[i] - 0.5 * delta
                    vt += w[i] * arm
                meff = 1.0 / invm[i]
                fn, ft, s = contact_law(delta, vn, vt, meff, pw_s[k], kn, kt, c0, mu, no_tension, dt)
                pw_s[k] = s
                fx[i] += -fn * nx - ft * ny
                fy[i] += -fn * ny + ft * nx
                if rotation:
                    tq[i] += arm * ft
                    if mur > 0.0:
                        if epsd:
                            kr = krf * kt * r[i] * r[i]  # a wall's r_eff is the grain's radius
                            cr = 0.0
                            if etar > 0.0:
                                cr = rolling_dashpot(kr, etar, rocking_inverse_inertia(invm[i], invi[i], r[i]))
                            m, mk = rolling_spring(pw_m[k], w[i], fn, r[i], mur, kr, cr, dt)
                            pw_m[k] = mk
                            if kr > 0.0:
                                elastic += 0.5 * mk * mk / kr
                            tq[i] += m
                        else:
                            tq[i] += rolling_torque(w[i], fn, r[i], mur, dt, invi[i])
                ncontact[i] += 1
                elastic += 0.5 * kn * delta * delta
                if kt > 0.0:
                    elastic += 0.5 * kt * s * s
        sacc[sn, S_ELASTIC] += elastic
        sacc[sn, S_WORST] = max(sacc[sn, S_WORST], worst)
    return status


@inline_kernel
def cut(cum, lo, hi, task, ntask):
    """Where task (of ntask) starts in lo..hi so that the tasks get about equal shares of the work
    whose running total is cum (non-decreasing, cum[k] = work before item k): the first k >= lo with
    cum[k] - cum[lo] >= share * task, found by bisection."""
    if task <= 0:
        return lo
    if task >= ntask:
        return hi
    goal = cum[lo] + (cum[hi] - cum[lo]) * task // ntask
    a, b = lo, hi
    while a < b:
        m = (a + b) // 2
        if cum[m] < goal:
            a = m + 1
        else:
            b = m
    return a


@kernel
def strip_work(colour, stepping, nstrip, strip_start, pp_start, pw_start, sacc, cum):
    """Running total of the work of the strips 2t + colour into cum[0..ncol] (ncol: the strips of
    that colour), in units of ~1.2 ns: two for each particle (once in the pair loop, once in the
    wall loop) and for each listed pair or wall feature, 24 for each pair that was in contact at the
    strip's last pass, and when the pass also steps the grains (colour 1), 7 for each grain it steps
    (its own and the next strip's). From a least-squares fit of the strips' times measured here
    (N = 1.1e4, a collapse): 1.0 ns per particle, 2.5 per listed pair, 28 per contact, ~1 per
    particle in the wall loop, 8.3 per grain stepped. Strips hold about equal numbers of particles,
    not of contacts: cut by listed pairs alone, the dense half of a pass took 44 us against the
    loose half's 18 us. (After a list build the contact counts are one build old.)"""
    ncol = (nstrip - colour + 1) // 2
    cum[0] = 0
    for t in range(ncol):
        sn = 2 * t + colour
        a, b = strip_start[sn], strip_start[sn + 1]
        cum[t + 1] = (cum[t] + 2 * (pp_start[b] - pp_start[a]) + 2 * (pw_start[b] - pw_start[a]) + 2 * (b - a)
                      + 24 * int(sacc[sn, S_TOUCH]))
        if stepping and colour == 1:
            cum[t + 1] += 7 * (strip_start[min(sn + 2, nstrip)] - a)


@parallel_kernel
def contact_pass(colour, stepping, state, alive, iw, strip_start, pp_start, pp_j, pp_s, pp_m, pw_start, pw_f, pw_s, pw_m,
                 pw_side, seg, seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc):
    """Pair and wall forces of the strips of one colour (0: even strips, 1: odd), a run of them per
    thread, the runs cut for equal work. A strip's pairs reach at most into the next strip, which has
    the other colour; each strip is summed on its own, so how the strips are shared out does not
    change the result."""
    ncol = (iprm[I_NSTRIP] - colour + 1) // 2
    ntask = max(min(ncol, iprm[I_THREADS]), 1)
    cum = np.empty(ncol + 1, np.int64)
    strip_work(colour, stepping, iprm[I_NSTRIP], strip_start, pp_start, pw_start, sacc, cum)
    for task in prange(ntask):
        t0 = cut(cum, 0, ncol, task, ntask)
        t1 = cut(cum, 0, ncol, task + 1, ntask)
        for t in range(t0, t1):
            for c in range(NSACC_CLEAR):
                sacc[2 * t + colour, c] = 0.0
        # the walls are done even after a failed pair: the failure reported, the first strip's, is
        # then the same however the strips are shared out
        strip_pairs(t0, t1, colour, strip_start, state, alive, iw, pp_start, pp_j, pp_s, pp_m, prm, sacc)
        strip_walls(t0, t1, colour, strip_start, state, alive, iw, pw_start, pw_f, pw_s, pw_m, pw_side, seg, seg_vert,
                    seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc)
        if stepping and colour == 1:
            # the strips 2*t0 + 1 .. 2*t1 (the first run from strip 0, the last to the end) now have
            # all their forces -- a strip's come from itself and the strip before -- and no other
            # thread reads their grains in this pass (its pairs reach from 2t + 1 into 2t + 2 only):
            # step them here, while they are in this core's cache. Stepped in a pass of their own,
            # the first thread took 55 us for half the grains against 41 us alone (N = 1.1e4, 2
            # threads): the forces it had not summed itself came from the other core.
            s0 = 0 if task == 0 else 2 * t0 + 1
            s1 = iprm[I_NSTRIP] if task == ntask - 1 else 2 * t1 + 1
            integrate_strips(s0, s1, strip_start, state, alive, iw, prm, sacc)


@kernel
def forces(stepping, state, alive, iw, strip_start, pp_start, pp_j, pp_s, pp_m, pw_start, pw_f, pw_s, pw_m, pw_side, seg,
           seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc, diag):
    """Add every contact force (the forces must start at zero) and, if ``stepping``, take the
    leapfrog step with them (its sums gathered by :func:`integrate`); returns the status of the first
    strip that failed, in strip order. diag gets the elastic energy (J) and the largest overlap.

    A step is taken even when a strip failed: which forces a failed strip summed depends on that
    strip alone, so the state it leaves is the same on any number of threads."""
    for colour in range(2):
        contact_pass(colour, stepping, state, alive, iw, strip_start, pp_start, pp_j, pp_s, pp_m, pw_start, pw_f, pw_s, pw_m,
                     pw_side, seg, seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc)
    elastic = 0.0
    worst = 0.0
    status = OK
    for s in range(iprm[I_NSTRIP]):
        elastic += sacc[s, S_ELASTIC]
        worst = max(worst, sacc[s, S_WORST])
        if status == OK and sacc[s, S_STATUS] != OK:
            status = int(sacc[s, S_STATUS])
            diag[D_WHO] = sacc[s, S_WHO]
            diag[D_WHAT] = sacc[s, S_WHAT]
            if status == BAD_OVERLAP:
                worst = max(worst, sacc[s, S_MAXOV])
    diag[D_ELASTIC] = elastic
    diag[D_MAXOV] = max(diag[D_MAXOV], worst)
    return status


@parallel_kernel
def clear_forces(state, iw):
    """Zero the forces, torques and contact counts the next contact pass adds to."""
    n = state.shape[1]
    fx, fy, tq, nc = state[FX], state[FY], state[TQ], iw[NC_ACC]
    for c in prange((n + CHUNK - 1) // CHUNK):
        for i in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            fx[i] = 0.0
            fy[i] = 0.0
            tq[i] = 0.0
            nc[i] = 0


# ---------------------------------------------------------------------------------------------
# time integration


@kernel
def integrate_ranks(lo, hi, state, alive, iw, prm, out):
    """Leapfrog step of the particles of ranks lo..hi-1 (see :func:`integrate`); sums into out (a
    row of sacc), and sets out[S_BAD] to the first particle whose state became NaN/inf, or -1."""
    order = iw[ORDER]
    x, y, vx, vy, w = state[X], state[Y], state[VX], state[VY], state[W]
    invm, invi = state[INVM], state[INVI]
    fx, fy, tq = state[FX], state[FY], state[TQ]
    x0, y0 = state[X0], state[Y0]
    nc, contacts = iw[NC_ACC], iw[CONTACTS]
    dt, gx, gy, alpha = prm[P_DT], prm[P_GX], prm[P_GY], prm[P_ALPHA]
    rotation = prm[P_ROTATION] > 0.0
    xmin, ymin, xmax, ymax = prm[P_XMIN], prm[P_YMIN], prm[P_XMAX], prm[P_YMAX]
    half_skin2 = (0.5 * prm[P_SKIN]) ** 2
    ke = 0.0
    kerot = 0.0
    pe = 0.0
    lost = 0.0
    elost = 0.0
    rebuild = 0.0
    out[S_BAD] = -1.0
    for q in range(U(lo), U(hi)):
        i = U(order[q])
        # the counts and forces are used: give them to the observers, clear them for the next step
        contacts[i] = nc[i]
        nc[i] = 0
        Fx0 = fx[i]
        Fy0 = fy[i]
        T0 = tq[i]
        fx[i] = 0.0
        fy[i] = 0.0
        tq[i] = 0.0
        if not alive[i]:
            continue
        m = 1.0 / invm[i]
        ax = Fx0 * invm[i] + gx
        ay = Fy0 * invm[i] + gy
        if alpha > 0.0:
            # each component of the unbalanced force reduced by alpha*|F| against the motion
            Fx = ax * m
            Fy = ay * m
            vhx = vx[i] + 0.5 * dt * ax
            vhy = vy[i] + 0.5 * dt * ay
            # F*(1 - alpha*sign(F*v)) == F - alpha*|F|*sign(v)
            if vhx != 0.0:
                Fx -= alpha * abs(Fx) * (1.0 if vhx > 0.0 else -1.0)
            if vhy != 0.0:
                Fy -= alpha * abs(Fy) * (1.0 if vhy > 0.0 else -1.0)
            ax = Fx * invm[i]
            ay = Fy * invm[i]
        vfx = vx[i] + 0.5 * dt * ax
        vfy = vy[i] + 0.5 * dt * ay
        ke_i = 0.5 * m * (vfx * vfx + vfy * vfy)
        pe_i = -m * (gx * x[i] + gy * y[i])
        kr_i = 0.0
        vx[i] += dt * ax
        vy[i] += dt * ay
        x[i] += dt * vx[i]
        y[i] += dt * vy[i]
        if rotation:
            aw = T0 * invi[i]
            if alpha > 0.0 and aw != 0.0:
                wh = w[i] + 0.5 * dt * aw
                if wh != 0.0:
                    aw -= alpha * abs(aw) * (1.0 if wh > 0.0 else -1.0)
            wf = w[i] + 0.5 * dt * aw
            kr_i = 0.5 * wf * wf / invi[i]
            w[i] += dt * aw
        if not (math.isfinite(x[i]) and math.isfinite(y[i]) and math.isfinite(vx[i]) and math.isfinite(vy[i])
                and math.isfinite(w[i])):
            out[S_BAD] = i
            break
        if x[i] < xmin or x[i] > xmax or y[i] < ymin or y[i] > ymax:
            alive[i] = 0
            lost += 1.0
            # the energy it leaves with is no longer the system's
            elost += ke_i + kr_i + pe_i
            rebuild = 1.0
            continue
        ke += ke_i
        kerot += kr_i
        pe += pe_i
        ddx = x[i] - x0[i]
        ddy = y[i] - y0[i]
        if ddx * ddx + ddy * ddy > half_skin2:
            rebuild = 1.0
    out[S_KE] = ke
    out[S_KEROT] = kerot
    out[S_PE] = pe
    out[S_LOST] = lost
    out[S_ELOST] = elost
    out[S_REBUILD] = rebuild


@kernel
def integrate_strips(s0, s1, strip_start, state, alive, iw, prm, sacc):
    """Leapfrog step of the particles of the strips s0..s1-1, each strip's sums into its row of sacc."""
    for sn in range(s0, s1):
        integrate_ranks(strip_start[sn], strip_start[sn + 1], state, alive, iw, prm, sacc[sn])


@kernel
def integrate(iprm, sacc, diag):
    """Gather the leapfrog step the contact pass took (gravity, Cundall's local damping, then
    v(t+dt/2) and x(t+dt); forces and contact counts then cleared for the next step, the counts kept
    in iw[CONTACTS]), strip by strip in order; returns (status, need_rebuild).

    Kinetic energy is taken at the full step, v(t) = v(t-dt/2) + a*dt/2, so that together with the
    elastic energy at x(t) it is the energy velocity Verlet conserves. Particles that leave the
    domain are removed (alive = 0) and counted."""
    ke = 0.0
    kerot = 0.0
    pe = 0.0
    rebuild = False
    nstrip = iprm[I_NSTRIP]
    for sn in range(nstrip):
        if sacc[sn, S_BAD] >= 0:
            diag[D_WHO] = sacc[sn, S_BAD]
            diag[D_WHAT] = -1
            return BAD_NAN, rebuild
    for sn in range(nstrip):
        ke += sacc[sn, S_KE]
        kerot += sacc[sn, S_KEROT]
        pe += sacc[sn, S_PE]
        diag[D_LOST] += sacc[sn, S_LOST]
        diag[D_ELOST] += sacc[sn, S_ELOST]
        if sacc[sn, S_REBUILD] > 0.0:
            rebuild = True
    diag[D_KE] = ke + kerot
    diag[D_KEROT] = kerot
    diag[D_PE] = pe
    return OK, rebuild


# ---------------------------------------------------------------------------------------------
# contact detection: cell order -> Verlet lists


@kernel
def cell_of(x, y, prm, iprm):
    """Integer cell (column, row) of a point, clamped into the grid."""
    cell = prm[P_CELL]
    ix = int((x - prm[P_XMIN]) / cell)
    iy = int((y - prm[P_YMIN]) / cell)
    return min(max(ix, 0), iprm[I_NCX] - 1), min(max(iy, 0), iprm[I_NCY] - 1)


@kernel
def line_cross(x, y, prm, iprm, axis):
    """(line, cell along the line) of a point: lines are columns of cells for axis 0, rows for 1."""
    ix, iy = cell_of(x, y, prm, iprm)
    if axis == 0:
        return ix, iy
    return iy, ix


@parallel_kernel
def sort_lines(iw, line_start, nline, ntask):
    """Insertion sort of each line's ranks by cell along the line (stable: they arrive nearly sorted);
    ntask runs of lines holding about equal numbers of particles."""
    order, cross = iw[ORDER], iw[CROSS]
    for task in prange(ntask):
        for ln in range(cut(line_start, 0, nline, task, ntask), cut(line_start, 0, nline, task + 1, ntask)):
            lo = line_start[ln]
            for p in range(lo + 1, line_start[ln + 1]):
                c = cross[p]
                o = order[p]
                q = p - 1
                while q >= lo and cross[q] > c:
                    cross[q + 1] = cross[q]
                    order[q + 1] = order[q]
                    q -= 1
                cross[q + 1] = c
                order[q + 1] = o


@kernel
def sort_cells(state, alive, iw, prm, iprm, line_start, strip_start):
    """Put the live particles in cell order (iw[ORDER], iw[CROSS] by rank, line_start) starting from
    the previous order, and cut the lines into strips; returns the number of live particles."""
    x, y = state[X], state[Y]
    order, cross = iw[ORDER], iw[CROSS]
    nprev = iprm[I_NRANK]
    # the axis the grains span more cells of gives the lines: more, shorter lines, finer strips
    lo_x, lo_y = iprm[I_NCX], iprm[I_NCY]
    hi_x, hi_y = -1, -1
    for q in range(nprev):
        i = order[q]
        if alive[i]:
            ix, iy = cell_of(x[i], y[i], prm, iprm)
            lo_x, hi_x = min(lo_x, ix), max(hi_x, ix)
            lo_y, hi_y = min(lo_y, iy), max(hi_y, iy)
    axis = 0 if hi_x - lo_x > hi_y - lo_y else 1
    nline = iprm[I_NCX] if axis == 0 else iprm[I_NCY]
    # stable counting sort of the previous order by line
    line_start[: nline + 2] = 0
    for q in range(nprev):
        i = order[q]
        if alive[i]:
            ln, c = line_cross(x[i], y[i], prm, iprm, axis)
            line_start[ln + 2] += 1
    for ln in range(nline):
        line_start[ln + 2] += line_start[ln + 1]
    # line_start[ln + 1] is now where line ln starts: the scatter moves it to where it ends
    tmp = iw[CNT_P]  # free until the pairs are counted
    for q in range(nprev):
        tmp[q] = order[q]
    for q in range(nprev):
        i = tmp[q]
        if alive[i]:
            ln, c = line_cross(x[i], y[i], prm, iprm, axis)
            p = line_start[ln + 1]
            order[p] = i
            cross[p] = c
            line_start[ln + 1] = p + 1
    nrank = line_start[nline]
    sort_lines(iw, line_start, nline, max(iprm[I_THREADS], 1))
    # strips: whole lines, about nrank / nstrip particles each
    nstrip = min(MAX_STRIPS, nline)
    s = 0
    strip_start[0] = 0
    for ln in range(nline):
        if s + 1 < nstrip and ln + 1 < nline and line_start[ln + 1] * nstrip >= (s + 1) * nrank:
            s += 1
            strip_start[s] = ln + 1
    nstrip = s + 1
    strip_start[nstrip] = nline
    for s in range(nstrip + 1):  # lines -> ranks
        strip_start[s] = line_start[strip_start[s]]
    iprm[I_NRANK] = nrank
    iprm[I_NSTRIP] = nstrip
    iprm[I_NLINE] = nline
    iprm[I_AXIS] = axis
    return nrank


@kernel
def scan_line(ln, x, y, r, order, cross, line_start, nline, skin, cnt, start, out_j, write):
    """Partners closer than r_i + r_j + skin of every rank q of line ln, among the later ranks of
    its own and next cell of the line and three cells of the next line: counted into cnt[q], or
    (write) their indices written into out_j[start[q]:start[q + 1]], the row the count made. Both walks
    along the lines only go forward.

    The write pass is branch-free: every candidate is written at the row's next free place, which a
    partner then keeps, and the scan of a rank stops once its row is full (so it never writes past
    it). A conditional store mispredicts on about every other candidate: 575 against 330 us for the
    count at N = 1.1e4; branch-free and stopping early, the write pass takes less than the count."""
    end = line_start[ln + 1]
    nlo = end
    nend = line_start[ln + 2] if ln + 1 < nline else end
    for q in range(line_start[ln], end):
        i = order[q]
        c = cross[q]
        xi, yi, ri = x[i], y[i], r[i]
        base = 0
        need = 1 << 62
        if write:
            base = start[q]
            need = start[q + 1] - base
            if need == 0:
                continue
        m = 0
        k = q + 1
        while k < end and cross[k] <= c + 1:
            j = order[k]
            dx = x[j] - xi
            dy = y[j] - yi
            cut = ri + r[j] + skin
            if write:
                out_j[base + m] = j
            m += dx * dx + dy * dy < cut * cut
            k += 1
            if m == need:
                break
        while nlo < nend and cross[nlo] < c - 1:  # cross only grows along the line: so does nlo
            nlo += 1
        k = nlo
        while m < need and k < nend and cross[k] <= c + 1:
            j = order[k]
            dx = x[j] - xi
            dy = y[j] - yi
            cut = ri + r[j] + skin
            if write:
                out_j[base + m] = j
            m += dx * dx + dy * dy < cut * cut
            k += 1
        if not write:
            cnt[q] = m


@inline_kernel
def scan_walls(i, x, y, r, prm, iprm, wg_start, wg_feat, seg, vert, out_f, base):
    """Wall features within r + skin of particle i (looked up in the static wall grid), in feature
    order: their count, and the features written from out_f[base] if base >= 0."""
    skin = prm[P_SKIN]
    wcell, wxmin, wymin = prm[P_WCELL], prm[P_WXMIN], prm[P_WYMIN]
    wncx, wncy, nseg = iprm[I_WNCX], iprm[I_WNCY], iprm[I_NSEG]
    ix = int((x[i] - wxmin) / wcell)
    iy = int((y[i] - wymin) / wcell)
    if ix < 0 or iy < 0 or ix >= wncx or iy >= wncy:
        return 0
    c = iy * wncx + ix
    reach = r[i] + skin
    cnt = 0
    for q in range(wg_start[c], wg_start[c + 1]):
        f = wg_feat[q]
        if f < nseg:
            ax, ay, bx, by = seg[f, 0], seg[f, 1], seg[f, 2], seg[f, 3]
            ex = bx - ax
            ey = by - ay
            u = ((x[i] - ax) * ex + (y[i] - ay) * ey) / (ex * ex + ey * ey)
            u = min(max(u, 0.0), 1.0)
            dx = ax + u * ex - x[i]
            dy = ay + u * ey - y[i]
        else:
            dx = vert[f - nseg, 0] - x[i]
            dy = vert[f - nseg, 1] - y[i]
        if dx * dx + dy * dy < reach * reach:
            if base >= 0:
                out_f[base + cnt] = f
            cnt += 1
    return cnt


@parallel_kernel
def count_contacts(state, iw, prm, iprm, line_start, wg_start, wg_feat, seg, vert, pp_start, pp_j, pw_f):
    """Listed pairs (iw[CNT_P]) and wall features (iw[CNT_W]) of every rank."""
    nrank, nline = iprm[I_NRANK], iprm[I_NLINE]
    x, y, r = state[X], state[Y], state[R]
    order, cross, cnt_p, cnt_w = iw[ORDER], iw[CROSS], iw[CNT_P], iw[CNT_W]
    skin = prm[P_SKIN]
    # runs of lines of about equal particle counts: prange would cut the lines evenly, and those
    # above a collapsing column or beyond its front are empty
    ntask = max(iprm[I_THREADS], 1)
    for task in prange(ntask):
        for ln in range(cut(line_start, 0, nline, task, ntask), cut(line_start, 0, nline, task + 1, ntask)):
            scan_line(ln, x, y, r, order, cross, line_start, nline, skin, cnt_p, pp_start, pp_j, False)
    for c in prange((nrank + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(nrank, (c + 1) * CHUNK)):
            cnt_w[q] = scan_walls(order[q], x, y, r, prm, iprm, wg_start, wg_feat, seg, vert, pw_f, -1)


@inline_kernel
def old_entry(a, b, old_rank, old_start, old_j):
    """Where pair (a, b) (old particle indices) was in the old list, under either particle; -1 if it
    was not listed. Its springs carry over as they are: neither depends on which particle owns it."""
    ra = old_rank[a]
    if ra >= 0:
        for p in range(old_start[ra], old_start[ra + 1]):
            if old_j[p] == b:
                return p
    rb = old_rank[b]
    if rb >= 0:
        for p in range(old_start[rb], old_start[rb + 1]):
            if old_j[p] == a:
                return p
    return -1


@parallel_kernel
def fill_pairs(state, iw, prm, iprm, line_start, pp_start, pp_j):
    """Write every rank's partners into the pair list (offsets pp_start already set)."""
    nline = iprm[I_NLINE]
    x, y, r = state[X], state[Y], state[R]
    order, cross = iw[ORDER], iw[CROSS]
    skin = prm[P_SKIN]
    ntask = max(iprm[I_THREADS], 1)
    for task in prange(ntask):  # runs of lines as in count_contacts
        for ln in range(cut(line_start, 0, nline, task, ntask), cut(line_start, 0, nline, task + 1, ntask)):
            scan_line(ln, x, y, r, order, cross, line_start, nline, skin, pp_start, pp_start, pp_j, True)


@parallel_kernel
def fill_contacts(state, iw, prm, iprm, wg_start, wg_feat, seg, vert, pp_start, pp_j, pp_s, pp_m,
                  old_start, old_j, old_s, old_m, pw_start, pw_f, pw_s, pw_m, pw_side, wold_start, wold_f, wold_s, wold_m, wold_side):
    """Carry the tangential and rolling springs of listed pairs over from the old list, and write every rank's
    wall features (offsets pw_start already set) with the springs and face sides they had."""
    nrank = iprm[I_NRANK]
    x, y, r = state[X], state[Y], state[R]
    order, prev, old_rank = iw[ORDER], iw[PREV], iw[OLD_RANK]
    for c in prange((nrank + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(nrank, (c + 1) * CHUNK)):
            i = order[q]
            a = prev[i]
            for k in range(pp_start[q], pp_start[q + 1]):
                p = old_entry(a, prev[pp_j[k]], old_rank, old_start, old_j)
                pp_s[k] = old_s[p] if p >= 0 else 0.0
                pp_m[k] = old_m[p] if p >= 0 else 0.0
            w0 = pw_start[q]
            scan_walls(i, x, y, r, prm, iprm, wg_start, wg_feat, seg, vert, pw_f, w0)
            ra = old_rank[a]
            p = wold_start[ra] if ra >= 0 else 0
            pend = wold_start[ra + 1] if ra >= 0 else 0
            for k in range(w0, pw_start[q + 1]):  # both rows in feature order: merge
                f = pw_f[k]
                while p < pend and wold_f[p] < f:
                    p += 1
                if p < pend and wold_f[p] == f:
                    pw_s[k] = wold_s[p]
                    pw_m[k] = wold_m[p]
                    pw_side[k] = wold_side[p]
                else:
                    pw_s[k] = 0.0
                    pw_m[k] = 0.0
                    pw_side[k] = 0


@parallel_kernel
def gather(src, perm, dst):
    """dst[q] = src[perm[q]]."""
    for c in prange((dst.shape[0] + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(dst.shape[0], (c + 1) * CHUNK)):
            dst[q] = src[perm[q]]


@parallel_kernel
def copy_into(src, dst):
    for c in prange((dst.shape[0] + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(dst.shape[0], (c + 1) * CHUNK)):
            dst[q] = src[q]


@parallel_kernel
def fill(dst, value):
    for c in prange((dst.shape[0] + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(dst.shape[0], (c + 1) * CHUNK)):
            dst[q] = value


@parallel_kernel
def iota(dst):
    for c in prange((dst.shape[0] + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(dst.shape[0], (c + 1) * CHUNK)):
            dst[q] = q


@parallel_kernel
def invert(perm, inv):
    """inv[perm[q]] = q (perm holds distinct indices)."""
    for c in prange((perm.shape[0] + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(perm.shape[0], (c + 1) * CHUNK)):
            inv[perm[q]] = q


@kernel
def reorder(state, alive, iw, iprm, ftmp, itmp):
    """Permute every particle array into the cell order: the live particles by rank, then the ones
    that left. iw[PREV] keeps each particle's former index; ftmp and itmp are scratch (>= N)."""
    n = state.shape[1]
    nrank = iprm[I_NRANK]
    order, prev = iw[ORDER], iw[PREV]
    for q in range(nrank):
        prev[q] = order[q]
    k = nrank
    for i in range(n):
        if not alive[i]:
            prev[k] = i
            k += 1
    ft = ftmp[:n]
    it = itmp[:n]
    for row in range(NROWS):
        gather(state[row], prev, ft)
        copy_into(ft, state[row])
    for row in (ID, CONTACTS, NC_ACC):
        gather(iw[row], prev, it)
        copy_into(it, iw[row])
    for i in range(n):
        it[i] = alive[i]
    for i in range(n):
        alive[i] = it[prev[i]]
    for q in range(nrank):
        order[q] = q


@kernel
def build_lists(state, alive, iw, prm, iprm, diag, line_start, strip_start, pp_start, pp_j, pp_s, pp_m, old_start,
                old_j, old_s, old_m, wg_start, wg_feat, seg, vert, pw_start, pw_f, pw_s, pw_m, pw_side, wold_start, wold_f,
                wold_s, wold_m, wold_side):
    """Rebuild the pair and wall lists (every live particle's partners within the cutoff, listed
    under its rank); the tangential springs and face sides of listed contacts carry over, and every
    I_SORT_EVERY builds the particle arrays are reordered by cell first.

    Returns OK, or GROW_PAIRS / GROW_WALLS (diag: how many) with nothing changed but the order, so
    the caller can grow the lists and call again."""
    n = state.shape[1]
    nrank = sort_cells(state, alive, iw, prm, iprm, line_start, strip_start)
    count_contacts(state, iw, prm, iprm, line_start, wg_start, wg_feat, seg, vert, pp_start, pp_j, pw_f)
    cnt_p, cnt_w = iw[CNT_P], iw[CNT_W]
    npairs = 0
    nwall = 0
    for q in range(nrank):
        npairs += cnt_p[q]
        nwall += cnt_w[q]
    if npairs > pp_j.shape[0]:
        diag[D_NPAIRS] = npairs
        return GROW_PAIRS
    if nwall > pw_f.shape[0]:
        diag[D_NWALL] = nwall
        return GROW_WALLS
    npp = pp_start[n]
    copy_into(pp_start, old_start)
    copy_into(pp_j[:npp], old_j[:npp])
    copy_into(pp_s[:npp], old_s[:npp])
    copy_into(pp_m[:npp], old_m[:npp])
    nw = pw_start[n]
    copy_into(pw_start, wold_start)
    copy_into(pw_f[:nw], wold_f[:nw])
    copy_into(pw_s[:nw], wold_s[:nw])
    copy_into(pw_m[:nw], wold_m[:nw])
    copy_into(pw_side[:nw], wold_side[:nw])
    rank, old_rank, prev = iw[RANK], iw[OLD_RANK], iw[PREV]
    copy_into(rank, old_rank)
    every = iprm[I_SORT_EVERY]
    if every > 0 and int(diag[D_REBUILDS]) % every == 0:
        reorder(state, alive, iw, iprm, pp_s, pp_j)  # the lists' own arrays are free until refilled
        diag[D_SORTS] += 1
    else:
        iota(prev)
    fill(rank, -1)
    invert(iw[ORDER][:nrank], rank)
    pp_start[0] = 0
    pw_start[0] = 0
    for q in range(nrank):
        pp_start[q + 1] = pp_start[q] + cnt_p[q]
        pw_start[q + 1] = pw_start[q] + cnt_w[q]
    for q in range(nrank + 1, n + 1):
        pp_start[q] = npairs
        pw_start[q] = nwall
    fill_pairs(state, iw, prm, iprm, line_start, pp_start, pp_j)
    fill_contacts(state, iw, prm, iprm, wg_start, wg_feat, seg, vert, pp_start, pp_j, pp_s, pp_m,
                  old_start, old_j, old_s, old_m, pw_start, pw_f, pw_s, pw_m, pw_side, wold_start, wold_f, wold_s, wold_m, wold_side)
    copy_into(state[X], state[X0])
    copy_into(state[Y], state[Y0])
    diag[D_NEED] = 0.0
    diag[D_REBUILDS] += 1
    diag[D_NPAIRS] = npairs
    diag[D_NWALL] = nwall
    return OK


@kernel
def crossed_in(lo, hi, state, alive, seg, seg_active, wg_start, wg_feat, prm, iprm):
    """The first of particles lo..hi-1 whose straight path since the last list build crosses an
    active face (it tunnelled through a wall faster than the list could see it): (particle, face),
    or (-1, -1). Particles that left the domain since the build are tested too (their path ends
    outside): a grain that jumps through a floor and out of the domain in one step is a tunnelling,
    not a loss."""
    for i in range(lo, hi):
        f = path_crossing(i, state, seg, seg_active, wg_start, wg_feat, prm, iprm)
        if f >= 0:
            return i, f
    return -1, -1


@kernel
def path_crossing(i, state, seg, seg_active, wg_start, wg_feat, prm, iprm):
    """The first active face the straight path of particle i since the last list build crosses, or -1.

    A path no longer than r + skin is tested against the faces listed in the wall-grid cell of one of
    its ends (a cell lists every face within rmax + skin of any of its points, and the crossing point
    is that close to both ends); a longer one, or one with both ends off the grid, against every
    active face: a fast grain's step may jump over every cell that lists the wall."""
    nseg = iprm[I_NSEG]
    px, py, qx, qy = state[X0, i], state[Y0, i], state[X, i], state[Y, i]
    dx = qx - px
    dy = qy - py
    if dx == 0.0 and dy == 0.0:
        return -1  # not moved since the build (a grain that left keeps its exit point, X0 takes it at the build)
    reach = state[R, i] + prm[P_SKIN]
    wcell, wxmin, wymin = prm[P_WCELL], prm[P_WXMIN], prm[P_WYMIN]
    wncx, wncy = iprm[I_WNCX], iprm[I_WNCY]
    c = -1
    if dx * dx + dy * dy <= reach * reach:
        for end in range(2):
            ex_ = qx if end == 0 else px
            ey_ = qy if end == 0 else py
            ix = int(math.floor((ex_ - wxmin) / wcell))
            iy = int(math.floor((ey_ - wymin) / wcell))
            if ix >= 0 and iy >= 0 and ix < wncx and iy < wncy:
                c = iy * wncx + ix
                break
    found = -1
    if c >= 0:
        for q in range(wg_start[c], wg_start[c + 1]):
            f = wg_feat[q]
            if f < nseg and seg_active[f] and _segments_cross(px, py, qx, qy, seg[f, 0], seg[f, 1],
                                                              seg[f, 2], seg[f, 3]):
                found = f
                break
    else:
        for f in range(nseg):
            if seg_active[f] and _segments_cross(px, py, qx, qy, seg[f, 0], seg[f, 1], seg[f, 2], seg[f, 3]):
                found = f
                break
    return found


@parallel_kernel
def crossed_pass(state, alive, seg, seg_active, wg_start, wg_feat, prm, iprm, cacc):
    n = state.shape[1]
    for c in prange((n + CHUNK - 1) // CHUNK):
        i, f = crossed_in(c * CHUNK, min(n, (c + 1) * CHUNK), state, alive, seg, seg_active, wg_start, wg_feat,
                          prm, iprm)
        cacc[c, C_BAD] = i
        cacc[c, C_FACE] = f


@kernel
def crossed_face(state, alive, seg, seg_active, wg_start, wg_feat, prm, iprm, cacc):
    """The first particle (by index) that tunnelled through an active face since the last list
    build: (particle, face), or (-1, -1). Uses cacc as scratch."""
    n = state.shape[1]
    crossed_pass(state, alive, seg, seg_active, wg_start, wg_feat, prm, iprm, cacc)
    for c in range((n + CHUNK - 1) // CHUNK):
        if cacc[c, C_BAD] >= 0:
            return int(cacc[c, C_BAD]), int(cacc[c, C_FACE])
    return -1, -1


@kernel
def _segments_cross(px, py, qx, qy, ax, ay, bx, by):
    d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    d2 = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
    d3 = (qx - px) * (ay - py) - (qy - py) * (ax - px)
    d4 = (qx - px) * (by - py) - (qy - py) * (bx - px)
    return d1 * d2 < 0.0 and d3 * d4 < 0.0


# ---------------------------------------------------------------------------------------------
# the step loop


@kernel
def advance(nsteps, state, alive, iw, prm, iprm, diag, line_start, strip_start, sacc, cacc,
            pp_start, pp_j, pp_s, pp_m, old_start, old_j, old_s, old_m,
            seg, seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, wg_start, wg_feat,
            pw_start, pw_f, pw_s, pw_m, pw_side, wold_start, wold_f, wold_s, wold_m, wold_side):
    """Run up to ``nsteps`` steps; returns the status (layout.OK or why it stopped).

    diag[D_NEED] > 0 asks for a rebuild of the lists at the next step (set on entry to force one)."""
    clear_forces(state, iw)
    steps = 0
    for _ in range(nsteps):
        if diag[D_NEED] > 0.0:
            p, f = crossed_face(state, alive, seg, seg_active, wg_start, wg_feat, prm, iprm, cacc)
            if p >= 0:
                diag[D_WHO] = p
                diag[D_WHAT] = f
                diag[D_STEPS] = steps
                return BAD_TUNNEL
            st = build_lists(state, alive, iw, prm, iprm, diag, line_start, strip_start, pp_start, pp_j, pp_s, pp_m,
                             old_start, old_j, old_s, old_m, wg_start, wg_feat, seg, vert, pw_start, pw_f, pw_s, pw_m, pw_side,
                             wold_start, wold_f, wold_s, wold_m, wold_side)
            if st != OK:
                diag[D_STEPS] = steps
                return st
        st = forces(True, state, alive, iw, strip_start, pp_start, pp_j, pp_s, pp_m, pw_start, pw_f, pw_s, pw_m, pw_side, seg,
                    seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc, diag)
        steps += 1  # taken, even if a strip failed
        if st != OK:
            diag[D_STEPS] = steps
            return st
        st, rebuild = integrate(iprm, sacc, diag)
        if st != OK:
            diag[D_STEPS] = steps
            return st
        if rebuild:
            diag[D_NEED] = 1.0
        total = diag[D_KE] + diag[D_PE] + diag[D_ELASTIC]
        if total > prm[P_EREF] - diag[D_ELOST] + prm[P_ETOL]:
            diag[D_STEPS] = steps
            diag[D_WHO] = -1
            return BAD_ENERGY
    diag[D_STEPS] = steps
    if diag[D_NEED] > 0.0:
        # the paths of a pending rebuild are checked now, not at the next call: the run may end here
        p, f = crossed_face(state, alive, seg, seg_active, wg_start, wg_feat, prm, iprm, cacc)
        if p >= 0:
            diag[D_WHO] = p
            diag[D_WHAT] = f
            return BAD_TUNNEL
    return OK
