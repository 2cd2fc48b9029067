# What runout's two YADE runners share (runout_yade.py: the exact model, runout_yade_native.py: the native
# model): reading a scene folder, the grains' bookkeeping, the monitor (frames, guards, the rest rule) and
# the release, run and summary, so that both models read the same data, write the same outputs and stop
# by the same rules.
#
# Text for YADE, never imported by runout. It sits beside the runners, which import it; only the standard
# library, numpy and YADE are used. A scene folder is data only:
#
#     parameters.json   the scene's numbers (SI units; "about" says what each one is)
#     particles.txt     x y r vx vy omega mass inertia, one grain per line (ids 0.. in this order)
#     walls.txt         wall x0 y0 x1 y1, one straight wall segment per line (wall: index into WALL_NAMES)
#
# and a runner is given one:  yade -n -x -j 1 RUNNER [SCENE_FOLDER [OUTDIR]]   (the folder defaults to the
# runner's own, OUTDIR to SCENE_FOLDER/out), or many, by yade-batch:  yade-batch TABLE RUNNER, where TABLE
# has a column `scene` (quoted folder names, e.g. 'column-collapse'), optionally `out`, and optionally
# FRICTION, WALL_FRICTION to sweep those coefficients over one scene folder (TABLE_KEYS).
#
# Every RESTART_EVERY steps a run writes OUTDIR/restart.STEP.yade.gz and restart.STEP.json and loads them
# back (see run()); after a stop, the same command with --resume goes on from the last of them, and ends
# as the run never stopped would, bit for bit.
import json
import math
import os
import sys
import time
from types import SimpleNamespace

import numpy as np
import yade.config
from yade import *  # noqa: F401,F403 (O, PyRunner, DomainLimiter, ... as in any YADE script)
from yade import utils
from yade.utils import box, sphere   # a YADE script's __main__ has these; a module imports them

try:
    from yade.minieigenHP import Quaternion
except ImportError:                  # YADE before 2020 ships minieigen apart
    from minieigen import Quaternion

FORMAT = "runout-yade-scene 1"
MODELS = ("exact", "native")
# every number a runner reads: the scene's (both models) and each model's own
SCENE_KEYS = ("NAME", "SHAPE", "DENSITY", "KN", "KT", "VISCOUS", "ZETA", "C0", "NO_TENSION", "FRICTION", "MU_R",
              "ROLLING_EPSD", "KR_FACTOR", "ETA_R", "LOCAL_DAMPING", "GRAVITY", "BOUNDS", "WALL_NAMES",
              "WALL_FRICTION", "GATE", "WALL_HALF_THICKNESS", "Z_HALF", "DT", "DURATION", "TOTAL_STEPS", "OUT_EVERY",
              "SAMPLE", "DROP_STEP", "DROP_FRICTION", "DROP_WALL_FRICTION", "REST_FRACTION", "REST_SPEED",
              "REST_WINDOW", "REST_AFTER", "MAX_OVERLAP", "RESTART_EVERY")
MODEL_KEYS = {"exact": ("CHECK",), "native": ("CHECK", "EN", "WALL_CLASSES", "OMEGA_C")}
# a rough base's (only where the scene has one, with base.txt beside: null otherwise)
BASE_KEYS = ("BASE_FRICTION", "DROP_BASE_FRICTION")
# what a yade-batch table may set beside `scene` and `out`: the coefficients that change no derived number
# (the time step, the dashpots and the masses follow from the others). MU_R is not one: the native model's
# OMEGA_C keeps its viscous rolling torque stable for the scene's own mu_r only, and the exact model's
# rolling law and time step follow from it.
TABLE_KEYS = ("FRICTION", "WALL_FRICTION")
TABLE = {}          # the values a yade-batch table gave (key -> value), for the summary


def fail(message):
    """Stop before YADE runs anything, saying what is wrong with the scene folder."""
    print("RUNOUT-ERROR " + message)
    sys.stdout.flush()
    sys.exit(2)


