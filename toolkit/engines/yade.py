"""The YADE bridge: a Scene as a self-contained YADE script, run with the real YADE, read back.

Two models of the scene, chosen per run by the run option ``model`` (``--yade-model``):

* **exact** -- the reference's model term by term: YADE's ViscoelasticPM plus a Python PyRunner every
  step for what its C++ law cannot do (the per-contact dashpot, the constant rolling torque, the pull
  where the scene allows tension); 10-20x slower than YADE itself;
* **native** -- YADE's own C++ engines only (:mod:`toolkit.engines.yade_native`): at YADE's speed, with
  its differences (a viscous rolling law above all) declared with their sizes.

``write`` puts into a case folder

* ``runout_yade.py`` -- the exact model's script (:mod:`toolkit.engines.yade_script` with the scene's
  numbers in its parameter block), commented so that a YADE user recognises every engine;
* ``runout_yade_native.py`` -- the native model's script (:mod:`toolkit.engines.yade_native_script`);
* ``particles.txt`` (x y r vx vy omega mass inertia per grain) and ``walls.txt`` (wall x0 y0 x1 y1 per
  segment) -- the data it reads;
* ``README.md`` -- how to run it by hand.

A run writes the case into ``OUT/case``, runs ``yade -n -x`` on the chosen model's script there through
the shared launcher (progress from its ``RUNOUT-PROGRESS`` lines, everything it prints kept in
``OUT/yade.log``), then turns its plain-text outputs (``OUT/case/out/frame_*.txt``, ``energy.txt``,
``summary.json``) into the common layout (:class:`toolkit.engines.base.RunWriter`).

Each model and how YADE is made to follow it are described in its script's header. What YADE cannot do
exactly is listed by :func:`differences` (and lands in result.json).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .. import __version__, physics
from ..errors import EngineError
from ..physics import MAX_OVERLAP
from . import yade_native
from .base import ExternalEngine, Outcome, Program, stop_message
from .codegen import py_literal

SCRIPT = "runout_yade.py"
MODELS = ("exact", "native")  # exact: the reference's model term by term (per-step Python); native: C++ only
DEFAULT_MODEL = "exact"
TEMPLATE = Path(__file__).with_name("yade_script.py")
WALL_HALF_THICKNESS = 1e-9   # x rmin: the wall boxes' half thickness (their faces sit this far off the line)
CHECK_EVERY = 100            # steps between the script's NaN / overlap / leak checks (at most)


def _parse_version(text: str) -> str | None:
    for line in text.splitlines():
        if "version" in line.lower():
            return "yade " + line.split(":", 1)[-1].strip()
    return None


PROGRAM = Program("yade", "RUNOUT_YADE", ("yade",), "install it, e.g. `apt-get install yade`", ("--version",),
                  _parse_version)


# ---------------------------------------------------------------------------------------------
# what YADE cannot represent exactly


def _joints(scene, geometry):
    """(convex joints seen from the grains, joints whose segments differ in friction) of the walls."""
    gx, gy = scene.gravity
    gnorm = math.hypot(gx, gy)
    up = np.array([-gx, -gy]) / gnorm if gnorm > 0 else None
    convex, mixed = 0, 0
    at = {}
    for k, (a, b) in enumerate(geometry.seg_vert):
        at.setdefault(int(a), []).append(k)
        at.setdefault(int(b), []).append(k)
    for v, segs in at.items():
        if len(segs) < 2:
            continue
        fr = {float(geometry.seg_friction[s]) for s in segs}
        if len(fr) > 1:
            mixed += 1
        p = geometry.vert[v]
        normals = []
        for s in segs:
            x0, y0, x1, y1 = geometry.seg[s]
            n = np.array([-(y1 - y0), x1 - x0]) / math.hypot(x1 - x0, y1 - y0)
            if up is not None and n @ up < 0:
                n = -n
            normals.append(n)
        sides = [normals] if up is not None else [normals, [-n for n in normals]]
        for ns in sides:
            bis = np.sum(ns, axis=0)
            if np.linalg.norm(bis) < 1e-12:
                continue
            L = min(math.hypot(*(geometry.seg[s][2:] - geometry.seg[s][:2])) for s in segs)
            q = p + 1e-6 * L * bis / np.linalg.norm(bis)
            outside = 0
            for s in segs:
                a0, a1 = geometry.seg[s][:2], geometry.seg[s][2:]
                d = a1 - a0
                u = float((q - a0) @ d / (d @ d))
                outside += u <= 0.0 or u >= 1.0
            if outside == len(segs):
                convex += 1
                break
    return convex, mixed


def differences(scene, particles=None, model: str = "exact") -> list[str]:
    """What YADE's ``model`` (exact | native) does not reproduce exactly for ``scene`` (empty: nothing)."""
    from ..geometry import build

    g = build(scene)
    out = _wall_differences(scene, g)
    if model == "native":
        return out + yade_native.differences(scene, particles)
    return out


