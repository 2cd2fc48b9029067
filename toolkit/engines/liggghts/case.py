"""The LIGGGHTS case folder of a scene: ``in.<scene>``, ``data/``, ``meshes/``, ``post/``.

Everything here is a pure function of (scene, particles, seed), so the same scene gives the same
bytes. The numbers are the toolkit's own (:mod:`toolkit.physics`): time step, stiffnesses, the
damping of each contact, masses through per-particle densities.

Damping. LIGGGHTS' ``hooke/stiffness`` (3.8, ``normal_model_hooke_stiffness.h``) with
``absolute_damping off`` computes ``Fn = kn*delta - meff*gamman[itype][jtype]*vn``: ``gamman`` is per
unit effective mass and per *atom-type pair*. The scene's dashpot ``cn = 2*zeta*sqrt(meff*kn)``
needs ``gamman = 2*zeta*sqrt(kn/meff)``, which depends on the pair's masses; so the particles are
split into atom types by radius (geometric bins no wider than :data:`BIN_RATIO`) and each type pair
gets the gamman of its bins' representative masses. Against a wall ``meff`` is the particle's mass,
so each (bin, wall type) pair has its own value as well. One radius gives one type: exact.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ... import __version__, physics
from ...geometry import build as build_geometry
from ...geometry import roughness
from ...geometry.roughness import Base
from ...geometry.segments import write_stl
from ...fileio import atomic_write_text
from .. import lammps_family
from . import exits
from ..codegen import NAMES_FILE, SCENE_COPY, deck_ids
from ..codegen import deck_number as num

BASE_MASS_FACTOR = 1e12  # a rough base's atoms weigh this much more than their grains would (m_eff -> m)
BIN_RATIO = 1.0134   # largest r_max/r_min inside one type: dashpot within +-1 % of the exact one
MAX_TYPES = 60       # particle types at most (the property tables grow as types^2)
DISK_Z_HALF = 0.25   # m, z half-width of the periodic box of a `dimension 2` (disk) case


DECK = "in.runout"    # the input script's name: no scene string names a file either


# ---------------------------------------------------------------------------------------------
# atom types: radius bins for the particles, one type per wall mesh


@dataclass
class Types:
    ptype: np.ndarray        # (N,) atom type (1-based) of each particle
    rep_mass: np.ndarray     # (K,) representative mass (kg) of each particle type
    lo: np.ndarray           # (K,) smallest mass (kg) in each type
    hi: np.ndarray           # (K,) largest
    wall_type: dict          # mesh owner id -> atom type
    n: int                   # total number of atom types
    base_type: int = 0       # atom type of a rough base's fixed grains (0: no base)

    @property
    def k(self) -> int:
        return len(self.rep_mass)


def radius_bins(r, bin_ratio=BIN_RATIO, max_types=MAX_TYPES):
    """Bin index (0-based, only occupied bins, in radius order) of each radius; and the bin count."""
    r = np.asarray(r, float)
    lo, hi = float(r.min()), float(r.max())
    if hi <= lo * (1 + 1e-12):
        return np.zeros(len(r), dtype=int), 1
    k = min(max_types, int(math.ceil(math.log(hi / lo) / math.log(bin_ratio))))
    b = np.floor(np.log(r / lo) / math.log(hi / lo) * k).astype(int)
    b = np.clip(b, 0, k - 1)
    used = np.unique(b)
    remap = np.full(k, -1)
    remap[used] = np.arange(len(used))
    return remap[b], len(used)


def atom_types(scene, particles, geometry) -> Types:
    r = np.asarray(particles.r, float)
    m = physics.mass(scene, r)
    b, k = radius_bins(r)
    lo = np.array([m[b == i].min() for i in range(k)])
    hi = np.array([m[b == i].max() for i in range(k)])
    rep = np.sqrt(lo * hi)  # geometric middle: the largest ratio either way is smallest
    walls = {o: k + 1 + j for j, o in enumerate(geometry.owners)}
    n = k + len(walls)
    base = len(roughness.inside_domain(scene, geometry.base)) > 0
    return Types(ptype=b + 1, rep_mass=rep, lo=lo, hi=hi, wall_type=walls, n=n + base, base_type=n + 1 if base else 0)


def owner_friction(geometry, owner) -> float:
    return float(geometry.seg_friction[geometry.segments_of(owner)][0])


def pair_tables(scene, types: Types, geometry, friction=None, wall_friction=None) -> dict:
    """Per-type-pair property matrices (n x n): kn, kt, gamman, gammat, friction, rolling friction.

    ``friction``/``wall_friction`` override the scene's (the values after a friction drop)."""
    mat = scene.material
    n, k = types.n, types.k
    mu = mat.friction if friction is None else friction
    kn = np.full((n, n), mat.kn)
    kt = np.full((n, n), mat.kt)
    gn = np.zeros((n, n))
    fr = np.zeros((n, n))
    rf = np.zeros((n, n))
    m = types.rep_mass
    for a in range(k):
        for b in range(k):
            meff = physics.effective_mass(m[a], m[b])
            gn[a, b] = physics.dashpot(scene, meff) / meff   # gamman is per unit effective mass
            fr[a, b] = mu
            rf[a, b] = mat.rolling_friction
    for owner, t in types.wall_type.items():
        w = t - 1
        muw = owner_friction(geometry, owner) if wall_friction is None else wall_friction
        for a in range(k):
            g = physics.dashpot(scene, m[a]) / m[a]
            gn[a, w] = gn[w, a] = g
            fr[a, w] = fr[w, a] = muw
            rf[a, w] = rf[w, a] = mat.rolling_friction
    if types.base_type:
        # a grain on a base grain: the base's atoms weigh BASE_MASS_FACTOR x their grains, so LIGGGHTS' m_eff
        # is the grain's own (to 1e-12), as at a wall; the base's friction by the reference's rule
        w = types.base_type - 1
        mub = roughness.friction_on_base(scene, friction, wall_friction)
        for a in range(k):
            gn[a, w] = gn[w, a] = physics.dashpot(scene, m[a]) / m[a]
            fr[a, w] = fr[w, a] = mub
            rf[a, w] = rf[w, a] = mat.rolling_friction
    return {"kn": kn, "kt": kt, "gamman": gn, "gammat": np.zeros((n, n)), "coefficientFriction": fr,
            "coefficientRollingFriction": rf}


