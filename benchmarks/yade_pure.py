# A pure-C++ YADE script of a runout YADE case: the baseline of benchmarks/engines.py.
#
#     yade -n -x -j 1 benchmarks/yade_pure.py CASE_DIR STEPS
#
# CASE_DIR is a case written by runout (`runout emit SCENE --engine yade`): its particles.txt, walls.txt
# and the parameter block of its runout_yade_native.py (plain assignments, read as data). The model is
# what a YADE user writes by hand for that scene: one ViscElMat for the grains and one for the walls
# (kn, ks and one cn in series), the same bodies, time step, collider, NewtonIntegrator and DomainLimiter
# as the native model, and no Python in the loop. It prints one line, PURE-YADE {json}, with the stepping
# time of O.run(STEPS) in seconds.
import ast
import json
import math
import os
import sys
import time

from yade import *  # noqa: F401,F403

CASE = os.path.abspath(sys.argv[1])
STEPS = int(sys.argv[2])

P = {}
with open(os.path.join(CASE, "runout_yade_native.py")) as fh:
    text = fh.read()
block = text.split("# ---- scene parameters", 1)[1].split("\n", 1)[1].split("# ---- end of parameters ----", 1)[0]
for node in ast.parse(block).body:            # NAME = literal lines only
    if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
        P[node.targets[0].id] = ast.literal_eval(node.value)


def table(name):
    rows = []
    with open(os.path.join(CASE, name)) as fh:
        for line in fh:
            if line.strip() and not line.startswith("#"):
                rows.append([float(v) for v in line.split()])
    return rows


grains = table("particles.txt")
m_mean = sum(g[6] for g in grains) / len(grains)
cn = P["C0"] * math.sqrt(m_mean / 2.0)
grain_mat = O.materials.append(ViscElMat(kn=2 * P["KN"], ks=2 * P["KT"], cn=2 * cn, cs=0.0, density=P["DENSITY"],
                                         frictionAngle=math.atan(P["FRICTION"])))
wall_mat = O.materials.append(ViscElMat(kn=2 * P["KN"], ks=2 * P["KT"], cn=2 * cn, cs=0.0, density=P["DENSITY"],
                                        frictionAngle=math.atan(P["FRICTION"])))
keep = []
for x, y, r, vx, vy, w, m, inertia in grains:
    b = sphere((x, y, 0.0), r, material=grain_mat)
    b.state.mass, b.state.inertia = m, (inertia, inertia, inertia)
    b.state.vel, b.state.angVel = (vx, vy, 0.0), (0.0, 0.0, w)
    b.state.blockedDOFs = "zXY"
    O.bodies.append(b)
    keep.append(b)
gate = P["WALL_NAMES"].index(P["GATE"]) if P["GATE"] is not None else -1
for wall, x0, y0, x1, y1 in table("walls.txt"):
    if int(wall) == gate:
        continue                               # released at t = 0
    b = box(center=(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0),
            extents=(0.5 * math.hypot(x1 - x0, y1 - y0), P["WALL_HALF_THICKNESS"], P["Z_HALF"]),
            orientation=Quaternion((0, 0, 1), math.atan2(y1 - y0, x1 - x0)), fixed=True, material=wall_mat)
    O.bodies.append(b)
    keep.append(b)
lo, hi = P["BOUNDS"][:2], P["BOUNDS"][2:]
O.dt = P["DT"]
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()], [Ip2_ViscElMat_ViscElMat_ViscElPhys()],
                    [Law2_ScGeom_ViscElPhys_Basic()]),
    NewtonIntegrator(gravity=(P["GRAVITY"][0], P["GRAVITY"][1], 0.0), damping=P["LOCAL_DAMPING"]),
    DomainLimiter(lo=(lo[0], lo[1], -1.0), hi=(hi[0], hi[1], 1.0), iterPeriod=1),
]
t0 = time.time()
O.run(STEPS, True)
seconds = time.time() - t0
print("PURE-YADE " + json.dumps({"steps": O.iter, "n": len(grains), "stepping_s": seconds}))
sys.stdout.flush()