def _wall_differences(scene, g) -> list[str]:
    """What both models' wall boxes do not reproduce."""
    out = []
    rmin = scene.packing.rmin or 0.0
    if g.n_segments:
        out.append(f"walls are fixed boxes of half-thickness {WALL_HALF_THICKNESS:g} x rmin centred on the segments "
                   + (f"(their faces lie {WALL_HALF_THICKNESS * rmin:.3g} m off the segment line)" if rmin else "")
                   .rstrip())
    convex, mixed = _joints(scene, g)
    if convex:
        out.append(f"{convex} convex wall joint(s): a grain whose nearest point on both segments is the shared "
                   "vertex touches both boxes (two contacts, twice the stiffness) where the reference has one "
                   "vertex contact")
    if mixed:
        out.append(f"{mixed} wall joint(s) between segments of different friction: a vertex contact takes one "
                   "segment's coefficient, the reference their mean")
    return out


# ---------------------------------------------------------------------------------------------
# writing the case


def _validate(scene, particles):
    """Catch what would make YADE abort (C++ errors end the process, not a Python exception)."""
    mat = scene.material
    vals = {"material.kn": mat.kn, "material.kt": mat.kt, "material.density": mat.density,
            "material.friction": mat.friction, "material.rolling_friction": mat.rolling_friction}
    for k, v in vals.items():
        if not (math.isfinite(v) and v >= 0):
            raise EngineError(f"YADE bridge: {k} = {v!r} must be finite and >= 0")
    if mat.kn <= 0 or mat.density <= 0:
        raise EngineError("YADE bridge: material.kn and material.density must be > 0")
    if len(particles) == 0:
        raise EngineError("YADE bridge: the scene has no particles")
    arr = np.vstack([particles.x, particles.y, particles.r, particles.vx, particles.vy, particles.omega])
    if not np.isfinite(arr).all():
        raise EngineError("YADE bridge: a particle has a non-finite position, radius or velocity")
    if (np.asarray(particles.r) <= 0).any():
        raise EngineError("YADE bridge: every particle radius must be > 0")


def _f(v) -> str:
    return py_literal(float(v))