def dashpot_error(scene, types: Types) -> float:
    """Largest relative deviation of a contact's dashpot from 2*zeta*sqrt(meff*kn) (bins' spread)."""
    if types.k == 1 and types.lo[0] == types.hi[0]:
        return 0.0
    # cn/cn_exact = sqrt(meff/meff_rep); meff is monotone in each mass, so the extremes are at the
    # bins' ends (walls: meff = m)
    worst = 0.0
    m, lo, hi = types.rep_mass, types.lo, types.hi
    for a in range(types.k):
        for ma in (lo[a], hi[a]):
            worst = max(worst, abs(math.sqrt(ma / m[a]) - 1))
        for b in range(types.k):
            rep = physics.effective_mass(m[a], m[b])
            for ma in (lo[a], hi[a]):
                for mb in (lo[b], hi[b]):
                    worst = max(worst, abs(math.sqrt(physics.effective_mass(ma, mb) / rep) - 1))
    return worst


def restitution_range(z: float, err: float, no_tension: bool) -> tuple[float, float]:
    """Restitution a dashpot of ratio z off by the factor (1 -+ err) gives instead of the scene's."""
    vals = [physics.restitution_of(z * (1 + err), no_tension), physics.restitution_of(z * (1 - err), no_tension)]
    return min(vals), max(vals)


# ---------------------------------------------------------------------------------------------
# the files


@dataclass
class Plan(lammps_family.BaseAtoms):
    """The numbers the input script is made of: the shared step schedule and LIGGGHTS' own layout."""
    sched: physics.Schedule
    dim: int
    n: int
    types: Types
    ids: dict           # wall id -> deck id ([A-Za-z0-9_]; the human names go to names.json)
    z_half: float       # mesh extrusion half-width (m)
    z_box: float        # box half-width in z (m)
    skin: float         # m, neighbour skin (the reference DEM's: (rmin + rmax) / 4)
    rest: physics.RestRule   # the at-rest rule
    margin: float = 0.0   # m, how far the box reaches beyond domain.bounds (see the exit checks)
    rmin: float = 0.0     # m, smallest radius
    base: Base = field(default_factory=Base)  # a rough base's fixed grains (len 0: none)
    base_follows_grains: bool = True  # the base's coefficient is the grains' (roughness.follows_grains)

    def __getattr__(self, name):   # dt, dt_crit, total, out_every, sample, drop_step
        return getattr(self.sched, name)


def plan(scene, particles) -> Plan:
    geometry = build_geometry(scene)
    r = np.asarray(particles.r, float)
    rmax = float(r.max())
    if scene.shape == "disk":
        dim, z_half, z_box = 2, DISK_Z_HALF, DISK_Z_HALF
    else:
        dim, z_half, z_box = 3, 3.0 * rmax, 4.0 * rmax
    sched = physics.schedule(scene, float(r.min()))
    return Plan(sched=sched, dim=dim, n=len(r),
                types=atom_types(scene, particles, geometry), ids=deck_ids(geometry.owners),
                z_half=z_half, z_box=z_box, skin=physics.neighbour_skin(float(r.min()), rmax),
                margin=exits.margin(scene, rmax), rmin=float(r.min()),
                rest=physics.rest_rule(scene, float(r.min()), rmax, sched),
                base=roughness.inside_domain(scene, geometry.base),
                base_follows_grains=roughness.follows_grains(scene))


