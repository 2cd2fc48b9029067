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
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .errors import SceneError, _NOVALUE, shown

SHAPES = ("sphere", "disk")
DAMPING = ("viscous", "local", "both", "none")
CURVE_KINDS = ("spline", "pchip", "polyline")   # cubic curves cut into chords, or straight as given
RELEASES = ("gate", "friction_drop", "none")
RESTITUTION_MODELS = ("exact", "linear")
ROLLING_MODELS = ("constant", "epsd")

# What the strings of a scene may hold (docs/safety.md). A scene file is data shared like a document:
# its strings reach file names, engine inputs and terminals, so they are held to what is harmless in all.
ID_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"   # slope/wall ids, release.wall: they name files
ID_RULE = ("1 to 64 characters from A-Z a-z 0-9 _ . -, starting with a letter or a digit (ids name files "
           "and engine objects)")
# device names of Windows: a file geometry/<id>.stl of one of them cannot be opened there
RESERVED_IDS = {"con", "prn", "aux", "nul", *(f"com{k}" for k in range(1, 10)), *(f"lpt{k}" for k in range(1, 10))}
MAX_NAME = 128                 # characters of scene.name
MAX_PATH = 1024                # characters of packing.file
MAX_PATH_PART = 255            # bytes (UTF-8) of one folder or file name in packing.file (the usual file-system limit)
MAX_SEGMENTS = 100_000         # slope[i].segments, and points of a polyline: 10 um chords on a 1 m slope
MAX_SPLINE_POINTS = 10_000     # control points of a spline (its cut samples 400 points per span)
MAX_REGION_POINTS = 10_000     # corners of packing.region (generation tests every grain against every edge)
TOLERANCE_FLOOR = 1e-9         # slope[i].tolerance / the curve's size: below it the cut is round-off and never ends
ALLOW_EXTERNAL = "RUNOUT_ALLOW_EXTERNAL_FILES"  # =1: packing.file may name a file outside the scene's folder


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
class Curve:
    id: str
    kind: str               # spline | pchip | polyline
    points: tuple           # ((x, y), ...) m
    tolerance: float | None  # m, largest curve-chord distance (spline, pchip)
    segments: int | None    # uniform-in-arc-length segment count (spline, pchip)
    friction: float | None  # overrides material.wall_friction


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
    v = _Validator(path.name)
    _keys(v, raw, "", {"scene", "material", "slope", "wall", "packing", "release", "domain", "run"})

    sc = v.table(raw, "scene", required=True)
    _keys(v, sc, "scene", {"name", "gravity", "shape", "thickness"})
    name = v.name(sc, "scene.name", required=True)
    gravity = v.point(sc, "scene.gravity", default=(0.0, -9.81))
    shape = v.choice(sc, "scene.shape", SHAPES, default="sphere")
    thickness = v.number(sc, "scene.thickness", default=None, positive=True)
    if shape == "disk" and thickness is None:
        raise SceneError(v.file, "scene.thickness", _NOVALUE, 'required when shape = "disk" (m)')

    mt = v.table(raw, "material", required=True)
    _keys(v, mt, "material", {"density", "kn", "kt", "friction", "wall_friction", "restitution",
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
        _keys(v, c, key, {"id", "kind", "points", "tolerance", "segments", "friction"})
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
                            friction=v.number(c, f"{key}.friction", default=None, minimum=0.0)))

    walls = []
    for i, w in enumerate(v.array_of_tables(raw, "wall")):
        key = f"wall[{i}]"
        _keys(v, w, key, {"id", "points", "friction"})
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
    _keys(v, pk, "packing", {"region", "radius", "size_classes", "seed", "settle", "settle_frictionless",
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
        if _polygon_area(region) == 0.0:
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
                          seed=v.integer(pk, "packing.seed", default=0, minimum=0),
                          settle=v.boolean(pk, "packing.settle", default=file is None),
                          settle_frictionless=v.boolean(pk, "packing.settle_frictionless", default=False),
                          file=file)

    rl = v.table(raw, "release", required=False)
    _keys(v, rl, "release", {"kind", "wall", "at", "friction", "wall_friction"})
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
    _keys(v, rn, "run", {"duration", "stop_when_kinetic_below", "dt_fraction", "output_interval"})
    duration = v.number(rn, "run.duration", default=2.0, positive=True)
    run = RunSpec(
        duration=duration,
        stop_when_kinetic_below=v.number(rn, "run.stop_when_kinetic_below", default=1e-4,
                                         interval=(0.0, 1.0, "[0, 1)"), closed_low=True, open_high=True),
        dt_fraction=v.number(rn, "run.dt_fraction", default=0.2, positive=True),
        output_interval=v.number(rn, "run.output_interval", default=duration / 40, positive=True),
    )
    if release.kind == "friction_drop" and release.at >= duration:
        raise SceneError(v.file, "release.at", release.at, f"must be before run.duration = {duration} s")

    dm = v.table(raw, "domain", required=False)
    _keys(v, dm, "domain", {"bounds"})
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


def polyline_crossing(points, closed: bool = False, max_pairs: int = 50_000_000):
    """The first pair (i, j), i < j, of segments of the chain through ``points`` (segment k joins
    points k and k+1; with ``closed`` the last joins the last point to the first) that touch or cross
    without being neighbours, or None.

    Segments are swept in order of their low end along the chain's longer axis, so a slope that runs
    along x (or a wall along y) costs about O(n log n); a chain folded onto itself more than
    ``max_pairs`` candidate pairs deep is not searched further (None)."""
    import numpy as np

    p = np.asarray(points, dtype=float)
    q = np.roll(p, -1, axis=0) if closed else p[1:]
    a = p if closed else p[:-1]
    n = len(a)
    if n < 3:
        return None
    axis = int(np.ptp(p[:, 1]) > np.ptp(p[:, 0]))
    lo, hi = np.minimum(a, q), np.maximum(a, q)
    order = np.argsort(lo[:, axis], kind="stable")
    sorted_lo = lo[order, axis]
    scale = max(float(np.abs(p).max()), 1e-300)
    eps = 1e-12 * scale
    tol = eps * scale          # orientations are lengths squared

    def orient(o, u, w):
        return (u[..., 0] - o[..., 0]) * (w[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (w[..., 0] - o[..., 0])

    other = 1 - axis
    best, work = None, 0
    for pos, i in enumerate(order):
        end = int(np.searchsorted(sorted_lo, hi[i, axis] + eps, side="right"))
        work += end - pos - 1
        if work > max_pairs:
            return best
        js = order[pos + 1:end]
        js = js[(lo[js, other] <= hi[i, other] + eps) & (hi[js, other] >= lo[i, other] - eps)]
        gap = np.abs(js - i)   # neighbours share an end point by construction
        js = js[(gap > 1) & ~(closed & (gap == n - 1))]
        if len(js) == 0:
            continue
        d1, d2 = orient(a[i], q[i], a[js]), orient(a[i], q[i], q[js])
        d3, d4 = orient(a[js], q[js], a[i]), orient(a[js], q[js], q[i])
        proper = (((d1 > tol) & (d2 < -tol)) | ((d1 < -tol) & (d2 > tol))) & \
                 (((d3 > tol) & (d4 < -tol)) | ((d3 < -tol) & (d4 > tol)))
        touching = np.zeros(len(js), dtype=bool)
        for d, pt in ((d1, a[js]), (d2, q[js])):       # an end of j on segment i
            touching |= (np.abs(d) <= tol) & _within(pt, a[i], q[i], eps)
        for d, pt in ((d3, a[i]), (d4, q[i])):         # an end of i on segment j
            touching |= (np.abs(d) <= tol) & _within(np.broadcast_to(pt, (len(js), 2)), a[js], q[js], eps)
        hit = js[proper | touching]
        if len(hit):
            pair = (min(int(i), int(hit.min())), max(int(i), int(hit.min())))
            best = pair if best is None or pair < best else best
    return best


def _within(pt, a, b, eps):
    """Whether points ``pt`` lie in the bounding boxes of segments a-b (with a margin eps)."""
    import numpy as np

    return ((pt[..., 0] >= np.minimum(a[..., 0], b[..., 0]) - eps) & (pt[..., 0] <= np.maximum(a[..., 0], b[..., 0]) + eps)
            & (pt[..., 1] >= np.minimum(a[..., 1], b[..., 1]) - eps) & (pt[..., 1] <= np.maximum(a[..., 1], b[..., 1]) + eps))


def _polygon_area(pts) -> float:
    return 0.5 * abs(sum(pts[i][0] * pts[i - 1][1] - pts[i - 1][0] * pts[i][1] for i in range(len(pts))))


def _keys(v: "_Validator", table: dict, where: str, allowed: set):
    for k in table:
        if k not in allowed:
            close = difflib.get_close_matches(k, sorted(allowed), n=1)  # the key is shown escaped by SceneError
            hint = f' (did you mean "{close[0]}"?)' if close else f" (allowed: {', '.join(sorted(allowed))})"
            key = f"{where}.{k}" if where else k
            raise SceneError(v.file, key, table[k], f"unknown key{hint}")


MAGNITUDE = 1e30   # the largest magnitude of a scene number, and 1/that the smallest but 0

class _Validator:
    """Typed getters that raise SceneError with the key path."""

    def __init__(self, file: str):
        self.file = file

    def _get(self, table, key, required, default):
        name = key.rsplit(".", 1)[-1]
        if name not in table:
            if required:
                raise SceneError(self.file, key, _NOVALUE, "missing (required)")
            return False, default
        return True, table[name]

    def table(self, raw, key, required):
        if key not in raw:
            if required:
                raise SceneError(self.file, f"[{key}]", _NOVALUE, "missing table (required)")
            return {}
        val = raw[key]
        if not isinstance(val, dict):
            raise SceneError(self.file, key, val, f"must be a table [{key}]")
        return val

    def array_of_tables(self, raw, key):
        val = raw.get(key, [])
        if not isinstance(val, list) or not all(isinstance(t, dict) for t in val):
            raise SceneError(self.file, key, val, f"must be an array of tables [[{key}]]")
        return val

    def string(self, table, key, required=False, default=None):
        found, val = self._get(table, key, required, default)
        if found and (not isinstance(val, str) or not val.strip()):
            raise SceneError(self.file, key, val, "must be a non-empty string")
        return val

    def identifier(self, table, key, required=False, default=None):
        """An id (slope, wall, release.wall): :data:`ID_PATTERN`, not a reserved device name."""
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        if not isinstance(val, str):
            raise SceneError(self.file, key, val, f"must be a string: {ID_RULE}")
        if not re.fullmatch(ID_PATTERN, val):
            bad = next((ch for ch in val if not re.fullmatch(r"[A-Za-z0-9_.-]", ch)), None)
            why = (f"has {len(val)} characters" if len(val) > 64 else "is empty" if not val
                   else f"starts with {shown(val[0])!r}" if bad is None
                   else f"holds {_describe_char(bad)}")
            raise SceneError(self.file, key, val, f"not a valid id: it {why}; an id is {ID_RULE}")
        if val.lower() in RESERVED_IDS:
            raise SceneError(self.file, key, val, "a reserved device name on Windows (con, prn, aux, nul, com1-9, "
                             "lpt1-9): its file geometry/<id>.stl could not be opened there")
        return val

    def name(self, table, key, required=False, default=None):
        """A human name: printable text (no control, separator or format character), at most MAX_NAME."""
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        if not isinstance(val, str) or not val.strip():
            raise SceneError(self.file, key, val, "must be a non-empty string")
        if len(val) > MAX_NAME:
            raise SceneError(self.file, key, val, f"is {len(val)} characters long: at most {MAX_NAME}")
        bad = next((k for k, ch in enumerate(val) if not ch.isprintable()), None)
        if bad is not None:
            raise SceneError(self.file, key, val, f"holds {_describe_char(val[bad])} at character {bad + 1}: a name "
                             "is printable text on one line (letters, digits, punctuation, symbols, spaces U+0020)")
        return val

    def scene_file(self, text, key, scene_path: Path) -> Path:
        """A file the scene names (packing.file): printable, bounded, inside the scene's folder.

        A shared scene must not make runout read (and so show or copy into a case) a file of the
        machine it runs on, e.g. /etc/shadow or ~/.ssh: a path is resolved (symbolic links followed)
        and must lie in the scene's folder or below it, unless RUNOUT_ALLOW_EXTERNAL_FILES=1."""
        bad = next((k for k, ch in enumerate(text) if not ch.isprintable()), None)
        if bad is not None:
            raise SceneError(self.file, key, text, f"holds {_describe_char(text[bad])} at character {bad + 1}: "
                             "a file name is printable text")
        if len(text) > MAX_PATH:
            raise SceneError(self.file, key, text, f"is {len(text)} characters long: at most {MAX_PATH}")
        for part in Path(text).parts:
            if len(part.encode("utf-8", "surrogatepass")) > MAX_PATH_PART:
                raise SceneError(self.file, key, text, f"a folder or file name in it is longer than {MAX_PATH_PART} "
                                 "bytes (what file systems allow)")
        folder = scene_path.parent
        fpath = folder / text
        try:
            inside = fpath.resolve().is_relative_to(folder.resolve())
            exists = fpath.is_file()
        except (OSError, RuntimeError) as exc:  # a loop of links, a name the system refuses
            raise SceneError(self.file, key, text, f"cannot be looked up ({getattr(exc, 'strerror', None) or exc})") from None
        if not inside and os.environ.get(ALLOW_EXTERNAL) != "1":
            raise SceneError(self.file, key, text, f"lies outside the scene's folder ({shown(folder.resolve())}): a "
                             "scene may name only files in its own folder or below it, so a shared scene cannot "
                             f"read the files of the machine it runs on (set {ALLOW_EXTERNAL}=1 to allow it)")
        if not exists:
            raise SceneError(self.file, key, text, f"no such file (looked for {shown(fpath)})")
        return fpath

    def boolean(self, table, key, default):
        found, val = self._get(table, key, False, default)
        if found and not isinstance(val, bool):
            raise SceneError(self.file, key, val, "must be true or false")
        return val

    def choice(self, table, key, options, default):
        found, val = self._get(table, key, False, default)
        if found and val not in options:
            close = difflib.get_close_matches(str(val), options, n=1)
            hint = f' (did you mean "{close[0]}"?)' if close else ""
            raise SceneError(self.file, key, val, f"must be one of {', '.join(map(repr, options))}{hint}")
        return val

    def _as_float(self, key, val, what="a number"):
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise SceneError(self.file, key, val, f"must be {what}")
        try:
            val = float(val)
        except OverflowError:
            raise SceneError(self.file, key, _NOVALUE, f"an integer too large for a number (at most {MAGNITUDE:g})") from None
        if not math.isfinite(val):
            raise SceneError(self.file, key, val, "must be finite")
        if val != 0.0 and not (1.0 / MAGNITUDE <= abs(val) <= MAGNITUDE):
            # a denormal density or a 1e-300 restitution divides by zero in every engine; 1e300 overflows
            raise SceneError(self.file, key, val, f"must be 0 or between {1 / MAGNITUDE:g} and {MAGNITUDE:g} in "
                             "magnitude (SI units: no scene needs more, and the engines' arithmetic breaks beyond)")
        return val

    def number(self, table, key, required=False, default=None, positive=False, minimum=None,
               interval=None, closed_low=False, open_high=False):
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        val = self._as_float(key, val)
        if positive and val <= 0:
            raise SceneError(self.file, key, val, "must be > 0")
        if minimum is not None and val < minimum:
            raise SceneError(self.file, key, val, f"must be >= {minimum:g}")
        if interval is not None:
            lo, hi, text = interval
            low_ok = val >= lo if closed_low else val > lo
            high_ok = val < hi if open_high else val <= hi
            if not (low_ok and high_ok):
                raise SceneError(self.file, key, val, f"must be in {text}")
        return val

    def integer(self, table, key, required=False, default=None, minimum=None, maximum=None):
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        if isinstance(val, bool) or not isinstance(val, int):
            raise SceneError(self.file, key, val, "must be an integer")
        if minimum is not None and val < minimum:
            raise SceneError(self.file, key, val, f"must be >= {minimum}")
        if maximum is not None and val > maximum:
            raise SceneError(self.file, key, val, f"must be <= {maximum}")
        return val

    def point(self, table, key, required=False, default=None):
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        if not isinstance(val, list) or len(val) != 2:
            raise SceneError(self.file, key, val, "must be a pair of numbers [a, b]")
        return tuple(self._as_float(key, x, "a pair of numbers [a, b]") for x in val)

    def points(self, table, key, required=False, min_count=1, max_count=None):
        found, val = self._get(table, key, required, None)
        if not found:
            return None
        if not isinstance(val, list) or len(val) < min_count:
            raise SceneError(self.file, key, val, f"must be a list of at least {min_count} [x, y] points")
        if max_count is not None and len(val) > max_count:
            raise SceneError(self.file, key, _NOVALUE, f"has {len(val)} points: at most {max_count}")
        out = []
        for j, p in enumerate(val):
            if not isinstance(p, list) or len(p) != 2:
                raise SceneError(self.file, f"{key}[{j}]", p, "must be a point [x, y]")
            out.append(tuple(self._as_float(f"{key}[{j}]", x, "a point [x, y] of numbers") for x in p))
        return tuple(out)

    def size_classes(self, table, key):
        val = table["size_classes"]
        if not isinstance(val, list) or not val:
            raise SceneError(self.file, key, val, "must be a non-empty list of {radius, fraction} tables")
        out = []
        for j, c in enumerate(val):
            k = f"{key}[{j}]"
            if not isinstance(c, dict):
                raise SceneError(self.file, k, c, "must be a table {radius = R, fraction = F}")
            _keys(self, c, k, {"radius", "fraction"})
            out.append((self.number(c, f"{k}.radius", required=True, positive=True),
                        self.number(c, f"{k}.fraction", required=True, positive=True)))
        total = sum(f for _, f in out)
        if abs(total - 1.0) > 1e-6:
            raise SceneError(self.file, key, val, f"fractions must add up to 1 (they add up to {total:g})")
        return tuple(out)


def _describe_char(ch: str) -> str:
    """``a line feed (U+000A)``: a character named, never shown raw."""
    import unicodedata

    names = {"\n": "a line feed", "\r": "a carriage return", "\t": "a tab", "\x00": "a NUL character",
             " ": "a space"}
    name = names.get(ch) or f"the character {unicodedata.name(ch, 'unnamed').lower()}"
    return f"{name} (U+{ord(ch):04X})"
