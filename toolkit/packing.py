"""The grains: generated packings, explicit particle files, settling, and their files.

A generated packing puts one grain per site of a square grid inside the region, with a random radius
(``R = Rmin + rand()*(Rmax - Rmin)`` as in the dissertation, or drawn from size classes) and a random
offset inside its own grid cell: no two grains overlap, and no lattice survives (a square stack whose
centres share x never collapses). Settling under gravity (sedimentation and densification of the
initial mass) is done by the reference DEM, and the result is cached by the scene's hash so every
engine starts from the same grains.
"""
from __future__ import annotations

import hashlib
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from . import fileio, machine, physics
from .errors import RunoutError, SceneError
from .geometry.distance import distance_to_segment
from .geometry.start import nearest_wall
from .fileio import atomic_open
from .particles import Particles, csv_text, read_csv

class CacheError(RunoutError):
    """The settled-packing cache folder cannot be written."""


PITCH_FACTOR = 1.1   # grid pitch in largest diameters: room for the jitter
CACHE_VERSION = "2"  # bump when generation or settling changes what they produce (2: checksum in the name)
GENERATE_BYTES_PER_SITE = 160  # peak of generate() per grid site: a dozen float64 work arrays and masks


# ---------------------------------------------------------------------------------------------
# generation


def generate(scene, seed: int | None = None, geometry=None) -> Particles:
    """A jittered grid packing of the scene's region (no overlaps, reproducible from the seed).

    Grains that would cut a wall (the region may follow a curved slope loosely) are left out."""
    spec = scene.packing
    rng = np.random.default_rng(spec.seed if seed is None else seed)
    region = np.asarray(spec.region, dtype=float)
    rmax = spec.rmax
    pitch = 2.0 * rmax * PITCH_FACTOR
    lo, hi = region.min(axis=0), region.max(axis=0)
    sites = grid_sites(spec.region, rmax)
    need, have = sites * GENERATE_BYTES_PER_SITE, machine.memory()
    if need > have:
        raise SceneError(scene.label, "packing.region", [list(p) for p in spec.region],
                         f"holds about {sites:.3g} grain sites of pitch {pitch:.3g} m (largest radius {rmax:g} m): "
                         f"generating them needs {need / 2**30:.3g} GiB, more than this machine's {have / 2**30:.3g} GiB")
    xs = np.arange(lo[0] + pitch / 2, hi[0] - pitch / 2 + 1e-12 * pitch, pitch)
    ys = np.arange(lo[1] + pitch / 2, hi[1] - pitch / 2 + 1e-12 * pitch, pitch)
    gx, gy = (a.ravel() for a in np.meshgrid(xs, ys))
    n = len(gx)
    if spec.size_classes:
        radii = np.array([c[0] for c in spec.size_classes])
        frac = np.array([c[1] for c in spec.size_classes])
        # fractions are of solid volume (mass): number weights are fraction / grain mass
        w = frac / physics.mass(scene, radii)
        r = radii[rng.choice(len(radii), size=n, p=w / w.sum())]
    else:
        rmin, rmx = spec.radius
        r = rmin + rng.random(n) * (rmx - rmin)
    room = pitch / 2 - r
    x = gx + (2 * rng.random(n) - 1) * room
    y = gy + (2 * rng.random(n) - 1) * room
    keep = _inside_polygon(x, y, region) & (_distance_to_polygon(x, y, region) >= r)
    if geometry is None:
        from .geometry import build

        geometry = build(scene)
    pts = np.stack([x, y], axis=1)
    for s in geometry.seg:
        keep &= distance_to_segment(pts, s[:2], s[2:]) >= r
    base = geometry.base
    if len(base):
        from scipy.spatial import cKDTree

        # clear of a rough base's grains as of the walls: every one within reach, radii may differ
        tree = cKDTree(np.stack([base.x, base.y], axis=1))
        reach = float(r.max()) + float(base.r.max())
        for q, near in enumerate(tree.query_ball_point(pts, reach)):
            if near and keep[q]:
                keep[q] = bool(np.all(np.hypot(base.x[near] - x[q], base.y[near] - y[q]) >= r[q] + base.r[near]))
    if not keep.any():
        raise SceneError(scene.label, "packing.region", [list(p) for p in spec.region],
                         f"no grain of radius up to {rmax:g} m fits inside the region")
    return Particles.at_rest(x[keep], y[keep], r[keep])


