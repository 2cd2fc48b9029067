# runout's YADE runner, the EXACT model: a quasi-2D granular flow, the reference 2D DEM term by term.
#
#     yade -n -x -j 1 runout_yade.py [SCENE_FOLDER [OUTDIR]] [--resume]   (one thread repeats bit for bit)
#
# SCENE_FOLDER (default: this script's folder) holds parameters.json, particles.txt and walls.txt, written
# by runout (see runout_yade_common.py beside this script, which both models import); OUTDIR defaults to
# SCENE_FOLDER/out. runout_yade_native.py beside it runs the same folder on YADE's own C++ engines.
#
# The model is the one of runout's reference 2D DEM, term by term:
#   * grains are Sphere bodies moving in the x-y plane only (blockedDOFs 'zXY'), with the mass and
#     moment of inertia of the scene's shape (sphere or disk) set explicitly on each body;
#   * normal force kn*delta + cn*vn, a linear spring-dashpot, with one constant kn for every contact and
#     a dashpot cn = 2*zeta*sqrt(m_eff*kn) computed per contact from its two masses (a wall counts as
#     infinitely heavy: m_eff = m); clipped at zero unless NO_TENSION is False;
#   * Cundall's incremental tangential spring kt capped at mu*max(Fn, 0) (mu per grain pair and per wall),
#     no tangential dashpot: no friction while the dashpot pulls (the law's own cap, as in the reference);
#   * rolling resistance (r_eff = r1*r2/(r1+r2), against a wall r): a constant torque mu_r*r_eff*|Fn| against
#     the relative spin, clipped so that it never reverses the relative spin within one step; or, with
#     ROLLING_EPSD, the elastic-plastic spring-dashpot: a spring torque per contact M -= k_r*(w1 - w2)*dt,
#     k_r = KR_FACTOR*r_eff^2, capped at mu_r*r_eff*max(Fn, 0), and below the cap a dashpot
#     ETA_R*2*sqrt(I_r*k_r), 1/I_r = sum of 1/(I + m r^2) of the grains;
#   * Cundall's local damping in NewtonIntegrator.damping when the scene asks for it;
#   * walls: each straight segment of the slope and the walls is a thin fixed Box centred on it;
#   * leapfrog integration with the reference's time step; grains leaving the domain are deleted.
#
# How the YADE engines do it (ViscoelasticPM: ViscElMat + Ip2_ViscElMat_ViscElMat_ViscElPhys +
# Law2_ScGeom_ViscElPhys_Basic):
#   * Ip2 combines the two materials' kn, ks, cn, cs in series (k = k1*k2/(k1 + k2)), so every material
#     carries twice the wanted contact value, and the contact values come out exact for every pair;
#   * the friction angle of a pair comes from the Ip2's frictAngle MatchMaker (by material ids); plain
#     ViscElMat would take the smaller of the two materials' angles;
#   * a per-contact dashpot and a constant rolling torque are not in the C++ law: the PyRunner
#     `contact_model` (between InteractionLoop and NewtonIntegrator, every step) sets the exact cn of each
#     new contact and corrects that first step's force, adds the rolling torque (and keeps the rolling
#     springs), and, where the scene allows tension, gives back the pull the law clipped.
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))   # runout_yade_common.py is beside us

from yade import *  # noqa: F401,F403,E402 (O, ViscElMat, MatchMaker, ... as in any YADE script)

import runout_yade_common as common  # noqa: E402
from runout_yade_common import monitor  # noqa: E402,F401 (the PyRunners' command)

P = common.open_scene("exact")
GRAINS, SEGMENTS, N, BASE = common.GRAINS, common.SEGMENTS, common.N, common.BASE

# ---------------------------------------------------------------------------------------------------
# materials: one for the grains, one per wall (its own friction)

M_MAX = max(row[6] for row in GRAINS)
# Ip2 builds a new contact from the materials' values; the real dashpot of the pair is set by
# contact_model in the same step. The placeholder is the largest cn any contact can have (the heaviest
# grain on a wall), and a tiny cs marks the contact as new (contact_model sets cs = 0).
CN_PLACEHOLDER = P.C0 * math.sqrt(M_MAX) if P.VISCOUS else 0.0
NEW_MARK = 1e-300 if P.VISCOUS else 0.0


def viscel(mu, label):
    # every value twice the contact value: ViscElPhys = the two materials in series
    return ViscElMat(kn=2.0 * P.KN, ks=2.0 * P.KT, cn=2.0 * CN_PLACEHOLDER, cs=2.0 * NEW_MARK,
                     frictionAngle=math.atan(mu), density=P.DENSITY, mR=0.0, mRtype=1, label=label)


