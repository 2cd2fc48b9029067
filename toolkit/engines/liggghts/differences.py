"""What a LIGGGHTS case cannot represent exactly for a scene: the ``differences`` the engine declares
(printed by `runout run`, kept in result.json), each with its size where it has one."""
from __future__ import annotations

from ... import physics
from ...geometry import build as build_geometry
from ...geometry import roughness
from .. import lammps_family
from ..base import integrates_every_grain
from .case import BIN_RATIO, DISK_Z_HALF, MAX_TYPES, atom_types, dashpot_error, restitution_range, rolling_model


def differences(scene, particles=None) -> list[str]:
    """What LIGGGHTS does differently from the reference DEM for this scene (and these radii)."""
    mat = scene.material
    out = integrates_every_grain(scene)
    left = roughness.left_out_words(scene, build_geometry(scene).base,
                                    "the exit checks would take one for a grain that left")
    if left:
        out.append(left)
    if particles is not None:
        geometry = build_geometry(scene)
        types = atom_types(scene, particles, geometry)
        err = dashpot_error(scene, types)
        if err > 0 and mat.viscous:
            z = physics.damping_ratio(mat)
            e0, e1 = restitution_range(z, err, mat.no_tension)
            ref = physics.restitution_of(z, mat.no_tension)
            out.append(
                f"normal dashpot: LIGGGHTS sets gamman per atom-type pair (per unit effective mass), so the "
                f"particles are binned by radius into {types.k} atom types; each contact's dashpot is that of "
                f"its bins' representative masses, within {100 * err:.2g} % of 2*zeta*sqrt(m_eff*kn), i.e. "
                f"head-on restitution {e0:.4f}-{e1:.4f} instead of {ref:.4f}")
    elif mat.viscous:
        rmin, rmax = scene.packing.rmin, scene.packing.rmax
        if rmin is None or rmax is None or rmax > rmin:
            out.append("normal dashpot: LIGGGHTS sets gamman per atom-type pair, so particles are binned by "
                       f"radius (bins at most {100 * (BIN_RATIO - 1):.2g} % wide in radius, up to {MAX_TYPES} "
                       "types); a contact's dashpot is within about 1 % of 2*zeta*sqrt(m_eff*kn)")
    if lammps_family.cap_excess(scene) > 0.0:
        out.append(f"no_tension = false: LIGGGHTS' tangential history model caps the spring at mu*|Fn| "
                   f"(tangential_model_history.h), also while the dashpot pulls (Fn < 0); the reference and YADE "
                   f"cap it at mu*max(Fn, 0). An impact's friction impulse differs from the reference's by up "
                   f"to mu x the pull's impulse: {100 * lammps_family.cap_excess(scene):.2g} % of the largest friction impulse "
                   f"at this restitution (more when sliding, possibly less when sticking)")
    if mat.local:
        out.append(f"local (Cundall) damping (material.damping = \"{mat.damping}\", alpha = {mat.local_damping:g}) "
                   "has no LIGGGHTS equivalent: this case runs without it"
                   + ("" if mat.viscous else ", and with no damping at all"))
    if physics.epsd(mat):
        out.append(f"rolling spring at a wall: LIGGGHTS' {rolling_model(mat)} turns a wall contact's spring by "
                   "omega*dt*(r - delta/2)/(r - delta) (surface_model_default.h), the reference by omega*dt: "
                   "k_r larger by delta/(2r), under 1e-3 at the scene's overlaps"
                   + ("" if mat.no_tension else "; and with no_tension = false the cap uses |Fn| (the reference "
                      "max(Fn, 0))"))
    if mat.rolling_friction > 0 and not physics.epsd(mat):
        out.append("rolling resistance: LIGGGHTS' rolling_friction cdt applies mu_r*r_eff*kn*delta (the elastic "
                   "normal force, without the dashpot) and does not clip the torque, so it can reverse the "
                   "relative spin within a step (the reference uses |Fn| and clips); same direction "
                   "(opposing omega_i - omega_j) and r_eff")
    if scene.shape == "disk":
        out.append(f"disk: run with `dimension 2` (disk inertia 0.5*m*r^2, mass pi*r^2*t*rho set through the "
                   f"per-particle density) in a periodic z box of half-width {DISK_Z_HALF:g} m, the mesh walls "
                   f"extruded across it (thin periodic z boxes make mesh walls fail in LIGGGHTS 3.8)")
    out.append("tangential spring: LIGGGHTS projects the spring onto the new tangent plane each step (its length "
               "shrinks by cos of the contact's rotation), the reference keeps its length")
    if len(scene.slope) + len(scene.walls) > 1:
        out.append("wall joints: each curve and wall is its own mesh, and LIGGGHTS resolves edge/corner contacts "
                   "per mesh, so where two of them meet a particle can touch both (the reference gives a joint "
                   "one contact, with the mean friction of the segments meeting there)")
    out.append("particles leaving domain.bounds are removed at the next exit check (at most a tenth of "
               "run.output_interval later, sooner while grains are fast), flying on until then (the reference: "
               "the same step)")
    return out