def data_text(scene, particles, pl: Plan, seed: int) -> str:
    """read_data file: id type diameter density x y z; velocities and spins."""
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    r = np.asarray(particles.r, float)
    # LIGGGHTS' mass from the density: 4/3 pi r^3 rho in 3D, pi r^2 rho in 2D
    rho = lammps_family.density_for_mass(scene, r, "disk" if pl.dim == 2 else "sphere")
    title = (f"LIGGGHTS data: {pl.n} particles (packing seed {int(seed)})"
             + (f" and {pl.nb} fixed grains of a rough base" if pl.nb else "") + f", runout {__version__}; "
             "Atoms: id type diameter density x y z; Velocities: id vx vy vz wx wy wz")
    e = pl.margin
    atoms, types = particles, pl.types
    if pl.nb:
        atoms = lammps_family.with_base(particles, pl.base)
        rho = np.concatenate([rho, BASE_MASS_FACTOR * lammps_family.density_for_mass(
            scene, pl.base.r, "disk" if pl.dim == 2 else "sphere")])
        types = replace(pl.types, ptype=np.concatenate([pl.types.ptype, np.full(pl.nb, pl.types.base_type)]))
    return lammps_family.data_text(title, atoms, types, rho,
                                   ((xmin - e, xmax + e), (ymin - e, ymax + e), (-pl.z_box, pl.z_box)))


def _matrix(fix_id, prop, mat) -> list[str]:
    n = len(mat)
    out = [f"fix {fix_id} all property/global {prop} peratomtypepair {n} &"]
    for i in range(n):
        row = " ".join(v if isinstance(v, str) else table_number(v) for v in mat[i])
        out.append(f"    {row}" + (" &" if i < n - 1 else ""))
    return out


def table_number(v) -> str:
    """The tables' number format (ten significant digits; the override variables' defaults use it too)."""
    return f"{float(v):.10g}"


def friction_cells(pl: Plan, fr, grains: bool = True, walls: bool = True) -> list[list]:
    """The friction table with the override variables in its grain-grain (``grains``) and grain-wall
    (``walls``) cells -- after a friction drop, those the drop does not set -- and numbers elsewhere
    (the wall-wall cells, which no contact uses)."""
    k = pl.types.k
    cells: list[list] = [list(row) for row in fr]
    for a in range(k):
        for b in range(k):
            if grains:
                cells[a][b] = "${friction}"
    for owner, t in pl.types.wall_type.items():
        for a in range(k):
            if walls:
                cells[a][t - 1] = cells[t - 1][a] = f"${{wall_friction_{pl.ids[owner]}}}"
    b = pl.types.base_type
    if b and grains and walls and pl.base_follows_grains:
        for a in range(k):
            cells[a][b - 1] = cells[b - 1][a] = "${friction}"
    return cells


def variables(scene, pl: Plan, geometry) -> list[tuple[str, float]]:
    """The deck's override variables (:func:`toolkit.engines.lammps_family.override_variables`)."""
    return lammps_family.override_variables(scene, geometry, [pl.ids[o] for o in geometry.owners])


def rolling_model(mat) -> str:
    """LIGGGHTS 3.8's rolling model for the scene's law ("" without rolling resistance).

    ``"constant"``: ``cdt`` (differences). ``"epsd"``: rolling_model_epsd2.h has k_r = kt*r_eff^2 and no
    dashpot, exactly the scene's law at rolling_stiffness 1 and rolling_damping 0; otherwise
    rolling_model_epsd3.h, k_r = rollingStiffness*kn*mu_r^2*r_eff^2 (one global scalar: kn, kt and mu_r
    are the same for every type pair here) and a dashpot coefficientRollingViscousDamping x 2*sqrt(I_r k_r)
    below the cap, I_r from I + m r^2 of each grain, as in the reference. Both cap the spring at
    mu_r*r_eff*|Fn| (limitForce on: max(Fn, 0)) and keep a contact's spring when the pair changes hands."""
    if mat.rolling_friction <= 0:
        return ""
    if not physics.epsd(mat):
        return "cdt"
    return "epsd2" if mat.rolling_stiffness == 1.0 and mat.rolling_damping == 0.0 else "epsd3"


def epsd3_stiffness(mat) -> float:
    """epsd3's ``rollingStiffness`` for the scene's k_r = rolling_stiffness*kt*r_eff^2 (LIGGGHTS refuses
    one below 1 in SI units)."""
    return mat.rolling_stiffness * mat.kt / (mat.kn * mat.rolling_friction**2)