GRAIN_MAT = O.materials.append(viscel(P.FRICTION, "grains"))
WALL_MAT = [O.materials.append(viscel(mu, "wall:" + name)) for name, mu in zip(P.WALL_NAMES, P.WALL_FRICTION)]
# a rough base's fixed grains: one material, the grain-base coefficient (a sphere pair: the law's own kn, ks)
BASE_MAT = O.materials.append(viscel(P.BASE_FRICTION, "base")) if BASE else None


def friction_table(mu_grains, mu_walls, mu_base=None):
    """Friction angle per pair of material ids, for Ip2's frictAngle MatchMaker."""
    pairs = [(GRAIN_MAT, GRAIN_MAT, math.atan(mu_grains))]
    pairs += [(GRAIN_MAT, m, math.atan(mu)) for m, mu in zip(WALL_MAT, mu_walls)]
    if BASE_MAT is not None:
        pairs.append((GRAIN_MAT, BASE_MAT, math.atan(mu_base)))
    return MatchMaker(matches=pairs, algo="val", val=math.atan(mu_grains))


# ---------------------------------------------------------------------------------------------------
# bodies: grains (ids 0..N-1, in the input order), then the wall boxes

# Python keeps a reference to every body it created: a body that a C++ engine deletes (DomainLimiter) must
# not be freed there, since freeing a body made in Python needs the interpreter lock (a fatal error)
KEEP = []
for row in GRAINS:
    b = common.grain(row, GRAIN_MAT)
    if BASE:
        b.groupMask = 1 | common.BASE_BIT      # walls keep 1: grain-wall, grain-base, never base-wall
    O.bodies.append(b)
    KEEP.append(b)

WALL_BODIES = [[] for _ in P.WALL_NAMES]
for wall, x0, y0, x1, y1 in SEGMENTS:
    b = common.wall_box(x0, y0, x1, y1, WALL_MAT[int(wall)])
    WALL_BODIES[int(wall)].append(O.bodies.append(b))
    KEEP.append(b)

BASE_BODIES = []
for row in BASE:
    b = common.base_sphere(row, BASE_MAT)
    BASE_BODIES.append(O.bodies.append(b))
    KEEP.append(b)

NB, STATES, MASS, INV_I, RADIUS, WALL_OF = common.bodies(WALL_BODIES, base_bodies=BASE_BODIES)

# ---------------------------------------------------------------------------------------------------
# the contact model's per-contact parts (see the header)


# the contact model's numbers as plain globals: it runs for every contact of every step
C0, NO_TENSION, DT = P.C0, P.NO_TENSION, P.DT
MU_R, ROLLING_EPSD, KR_FACTOR, ETA_R = P.MU_R, P.ROLLING_EPSD, P.KR_FACTOR, P.ETA_R
ROLL_SPRING = {}   # (id1, id2) -> the rolling spring's torque on id1 (N m), for the contacts of the last step


def rocking_inverse(k):
    """1/(I + m r^2) of body k about its contact point (0 for a wall)."""
    m = MASS[k]
    return 1.0 / (1.0 / INV_I[k] + m * RADIUS[k] ** 2) if m > 0.0 else 0.0


def rolling_spring(key, dw, fn, reff, springs):
    """The epsd rolling torque (N m) on body key[0] of the contact key; the spring's new torque goes
    into springs[key]."""
    kr = KR_FACTOR * reff * reff
    mk = ROLL_SPRING.get(key, 0.0) - kr * dw * DT
    cap = MU_R * reff * fn if fn > 0.0 else 0.0
    if abs(mk) >= cap:
        mk = cap if mk > 0.0 else -cap
        springs[key] = mk
        return mk
    springs[key] = mk
    if ETA_R > 0.0:
        irinv = rocking_inverse(key[0]) + rocking_inverse(key[1])
        return mk - ETA_R * 2.0 * math.sqrt(kr / irinv) * dw
    return mk


def contact_model():
    global ROLL_SPRING
    rolling = MU_R > 0.0
    if rolling:
        w = [s.angVel[2] for s in STATES]
        torque = [0.0] * NB
        springs = {}
    for I in O.interactions.all(True):     # real interactions only (contacts), not the collider's pairs
        ph = I.phys
        a = I.id1
        b = I.id2
        fn = ph.Fn + ph.Fv             # kn*delta + cn*vn as the law computed it, before its clip
        if ph.cs != 0.0:
            fn = new_contact(I, ph, a, b, fn)
        elif fn < 0.0:
            if NO_TENSION:
                fn = 0.0               # the force the law applied (and the reference's rolling torque sees)
            else:
                give_back_pull(I, a, b, fn)
        dw = w[a] - w[b] if rolling else 0.0
        # the constant torque acts only on a spinning, loaded contact: the others cost no more here
        if rolling and (ROLLING_EPSD or (dw != 0.0 and fn != 0.0)):
            ra, rb = RADIUS[a], RADIUS[b]
            reff = ra * rb / (ra + rb) if (ra > 0.0 and rb > 0.0) else ra + rb
            if ROLLING_EPSD:
                m = rolling_spring((a, b), dw, fn, reff, springs)
            else:
                m = MU_R * reff * abs(fn)
                stop = abs(dw) / (DT * (INV_I[a] + INV_I[b]))   # what stops the relative spin this step
                if m > stop:
                    m = stop
                if dw > 0.0:
                    m = -m
            torque[a] += m
            torque[b] -= m
    if rolling:
        ROLL_SPRING = springs      # a contact that ended takes its spring with it
        for k in range(N):
            if torque[k] != 0.0:
                O.forces.addT(k, (0.0, 0.0, torque[k]))


