# runout's YADE runner, the NATIVE model: a quasi-2D granular flow on YADE's own C++ engines only.
#
#     yade -n -x -jN runout_yade_native.py [SCENE_FOLDER [OUTDIR]] [--vtk] [--resume]
#
# SCENE_FOLDER (default: this script's folder) holds parameters.json, particles.txt and walls.txt, written
# by runout (see runout_yade_common.py beside this script, which both models import); OUTDIR defaults to
# SCENE_FOLDER/out. runout_yade.py beside it is the exact model of the same folder.
#
# The model is runout's reference 2D DEM as far as YADE's own C++ engines can follow it; every step runs
# in C++ (Python only in the monitor's checks every CHECK steps, and at samples and frames):
#   * grains are Sphere bodies moving in the x-y plane only (blockedDOFs 'zXY'), with the mass and
#     moment of inertia of the scene's shape (sphere or disk) set explicitly on each body;
#   * ViscoelasticPM (ViscElMat + Ip2_ViscElMat_ViscElMat_ViscElPhys + Law2_ScGeom_ViscElPhys_Basic):
#     normal force kn*delta + cn*vn clipped at zero, Cundall's tangential spring ks capped at mu*|Fn|;
#   * every grain has its own ViscElMat with young = KN/r and poisson = KT/KN: Ip2 makes each body's
#     stiffness 2*young*r = 2*KN and puts the two in series, so every grain pair gets kn = KN, ks = KT;
#   * the dashpot of each contact is YADE's own: Ip2 solves cn from the restitution EN for the contact's
#     kn and reduced mass (a wall body is given a huge mass, so a grain-wall contact uses the grain's own);
#     EN is chosen so that YADE's Newton solve (it stops at 1 % error in restitution) lands on the
#     reference's dashpot cn = 2*ZETA*sqrt(m_eff*kn);
#   * a wall box meets a grain with the grain's radius, so its stiffness 2*young*r grows with r: each wall
#     segment is one box per radius class (WALL_CLASSES), the copies seen only by the grains of their class
#     (Body.groupMask), each with the young that gives kn = KN at the class's geometric-mean radius;
#   * friction per grain pair and per wall: Ip2's frictAngle MatchMaker (by material ids);
#   * rolling resistance is ViscElMat's mR with mRtype = 1, which YADE applies as a viscous torque
#     mR*|Fn|*(relative spin) (not the reference's constant torque mu_r*r_eff*|Fn|): the grains' mR =
#     MU_R*r/(2*OMEGA_C) and the walls' mR = 0 give mR = MU_R*r_eff/OMEGA_C per contact (r_eff =
#     r1*r2/(r1 + r2), against a wall r), equal to the reference's torque at a relative spin of OMEGA_C;
#   * Cundall's local damping in NewtonIntegrator.damping when the scene asks for it;
#   * walls: each straight segment of the slope and the walls is a thin fixed Box centred on it;
#   * leapfrog integration with the reference's time step; grains leaving the domain are deleted.
#
# -jN runs the C++ loops on N threads (-j1 repeats bit for bit); O.trackEnergy is on (O.energy, and
# utils.unbalancedForce(), printed with every frame as YADE-ENERGY lines and kept in OUTDIR/yade_energy.txt);
# --vtk adds a VTKRecorder (OUTDIR/vtk/, spheres with velocities, the wall boxes, one file per frame).
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))   # runout_yade_common.py is beside us

from yade import *  # noqa: F401,F403,E402 (O, ViscElMat, MatchMaker, ... as in any YADE script)
from yade import utils  # noqa: E402

import runout_yade_common as common  # noqa: E402
from runout_yade_common import monitor  # noqa: E402,F401 (the PyRunners' command)

P = common.open_scene("native", flags=("--vtk",))
GRAINS, SEGMENTS, N, BASE = common.GRAINS, common.SEGMENTS, common.N, common.BASE
OUT = common.OUT
VTK = "--vtk" in common.FLAGS
O.trackEnergy = True


def radius_class(r):
    """Index of the radius class (P.WALL_CLASSES: [r_lo, r_hi] m) of a grain of radius r."""
    for c, (lo, hi) in enumerate(P.WALL_CLASSES):
        if r <= hi * (1.0 + 1e-12):
            return c
    return len(P.WALL_CLASSES) - 1


# ---------------------------------------------------------------------------------------------------
# materials: one per grain, one per wall and radius class

GRAIN_CLASS = [radius_class(row[2]) for row in GRAINS]
GRAIN_MATS = [O.materials.append(ViscElMat(young=P.KN / row[2], poisson=P.KT / P.KN, en=P.EN, et=1.0,
                                           frictionAngle=math.atan(P.FRICTION), density=P.DENSITY,
                                           mR=P.MU_R * row[2] / (2.0 * P.OMEGA_C), mRtype=1))
              for row in GRAINS]
GRAIN_MAT = GRAIN_MATS[0] if GRAIN_MATS else -1
# WALL_MATS[wall][class]; a class's young gives kn = P.KN at its geometric-mean radius
WALL_MATS = [[O.materials.append(ViscElMat(young=P.KN / math.sqrt(lo * hi), poisson=P.KT / P.KN, en=P.EN, et=1.0,
                                           frictionAngle=math.atan(mu), density=P.DENSITY, mR=0.0, mRtype=1,
                                           label="wall:%s:%d" % (name, c)))
              for c, (lo, hi) in enumerate(P.WALL_CLASSES)]
             for name, mu in zip(P.WALL_NAMES, P.WALL_FRICTION)]