def parameters(scene, particles, seed, check_every: int = CHECK_EVERY) -> str:
    """The script's parameter block (Python assignments, deterministic text); ``check_every``: the most
    steps between the monitor's checks."""
    from ..geometry import build

    mat = scene.material
    spec = scene.run
    g = build(scene)
    r = np.asarray(particles.r, float)
    plan = physics.schedule(scene, float(r.min()))
    dt, dt_crit = plan.dt, plan.dt_crit
    total, out_every, sample, drop = plan.total, plan.out_every, plan.sample, plan.drop_step
    rest = physics.rest_rule(scene, float(r.min()), float(r.max()), plan)
    rest_speed = _f(rest.speed) if math.isfinite(rest.speed) else 'float("inf")'
    wall_mu = []
    for k, owner in enumerate(g.owners):
        segs = np.flatnonzero(g.seg_owner == k)
        wall_mu.append(float(g.seg_friction[segs[0]]) if len(segs) else mat.wall_friction)
    gate = scene.release.wall if scene.release.kind == "gate" else None
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    rows = [
        f"# scene_sha256 {scene.sha256}, packing seed {int(seed)}, runout {__version__}",
        f"NAME = {py_literal(scene.name)}",
        f"SHAPE = {py_literal(scene.shape)}                # mass and inertia per grain are in particles.txt",
        f"DENSITY = {_f(mat.density)}           # kg/m^3",
        f"KN = {_f(mat.kn)}                # N/m, contact normal stiffness (every contact)",
        f"KT = {_f(mat.kt)}                # N/m, contact tangential stiffness",
        f"VISCOUS = {py_literal(bool(mat.viscous))}           # normal dashpot on",
        f"ZETA = {_f(physics.damping_ratio(mat))}   "
        f"# damping ratio, cn = 2*ZETA*sqrt(m_eff*KN): {physics.restitution_words(mat)}",
        f"C0 = {_f(physics.dashpot(scene, 1.0))}   # kg^0.5/s: every contact's dashpot cn = C0*sqrt(m_eff) = 2*ZETA*sqrt(m_eff*KN)",
        f"NO_TENSION = {py_literal(bool(mat.no_tension))}        # clip Fn at zero",
        f"FRICTION = {_f(mat.friction)}          # grain-grain Coulomb coefficient",
        f"MU_R = {_f(mat.rolling_friction)}              # rolling resistance coefficient",
        f"ROLLING_EPSD = {py_literal(bool(physics.epsd(mat)))}      # rolling law: elastic-plastic spring-dashpot (else the constant torque)",
        f"KR_FACTOR = {_f(mat.rolling_stiffness * mat.kt)}   # N/m: the rolling spring k_r = KR_FACTOR*r_eff^2 (N m/rad)",
        f"ETA_R = {_f(mat.rolling_damping)}             # the rolling dashpot's ratio to critical, below the cap",
        f"LOCAL_DAMPING = {_f(mat.local_damping if mat.local else 0.0)}     # Cundall's alpha (NewtonIntegrator.damping)",
        f"GRAVITY = ({_f(scene.gravity[0])}, {_f(scene.gravity[1])})",
        f"BOUNDS = ({_f(xmin)}, {_f(ymin)}, {_f(xmax)}, {_f(ymax)})   # grains outside are deleted",
        f"WALL_NAMES = {py_literal(list(g.owners))}",
        f"WALL_FRICTION = {py_literal([float(v) for v in wall_mu])}",
        f"GATE = {py_literal(gate)}                   # wall removed at t = 0",
        f"WALL_HALF_THICKNESS = {_f(WALL_HALF_THICKNESS * float(r.min()))}   # m",
        f"Z_HALF = {_f(float(r.max()))}               # m, the boxes' half depth along z",
        f"DT = {_f(dt)}      # s: run.dt_fraction {float(spec.dt_fraction)!r} x the critical step {float(dt_crit)!r} s",
        f"DURATION = {_f(spec.duration)}",
        f"TOTAL_STEPS = {total}",
        f"OUT_EVERY = {out_every}              # steps between frames",
        f"SAMPLE = {sample}                 # steps between kinetic-energy samples and rest checks",
        f"CHECK = {min(sample, check_every)}                  # steps between NaN / overlap / leak checks",
        f"DROP_STEP = {drop}               # friction drop after this step (-1: none)",
        f"DROP_FRICTION = {py_literal(scene.release.friction if drop >= 0 else None)}",
        f"DROP_WALL_FRICTION = {py_literal(scene.release.wall_friction if drop >= 0 else None)}",
        f"REST_FRACTION = {_f(rest.fraction)}   # at rest: KE < this x its peak since release,",
        f"REST_SPEED = {rest_speed}   # m/s: and no grain faster,",
        f"REST_WINDOW = {rest.window_steps}            # steps: at every check for this long ({rest.window:.6g} s)",
        f"REST_AFTER = {rest.after_step}",
        f"MAX_OVERLAP = {_f(MAX_OVERLAP)}",
    ]
    return "\n".join(rows) + "\n"


def script_text(scene, particles, seed) -> str:
    text = TEMPLATE.read_text()
    head, rest = text.split("# @PARAMETERS@", 1)
    _, tail = rest.split("# @END-PARAMETERS@\n", 1)
    # the template's own preamble (its first comment lines) is for runout's maintainers
    body = head[head.index("# The model is"):]
    intro = (f"# A quasi-2D granular flow for YADE (the scene's name: NAME below), written by runout {__version__}.\n"
             f"#\n#     yade -n -x {SCRIPT} [OUTDIR]          (OUTDIR defaults to ./out; -j1 repeats bit for bit)\n"
             f"#\n# particles.txt and walls.txt beside this script hold the grains and the wall segments.\n#\n")
    return intro + body + "# ---- scene parameters (written by runout; SI units) ----\n" + \
        parameters(scene, particles, seed) + "# ---- end of parameters ----\n" + tail