def check_rolling(scene) -> None:
    """Refuse, saying why, a rolling law LIGGGHTS 3.8 cannot be given."""
    from ...errors import EngineError

    mat = scene.material
    if rolling_model(mat) == "epsd3" and epsd3_stiffness(mat) < 1.0:
        raise EngineError(
            f"LIGGGHTS: rolling_model = \"epsd\" with rolling_stiffness = {mat.rolling_stiffness:g} and "
            f"rolling_damping = {mat.rolling_damping:g} needs epsd3, whose rollingStiffness "
            f"(rolling_stiffness*kt/(kn*mu_r^2) = {epsd3_stiffness(mat):.4g}) LIGGGHTS 3.8 refuses below 1 in SI "
            f"units; epsd2 (rolling_stiffness = 1, rolling_damping = 0) has no such bound")


def properties_text(scene, pl: Plan, geometry, friction=None, wall_friction=None, header="",
                    variables: bool = False) -> str:
    """The per-type-pair tables. ``variables``: the friction table names the deck's override variables
    (``${friction}`` between grains, ``${wall_friction_<id>}`` on each wall) in place of their values."""
    tab = pair_tables(scene, pl.types, geometry, friction, wall_friction)
    names = {"kn": "m_kn", "kt": "m_kt", "gamman": "m_gn", "gammat": "m_gt",
             "coefficientFriction": "m_mu", "coefficientRollingFriction": "m_mur"}
    lines = [header] if header else []
    for prop, fid in names.items():
        if prop == "coefficientRollingFriction" and scene.material.rolling_friction <= 0:
            continue
        if prop == "coefficientFriction" and variables:
            lines += _matrix(fid, prop, friction_cells(pl, tab[prop], grains=friction is None,
                                                       walls=wall_friction is None))
            continue
        lines += _matrix(fid, prop, tab[prop])
    if rolling_model(scene.material) == "epsd3":
        lines += _matrix("m_rvd", "coefficientRollingViscousDamping",
                         np.full_like(tab["kn"], scene.material.rolling_damping))
        lines.append(f"fix m_krs all property/global rollingStiffness scalar {epsd3_stiffness(scene.material)!r}")
    return "\n".join(lines) + "\n"


def type_table(scene, pl: Plan, geometry) -> list[str]:
    """Comment lines: what each atom type is."""
    t = pl.types
    out = []
    for a in range(t.k):
        out.append(f"#   type {a + 1:>3}: particles, mass {t.lo[a]:.5g}-{t.hi[a]:.5g} kg "
                   f"(gamman from {t.rep_mass[a]:.5g} kg), {int(np.sum(t.ptype == a + 1))} particles")
    for owner, ty in t.wall_type.items():
        out.append(f"#   type {ty:>3}: wall mesh {pl.ids[owner]} (friction {owner_friction(geometry, owner):g})")
    if t.base_type:
        out.append(f"#   type {t.base_type:>3}: the rough base's {pl.nb} fixed grains (atoms {pl.n + 1}-{pl.n + pl.nb}, group "
                   f"base): never integrated, {BASE_MASS_FACTOR:g} x a grain's density (a grain meets one with its own")
        out.append("#             m_eff, as at a wall); two never interact (neigh_modify exclude)")
    return out


def model_words(scene) -> tuple[str, str]:
    """(model spec, settings) shared by the pair style and the wall fixes."""
    mat = scene.material
    model = "model hooke/stiffness tangential history"
    if mat.rolling_friction > 0:
        model += f" rolling_friction {rolling_model(mat)}"
    settings = "absolute_damping off tangential_damping off limitForce " + ("on" if mat.no_tension else "off")
    return model, settings


