# A quasi-2D granular flow for YADE (the scene's name: NAME below), written by runout 0.1.0:
# the NATIVE model (YADE's own C++ engines; runout_yade.py beside it is the exact model).
#
#     yade -n -x -j 1 runout_yade_native.py [OUTDIR] [--vtk]     (OUTDIR defaults to ./out)
#
# particles.txt and walls.txt beside this script hold the grains and the wall segments.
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

# ---- scene parameters (written by runout; SI units) ----
# scene_sha256 ae8c858e457b79cda633a73f47afe25454f53f47d80dafd8518a96730beaba96, packing seed 1, runout 0.1.0
NAME = 'friction-drop-wedge'
SHAPE = 'sphere'                # mass and inertia per grain are in particles.txt
DENSITY = 2650.0           # kg/m^3
KN = 10000.0                # N/m, contact normal stiffness (every contact)
KT = 5000.0                # N/m, contact tangential stiffness
VISCOUS = True           # normal dashpot on
ZETA = 0.2552756376486514   # damping ratio, cn = 2*ZETA*sqrt(m_eff*KN): head-on restitution 0.5 with the no-tension clip
C0 = 51.055127529730285   # kg^0.5/s: every contact's dashpot cn = C0*sqrt(m_eff) = 2*ZETA*sqrt(m_eff*KN)
NO_TENSION = True        # clip Fn at zero
FRICTION = 0.5          # grain-grain Coulomb coefficient
MU_R = 0.6              # rolling resistance coefficient
ROLLING_EPSD = True      # rolling law: elastic-plastic spring-dashpot (else the constant torque)
KR_FACTOR = 5000.0   # N/m: the rolling spring k_r = KR_FACTOR*r_eff^2 (N m/rad)
ETA_R = 0.0             # the rolling dashpot's ratio to critical, below the cap
LOCAL_DAMPING = 0.0     # Cundall's alpha (NewtonIntegrator.damping)
GRAVITY = (0.0, -9.81)
BOUNDS = (-0.02, -0.05, 1.85, 0.45)   # grains outside are deleted
WALL_NAMES = ['slope']
WALL_FRICTION = [0.9]
GATE = None                   # wall removed at t = 0
WALL_HALF_THICKNESS = 1.0036568472686999e-12   # m
Z_HALF = 0.0014992794453258522               # m, the boxes' half depth along z
DT = 8.044384099334417e-06      # s: run.dt_fraction 0.2 x the critical step 4.0221920496672083e-05 s
DURATION = 4.0
TOTAL_STEPS = 497242
OUT_EVERY = 3108              # steps between frames
SAMPLE = 310                 # steps between kinetic-energy samples and rest checks
CHECK = 310                  # steps between NaN / overlap / leak checks
DROP_STEP = 12431               # friction drop after this step (-1: none)
DROP_FRICTION = None
DROP_WALL_FRICTION = 0.3
REST_FRACTION = 0.0001   # at rest: KE < this x its peak since release,
REST_SPEED = 0.014032728652479492   # m/s: and no grain faster,
REST_WINDOW = 6828            # steps: at every check for this long (0.0549252 s)
REST_AFTER = 12431
MAX_OVERLAP = 0.5
# the native model (YADE's own engines)
EN = 0.499567766720139   # ViscElMat.en: YADE's solve of cn from it gives ZETA (relative error -6.2e-14)
WALL_CLASSES = [(0.0010036568472686998, 0.0010413830008148563), (0.0010449593833186859, 0.0010831025827964856), (0.0010878043818914058, 0.0011303623609118583), (0.0011327277157593889, 0.0011780764288743494), (0.001181665695722637, 0.0012290397802430597), (0.00123162001814369, 0.0012812450332610587), (0.0012852822989762491, 0.0013373446977173887), (0.0013441881128622457, 0.0013956718441748782), (0.0013995678455029391, 0.0014566256533387583), (0.0014655892386777614, 0.0014992794453258522)]   # m, radius classes of the wall boxes (grain-wall kn within 1 %)
OMEGA_C = 478.73164963201265   # rad/s: the viscous rolling torque equals mu_r*r_eff*|Fn| at this spin
# ---- end of parameters ----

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

# outputs, guards and the rest criterion (every step, after the motion; cheap unless something is due)

STEP_RATE = {"t0": None}
STATE = {"peak": 0.0, "quiet_since": None, "frames": [], "energy": [], "status": "ok", "stop": "duration",
         "message": "", "next_out": OUT_EVERY,
         "alive": list(range(N)), "last_pos": None, "deleted": 0, "stopped": False, "last_k": -1}
ACTIVE_SEGMENTS = np.array([s[1:] for s in SEGMENTS if WALL_NAMES[int(s[0])] != GATE], dtype=float).reshape(-1, 4)
SEGMENT_WALL = [WALL_NAMES[int(s[0])] for s in SEGMENTS if WALL_NAMES[int(s[0])] != GATE]


