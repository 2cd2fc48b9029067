"""The YADE bridge: a Scene as a self-contained YADE script, run with the real YADE, read back.

Two models of the scene, chosen per run by the run option ``model`` (``--yade-model``):

* **exact** -- the reference's model term by term: YADE's ViscoelasticPM plus a Python PyRunner every
  step for what its C++ law cannot do (the per-contact dashpot, the constant rolling torque, the pull
  where the scene allows tension); 10-20x slower than YADE itself;
* **native** -- YADE's own C++ engines only (:mod:`toolkit.engines.yade_native`): at YADE's speed, with
  its differences (a viscous rolling law above all) declared with their sizes.

``write`` puts into a case folder the scene as data only, the yade-batch way --

* ``parameters.json`` (the numbers, through :func:`toolkit.engines.codegen.json_text`), ``particles.txt``
  (x y r vx vy omega mass inertia per grain), ``walls.txt`` (wall x0 y0 x1 y1 per segment) and a
  ``README.md`` saying how to run it by hand --

and beside them the runners, the same text for every scene (toolkit/engines/yade_runner/, committed once
in yade_scripts/): ``runout_yade.py`` (exact), ``runout_yade_native.py`` (native) and the module both
import, ``runout_yade_common.py``. No scene string ever reaches YADE as Python.

A run writes the case into ``OUT/case``, runs ``yade -n -x`` on the chosen model's script there through
the shared launcher (progress from its ``RUNOUT-PROGRESS`` lines, everything it prints kept in
``OUT/yade.log``), then turns its plain-text outputs (``OUT/case/out/frame_*.txt``, ``energy.txt``,
``summary.json``) into the common layout (:class:`toolkit.engines.base.RunWriter`).

Each model and how YADE is made to follow it are described in its runner's header. What YADE cannot do
exactly is listed by :func:`differences` (and lands in result.json).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from .. import __version__, physics
from ..errors import EngineError, RunoutError, shown
from ..physics import MAX_OVERLAP
from . import yade_native
from .base import ExternalEngine, Outcome, RunOption, integrates_every_grain, stop_message
from .launch import Program
from .codegen import SCENE_COPY, deck_number, json_text
from .lammps_family import restart_every
from .restarts import YADE_MARK

SCRIPT = "runout_yade.py"
MODELS = ("exact", "native")  # exact: the reference's model term by term (per-step Python); native: C++ only
DEFAULT_MODEL = "exact"
RUNNERS = Path(__file__).with_name("yade_runner")   # the runners, the same text for every scene
COMMON = "runout_yade_common.py"
WALL_HALF_THICKNESS = physics.WALL_SLAB   # x rmin: the wall boxes' half thickness (their faces sit this far off the line)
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

    from ..geometry import roughness

    g = build(scene)
    out = _wall_differences(scene, g) + integrates_every_grain(scene)
    left = roughness.left_out_words(scene, g.base, "YADE's DomainLimiter would delete them")
    if left:
        out.append(left)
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
    return deck_number(v)


FORMAT = "runout-yade-scene 1"    # the runners' runout_yade_common.FORMAT


def parameters(scene, particles, seed, restarts: bool = True) -> dict:
    """parameters.json of a scene folder: the numbers both runners read ("scene"), each model's own
    ("exact", "native") and what each number is ("about"); SI units."""
    from ..geometry import build

    mat = scene.material
    spec = scene.run
    g = build(scene)
    r = np.asarray(particles.r, float)
    plan = physics.schedule(scene, float(r.min()))
    dt, dt_crit = plan.dt, plan.dt_crit
    sample, drop = plan.sample, plan.drop_step
    rest = physics.rest_rule(scene, float(r.min()), float(r.max()), plan)
    wall_mu = []
    for k, owner in enumerate(g.owners):
        segs = np.flatnonzero(g.seg_owner == k)
        wall_mu.append(float(g.seg_friction[segs[0]]) if len(segs) else mat.wall_friction)
    gate = scene.release.wall if scene.release.kind == "gate" else None
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    rows = [
        ("NAME", scene.name, "the scene's name"),
        ("SHAPE", scene.shape, "sphere | disk: the mass and inertia per grain in particles.txt are this shape's"),
        ("DENSITY", float(mat.density), "kg/m^3"),
        ("KN", float(mat.kn), "N/m, contact normal stiffness (every contact)"),
        ("KT", float(mat.kt), "N/m, contact tangential stiffness"),
        ("VISCOUS", bool(mat.viscous), "normal dashpot on"),
        ("ZETA", float(physics.damping_ratio(mat)),
         f"damping ratio, cn = 2*ZETA*sqrt(m_eff*KN): {physics.restitution_words(mat)}"),
        ("C0", float(physics.dashpot(scene, 1.0)),
         "kg^0.5/s: every contact's dashpot cn = C0*sqrt(m_eff) = 2*ZETA*sqrt(m_eff*KN)"),
        ("NO_TENSION", bool(mat.no_tension), "clip Fn at zero"),
        ("FRICTION", float(mat.friction), "grain-grain Coulomb coefficient"),
        ("MU_R", float(mat.rolling_friction), "rolling resistance coefficient"),
        ("ROLLING_EPSD", bool(physics.epsd(mat)),
         "rolling law: elastic-plastic spring-dashpot (else the constant torque)"),
        ("KR_FACTOR", float(mat.rolling_stiffness * mat.kt), "N/m: the rolling spring k_r = KR_FACTOR*r_eff^2 (N m/rad)"),
        ("ETA_R", float(mat.rolling_damping), "the rolling dashpot's ratio to critical, below the cap"),
        ("LOCAL_DAMPING", float(mat.local_damping if mat.local else 0.0), "Cundall's alpha (NewtonIntegrator.damping)"),
        ("GRAVITY", [float(scene.gravity[0]), float(scene.gravity[1])], "m/s^2"),
        ("BOUNDS", [float(xmin), float(ymin), float(xmax), float(ymax)], "m, xmin ymin xmax ymax: grains outside are deleted"),
        ("WALL_NAMES", list(g.owners), "the walls, in the order of walls.txt's first column"),
        ("WALL_FRICTION", [float(v) for v in wall_mu], "each wall's grain-wall Coulomb coefficient"),
        ("GATE", gate, "the wall removed at t = 0 (null: none)"),
        ("WALL_HALF_THICKNESS", float(WALL_HALF_THICKNESS * float(r.min())), "m, the wall boxes' half thickness"),
        ("Z_HALF", float(r.max()), "m, the boxes' half depth along z"),
        ("DT", float(dt), f"s: run.dt_fraction {float(spec.dt_fraction)!r} x the critical step {float(dt_crit)!r} s"),
        ("DURATION", float(spec.duration), "s"),
        ("TOTAL_STEPS", int(plan.total), "steps"),
        ("OUT_EVERY", int(plan.out_every), "steps between frames"),
        ("SAMPLE", int(sample), "steps between kinetic-energy samples and rest checks"),
        ("DROP_STEP", int(drop), "friction drop after this step (-1: none)"),
        ("DROP_FRICTION", scene.release.friction if drop >= 0 else None, "grain-grain coefficient after the drop"),
        ("DROP_WALL_FRICTION", scene.release.wall_friction if drop >= 0 else None,
         "grain-wall coefficient after the drop (null: unchanged)"),
        ("REST_FRACTION", float(rest.fraction), "at rest: KE below this x its peak since release,"),
        ("REST_SPEED", float(rest.speed) if math.isfinite(rest.speed) else None,
         "m/s: and no grain faster (null: no limit),"),
        ("REST_WINDOW", int(rest.window_steps), f"steps: at every check for this long ({rest.window:.6g} s)"),
        ("REST_AFTER", int(rest.after_step), "steps: the rest rule starts after this step"),
        ("MAX_OVERLAP", float(MAX_OVERLAP), "largest overlap / mean radius before the run stops as unstable"),
        ("RESTART_EVERY", int(restart_every(plan)) if restarts else 0,
         "steps between restarts (out/restart.STEP.yade.gz + .json; a whole number of samples; 0: none)"),
    ]
    if len(g.base):
        from ..geometry import roughness

        rel = scene.release
        rows += [("BASE_FRICTION", float(roughness.friction_on_base(scene)),
                  "the Coulomb coefficient of a grain on a rough base's fixed grain (base.txt)"),
                 ("DROP_BASE_FRICTION", float(roughness.friction_on_base(scene, rel.friction, rel.wall_friction))
                  if drop >= 0 and (rel.friction is not None or rel.wall_friction is not None) else None,
                  "the same after the drop (null: unchanged)")]
    native, native_about = yade_native.parameters(scene, particles)
    check = "steps between NaN / overlap / leak checks"
    about = {key: what for key, _, what in rows} | {"CHECK": check} | native_about
    return {"format": FORMAT, "written_by": f"runout {__version__}", "scene_sha256": scene.sha256,
            "packing_seed": int(seed),
            "scene": {key: value for key, value, _ in rows},
            "exact": {"CHECK": min(sample, CHECK_EVERY)},
            "native": {"CHECK": min(sample, yade_native.CHECK_EVERY)} | native,
            "about": about}


def restarts_on(options: dict) -> bool:
    """Whether the runners write (and load back) restarts: unless --no-yade-restarts (``restarts`` False)."""
    return options.get("restarts") is not False


def check_model(model) -> str:
    """``model`` (None: the default) as one of MODELS, or a RunoutError naming the choices."""
    model = DEFAULT_MODEL if model is None else model
    if model not in MODELS:
        raise RunoutError(f"--yade-model {model!r}: must be one of {', '.join(MODELS)}")
    return model


def runner_files() -> dict[str, str]:
    """The runners (file name -> text): the same for every scene, committed once in yade_scripts/."""
    return {name: (RUNNERS / name).read_text() for name in (SCRIPT, yade_native.SCRIPT, COMMON)}


def write(scene, particles, case_dir, seed, model: str | None = None, bundle: bool = True,
          restarts: bool = True) -> Path:
    """Write the YADE scene folder into ``case_dir`` -- parameters.json, particles.txt, walls.txt and a
    README -- and, with ``bundle``, the two runners and their shared module beside them (runout_yade.py:
    exact, runout_yade_native.py: native); returns the path of ``model``'s runner (in ``case_dir`` when
    bundled, else the one the folder is given to, one level up, as in yade_scripts/)."""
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
    lines = ["# wall x0 y0 x1 y1   (wall: index into WALL_NAMES of parameters.json)"]
    for s, o in zip(g.seg, g.seg_owner):
        lines.append(" ".join([str(int(o))] + [_f(v) for v in s]))
    atomic_write_text(case / "walls.txt", "\n".join(lines) + "\n")
    from ..geometry import roughness

    base = roughness.inside_domain(scene, g.base)
    if len(base):       # a rough base's fixed grains (only where the scene has one: other cases stay as they are)
        lines = ["# x y r   (SI; one fixed grain of the rough base per line: never moved, of infinite mass)"]
        lines += [" ".join(_f(v) for v in row) for row in zip(base.x, base.y, base.r)]
        atomic_write_text(case / "base.txt", "\n".join(lines) + "\n")
    atomic_write_text(case / "parameters.json", json_text(parameters(scene, particles, seed, restarts)))
    atomic_write_text(case / "README.md", _readme(scene, particles, seed, model, bundle))
    if bundle:
        for name, text in runner_files().items():
            atomic_write_text(case / name, text)
    native = yade_native.SCRIPT
    script = native if model == "native" else SCRIPT
    return case / script if bundle else case.parent / script


def _readme(scene, particles, seed, model, bundle) -> str:
    native = yade_native.SCRIPT
    if bundle:
        where, runs = "beside these files", [f"yade -n -x -j 1 {SCRIPT}", f"yade -n -x -j 1 {native}"]
    else:
        where, runs = "in the folder above", [f"yade -n -x -j 1 ../{SCRIPT} .", f"yade -n -x -j 1 ../{native} ."]
    readme = ["# YADE scene folder of a runout scene", "",
              f"Written by runout {__version__} (packing seed {int(seed)}); the scene's name is `NAME` in "
              "`parameters.json`. This folder is data only: `parameters.json` (the scene's numbers, SI units, "
              "with what each one is under `about`), `particles.txt` (x y r vx vy omega mass inertia per grain) "
              f"and `walls.txt` (wall x0 y0 x1 y1 per segment); `{SCENE_COPY}` is the scene it was written from "
              f"(`runout run {SCENE_COPY}` runs it again in any engine; after a run by hand, `runout import "
              f"THIS_FOLDER -o RUN_FOLDER` reads it back for `runout compare`). Two runners {where} read it, two models of "
              "the same scene:", "",
              f"- `{SCRIPT}`, the **exact** model: the reference DEM term by term; the per-contact dashpot, the "
              "rolling law and the checks run in Python every step (10-20x slower than YADE alone);",
              f"- `{native}`, the **native** model: YADE's own C++ engines only (ViscoelasticPM, one material per "
              "grain, a viscous rolling law); runs at YADE's speed, with -jN threads, O.trackEnergy and VTK output "
              "(`--vtk`).", "",
              f"runout wrote this folder for the {model} model (`runout run|emit --yade-model exact|native` picks). "
              "Run either by hand (one thread repeats bit for bit; the runner takes the scene folder, then an "
              "output folder):", "", "```"] + runs + ["```", "",
              "Outputs go to `out/` in the scene folder (or the output folder given after it): `frame_NNNNN.txt` "
              "(id x y r vx vy omega), `contacts_NNNNN.txt` (the contact parameters YADE uses), `energy.txt`, "
              "`summary.json`; the native model adds `yade_energy.txt` (O.energy and the unbalanced force per "
              "frame) and `vtk/` with `--vtk`.", "",
              "About ten times over the run (every `RESTART_EVERY` steps) the runner writes "
              "`out/restart.STEP.yade.gz` (`O.save`) and `out/restart.STEP.json` (its own bookkeeping) and loads them "
              "back before it goes on. After a stop, the same command with `--resume` at its end goes on from the "
              "last of them and ends as the run never stopped would, bit for bit.", ""]
    for name, what in (("exact", SCRIPT), ("native", native)):
        diffs = differences(scene, particles, name)
        if diffs:
            readme += [f"Where the {name} model (`{what}`) differs from runout's reference DEM:", ""] + \
                [f"- {d}" for d in diffs] + [""]
    return "\n".join(readme)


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
    import warnings

    with warnings.catch_warnings():     # a frame of no grains (every one left) is a frame, not a warning
        warnings.simplefilter("ignore", UserWarning)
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
    inputs_title = "YADE runners and scene folders"
    rerun = "cd {dir} && yade -n -x -j 1 {input}"
    inputs_rerun = "yade -n -x -j 1 {input} {dir}"
    inputs_notes = ("Many at once, the yade-batch way: a table whose first line names the columns `scene` and, "
                    "optionally, `out` and `FRICTION`, `WALL_FRICTION` (the coefficients that change no time step, "
                    "dashpot, mass or stability bound), and one line per job (`'column-collapse' 'cc-mu03' 0.3`), "
                    "then `yade-batch --job-threads=1 TABLE runout_yade.py` here.")
    options = ("threads", "model", "restarts")
    # the scene folder, the bundled runners, and what they write into out/ (runout_yade_common.py; a
    # run killed mid-write leaves its temporary out/.NAME.part, which the rerun clears)
    case_files = ("README.md", "parameters.json", "particles.txt", "walls.txt", "base.txt", SCRIPT,
                  yade_native.SCRIPT, COMMON, "out/frame_*.txt", "out/contacts_*.txt", "out/energy.txt",
                  "out/summary.json", "out/yade_energy.txt", "out/.*.part", "out/restart.*.yade.gz",
                  "out/restart.*.json", "out/.part.restart.*.yade.gz")
    option_specs = (RunOption("model", "--yade-model", "choice",
                              f"YADE's model: exact (the reference's terms, per-step Python) or native (YADE's C++ "
                              f"engines only, a viscous rolling law); default {DEFAULT_MODEL}", choices=MODELS,
                              for_inputs=True),
                    RunOption("restarts", "--no-yade-restarts", "off",
                              "YADE's runners write no restarts (no --resume) and so load none back: the run as "
                              "it goes without them (default: about ten a run, each loaded back as it is written, "
                              "so that a resumed run is the never-stopped one bit for bit)", for_inputs=True))
    write_options = ("model", "restarts")
    program = PROGRAM

    rough_base = True       # fixed spheres of infinite mass (base.txt; the runners' base_bodies)
    resumes = True          # the runners' restarts (O.save + their bookkeeping), --resume

    def restarts(self, scene, seed, out, dt, particles=None, options=None):
        """The runner's restart files, sealed into OUT/checkpoint.npz as they come: of this model only."""
        from . import restarts

        options = options or {}
        if not restarts_on(options):
            return None         # --no-yade-restarts: the runner writes none
        return restarts.keeper(restarts.YadeRestarts, self.name, self.version(), scene, seed, out, dt, particles,
                               yade_model=check_model(options.get("model")))

    def differences(self, scene, particles=None, model=None, restarts=None) -> list[str]:
        return differences(scene, particles, check_model(model))

    def write(self, scene, particles, case_dir, seed, model=None, bundle=True, restarts=None) -> Path:
        return write(scene, particles, case_dir, seed, model, bundle, restarts_on({"restarts": restarts}))

    def shared_inputs(self) -> dict[str, str]:
        return runner_files()

    def accepts(self, options: dict) -> dict:
        out = super().accepts(options)
        if "model" in out:
            out["model"] = check_model(out["model"])
        return out

    def run_fields(self, options):
        model = check_model(options.get("model"))
        return {"yade_model": model, "engine_model": model, "yade_restarts": restarts_on(options)}

    def engine_dirs(self):
        return ("out",)

    def check_import(self, scene, case, options):
        """The model is the one the runner reports (a committed scene folder runs with either runner),
        and a run a yade-batch table changed is not the scene's: refused."""
        path = case / "out" / "summary.json"
        try:
            from ..fileio import LIMITS, read_regular

            summary = json.loads(read_regular(path, LIMITS["json"]))
        except (OSError, ValueError, RecursionError):
            summary = None      # the read says why the run is not usable
        if isinstance(summary, dict):
            if summary.get("model") in MODELS:
                options = dict(options, model=summary["model"])
            if summary.get("resumed"):
                raise RunoutError(f"{path}: a run resumed by hand from a restart file (at step "
                                  f"{', '.join(shown(s) for s in summary['resumed'][:3])}): nothing shows that the outputs "
                                  "before it are that run's; `runout run --resume` resumes a run runout reads whole")
            if summary.get("table"):
                raise RunoutError(f"{path}: the run was made with a yade-batch table ({shown(summary['table'])}), "
                                  f"so it is not the scene in {SCENE_COPY}: import a run without one")
        return options

    def initial(self, case):
        """particles.txt: x y r vx vy omega mass inertia per grain."""
        from ..fileio import LIMITS, read_regular
        from ..particles import Particles

        path = case / "particles.txt"
        try:
            text = read_regular(path, LIMITS["csv"]).decode("ascii", "replace")
            a = np.loadtxt(text.splitlines(), ndmin=2, comments="#")
        except (OSError, ValueError) as exc:
            raise EngineError(f"{path}: not readable as x y r vx vy omega mass inertia rows ({exc})") from None
        if a.shape[1] != 8 or not np.all(np.isfinite(a)) or not np.all(a[:, 2] > 0):
            raise EngineError(f"{path}: each row must hold 8 finite numbers, r > 0")
        return Particles(*(a[:, k].copy() for k in range(6)))

    def command(self, exe, script, options):
        return [exe, "-n", "-x", "-j", str(max(int(options.get("threads") or 1), 1)), script.name] \
            + list(options.get("resume_args") or [])

    def parse_line(self, state, line):
        if line.startswith(YADE_MARK) and state.get("restarts") is not None:
            state["restarts"].seen(line, time.perf_counter() - state["t0"])
            return None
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
