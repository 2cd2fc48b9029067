"""Time integration of the reference 2D DEM: the explicit central-difference (leapfrog) step of
dynamic relaxation, velocities at half steps, with Cundall's local damping, the domain's limits and the
energy sums taken per strip or per fixed chunk (numba kernels).
"""
from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .layout import (BAD_NAN, CONTACTS, D_ELOST, D_KE, D_KEROT, D_LOST, D_PE, D_PESLEEP, D_WHAT, D_WHO, FX, FY, INVI, INVM,
                     I_NSTRIP, NC_ACC, OK, ORDER, P_ALPHA, P_ASLEEP2, P_DT, P_FULL, P_GX, P_GY, P_ROTATION, P_SKIN,
                     P_SLEEP, P_SLEEPK, P_VSLEEP2, P_XMAX, P_XMIN, P_YMAX, P_YMIN, R, SLEEP, S_BAD, S_ELOST, S_KE,
                     S_KEROT, S_LOST, S_PE, S_PESLEEP, S_REBUILD, TQ, U, VX, VY, W, X, X0, Y, Y0)


@kernel
def integrate_ranks(lo, hi, state, alive, iw, prm, out):
    """Leapfrog step of the particles of ranks lo..hi-1 (see :func:`integrate`); sums into out (a
    row of sacc), and sets out[S_BAD] to the first particle whose state became NaN/inf, or -1. With
    run.sleep a sleeping grain is not moved (its potential energy still counted), and an awake one
    counts its quiet steps in a row: slower than the sleep speed, spin included, with its net
    acceleration below the sleep acceleration (dem/sleep.py).

    Between full steps the sleepers are the same grains, none of them moves, and their potential
    energy is the constant the last full step summed (out[S_PESLEEP], kept in diag[D_PESLEEP]): a
    sleeper is then only cleared, and only where a moving grain's contact gave it a force this step
    (every force added comes with a count in iw[NC_ACC]); benchmarks/step_cost.py times the steps."""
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
    sleep_on = prm[P_SLEEP] > 0.0
    full = prm[P_FULL] > 0.0
    sl, r = iw[SLEEP], state[R]
    v2s, a2s, most = prm[P_VSLEEP2], prm[P_ASLEEP2], np.int32(prm[P_SLEEPK])
    ke = 0.0
    kerot = 0.0
    pe = 0.0
    pe_sleep = 0.0
    lost = 0.0
    elost = 0.0
    rebuild = 0.0
    out[S_BAD] = -1.0
    for q in range(U(lo), U(hi)):
        i = U(order[q])
        asleep = sleep_on and sl[i] < 0
        if asleep and not full:
            if nc[i] != 0:      # touched by a moving grain: its forces were added, and go
                nc[i] = 0
                fx[i] = 0.0
                fy[i] = 0.0
                tq[i] = 0.0
            continue
        # the counts and forces are used: give them to the observers, clear them for the next step (a
        # sleeper gets here only at a full step: its count is kept from there until the next one)
        contacts[i] = nc[i]
        nc[i] = 0
        Fx0 = fx[i]
        Fy0 = fy[i]
        T0 = tq[i]
        fx[i] = 0.0
        fy[i] = 0.0
        tq[i] = 0.0
        if not alive[i] or invm[i] == 0.0:
            continue            # gone, or a rough base's fixed grain: never moved, no energy of its own
        m = 1.0 / invm[i]
        if asleep:          # a full step: the sleepers' energy until the next one
            pe_sleep += -m * (gx * x[i] + gy * y[i])
            continue
        ax = Fx0 * invm[i] + gx
        ay = Fy0 * invm[i] + gy
        a2 = ax * ax + ay * ay      # the net acceleration, before local damping takes its share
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
        if sleep_on:
            wr = w[i] * r[i]
            quiet = (vfx * vfx + vfy * vfy < v2s) & (wr * wr < v2s) & (a2 < a2s)
            sl[i] = min(sl[i] + 1, most) if quiet else 0
        ddx = x[i] - x0[i]
        ddy = y[i] - y0[i]
        if ddx * ddx + ddy * ddy > half_skin2:
            rebuild = 1.0
    out[S_KE] = ke
    out[S_KEROT] = kerot
    out[S_PE] = pe
    out[S_PESLEEP] = pe_sleep
    out[S_LOST] = lost
    out[S_ELOST] = elost
    out[S_REBUILD] = rebuild


@kernel
def integrate_strips(s0, s1, strip_start, state, alive, iw, prm, sacc):
    """Leapfrog step of the particles of the strips s0..s1-1, each strip's sums into its row of sacc."""
    for sn in range(s0, s1):
        integrate_ranks(strip_start[sn], strip_start[sn + 1], state, alive, iw, prm, sacc[sn])


@kernel
def integrate(prm, iprm, sacc, diag):
    """Gather the leapfrog step the contact pass took (gravity, Cundall's local damping, then
    v(t+dt/2) and x(t+dt); forces and contact counts then cleared for the next step, the counts kept
    in iw[CONTACTS]), strip by strip in order; returns (status, need_rebuild).

    Kinetic energy is taken at the full step, v(t) = v(t-dt/2) + a*dt/2, so that together with the
    elastic energy at x(t) it is the energy velocity Verlet conserves. Particles that leave the
    domain are removed (alive = 0) and counted. The sleepers' potential energy is summed at a full
    step and kept until the next (run.sleep; 0 with sleep off)."""
    ke = 0.0
    kerot = 0.0
    pe = 0.0
    pe_sleep = 0.0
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
        pe_sleep += sacc[sn, S_PESLEEP]
        diag[D_LOST] += sacc[sn, S_LOST]
        diag[D_ELOST] += sacc[sn, S_ELOST]
        if sacc[sn, S_REBUILD] > 0.0:
            rebuild = True
    if prm[P_FULL] > 0.0:
        diag[D_PESLEEP] = pe_sleep
    diag[D_KE] = ke + kerot
    diag[D_KEROT] = kerot
    diag[D_PE] = pe + diag[D_PESLEEP]
    return OK, rebuild
