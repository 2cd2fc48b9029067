"""The contact pass of the reference 2D DEM: forces and torques of the listed pairs and wall contacts,
strip by strip (numba kernels).

Even strips run in parallel, then odd ones: no two threads add to the same particle, and each
particle's forces are summed in the same order whatever the thread count (see :mod:`.kernels` for the
whole scheme). The odd pass also takes the leapfrog step of the grains whose forces are complete.
"""
from __future__ import annotations

import math

import numpy as np
from numba import prange

from .jit import inline_kernel, kernel, parallel_kernel
from .layout import (BAD_OVERLAP, BAD_TUNNEL, CHUNK, CNT_W, D_ELASTIC, D_FROZEN, D_MAXOV, D_WAKE, D_WHAT, D_WHO, FX, FY, ID,
                     INVI, INVM, I_NSEG, I_NSTRIP, I_THREADS, NC_ACC, NSACC_CLEAR, OK, ORDER, P_C0, P_DT, P_EPSD,
                     P_ETAR, P_FULL, P_KN, P_MARKED, P_KRF, P_KT, P_MAXOV, P_MU, P_MUB, P_MUR, P_NOTENSION, P_ROTATION, P_SLEEP,
                     P_VSLEEP2, R, SLEEP, SLEEPING, S_ELASTIC, S_FROZEN, S_MAXOV, S_STATUS, S_TOUCH, S_WAKE, S_WHAT,
                     S_WHO, S_WORST, TQ, U, VX, VY, W, WAKING, X, Y)
from .law import (contact_law, fail, rocking_inverse_inertia, rolling_dashpot, rolling_spring, rolling_springs_kept,
                  rolling_torque)
from .integration import integrate_strips


@kernel
def touching(q0, q1, alive, iw, state, pp_start, pp_j, pp_s, pp_m, pp_c, full, mark, skip):
    """Which listed pairs owned by the ranks q0..q1-1 touch: their (owner << 32 | pair index)
    written in list order into pp_c from pp_start[q0] on; returns how many. A pair that no longer
    touches gets its tangential and rolling springs reset (the contact starts afresh next time);
    a pair with a grain gone, or of two fixed base grains, is neither counted nor reset. Unless the
    step is ``full``, a touching pair of two sleeping grains is not counted either (dem/sleep.py): its
    springs are kept as they are, nothing of it moves.

    With run.sleep, ``mark`` records in iw[CNT_W] which ranks are dormant: a sleeper whose listed
    partners all sleep. Until the sleepers or the lists change (``skip``), a dormant rank is passed
    over whole: none of its pairs would count and none of their springs can change, since neither
    grain moves. Sleepers lie together in cell order, so that branch follows the data's runs.

    Branch-free on the data: about 40 % of listed pairs do not touch, in no order a branch predictor
    can learn. Written with `and`/`or` and an `if` per pair, this pass took 381 us at N = 1.1e4 (a
    settled column, one thread, this 2-core machine), written so 203 us; the forces of the touching
    pairs then follow without a mispredicted branch (benchmarks/contact_cost.py)."""
    order, sl, dormant = iw[ORDER], iw[SLEEP], iw[CNT_W]
    x, y, r, invm = state[X], state[Y], state[R], state[INVM]
    rolling = rolling_springs_kept(pp_m, pp_s)
    base = U(pp_start[q0])
    n = 0
    for q in range(U(q0), U(q1)):
        if skip and dormant[q] != 0:
            continue
        i = U(order[q])
        xi, yi, ri = x[i], y[i], r[i]
        live_i = alive[i] != 0
        moves_i = invm[i] != 0.0
        awake_i = full | (sl[i] >= 0)
        asleep_all = sl[i] < 0
        for k in range(U(pp_start[q]), U(pp_start[q + 1])):
            j = U(pp_j[k])
            dx = x[j] - xi
            dy = y[j] - yi
            rs = ri + r[j]
            # & and | on bools, not `and`/`or`: these must not branch
            live = live_i & (alive[j] != 0) & (moves_i | (invm[j] != 0.0))
            near = dx * dx + dy * dy < rs * rs
            keep = np.float64(near | (not live))
            pp_s[k] *= keep
            if rolling:
                pp_m[k] *= keep
            pp_c[base + U(n)] = (np.int64(i) << 32) | np.int64(k)
            n += np.int64(live & near & (awake_i | (sl[j] >= 0)))
            asleep_all &= sl[j] < 0
        if mark:
            dormant[q] = np.int32(asleep_all)
    return n