def input_text(scene, pl: Plan, geometry, seed: int) -> str:
    mat = scene.material
    stem = DECK
    gate = scene.release.wall if scene.release.kind == "gate" else None
    owners = geometry.owners
    fixed = [o for o in owners if o != gate]
    model, settings = model_words(scene)
    gx, gy = scene.gravity
    g = math.hypot(gx, gy)
    factor = physics.erotate_sphere_factor(scene)
    kin = f"c_ket+{factor:g}*c_erot" if factor != 1.0 else "c_ket+c_erot"
    deck_lines: list[str] = []
    a = deck_lines.append
    a(f"# LIGGGHTS-PUBLIC 3.8 case of a runout scene (packing seed {int(seed)}; its name and wall names: {NAMES_FILE}),")
    a(f"# written by runout {__version__} from scene sha256 {scene.sha256} (the scene: {SCENE_COPY}).")
    a("# Run it from this folder:")
    a(f"#     liggghts -in {stem}            (or: mpirun -np 4 liggghts -in {stem})")
    a("#")
    a("# Blocks, in order:")
    if pl.dim == 3:
        a("#  1. Domain: SI units, 3D with a thin z slab (boundary f f f): the box is the scene's")
    else:
        a("#  1. Domain: SI units, `dimension 2` (disk inertia 0.5 m r^2) with a periodic z box; the box is the scene's")
    a(f"#     domain.bounds widened by {pl.margin:.4g} m on every side in x and y: a grain that leaves")
    a("#     domain.bounds is removed at the next exit check (block 8), which first looks at how it left.")
    a("#  2. Particles: data/particles.data (id type diameter density x y z, then velocities) is the")
    a("#     settled packing every engine starts from; each density is chosen so the mass is the")
    a(f"#     scene's {'disk (pi r^2 t rho)' if scene.shape == 'disk' else 'sphere (4/3 pi r^3 rho)'}.")
    a("#     Atom types are radius bins (see data/properties.in) plus one type per wall mesh:")
    deck_lines.extend(type_table(scene, pl, geometry))
    a("#  3. Contact law: hooke/stiffness, kn and kt constant; normal dashpot gamman per unit")
    a("#     effective mass (absolute_damping off) = 2 zeta sqrt(kn/m_eff) for each type pair, with")
    a(f"#     zeta = {physics.damping_ratio(mat):.6g} ({physics.restitution_words(mat)});")
    a("#     no tangential damping; Coulomb cap mu*|Fn|;")
    a(f"#     limitForce {'on clips Fn at zero (no tension)' if mat.no_tension else 'off: the dashpot may pull'}"
      + (f"; rolling_friction {rolling_model(mat)} with mu_r = {mat.rolling_friction:g}."
         if mat.rolling_friction > 0 else "."))
    a("#  4. Walls: each slope curve / wall is an STL mesh (its segments extruded in z); friction per")
    a("#     wall through the mesh's atom type.")
    a("#  5. Motion: velocity-Verlet (nve/sphere), gravity, " +
      ("z force zeroed (setforce) so everything stays in the x-y plane." if pl.dim == 3 else "enforce2d."))
    a(f"#  6. Output: post/frame.<step>.txt (and frame_<step>.vtu for ParaView) every {pl.out_every} steps "
      "(run.output_interval), thermo with")
    a(f"#     kinetic (translation + rotation) energy and the atom count every {pl.sample} steps.")
    a("#  7. Release: " + (f"the gate {pl.ids[gate]} is lifted at t = 0 (its mesh and wall fix removed)."
                           if gate else
                           (f"friction drop at t = {scene.release.at:g} s (step {pl.drop_step}): "
                            "data/properties-drop.in replaces the friction tables." if pl.drop_step >= 0
                            else "none.")))
    a(f"#  8. Exit checks, after every chunk of the run (at most {pl.sample} steps; fewer while a grain is fast")
    a("#     enough to cross the box's margin in a chunk, one step while a grain moves more than")
    a(f"#     {exits.FAST_STEP:g} rmin per step): each grain's path since the last check is tested against every")
    a(f"#     fixed wall segment ({exits.CROSSINGS}) when a grain is that fast, those that crossed are written to")
    a("#     post/crossed.<step>.txt and the run stops (tunnelling); grains outside domain.bounds are")
    a("#     written to post/exit.<step>.txt (id, where they are, where the last check saw them: runout")
    a("#     tests that path too) and removed; a grain lost at the box's edge stops the run (it moved")
    a("#     more than the margin between two checks; post/fast.txt, the fast grains at the last check,")
    a("#     tells runout whether its path went through a wall).")
    a(f"#  9. Run: dt = {pl.dt:.6g} s = {scene.run.dt_fraction:g} x dt_crit ({pl.dt_crit:.6g} s); up to "
      f"{pl.total} steps (run.duration = {scene.run.duration:g} s)" +
      (f", stopping at rest: {pl.rest.words()} since release,"
       f" checked every {pl.sample} steps and at the frames." if pl.rest.on else "."))
    a(f"#     A restart file post/restart.<step> every {lammps_family.restart_every(pl)} steps, the run loop's "
      "values beside it in the log")
    a("#     ('runout: restart at step'); the -var values before block 1 resume the run from one.")
    a("")
    deck_lines += lammps_family.variable_lines(variables(scene, pl, geometry), table_number)
    a("")
    deck_lines += lammps_family.resume_variable_lines(1 if pl.drop_step < 0 else 0)
    a("")
    a("# ---- 1. domain")
    a("atom_style       sphere")
    a("atom_modify      map array")
    a(f"dimension        {pl.dim}")
    a("boundary         f f " + ("f" if pl.dim == 3 else "p"))
    a("newton           off")
    a("units            si")
    a("communicate      single vel yes")
    if pl.dim == 3:
        a("processors       * * 1")
    a("")
    a("# ---- 2. particles")
    a('if "${restartstep} < 0" then "read_data data/particles.data" else "read_restart post/restart.${restartstep}"')
    a(f"neighbor         {num(pl.skin)} bin")
    a("neigh_modify     delay 0")
    if pl.nb:
        a(f"group            base type {pl.types.base_type}")
        a("group            grains subtract all base")
        a(f"neigh_modify     exclude type {pl.types.base_type} {pl.types.base_type}")
    a("")
    a("# ---- 3. contact law (per-type-pair tables)")
    a("include          data/properties.in")
    a(f"pair_style       gran {model} {settings}")
    a("pair_coeff       * *")
    a("")
    a("# ---- 4. walls")
    for o in owners:
        # curvature_tolerant: a long straight segment is two needle-thin triangles, which LIGGGHTS' mesh
        # quality check refuses; the check only warns then, the contact handling is unchanged
        a(f"fix              mesh_{pl.ids[o]} all mesh/surface file meshes/{pl.ids[o]}.stl "
          f"type {pl.types.wall_type[o]} curvature_tolerant yes")
    if fixed:
        a(f"fix              walls {pl.grains} wall/gran {model} mesh n_meshes {len(fixed)} meshes "
          + " ".join(f"mesh_{pl.ids[o]}" for o in fixed) + f" {settings}")
    if gate:
        a(f"fix              gatewall {pl.grains} wall/gran {model} mesh n_meshes 1 meshes mesh_{pl.ids[gate]} {settings}")
    a("")
    a("# ---- 5. motion")
    a(f"fix              integrate {pl.grains} nve/sphere")
    if g > 0:
        a(f"fix              gravity {pl.grains} gravity {num(g)} vector {num(gx / g)} {num(gy / g)} 0.0")
    if pl.dim == 3:
        a("fix              inplane all setforce NULL NULL 0.0")
    else:
        a("fix              inplane all enforce2d")
    a("")
    a("# ---- 6. output")
    a(f"compute          ket {pl.grains} ke")
    a(f"compute          erot {pl.grains} erotate/sphere")
    if pl.dim == 2:
        a(f"# erotate/sphere assumes 0.4 m r^2; the 2D integrator uses 0.5 m r^2 (hence {factor:g} x)")
    a(f"variable         kin equal {kin}")
    a("variable         natoms equal " + ("count(grains)" if pl.nb else "atoms"))
    a("variable         now equal step")
    a("variable         v2 atom vx*vx+vy*vy")
    a(f"compute          v2max {pl.grains} reduce max v_v2")
    a("thermo_style     custom step atoms c_ket c_erot c_v2max")
    a(f"thermo           {pl.sample}")
    a("thermo_modify    lost ignore norm no flush yes")
    a(f"dump             frames {pl.grains} custom {pl.out_every} post/frame.*.txt id type radius x y vx vy omegaz")
    a("dump_modify      frames sort id")
    a("# the same frames for ParaView (open the frame_..vtu series; runout reads the text ones above)")
    a(f"dump             vtk {pl.grains} custom/vtk {pl.out_every} post/frame_*.vtu id type radius x y z vx vy vz omegaz")
    a("dump_modify      vtk binary yes sort id")
    a("")
    a("# ---- 7. release")
    if gate:
        a("unfix            gatewall")
        a(f"unfix            mesh_{pl.ids[gate]}")
    a("")
    deck_lines.extend(exits.deck_lines(scene, pl))
    deck_lines.extend(run_block(scene, pl))
    return "\n".join(deck_lines) + "\n"


