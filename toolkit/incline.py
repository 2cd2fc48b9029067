"""Validation on a rough incline: the thickness h_stop(theta) of the layer a flow leaves when it stops
(Pouliquen 1999, Phys. Fluids 11; Pouliquen & Forterre 2002, JFM 453), ``runout validate incline``.

A reservoir of grains stands on a long rough incline (fixed grains of the mean radius, touching: the
glued beads of the experiments) between a back wall and a gate; the gate is removed at t = 0, the
grains flow down and the tail of the flow stops as a layer. The incline is the floor of the scene and
gravity is tilted by theta, so y is the depth normal to the bed and x the distance down it; the
reservoir's packing region has its top level (normal to gravity), so it settles at rest at any angle.

Each run's final deposit is measured (:func:`toolkit.analysis.hstop.measure_deposit`) where the flow's
tail stopped: from 5 mean diameters beyond the gate, over 50, in bins of two mean diameters. That is the
experiments' h_stop: the thickness at which a layer stops once its supply is cut. Farther down, the
deposit was left by the flow's fast front, which runs on while thinner than h_stop (its momentum;
Pouliquen's h_start > h_stop): measured there, a dam break gives a deposit that depends on the bed's
length. Measured:

* ``h_top``: the median over the bins of the top of the highest grain above the base grains' tops
  (a profilometer's thickness, as the experiments measure it; an empty bin counts as 0);
* ``h_solid``: the solid held per unit length of bed (sum of pi r^2 over the span's width): the
  thickness the layer would have with no voids, which needs no surface;
* what the deposit is: ``layer`` (its thickness, fitted across the span, has a surface within 2 degrees
  of the bed; its thickness is h_stop), ``heap`` (it thickens towards the reservoir: the incline is
  below theta1, where h_stop has no finite value, and the deposit's surface angle is given),
  ``uneven`` (it thickens downstream: a lump stopped in the tail), ``held`` (the release stopped on
  the bed as one mass, under 5 % of its grains running off the end: near theta1 its surface stands at
  the angle of repose, within 2 degrees of the bed, and its thickness is set by the reservoir, not by a
  passing flow thinning to h_stop), ``thin`` (one grain deep or less:
  less solid than a monolayer, or holes in over a quarter of the span's bins -- grains caught in the
  base's pockets, which hold them to about 30 degrees whatever the flow does, so an h_stop of a grain or
  less cannot be measured on this base), ``short`` (the deposit, to its farthest grain, reaches less
  than 105 diameters beyond the gate: its tail cannot be told from its front), ``moving`` (more than
  5 % of the span's grains still faster than the at-rest speed at the end) or ``none`` (no grain beyond
  the span's start).

Only layers enter the fit of Pouliquen's law (:func:`toolkit.analysis.fits.hstop_fit`); the report
lists every run with what it was and why.
"""
from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import fileio, studyfolder
from . import scene as scene_mod
from .analysis.fits import hstop_fit
from .analysis.hstop import KINDS, measure_deposit
from .errors import RunoutError

R_MEAN = 0.001          # m: mean grain radius (d = 2 mm)
SPREAD = 0.2            # radii uniform in r_mean x [1 - SPREAD, 1 + SPREAD]
SETTLED_FRACTION = 0.60  # settled height over the generated region's (the collapse study's measure)

# angles (degrees), packings, reservoir (length, height in mean diameters), incline length (d), duration (s)
STUDIES = {"full": {"angles": (18.0, 19.0, 20.0, 20.5, 21.0, 21.5, 22.0, 23.0, 24.0), "seeds": 3,
                    "reservoir": (50.0, 25.0), "length": 350.0, "duration": 5.0},
           "quick": {"angles": (21.0, 21.5, 22.0, 22.5), "seeds": 2,
                     "reservoir": (40.0, 20.0), "length": 300.0, "duration": 3.5}}


