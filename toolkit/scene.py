"""The validated Scene: the one in-memory model every engine is fed from.

A scene file is TOML (SI units throughout). ``load(path)`` reads and validates it and returns a
:class:`Scene`; every problem is a :class:`~toolkit.errors.SceneError` naming the file, the key path,
the value and what is allowed. Suspicious but legal values end up in ``Scene.warnings``.

Nothing engine-specific lives here: derived physics (masses, damping, time step) is in
:mod:`toolkit.physics`, geometry in :mod:`toolkit.geometry`, the grains in :mod:`toolkit.packing`.
"""
from __future__ import annotations

import copy
import difflib
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .errors import SceneError, _NOVALUE
from .geometry.crossing import polygon_area, polyline_crossing
from .scene_values import (ALLOW_EXTERNAL, ID_PATTERN, ID_RULE, MAGNITUDE, MAX_NAME, MAX_PATH,  # noqa: F401 (the rules,
                           MAX_PATH_PART, RESERVED_IDS, Validator, check_keys)  # named where scenes are read)

SHAPES = ("sphere", "disk")
DAMPING = ("viscous", "local", "both", "none")
CURVE_KINDS = ("spline", "pchip", "polyline")   # cubic curves cut into chords, or straight as given
RELEASES = ("gate", "friction_drop", "none")
RESTITUTION_MODELS = ("exact", "linear")
ROLLING_MODELS = ("constant", "epsd")
MAX_SEGMENTS = 100_000         # slope[i].segments, and points of a polyline: 10 um chords on a 1 m slope
MAX_SPLINE_POINTS = 10_000     # control points of a spline (its cut samples 400 points per span)
MAX_REGION_POINTS = 10_000     # corners of packing.region (generation tests every grain against every edge)
TOLERANCE_FLOOR = 1e-9         # slope[i].tolerance / the curve's size: below it the cut is round-off and never ends

MAX_SEED = 2**63 - 1       # a packing seed: numpy's generators take any, folders and JSON an int64


def seeds_problem(first: int, count: int) -> str | None:
    """Why the packings ``first`` .. ``first + count - 1`` cannot all be made (past MAX_SEED), or None."""
    if first + count - 1 > MAX_SEED:
        return f"{count} packings from seed {first} pass the last seed, {MAX_SEED}"
    return None


@dataclass(frozen=True)
class Material:
    density: float          # kg/m^3
    kn: float               # N/m, contact normal stiffness
    kt: float               # N/m, contact tangential stiffness
    friction: float         # Coulomb coefficient grain-grain
    wall_friction: float    # Coulomb coefficient grain-wall (default of every curve and wall)
    restitution: float      # normal coefficient of restitution, sets each contact's dashpot
    damping: str            # viscous | local | both | none
    local_damping: float    # Cundall's alpha, used when damping is local or both
    rolling_friction: float  # mu_r: the rolling torque (constant) or its cap (epsd) is mu_r*r_eff*|Fn|
    no_tension: bool        # clip the normal force at zero (no attraction from the dashpot)
    # how restitution sets the dashpot: "exact" (a head-on impact rebounds at restitution, clip and
    # all) or "linear" (the textbook zeta of the unclipped law); see physics.damping_ratio
    restitution_model: str = "exact"
    # rolling resistance: "constant" (a torque mu_r*r_eff*|Fn| against the relative spin, the
    # dissertation's) or "epsd" (an elastic-plastic spring-dashpot: a spring k_r = rolling_stiffness *
    # kt * r_eff^2 (N m/rad) capped at mu_r*r_eff*max(Fn, 0), with a dashpot of rolling_damping x its
    # critical value below the cap; see physics.rolling_stiffness)
    rolling_model: str = "constant"
    rolling_stiffness: float = 1.0
    rolling_damping: float = 0.0

    @property
    def viscous(self) -> bool:
        return self.damping in ("viscous", "both")

    @property
    def local(self) -> bool:
        return self.damping in ("local", "both") and self.local_damping > 0


