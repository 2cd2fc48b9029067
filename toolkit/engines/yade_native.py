"""The native YADE model: the reference's physics in YADE's own C++ engines (no per-step Python).

Its runner is yade_runner/runout_yade_native.py (the model is described in its header); it shares the
monitor, the run and the summary with the exact model's runner (yade_runner/runout_yade_common.py), so
both models write and stop alike. This module derives what YADE is given -- the restitution that YADE's own dashpot solve
turns into the reference's dashpot, the radius classes of the wall boxes, the rolling coefficient -- and
:func:`differences`, what the native model does not reproduce, each with its size.

Numbers (SI): ``zeta`` the dashpot's damping ratio (``cn = 2*zeta*sqrt(m_eff*kn)``), radii in m, spins
in rad/s.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from .. import physics
from ..errors import EngineError

SCRIPT = "runout_yade_native.py"
CHECK_EVERY = 500        # steps between the monitor's NaN / overlap / leak checks (at most)
WALL_KN_TOLERANCE = 0.01  # largest relative error of a grain-wall kn the radius classes allow
MAX_CLASSES = 30          # radius classes (one groupMask bit each, bit 0 is for grain pairs)
SPIN_FRACTION = 0.1       # the viscous rolling law's reference spin, in units of v_fall / d_mean (see omega_c)
STABLE_SPIN = 1.95        # largest mR*|Fn|*dt*(1/I1 + 1/I2) of the explicit viscous torque allowed (2: unstable)



# ---------------------------------------------------------------------------------------------
# YADE's dashpot: Ip2_ViscElMat_ViscElMat_ViscElPhys solves cn from en (find_cn_from_en)

_EPS = 1e-8   # Ip2_ViscElMat_ViscElMat_ViscElPhys::epsilon


def yade_restitution(cn: float, m: float, kn: float) -> float:
    """Restitution of a clipped linear spring-dashpot as YADE computes it (get_en_from_cn, Schwager and
    Poeschel 2007): dashpot cn (kg/s), reduced mass m (kg), stiffness kn (N/m)."""
    beta = 0.5 * cn / m
    w0 = math.sqrt(kn / m)
    if beta < w0 / math.sqrt(2.0):
        w = math.sqrt(w0 * w0 - beta * beta)
        return math.exp(-beta / w * (math.pi - math.atan(2.0 * beta * w / (w * w - beta * beta))))
    if w0 / math.sqrt(2.0) < beta < w0:
        w = math.sqrt(w0 * w0 - beta * beta)
        return math.exp(-beta / w * math.atan(-2.0 * beta * w / (w * w - beta * beta)))
    if beta > w0:
        big = math.sqrt(beta * beta - w0 * w0)
        return math.exp(-beta / big * math.log((beta + big) / (beta - big)))
    return yade_restitution(cn + _EPS, m, kn)


def yade_dashpot(en: float, m: float, kn: float) -> float:
    """The cn (kg/s) YADE's Newton solve (find_cn_from_en) returns for restitution en: it starts from
    cn = 1e-8 and stops at the first iterate within 1 % of en (cn = 0 after 16 iterations)."""
    cn = _EPS
    e = yade_restitution(cn, m, kn)
    error = 1.0 / _EPS
    i = 0
    while error > 1e-2 or error != error:
        if i > 15:
            return 0.0
        i += 1
        d = (yade_restitution(cn - _EPS, m, kn) - yade_restitution(cn + _EPS, m, kn)) / (-2.0 * _EPS)
        d = d if abs(d) > 1e-15 else 1e-15
        cn = cn - (e - en) / d
        e = yade_restitution(cn, m, kn)
        error = abs(e - en) / en
    return cn


def _yade_zeta(en: float) -> float:
    # the solve is the same for every m and kn (up to its fixed 1e-8 step: ~1e-10 relative)
    return yade_dashpot(en, 1.0, 1.0) / 2.0


@functools.lru_cache(maxsize=64)
def en_for_zeta(zeta: float) -> tuple[float, float]:
    """(en, relative error): the ViscElMat.en whose YADE solve gives the damping ratio closest to zeta.

    YADE's result jumps where its iteration count changes, so a few zeta are out of reach; the error
    says how close it gets (0 where exact)."""
    if zeta <= 0.0:
        return 1.0, 0.0
    grid = np.linspace(1e-4, 1.0 - 1e-9, 801)
    vals = np.array([_yade_zeta(e) for e in grid]) - zeta
    best = (1.0, math.inf)
    for k in range(len(grid) - 1):
        a, b, fa, fb = grid[k], grid[k + 1], vals[k], vals[k + 1]
        if fa == 0.0:
            return float(a), 0.0
        if fa * fb > 0.0:
            continue
        for _ in range(80):
            mid = 0.5 * (a + b)
            fm = _yade_zeta(mid) - zeta
            if fa * fm <= 0.0:
                b, fb = mid, fm
            else:
                a, fa = mid, fm
        e = a if abs(fa) <= abs(fb) else b
        err = (_yade_zeta(e) - zeta) / zeta
        if abs(err) < abs(best[1]):
            best = (float(e), float(err))
    if not math.isfinite(best[1]):
        raise EngineError(f"YADE native model: no ViscElMat.en gives the damping ratio {zeta:.6g}")
    return best


# ---------------------------------------------------------------------------------------------
# radius classes of the wall boxes, and the rolling law


def radius_classes(r) -> tuple[list[tuple[float, float]], float]:
    """([(r_lo, r_hi)], largest relative grain-wall kn error) of the wall boxes' radius classes.

    A box meets a grain with the grain's radius, so its stiffness is 2*young*r; a class's young gives
    kn exactly at sqrt(r_lo*r_hi) and kn*(1 -+ err) at its ends, err = (s - 1)/(s + 1), s =
    sqrt(r_hi/r_lo). Classes are as wide as WALL_KN_TOLERANCE allows, at most MAX_CLASSES."""
    radii = np.unique(np.asarray(r, float))
    tol = WALL_KN_TOLERANCE
    while True:
        s = (1.0 + tol) / (1.0 - tol)
        classes, lo, hi = [], radii[0], radii[0]
        for v in radii[1:]:
            if v <= lo * s * s:
                hi = v
            else:
                classes.append((float(lo), float(hi)))
                lo = hi = v
        classes.append((float(lo), float(hi)))
        if len(classes) <= MAX_CLASSES:
            break
        tol *= 1.25
    err = max((math.sqrt(h / lo) - 1.0) / (math.sqrt(h / lo) + 1.0) for lo, h in classes)
    return classes, float(err)


def fall_speed(scene, particles) -> float:
    """Largest impact speed (m/s) the scene can produce: sqrt(v0^2 + 2 g dH), dH the drop along gravity
    from the highest grain top to the lowest wall point, v0 the fastest grain at the start."""
    from ..geometry import build

    gx, gy = scene.gravity
    g = math.hypot(gx, gy)
    v0 = float(np.max(np.hypot(particles.vx, particles.vy), initial=0.0))
    if g == 0.0:
        return v0
    up = np.array([-gx, -gy]) / g
    seg = build(scene).seg
    h_top = float(np.max(particles.x * up[0] + particles.y * up[1] + np.asarray(particles.r)))
    h_low = float(min(np.min(seg[:, 0] * up[0] + seg[:, 1] * up[1]), np.min(seg[:, 2] * up[0] + seg[:, 3] * up[1]))
                  if len(seg) else h_top)
    return math.sqrt(v0 * v0 + 2.0 * g * max(h_top - h_low, 0.0))


def stability_spin(scene, particles) -> float:
    """Smallest reference spin (rad/s) at which the explicit viscous rolling torque stays stable
    (STABLE_SPIN) in the hardest impact the scene can produce: the smallest grain hitting a wall head-on
    at :func:`fall_speed` (|Fn| = v sqrt(m kn), rolling rate mu_r r |Fn| dt / I)."""
    r = np.asarray(particles.r, float)
    k = int(np.argmin(r))
    m = float(physics.mass(scene, r[k]))
    inertia = float(physics.inertia(scene, r[k], m))
    dt = physics.schedule(scene, float(r[k])).dt
    fn = fall_speed(scene, particles) * math.sqrt(m * scene.material.kn) + m * math.hypot(*scene.gravity)
    return scene.material.rolling_friction * float(r[k]) * fn * dt / inertia / STABLE_SPIN


def omega_c(scene, particles) -> float:
    """Reference spin (rad/s) of the viscous rolling law: SPIN_FRACTION * fall_speed / d (d the mean
    diameter), at least :func:`stability_spin`.

    The viscous torque mu_r r_eff |Fn| w/omega_c dissipates what the reference's constant one does when
    omega_c is the flow's r_eff |Fn|-weighted sum(w^2)/sum(|w|) over its contacts (w the relative spins).
    Measured over whole native runs (frames and contacts every output interval): 58 rad/s in the column
    collapse and 106 rad/s on the spline slope, 0.10 and 0.10 x fall_speed/d (1.42 and 2.58 m/s over
    2.5 mm): relative spins in a dense flow scale as its speed over a depth of some ten grains."""
    r = np.asarray(particles.r, float)
    d = 2.0 * float(np.mean(r))
    spin = SPIN_FRACTION * fall_speed(scene, particles) / d
    return max(spin, stability_spin(scene, particles), 1e-3 / d)


# ---------------------------------------------------------------------------------------------
# what the native model does not reproduce


def _radii(scene, particles):
    """The grains' radii (m); without particles, the scene's radius range or classes (None if a file)."""
    if particles is not None and len(particles):
        return np.asarray(particles.r, float)
    spec = scene.packing
    if spec.radius:
        return np.linspace(spec.radius[0], spec.radius[1], 101)
    if spec.size_classes:
        return np.asarray([c for c, _ in spec.size_classes], float)
    return None


def differences(scene, particles) -> list[str]:
    """The native model's own differences from the reference, with sizes (the walls' are the exact
    model's, listed by the bridge)."""
    mat = scene.material
    out = []
    r = _radii(scene, particles)
    if physics.epsd(mat):
        out.append(
            'rolling_model = "epsd" is not in YADE 2023.02a\'s C++ laws with this normal law: '
            "CohFrictMat's moment law (Law2_ScGeom6D_CohFrictPhys_CohesionMoment) has the elastic-plastic "
            "rolling spring but no contact dashpot at all (restitution 1), Law2_ScGeom_MindlinPhys_Mindlin has "
            "both but Hertzian springs and one k_r for every contact; the native model runs ViscElMat's viscous "
            "rolling instead, with no rolling spring (below); the exact model (--yade-model exact) runs the "
            "spring as the reference does")
    if mat.rolling_friction > 0:
        if particles is not None and len(particles):
            wc = omega_c(scene, particles)
            d = 2.0 * float(np.mean(r))
            v_eq = d * wc
            why = (f"{SPIN_FRACTION:g} x the fall speed {fall_speed(scene, particles):.3g} m/s / the mean diameter, "
                   f"the flow's typical relative spin" if wc > stability_spin(scene, particles) else
                   "the explicit torque's stability bound in the scene's hardest impact")
            out.append(
                f"rolling resistance is viscous (YADE ViscElMat mRtype = 1): torque mu_r*r_eff*|Fn|*|w_rel|/"
                f"{wc:.4g} rad/s instead of the constant mu_r*r_eff*|Fn| ({wc:.4g} rad/s: {why}); stronger above "
                f"it (a grain rolling on a wall faster than "
                f"{(1 + physics.inertia_factor(scene)) * mat.wall_friction / mat.rolling_friction * wc:.4g} rad/s "
                f"slides instead), equal at |w_rel| = {wc:.4g} rad/s, 10x weaker at a tenth of it, none at rest "
                f"(nothing holds a grain on a slope against rolling); a grain rolling on a flat bed at v0 goes "
                f"{v_eq:.3g} m/s / v0 times the reference's distance")
        else:
            out.append("rolling resistance is viscous (YADE ViscElMat mRtype = 1): torque mu_r*r_eff*|Fn|*|w_rel|/"
                       "omega_c instead of the constant mu_r*r_eff*|Fn| (omega_c from the packing: 0.1 x the "
                       "free-fall speed over the scene's height / the mean diameter)")
    if r is not None:
        classes, err = radius_classes(r)
        if err > 1e-12:
            out.append(f"grain-wall kn and ks within +-{100 * err:.2g} % of the scene's ({len(classes)} radius "
                       f"classes of wall boxes: YADE's wall stiffness grows with the grain's radius)")
    zeta = physics.damping_ratio(mat)
    if zeta > 0:
        _, err = en_for_zeta(zeta)
        if abs(err) > 1e-6:
            out.append(f"every contact's dashpot is {100 * err:+.2g} % off the reference's (YADE's own solve of cn "
                       f"from the restitution cannot land on damping ratio {zeta:.5g})")
        if not mat.no_tension:
            e_clip = physics.restitution_of(zeta, no_tension=True)
            e_free = physics.restitution_of(zeta, no_tension=False)
            out.append(f"no_tension = false is not followed: YADE's ViscEl law clips the normal force at zero, "
                       f"so a head-on impact rebounds with e = {e_clip:.4g} instead of {e_free:.4g} "
                       f"({100 * (e_clip / e_free - 1):+.2g} %)")
    return out


# ---------------------------------------------------------------------------------------------
# the script


def parameters(scene, particles) -> tuple[dict, dict]:
    """The native model's own numbers for parameters.json, and what each one is."""
    r = np.asarray(particles.r, float)
    zeta = physics.damping_ratio(scene.material)
    en, err = en_for_zeta(zeta)
    classes, kn_err = radius_classes(r)
    values = {"EN": float(en), "WALL_CLASSES": [[float(a), float(b)] for a, b in classes],
              "OMEGA_C": float(omega_c(scene, particles))}
    about = {"EN": f"ViscElMat.en: YADE's solve of cn from it gives ZETA (relative error {err:.2g})",
             "WALL_CLASSES": f"m, radius classes [r_lo, r_hi] of the wall boxes (grain-wall kn within "
                             f"{100 * kn_err:.2g} %)",
             "OMEGA_C": "rad/s: the viscous rolling torque equals mu_r*r_eff*|Fn| at this spin"}
    return values, about