def positions(ids):
    p = np.empty((len(ids), 2))
    for k, i in enumerate(ids):
        q = STATES[i].pos
        p[k, 0] = q[0]
        p[k, 1] = q[1]
    return p


def crossed(p0, p1):
    """(particle row, segment) of the first path p0 -> p1 that crosses an active wall segment, or None."""
    if len(ACTIVE_SEGMENTS) == 0 or len(p0) == 0:
        return None
    a, b = ACTIVE_SEGMENTS[:, :2], ACTIVE_SEGMENTS[:, 2:]
    P, Q = p0[:, None, :], p1[:, None, :]

    def orient(o, u, v):
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])

    d1, d2 = orient(a, b, P), orient(a, b, Q)
    d3, d4 = orient(P, Q, a), orient(P, Q, b)
    hit = (d1 * d2 < 0.0) & (d3 * d4 < 0.0)
    if not hit.any():
        return None
    i, s = np.argwhere(hit)[0]
    return int(i), int(s)


def write_frame(k):
    """Grains in the domain at step k: id x y r vx vy omega (velocities at the half step, as leapfrog
    keeps them), and the contacts' parameters as YADE uses them."""
    name = "frame_%05d.txt" % len(STATE["frames"])
    rows = ["# step %d t %r" % (k, k * DT), "# id x y r vx vy omega"]
    for i in STATE["alive"]:
        s = STATES[i]
        rows.append("%d %r %r %r %r %r %r" % (i, s.pos[0], s.pos[1], RADIUS[i], s.vel[0], s.vel[1], s.angVel[2]))
    atomic_write(name, "\n".join(rows) + "\n")
    crow = ["# id1 id2 wall kn ks cn tan_phi fn"]
    for I in O.interactions:
        ph = I.phys
        if ph is None:
            continue
        crow.append("%d %d %s %r %r %r %r %r" % (I.id1, I.id2, WALL_NAMES[WALL_OF[I.id1]] if I.id1 in WALL_OF else "-",
                                                 ph.kn, ph.ks, ph.cn, ph.tangensOfFrictionAngle, ph.Fn + ph.Fv))
    atomic_write("contacts_%05d.txt" % len(STATE["frames"]), "\n".join(crow) + "\n")
    if not STATE["frames"]:
        # the parameters YADE really uses, read back from its interactions (the first few contacts)
        for line in crow[1:21]:
            print("RUNOUT-CONTACT " + line)
    STATE["frames"].append([k, k * DT, name])


def atomic_write(name, text):
    tmp = os.path.join(OUT, "." + name + ".part")
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, os.path.join(OUT, name))


def kinetic_energy():
    """Translation + rotation (J) of the grains in the domain, from the half-step velocities."""
    ke = 0.0
    for i in STATE["alive"]:
        s = STATES[i]
        v = s.vel
        w = s.angVel[2]
        ke += 0.5 * MASS[i] * (v[0] * v[0] + v[1] * v[1]) + 0.5 * w * w / INV_I[i]
    return ke


def max_speed():
    """The fastest grain's speed (m/s, half-step velocity) in the domain; 0 if none."""
    v2 = 0.0
    for i in STATE["alive"]:
        v = STATES[i].vel
        v2 = max(v2, v[0] * v[0] + v[1] * v[1])
    return math.sqrt(v2)


def stop(status, message, reason=None):
    """End the run: status ok | unstable; reason (runout's stop field) at_rest | all_lost | unstable."""
    STATE["status"], STATE["message"], STATE["stopped"] = status, message, True
    STATE["stop"] = reason or status
    O.pause()


