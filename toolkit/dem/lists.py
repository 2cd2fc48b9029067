"""Contact detection of the reference 2D DEM: cell order, then Verlet lists (numba kernels).

A stable counting sort of the live particles by line, then by cell along the line, keeps the previous
order where nothing moved (O(N)); each particle is checked against the later ones of its cell and line
and three cells of the next line, every pair once, no search (Munjiza's NBS idea). Pairs closer than
r_i + r_j + skin are listed under their owner; tangential springs carry over from the previous lists.
Every I_SORT_EVERY builds the particle arrays themselves are permuted into cell order.
"""
from __future__ import annotations

from numba import prange

from .jit import inline_kernel, kernel, parallel_kernel
from .layout import (CHUNK, CNT_P, CNT_W, CONTACTS, CROSS, INVM, D_NEED, D_NPAIRS, D_NWALL, D_REBUILDS, D_SORTS,
                     GROW_PAIRS, GROW_WALLS, ID, I_AXIS, I_NCX, I_NCY, I_NLINE, I_NRANK, I_NSEG, I_NSTRIP,
                     I_SORT_EVERY, I_THREADS, I_WNCX, I_WNCY, MAX_STRIPS, NC_ACC, NROWS, OK, OLD_RANK, ORDER, PREV, SLEEP,
                     P_CELL, P_MARKED, P_SKIN, P_WCELL, P_WXMIN, P_WYMIN, P_XMIN, P_YMIN, R, RANK, X, X0, Y, Y0)
from .contacts import cut
from .law import rolling_springs_kept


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
    invm = state[INVM]
    for c in prange((nrank + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(nrank, (c + 1) * CHUNK)):
            # a rough base's fixed grain (1/m = 0) sits on its curve: it has no wall contacts
            cnt_w[q] = 0 if invm[order[q]] == 0.0 else scan_walls(order[q], x, y, r, prm, iprm, wg_start, wg_feat,
                                                                  seg, vert, pw_f, -1)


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
                  old_start, old_j, old_s, old_m, pw_start, pw_f, pw_s, pw_m, pw_side,
                  wold_start, wold_f, wold_s, wold_m, wold_side):
    """Carry the tangential and rolling springs of listed pairs over from the old list, and write every rank's
    wall features (offsets pw_start already set) with the springs and face sides they had."""
    nrank = iprm[I_NRANK]
    x, y, r = state[X], state[Y], state[R]
    order, prev, old_rank = iw[ORDER], iw[PREV], iw[OLD_RANK]
    rolling = rolling_springs_kept(pp_m, pp_s)
    for c in prange((nrank + CHUNK - 1) // CHUNK):
        for q in range(c * CHUNK, min(nrank, (c + 1) * CHUNK)):
            i = order[q]
            a = prev[i]
            for k in range(pp_start[q], pp_start[q + 1]):
                p = old_entry(a, prev[pp_j[k]], old_rank, old_start, old_j)
                pp_s[k] = old_s[p] if p >= 0 else 0.0
                if rolling:
                    pp_m[k] = old_m[p] if p >= 0 else 0.0
            w0 = pw_start[q]
            if pw_start[q + 1] > w0:    # none for a base grain (count_contacts)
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
    for row in (ID, CONTACTS, NC_ACC, SLEEP):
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
    if rolling_springs_kept(pp_m, pp_s):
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
                  old_start, old_j, old_s, old_m, pw_start, pw_f, pw_s, pw_m, pw_side,
                  wold_start, wold_f, wold_s, wold_m, wold_side)
    copy_into(state[X], state[X0])
    copy_into(state[Y], state[Y0])
    diag[D_NEED] = 0.0
    prm[P_MARKED] = 0.0      # iw[CNT_W] holds counts now, by new ranks: the dormant ranks are marked again
    diag[D_REBUILDS] += 1
    diag[D_NPAIRS] = npairs
    diag[D_NWALL] = nwall
    return OK
