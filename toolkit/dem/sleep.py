"""Sleeping grains (``run.sleep``): a grain quiet for long enough leaves the step -- it is not moved,
and its contacts with other sleeping grains and with the walls are not computed -- until a contact
with a moving grain wakes it (numba kernels; the thresholds are :func:`toolkit.physics.sleep_rule`'s).

The set of sleepers changes only at a *full* step, one that computes every contact: at the start of
it the grains asked to wake wake and the grains quiet for P_SLEEPK steps in a row fall asleep, and its
contact pass takes the elastic energy of the contacts that are then between sleepers (and between a
sleeper and a wall) into D_FROZEN. Until the next full step those contacts are left out and their
energy is that constant (nothing of theirs moves), so the energy sums stay whole. A full step comes
every P_SLEEPK steps and the step after a wake was asked for: a contact of a sleeper with a grain
that moves against it faster than the sleep speed (its force changing by more than k v dt a step)
asks for one, so the sleeper takes part again one step after it was hit. A gate removed or a
friction dropped wakes every grain (toolkit.dem.solver). Each grain's transition depends on itself
alone and each strip's wake requests are counted per strip: 1 and N threads stay bit-identical.
"""
from __future__ import annotations

from numba import prange

from .jit import parallel_kernel
from .layout import CHUNK, C_ASLEEP, INVM, P_SLEEPK, SLEEP, SLEEPING, VX, VY, W, WAKING


@parallel_kernel
def transitions(state, alive, iw, prm, cacc):
    """At the start of a full step: a grain asked to wake wakes; a grain quiet for P_SLEEPK steps in a
    row falls asleep, at rest (its velocity and spin, below the sleep speed, set to 0: dissipated). Each
    chunk's count of sleepers after it into cacc[:, C_ASLEEP]."""
    n = state.shape[1]
    sl, invm = iw[SLEEP], state[INVM]
    vx, vy, w = state[VX], state[VY], state[W]
    quiet_enough = prm[P_SLEEPK]
    for c in prange((n + CHUNK - 1) // CHUNK):
        asleep = 0
        for i in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            if not alive[i] or invm[i] == 0.0:
                continue            # gone, or a rough base's fixed grain (always asleep)
            s = sl[i]
            if s == WAKING:
                sl[i] = 0
            elif s >= quiet_enough:
                sl[i] = SLEEPING
                vx[i] = 0.0
                vy[i] = 0.0
                w[i] = 0.0
                asleep += 1
            elif s == SLEEPING:
                asleep += 1
        cacc[c, C_ASLEEP] = asleep