def arguments(model, flags=()):
    """(scene folder, output folder, the flags given) from the command line."""
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    given = [a for a in sys.argv[1:] if a.startswith("--")]
    unknown = [a for a in given if a not in flags]
    if unknown or len(args) > 2:
        fail("usage: yade -n -x -j 1 %s [SCENE_FOLDER [OUTDIR]]%s (not understood: %s)"
             % (os.path.basename(sys.argv[0]), "".join(" [%s]" % f for f in flags), " ".join(unknown or args[2:])))
    here = os.path.dirname(os.path.abspath(sys.argv[0]))
    case = os.path.abspath(args[0]) if args else here
    if os.environ.get("YADE_BATCH") and not args:
        # a job of yade-batch: its table's columns `scene` (a quoted folder), optionally `out`, and any of
        # TABLE_KEYS (a number; WALL_FRICTION is every wall's); YADE evaluates each cell, so no `*` cells
        try:
            utils.readParamsFromTable(noTableOk=True, scene=case, out="", **{k: None for k in TABLE_KEYS})
        except Exception as exc:    # YADE evaluates every cell: a `*`, an unquoted name, a column it does not know
            fail("the yade-batch table %s: %s: %s (columns: scene, out, %s; folder names quoted; no `*` cells)"
                 % (os.environ.get("YADE_BATCH"), type(exc).__name__, exc, ", ".join(TABLE_KEYS)))
        from yade.params import table
        case = os.path.abspath(str(table.scene))
        args = [case] + ([str(table.out)] if table.out else [])
        for key in TABLE_KEYS:
            value = getattr(table, key)
            if value is not None:
                if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                    fail("the yade-batch table's %s = %r: must be a number >= 0" % (key, value))
                TABLE[key] = float(value)
    if not os.path.isfile(os.path.join(case, "parameters.json")):
        fail("%s holds no parameters.json: give a scene folder, e.g. yade -n -x -j 1 %s column-collapse"
             % (case, os.path.basename(sys.argv[0])))
    out = os.path.abspath(args[1]) if len(args) > 1 else os.path.join(case, "out")
    return case, out, set(given)


def parameters(case, model):
    """The scene's numbers and ``model``'s own, as attributes (P.KN, P.DT, ...), from parameters.json."""
    path = os.path.join(case, "parameters.json")
    try:
        with open(path) as fh:
            data = json.load(fh)
    except ValueError as exc:
        fail("%s is not JSON: %s" % (path, exc))
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        fail("%s: 'format' must be %r (a scene folder written by runout)" % (path, FORMAT))
    values = {}
    for section, keys in (("scene", SCENE_KEYS), (model, MODEL_KEYS[model])):
        block = data.get(section)
        if not isinstance(block, dict):
            fail("%s: no '%s' table" % (path, section))
        for key in keys:
            if key not in block:
                fail("%s: '%s' has no %s" % (path, section, key))
            values[key] = block[key]
    for key in BASE_KEYS:
        values[key] = data["scene"].get(key)
    # JSON has no infinity: null is "no speed limit" in the rest rule
    values["REST_SPEED"] = float("inf") if values["REST_SPEED"] is None else values["REST_SPEED"]
    return SimpleNamespace(**values)


def read_table(case, name):
    """Rows of numbers from a whitespace-separated text file of the scene folder ('#' comments)."""
    rows = []
    path = os.path.join(case, name)
    with open(path) as fh:
        for n, line in enumerate(fh, 1):
            line = line.strip()
            if line and not line.startswith("#"):
                try:
                    rows.append([float(v) for v in line.split()])
                except ValueError:
                    fail("%s line %d: not numbers: %r" % (path, n, line[:80]))
    return rows


# ---------------------------------------------------------------------------------------------------
# the scene folder, read by open_scene()

CASE = OUT = P = None
FLAGS = set()
GRAINS, SEGMENTS, N, BASE = [], [], 0, []
# groupMask bits of a rough base (see base_sphere): grains carry BASE_BIT, the base BASE_BIT | BASE_SELF, and the
# collider's avoidSelfInteractionMask = BASE_SELF keeps two base grains apart; the walls carry neither
BASE_BIT, BASE_SELF = 1 << 28, 1 << 29
# set by bodies(), once the runner has made them
STATES, MASS, INV_I, RADIUS, WALL_OF, WALL_BODIES = [], [], [], [], {}, []
BASE_IDS = set()    # the body ids of the rough base's fixed grains
KINETIC = []


