# The native YADE script template of runout's YADE bridge (toolkit/engines/yade.py, model "native").
#
# Text for YADE, never imported by runout. The bridge composes the script from this file's parts, the
# scene's parameter block, and two sections of the exact model's template (toolkit/engines/yade_script.py)
# taken word for word: the monitor (frames, guards, rest criterion) at @MONITOR@ and the release, run
# and summary at @RUN@, so that both models write the same outputs and stop by the same rules.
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
#     yade -n -x -jN SCRIPT [OUTDIR] [--vtk]
#
# -jN runs the C++ loops on N threads (-j1 repeats bit for bit); O.trackEnergy is on (O.energy, and
# utils.unbalancedForce(), printed with every frame as YADE-ENERGY lines and kept in OUTDIR/yade_energy.txt);
# --vtk adds a VTKRecorder (OUTDIR/vtk/, spheres with velocities, the wall boxes, one file per frame).
import json
import math
import os
import sys
import time

import numpy as np
import yade.config
from yade import *  # noqa: F401,F403 (O, ViscElMat, sphere, box, ... as in any YADE script)
from yade import utils

# @PARAMETERS@ (the block below is written by runout from the scene)
# @END-PARAMETERS@

HERE = os.path.dirname(os.path.abspath(sys.argv[0]))
ARGS = [a for a in sys.argv[1:] if not a.startswith("--")]
VTK = "--vtk" in sys.argv[1:]
OUT = os.path.abspath(ARGS[0]) if ARGS else os.path.join(HERE, "out")
os.makedirs(OUT, exist_ok=True)
O.trackEnergy = True


def read_table(name):
    """Rows of numbers from a whitespace-separated text file next to this script ('#' comments)."""
    rows = []
    with open(os.path.join(HERE, name)) as fh:
        for line in fh:
            line = line.strip()
            if line and not line.startswith("#"):
                rows.append([float(v) for v in line.split()])
    return rows


GRAINS = read_table("particles.txt")     # x y r vx vy omega mass inertia
SEGMENTS = read_table("walls.txt")       # wall x0 y0 x1 y1
N = len(GRAINS)


def radius_class(r):
    """Index of the radius class (WALL_CLASSES: [r_lo, r_hi] m) of a grain of radius r."""
    for c, (lo, hi) in enumerate(WALL_CLASSES):
        if r <= hi * (1.0 + 1e-12):
            return c
    return len(WALL_CLASSES) - 1


# ---------------------------------------------------------------------------------------------------
# materials: one per grain, one per wall and radius class

GRAIN_CLASS = [radius_class(row[2]) for row in GRAINS]
GRAIN_MATS = [O.materials.append(ViscElMat(young=KN / row[2], poisson=KT / KN, en=EN, et=1.0,
                                           frictionAngle=math.atan(FRICTION), density=DENSITY,
                                           mR=MU_R * row[2] / (2.0 * OMEGA_C), mRtype=1))
              for row in GRAINS]
GRAIN_MAT = GRAIN_MATS[0] if GRAIN_MATS else -1
# WALL_MATS[wall][class]; a class's young gives kn = KN at its geometric-mean radius
WALL_MATS = [[O.materials.append(ViscElMat(young=KN / math.sqrt(lo * hi), poisson=KT / KN, en=EN, et=1.0,
                                           frictionAngle=math.atan(mu), density=DENSITY, mR=0.0, mRtype=1,
                                           label="wall:%s:%d" % (name, c)))
              for c, (lo, hi) in enumerate(WALL_CLASSES)]
             for name, mu in zip(WALL_NAMES, WALL_FRICTION)]


def friction_table(mu_grains, mu_walls):
    """Friction angle per pair of material ids, for Ip2's frictAngle MatchMaker: grain pairs take
    mu_grains (the fallback value); a grain meets only the walls' copies of its own radius class."""
    pairs = [(GRAIN_MATS[i], WALL_MATS[w][GRAIN_CLASS[i]], math.atan(mu))
             for w, mu in enumerate(mu_walls) for i in range(N)]
    return MatchMaker(matches=pairs, algo="val", val=math.atan(mu_grains))


# ---------------------------------------------------------------------------------------------------
# bodies: grains (ids 0..N-1, in the input order), then the wall boxes
#
# groupMask: bit 0 for every grain (grain pairs), bit c + 1 for the grains of radius class c and their
# walls' copies; two bodies interact only where their masks share a bit

KEEP = []       # Python keeps every body it made: see the exact script (a C++ deletion must not free it)
for (x, y, r, vx, vy, w, m, inertia), mat, c in zip(GRAINS, GRAIN_MATS, GRAIN_CLASS):
    b = sphere((x, y, 0.0), r, material=mat)
    b.state.mass = m                              # the scene's shape, not YADE's default sphere
    b.state.inertia = (inertia, inertia, inertia)
    b.state.vel = (vx, vy, 0.0)
    b.state.angVel = (0.0, 0.0, w)
    b.state.blockedDOFs = "zXY"                   # translation in x, y; rotation about z only
    b.groupMask = 1 | (2 << c)
    O.bodies.append(b)
    KEEP.append(b)

