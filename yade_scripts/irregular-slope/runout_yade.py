# A quasi-2D granular flow for YADE (the scene's name: NAME below), written by runout 0.1.0.
#
#     yade -n -x runout_yade.py [OUTDIR]          (OUTDIR defaults to ./out; -j1 repeats bit for bit)
#
# particles.txt and walls.txt beside this script hold the grains and the wall segments.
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
# scene_sha256 0742ed2837caf06ccea5ffd8ddf6777d95b6b6ecc8c4a7b1a4a984ef952f0bcf, packing seed 1, runout 0.1.0
NAME = 'irregular-slope'
SHAPE = 'sphere'                # mass and inertia per grain are in particles.txt
DENSITY = 2650.0           # kg/m^3
KN = 10000.0                # N/m, contact normal stiffness (every contact)
KT = 5000.0                # N/m, contact tangential stiffness
VISCOUS = True           # normal dashpot on
ZETA = 0.2552756376486514   # damping ratio, cn = 2*ZETA*sqrt(m_eff*KN): head-on restitution 0.5 with the no-tension clip
C0 = 51.055127529730285   # kg^0.5/s: every contact's dashpot cn = C0*sqrt(m_eff) = 2*ZETA*sqrt(m_eff*KN)
NO_TENSION = True        # clip Fn at zero
FRICTION = 0.5          # grain-grain Coulomb coefficient
MU_R = 0.1              # rolling resistance coefficient
ROLLING_EPSD = False      # rolling law: elastic-plastic spring-dashpot (else the constant torque)
KR_FACTOR = 5000.0   # N/m: the rolling spring k_r = KR_FACTOR*r_eff^2 (N m/rad)
ETA_R = 0.0             # the rolling dashpot's ratio to critical, below the cap
LOCAL_DAMPING = 0.0     # Cundall's alpha (NewtonIntegrator.damping)
GRAVITY = (0.0, -9.81)
BOUNDS = (-0.02, -0.05, 1.95, 0.75)   # grains outside are deleted
WALL_NAMES = ['upper', 'bench', 'lower', 'back', 'gate']
WALL_FRICTION = [0.5, 0.5, 0.5, 0.5, 0.5]
GATE = 'gate'                   # wall removed at t = 0
WALL_HALF_THICKNESS = 1.00102842153231e-12   # m
Z_HALF = 0.0014998955718015447               # m, the boxes' half depth along z
DT = 1.0089689954603068e-05      # s: run.dt_fraction 0.2 x the critical step 5.0448449773015336e-05 s
DURATION = 4.0
TOTAL_STEPS = 396445
OUT_EVERY = 2478              # steps between frames
SAMPLE = 247                 # steps between kinetic-energy samples and rest checks
CHECK = 100                  # steps between NaN / overlap / leak checks
DROP_STEP = -1               # friction drop after this step (-1: none)
DROP_FRICTION = None
DROP_WALL_FRICTION = None
REST_FRACTION = 0.0001   # at rest: KE < this x its peak since release,
REST_SPEED = 0.014014341807756767   # m/s: and no grain faster,
REST_WINDOW = 5445            # steps: at every check for this long (0.0549365 s)
REST_AFTER = 0
MAX_OVERLAP = 0.5
# ---- end of parameters ----

HERE = os.path.dirname(os.path.abspath(sys.argv[0]))
OUT = os.path.abspath(sys.argv[1]) if len(sys.argv) > 1 else os.path.join(HERE, "out")
os.makedirs(OUT, exist_ok=True)


def read_table(name):
    """Rows of numbers from a whitespace-separated text file next to this script ('#' comments)."""
    rows = []
    with open(os.path.join(HERE, name)) as fh:
        for line in fh:
            line = line.strip()
            if line and not line.startswith("#"):
                rows.append([float(v) for v in line.split()])
    return rows


# ---------------------------------------------------------------------------------------------------
# materials: one for the grains, one per wall (its own friction)

GRAINS = read_table("particles.txt")     # x y r vx vy omega mass inertia
SEGMENTS = read_table("walls.txt")       # wall x0 y0 x1 y1
M_MAX = max(row[6] for row in GRAINS)
# Ip2 builds a new contact from the materials' values; the real dashpot of the pair is set by
# contact_model in the same step. The placeholder is the largest cn any contact can have (the heaviest
# grain on a wall), and a tiny cs marks the contact as new (contact_model sets cs = 0).
CN_PLACEHOLDER = C0 * math.sqrt(M_MAX) if VISCOUS else 0.0
NEW_MARK = 1e-300 if VISCOUS else 0.0