def open_scene(model, flags=()):
    """Read the scene folder given on the command line for ``model`` (exact | native); returns its
    numbers (P). ``flags``: the --options the runner understands (the ones given are in FLAGS)."""
    global CASE, OUT, FLAGS, P, GRAINS, SEGMENTS, N, ACTIVE_SEGMENTS, SEGMENT_WALL, BASE
    CASE, OUT, FLAGS = arguments(model, tuple(flags) + ("--resume",))
    P = parameters(CASE, model)
    for key, value in TABLE.items():
        setattr(P, key, [value] * len(P.WALL_NAMES) if key == "WALL_FRICTION" else value)
        print("RUNOUT-TABLE %s = %r (from the yade-batch table, over parameters.json)" % (key, value))
    GRAINS = read_table(CASE, "particles.txt")     # x y r vx vy omega mass inertia
    SEGMENTS = read_table(CASE, "walls.txt")       # wall x0 y0 x1 y1
    # a rough base's fixed grains, x y r (none without base.txt)
    BASE = read_table(CASE, "base.txt") if os.path.isfile(os.path.join(CASE, "base.txt")) else []
    if BASE and P.BASE_FRICTION is None:
        fail("%s: base.txt beside a parameters.json with no BASE_FRICTION" % CASE)
    N = len(GRAINS)
    if not N:
        fail("%s: particles.txt holds no grains" % CASE)
    os.makedirs(OUT, exist_ok=True)
    STATE.update(next_out=P.OUT_EVERY, alive=list(range(N)), model=model)
    ACTIVE_SEGMENTS = np.array([s[1:] for s in SEGMENTS if P.WALL_NAMES[int(s[0])] != P.GATE],
                               dtype=float).reshape(-1, 4)
    SEGMENT_WALL = [P.WALL_NAMES[int(s[0])] for s in SEGMENTS if P.WALL_NAMES[int(s[0])] != P.GATE]
    return P


def bodies(wall_bodies, kinetic_energy=None, base_bodies=()):
    """The grains' bookkeeping once a runner made the bodies (grains 0..N-1, then its wall boxes,
    wall_bodies[k]: the ids of wall k's boxes, and a rough base's fixed grains, base_bodies: their ids, in
    the order of base.txt): (NB, STATES, MASS, INV_I, RADIUS, WALL_OF). ``kinetic_energy``: the runner's own
    sum (J), if not the Python loop below."""
    nb = len(O.bodies)
    STATES.extend(b.state for b in O.bodies)                       # kept: still readable after a deletion
    MASS.extend([row[6] for row in GRAINS] + [0.0] * (nb - N))     # 0: a wall or a base grain (infinitely heavy)
    INV_I.extend([1.0 / row[7] for row in GRAINS] + [0.0] * (nb - N))
    RADIUS.extend([row[2] for row in GRAINS] + [0.0] * (nb - N))
    for bid, row in zip(base_bodies, BASE):
        RADIUS[bid] = row[2]                                       # a base grain's radius: the rolling arm
        BASE_IDS.add(bid)
    WALL_OF.update({bid: k for k, ids in enumerate(wall_bodies) for bid in ids})
    WALL_BODIES.extend(wall_bodies)
    KINETIC.append(kinetic_energy or python_kinetic_energy)
    return nb, STATES, MASS, INV_I, RADIUS, WALL_OF


def wall_box(x0, y0, x1, y1, material):
    """A thin fixed box centred on a wall segment: its long faces lie WALL_HALF_THICKNESS off the segment
    on either side (two-sided like the reference's wall), its ends are where the segment ends."""
    length = math.hypot(x1 - x0, y1 - y0)
    angle = math.atan2(y1 - y0, x1 - x0)
    return box(center=(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0), extents=(0.5 * length, P.WALL_HALF_THICKNESS, P.Z_HALF),
               orientation=Quaternion((0, 0, 1), angle), fixed=True, material=material)


def base_sphere(row, material):
    """A rough base's fixed grain (x y r of base.txt): a Sphere that never moves, of infinite mass for the
    contact law (a runner sets its mass), meeting the grains only (groupMask: see BASE_BIT)."""
    x, y, r = row
    b = sphere((x, y, 0.0), r, material=material, fixed=True)
    b.groupMask = BASE_BIT | BASE_SELF
    return b


