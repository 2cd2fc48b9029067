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

from .jit import kernel
from .layout import (BAD_ENERGY, BAD_TUNNEL, C_ASLEEP, D_ASLEEP, D_ELASTIC, D_ELOST, D_FULLSTEPS, D_KE, D_NEED, D_PE,
                     D_STEPS, D_WAKE, D_WHAT, D_WHO, OK, P_EREF, P_ETOL, P_FULL, P_SINCE, P_SLEEP, P_SLEEPK)
# the passes a step is made of; the solver calls build_lists, clear_forces and forces directly too
from .contacts import clear_forces, forces
from .integration import integrate
from .lists import build_lists
from .sleep import transitions
from .tunnelling import crossed_face


@kernel
def advance(nsteps, state, alive, iw, prm, iprm, diag, line_start, strip_start, sacc, cacc,
            pp_start, pp_j, pp_s, pp_m, pp_c, old_start, old_j, old_s, old_m,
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
        if prm[P_SLEEP] > 0.0:
            # a full step (every contact) every P_SLEEPK steps and after a wake was asked for: the
            # sleepers change only there (dem/sleep.py)
            full = prm[P_SINCE] >= prm[P_SLEEPK] or diag[D_WAKE] > 0.0
            prm[P_FULL] = 1.0 if full else 0.0
            if full:
                transitions(state, alive, iw, prm, cacc)
                asleep = 0.0
                for c in range(cacc.shape[0]):
                    asleep += cacc[c, C_ASLEEP]
                diag[D_ASLEEP] = asleep
                diag[D_WAKE] = 0.0
                prm[P_SINCE] = 0.0
            prm[P_SINCE] += 1.0
        if prm[P_FULL] > 0.0:
            diag[D_FULLSTEPS] += 1.0
        st = forces(True, state, alive, iw, strip_start, pp_start, pp_j, pp_s, pp_m, pp_c, pw_start, pw_f, pw_s, pw_m, pw_side,
                    seg, seg_vert, seg_mu, seg_active, vert, vert_mu, vs_ptr, vs_idx, prm, iprm, sacc, diag)
        steps += 1  # taken, even if a strip failed
        if st != OK:
            diag[D_STEPS] = steps
            return st
        st, rebuild = integrate(prm, iprm, sacc, diag)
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
