"""The LAMMPS case folder of a scene: ``in.runout``, ``data/particles.data``, ``names.json``, ``README``, ``post/``.

Everything here is a pure function of (scene, particles, seed): the same scene gives the same bytes.
The numbers are the toolkit's own (:mod:`toolkit.physics`); this module only translates them into
LAMMPS 20220106 (``pair granular``, ``fix wall/gran``, ``fix wall/gran/region``).

Safety. No string from the scene is written into the deck, not even into a comment: LAMMPS joins a line
ending in ``&`` before it strips comments, and this build has ``python`` and ``shell`` commands. Every
name in the deck is a derived id of ``[A-Za-z0-9_]`` (:func:`toolkit.engines.codegen.deck_ids`: an index
plus the name's letters), checked unique; the human names go to ``names.json`` beside the deck.

Normal dashpot. ``damping tsuji`` is the one damping of ``pair granular`` that scales per contact as
``sqrt(m_eff*kn)``: for a Hooke contact ``Fn = kn*delta - alpha(c)*sqrt(m_eff*kn)*vn`` with
``alpha(c) = 1.2728 - 4.2783c + 11.087c^2 - 22.348c^3 + 27.467c^4 - 18.022c^5 + 4.8218c^6`` of the
coefficient ``c`` given in ``pair_coeff`` (``pair_granular.cpp``, ``fix_wall_gran.cpp``; Tsuji's fit of
the restitution of a *Hertz* contact, so for Hooke ``c`` is not the restitution). The scene's dashpot is
``2*zeta*sqrt(m_eff*kn)``, so ``c`` is the root of ``alpha(c) = 2*zeta`` (:func:`tsuji_coefficient`).
``alpha`` falls monotonically from +inf at c = -inf through 1.2728 at c = 0 to 0 just above c = 1, and
LAMMPS evaluates it for any ``c`` (no range check): a damping ratio above 0.6364 (an exact clipped
restitution below 0.234, a textbook one below 0.075) takes a negative ``c``. ``limit_damping`` is the
reference's no_tension clip. Being per contact, it is exact for every mass: one atom type.

Mass and inertia. ``read_data`` of ``atom_style sphere`` gives every atom the mass ``4/3 pi r^3 rho``
whatever the dimension, so each atom's density in the data file is chosen to give the scene's mass
exactly (a sphere's, or a disk's ``pi r^2 t rho``). The case runs in ``dimension 2``; ``fix nve/sphere``
uses ``I = 0.4 m r^2`` (spheres), ``fix nve/sphere disc`` ``0.5 m r^2`` (disks).

Walls (:func:`toolkit.engines.lammps.walls.wall_pieces`). LAMMPS 20220106 has no segment walls. Each segment is its own region,
``side out``: a flat ``block`` (horizontal or vertical segments: exactly the segment) or a ``prism`` (tilted: a
parallelogram whose short sides are horizontal, ``2*SLAB*rmin`` thick across and centred on the
segment), so that its nearest point to a grain is the segment's (to within SLAB*rmin: faces and rounded
ends, two-sided, as the reference; an offset would shift the step in which a contact starts) -- each
with its own ``fix wall/gran/region`` (a union of regions costs every grain every sub-region twice per
step). A horizontal or vertical segment that crosses the whole reach of the grains (the domain plus a
margin) becomes the cheaper one-sided ``fix wall/gran ... yplane``/``xplane``. Segments no grain can
reach are left out. At a convex joint a grain over the vertex gets a contact from each segment
(:func:`~toolkit.engines.lammps.walls.joint_differences` declares it).

Near groups (:func:`~toolkit.engines.lammps.walls.near_groups`). A region fix costs every grain of its group a region test each
step, about as much as the rest of the step; a grain outside the group costs a bit test. So each acts on
the grains near its segments, a group refreshed at every check (every ``sample`` steps) with a margin
from the fastest grain then (:func:`~toolkit.engines.lammps.walls.move_limit`), and ``fix halt`` stops
the run, as unstable, should a grain go farther than that between refreshes. Bit-identical to testing
every grain.

Exits (:func:`~toolkit.engines.lammps.walls.exit_strips`). The strip behind each face (the side no grain
started on) is counted with ``count(all,region)`` at every check: a grain found there crossed the wall (tunnelling), even if it
leaves the domain before the next frame.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from ... import __version__, physics
from ...fileio import atomic_write_text
from ...geometry import build as build_geometry
from ...geometry import roughness
from ..base import integrates_every_grain
from ...geometry.roughness import Base
from .. import lammps_family
from ..codegen import NAMES_FILE, SCENE_COPY, deck_ids
from ..codegen import deck_number as num
from .walls import SLAB, SPEED_FACTOR, exit_strips, joint_differences, move_limit, near_groups, wall_pieces

# Tsuji's polynomial, as pair granular evaluates it (coefficients of c^0 .. c^6)
TSUJI = (1.2728, -4.2783, 11.087, -22.348, 27.467, -18.022, 4.8218)
TSUJI_C_MAX = 1.0013              # alpha decreases monotonically up to here (alpha(1) = 3e-4 > 0)
ROLL_STIFFNESS = 1.0              # k_roll of `rolling sds`, in units of kt (see rolling_parameters)


def tsuji_alpha(c: float) -> float:
    return sum(a * c**k for k, a in enumerate(TSUJI))


def tsuji_coefficient(zeta: float) -> float:
    """The pair_coeff coefficient c with alpha(c) = 2*zeta (bisection to the last bit; negative above
    zeta = 0.6364, where alpha(c) keeps growing as c falls)."""
    target = 2.0 * zeta
    if not (math.isfinite(zeta) and zeta >= 0.0):
        raise ValueError(f"damping ratio {zeta!r} is not a finite number >= 0")
    lo, hi = 0.0, TSUJI_C_MAX          # alpha(lo) >= target >= alpha(hi)
    while tsuji_alpha(lo) < target:
        lo = 2.0 * lo - 1.0
    for _ in range(400):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if tsuji_alpha(mid) > target:
            lo = mid
        else:
            hi = mid
    return lo if abs(tsuji_alpha(lo) - target) <= abs(tsuji_alpha(hi) - target) else hi


DECK = "in.runout"    # the deck's name: no scene string names a file either


# ---------------------------------------------------------------------------------------------
# the plan


@dataclass
class Plan(lammps_family.BaseAtoms):
    """The numbers the deck is made of (also what the runner needs to read it back)."""
    dt: float
    dt_crit: float
    total: int          # steps in run.duration
    out_every: int      # steps between dumps
    sample: int         # steps between energy, rest and exit checks (thermo lines)
    drop_step: int      # step of the friction drop, -1 if none
    n: int
    rmin: float
    rmax: float
    skin: float
    z_box: float        # m, half-width of the periodic z box
    tsuji: float | None  # pair_coeff coefficient of damping tsuji (None: no dashpot)
    roll: tuple         # (k_roll N/m, gamma_roll kg/s, mu_r) of rolling sds, or ()
    wall_roll: tuple    # the same for the wall fixes
    pieces: list
    dropped: list
    strips: list
    owner_ids: list     # deck id of each geometry owner
    rot_factor: float   # true rotational energy / compute erotate/sphere's (which assumes 0.4 m r^2)
    near: list          # Near groups of the region walls
    margin: float       # m, the first near-box margin: rmax plus the most a grain may move before the
                        # first refresh (the deck recomputes both at every refresh, see move_limit)
    move_limit: float   # m, the first of the most a grain may move between two refreshes (fix halt)
    g: float            # m/s^2, gravity's magnitude
    rest: physics.RestRule  # the at-rest rule
    base: Base = field(default_factory=Base)  # the rough base's fixed grains (len 0: none)


def rolling_parameters(scene, particles, wall: bool = False) -> tuple:
    """``rolling sds`` k_roll (N/m), gamma_roll (N s/m), mu_r; LAMMPS' rolling torque is r_eff x the
    force -k_roll*x - gamma_roll*v of a rolling displacement x = r_eff*theta (pair_granular.cpp), so the
    torque spring is k_roll*r_eff^2 and the cap mu_r*r_eff*|Fn|.

    ``rolling_model = "epsd"``: that is the scene's law: k_roll = rolling_stiffness * kt gives k_r =
    rolling_stiffness*kt*r_eff^2 for every contact, and the dashpot rolling_damping*2*sqrt(I_r k_r) is
    gamma_roll*r_eff^2 for a pair of median grains (``wall``: for a median grain on a wall, r_eff = r and
    I_r = I + m r^2; the wall fixes take their own coefficients), 0 without one. ``"constant"``: sds stands in for the
    constant torque (differences): the slider is its cap, the spring ROLL_STIFFNESS * kt, and the
    dashpot damps the rolling oscillation of the median grain on a wall critically."""
    mat = scene.material
    if mat.rolling_friction <= 0:
        return ()
    if physics.epsd(mat):
        kr = mat.rolling_stiffness * mat.kt
        if mat.rolling_damping <= 0:
            return kr, 0.0, mat.rolling_friction
        r = float(np.median(np.asarray(particles.r, float)))
        m = float(physics.mass(scene, r))
        reff = r if wall else 0.5 * r
        ir = (1.0 if wall else 0.5) * float(physics.rocking_inertia(scene, r, m))  # [sum 1/(I + m r^2)]^-1
        cr = physics.rolling_dashpot(mat, kr * reff * reff, ir)
        return kr, cr / (reff * reff), mat.rolling_friction
    kr = ROLL_STIFFNESS * (mat.kt if mat.kt > 0 else mat.kn)
    m = float(np.median(physics.mass(scene, np.asarray(particles.r, float))))
    gamma = 2.0 * math.sqrt(kr * physics.inertia_factor(scene) * m)
    return kr, gamma, mat.rolling_friction


def plan(scene, particles) -> Plan:
    geometry = build_geometry(scene)
    r = np.asarray(particles.r, float)
    rmin, rmax = float(r.min()), float(r.max())
    sch = physics.schedule(scene, rmin)
    skin = physics.neighbour_skin(rmin, rmax)
    pieces, dropped = wall_pieces(scene, geometry, particles, rmax, skin, rmin)
    z = physics.damping_ratio(scene.material)
    g = math.hypot(*scene.gravity)
    move = move_limit(float(np.max(np.hypot(particles.vx, particles.vy))) if len(r) else 0.0, g,
                      sch.sample * sch.dt, skin)
    margin = rmax + move
    return Plan(dt=sch.dt, dt_crit=sch.dt_crit, total=sch.total, out_every=sch.out_every,
                sample=sch.sample, drop_step=sch.drop_step, n=len(r), rmin=rmin, rmax=rmax, skin=skin,
                z_box=4.0 * rmax, tsuji=tsuji_coefficient(z) if z > 0 else None,
                roll=rolling_parameters(scene, particles), wall_roll=rolling_parameters(scene, particles, True),
                pieces=pieces, dropped=dropped,
                strips=exit_strips(scene, geometry, particles, pieces, rmax),
                owner_ids=list(deck_ids(geometry.owners).values()),
                rot_factor=physics.erotate_sphere_factor(scene),
                near=near_groups(geometry, pieces, margin,
                                 geometry.owners.index(scene.release.wall) if scene.release.kind == "gate" else -1),
                margin=margin, move_limit=move, g=g, rest=physics.rest_rule(scene, rmin, rmax, sch),
                base=roughness.inside_domain(scene, geometry.base))


# ---------------------------------------------------------------------------------------------
# what the case cannot represent exactly


def differences(scene, particles=None) -> list[str]:
    """What LAMMPS does differently from the reference DEM for this scene (and these grains)."""
    mat = scene.material
    out = integrates_every_grain(scene)
    if mat.local:
        out.append(f"local (Cundall) damping (alpha = {mat.local_damping:g}) has no LAMMPS 20220106 equivalent: "
                   "this case runs without it" + ("" if mat.viscous else ", and with no damping at all"))
    if lammps_family.cap_excess(scene) > 0.0:
        out.append(f"no_tension = false: LAMMPS' linear_history caps the tangential force at mu*|Fn| "
                   f"(pair_granular.cpp: Fscrit = mu*fabs(Fntot)), also while the dashpot pulls (Fn < 0); the "
                   f"reference caps it at mu*max(Fn, 0). An impact's friction impulse differs by up to mu x the "
                   f"pull's impulse: {100 * lammps_family.cap_excess(scene):.2g} % of the largest friction impulse at this "
                   f"restitution (more when sliding, possibly less when sticking)")
    if physics.epsd(mat) and mat.rolling_damping > 0:
        out.append("rolling dashpot (rolling_damping > 0): rolling sds' gamma_roll is one number for every "
                   "contact pair type (grains; walls have their own), set so that a pair of median grains (a median "
                   "grain on a wall) gets rolling_damping x critical; the reference's "
                   "2*sqrt(I_r k_r) follows each pair's masses and radii. LAMMPS also caps spring and dashpot "
                   "together at mu_r*r_eff*|Fn| (the reference caps the spring and drops the dashpot at the cap)")
    elif mat.rolling_friction > 0 and not physics.epsd(mat):
        out.append("rolling resistance: LAMMPS has only `rolling sds` (spring-dashpot-slider): its slider is the "
                   "reference's torque cap mu_r*r_eff*|Fn|, but below the cap a spring (k_roll = "
                   f"{ROLL_STIFFNESS:g} kt) and dashpot act instead of the clipped constant torque, so a grain "
                   "first rolls elastically by mu_r*|Fn|/k_roll and, at rest, rocks back by as much; measured: a "
                   "grain rolling on a bed stops within 2e-4 of the reference's distance, but a dense column "
                   "collapse (mu_r = 0.1, 3 packings) deposits 10 % shorter (0.142 against 0.158 m; k_roll x 10 or "
                   "no rolling dashpot change that by under 3 %; without rolling resistance +5 %, within the "
                   "seed spread)")
    if mat.rolling_friction > 0:
        out.append("rolling spring handover: LAMMPS 20220106 stores a contact's rolling sds spring with one grain "
                   "of the pair and, when the other grain takes the contact over, negates it (FixNeighHistory's "
                   "default, right for the tangential spring, wrong for the rolling one, which is the same seen "
                   "from either grain). The case turns LAMMPS' periodic atom sort off, which did it all over the "
                   "packing; it still happens to the contacts of a grain that takes over the index of one leaving "
                   "the domain and, under MPI, to a contact whose grains change or straddle ranks: its rolling "
                   "torque (at most mu_r*r_eff*|Fn|) reverses, and across ranks the two grains' torques no "
                   "longer cancel. Measured on a 300-grain column collapse (mu_r = 0.1), 12 round-off "
                   "realisations each: front_q90 0.0696 +- 0.0024 m serial with the sort, 0.0704 +- 0.0030 m "
                   "without, 0.0698 +- 0.0019 m at -np 2: within the spread; the column-collapse template's 90 % "
                   "mass front (3 packings) is 0.122 m with the sort and without"
                   + (" (measured with rolling_model = \"constant\"; with \"epsd\", where the spring holds grains "
                      "at rest, the friction-drop template with 10 packings: front_q90 1.012 +- 0.028 m at -np 2, "
                      "1.015 +- 0.026 m serial, 1.017 +- 0.026 m in the reference, all equivalent)"
                      if physics.epsd(mat) else ""))
    out.append("tangential sliding velocity: LAMMPS takes the contact point's spin velocity at the full radius "
               "(r*omega), the reference at the mid-overlap arm (r - delta/2)*omega; both use r - delta/2 for "
               "the moment (a relative difference of delta/(2r) in the spin part of the slip)")
    if scene.release.kind == "friction_drop" and scene.release.wall_friction is not None:
        out.append("friction drop: LAMMPS wall fixes cannot change their friction, so at the drop they are "
                   "replaced and the grain-wall tangential springs restart from zero (grain-grain ones are kept)")
    base = build_geometry(scene).base
    if len(base):
        left = roughness.left_out_words(scene, base, "LAMMPS reads no atom outside its box")
        if left:
            out.append(left)
        if physics.epsd(mat) and mat.rolling_damping > 0:
            out.append("rough base: the rolling dashpot of a grain on a base grain is that of a pair of median "
                       "grains (pair_coeff 1 2 takes one gamma_roll); the reference's follows the grain's own "
                       "inertia against the fixed grain")
    if particles is not None:
        geometry = build_geometry(scene)
        r = np.asarray(particles.r, float)
        rmin, rmax = float(r.min()), float(r.max())
        pieces, dropped = wall_pieces(scene, geometry, particles, rmax, physics.neighbour_skin(rmin, rmax), rmin)
        out += joint_differences(geometry, pieces)
        if any(p.style == "prism" for p in pieces):
            out.append(f"walls: a tilted segment is a prism region {2 * SLAB * rmin:.3g} m thick centred on it, so "
                       f"its faces are {SLAB * rmin:.3g} m off the segment's line")
        if dropped:
            out.append(f"walls: {len(dropped)} segments no grain can reach (outside the domain) are left out")
    out.append("particles leaving domain.bounds are removed by LAMMPS at its next neighbour build (the reference: "
               "the same step)" + ("; where grains left through a wall is checked every energy sample, not every "
                                   "step" if scene.slope or scene.walls else ""))
    return out


# ---------------------------------------------------------------------------------------------
# the files


class _Types:
    """Every grain is atom type 1 (the tsuji dashpot is per contact, exact for every mass); a rough base's
    fixed grains, after them, type 2."""

    def __init__(self, n_particles, n_base=0):
        self.n = 2 if n_base else 1
        self.ptype = np.concatenate([np.ones(n_particles, dtype=int), np.full(n_base, 2, dtype=int)])


def data_text(scene, particles, pl: Plan, seed: int) -> str:
    """read_data file (atom_style sphere): id type diameter density x y z; velocities and spins. A rough
    base's fixed grains follow the grains (ids n+1 .., type 2, at rest; their mass is never used: fix
    freeze makes pair granular treat them as of infinite mass)."""
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    r = np.asarray(particles.r, float)
    rho = lammps_family.density_for_mass(scene, r, "sphere")   # read_data's mass is 4/3 pi r^3 rho in 2D too
    title = (f"LAMMPS data: {pl.n} particles (packing seed {int(seed)})"
             + (f" and {pl.nb} fixed grains of a rough base" if pl.nb else "") + f", runout {__version__}; "
             "Atoms: id type diameter density x y z; Velocities: id vx vy vz wx wy wz")
    atoms = particles
    if pl.nb:
        atoms = lammps_family.with_base(particles, pl.base)
        rho = np.concatenate([rho, lammps_family.density_for_mass(scene, pl.base.r, "sphere")])
    return lammps_family.data_text(title, atoms, _Types(pl.n, pl.nb), rho,
                                   ((xmin, xmax), (ymin, ymax), (-pl.z_box, pl.z_box)))


def model_words(scene, pl: Plan, friction: float | str, wall: bool = False) -> str:
    """The granular model (pair_coeff / ``wall`` fix arguments) with Coulomb coefficient ``friction``
    (a number, or the reference ``${NAME}`` of one of the deck's override variables)."""
    mat = scene.material
    if pl.tsuji is not None:
        normal = f"hooke {num(mat.kn)} {num(pl.tsuji)} damping tsuji"
    else:
        normal = f"hooke {num(mat.kn)} 0.0 damping velocity"
    mu = friction if isinstance(friction, str) else num(friction)
    words = f"{normal} tangential linear_history {num(mat.kt)} 0.0 {mu}"
    if pl.roll:
        kr, gr, mur = pl.wall_roll if wall else pl.roll
        words += f" rolling sds {num(kr)} {num(gr)} {num(mur)}"
    if mat.no_tension:
        words += " limit_damping"
    return words


def near_group_line(pl: Plan, deck: str, again: bool = False) -> str:
    """The command that fills a near group: the grains in its region (beside a rough base, its fixed grains
    left out through an atom-style variable: they touch no wall)."""
    if not pl.nb:
        return f"group            {deck} region {deck}"
    return (f"group            {deck} variable in_{deck}" if again else
            f"variable         in_{deck} atom grmask(grains,{deck})\ngroup            {deck} variable in_{deck}")


def variables(scene, geometry) -> list[tuple[str, float]]:
    """The deck's override variables (:func:`toolkit.engines.lammps_family.override_variables`)."""
    return lammps_family.override_variables(scene, geometry, list(deck_ids(geometry.owners).values()))


def input_text(scene, pl: Plan, seed: int) -> str:
    mat = scene.material
    stem = DECK
    rel = scene.release
    gate = rel.wall if rel.kind == "gate" else None
    geometry = build_geometry(scene)
    gate_owner = geometry.owners.index(gate) if gate else -1
    gx, gy = scene.gravity
    g = math.hypot(gx, gy)
    stop = scene.run.stop_when_kinetic_below
    deck_lines: list[str] = []
    a = deck_lines.append
    a(f"# LAMMPS (20220106, GRANULAR) case written by runout {__version__} (packing seed {int(seed)}),")
    a(f"# from scene sha256 {scene.sha256} (the scene: {SCENE_COPY}).")
    a(f"# The scene's own names (its title, curve and wall ids) are in {NAMES_FILE}: deck ids are derived")
    a("# from them and hold only letters, digits and underscores. Run it from this folder:")
    a(f"#     lmp -in {stem}            (or: mpirun -np 4 lmp -in {stem})")
    a("#")
    a("# Blocks, in order:")
    a("#  1. Domain: SI units, dimension 2 (periodic z), the box is the scene's domain.bounds: a grain")
    a("#     that leaves it is removed at the next neighbour build and counted as lost.")
    a("#  2. Particles: data/particles.data is the settled packing every engine starts from; each")
    mass_law = "disk mass pi r^2 t rho" if scene.shape == "disk" else "sphere mass 4/3 pi r^3 rho"
    a(f"#     atom's density gives the scene's {mass_law}.")
    a("#  3. Contact law: pair granular, Hooke kn; damping tsuji with the coefficient whose alpha is")
    a(f"#     2 zeta = {2 * physics.damping_ratio(mat):.6g}: the dashpot 2 zeta sqrt(m_eff kn) of every contact")
    a(f"#     ({physics.restitution_words(mat)}); tangential linear_history kt with no damping and")
    a("#     the Coulomb cap mu*|Fn|;" + (" limit_damping: Fn >= 0." if mat.no_tension else " Fn may pull."))
    if pl.roll:
        a(f"#     rolling sds: spring {pl.roll[0]:.6g} N/m, dashpot {pl.roll[1]:.6g} kg/s (walls "
          f"{pl.wall_roll[1]:.6g} kg/s), cap mu_r = {pl.roll[2]:g}.")
    a("#  4. Walls: one region per wall segment (a flat block, or a prism 2e-9 r_min thick, side out) and")
    a("#     one wall/gran/region fix each, or a one-sided wall/gran plane where a segment crosses the whole")
    a("#     domain. Each region fix acts on a near group (the grains within reach of its segments,")
    a("#     refreshed every check); a grain outside costs it a bit test instead of a region test.")
    a("#  5. Motion: velocity Verlet (nve/sphere" + (" disc: I = 0.5 m r^2" if scene.shape == "disk" else
                                                    ": I = 0.4 m r^2") + "), gravity, enforce2d.")
    a(f"#  6. Output: post/frame.<step>.lammpstrj every {pl.out_every} steps; thermo (step, atoms, kinetic and")
    a(f"#     rotational energy, the fastest grain's speed) every {pl.sample} steps, where the rest and exit")
    a("#     checks are made.")
    a("#  7. Release: " + ("the gate's wall fixes are removed at t = 0." if gate else
                           (f"friction drop at step {pl.drop_step}: new pair_coeff, wall fixes replaced."
                            if pl.drop_step >= 0 else "none.")))
    if pl.nb:
        a(f"#  Rough base: {pl.nb} fixed grains (atoms {pl.n + 1}-{pl.n + pl.nb}, type 2, group base) glued along")
        a("#     the rough curves: fix freeze, no integration, no gravity; pair granular then treats them as")
        a("#     of infinite mass (m_eff the moving grain's, as the reference). Two never interact (neigh_modify")
        a("#     exclude); pair_coeff 1 2 gives the base's friction. Walls, energies, counts and dumps are of")
        a("#     the grains (group grains, type 1) only.")
    a(f"#  8. Run: dt = {pl.dt:.6g} s = {scene.run.dt_fraction:g} x dt_crit ({pl.dt_crit:.6g} s), up to {pl.total} "
      f"steps in chunks of {pl.sample};")
    a("#     it stops when a grain is found behind a wall (tunnelling)" +
      (f", or at rest ({pl.rest.words()})." if stop > 0 else "."))
    a(f"#     A restart file post/restart.<step> every {lammps_family.restart_every(pl)} steps, the run loop's "
      "values beside it in the log")
    a("#     ('runout: restart at step'); the -var values before block 1 resume the run from one.")
    a("")
    deck_lines += lammps_family.variable_lines(variables(scene, geometry), num)
    a("")
    deck_lines += lammps_family.resume_variable_lines(1 if pl.drop_step < 0 else 0)
    a("")
    a("# ---- 1. domain")
    a("units            si")
    a("atom_style       sphere")
    if pl.roll:
        # a contact's history is kept by the grain of lower local index; when that changes, LAMMPS hands it
        # to the other grain negated (FixNeighHistory's default transfer), right for the tangential spring
        # and wrong for rolling sds' spring, which is the same seen from either grain: the periodic atom
        # sort would reverse rolling springs all over the packing (MPI migrations still do: differences)
        a("# no periodic atom sort: it would reverse rolling springs (LAMMPS hands a contact's rolling")
        a("# history to the other grain negated); see the case's differences")
        a("atom_modify      map array sort 0 0.0")
    else:
        a("atom_modify      map array")
    a("dimension        2")
    a("boundary         f f p")
    a("newton           off")
    a("comm_modify      vel yes")
    a("")
    a("# ---- 2. particles")
    a('if "${restartstep} < 0" then "read_data data/particles.data" else "read_restart post/restart.${restartstep}"')
    a(f"neighbor         {num(pl.skin)} bin")
    a("neigh_modify     delay 0 every 1 check yes")
    if pl.nb:
        a("group            grains type 1")
        a("group            base type 2")
        a("neigh_modify     exclude type 2 2")
    a("")
    a("# ---- 3. contact law")
    a("pair_style       granular")
    a(f"pair_coeff       * * {model_words(scene, pl, '${friction}')}")
    if pl.nb:
        a(f"pair_coeff       1 2 {model_words(scene, pl, roughness.friction_on_base(scene, '${friction}'))}")
    wall_friction_after = rel.wall_friction if pl.drop_step >= 0 and rel.wall_friction is not None else None
    pair_after = []     # the coefficients after a friction drop
    if pl.drop_step >= 0 and rel.friction is not None:
        pair_after.append(f"pair_coeff       * * {model_words(scene, pl, rel.friction)}")
    if pl.drop_step >= 0 and pl.nb and (rel.friction is not None or wall_friction_after is not None):
        # the base is the bed: the wall friction after the drop sets it, or the grains' where it follows them
        mub = roughness.friction_on_base(scene, rel.friction, wall_friction_after)
        pair_after.append(f"pair_coeff       1 2 {model_words(scene, pl, mub)}")
    if pair_after:
        # a run resumed after the drop has them before its first setup, which caps the restart's springs
        # at the coefficients then in force
        a(f'if "${{restartstep}} <= {pl.drop_step}" then "jump SELF pair_now"')
        deck_lines.extend(pair_after)
        a("label            pair_now")
    a("")
    a("# ---- 4. walls")
    for pc in pl.pieces:
        if pc.style in ("block", "prism"):
            a(f"region           {pc.deck} {pc.style} {pc.args} side out units box")

    group_of = {k: nr.deck for nr in pl.near for k in nr.pieces}
    for nr in pl.near:
        a(f"region           {nr.deck} {nr.style} {nr.args(pl.margin)} units box")
        a(near_group_line(pl, nr.deck))

    def wall_fix(k, pc, friction):
        if pc.style in ("yplane", "xplane"):
            return (f"fix              {pc.deck} {pl.grains} wall/gran granular {model_words(scene, pl, friction, True)} "
                    f"{pc.style} {pc.args}")
        return (f"fix              {pc.deck} {group_of.get(k, pl.grains)} wall/gran/region granular "
                f"{model_words(scene, pl, friction, True)} region {pc.deck}")

    if wall_friction_after is not None:
        # a run resumed after the drop makes its walls with the friction after it at once: a wall fix
        # replaced after the restart is read would lose the contacts' springs the restart gave it
        a(f'if "${{restartstep}} > {pl.drop_step}" then "jump SELF walls_after_drop"')
    for k, pc in enumerate(pl.pieces):
        a(wall_fix(k, pc, f"${{wall_friction_{pl.owner_ids[pc.owner]}}}"))
    if wall_friction_after is not None:
        a("jump             SELF walls_made")
        a("label            walls_after_drop")
        for k, pc in enumerate(pl.pieces):
            a(wall_fix(k, pc, wall_friction_after))
        a("label            walls_made")
    a("")
    a("# ---- 5. motion")
    if pl.nb:
        a("fix              fixbase base freeze")
    a(f"fix              integrate {pl.grains} nve/sphere" + (" disc" if scene.shape == "disk" else ""))
    if g > 0:
        a(f"fix              gravity {pl.grains} gravity {num(g)} vector {num(gx / g)} {num(gy / g)} 0.0")
    a("fix              inplane all enforce2d")
    a("# dynamic load balancing along the flow under MPI (`lmp -var balance no ...` turns it off)")
    a("variable         balance index yes")
    a(f"if \"${{balance}} == yes\" then \"fix balance all balance {pl.sample} 1.05 shift x 10 1.05\"")
    a("")
    a("# ---- 6. output")
    a(f"compute          ket {pl.grains} ke")
    a(f"compute          erot {pl.grains} erotate/sphere")
    if pl.rot_factor != 1.0:
        a(f"# erotate/sphere assumes I = 0.4 m r^2; a disk's is 0.5 m r^2 (hence {pl.rot_factor:g} x)")
    a("variable         kin equal c_ket+" + (f"{num(pl.rot_factor)}*c_erot" if pl.rot_factor != 1.0 else "c_erot"))
    a("variable         natoms equal " + ("count(grains)" if pl.nb else "atoms"))
    a("variable         now equal step")
    for st in pl.strips:
        subs = []
        for j, ((qx, qy), (nx, ny)) in enumerate(st.planes):
            a(f"region           {st.deck}_{j} plane {num(qx)} {num(qy)} 0.0 {num(nx)} {num(ny)} 0.0 units box")
            subs.append(f"{st.deck}_{j}")
        a(f"region           {st.deck} intersect 3 {' '.join(subs)}")
    behind: dict[int, list[str]] = {}
    for st in pl.strips:
        behind.setdefault(st.owner, []).append(st.deck)
    for o, decks in behind.items():
        oid = pl.owner_ids[o]
        if len(decks) > 1:
            a(f"region           b_{oid} union {len(decks)} {' '.join(decks)}")
        a(f"variable         n_{oid} equal count({pl.grains},{f'b_{oid}' if len(decks) > 1 else decks[0]})")
    # the fastest grain: the near groups' margins and the rest rule
    a("variable         speed atom sqrt(vx*vx+vy*vy)")
    a(f"compute          vmax {pl.grains} reduce max v_speed")
    a("thermo_style     custom step atoms c_ket c_erot c_vmax")
    a(f"thermo           {pl.sample}")
    a("thermo_modify    lost ignore norm no flush yes")
    a(f"dump             frames {pl.grains} custom {pl.out_every} post/frame.*.lammpstrj id type radius x y vx vy omegaz")
    a("dump_modify      frames sort id format float %.17g")
    if pl.near:
        T = pl.sample * pl.dt
        a(f"# the near groups are refreshed every {pl.sample} steps (T = {T:.6g} s), their margin from the fastest")
        a(f"# grain then: a grain may go lim = {SPEED_FACTOR:g} (vmax + g T) T + skin before the next refresh,")
        a("# and fix halt stops the run if one goes farther (outside a near box it could miss its wall);")
        a("# halt is defined first so that it looks before store/state takes the new positions")
        a(f"variable         lim equal {num(pl.move_limit)}")
        a("variable         dsq atom (x-f_moved[1])^2+(y-f_moved[2])^2")
        a("compute          dmax all reduce max v_dsq")
        # with no atom left, `reduce max` is LAMMPS' -BIG (-1e20) and sqrt() would stop the run with an error:
        # the (c_dmax>0.0) factor keeps it real, so the natoms check ends the run and the frames tell where
        # the grains went (a grain through a wall and out of the domain within one check: tunnelling)
        a("variable         over equal sqrt((c_dmax>0.0)*c_dmax)-v_lim")
        a(f"fix              toofar all halt {pl.sample} v_over > 0.0 error hard message yes")
        a(f"fix              moved all store/state {pl.sample} x y")
    a("")
    a("# ---- 7. release")
    a(f"timestep         {num(pl.dt)}")
    if gate:
        for pc in pl.pieces:
            if pc.owner == gate_owner:
                a(f"unfix            {pc.deck}")
    a("")
    a("# ---- 8. run")
    a(f"variable         sample equal {pl.sample}")
    a(f"variable         stop equal {stop!r}")
    a("variable         peak equal ${r_peak}")
    a("variable         thresh equal v_stop*v_peak")
    rest = pl.rest
    if stop > 0:
        a("# at rest (runout's rule): kinetic energy below v_stop x its peak and no grain faster than")
        a(f"# {rest.speed:.6g} m/s at every check for {rest.window_steps} steps ({rest.window:.6g} s)")
        a(f"variable         vrest equal {num(rest.speed) if math.isfinite(rest.speed) else '1e300'}")
        a(f"variable         window equal {rest.window_steps}")
        a("variable         quiet0 equal ${r_quiet0}   # step of the first check of the present quiet run (-1: none)")
        a("variable         quietfor equal v_now-v_quiet0")
        a("variable         vmaxnow equal c_vmax")
    else:
        a("variable         quiet0 equal -1")
    a("variable         wasfast equal 0   # (LIGGGHTS' loop has one; the restart line names it in both)")
    a("variable         dropped equal ${r_dropped}")
    every = lammps_family.restart_every(pl)
    a(f"# a restart file every {every} steps (a check's step), post/restart.<step>, and the run loop's values")
    a("# beside it in the log (`runout: restart at step`): runout run --resume goes on from the last one; a")
    a("# resumed run skips the chunks that ended at or before its restart")
    a(f"restart          {every} post/restart.*")
    a(f"variable         ckhere equal (v_now%{every})==0")
    a("run              0 post no")
    checks = []
    checks.append("if \"${natoms} == 0\" then \"print 'runout: every particle left the domain at step ${now}'\" "
                  "\"jump SELF done\"")
    for o in behind:
        if o == gate_owner:
            continue
        oid = pl.owner_ids[o]
        checks.append(f"if \"${{n_{oid}}} > 0\" then \"print 'runout: tunnelling: ${{n_{oid}}} particles "
                      f"behind wall {oid} at step ${{now}}'\" \"jump SELF done\"")
    if stop > 0:
        # the checks run after every chunk (sample steps); the peak and the rule count after the release
        after = f"${{now}} > {rest.after_step} && " if rest.after_step > 0 else ""
        checks.append(f"if \"{after}${{kin}} > ${{peak}}\" then \"variable peak equal ${{kin}}\"")
        checks.append(f"if \"{after}${{kin}} < ${{thresh}} && ${{vmaxnow}} < ${{vrest}}\" then "
                      "\"variable quiet0 equal $((v_quiet0<0)*v_now+(v_quiet0>=0)*v_quiet0)\" "
                      "else \"variable quiet0 equal -1\"")
        checks.append("if \"${quiet0} >= 0 && ${quietfor} >= ${window}\" then "
                      "\"print 'runout: at rest at step ${now}'\" \"jump SELF done\"")

    regroup = []
    if pl.near:
        T = pl.sample * pl.dt
        regroup.append(f"variable         lim equal $({num(SPEED_FACTOR)}*(c_vmax+{num(pl.g * T)})*{num(T)}"
                       f"+{num(pl.skin)})")
        regroup.append(f"variable         margin equal $(v_lim+{num(pl.rmax)})")
    for nr in pl.near:
        regroup.append(f"region           {nr.deck} delete")
        regroup.append(f"region           {nr.deck} {nr.style} {nr.args('v_margin')} units box")
        regroup.append(f"group            {nr.deck} clear")
        regroup.append(near_group_line(pl, nr.deck, again=True))
    checks.extend(regroup)   # (no fix is added or removed between chunks: `run ... pre no` does not re-init)
    checks.append(lammps_family.restart_marker_line())
    if regroup:
        # a resumed run's near groups and move limit from its grains' speeds now, as its last check made them
        a('if "${restartstep} < 0" then "jump SELF regrouped"')
        deck_lines.extend(regroup)
        a("label            regrouped")

    def chunked(first, steps, tag):
        # chunk ends on multiples of the sample (where fix halt looks), whatever step this starts at; a
        # resumed run (restartstep, a multiple of the sample) skips every chunk that ended at or before it
        lead = min((-first) % pl.sample, steps)
        nch, rem = divmod(steps - lead, pl.sample)
        start, end = first + lead, first + lead + nch * pl.sample
        if lead:
            a(f'if "${{restartstep}} >= {start}" then "jump SELF {tag}_loop"')
            a(f"run              {lead} pre no post no")
            deck_lines.extend(checks)
            a(f"label            {tag}_loop")
        if nch > 0:
            a(f'if "${{restartstep}} >= {end}" then "jump SELF {tag}_rem"')
            a(f"variable         {tag} loop $(floor((v_restartstep>={start})*(v_restartstep-{start})/{pl.sample})+1) {nch}")
            a(f"label            {tag}_next")
            a("run              ${sample} pre no post no")
            deck_lines.extend(checks)
            a(f"next             {tag}")
            a(f"jump             SELF {tag}_next")
            a(f"label            {tag}_rem")
        if rem > 0:
            a(f'if "${{restartstep}} >= {end + rem}" then "jump SELF {tag}_end"')
            a(f"run              {rem} pre no post no")
            deck_lines.extend(checks)
            a(f"label            {tag}_end")

    if pl.drop_step >= 0:
        chunked(0, pl.drop_step, "before")
        # (printed by a run resumed at the drop's step too: its first part stopped before it)
        a(f'if "${{restartstep}} <= {pl.drop_step}" then "print \'runout: friction drop at step ${{now}}\'"')
        a("variable         dropped equal 1")
        deck_lines.extend(pair_after)
        if wall_friction_after is not None:
            a(f'if "${{restartstep}} > {pl.drop_step}" then "jump SELF walls_replaced"')
            for k, pc in enumerate(pl.pieces):
                a(f"unfix            {pc.deck}")
                a(wall_fix(k, pc, wall_friction_after))
            a("label            walls_replaced")
        a("run              0 post no")
        chunked(pl.drop_step, pl.total - pl.drop_step, "after")
    else:
        chunked(0, pl.total, "chunk")
    a("label            done")
    a(f"write_dump       {pl.grains} custom post/final.txt id type radius x y vx vy omegaz modify sort id format float %.17g")
    a("print            \"runout: finished at step ${now}\"")
    text = "\n".join(deck_lines) + "\n"
    return text


def names_json(scene, pl: Plan, seed: int) -> str:
    """The human names behind the deck's derived ids (never written into the deck itself), and what each
    deck id stands for."""
    geometry = build_geometry(scene)
    doc = {
        "scene": scene.name,
        "walls": {pl.owner_ids[o]: name for o, name in enumerate(geometry.owners)},
        "packing_seed": int(seed),
        "segments": {pc.deck: {"wall": geometry.owners[pc.owner], "segment": pc.segment, "as": pc.style}
                     for pc in pl.pieces},
        "near_groups": {nr.deck: [pl.pieces[k].deck for k in nr.pieces] for nr in pl.near},
        "near_refresh": {"steps": pl.sample, "speed_factor": SPEED_FACTOR},
        "exit_checks": {st.deck: {"wall": geometry.owners[st.owner], "segment": st.segment} for st in pl.strips},
        "left_out": [int(k) for k in pl.dropped],
    }
    if pl.nb:       # the atoms after the grains (thermo's `atoms` counts them): the rough base's
        doc["base_grains"] = int(pl.nb)
    return json.dumps(doc, indent=1, ensure_ascii=True) + "\n"


def readme_text() -> str:
    return (f"LAMMPS case written by runout {__version__} (the scene's names: {NAMES_FILE}). Run it here with:\n"
            f"    lmp -in {DECK}        (MPI: mpirun -np 4 lmp -in {DECK}); dumps go to post/\n"
            f"{SCENE_COPY} is the scene it was written from: `runout run {SCENE_COPY}` runs it again in any engine;\n"
            "after a run by hand, `runout import THIS_FOLDER -o RUN_FOLDER` reads it back for `runout compare`.\n"
            "The Coulomb coefficients are deck variables: -var friction VALUE, -var wall_friction_<wall id> VALUE\n"
            "(the deck's opening block lists them); every other value is derived into its tables.\n"
            + lammps_family.resume_readme("lmp", DECK))


def write_case(scene, particles, case_dir, seed):
    """Write the case folder; return the path of its input deck."""
    from pathlib import Path

    case = Path(case_dir)
    pl = plan(scene, particles)
    atomic_write_text(case / "data" / "particles.data", data_text(scene, particles, pl, seed))
    # LAMMPS writes its dumps into post/ but makes no folder: a file keeps it in a copy or a clone
    atomic_write_text(case / "post" / "README", "LAMMPS writes its dumps here: frame.<step>.lammpstrj (a LAMMPS "
                      "trajectory: VMD, OVITO; `runout import` turns a case run by hand into ParaView's .vtu + .pvd), "
                      "final.txt.\n")
    atomic_write_text(case / NAMES_FILE, names_json(scene, pl, seed))
    atomic_write_text(case / "README", readme_text())
    path = case / DECK
    atomic_write_text(path, input_text(scene, pl, seed))
    return path