M_MAX = max(row[6] for row in GRAINS)
WALL_MASS = 1e30 * M_MAX          # Ip2's reduced mass of a grain-wall contact is then the grain's own
WALL_BODIES = [[] for _ in WALL_NAMES]
for wall, x0, y0, x1, y1 in SEGMENTS:
    length = math.hypot(x1 - x0, y1 - y0)
    angle = math.atan2(y1 - y0, x1 - x0)
    for c in range(len(WALL_CLASSES)):
        b = box(center=(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0),
                extents=(0.5 * length, WALL_HALF_THICKNESS, Z_HALF),
                orientation=Quaternion((0, 0, 1), angle), fixed=True, material=WALL_MATS[int(wall)][c])
        b.state.mass = WALL_MASS
        b.groupMask = 2 << c
        WALL_BODIES[int(wall)].append(O.bodies.append(b))
        KEEP.append(b)

NB = len(O.bodies)
STATES = [b.state for b in O.bodies]                       # kept: still readable after a deletion
MASS = [row[6] for row in GRAINS] + [0.0] * (NB - N)       # 0: a wall (infinitely heavy)
INV_I = [1.0 / row[7] for row in GRAINS] + [0.0] * (NB - N)
RADIUS = [row[2] for row in GRAINS] + [0.0] * (NB - N)
WALL_OF = {bid: k for k, ids in enumerate(WALL_BODIES) for bid in ids}

# @MONITOR@ (the exact script's monitor: outputs, guards and the rest criterion)


def kinetic_energy():
    """Translation + rotation (J) of the grains in the domain, from the half-step velocities: YADE's own
    sum over its dynamic bodies (the grains; the walls are fixed), the same number as the exact script's
    Python loop, in C++."""
    return utils.kineticEnergy()


def friction_drop():
    """The scene's friction drop: a new MatchMaker (contacts made later) and new coefficients on every
    existing contact."""
    mu = FRICTION if DROP_FRICTION is None else DROP_FRICTION
    walls = list(WALL_FRICTION) if DROP_WALL_FRICTION is None else [DROP_WALL_FRICTION] * len(WALL_NAMES)
    ip2.frictAngle = friction_table(mu, walls)
    for I in O.interactions:
        if I.phys is None:
            continue
        wall = WALL_OF.get(I.id1, WALL_OF.get(I.id2))
        I.phys.tangensOfFrictionAngle = mu if wall is None else walls[wall]


ENERGY_ROWS = []


def yade_energy():
    """YADE's own energy budget (O.energy) and unbalanced force, with every frame."""
    k = O.iter + 1
    terms = dict(O.energy.items())
    unbalanced = utils.unbalancedForce() if O.interactions.countReal() else float("nan")
    ENERGY_ROWS.append([k, k * DT, unbalanced, terms])
    print("YADE-ENERGY t=%.6g unbalanced=%.4g %s" % (k * DT, unbalanced,
                                                     " ".join("%s=%.6g" % kv for kv in sorted(terms.items()))))


# ---------------------------------------------------------------------------------------------------
# engines

O.dt = DT
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()],
                    [Ip2_ViscElMat_ViscElMat_ViscElPhys(frictAngle=friction_table(FRICTION, WALL_FRICTION),
                                                         label="ip2")],
                    [Law2_ScGeom_ViscElPhys_Basic()]),
    NewtonIntegrator(gravity=(GRAVITY[0], GRAVITY[1], 0.0), damping=LOCAL_DAMPING, label="newton"),
    DomainLimiter(lo=(BOUNDS[0], BOUNDS[1], -1.0), hi=(BOUNDS[2], BOUNDS[3], 1.0), iterPeriod=1, initRun=True,
                  label="domain"),
    PyRunner(command="friction_drop()", iterPeriod=1, firstIterRun=max(DROP_STEP - 1, 0), nDo=1,
             dead=DROP_STEP < 1, label="drop"),
    # the monitor: a PyRunner fires at the end of step k = firstIterRun + 1 + j*iterPeriod; each one
    # covers one kind of due step (checks, kinetic-energy samples, frames, the first step)
    PyRunner(command="monitor()", iterPeriod=CHECK, firstIterRun=CHECK - 1, label="checks"),
    PyRunner(command="monitor()", iterPeriod=SAMPLE, firstIterRun=SAMPLE - 1, label="samples"),
    PyRunner(command="monitor()", iterPeriod=OUT_EVERY, firstIterRun=OUT_EVERY - 1, label="frames"),
    PyRunner(command="monitor()", iterPeriod=1, initRun=True, nDo=1, label="first_frame"),
    PyRunner(command="monitor()", iterPeriod=1, firstIterRun=max(DROP_STEP - 1, 0), nDo=1, dead=DROP_STEP < 1,
             label="drop_sample"),
    PyRunner(command="yade_energy()", iterPeriod=OUT_EVERY, firstIterRun=OUT_EVERY - 1, label="energy"),
]
if VTK:
    os.makedirs(os.path.join(OUT, "vtk"), exist_ok=True)
    O.engines = O.engines + [VTKRecorder(fileName=os.path.join(OUT, "vtk", "runout-"),
                                         recorders=["spheres", "velocity", "boxes"], iterPeriod=OUT_EVERY,
                                         initRun=True, label="vtk")]

# @RUN@ (the exact script's release, run and summary)

atomic_write("yade_energy.txt", "# step t unbalanced_force O.energy terms (J) as JSON\n" + "".join(
    "%d %r %r %s\n" % (k, t, u, json.dumps(terms, sort_keys=True)) for k, t, u, terms in ENERGY_ROWS))
