"""The contact law of the reference 2D DEM, shared by particle pairs and walls (numba kernels).

The law is the one stated in :mod:`toolkit.physics`: a linear spring-dashpot normal force, Cundall's
incremental tangential spring with a Coulomb cap, and rolling resistance as a constant torque or an
elastic-plastic spring-dashpot. Also here: :func:`fail`, how every pass records why a strip failed.
Forces in N, torques in N m, lengths in m, times in s.
"""
from __future__ import annotations

import math

from .jit import inline_kernel, kernel
from .layout import OK, S_MAXOV, S_STATUS, S_WHAT, S_WHO


@inline_kernel
def rolling_springs_kept(pp_m, pp_s):
    """Whether the pair list keeps a rolling spring per pair (the epsd law); under the constant torque
    pp_m is one slot, never read (a grain saves its 24 B)."""
    return pp_m.shape[0] == pp_s.shape[0]


@kernel
def contact_law(delta, vn, vt, meff, shear, kn, kt, inv_kt, c0, mu, no_tension, dt):
    """Normal and tangential force (N) of one contact, and the updated tangential spring (m).

    delta: overlap (m); vn: approach speed (m/s); vt: sliding speed of the first body's contact point
    relative to the second's, along t (m/s); shear: the spring's stretch so far (m); inv_kt: 1/kt
    (m/N), 0 without a tangential spring."""
    fn = kn * delta
    if c0 > 0.0:
        fn += c0 * math.sqrt(meff) * vn
    if no_tension and fn < 0.0:
        fn = 0.0
    shear += vt * dt
    ft = -kt * shear
    fmax = max(mu * fn, 0.0)  # Coulomb: no friction while the dashpot pulls (mu*max(Fn, 0))
    # the slider, without a branch: whether a contact slides follows no pattern a branch predictor
    # learns (measured 7 % of the pair pass on a settled column); a sliding spring keeps the capped force
    capped = min(max(ft, -fmax), fmax)
    shear = shear if capped == ft else -capped * inv_kt
    return fn, capped, shear


@kernel
def rolling_torque(wrel, fn, reff, mur, dt, inv_inertia_sum):
    """Constant rolling-resistance torque (N m) on the first body, opposing the relative spin wrel,
    clipped to what stops the relative spin within the step (so it never reverses it)."""
    if mur <= 0.0 or wrel == 0.0:
        return 0.0
    m = mur * reff * abs(fn)
    # the torque that stops the relative spin within the step, |wrel| / (dt (1/I_i + 1/I_j)), divided
    # out only where it binds
    if m * (dt * inv_inertia_sum) > abs(wrel):
        m = abs(wrel) / (dt * inv_inertia_sum)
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


@kernel
def fail(sacc, sn, status, who, what, maxov):
    """Record why strip sn failed (the first failure of a strip is kept); returns the status."""
    if sacc[sn, S_STATUS] == OK:
        sacc[sn, S_STATUS] = status
        sacc[sn, S_WHO] = who
        sacc[sn, S_WHAT] = what
        sacc[sn, S_MAXOV] = maxov
    return status