def grid_sites(region, rmax: float) -> int:
    """Sites of the generation grid over the region's bounding box (the particles are at most these)."""
    pitch = 2.0 * rmax * PITCH_FACTOR
    region = np.asarray(region, dtype=float)
    span = region.max(axis=0) - region.min(axis=0)
    nx, ny = (max(math.floor((s - pitch) / pitch + 1e-12) + 1, 0) for s in span)
    return int(nx) * int(ny)


def _inside_polygon(x, y, poly):
    inside = np.zeros(len(x), dtype=bool)
    n = len(poly)
    for i in range(n):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < xc)
    return inside


def _distance_to_polygon(x, y, poly):
    p = np.stack([x, y], axis=1)
    best = np.full(len(x), np.inf)
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        best = np.minimum(best, distance_to_segment(p, a, b))
    return best


def overlaps(p: Particles, tolerance: float = 0.0):
    """Pairs (i, j) whose disks overlap by more than ``tolerance`` times the smaller radius."""
    from scipy.spatial import cKDTree

    pts = np.stack([p.x, p.y], axis=1)
    tree = cKDTree(pts)
    pairs = tree.query_pairs(2.0 * float(p.r.max()), output_type="ndarray")
    if len(pairs) == 0:
        return pairs
    i, j = pairs.T
    d = np.hypot(p.x[i] - p.x[j], p.y[i] - p.y[j])
    ov = p.r[i] + p.r[j] - d
    return pairs[ov > tolerance * np.minimum(p.r[i], p.r[j])]


# ---------------------------------------------------------------------------------------------
# the packing every engine starts from


def cache_dir(scene) -> Path:
    """Where settled packings are kept: RUNOUT_CACHE, else .runout-cache beside the scene file."""
    return Path(os.environ.get("RUNOUT_CACHE", scene.path.parent / ".runout-cache"))


def packing_key(scene, seed: int) -> str:
    """Cache key of a settled packing: what settling depends on (not the run or the release)."""
    import json

    raw = {k: v for k, v in scene.raw.items() if k not in ("run", "release")}
    raw["packing"] = {k: v for k, v in raw.get("packing", {}).items() if k != "seed"}
    h = hashlib.sha256()
    for part in (CACHE_VERSION, settling_code(), json.dumps(raw, sort_keys=True), str(seed)):
        h.update(part.encode())
    return h.hexdigest()[:20]


def settling_code() -> str:
    """Hash of the code a settled packing comes from: a change to the model invalidates the cache."""
    here = Path(__file__).parent
    h = hashlib.sha256()
    # the reference DEM whole (every file of dem/: a kernel module added later is covered too)
    dem = sorted(p.relative_to(here).as_posix() for p in (here / "dem").glob("*.py"))
    for f in ["packing.py", "particles.py", "physics.py", "geometry/spline.py", "geometry/segments.py",
              "geometry/distance.py"] + dem:
        h.update((here / f).read_bytes())
    return h.hexdigest()


def needs_settling(scene) -> bool:
    """Whether the scene's packing is generated and settled (so cached)."""
    return scene.packing.file is None and scene.packing.settle