@dataclass(frozen=True)
class Roughness:
    """A rough base: fixed grains glued along a curve (toolkit.geometry.roughness), the bed of chute and
    collapse studies (Silbert et al. 2001; Staron & Hinch 2005). Not integrated, not in any metric or mass."""
    radius: float           # m
    spacing: float          # m, between neighbouring centres along the curve
    friction: float | None  # grain-base Coulomb coefficient (default material.friction: the base is grains)

    @property
    def is_grains(self) -> bool:
        """Whether the base's friction is the grains' own (no roughness.friction given)."""
        return self.friction is None

    def friction_with(self, material) -> float:
        """The grain-base Coulomb coefficient, given the scene's ``material`` (-)."""
        return material.friction if self.friction is None else self.friction


@dataclass(frozen=True)
class Curve:
    id: str
    kind: str               # spline | pchip | polyline
    points: tuple           # ((x, y), ...) m
    tolerance: float | None  # m, largest curve-chord distance (spline, pchip)
    segments: int | None    # uniform-in-arc-length segment count (spline, pchip)
    friction: float | None  # overrides material.wall_friction
    roughness: Roughness | None = None


@dataclass(frozen=True)
class Wall:
    id: str
    points: tuple           # ((x0, y0), (x1, y1)) m
    friction: float | None


@dataclass(frozen=True)
class PackingSpec:
    region: tuple | None            # polygon ((x, y), ...) m
    radius: tuple | None            # (rmin, rmax) m, uniform
    size_classes: tuple | None      # ((radius, volume fraction), ...)
    seed: int
    settle: bool
    settle_frictionless: bool       # densify with friction off, then switch it back on
    file: Path | None               # explicit particles x,y,r[,vx,vy,omega]

    @property
    def rmin(self) -> float | None:
        if self.radius:
            return self.radius[0]
        if self.size_classes:
            return min(r for r, _ in self.size_classes)
        return None

    @property
    def rmax(self) -> float | None:
        if self.radius:
            return self.radius[1]
        if self.size_classes:
            return max(r for r, _ in self.size_classes)
        return None


@dataclass(frozen=True)
class Release:
    kind: str                       # gate | friction_drop | none
    wall: str | None                # gate wall id
    at: float                       # s, time of the friction drop (0 for a gate)
    friction: float | None          # new grain-grain coefficient after the drop
    wall_friction: float | None     # new grain-wall coefficient after the drop


@dataclass(frozen=True)
class Domain:
    bounds: tuple                   # ((xmin, ymin), (xmax, ymax)) m


@dataclass(frozen=True)
class RunSpec:
    duration: float                 # s, upper bound of simulated time
    stop_when_kinetic_below: float  # fraction of the peak kinetic energy; 0 never stops early
    dt_fraction: float              # of the critical time step
    output_interval: float          # s between frames
    sleep: bool = False             # the reference's sleeping grains (physics.sleep_rule); the others integrate all


@dataclass
class Scene:
    name: str
    gravity: tuple
    shape: str
    thickness: float | None         # m, disks only
    material: Material
    slope: list
    walls: list
    packing: PackingSpec
    release: Release
    domain: Domain
    run: RunSpec
    path: Path
    raw: dict = field(repr=False)
    warnings: list = field(default_factory=list)

    @property
    def label(self) -> str:
        """The file name errors are reported against."""
        return self.path.name

    @property
    def sha256(self) -> str:
        """Hash of the scene's physics and packing statistics (the packing seed excluded).

        Runs of several seeds of one scene share it, so a comparison can check that it compares
        like with like; the seed itself is recorded beside it."""
        raw = copy.deepcopy(self.raw)
        raw.get("packing", {}).pop("seed", None)
        h = hashlib.sha256(json.dumps(raw, sort_keys=True).encode())
        if self.packing.file is not None:
            h.update(self.packing.file.read_bytes())
        return h.hexdigest()

    def with_changes(self, changes: dict) -> "Scene":
        """A new, re-validated Scene with dotted keys replaced, e.g. {"material.friction": 0.3}."""
        raw = copy.deepcopy(self.raw)
        for key, value in changes.items():
            parts = key.split(".")
            node = raw
            for p in parts[:-1]:
                node = node.setdefault(p, {})
                if not isinstance(node, dict):
                    raise SceneError(self.label, key, value, "can only change keys of tables")
            node[parts[-1]] = value
        return from_dict(raw, self.path)

    def wall_by_id(self, wid: str) -> Wall | None:
        return next((w for w in self.walls if w.id == wid), None)


# ----------------------------------------------------------------------------------------------
# reading