def incline_raw(theta: float, seed: int = 1, reservoir=(50.0, 25.0), length: float = 350.0,
                duration: float = 6.0, r_mean: float = R_MEAN, spread: float = SPREAD, friction: float = 0.5,
                restitution: float = 0.5, rolling_friction: float = 0.1, rolling_model: str = "epsd",
                name: str | None = None) -> dict:
    """The raw tables of one incline run (SI units; lengths of ``reservoir`` and ``length`` in mean
    diameters): a reservoir ``reservoir[0]`` long and about ``reservoir[1]`` deep (settled, at its back
    wall) behind a gate, on a rough bed ``length`` long; gravity at ``theta`` degrees to the bed's normal.
    The base grains are of the mean radius, touching, with the grains' friction; the material as the
    column collapse's, with the elastic-plastic rolling law (a layer at rest needs its static regime)."""
    if not 0.0 < theta < 60.0:
        raise RunoutError(f"incline: theta {theta} degrees: must be between 0 and 60")
    if not (reservoir[0] >= 5 and reservoir[1] >= 2 and length >= 2 * reservoir[0] and duration > 0):
        raise RunoutError(f"incline: reservoir {reservoir}, length {length}, duration {duration}: need a reservoir "
                          "at least 5 x 2 diameters, a bed at least twice its length and a positive duration")
    d = 2.0 * r_mean
    g, th = 9.81, math.radians(theta)
    L, H = reservoir[0] * d, reservoir[1] * d
    x_end = length * d
    rise = L * math.tan(th)            # a level top (normal to gravity) rises along the bed by L tan(theta)
    top = (H + rise) / SETTLED_FRACTION
    wall_top = 1.15 * top + 2 * d
    rb = r_mean
    return {
        "scene": {"name": name or f"incline theta={theta:g}", "gravity": [g * math.sin(th), -g * math.cos(th)],
                  "shape": "sphere"},
        "material": {"density": 2650.0, "kn": 1.0e4, "kt": 5.0e3, "friction": float(friction),
                     "wall_friction": float(friction), "restitution": float(restitution), "damping": "viscous",
                     "rolling_friction": float(rolling_friction), "rolling_model": rolling_model},
        # centres on y = -rb: the base's tops at y = 0, the bed the thickness is measured from
        "slope": [{"id": "bed", "kind": "polyline", "points": [[-2 * d, -rb], [x_end, -rb]],
                   "roughness": {"radius": rb, "spacing": 2.0 * rb}}],
        "wall": [{"id": "back", "points": [[0.0, -rb], [0.0, wall_top]]},
                 {"id": "gate", "points": [[L, -rb], [L, wall_top]]}],
        "packing": {"region": [[0.0, 0.0], [L, 0.0], [L, H / SETTLED_FRACTION + rise], [0.0, H / SETTLED_FRACTION]],
                    "radius": [r_mean * (1.0 - spread), r_mean * (1.0 + spread)], "seed": int(seed), "settle": True},
        "release": {"kind": "gate", "wall": "gate"},
        "domain": {"bounds": [[-5 * d, -5 * d], [x_end + 2 * d, wall_top + 5 * d]]},
        "run": {"duration": float(duration), "stop_when_kinetic_below": 1e-4, "dt_fraction": 0.2,
                "output_interval": round(duration / 24.0, 4)},
    }


# ----------------------------------------------------------------------------------------------
# measuring a run


def measure(run_dir) -> dict:
    """The deposit of one incline run folder (:func:`measure_deposit` on its final state) with ``theta``
    (degrees), ``d`` (m), ``n_particles``, ``lost``, ``at_rest`` and ``stop``; {} if it has no result."""
    from . import compare, physics, results

    res = results.read(run_dir)
    stop, at_rest, usable, why = compare.run_stop(res.info)
    if not usable or not res.frames:
        return {}
    raw = res.info.get("scene_raw")
    sc = scene_mod.from_dict(raw, Path(run_dir) / "scene.toml") if raw else None
    if sc is None or sc.release.kind != "gate":
        return {}
    gx, gy = sc.gravity
    theta = math.degrees(math.atan2(gx, -gy))
    gate = next(w for w in sc.walls if w.id == sc.release.wall)
    x_gate = float(np.asarray(gate.points, float)[:, 0].min())
    p0, _ = res.frame(0)
    d = 2.0 * float(p0.r.mean())
    rest = physics.rest_rule(sc, float(p0.r.min()), float(p0.r.max())).speed
    p = res.final
    lost = int(res.info.get("lost", 0) or 0)
    m = measure_deposit(p.x, p.y, p.r, np.hypot(p.vx, p.vy), x_gate, d, rest, base_top=0.0, theta=theta,
                        ran_off=lost / max(len(p0.x), 1))
    m.update(theta=theta, d=d, n_particles=len(p0.x), lost=res.info.get("lost", 0), at_rest=at_rest, stop=stop,
             rest_speed=rest)
    if not at_rest:
        m["note"] = why
    return m