def _checksum(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def cached(scene, seed: int, look_only: bool = False):
    """The settled packing of ``seed`` from the cache, or None (never cached, or no longer intact).

    A cache file is ``packing-<key>-<checksum>.csv``, the checksum being its content's own: a file
    cut short (even at a row boundary) or edited no longer matches its name and is removed, with a
    note, so it is settled again instead of being used silently. ``look_only`` (an estimate asking
    whether settling is ahead) returns the intact file's path without reading it, and leaves a bad
    file and its note to the run."""
    folder = cache_dir(scene)
    key = packing_key(scene, seed)
    for f in sorted(folder.glob(f"packing-{key}-*.csv")):
        try:
            data = fileio.read_regular(f, fileio.LIMITS["csv"])
        except (OSError, ValueError) as exc:   # a FIFO or a device put there would block the read
            if isinstance(exc, ValueError):
                _note(f"the cached packing {f} {exc}: not used")
            continue
        if _checksum(data) == f.stem.rsplit("-", 1)[-1]:
            if look_only:
                return f
            p = read_csv(f)
            why = implausible(scene, seed, p)
            if why is None:
                return p
            # a checksum proves the file is whole, not that settling made it (anyone can write both)
            _note(f"the cached packing {f} {why}: not what settling makes of this scene; settling it again")
            continue
        if look_only:
            continue
        _note(f"the cached packing {f} does not match its checksum (cut short or changed): settling it again")
        try:
            f.unlink()
        except OSError:
            pass
    return None


def implausible(scene, seed: int, p: Particles) -> str | None:
    """Why ``p`` cannot be the settled packing of ``seed`` (None if it can): settling keeps the
    generated grains in order and drops only those that leave, so the radii are a subsequence of the
    generated ones; every grain stays inside the domain, finite; and none crosses a wall on the way
    (the straight path from its generated place to its settled one cuts no segment)."""
    start = generate(scene, seed)
    arrays = np.vstack([p.x, p.y, p.r])
    if not np.all(np.isfinite(arrays)):
        return "holds a position or radius that is not finite"
    (x0, y0), (x1, y1) = scene.domain.bounds
    if np.any((p.x < x0) | (p.x > x1) | (p.y < y0) | (p.y > y1)):
        return "holds a grain outside domain.bounds"
    idx = np.empty(len(p), np.int64)
    j = 0
    for i, r in enumerate(p.r):            # greedy: the radii in the generated order
        while j < len(start) and start.r[j] != r:
            j += 1
        if j == len(start):
            return "holds radii that are not the generated packing's, in its order"
        idx[i] = j
        j += 1
    from .geometry import build

    seg = build(scene).seg
    crossed = _paths_crossing(np.stack([start.x[idx], start.y[idx]], 1), np.stack([p.x, p.y], 1), seg)
    if crossed >= 0:
        return f"has grain {crossed} on the other side of a wall from where it was generated"
    alone = unsupported(scene, p)
    if alone >= 0:
        return (f"has grain {alone} alone in space, farther than its radius from every grain and wall: settling "
                "leaves every grain resting on something")
    return None


def unsupported(scene, p: Particles) -> int:
    """The first grain of a packing at rest that touches nothing within its own radius -- no grain, no
    base grain, no wall -- or -1. Settling ends at rest, so every grain rests on something (a rattler in
    its cage is within a fraction of a radius of its neighbours); a grain floating far below an open floor
    end, say, was not put there by settling (1 m/s^2 of gravity settles nothing: no such check then)."""
    if len(p) == 0 or not np.hypot(*scene.gravity) > 0:
        return -1
    from scipy.spatial import cKDTree

    from .geometry import build

    g = build(scene)
    x, y, r = (np.asarray(v, float) for v in (p.x, p.y, p.r))
    bx, by, br = (np.concatenate([v, getattr(g.base, k)]) for v, k in ((x, "x"), (y, "y"), (r, "r")))
    gap = np.full(len(x), np.inf)
    if len(bx) > 1:
        # the nearest few centres hold every grain touching this one (at most 6 of equal size in 2D); a gap
        # farther than the radius is what is looked for, so a bigger grain just past them changes nothing
        k = min(13, len(bx))
        d, j = cKDTree(np.stack([bx, by], 1)).query(np.stack([x, y], 1), k=k)
        g_ij = d[:, 1:] - r[:, None] - br[j[:, 1:]]
        gap = g_ij.min(axis=1)
    walls = nearest_wall(g, p, reach=2.0 * float(r.max()))[0] - r if g.n_segments else np.full(len(x), np.inf)
    alone = np.flatnonzero((gap > r) & (walls > r))
    return int(alone[0]) if len(alone) else -1


def _paths_crossing(a, b, seg, chunk: int = 1 << 21) -> int:
    """The first i whose path a[i] -> b[i] properly crosses a segment of ``seg`` (rows x0 y0 x1 y1), or -1."""
    if len(seg) == 0 or len(a) == 0:
        return -1
    s0, s1 = seg[:, :2], seg[:, 2:]
    d = s1 - s0
    step = max(chunk // len(seg), 1)
    for k in range(0, len(a), step):
        p0, p1 = a[k:k + step, None, :], b[k:k + step, None, :]
        e = p1 - p0

        def cross(u, v):
            return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

        hit = ((cross(d, p0 - s0) * cross(d, p1 - s0) < 0) & (cross(e, s0 - p0) * cross(e, s1 - p0) < 0)).any(axis=1)
        if hit.any():
            return int(k + np.flatnonzero(hit)[0])
    return -1


def cache_problem(scene) -> str | None:
    """Why a settled packing could not be cached (the folder cannot be made or written), or None."""
    folder = cache_dir(scene)
    return writable_problem(folder)


def writable_problem(folder) -> str | None:
    """Why files cannot be written in ``folder``, or None. A folder that does not exist yet is judged
    by its nearest existing parent (where it would be made); nothing is left behind.

    Tried by writing a file, not by the permission bits: root ignores those, a read-only mount does not."""
    folder = Path(folder)
    for part in folder.parts:
        if len(part.encode("utf-8", "surrogateescape")) > 255:
            return f"cannot write in {folder} (a folder name is longer than 255 bytes, the file-system limit)"
    probe = folder
    try:
        while not probe.exists() and probe != probe.parent:
            if probe.is_symlink():  # a dangling link: making the folder would fail
                return f"cannot write in {folder} ({probe} is a broken symbolic link)"
            probe = probe.parent
        if not probe.is_dir():
            return f"cannot write in {folder} ({probe} is not a folder)"
        fd, tmp = tempfile.mkstemp(dir=probe, prefix=".runout-write-test.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        from .errors import disk_full_advice

        full = f"; {disk_full_advice(exc)}" if disk_full_advice(exc) else ""
        return f"cannot write in {folder} ({exc.strerror or exc}{full})"
    return None


def initial(scene, seed: int | None = None, use_cache: bool = True, progress=None) -> Particles:
    """The particles a run starts from: explicit, or generated and (if asked) settled, cached.

    ``seed`` overrides ``packing.seed`` (for runs over several packings). Settling is refused before
    it starts when its result could not be cached (RUNOUT_CACHE names another folder)."""
    spec = scene.packing
    if spec.file is not None:
        return read_csv(spec.file, scene.label)
    seed = spec.seed if seed is None else seed
    if not spec.settle:
        return generate(scene, seed)
    if use_cache:
        found = cached(scene, seed)
        if found is not None:
            return found
        problem = cache_problem(scene)
        if problem:
            raise CacheError(f"the settled packing cannot be cached: {problem}; set RUNOUT_CACHE to a folder "
                             "you can write (settling was not started)")
    from .dem.settle import settle

    p = settle(scene, generate(scene, seed), progress=progress)
    if use_cache:
        data = csv_text(p).encode()   # bytes: the checksum is of exactly what lands on disk
        path = cache_dir(scene) / f"packing-{packing_key(scene, seed)}-{_checksum(data)}.csv"
        try:
            # the cache is no run's output, also where it lies inside a run folder: never recorded there
            with atomic_open(path, "wb", claim=False) as fh:
                fh.write(data)
        except OSError as exc:  # late (the folder was writable when settling began): keep the work, say so
            _note(f"the settled packing could not be cached in {path} ({exc.strerror or exc}); it will be "
                  "settled again next time")
    return p


def _note(text: str):
    print(f"note: {text}", file=sys.stderr)


OVERLAP_WARNING = 0.01  # of the smaller radius: deeper than the contacts of a packing at rest


def check_warnings(scene, p: Particles, geometry) -> list:
    """Suspicious but legal: initial overlaps, grains cut by a wall, grains above no wall."""
    out = []
    bad = overlaps(p, OVERLAP_WARNING)
    if len(bad):
        out.append(f"{scene.label}: packing: {len(bad)} initial overlaps deeper than {OVERLAP_WARNING:.0%} of a radius "
                   f"(e.g. {int(bad[0][0])} and {int(bad[0][1])}); they push apart at the first steps")
    pts = np.stack([p.x, p.y], axis=1)
    cut = np.zeros(len(p), dtype=bool)
    if len(p) and geometry.n_segments:
        cut = nearest_wall(geometry, p)[0] < p.r * (1 - OVERLAP_WARNING)
    if cut.any():
        out.append(f"{scene.label}: packing: {int(cut.sum())} particles overlap a wall at the start "
                   f"(e.g. particle {int(np.flatnonzero(cut)[0])})")
    g = np.asarray(scene.gravity, float)
    if np.hypot(*g) > 0:
        below = _has_wall_along(pts, g / np.hypot(*g), geometry)
        if not below.all():
            out.append(f"{scene.label}: packing: {int((~below).sum())} particles have no wall below them "
                       "(in the direction of gravity): they will fall out of the domain")
    return out


def _has_wall_along(pts, direction, geometry):
    """Whether a ray from each point along ``direction`` hits any segment."""
    hit = np.zeros(len(pts), dtype=bool)
    dx, dy = direction
    for x0, y0, x1, y1 in geometry.seg:
        ex, ey = x1 - x0, y1 - y0
        den = dx * ey - dy * ex
        if abs(den) < 1e-300:
            continue
        qx, qy = x0 - pts[:, 0], y0 - pts[:, 1]
        t = (qx * ey - qy * ex) / den        # along the ray
        u = (qx * dy - qy * dx) / den        # along the segment
        hit |= (t >= 0) & (u >= 0) & (u <= 1)
    return hit
