"""Settling of a generated packing: sedimentation and densification under gravity (the dissertation's
initial unstable mass, Fig. 5.2), inside the scene's walls with the gate still shut."""
from __future__ import annotations

import math

import numpy as np

from .. import physics
from ..particles import Particles
from ..errors import SceneError
from .solver import Simulation, Unstable

SETTLE_DAMPING = 0.5      # Cundall local damping added while settling, to reach rest quickly
MAX_SETTLE_TIME = 5.0     # s of simulated time at most
SPEED_AT_REST = 5e-3      # of sqrt(g * mean diameter): the largest speed called "at rest"
SETTLE_DT_FRACTION = 0.2  # always: the packing must not depend on (or blow up with) the run's step
QUIET_CHECKS = 5          # consecutive checks (0.01 s apart) below the rest speed: one quiet instant of a
                          # creeping packing is not rest


def settle(scene, particles: Particles, progress=None, max_time: float = MAX_SETTLE_TIME) -> Particles:
    """Let the grains fall and pack under gravity until at rest; returns them with zero velocity.

    With ``packing.settle_frictionless`` the grains first densify without friction, then settle
    again with the scene's friction on."""
    g = math.hypot(*scene.gravity)
    if g == 0.0:
        return particles.copy()
    scene = scene.with_changes({"run.dt_fraction": SETTLE_DT_FRACTION})
    p = particles
    extra = max(SETTLE_DAMPING, scene.material.local_damping)
    # (friction, local damping) of each phase: the damped phases reach rest quickly, the last one checks
    # that it is rest under the scene's own physics (a grain creeping under strong local damping looks
    # still, then slides once the run starts without it)
    phases = [(0.0, extra), (None, extra)] if scene.packing.settle_frictionless else [(None, extra)]
    if scene.material.local_damping < extra:
        phases.append((None, scene.material.local_damping))
    for mu, alpha in phases:
        sim = Simulation(scene, p, local_damping=alpha)
        if mu is not None:
            sim.set_friction(mu, mu)
        vstop = SPEED_AT_REST * math.sqrt(g * 2.0 * float(np.mean(p.r)))
        chunk = max(int(0.01 / sim.dt), 1)
        t_min = 10.0 * physics.contact_time(scene.material.kn, float(physics.mass(scene, p.r.min())),
                                            scene.material.restitution)
        quiet = 0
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
            if sim.t > t_min and quiet >= QUIET_CHECKS:
                break
        q, _ = sim.particles(only_alive=True)
        p = Particles.at_rest(q.x, q.y, q.r)
    return p