def viscel(mu, label):
    # every value twice the contact value: ViscElPhys = the two materials in series
    return ViscElMat(kn=2.0 * KN, ks=2.0 * KT, cn=2.0 * CN_PLACEHOLDER, cs=2.0 * NEW_MARK,
                     frictionAngle=math.atan(mu), density=DENSITY, mR=0.0, mRtype=1, label=label)


GRAIN_MAT = O.materials.append(viscel(FRICTION, "grains"))
WALL_MAT = [O.materials.append(viscel(mu, "wall:" + name)) for name, mu in zip(WALL_NAMES, WALL_FRICTION)]


def friction_table(mu_grains, mu_walls):
    """Friction angle per pair of material ids, for Ip2's frictAngle MatchMaker."""
    pairs = [(GRAIN_MAT, GRAIN_MAT, math.atan(mu_grains))]
    pairs += [(GRAIN_MAT, m, math.atan(mu)) for m, mu in zip(WALL_MAT, mu_walls)]
    return MatchMaker(matches=pairs, algo="val", val=math.atan(mu_grains))


# ---------------------------------------------------------------------------------------------------
# bodies: grains (ids 0..N-1, in the input order), then the wall boxes

N = len(GRAINS)
# Python keeps a reference to every body it created: a body that a C++ engine deletes (DomainLimiter) must
# not be freed there, since freeing a body made in Python needs the interpreter lock (a fatal error)
KEEP = []
for x, y, r, vx, vy, w, m, inertia in GRAINS:
    b = sphere((x, y, 0.0), r, material=GRAIN_MAT)
    b.state.mass = m                              # the scene's shape, not YADE's default sphere
    b.state.inertia = (inertia, inertia, inertia)
    b.state.vel = (vx, vy, 0.0)
    b.state.angVel = (0.0, 0.0, w)
    b.state.blockedDOFs = "zXY"                   # translation in x, y; rotation about z only
    O.bodies.append(b)
    KEEP.append(b)

WALL_BODIES = [[] for _ in WALL_NAMES]
for wall, x0, y0, x1, y1 in SEGMENTS:
    length = math.hypot(x1 - x0, y1 - y0)
    angle = math.atan2(y1 - y0, x1 - x0)
    # a thin box centred on the segment: its long faces lie WALL_HALF_THICKNESS off the segment on either
    # side (two-sided like the reference's wall), its ends are where the segment ends
    b = box(center=(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0),
            extents=(0.5 * length, WALL_HALF_THICKNESS, Z_HALF),
            orientation=Quaternion((0, 0, 1), angle), fixed=True, material=WALL_MAT[int(wall)])
    WALL_BODIES[int(wall)].append(O.bodies.append(b))
    KEEP.append(b)

NB = len(O.bodies)
STATES = [b.state for b in O.bodies]                       # kept: still readable after a deletion
MASS = [row[6] for row in GRAINS] + [0.0] * (NB - N)       # 0: a wall (infinitely heavy)
INV_I = [1.0 / row[7] for row in GRAINS] + [0.0] * (NB - N)
RADIUS = [row[2] for row in GRAINS] + [0.0] * (NB - N)
WALL_OF = {bid: k for k, ids in enumerate(WALL_BODIES) for bid in ids}

# ---------------------------------------------------------------------------------------------------
# the contact model's per-contact parts (see the header)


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


# ---------------------------------------------------------------------------------------------------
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


def friction_drop():
    """The scene's friction drop: new coefficients for the materials, the MatchMaker (contacts made
    later) and every existing contact."""
    mu = FRICTION if DROP_FRICTION is None else DROP_FRICTION
    walls = list(WALL_FRICTION) if DROP_WALL_FRICTION is None else [DROP_WALL_FRICTION] * len(WALL_NAMES)
    O.materials[GRAIN_MAT].frictionAngle = math.atan(mu)
    for m, muw in zip(WALL_MAT, walls):
        O.materials[m].frictionAngle = math.atan(muw)
    ip2.frictAngle = friction_table(mu, walls)
    for I in O.interactions:
        if I.phys is None:
            continue
        wall = WALL_OF.get(I.id1, WALL_OF.get(I.id2))
        I.phys.tangensOfFrictionAngle = mu if wall is None else walls[wall]


# ---------------------------------------------------------------------------------------------------
# engines

O.dt = DT
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()],
                    [Ip2_ViscElMat_ViscElMat_ViscElPhys(frictAngle=friction_table(FRICTION, WALL_FRICTION), label="ip2")],
                    [Law2_ScGeom_ViscElPhys_Basic()]),
    PyRunner(command="contact_model()", iterPeriod=1, initRun=True, dead=not (VISCOUS or MU_R > 0.0),
             label="contacts"),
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
]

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