# a rough base's fixed grains: one material per base radius, made as a grain's (young = KN/r: kn = KN with any
# grain, in series), its rolling mR as a grain's (the pair's mR = MU_R*r_eff/OMEGA_C)
BASE_MATS = {r: O.materials.append(ViscElMat(young=P.KN / r, poisson=P.KT / P.KN, en=P.EN, et=1.0,
                                             frictionAngle=math.atan(P.BASE_FRICTION), density=P.DENSITY,
                                             mR=P.MU_R * r / (2.0 * P.OMEGA_C), mRtype=1, label="base:%r" % r))
             for r in sorted({row[2] for row in BASE})}


def friction_table(mu_grains, mu_walls, mu_base=None):
    """Friction angle per pair of material ids, for Ip2's frictAngle MatchMaker: grain pairs take
    mu_grains (the fallback value); a grain meets only the walls' copies of its own radius class."""
    pairs = [(GRAIN_MATS[i], WALL_MATS[w][GRAIN_CLASS[i]], math.atan(mu))
             for w, mu in enumerate(mu_walls) for i in range(N)]
    pairs += [(GRAIN_MATS[i], m, math.atan(mu_base)) for m in BASE_MATS.values() for i in range(N)]
    return MatchMaker(matches=pairs, algo="val", val=math.atan(mu_grains))


# ---------------------------------------------------------------------------------------------------
# bodies: grains (ids 0..N-1, in the input order), then the wall boxes
#
# groupMask: bit 0 for every grain (grain pairs), bit c + 1 for the grains of radius class c and their
# walls' copies; two bodies interact only where their masks share a bit

KEEP = []       # Python keeps every body it made: see the exact runner (a C++ deletion must not free it)
for row, mat, c in zip(GRAINS, GRAIN_MATS, GRAIN_CLASS):
    b = common.grain(row, mat)
    b.groupMask = 1 | (2 << c) | (common.BASE_BIT if BASE else 0)
    O.bodies.append(b)
    KEEP.append(b)

M_MAX = max(row[6] for row in GRAINS)
WALL_MASS = 1e30 * M_MAX          # Ip2's reduced mass of a grain-wall contact is then the grain's own
WALL_BODIES = [[] for _ in P.WALL_NAMES]
for wall, x0, y0, x1, y1 in SEGMENTS:
    for c in range(len(P.WALL_CLASSES)):
        b = common.wall_box(x0, y0, x1, y1, WALL_MATS[int(wall)][c])
        b.state.mass = WALL_MASS
        b.groupMask = 2 << c
        WALL_BODIES[int(wall)].append(O.bodies.append(b))
        KEEP.append(b)


BASE_BODIES = []
for row in BASE:
    b = common.base_sphere(row, BASE_MATS[row[2]])
    b.state.mass = WALL_MASS          # Ip2's reduced mass of a grain-base contact is then the grain's own
    BASE_BODIES.append(O.bodies.append(b))
    KEEP.append(b)

NB, STATES, MASS, INV_I, RADIUS, WALL_OF = common.bodies(WALL_BODIES, kinetic_energy=utils.kineticEnergy,
                                                         base_bodies=BASE_BODIES)


def friction_drop():
    """The scene's friction drop: a new MatchMaker (contacts made later) and new coefficients on every
    existing contact."""
    mu = P.FRICTION if P.DROP_FRICTION is None else P.DROP_FRICTION
    walls = list(P.WALL_FRICTION) if P.DROP_WALL_FRICTION is None else [P.DROP_WALL_FRICTION] * len(P.WALL_NAMES)
    mub = common.base_friction_after() if BASE else None
    ip2.frictAngle = friction_table(mu, walls, mub)
    for I in O.interactions:
        if I.phys is None:
            continue
        wall = WALL_OF.get(I.id1, WALL_OF.get(I.id2))
        on_base = I.id1 in common.BASE_IDS or I.id2 in common.BASE_IDS
        I.phys.tangensOfFrictionAngle = mub if on_base else mu if wall is None else walls[wall]


ENERGY_ROWS = []


def keep_energy_rows(rows=None):
    """yade_energy's rows for a restart, or set from them."""
    if rows is None:
        return list(ENERGY_ROWS)
    ENERGY_ROWS[:] = rows


def yade_energy():
    """YADE's own energy budget (O.energy) and unbalanced force, with every frame."""
    k = O.iter + 1
    terms = dict(O.energy.items())
    unbalanced = utils.unbalancedForce() if O.interactions.countReal() else float("nan")
    ENERGY_ROWS.append([k, k * P.DT, unbalanced, terms])
    print("YADE-ENERGY t=%.6g unbalanced=%.4g %s" % (k * P.DT, unbalanced,
                                                     " ".join("%s=%.6g" % kv for kv in sorted(terms.items()))))


# ---------------------------------------------------------------------------------------------------
# engines

O.dt = P.DT
O.engines = common.contact_engines(friction_table(P.FRICTION, P.WALL_FRICTION, P.BASE_FRICTION)) + [
    common.motion_engine(),
] + common.after_motion_engines() + [
    PyRunner(command="yade_energy()", iterPeriod=P.OUT_EVERY, firstIterRun=P.OUT_EVERY - 1, label="energy"),
]
if VTK:
    os.makedirs(os.path.join(OUT, "vtk"), exist_ok=True)
    O.engines = O.engines + [VTKRecorder(fileName=os.path.join(OUT, "vtk", "runout-"),
                                         recorders=["spheres", "velocity", "boxes"], iterPeriod=P.OUT_EVERY,
                                         initRun=True, label="vtk")]

common.run(friction_drop, (keep_energy_rows, keep_energy_rows))
common.atomic_write("yade_energy.txt", "# step t unbalanced_force O.energy terms (J) as JSON\n" + "".join(
    "%d %r %r %s\n" % (k, t, u, json.dumps(terms, sort_keys=True)) for k, t, u, terms in ENERGY_ROWS))