def native_script_text(scene, particles, seed) -> str:
    """The native model's script (:mod:`toolkit.engines.yade_native`): the exact model's parameter block
    (its checks every yade_native.CHECK_EVERY steps at most) and the native model's own."""
    block = parameters(scene, particles, seed, check_every=yade_native.CHECK_EVERY) + \
        yade_native.parameters(scene, particles)
    return yade_native.script_text(TEMPLATE.read_text(), block)


def check_model(model) -> str:
    """``model`` (None: the default) as one of MODELS, or a RunoutError naming the choices."""
    from ..errors import RunoutError

    model = DEFAULT_MODEL if model is None else model
    if model not in MODELS:
        raise RunoutError(f"--yade-model {model!r}: must be one of {', '.join(MODELS)}")
    return model


def write(scene, particles, case_dir, seed, model: str | None = None) -> Path:
    """Write the YADE case into ``case_dir``: both models' scripts (runout_yade.py: exact,
    runout_yade_native.py: native), their data and a README; returns the path of ``model``'s script."""
    from ..geometry import build
    from ..fileio import atomic_write_text

    model = check_model(model)
    _validate(scene, particles)
    case = Path(case_dir)
    case.mkdir(parents=True, exist_ok=True)
    r = np.asarray(particles.r, float)
    m = physics.mass(scene, r)
    inertia = physics.inertia(scene, r, m)
    lines = ["# x y r vx vy omega mass inertia   (SI; one grain per line, ids 0.. in this order)"]
    for row in zip(particles.x, particles.y, r, particles.vx, particles.vy, particles.omega, m, inertia):
        lines.append(" ".join(_f(v) for v in row))
    atomic_write_text(case / "particles.txt", "\n".join(lines) + "\n")
    g = build(scene)
    lines = ["# wall x0 y0 x1 y1   (wall: index into WALL_NAMES of runout_yade.py)"]
    for s, o in zip(g.seg, g.seg_owner):
        lines.append(" ".join([str(int(o))] + [_f(v) for v in s]))
    atomic_write_text(case / "walls.txt", "\n".join(lines) + "\n")
    native = yade_native.SCRIPT
    readme = ["# YADE case of a runout scene", "",
              f"Written by runout {__version__} (packing seed {int(seed)}); the scene's name is `NAME` in the "
              f"scripts. Two models of the same scene, on the same data:", "",
              f"- `{SCRIPT}`, the **exact** model: the reference DEM term by term; the per-contact dashpot, the "
              "constant rolling torque and the checks run in Python every step (10-20x slower than YADE alone);",
              f"- `{native}`, the **native** model: YADE's own C++ engines only (ViscoelasticPM, one material per "
              "grain, a viscous rolling law); runs at YADE's speed, with -jN threads, O.trackEnergy and VTK output "
              "(`--vtk`).", "",
              f"runout wrote this case for the {model} model (`runout run|emit --yade-model exact|native` picks). "
              "Run either by hand (one thread repeats bit for bit):", "", "```", f"yade -n -x -j 1 {SCRIPT}",
              f"yade -n -x -j 1 {native}",
              "```", "",
              "Outputs go to `out/` (or the folder given after the script): `frame_NNNNN.txt` (id x y r vx vy omega), "
              "`contacts_NNNNN.txt` (the contact parameters YADE uses), `energy.txt`, `summary.json`; the native "
              "model adds `yade_energy.txt` (O.energy and the unbalanced force per frame) and `vtk/` with `--vtk`.", ""]
    for name, what in (("exact", SCRIPT), ("native", native)):
        diffs = differences(scene, particles, name)
        if diffs:
            readme += [f"Where the {name} model (`{what}`) differs from runout's reference DEM:", ""] + \
                [f"- {d}" for d in diffs] + [""]
    atomic_write_text(case / "README.md", "\n".join(readme))
    atomic_write_text(case / SCRIPT, script_text(scene, particles, seed))
    atomic_write_text(case / native, native_script_text(scene, particles, seed))
    return case / (native if model == "native" else SCRIPT)


# ---------------------------------------------------------------------------------------------
# running and reading