def new_contact(I, ph, a, b, fn_law):
    """Exact dashpot of a contact made in this step, and this step's force corrected to it."""
    ma, mb = MASS[a], MASS[b]
    meff = ma * mb / (ma + mb) if (ma > 0.0 and mb > 0.0) else ma + mb
    cn = C0 * math.sqrt(meff)
    fv = ph.Fv * (cn / ph.cn) if ph.cn != 0.0 else 0.0      # Fv = cn*vn
    ph.cn = cn
    ph.cs = 0.0
    ph.Fv = fv
    applied = max(fn_law, 0.0)                               # what the law applied
    fn = ph.Fn + fv
    if NO_TENSION and fn < 0.0:
        fn = 0.0
    n = I.geom.normal
    delta = n * (fn - applied)
    # the law capped the tangential spring at mu*applied; the cap is mu*max(fn, 0)
    fs = ph.shearForce
    s = fs.norm()
    cap = ph.tangensOfFrictionAngle * max(fn, 0.0)
    if s > cap:
        new = fs * (cap / s)
        delta = delta + (new - fs)
        ph.shearForce = new
    if delta.norm() > 0.0:
        # the law adds -force to id1 and +force to id2, and the torques c x force
        cp = I.geom.contactPoint
        O.forces.addF(a, -delta)
        O.forces.addF(b, delta)
        O.forces.addT(a, -(cp - STATES[a].pos).cross(delta))
        O.forces.addT(b, (cp - STATES[b].pos).cross(delta))
    return fn


def give_back_pull(I, a, b, fn):
    """The law clips Fn at zero; a scene with no_tension = false keeps the dashpot's pull. The law's
    tangential force stays at its cap mu*max(Fn, 0) = 0 (spring reset), as in the reference."""
    delta = I.geom.normal * fn
    O.forces.addF(a, -delta)
    O.forces.addF(b, delta)


def friction_drop():
    """The scene's friction drop: new coefficients for the materials, the MatchMaker (contacts made
    later) and every existing contact."""
    mu = P.FRICTION if P.DROP_FRICTION is None else P.DROP_FRICTION
    walls = list(P.WALL_FRICTION) if P.DROP_WALL_FRICTION is None else [P.DROP_WALL_FRICTION] * len(P.WALL_NAMES)
    mub = common.base_friction_after() if BASE else None
    O.materials[GRAIN_MAT].frictionAngle = math.atan(mu)
    for m, muw in zip(WALL_MAT, walls):
        O.materials[m].frictionAngle = math.atan(muw)
    if BASE_MAT is not None:
        O.materials[BASE_MAT].frictionAngle = math.atan(mub)
    ip2.frictAngle = friction_table(mu, walls, mub)
    for I in O.interactions:
        if I.phys is None:
            continue
        wall = WALL_OF.get(I.id1, WALL_OF.get(I.id2))
        on_base = I.id1 in common.BASE_IDS or I.id2 in common.BASE_IDS
        I.phys.tangensOfFrictionAngle = mub if on_base else mu if wall is None else walls[wall]


def keep_springs(rows=None):
    """The rolling springs for a restart (rows of id1 id2 torque), or set from them: a Python table that
    O.save does not hold."""
    global ROLL_SPRING
    if rows is None:
        return [[a, b, m] for (a, b), m in ROLL_SPRING.items()]
    ROLL_SPRING = {(int(a), int(b)): float(m) for a, b, m in rows}


# ---------------------------------------------------------------------------------------------------
# engines

O.dt = P.DT
O.engines = common.contact_engines(friction_table(P.FRICTION, P.WALL_FRICTION, P.BASE_FRICTION)) + [
    PyRunner(command="contact_model()", iterPeriod=1, initRun=True, dead=not (P.VISCOUS or P.MU_R > 0.0),
             label="contacts"),
    common.motion_engine(),
] + common.after_motion_engines()

common.run(friction_drop, (keep_springs, keep_springs))
