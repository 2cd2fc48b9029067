"""Settling of a generated packing: sedimentation and densification under gravity (the dissertation's
initial unstable mass, Fig. 5.2), inside the scene's walls with the gate still shut."""
from __future__ import annotations

import math
import sys

import numpy as np

from .. import physics
from ..metrics import centre_of_mass
from ..particles import Particles
from ..progress import Progress
from ..errors import SceneError
from ..geometry import build as build_geometry
from .solver import Simulation, Unstable

SETTLE_DAMPING = 0.5      # Cundall local damping added while settling, to reach rest quickly
MAX_SETTLE_TIME = 5.0     # s of simulated time at most
SPEED_AT_REST = 5e-3      # of sqrt(g * mean diameter): the largest speed called "at rest"
SETTLE_DT_FRACTION = 0.2  # always: the packing must not depend on (or blow up with) the run's step
QUIET_CHECKS = 5          # consecutive checks (0.01 s apart) below the rest speed: one quiet instant of a
                          # creeping packing is not rest
MAX_DRIFT = 3.0           # mean diameters the mass centre may move in the last phase (under the scene's own
                          # physics, from a packing at rest under damping): rearranging moves it a small
                          # fraction of a diameter; more is a mass flowing away, not a packing settling


def settle(scene, particles: Particles, progress=None, max_time: float = MAX_SETTLE_TIME,
           sleep: bool = False) -> Particles:
    """Let the grains fall and pack under gravity until at rest; returns them with zero velocity.

    With ``packing.settle_frictionless`` the grains first densify without friction, then settle
    again with the scene's friction on. ``sleep``: grains quiet for long enough leave the step
    (run.sleep's rule), for a packing no cache holds -- a large block built from settled tiles, whose
    most grains are at rest from the start. A sleeper's speed reads 0 in the rest test, so a grain
    creeping slower than the sleep speed (which may be above SPEED_AT_REST) counts as at rest."""
    g = math.hypot(*scene.gravity)
    if g == 0.0:
        return particles.copy()
    scene = scene.with_changes({"run.dt_fraction": SETTLE_DT_FRACTION})
    p = particles
    own = scene.material.local_damping if scene.material.local else 0.0  # what the run itself will use
    extra = max(SETTLE_DAMPING, own)
    # (friction, local damping) of each phase: the damped phases reach rest quickly, the last one checks
    # that it is rest under the scene's own physics (a grain creeping under strong local damping looks
    # still, then slides once the run starts without it)
    phases = [(0.0, extra), (None, extra)] if scene.packing.settle_frictionless else [(None, extra)]
    if own < extra:
        phases.append((None, own))
    d_mean = 2.0 * float(np.mean(p.r)) if len(p) else 0.0
    bar = Progress(max_time * len(phases), f"settling {scene.label}", enabled=progress, eta=False)
    done = 0.0      # simulated time of the phases before this one
    for k, (mu, alpha) in enumerate(phases):
        check = k == len(phases) - 1 and len(phases) > 1   # starts from a packing at rest: must stay
        start = _centre(scene, p)
        # asleep only when asked: the packing cache keys no run.sleep, and a sleeper's speed reads 0
        sim = Simulation(scene, p, local_damping=alpha, sleep=sleep)
        if mu is not None:
            sim.set_friction(mu, mu)
        vstop = SPEED_AT_REST * math.sqrt(g * 2.0 * float(np.mean(p.r)))
        chunk = max(int(0.01 / sim.dt), 1)
        t_min = 10.0 * physics.contact_time(scene.material.kn, float(physics.mass(scene, p.r.min())),
                                            scene.material.restitution)
        quiet = 0
        speed = np.zeros(0)
        while sim.t < max_time:
            try:
                sim.step(chunk)
            except Unstable as exc:
                raise SceneError(scene.label, "packing", scene.raw.get("packing", {}).get("region", "settle"),
                                 f"settling under gravity went unstable ({exc}); settling always runs at "
                                 f"dt_fraction {SETTLE_DT_FRACTION:g}, so look at material.kn/kt against the "
                                 "grains' weight, or overlapping grains") from None
            q, _ = sim.particles()
            speed = np.hypot(q.vx, q.vy)
            quiet = quiet + 1 if len(speed) == 0 or speed.max() < vstop else 0
            bar.update(done + sim.t, note=f"phase {k + 1} of {len(phases)}, fastest grain "
                                          f"{float(speed.max(initial=0.0)):.3g} m/s (at rest below {vstop:.3g})")
            if sim.t > t_min and quiet >= QUIET_CHECKS:
                break
            if check and _moved(scene, q, start) > MAX_DRIFT * d_mean:
                break                  # flowing away: no need to watch it reach the foot of the slope
        q, _ = sim.particles()
        moved = _moved(scene, q, start)
        at_rest = quiet >= QUIET_CHECKS
        if check and not at_rest and moved <= MAX_DRIFT * d_mean:
            # creeping, not flowing: the constant rolling torque has no static regime, so grains held by
            # several contacts jitter and a packing on a slope creeps (a lag of the order of dt); the run
            # starts from it, and says so
            print(f"note: {scene.label}: the settled packing still creeps under the scene's own physics: its "
                  f"mass centre moved {moved:.3g} m ({moved / d_mean:.1f} mean diameters) in {sim.t:.2f} s, the "
                  f"fastest grain at {float(speed.max()):.3g} m/s (rest is below {vstop:.3g} m/s)",
                  file=sys.stderr, flush=True)
        elif not at_rest or (check and moved > MAX_DRIFT * d_mean):
            raise not_stable(scene, alpha, sim.t, moved, d_mean, float(speed.max()) if len(speed) else 0.0,
                             vstop, at_rest, check, len(particles) - len(q), own=alpha == own)
        p = Particles.at_rest(q.x, q.y, q.r)
        done += sim.t
    bar.close()
    return p