def run_block(scene, pl: Plan) -> list[str]:
    """Block 9: the run in chunks, each followed by the exit checks and, at the regular steps, the rest check."""
    stop = scene.run.stop_when_kinetic_below
    drop = pl.drop_step
    fast2 = (exits.FAST_STEP * pl.rmin / pl.dt) ** 2
    dump = "id x y vx vy f_lastx f_lasty modify sort id format \"%d %.17g %.17g %.17g %.17g %.17g %.17g\""
    deck_lines = ["# ---- 9. run",
         f"timestep         {num(pl.dt)}"]
    a = deck_lines.append
    a(f"variable         total equal {pl.total}")
    a(f"variable         sample equal {pl.sample}")
    a(f"variable         every equal {pl.out_every}")
    a(f"variable         drop equal {drop}")
    a("variable         dropped equal ${r_dropped}")
    a(f"variable         event equal {drop if drop >= 0 else pl.total}   # a chunk never runs past it")
    if drop >= 0:   # a run resumed after the drop: the tables after it (an `if` may not include a file)
        a('if "${dropped} == 0" then "jump SELF tables_now"')
        a("variable         event equal ${total}")
        a("include          data/properties-drop.in")
        a("label            tables_now")
    a(f"variable         restafter equal {pl.rest.after_step}")
    a(f"variable         stop equal {stop!r}")
    a("variable         peak equal ${r_peak}")
    a("variable         thresh equal v_stop*v_peak")
    if stop > 0:
        rest = pl.rest
        a("# at rest (runout's rule): kinetic energy below v_stop x its peak and no grain faster than")
        a(f"# {rest.speed:.6g} m/s at every check for {rest.window_steps} steps ({rest.window:.6g} s)")
        a(f"variable         vrest2 equal {num(rest.speed ** 2) if math.isfinite(rest.speed) else '1e300'}")
        a(f"variable         window equal {rest.window_steps}")
        a("variable         quiet0 equal ${r_quiet0}   # step of the first check of the present quiet run (-1: none)")
        a("variable         quietfor equal v_now-v_quiet0")
        a("variable         vmax2 equal c_v2max")
    else:
        a("variable         quiet0 equal -1")
    a("variable         wasfast equal ${r_wasfast}")
    every = lammps_family.restart_every(pl)
    a(f"# a restart file every {every} steps (a check's step), post/restart.<step>, and the run loop's values")
    a("# beside it in the log (`runout: restart at step`): runout run --resume goes on from the last one")
    a(f"restart          {every} post/restart.*")
    a(f"variable         ckhere equal (v_now%{every})==0")
    a("variable         pre string no")
    a("variable         nexts equal (floor(v_now/v_sample)+1)*v_sample")
    a("variable         nextf equal (floor(v_now/v_every)+1)*v_every")
    a("# the chunk's last step: the first of now + len, the next sample step, the next frame, the event")
    a("variable         upto1 equal v_now+v_len")
    a("variable         upto2 equal v_upto1*(v_upto1<v_nexts)+v_nexts*(v_upto1>=v_nexts)")
    a("variable         upto3 equal v_upto2*(v_upto2<v_nextf)+v_nextf*(v_upto2>=v_nextf)")
    a("variable         target equal v_upto3*(v_upto3<v_event)+v_event*(v_upto3>=v_event)")
    a("variable         regular equal ((v_now%v_sample)==0)||((v_now%v_every)==0)||(v_now==v_drop)")
    a("run              0 post no")
    a('if "${restartstep} >= 0" then "jump SELF resume_exits"')
    a("label            resume_exits_done")
    a("set              group all property/atom lastx v_xnow")
    a("set              group all property/atom lasty v_ynow")
    a("variable         kept equal ${natoms}")
    a("variable         back string started")
    a("if \"${fast} > 0\" then \"jump SELF fastest\"")
    a("label            started")
    a("variable         back string fastest_done")
    a("label            chunk")
    a("if \"${dropped} == 0 && ${now} >= ${drop}\" then \"jump SELF drop\"")
    a("label            chunk_run")
    a("run              ${target} upto pre ${pre} post no")
    a("variable         pre string no")
    a("# exit checks")
    a("if \"${natoms} < ${kept}\" then \"jump SELF lost\"")
    a("if \"${fast} > 0 || ${wasfast} > 0\" then \"jump SELF paths\"")
    a("label            paths_done")
    a("variable         wasfast equal ${fast}")
    a("group            gone region outside")
    a("variable         ngone equal count(gone)")
    a("if \"${ngone} > 0\" then \"jump SELF exits\"")
    a("label            exits_done")
    a("group            gone delete")
    a("set              group all property/atom lastx v_xnow")
    a("set              group all property/atom lasty v_ynow")
    a("variable         kept equal ${natoms}")
    if stop > 0:
        a("if \"${regular} > 0 && ${now} > ${restafter}\" then \"jump SELF rest\"")
    else:
        a("if \"${regular} > 0 && ${now} > ${restafter} && ${natoms} == 0\" then \"jump SELF rest\"")
    a("label            next")
    a(lammps_family.restart_marker_line())
    a("if \"${now} >= ${total}\" then \"jump SELF done\"")
    a("jump             SELF chunk")
    a("")
    a("label            rest")
    a("if \"${kin} > ${peak}\" then \"variable peak equal ${kin}\"")
    a("if \"${natoms} == 0\" then \"print 'runout: every particle left the domain'\" \"jump SELF done\"")
    if stop > 0:
        a("if \"${kin} < ${thresh} && ${vmax2} < ${vrest2}\" then \"jump SELF quiet\"")
        a("variable         quiet0 equal -1")
    a("jump             SELF next")
    if stop > 0:
        a("label            quiet")
        a("if \"${quiet0} < 0\" then \"variable quiet0 equal ${now}\"")
        a("if \"${quietfor} >= ${window}\" then \"print 'runout: at rest at step ${now}'\" \"jump SELF done\"")
        a("jump             SELF next")
    a("")
    a("label            drop")
    a("print            \"runout: friction drop at step ${now}\"")
    a("include          data/properties-drop.in")
    a("run              0 post no")
    a("variable         dropped equal 1")
    a("variable         event equal ${total}")
    a("jump             SELF chunk_run")
    a("")
    a("label            paths")
    a("if \"${fast} > 0\" then \"jump SELF fastest\"")
    a("label            fastest_done")
    a("group            crossed variable through")
    a("variable         ncrossed equal count(crossed)")
    a("if \"${ncrossed} > 0\" then \"jump SELF tunnelled\"")
    a("group            crossed delete")
    a("jump             SELF paths_done")
    a("")
    a("label            fastest")
    a(f"write_dump       {pl.grains} custom post/fast.txt {dump.replace(' format', f' thresh v_v2 > {num(fast2)} format')}")
    a("jump             SELF ${back}")
    a("")
    a("label            tunnelled")
    a(f"write_dump       crossed custom post/crossed.*.txt {dump}")
    a("print            \"runout: tunnelling: ${ncrossed} grains crossed a wall by step ${now}\"")
    a("jump             SELF done")
    a("")
    a("label            exits")
    a(f"write_dump       gone custom post/exit.*.txt {dump}")
    a("delete_atoms     group gone compress no")
    a("variable         pre string yes")
    a("jump             SELF exits_done")
    a("")
    a("label            resume_exits")
    a("# the restart was written before its step's exit check removed the grains outside (their records")
    a("# are that check's post/exit.<step>.txt): removed again, not recorded twice")
    a("group            gone region outside")
    a("delete_atoms     group gone compress no")
    a("group            gone delete")
    a("variable         pre string yes")
    a("jump             SELF resume_exits_done")
    a("")
    a("label            lost")
    a("print            \"runout: lost $(v_kept-v_natoms) grains at the box edge by step ${now}\"")
    a("")
    a("label            done")
    a(f"write_dump       {pl.grains} custom post/final.txt id type radius x y vx vy omegaz modify sort id")
    a("print            \"runout: finished at step ${now}\"")
    return deck_lines