MAX_BASE_GRAINS = 1_000_000    # grains of every rough base together: a spacing of nanometres is a typo


def _roughness(v, c: dict, key: str, pts) -> Roughness | None:
    """slope[i].roughness = {radius, spacing[, friction]}, or None; ``pts``: the curve's checked points."""
    if "roughness" not in c:
        return None
    where = f"{key}.roughness"
    t = c["roughness"]
    if not isinstance(t, dict):
        raise SceneError(v.file, where, t, "must be a table {radius = R, spacing = S[, friction = MU]} (m)")
    check_keys(v, t, where, {"radius", "spacing", "friction"})
    radius = v.number(t, f"{where}.radius", required=True, positive=True)
    spacing = v.number(t, f"{where}.spacing", required=True, positive=True)
    if spacing < 0.5 * radius:
        raise SceneError(v.file, f"{where}.spacing", spacing,
                         f"must be at least half the radius ({0.5 * radius:g} m): closer, the grains are one rod")
    # the control polygon is no longer than the curve: a lower bound of the grains it will hold
    reach = sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))
    if reach / spacing > MAX_BASE_GRAINS:
        raise SceneError(v.file, f"{where}.spacing", spacing,
                         f"lays about {reach / spacing:.3g} grains along the curve ({reach:.4g} m), more than "
                         f"{MAX_BASE_GRAINS:,}: is the spacing in metres?")
    return Roughness(radius=radius, spacing=spacing,
                     friction=v.number(t, f"{where}.friction", default=None, minimum=0.0))