@kernel
def strip_pairs(t0, t1, colour, strip_start, state, alive, iw, pp_start, pp_j, pp_s, pp_m, pp_c, prm, sacc):
    """Add the forces and torques of the listed pairs owned by the strips 2t + colour, t0 <= t < t1,
    strip by strip; returns the status of the first strip that failed. A failure ends its strip's
    pass, not the others': what was summed then depends on the strip alone, not on how the strips
    were shared out.

    Sums each strip's elastic energy (J) into its row of sacc and records its largest overlap ratio
    (and who, if too large). pp_c is scratch, as long as the pair list: each strip first lists its
    touching pairs (:func:`touching`) in its own part of it, so the forces are summed in list order.

    With run.sleep (dem/sleep.py) a full step sums the energy of the contacts between sleepers into
    the strip's S_FROZEN (the other steps leave them out), and a contact between a sleeper and a grain
    moving against it faster than the sleep speed asks for the sleeper to wake (S_WAKE): the sleeper
    is the pair's other grain or the owner, so, as for the forces, no other thread writes it."""
    ncontact = iw[NC_ACC]
    sl = iw[SLEEP]
    sleep_on, full, v2s = prm[P_SLEEP] > 0.0, prm[P_FULL] > 0.0, prm[P_VSLEEP2]
    # the dormant ranks are marked afresh at a full step and after the lists or the sleepers changed
    mark = sleep_on and (full or prm[P_MARKED] == 0.0)
    skip = sleep_on and not mark
    x, y, vx, vy, w, r = state[X], state[Y], state[VX], state[VY], state[W], state[R]
    invm, invi = state[INVM], state[INVI]
    fx, fy, tq = state[FX], state[FY], state[TQ]
    dt, kn, kt, c0, mu_gg, mur = prm[P_DT], prm[P_KN], prm[P_KT], prm[P_C0], prm[P_MU], prm[P_MUR]
    inv_kt = 1.0 / kt if kt > 0.0 else 0.0
    mub = prm[P_MUB]
    epsd, krf, etar = prm[P_EPSD] > 0.0, prm[P_KRF], prm[P_ETAR]
    ids = iw[ID]
    no_tension = prm[P_NOTENSION] > 0.0
    rotation = prm[P_ROTATION] > 0.0
    maxov = prm[P_MAXOV]
    status = OK
    for t in range(t0, t1):
        sn = 2 * t + colour
        elastic = 0.0
        frozen = 0.0
        wakes = 0.0
        worst = 0.0
        base = U(pp_start[strip_start[sn]])
        touch = touching(strip_start[sn], strip_start[sn + 1], alive, iw, state, pp_start, pp_j, pp_s, pp_m, pp_c,
                         full, mark, skip)
        for c in range(U(touch)):
            code = pp_c[base + c]
            i = U(code >> 32)
            k = U(code & 0xFFFFFFFF)
            j = U(pp_j[k])
            # a rough base's grains (1/m = 0) are fixed: a grain on one has the base's friction
            mu = mub if (invm[i] == 0.0) | (invm[j] == 0.0) else mu_gg
            dx = x[j] - x[i]
            dy = y[j] - y[i]
            rs = r[i] + r[j]
            d = math.sqrt(dx * dx + dy * dy)
            delta = rs - d
            rmin = min(r[i], r[j])
            if delta > worst * rmin:  # the overlap ratio only where it can be the strip's largest
                ratio = delta / rmin
                worst = max(worst, ratio)
                if ratio > maxov:    # also two grains at one point (d = 0): stopped before 1/d
                    status = fail(sacc, sn, BAD_OVERLAP, i, j, ratio)
                    break
            inv_d = 1.0 / d  # one division for both components of the normal
            nx = dx * inv_d
            ny = dy * inv_d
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
            fn, ft, s = contact_law(delta, vn, vt, meff, pp_s[k], kn, kt, inv_kt, c0, mu, no_tension, dt)
            er = 0.0  # the rolling spring's energy (J)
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
                            er = 0.5 * mk * mk / kr
                    else:
                        m = rolling_torque(w[i] - w[j], fn, reff, mur, dt, invi[i] + invi[j])
                    tq[i] += m
                    tq[j] -= m
            ncontact[i] += 1
            ncontact[j] += 1
            # one add a contact to the strip's sum (kt s^2 is 0 without a tangential spring)
            e = 0.5 * (kn * delta * delta + kt * s * s) + er
            elastic += e
            if sleep_on:
                asleep_i = sl[i] < 0
                asleep_j = sl[j] < 0
                if asleep_i & asleep_j:
                    frozen += e      # a full step: the energy the steps until the next one leave out
                elif asleep_i | asleep_j:
                    # a contact's force changes by about k v dt a step: a grain moving against a
                    # sleeper faster than the sleep speed wakes it (a fixed base grain never wakes)
                    sleeper = i if asleep_i else j
                    if (vn * vn + vt * vt > v2s) & (sl[sleeper] == SLEEPING) & (invm[sleeper] != 0.0):
                        sl[sleeper] = WAKING
                        wakes += 1.0
        sacc[sn, S_TOUCH] = touch
        sacc[sn, S_FROZEN] += frozen
        sacc[sn, S_WAKE] += wakes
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
    each face a particle was last seen on, to catch a particle that crossed a face between steps.

    A sleeping grain's wall contacts are left out but at a full step (run.sleep), whose energy of
    them goes into S_FROZEN: the walls do not move while a grain sleeps (a gate removed wakes all)."""
    order, ncontact = iw[ORDER], iw[NC_ACC]
    sl = iw[SLEEP]
    sleep_on, full = prm[P_SLEEP] > 0.0, prm[P_FULL] > 0.0
    nseg = iprm[I_NSEG]
    x, y, vx, vy, w, r = state[X], state[Y], state[VX], state[VY], state[W], state[R]
    invm, invi = state[INVM], state[INVI]
    fx, fy, tq = state[FX], state[FY], state[TQ]
    dt, kn, kt, c0, mur = prm[P_DT], prm[P_KN], prm[P_KT], prm[P_C0], prm[P_MUR]
    inv_kt = 1.0 / kt if kt > 0.0 else 0.0
    epsd, krf, etar = prm[P_EPSD] > 0.0, prm[P_KRF], prm[P_ETAR]
    no_tension = prm[P_NOTENSION] > 0.0
    rotation = prm[P_ROTATION] > 0.0
    maxov = prm[P_MAXOV]
    status = OK
    for t in range(t0, t1):
        sn = 2 * t + colour
        elastic = 0.0
        frozen = 0.0
        worst = 0.0
        bad = False
        for q in range(U(strip_start[sn]), U(strip_start[sn + 1])):
            if bad:
                break
            i = U(order[q])
            if not alive[i]:
                continue
            asleep_i = sleep_on and sl[i] < 0
            if asleep_i and not full:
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
                inv_d = 1.0 / d
                nx = dx * inv_d
                ny = dy * inv_d
                delta = r[i] - d
                if delta > worst * r[i]:
                    ratio = delta / r[i]
                    worst = max(worst, ratio)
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
                fn, ft, s = contact_law(delta, vn, vt, meff, pw_s[k], kn, kt, inv_kt, c0, mu, no_tension, dt)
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
                                if asleep_i:
                                    frozen += 0.5 * mk * mk / kr
                            tq[i] += m
                        else:
                            tq[i] += rolling_torque(w[i], fn, r[i], mur, dt, invi[i])
                ncontact[i] += 1
                elastic += 0.5 * kn * delta * delta
                if kt > 0.0:
                    elastic += 0.5 * kt * s * s
                if asleep_i:
                    frozen += 0.5 * kn * delta * delta + (0.5 * kt * s * s if kt > 0.0 else 0.0)
        sacc[sn, S_ELASTIC] += elastic
        sacc[sn, S_FROZEN] += frozen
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
def contact_pass(colour, stepping, state, alive, iw, strip_start, pp_start, pp_j, pp_s, pp_m, pp_c, pw_start, pw_f, pw_s,
                 pw_m, pw_side, seg, seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc):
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
        strip_pairs(t0, t1, colour, strip_start, state, alive, iw, pp_start, pp_j, pp_s, pp_m, pp_c, prm, sacc)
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
def forces(stepping, state, alive, iw, strip_start, pp_start, pp_j, pp_s, pp_m, pp_c, pw_start, pw_f, pw_s, pw_m, pw_side,
           seg, seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc, diag):
    """Add every contact force (the forces must start at zero) and, if ``stepping``, take the
    leapfrog step with them (its sums gathered by :func:`integrate`); returns the status of the first
    strip that failed, in strip order. diag gets the elastic energy (J) and the largest overlap.

    A step is taken even when a strip failed: which forces a failed strip summed depends on that
    strip alone, so the state it leaves is the same on any number of threads."""
    for colour in range(2):
        contact_pass(colour, stepping, state, alive, iw, strip_start, pp_start, pp_j, pp_s, pp_m, pp_c, pw_start, pw_f, pw_s,
                     pw_m, pw_side, seg, seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc)
    elastic = 0.0
    frozen = 0.0
    wakes = 0.0
    worst = 0.0
    status = OK
    for s in range(iprm[I_NSTRIP]):
        elastic += sacc[s, S_ELASTIC]
        frozen += sacc[s, S_FROZEN]
        wakes += sacc[s, S_WAKE]
        worst = max(worst, sacc[s, S_WORST])
        if status == OK and sacc[s, S_STATUS] != OK:
            status = int(sacc[s, S_STATUS])
            diag[D_WHO] = sacc[s, S_WHO]
            diag[D_WHAT] = sacc[s, S_WHAT]
            if status == BAD_OVERLAP:
                worst = max(worst, sacc[s, S_MAXOV])
    if prm[P_SLEEP] > 0.0:
        prm[P_MARKED] = 1.0         # every strip marked its dormant ranks, or they stood
    if prm[P_FULL] > 0.0:
        diag[D_FROZEN] = frozen     # what the steps until the next full one leave out (0 with sleep off)
        diag[D_ELASTIC] = elastic
    else:
        diag[D_ELASTIC] = elastic + diag[D_FROZEN]
    if wakes > 0.0:
        diag[D_WAKE] = 1.0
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