def readme_text(stem) -> str:
    return (f"LIGGGHTS case of a runout scene (its name and wall names: {NAMES_FILE}). Run it here with:\n"
            f"    liggghts -in {stem}        (MPI: mpirun -np 4 liggghts -in {stem}); dumps go to post/\n"
            f"{SCENE_COPY} is the scene it was written from: `runout run {SCENE_COPY}` runs it again in any engine;\n"
            "after a run by hand, `runout import THIS_FOLDER -o RUN_FOLDER` reads it back for `runout compare`.\n"
            "The Coulomb coefficients are deck variables: -var friction VALUE, -var wall_friction_<wall id> VALUE\n"
            "(the deck's opening block lists them); every other value is derived into its tables.\n"
            + lammps_family.resume_readme("liggghts", stem))


def names_json(scene, pl: Plan) -> str:
    """The human names behind the deck's derived ids (never written into the deck itself)."""
    doc = {"scene": scene.name, "walls": {v: k for k, v in pl.ids.items()}}
    if pl.nb:       # the atoms after the grains (thermo's `atoms` counts them): the rough base's
        doc["base_grains"] = int(pl.nb)
    return json.dumps(doc, indent=1, ensure_ascii=True) + "\n"


def write_case(scene, particles, case_dir, seed) -> "Path":
    """Write the case folder; return the path of its input script."""
    check_rolling(scene)
    case = Path(case_dir)
    geometry = build_geometry(scene)
    pl = plan(scene, particles)
    stem = DECK
    atomic_write_text(case / "data" / "particles.data", data_text(scene, particles, pl, seed))
    atomic_write_text(case / "data" / "properties.in", properties_text(
        scene, pl, geometry, header="# per-atom-type-pair contact properties (types: see the input's header); the "
                                    "friction table reads the input's override variables", variables=True))
    if pl.drop_step >= 0:
        rel = scene.release
        atomic_write_text(case / "data" / "properties-drop.in", properties_text(
            scene, pl, geometry, friction=rel.friction, wall_friction=rel.wall_friction,
            header=f"# friction after the drop at t = {rel.at:g} s: the same fix IDs, so they replace the tables",
            variables=True))
    for o in geometry.owners:
        write_stl(case / "meshes" / f"{pl.ids[o]}.stl", geometry, geometry.segments_of(o), pl.z_half)
    # LIGGGHTS writes its dumps into post/ but makes no folder: a file keeps it in a copy or a clone
    atomic_write_text(case / "post" / "README", "LIGGGHTS writes its dumps here: frame.<step>.txt (LAMMPS dump text, "
                      "what runout reads), frame_<step>.vtu (the same frames for ParaView: open the series), "
                      "frame_boundingBox_<step>.vtr (the box), final.txt.\n")
    atomic_write_text(case / exits.CROSSINGS, exits.crossings_text(scene, geometry))
    atomic_write_text(case / NAMES_FILE, names_json(scene, pl))
    atomic_write_text(case / "README", readme_text(stem))
    path = case / stem
    atomic_write_text(path, input_text(scene, pl, geometry, seed))
    return path