# ----------------------------------------------------------------------------------------------
# the study


@dataclass
class Angle:
    theta: float
    label: str = ""
    settings: dict = field(default_factory=dict)

    def __post_init__(self):
        self.label = self.label or f"theta={self.theta:g}"


def _scene_for(pt: Angle, out: Path, fixed: dict, seed: int, spec: dict):
    from .validate import study_scene

    raw = incline_raw(pt.theta, seed=seed, reservoir=spec["reservoir"], length=spec["length"],
                      duration=spec["duration"])
    return study_scene(raw, out / "scenes" / (fileio.folder_name(pt.label, 180) + ".toml"), fixed,
                       f"validate incline: {pt.label}", f"# validation rough incline, {pt.label} (toolkit.incline)")


def tasks_for(points, out: Path, seeds, fixed, force, spec, engine="ref", options=None) -> list:
    from .sweep import Task

    tasks = []
    for pt in points:
        for s in seeds:
            sc = _scene_for(pt, out, fixed, s, spec)
            run_dir = out / "runs" / engine / fileio.folder_name(pt.label, 180) / f"seed-{s}"
            tasks.append((pt, s, Task(label=pt.label, seed=s, run_dir=str(run_dir), raw=sc.raw, path=str(sc.path),
                                      engine=engine, options=dict(options or {}), force=force)))
    return tasks


def execute(tasks, jobs, stream) -> list:
    from . import sweep

    rows = sweep.execute_tasks([t for _, _, t in tasks], jobs, stream)
    for (pt, s, t), row in zip(tasks, rows):
        try:
            row["deposit"] = measure(t.run_dir) if row.get("status") == "ok" else {}
        except Exception as exc:  # noqa: BLE001 -- one run that cannot be measured must not sink a study; say why
            row["deposit"] = {}
            row["message"] = f"{row.get('message', '')}; deposit measures: {type(exc).__name__}: {exc}"
        row.update(point=pt.label, theta=pt.theta, engine=t.engine)
    return rows


def angle_table(points, rows) -> list:
    """Per angle: how many runs made each kind of deposit, and the mean and sd of h_top and h_solid
    (diameters) over its layers."""
    out = []
    for pt in points:
        rs = [r for r in rows if r["point"] == pt.label]
        deps = [r["deposit"] for r in rs if r.get("deposit")]
        layers = [d for d in deps if d["kind"] == "layer"]
        entry = {"theta": pt.theta, "label": pt.label, "runs": len(rs),
                 "kinds": {k: sum(1 for d in deps if d["kind"] == k) for k in KINDS},
                 "failed": [f"seed {r['seed']}: {r['status']}, stop {r.get('stop')} ({r.get('message', '')})"
                            for r in rs if not r.get("deposit")],
                 "wall_seconds": float(sum(r.get("wall_seconds") or 0.0 for r in rs))}
        for key in ("h_top", "h_solid"):
            v = np.asarray([d[key] for d in layers], float)
            entry[key] = {"mean": float(v.mean()) if len(v) else None,
                          "sd": float(v.std(ddof=1)) if len(v) > 1 else None, "n": int(len(v))}
        heaps = [d["surface_angle"] for d in deps if d["kind"] in ("heap", "held") and d.get("surface_angle") is not None]
        entry["heap_surface_angle"] = float(np.mean(heaps)) if heaps else None
        out.append(entry)
    return out


def fits_of(rows) -> dict:
    """Pouliquen's law fitted to the layers of every run, by each thickness measure."""
    out = {}
    for key in ("h_top", "h_solid"):
        th = [r["theta"] for r in rows if (r.get("deposit") or {}).get("kind") == "layer"]
        h = [r["deposit"][key] for r in rows if (r.get("deposit") or {}).get("kind") == "layer"]
        out[key] = hstop_fit(th, h)
    return out