def read_frame_txt(path: Path):
    """(t, step, Particles, ids) of one frame written by the script."""
    from ..particles import Particles

    step, t = 0, 0.0
    with open(path) as fh:
        head = fh.readline().split()
        if len(head) >= 5 and head[1] == "step":
            step, t = int(head[2]), float(head[4])
    data = np.loadtxt(path, comments="#", ndmin=2)
    if data.size == 0:
        data = np.zeros((0, 7))
    ids = data[:, 0].astype(int)
    p = Particles(*(data[:, k].copy() for k in range(1, 7)))
    return t, step, p, ids


def read_contacts(path: Path) -> list[dict]:
    """Contacts of one frame: id1, id2, wall ('-' for a grain pair), kn, ks, cn, tan_phi, fn."""
    rows = []
    with open(path) as fh:
        for line in fh:
            if line.startswith("#") or not line.strip():
                continue
            a, b, wall, *vals = line.split()
            rows.append(dict(id1=int(a), id2=int(b), wall=None if wall == "-" else wall,
                             **dict(zip(("kn", "ks", "cn", "tan_phi", "fn"), map(float, vals)))))
    return rows


class Yade(ExternalEngine):
    name = "yade"
    inputs_folder = "yade_scripts"
    inputs_title = "YADE scripts"
    rerun = "cd {dir} && yade -n -x -j 1 {input}"
    options = ("threads", "model")
    write_options = ("model",)
    program = PROGRAM

    def differences(self, scene, particles=None, model=None) -> list[str]:
        return differences(scene, particles, check_model(model))

    def write(self, scene, particles, case_dir, seed, model=None) -> Path:
        return write(scene, particles, case_dir, seed, model)

    def accepts(self, options: dict) -> dict:
        out = super().accepts(options)
        if "model" in out:
            out["model"] = check_model(out["model"])
        return out

    def run_fields(self, options):
        return {"yade_model": check_model(options.get("model"))}

    def engine_dirs(self):
        return ("out",)

    def command(self, exe, script, options):
        return [exe, "-n", "-x", "-j", str(max(int(options.get("threads") or 1), 1)), script.name]

    def parse_line(self, state, line):
        if not line.startswith("RUNOUT-PROGRESS"):
            return None
        fields = dict(kv.split("=", 1) for kv in line.split()[1:] if "=" in kv)
        try:
            return float(fields["t"]), float(fields["rate"])
        except (KeyError, ValueError):
            return None

    def read(self, scene, case, state, launched, writer) -> Outcome:
        yout = case / "out"
        summary_path = yout / "summary.json"
        failure = launched.failure("YADE")
        if failure or not summary_path.is_file():
            why = failure or f"YADE exited without writing out/summary.json: `{launched.shown}` (in {case}); " \
                             f"log: {launched.log}"
            return Outcome("failed", "failed", why + (f"\n{launched.last_lines()}" if launched.last_lines() else ""))
        summary = json.loads(summary_path.read_text())
        reported = str(summary.get("yade_version", "")).strip()
        if reported:
            writer.info["engine_version"] = f"yade {reported}"
        status, stop, message = summary["status"], summary.get("stop", "duration"), summary["message"]
        last = None
        for step, t, name in summary["frames"]:
            t, step, p, ids = read_frame_txt(yout / name)
            if not (np.isfinite(p.x).all() and np.isfinite(p.y).all()) and status != "unstable":
                status, stop = "unstable", "unstable"
                message = f"unstable at step {step} (t = {t:.6g} s): a position became NaN/inf"
            writer.frame(t, p, ids)
            last = (p, ids)
        energy = np.loadtxt(yout / "energy.txt", comments="#", ndmin=2)
        steps = int(summary["steps"])
        n = int(summary["n_particles"])
        stepping = float(summary["wall_seconds"])
        if status == "ok":
            message = stop_message(scene, stop, state.get("rest"))
        fields = dict(steps=steps, simulated_time=float(summary["simulated_time"]), n_particles=n,
                      lost=int(summary["lost"]), yade_wall_seconds=stepping,
                      particle_steps_per_second=steps * n / max(stepping, 1e-12),
                      energy={"t": energy[:, 1].tolist() if energy.size else [],
                              "kinetic": energy[:, 2].tolist() if energy.size else [],
                              "max_speed": energy[:, 3].tolist() if energy.size else []})
        return Outcome(status, stop if status == "ok" else "unstable" if status == "unstable" else "failed",
                       message, final=last if status == "ok" else None, fields=fields)


ENGINE = Yade()
