"""The tunnelling guard of the reference 2D DEM: did a particle's path since the last list build cross
an active wall face? Checked before each rebuild and at the end of a call (numba kernels).
"""
from __future__ import annotations

import math

from numba import prange

from .jit import kernel, parallel_kernel
from .layout import CHUNK, C_BAD, C_FACE, I_NSEG, I_WNCX, I_WNCY, P_SKIN, P_WCELL, P_WXMIN, P_WYMIN, R, X, X0, Y, Y0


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