def run_incline(out_dir, quick: bool = False, seeds=None, first_seed: int = 1, jobs=None, fixed=None,
                force: bool = False, angles=None, engine: str = "ref", options=None, setup=None, stream=None) -> dict:
    """The rough-incline study: at each angle ``seeds`` packings released on the incline in ``engine``;
    ``setup`` overrides the study's ``reservoir`` (length, depth in d), ``length`` (d) or ``duration`` (s).
    Writes OUT/incline.md, OUT/incline.json, OUT/incline-runs.csv and OUT/figures/; returns the JSON's dict."""
    from .report.incline import incline_figures, incline_markdown
    from .validate import _command, _load, write_study

    stream = sys.stdout if stream is None else stream
    out = Path(out_dir)
    studyfolder.claim_study_folder(out, "incline validation",
                                   also_ours=lambda p: studyfolder.json_says(p / "incline.json", "study", "incline"))
    t0, load0 = time.perf_counter(), _load()
    spec = dict(STUDIES["quick" if quick else "full"])
    unknown = set(setup or {}) - {"reservoir", "length", "duration"}
    if unknown:
        raise RunoutError(f"validate incline: setup {sorted(unknown)}: unknown (reservoir, length, duration)")
    spec.update(setup or {})
    k = spec["seeds"] if seeds is None else int(seeds)
    seed_list = [first_seed + i for i in range(k)]
    points = [Angle(float(a)) for a in (spec["angles"] if angles is None else angles)]
    fixed = dict(fixed or {})
    tasks = tasks_for(points, out, seed_list, fixed, force, spec, engine, options)
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    print(f"validate incline: {len(tasks)} runs ({len(points)} angles x {k} packings) in {engine}, {jobs} processes "
          f"-> {out}", file=stream, flush=True)
    rows = execute(tasks, jobs, stream)
    table = angle_table(points, rows)
    fits = fits_of(rows)
    from .analysis.laws import GLASS_BEADS, INCLINE_CAVEAT, POULIQUEN

    raw0 = tasks[0][2].raw if tasks else {}
    r0, r1 = (raw0.get("packing") or {}).get("radius", [R_MEAN, R_MEAN])
    data = {"study": "incline", "quick": quick, "engine": engine, "options": dict(options or {}),
            "material": dict(raw0.get("material") or {}), "d": float(r0 + r1), "spread": float((r1 - r0) / (r1 + r0)),
            "seeds": seed_list, "jobs": jobs, "fixed": fixed, "setup": {k_: list(v) if isinstance(v, tuple) else v
                                                                      for k_, v in spec.items()},
            "wall_seconds": time.perf_counter() - t0, "load_average_start": load0, "load_average_end": _load(),
            "cpu_count": os.cpu_count(), "law": POULIQUEN, "glass_beads": GLASS_BEADS, "caveat": INCLINE_CAVEAT,
            "angles": table, "fits": fits, "runs": [_record(r) for r in rows], "command": _command()}
    figs = incline_figures(out / "figures", rows, fits)
    return write_study(out, "incline", data, figs, "incline-runs.csv", lambda p: write_runs_csv(p, rows),
                       incline_markdown)


def _record(r) -> dict:
    keep = ("point", "theta", "engine", "seed", "run_dir", "status", "stop", "at_rest", "message", "wall_seconds",
            "n_particles", "deposit")
    return {k: r.get(k) for k in keep}


def write_runs_csv(path, rows):
    import csv
    import io

    keys = ("kind", "h_top", "h_solid", "trend", "coverage", "moving", "surface_angle", "front", "lost")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["theta", "engine", "seed", "status", "stop", "wall_seconds", *keys, "why", "run_dir"])
    for r in rows:
        c = r.get("deposit") or {}
        w.writerow([r["theta"], r.get("engine"), r["seed"], r["status"], r.get("stop"), r.get("wall_seconds"),
                    *[("" if c.get(k) is None else (c[k] if isinstance(c[k], str) else repr(float(c[k]))))
                      for k in keys], c.get("why", ""), r["run_dir"]])
    fileio.atomic_write_text(path, buf.getvalue())