def load(path) -> Scene:
    """Read and validate a scene file; raise SceneError for any problem."""
    from . import fileio

    path = Path(path)
    try:
        text = fileio.read_regular(path, fileio.LIMITS["scene"])
    except OSError as exc:
        raise SceneError(path.name, "", _NOVALUE, f"cannot read the file ({exc.strerror})") from None
    except ValueError as exc:
        raise SceneError(path.name, "", _NOVALUE, f"the file {exc}") from None
    try:
        raw = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise SceneError(path.name, "", _NOVALUE, "not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(path.name, "", _NOVALUE, f"not valid TOML ({exc})") from None
    except RecursionError:
        raise SceneError(path.name, "", _NOVALUE, "not a scene: its tables or arrays nest too deep") from None
    except ValueError as exc:   # an integer of thousands of digits (Python's int limit)
        why = "it holds an integer of thousands of digits" if "digits" in str(exc) else str(exc)
        raise SceneError(path.name, "", _NOVALUE, f"not a scene ({why})") from None
    return from_dict(raw, path)


def from_dict(raw: dict, path) -> Scene:
    path = Path(path)
    v = Validator(path.name)
    check_keys(v, raw, "", {"scene", "material", "slope", "wall", "packing", "release", "domain", "run"})

    sc = v.table(raw, "scene", required=True)
    check_keys(v, sc, "scene", {"name", "gravity", "shape", "thickness"})
    name = v.name(sc, "scene.name", required=True)
    gravity = v.point(sc, "scene.gravity", default=(0.0, -9.81))
    shape = v.choice(sc, "scene.shape", SHAPES, default="sphere")
    thickness = v.number(sc, "scene.thickness", default=None, positive=True)
    if shape == "disk" and thickness is None:
        raise SceneError(v.file, "scene.thickness", _NOVALUE, 'required when shape = "disk" (m)')

    mt = v.table(raw, "material", required=True)
    check_keys(v, mt, "material", {"density", "kn", "kt", "friction", "wall_friction", "restitution",
                              "damping", "local_damping", "rolling_friction", "no_tension",
                              "restitution_model", "rolling_model", "rolling_stiffness", "rolling_damping"})
    friction = v.number(mt, "material.friction", default=0.5, minimum=0.0)
    damping = v.choice(mt, "material.damping", DAMPING, default="viscous")
    material = Material(
        density=v.number(mt, "material.density", required=True, positive=True),
        kn=v.number(mt, "material.kn", required=True, positive=True),
        kt=v.number(mt, "material.kt", required=True, minimum=0.0),
        friction=friction,
        wall_friction=v.number(mt, "material.wall_friction", default=friction, minimum=0.0),
        restitution=v.number(mt, "material.restitution", default=0.5, interval=(0.0, 1.0, "(0, 1]")),
        damping=damping,
        local_damping=v.number(mt, "material.local_damping",
                               default=0.2 if damping in ("local", "both") else 0.0,
                               interval=(0.0, 1.0, "[0, 1)"), closed_low=True, open_high=True),
        rolling_friction=v.number(mt, "material.rolling_friction", default=0.0, minimum=0.0),
        no_tension=v.boolean(mt, "material.no_tension", default=True),
        restitution_model=v.choice(mt, "material.restitution_model", RESTITUTION_MODELS, default="exact"),
        rolling_model=v.choice(mt, "material.rolling_model", ROLLING_MODELS, default="constant"),
        rolling_stiffness=v.number(mt, "material.rolling_stiffness", default=1.0, positive=True),
        rolling_damping=v.number(mt, "material.rolling_damping", default=0.0, minimum=0.0),
    )
    if material.rolling_model == "epsd" and material.rolling_friction > 0 and material.kt <= 0:
        raise SceneError(v.file, "material.kt", material.kt,
                         'must be > 0 with rolling_model = "epsd": the rolling spring is rolling_stiffness * kt * r_eff^2')

    curves, late_warnings = [], []
    for i, c in enumerate(v.array_of_tables(raw, "slope")):
        key = f"slope[{i}]"
        check_keys(v, c, key, {"id", "kind", "points", "tolerance", "segments", "friction", "roughness"})
        kind = v.choice(c, f"{key}.kind", CURVE_KINDS, default="spline")
        pts = v.points(c, f"{key}.points", required=True, min_count=2,
                       max_count=MAX_SEGMENTS + 1 if kind == "polyline" else MAX_SPLINE_POINTS)
        tol = v.number(c, f"{key}.tolerance", default=None, positive=True)
        nseg = v.integer(c, f"{key}.segments", default=None, minimum=1, maximum=MAX_SEGMENTS)
        if kind != "polyline":
            if tol is None and nseg is None:
                raise SceneError(v.file, f"{key}.tolerance", _NOVALUE,
                                 f"a {kind} curve needs either tolerance (m) or segments (count)")
            if tol is not None and nseg is not None:
                raise SceneError(v.file, f"{key}.segments", nseg, "give tolerance or segments, not both")
        elif tol is not None or nseg is not None:
            k = "tolerance" if tol is not None else "segments"
            raise SceneError(v.file, f"{key}.{k}", tol if tol is not None else nseg,
                             "only for kind = \"spline\" or \"pchip\" (a polyline is cut at its own points)")
        for j in range(1, len(pts)):
            if math.dist(pts[j], pts[j - 1]) == 0.0:
                raise SceneError(v.file, f"{key}.points[{j}]", list(pts[j]), "repeats the point before it")
        if tol is not None:
            size = max(max(p[0] for p in pts) - min(p[0] for p in pts), max(p[1] for p in pts) - min(p[1] for p in pts))
            if tol < TOLERANCE_FLOOR * size:
                raise SceneError(v.file, f"{key}.tolerance", tol,
                                 f"must be >= {TOLERANCE_FLOOR * size:.3g} m ({TOLERANCE_FLOOR:g} of the curve's size, "
                                 f"{size:.4g} m): a finer chord error is round-off and its cut never ends "
                                 f"(segments = N gives a fixed count, up to {MAX_SEGMENTS})")
        if kind == "polyline":
            cross = polyline_crossing(pts)
            if cross is not None:
                late_warnings.append(f"{v.file}: {key}.points: the polyline crosses itself (segments {cross[0]} and "
                                     f"{cross[1]}): grains at the crossing touch two faces at once")
        curves.append(Curve(id=v.identifier(c, f"{key}.id", default=f"slope{i}"), kind=kind, points=pts,
                            tolerance=tol, segments=nseg,
                            friction=v.number(c, f"{key}.friction", default=None, minimum=0.0),
                            roughness=_roughness(v, c, key, pts)))

    rough = {c.id: c.roughness.friction_with(material)
             for c in curves if c.roughness is not None}
    if len(set(rough.values())) > 1:
        raise SceneError(v.file, "slope[].roughness.friction", sorted(set(rough.values())),
                         "every rough base of a scene has one friction (the reference DEM keeps one grain-base "
                         f"coefficient): {', '.join(f'{k} {m:g}' for k, m in rough.items())}")

    walls = []
    for i, w in enumerate(v.array_of_tables(raw, "wall")):
        key = f"wall[{i}]"
        check_keys(v, w, key, {"id", "points", "friction"})
        pts = v.points(w, f"{key}.points", required=True, min_count=2)
        if len(pts) != 2:
            raise SceneError(v.file, f"{key}.points", [list(p) for p in pts], "a wall is exactly two points")
        if math.dist(*pts) == 0.0:
            raise SceneError(v.file, f"{key}.points", [list(p) for p in pts], "the two points coincide")
        walls.append(Wall(id=v.identifier(w, f"{key}.id", required=True), points=pts,
                          friction=v.number(w, f"{key}.friction", default=None, minimum=0.0)))
    ids = [c.id for c in curves] + [w.id for w in walls]
    folded = [x.lower() for x in ids]
    for i, ident in enumerate(ids):
        if folded[i] in folded[:i]:
            kind = "slope" if i < len(curves) else "wall"
            other = ids[folded.index(folded[i])]
            same = "" if other == ident else (f', ignoring case ("{other}" and "{ident}": ids name files, and '
                                              "some file systems ignore case)")
            raise SceneError(v.file, f"{kind}[{i if i < len(curves) else i - len(curves)}].id", ident,
                             f"ids must be unique across slope curves and walls{same}")

    pk = v.table(raw, "packing", required=True)
    check_keys(v, pk, "packing", {"region", "radius", "size_classes", "seed", "settle", "settle_frictionless",
                             "file"})
    file = v.string(pk, "packing.file", default=None)
    region = radius = classes = None
    if file is not None:
        for k in ("region", "radius", "size_classes"):
            if k in pk:
                raise SceneError(v.file, f"packing.{k}", pk[k], "not allowed with packing.file")
        file = v.scene_file(file, "packing.file", path)
    else:
        region = v.points(pk, "packing.region", required=True, min_count=3, max_count=MAX_REGION_POINTS)
        cross = polyline_crossing(region, closed=True)
        if cross is not None:
            raise SceneError(v.file, "packing.region", [list(p) for p in region],
                             f"the polygon crosses itself (its edges {cross[0]} and {cross[1]}): a region must be a "
                             "simple polygon, its points in order around it (a crossing polygon has no single inside)")
        if polygon_area(region) == 0.0:
            raise SceneError(v.file, "packing.region", [list(p) for p in region], "the polygon has no area")
        if "radius" in pk and "size_classes" in pk:
            raise SceneError(v.file, "packing.size_classes", pk["size_classes"],
                             "give radius or size_classes, not both")
        if "size_classes" in pk:
            classes = v.size_classes(pk, "packing.size_classes")
        else:
            radius = v.point(pk, "packing.radius", required=True)
            if radius[0] <= 0:
                raise SceneError(v.file, "packing.radius", list(radius), "rmin must be > 0 (m)")
            if radius[0] > radius[1]:
                raise SceneError(v.file, "packing.radius", list(radius), "must be [rmin, rmax] with rmin <= rmax")
    if not curves and not walls and gravity != (0.0, 0.0) and pk.get("settle", file is None) is True:
        raise SceneError(v.file, "packing.settle", True, "a scene with no [[slope]] or [[wall]] has nothing to "
                         "settle against (the grains would fall out of the domain): set packing.settle = false")
    packing = PackingSpec(region=region, radius=radius, size_classes=classes,
                          seed=v.integer(pk, "packing.seed", default=0, minimum=0, maximum=MAX_SEED),
                          settle=v.boolean(pk, "packing.settle", default=file is None),
                          settle_frictionless=v.boolean(pk, "packing.settle_frictionless", default=False),
                          file=file)

    rl = v.table(raw, "release", required=False)
    check_keys(v, rl, "release", {"kind", "wall", "at", "friction", "wall_friction"})
    rkind = v.choice(rl, "release.kind", RELEASES, default="none")
    rwall = v.identifier(rl, "release.wall", default=None)
    rat = v.number(rl, "release.at", default=0.0, minimum=0.0)
    rfr = v.number(rl, "release.friction", default=None, minimum=0.0)
    rwf = v.number(rl, "release.wall_friction", default=None, minimum=0.0)
    if rkind == "gate":
        if rwall is None:
            raise SceneError(v.file, "release.wall", _NOVALUE, 'required for kind = "gate": the id of a [[wall]]')
        if not any(w.id == rwall for w in walls):
            close = difflib.get_close_matches(rwall, [w.id for w in walls], n=1)
            hint = f" (did you mean \"{close[0]}\"?)" if close else ""
            raise SceneError(v.file, "release.wall", rwall, f"no [[wall]] has this id{hint}")
        for k, val in (("friction", rfr), ("wall_friction", rwf)):
            if val is not None:
                raise SceneError(v.file, f"release.{k}", val, 'only for kind = "friction_drop"')
    elif rkind == "friction_drop":
        if rfr is None and rwf is None:
            raise SceneError(v.file, "release.friction", _NOVALUE,
                             'kind = "friction_drop" needs friction and/or wall_friction (the new values)')
        if rwall is not None:
            raise SceneError(v.file, "release.wall", rwall, 'only for kind = "gate"')
    release = Release(kind=rkind, wall=rwall, at=rat if rkind == "friction_drop" else 0.0,
                      friction=rfr, wall_friction=rwf)

    rn = v.table(raw, "run", required=False)
    check_keys(v, rn, "run", {"duration", "stop_when_kinetic_below", "dt_fraction", "output_interval", "sleep"})
    duration = v.number(rn, "run.duration", default=2.0, positive=True)
    run = RunSpec(
        duration=duration,
        stop_when_kinetic_below=v.number(rn, "run.stop_when_kinetic_below", default=1e-4,
                                         interval=(0.0, 1.0, "[0, 1)"), closed_low=True, open_high=True),
        dt_fraction=v.number(rn, "run.dt_fraction", default=0.2, positive=True),
        output_interval=v.number(rn, "run.output_interval", default=duration / 40, positive=True),
        sleep=v.boolean(rn, "run.sleep", False),
    )
    if release.kind == "friction_drop" and release.at >= duration:
        raise SceneError(v.file, "release.at", release.at, f"must be before run.duration = {duration} s")

    dm = v.table(raw, "domain", required=False)
    check_keys(v, dm, "domain", {"bounds"})
    everything = [p for c in curves for p in c.points] + [p for w in walls for p in w.points] + list(region or [])
    if "bounds" not in dm and not everything:
        raise SceneError(v.file, "domain.bounds", _NOVALUE, "required when the scene has no [[slope]], no [[wall]] "
                         "and no packing.region to size it from: [[xmin, ymin], [xmax, ymax]] (m)")
    if "bounds" in dm:
        b = v.points(dm, "domain.bounds", required=True, min_count=2)
        if len(b) != 2 or not (b[0][0] < b[1][0] and b[0][1] < b[1][1]):
            raise SceneError(v.file, "domain.bounds", [list(p) for p in b],
                             "must be [[xmin, ymin], [xmax, ymax]] with xmin < xmax and ymin < ymax")
        bounds = b
    else:
        xs = [p[0] for p in everything]
        ys = [p[1] for p in everything]
        pad = 0.1 * max(max(xs) - min(xs), max(ys) - min(ys))
        bounds = ((min(xs) - pad, min(ys) - pad), (max(xs) + pad, max(ys) + pad))
    if region is not None:
        for j, p in enumerate(region):
            if not (bounds[0][0] <= p[0] <= bounds[1][0] and bounds[0][1] <= p[1] <= bounds[1][1]):
                raise SceneError(v.file, f"packing.region[{j}]", list(p),
                                 f"lies outside domain.bounds {[list(q) for q in bounds]}")
    domain = Domain(bounds=bounds)

    scene = Scene(name=name, gravity=gravity, shape=shape, thickness=thickness, material=material,
                  slope=curves, walls=walls, packing=packing, release=release, domain=domain, run=run,
                  path=path, raw=copy.deepcopy(raw))
    scene.warnings.extend(late_warnings)
    if run.dt_fraction > 0.5:
        scene.warnings.append(f"{v.file}: run.dt_fraction = {run.dt_fraction}: above 0.5 of the critical "
                              "step; dense packings may go unstable (0.1-0.3 is usual)")
    if material.damping in ("local", "both") and material.local_damping == 0:
        scene.warnings.append(f"{v.file}: material.local_damping = 0 with damping = \"{damping}\": no local damping")
    return scene