def base_friction_after():
    """The base's coefficient after a friction drop (the reference's rule, written by runout)."""
    return P.BASE_FRICTION if P.DROP_BASE_FRICTION is None else P.DROP_BASE_FRICTION


def grain(row, material):
    """A grain (Sphere) from a row of particles.txt, moving in the x-y plane, with the scene's mass and
    inertia (not YADE's default sphere's)."""
    x, y, r, vx, vy, w, m, inertia = row
    b = sphere((x, y, 0.0), r, material=material)
    b.state.mass = m
    b.state.inertia = (inertia, inertia, inertia)
    b.state.vel = (vx, vy, 0.0)
    b.state.angVel = (0.0, 0.0, w)
    b.state.blockedDOFs = "zXY"                   # translation in x, y; rotation about z only
    return b


# ---------------------------------------------------------------------------------------------------
# outputs, guards and the rest criterion (every step, after the motion; cheap unless something is due)

STEP_RATE = {"t0": None}
STATE = {"peak": 0.0, "quiet_since": None, "frames": [], "energy": [], "status": "ok", "stop": "duration",
         "message": "", "next_out": None, "alive": [], "last_pos": None, "deleted": 0, "stopped": False,
         "last_k": -1, "restart_at": None}
ACTIVE_SEGMENTS = np.zeros((0, 4))      # the wall segments a grain must not cross (all but the gate's)
SEGMENT_WALL = []                       # their walls' names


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
    P0, P1 = p0[:, None, :], p1[:, None, :]

    def orient(o, u, v):
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])

    d1, d2 = orient(a, b, P0), orient(a, b, P1)
    d3, d4 = orient(P0, P1, a), orient(P0, P1, b)
    hit = (d1 * d2 < 0.0) & (d3 * d4 < 0.0)
    if not hit.any():
        return None
    i, s = np.argwhere(hit)[0]
    return int(i), int(s)


def write_frame(k):
    """Grains in the domain at step k: id x y r vx vy omega (velocities at the half step, as leapfrog
    keeps them), and the contacts' parameters as YADE uses them."""
    name = "frame_%05d.txt" % len(STATE["frames"])
    rows = ["# step %d t %r" % (k, k * P.DT), "# id x y r vx vy omega"]
    for i in STATE["alive"]:
        s = STATES[i]
        rows.append("%d %r %r %r %r %r %r" % (i, s.pos[0], s.pos[1], RADIUS[i], s.vel[0], s.vel[1], s.angVel[2]))
    atomic_write(name, "\n".join(rows) + "\n")
    crow = ["# id1 id2 wall kn ks cn tan_phi fn"]
    for I in O.interactions:
        ph = I.phys
        if ph is None:
            continue
        crow.append("%d %d %s %r %r %r %r %r" % (I.id1, I.id2, P.WALL_NAMES[WALL_OF[I.id1]] if I.id1 in WALL_OF else "-",
                                                 ph.kn, ph.ks, ph.cn, ph.tangensOfFrictionAngle, ph.Fn + ph.Fv))
    atomic_write("contacts_%05d.txt" % len(STATE["frames"]), "\n".join(crow) + "\n")
    if not STATE["frames"]:
        # the parameters YADE really uses, read back from its interactions (the first few contacts)
        for line in crow[1:21]:
            print("RUNOUT-CONTACT " + line)
    STATE["frames"].append([k, k * P.DT, name])


def atomic_write(name, text):
    tmp = os.path.join(OUT, "." + name + ".part")
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, os.path.join(OUT, name))


