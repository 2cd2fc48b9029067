"""A rough base: fixed grains glued along a slope curve, the bed of chute and collapse studies (Silbert
et al. 2001, Phys. Rev. E 64; Staron & Hinch 2005, JFM 545; MercuryDPM's chute drivers).

The grains are laid on the curve as cut into segments (so every engine, reading the same segments,
reads the same grains): centres on the curve, one every ``spacing`` of arc length, the first and the
last half a spacing in from the curve's ends. They are geometry, not particles: never integrated (no
gravity, no motion), in no metric, no mass, no count of grains. A grain touching one feels it as a
grain of infinite mass: the contact law of two grains with m_eff the moving grain's own mass.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Base:
    """The base grains of every rough curve (SI units): centres x, y (m), radius r (m), the grain-base
    friction mu, and the index of their curve in the geometry's owners."""
    x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    r: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mu: np.ndarray = field(default_factory=lambda: np.zeros(0))
    owner: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))

    def __len__(self) -> int:
        return len(self.x)


def lay(verts: np.ndarray, spacing: float) -> np.ndarray:
    """Points (n, 2) along the polyline ``verts`` (m), one every ``spacing`` (m) of its length, the
    first and last half a spacing in from its ends (a curve shorter than a spacing holds one, at its
    middle)."""
    verts = np.asarray(verts, float)
    seg = np.diff(verts, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    s = np.concatenate([[0.0], np.cumsum(length)])
    total = float(s[-1])
    n = max(1, int(np.floor(total / spacing + 1e-9)))
    at = (total - (n - 1) * spacing) / 2.0 + spacing * np.arange(n)
    return np.stack([np.interp(at, s, verts[:, 0]), np.interp(at, s, verts[:, 1])], axis=1)


def build_base(scene, chains, owners) -> Base:
    """The base grains of the scene's rough curves, laid on their cut polylines ``chains`` (in the order
    of ``owners``)."""
    xs, ys, rs, mus, own = [], [], [], [], []
    for c in scene.slope:
        if c.roughness is None:
            continue
        k = owners.index(c.id)
        pts = lay(chains[k], c.roughness.spacing)
        mu = c.roughness.friction_with(scene.material)
        xs.append(pts[:, 0])
        ys.append(pts[:, 1])
        rs.append(np.full(len(pts), c.roughness.radius))
        mus.append(np.full(len(pts), mu))
        own.append(np.full(len(pts), k, np.int32))
    if not xs:
        return Base()
    return Base(np.concatenate(xs), np.concatenate(ys), np.concatenate(rs), np.concatenate(mus),
                np.concatenate(own))


def inside_domain(scene, base):
    """The rough base's grains whose centres lie inside domain.bounds: what the external engines lay (LAMMPS
    reads no atom outside its box, LIGGGHTS' exit checks and YADE's DomainLimiter would take one outside
    domain.bounds for a grain that left; one outside the domain can touch only a grain leaving it, and the
    engines' ``differences`` say how many are left out)."""
    if base is None or not len(base):
        return Base()
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    k = (base.x > xmin) & (base.x < xmax) & (base.y > ymin) & (base.y < ymax)
    return Base(base.x[k], base.y[k], base.r[k], base.mu[k], base.owner[k])


def left_out_words(scene, base, why: str) -> str | None:
    """The declared difference of an engine that lays only the base grains inside domain.bounds
    (:func:`inside_domain`); ``why``: the engine's reason, in a few words. None when none is left out."""
    left = len(base) - len(inside_domain(scene, base))
    if not left:
        return None
    return (f"rough base: {left} of its {len(base)} fixed grains lie outside domain.bounds and are left out "
            f"({why}); only a grain leaving the domain could touch them")


def follows_grains(scene) -> bool:
    """Whether the rough base's coefficient is the grains' (no roughness.friction given): then a drop of
    the grains' friction reaches it too."""
    return all(c.roughness.is_grains for c in scene.slope if c.roughness is not None)


def friction_on_base(scene, grains=None, wall=None):
    """The Coulomb coefficient of a grain on a rough base's fixed grain: ``wall`` (a wall friction after a
    drop: the base is the bed) if given, else ``grains`` (the grains' after a drop; None: the scene's)
    where the base has no friction of its own, else the base's own -- the reference's rule
    (Simulation.set_friction). ``grains`` may be a deck variable's reference (``${friction}``)."""
    if wall is not None:
        return wall
    if follows_grains(scene):
        return scene.material.friction if grains is None else grains
    rough = [c.roughness for c in scene.slope if c.roughness is not None]
    return float(rough[0].friction_with(scene.material))