def monitor(k=None):
    """Run at the end of the steps where something is due (see the PyRunners below); once per step.
    ``k``: the steps done, when called after the run (the last chunk ends between two checks)."""
    if k is None:
        k = O.iter + 1                  # steps done once this step is complete
    if k == STATE["last_k"]:
        return
    STATE["last_k"] = k
    if k == 1:
        write_frame(k)                  # the reference's first frame is after its first step
    if domain.nDeleted != STATE["deleted"]:
        gone = [i for i in STATE["alive"] if O.bodies[i] is None]
        STATE["deleted"] = domain.nDeleted
        if STATE["last_pos"] is not None and gone:
            rows = [STATE["alive"].index(i) for i in gone]
            hit = crossed(STATE["last_pos"][rows], positions(gone))
            if hit is not None:
                return stop("unstable", "unstable at step %d (t = %.6g s): particle %d crossed wall '%s' and left "
                            "the domain behind it (tunnelling)" % (k, k * DT, gone[hit[0]], SEGMENT_WALL[hit[1]]))
        keep = [n for n, i in enumerate(STATE["alive"]) if O.bodies[i] is not None]
        if STATE["last_pos"] is not None:
            STATE["last_pos"] = STATE["last_pos"][keep]
        STATE["alive"] = [STATE["alive"][n] for n in keep]
    due_out = k >= STATE["next_out"]
    due_sample = k % SAMPLE == 0 or due_out or k == DROP_STEP or k == TOTAL_STEPS
    if k % CHECK == 0 or due_sample:
        p = positions(STATE["alive"])
        if not np.isfinite(p).all():
            return stop("unstable", "unstable at step %d (t = %.6g s): a position became NaN/inf" % (k, k * DT))
        if STATE["last_pos"] is not None:
            hit = crossed(STATE["last_pos"], p)
            if hit is not None:
                return stop("unstable", "unstable at step %d (t = %.6g s): particle %d crossed wall '%s' between two "
                            "checks (tunnelling)"
                            % (k, k * DT, STATE["alive"][hit[0]], SEGMENT_WALL[hit[1]]))
        STATE["last_pos"] = p
        ratio = utils.maxOverlapRatio() if O.interactions.countReal() else 0.0
        if ratio > MAX_OVERLAP:
            return stop("unstable", "unstable at step %d (t = %.6g s): an overlap exceeded %.0f%% of the contact's "
                        "mean radius" % (k, k * DT, 100 * MAX_OVERLAP))
    if not due_sample:
        return
    ke = kinetic_energy()
    if k > REST_AFTER:
        STATE["peak"] = max(STATE["peak"], ke)
    # runout's rest rule (toolkit.physics.RestRule): quiet at every check for REST_WINDOW steps; the
    # fastest grain is looked for (a Python loop) only where the kinetic energy is low enough
    low = k > REST_AFTER and REST_FRACTION > 0 and STATE["peak"] > 0 and ke < REST_FRACTION * STATE["peak"]
    vmax = max_speed() if low else float("nan")
    STATE["energy"].append([k, k * DT, ke, vmax])
    if due_out:
        write_frame(k)
        STATE["next_out"] += OUT_EVERY
    now = time.time()
    rate = k * N / max(now - STEP_RATE["t0"], 1e-9)
    print("RUNOUT-PROGRESS t=%.6g steps=%d rate=%.4g" % (k * DT, k, rate))
    sys.stdout.flush()
    if k > REST_AFTER:
        if not STATE["alive"]:
            return stop("ok", "every particle left the domain", "all_lost")
        if low and vmax < REST_SPEED:
            if STATE["quiet_since"] is None:
                STATE["quiet_since"] = k
            if k - STATE["quiet_since"] >= REST_WINDOW:
                return stop("ok", "at rest: kinetic energy below %g x its peak and no grain faster than %.3g m/s "
                            "for %d steps" % (REST_FRACTION, REST_SPEED, REST_WINDOW), "at_rest")
        else:
            STATE["quiet_since"] = None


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

# release: the gate's boxes go at t = 0 (the grains were settled against it); a drop at t = 0 now
if GATE is not None:
    for bid in WALL_BODIES[WALL_NAMES.index(GATE)]:
        O.bodies.erase(bid)
if DROP_STEP == 0:
    friction_drop()

print("RUNOUT-START yade %s, %d grains, %d wall boxes, dt = %r s, up to %d steps"
      % (yade.config.version, N, len(SEGMENTS), DT, TOTAL_STEPS))
sys.stdout.flush()
STATE["last_pos"] = positions(STATE["alive"])     # where the leak check starts from
t0 = time.time()
STEP_RATE["t0"] = t0
O.run(TOTAL_STEPS, True)
wall_seconds = time.time() - t0
steps = O.iter
if not STATE["stopped"]:
    monitor(steps)                  # the grains that left or crossed since the last check
if not STATE["stopped"]:
    STATE["message"] = "reached run.duration = %g s" % DURATION
if not STATE["frames"] or STATE["frames"][-1][0] != steps:
    write_frame(steps)
if not STATE["energy"] or STATE["energy"][-1][0] != steps:
    STATE["energy"].append([steps, steps * DT, kinetic_energy(), float("nan")])
atomic_write("energy.txt", "# step t kinetic max_speed (nan: not looked for)\n"
             + "".join("%d %r %r %r\n" % tuple(e) for e in STATE["energy"]))
summary = {"status": STATE["status"], "stop": STATE["stop"], "message": STATE["message"], "steps": steps,
           "simulated_time": steps * DT,
           "n_particles": N, "lost": N - len(STATE["alive"]), "wall_seconds": wall_seconds,
           "yade_version": yade.config.version, "frames": STATE["frames"]}
atomic_write("summary.json", json.dumps(summary, indent=1) + "\n")
print("RUNOUT-END %s: %s (%d steps in %.3f s)" % (STATE["status"], STATE["message"], steps, wall_seconds))
sys.stdout.flush()

atomic_write("yade_energy.txt", "# step t unbalanced_force O.energy terms (J) as JSON\n" + "".join(
    "%d %r %r %s\n" % (k, t, u, json.dumps(terms, sort_keys=True)) for k, t, u, terms in ENERGY_ROWS))