def python_kinetic_energy():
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
    """Run at the end of the steps where something is due (see monitor_engines); once per step.
    ``k``: the steps done, when called after the run (the last chunk ends between two checks)."""
    if k is None:
        k = O.iter + 1                  # steps done once this step is complete
    if k == STATE["last_k"]:
        return
    STATE["last_k"] = k
    DT = P.DT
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
    due_sample = k % P.SAMPLE == 0 or due_out or k == P.DROP_STEP or k == P.TOTAL_STEPS
    if k % P.CHECK == 0 or due_sample:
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
        if ratio > P.MAX_OVERLAP:
            return stop("unstable", "unstable at step %d (t = %.6g s): an overlap exceeded %.0f%% of the contact's "
                        "mean radius" % (k, k * DT, 100 * P.MAX_OVERLAP))
    if not due_sample:
        return
    ke = KINETIC[0]()
    if k > P.REST_AFTER:
        STATE["peak"] = max(STATE["peak"], ke)
    # runout's rest rule (toolkit.physics.RestRule): quiet at every check for REST_WINDOW steps; the
    # fastest grain is looked for (a Python loop) only where the kinetic energy is low enough
    low = k > P.REST_AFTER and P.REST_FRACTION > 0 and STATE["peak"] > 0 and ke < P.REST_FRACTION * STATE["peak"]
    vmax = max_speed() if low else float("nan")
    STATE["energy"].append([k, k * DT, ke, vmax])
    if due_out:
        write_frame(k)
        STATE["next_out"] += P.OUT_EVERY
    now = time.time()
    rate = (k - STEP_RATE.get("k0", 0)) * N / max(now - STEP_RATE["t0"], 1e-9)
    print("RUNOUT-PROGRESS t=%.6g steps=%d rate=%.4g" % (k * DT, k, rate))
    sys.stdout.flush()
    if k > P.REST_AFTER:
        if not STATE["alive"]:
            return stop("ok", "every particle left the domain", "all_lost")
        if low and vmax < P.REST_SPEED:
            if STATE["quiet_since"] is None:
                STATE["quiet_since"] = k
            if k - STATE["quiet_since"] >= P.REST_WINDOW:
                return stop("ok", "at rest: kinetic energy below %g x its peak and no grain faster than %.3g m/s "
                            "for %d steps" % (P.REST_FRACTION, P.REST_SPEED, P.REST_WINDOW), "at_rest")
        else:
            STATE["quiet_since"] = None
    if P.RESTART_EVERY and k % P.RESTART_EVERY == 0 and k < P.TOTAL_STEPS:
        STATE["restart_at"] = k         # run() saves it once this step is complete
        O.pause()


def contact_engines(friction):
    """The engines both models run before the motion: forces reset, the collider, and ViscoelasticPM's
    interaction loop; ``friction``: the runner's frictAngle MatchMaker (Ip2, labelled ip2, is what the
    friction drop changes). Two grains of a rough base never meet (avoidSelfInteractionMask)."""
    return [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()], avoidSelfInteractionMask=BASE_SELF if BASE else 0),
        InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()],
                        [Ip2_ViscElMat_ViscElMat_ViscElPhys(frictAngle=friction, label="ip2")],
                        [Law2_ScGeom_ViscElPhys_Basic()]),
    ]


def motion_engine():
    """Leapfrog under gravity, with Cundall's local damping when the scene asks for it."""
    return NewtonIntegrator(gravity=(P.GRAVITY[0], P.GRAVITY[1], 0.0), damping=P.LOCAL_DAMPING, label="newton")


def after_motion_engines():
    """The engines both models run after NewtonIntegrator: the domain's limits, the friction drop (the
    runner's friction_drop()) and the monitor."""
    drop = P.DROP_STEP
    return [
        DomainLimiter(lo=(P.BOUNDS[0], P.BOUNDS[1], -1.0), hi=(P.BOUNDS[2], P.BOUNDS[3], 1.0), iterPeriod=1,
                      initRun=True, label="domain"),
        PyRunner(command="friction_drop()", iterPeriod=1, firstIterRun=max(drop - 1, 0), nDo=1, dead=drop < 1,
                 label="drop"),
        # the monitor: a PyRunner fires at the end of step k = firstIterRun + 1 + j*iterPeriod; each one
        # covers one kind of due step (checks, kinetic-energy samples, frames, the first step)
        PyRunner(command="monitor()", iterPeriod=P.CHECK, firstIterRun=P.CHECK - 1, label="checks"),
        PyRunner(command="monitor()", iterPeriod=P.SAMPLE, firstIterRun=P.SAMPLE - 1, label="samples"),
        PyRunner(command="monitor()", iterPeriod=P.OUT_EVERY, firstIterRun=P.OUT_EVERY - 1, label="frames"),
        PyRunner(command="monitor()", iterPeriod=1, initRun=True, nDo=1, label="first_frame"),
        PyRunner(command="monitor()", iterPeriod=1, firstIterRun=max(drop - 1, 0), nDo=1, dead=drop < 1,
                 label="drop_sample"),
    ]