def _centre(scene, p) -> np.ndarray:
    """Centre of mass (m) of the particles."""
    return np.array(centre_of_mass(p.x, p.y, physics.mass(scene, p.r)))


def _moved(scene, q, start) -> float:
    """How far (m) the mass centre of the grains ``q`` (those still in the domain) is from ``start``."""
    return float(np.hypot(*(_centre(scene, q) - start))) if len(q) else 0.0


def not_stable(scene, alpha, t, moved, d_mean, vmax, vstop, at_rest, check, lost, own=True) -> SceneError:
    """The error of a packing that does not come to (or stay at) rest under its own physics, with how far it
    went and, where it applies, the usual cause: grains rolling on a flat wall steeper than the rolling
    friction. ``check``: the phase started from a packing at rest (its drift is then held to MAX_DRIFT)."""
    allowed = f"; at most {MAX_DRIFT:g} allowed" if check else ""
    how = (f"its mass centre moved {moved:.3g} m ({moved / d_mean:.1f} mean diameters{allowed}) in {t:.2f} s"
           + ("" if at_rest else f" and it was still moving ({vmax:.3g} m/s, rest is below {vstop:.3g} m/s)"))
    if lost:
        how += f", {lost} grains left the domain"
    why = ""
    if scene.material.rolling_friction < 1.0:  # rolling is what a flat wall cannot hold beyond mu_r = tan(theta)
        geo = build_geometry(scene)
        steep = 0.0
        for c in scene.slope:
            seg = geo.seg[geo.segments_of(c.id)]
            steep = max(steep, float(np.max(np.abs(seg[:, 3] - seg[:, 1]) /
                                            np.maximum(np.abs(seg[:, 2] - seg[:, 0]), 1e-300), initial=0.0)))
        if steep > scene.material.rolling_friction and 0.0 < steep < 1e3:
            why = (f"; material.rolling_friction = {scene.material.rolling_friction:g} is below the tangent of "
                   f"the steepest slope segment ({steep:.3g}, {math.degrees(math.atan(steep)):.1f} deg): on a "
                   "flat wall the grains touching it roll like bearings unless mu_r exceeds tan(slope)")
    if own:
        phase = ("under the scene's own physics (" + ("without local damping" if alpha == 0.0 else
                                                      f"with local damping {alpha:g}") + ")")
    else:
        phase = f"even under settling's extra local damping {alpha:g}"
    return SceneError(scene.label, "packing", scene.raw.get("packing", {}).get("region", "settle"),
                      f"the settled packing is not stable {phase}: {how}; "
                      f"the run would start from a mass already flowing, not at rest{why}")