# ---------------------------------------------------------------------------------------------------
# restarts: every RESTART_EVERY steps (a whole number of samples) the run pauses between two steps and saves
# the scene (O.save: bodies, contacts with their springs, materials, engines, the step) and this module's
# bookkeeping (STATE, and the runner's own: the exact model's rolling springs), then loads both back from
# those files and goes on. A run resumed from them (--resume) does exactly that load: it is the run never
# stopped, bit for bit. runout keeps the last restart in its checkpoint and removes the files.

WALL = {"before": 0.0, "t0": None}      # seconds of the segments before this process; this one's start
RESUMED = []                            # the steps this run was resumed from


def restart_names(k):
    return "restart.%d.yade.gz" % k, "restart.%d.json" % k


def bookkeeping():
    """STATE as a restart keeps it (JSON: the leak check's positions as lists, no restart due)."""
    return dict(STATE, last_pos=STATE["last_pos"].tolist(), restart_at=None)


def save_restart(k, keep):
    """The restart of step k: the scene and the bookkeeping, each written whole (a temporary name, then
    renamed), then its line."""
    scene, book = restart_names(k)
    tmp = os.path.join(OUT, ".part." + scene)       # O.save takes its format from the name's end
    O.save(tmp)
    os.replace(tmp, os.path.join(OUT, scene))
    book_data = {"format": FORMAT, "step": k, "state": bookkeeping(), "model_state": keep[0]() if keep else None,
                 "wall_seconds": WALL["before"] + time.time() - WALL["t0"], "resumed": list(RESUMED)}
    atomic_write(book, json.dumps(book_data) + "\n")


def held(keep):
    """What a restart must give back (JSON text): the bookkeeping, the runner's own state, and every body's
    position, velocity and spin as YADE holds them."""
    bodies = [None if b is None else (tuple(b.state.pos), tuple(b.state.vel), tuple(b.state.angVel)) for b in O.bodies]
    return json.dumps([bookkeeping(), keep[0]() if keep else None, O.iter, bodies], sort_keys=True)


def engines_made():
    """What the scene's engines are (class, label, a PyRunner's command): a loaded scene must run the same
    (a restart of another runner or scene folder is refused; this is no guard against a forged file, whose
    labels YADE runs as Python while it loads: runout's MAC is)."""
    return [(type(e).__name__, e.label, getattr(e, "command", None)) for e in O.engines]


def load_restart(k, keep):
    """Go on from the restart of step k in OUT (O.load, then the bookkeeping); returns its record. The
    loaded scene's engines must be the ones this runner made: else it stops before a step."""
    scene, book = restart_names(k)
    made = engines_made()
    O.load(os.path.join(OUT, scene))
    if engines_made() != made:
        fail("%s: its engines are not the ones this runner makes for this scene folder (a restart of another "
             "runner or scene)" % os.path.join(OUT, scene))
    with open(os.path.join(OUT, book)) as fh:
        data = json.load(fh)
    if data.get("format") != FORMAT or data.get("step") != k or O.iter != k:
        fail("%s: not the restart of step %d of this runner" % (os.path.join(OUT, book), k))
    state = data["state"]
    STATE.update(state, last_pos=np.array(state["last_pos"], dtype=float).reshape(-1, 2))
    for i in range(len(STATES)):        # the loaded bodies' states (a deleted grain keeps its old one)
        if O.bodies[i] is not None:
            STATES[i] = O.bodies[i].state
    if keep:
        keep[1](data["model_state"])
    return data


def resume(keep):
    """--resume: the last whole restart in OUT (runout puts back the one it kept; a run by hand leaves
    each of its restarts there)."""
    steps = [int(name[len("restart."):-len(".json")]) for name in os.listdir(OUT)
             if name.startswith("restart.") and name.endswith(".json") and name[len("restart."):-len(".json")].isdigit()]
    found = sorted(k for k in steps if os.path.isfile(os.path.join(OUT, restart_names(k)[0])))
    if not found:
        fail("--resume: %s holds no restart (restart.STEP.yade.gz and restart.STEP.json)" % OUT)
    data = load_restart(found[-1], keep)
    WALL["before"] = data["wall_seconds"]
    RESUMED[:] = list(data["resumed"]) + [found[-1]]
    print("RUNOUT-RESUMED from step %d (%s)" % (found[-1], restart_names(found[-1])[0]))
    return found[-1]


def run(friction_drop, keep=None):
    """The release (the gate's boxes go at t = 0: the grains were settled against it; a friction drop at
    t = 0 now), the run to TOTAL_STEPS or a stop with its restarts on the way, and the summary (energy.txt,
    summary.json). ``keep``: the runner's own state for a restart, (get, set) as JSON, or None.
    With --resume, the run goes on from the restart in OUT instead of from t = 0."""
    DT = P.DT
    start = 0
    if "--resume" in FLAGS:
        start = resume(keep)
    else:
        if P.GATE is not None:
            for bid in WALL_BODIES[P.WALL_NAMES.index(P.GATE)]:
                O.bodies.erase(bid)
        if P.DROP_STEP == 0:
            friction_drop()
        STATE["last_pos"] = positions(STATE["alive"])     # where the leak check starts from
    print("RUNOUT-START yade %s, %d grains, %d wall segments (%d boxes), dt = %r s, up to %d steps%s"
          % (yade.config.version, N, len(SEGMENTS), sum(len(ids) for ids in WALL_BODIES), DT, P.TOTAL_STEPS,
             ", from step %d" % start if start else ""))
    sys.stdout.flush()
    t0 = time.time()
    WALL["t0"] = t0
    STEP_RATE["t0"], STEP_RATE["k0"] = t0, start
    while True:
        O.run(P.TOTAL_STEPS - O.iter, True)
        k = STATE.get("restart_at")
        # O.run(n, True) can return before YADE's loop has finished the step it paused in (seen under load:
        # O.iter one short of the restart's step, and the run taken for ended): wait until it has
        settled = time.time() + 60.0
        while (O.running or (k is not None and O.iter < k)) and time.time() < settled:
            time.sleep(0.001)
        if STATE["stopped"] or O.iter >= P.TOTAL_STEPS:
            break
        if k is None or k != O.iter:
            fail("YADE paused at step %d, neither at a restart (%s) nor at the run's end (%d)"
                 % (O.iter, k, P.TOTAL_STEPS))
        save_restart(k, keep)
        before = held(keep)
        load_restart(k, keep)
        if held(keep) != before:        # what was saved is what goes on, or the run stops saying so
            fail("the restart of step %d (%s) did not load back the state it saved" % (k, OUT))
        print("RUNOUT-RESTART step %d frames %d" % (k, len(STATE["frames"])))
        sys.stdout.flush()
    wall_seconds = WALL["before"] + time.time() - t0
    steps = O.iter
    if not STATE["stopped"]:
        monitor(steps)                  # the grains that left or crossed since the last check
    if not STATE["stopped"]:
        STATE["message"] = "reached run.duration = %g s" % P.DURATION
    if not STATE["frames"] or STATE["frames"][-1][0] != steps:
        write_frame(steps)
    if not STATE["energy"] or STATE["energy"][-1][0] != steps:
        STATE["energy"].append([steps, steps * DT, KINETIC[0](), float("nan")])
    atomic_write("energy.txt", "# step t kinetic max_speed (nan: not looked for)\n"
                 + "".join("%d %r %r %r\n" % tuple(e) for e in STATE["energy"]))
    summary = {"status": STATE["status"], "stop": STATE["stop"], "message": STATE["message"], "steps": steps,
               "simulated_time": steps * DT,
               "n_particles": N, "lost": N - len(STATE["alive"]), "wall_seconds": wall_seconds,
               "yade_version": yade.config.version, "frames": STATE["frames"], "table": dict(TABLE),
               "model": STATE.get("model"), "resumed": list(RESUMED)}
    atomic_write("summary.json", json.dumps(summary, indent=1) + "\n")
    print("RUNOUT-END %s: %s (%d steps in %.3f s)" % (STATE["status"], STATE["message"], steps, wall_seconds))
    sys.stdout.flush()
