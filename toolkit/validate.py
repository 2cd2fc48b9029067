"""Validation against experiments: the 2D granular column collapse over aspect ratios a = H0/L0.

A column of grains of width L0 and height H0 stands against a back wall behind a gate; the gate is
removed at t = 0 and the grains spread along a flat floor. The laboratory laws (:data:`LAWS`) give
the runout (L_inf - L0)/L0 and the final height H_inf/L0 against a (:mod:`toolkit.analysis.laws`). This module

* builds the collapse scenes (:func:`collapse_raw`): the column at a nominal aspect ratio, a given
  number of grains across L0 and a given polydispersity, on the model of the shipped
  ``column-collapse`` template;
* measures each run as the papers define the quantities (:func:`measure`), from the deposit's mass,
  never from one grain;
* fits the model's law (:mod:`toolkit.analysis.fits`) with 95 % confidence intervals;
* runs the two studies (:func:`run_collapse`: a over 0.5 ... 8 with a resolution check;
  :func:`run_effects`: what each modelling choice does to the prefactor and the exponent) on the
  sweep's process pool (:func:`toolkit.sweep.execute_tasks`: settled packings first, one run per
  process, a run folder kept and reused when rerun), and writes a Markdown report, JSON and PNG
  figures (:mod:`toolkit.report.validation`).

How a run is measured (SI units, then divided by L0):

* ``L0``: the gate's foot minus the rear of the column (the back of its rearmost grain, against the
  back wall);
* ``H0``: the column's height after settling -- the mean, over bins one mean diameter wide across
  the column, of the top of the highest grain in the bin, above the floor (a flat surface's height);
  ``a = H0/L0`` is therefore the settled aspect ratio (the nominal one settles to about 0.82 of
  itself: :data:`SETTLED_FRACTION`);
* ``L_inf``: the front of the continuous deposit, from the rear of the column: a window of three
  mean diameters slides forward from the rear in steps of a quarter diameter; the deposit continues
  while the grains centred in the window hold at least half a mean diameter of solid (sum of pi r^2
  over the window's width: a layer of touching grains holds pi/4 of a diameter, a grain alone in the
  window about a quarter), the rule ``deposit_area`` of the metrics uses on fixed bins. The front is
  the farthest grain edge of the last window that holds it. One grain, or a few strewn ahead, cannot
  move it; the papers likewise measure the end of the continuous deposit, leaving out isolated grains;
* ``H_inf``: the deposit's largest height: the top of the highest grain per bin of three mean
  diameters, over the bins holding at least half a diameter of solid (``depth_max`` of the metrics);
* alongside, ``runout_q95`` = ``front_q95``/L0: the front of 95 % of the deposited mass (grain
  centres) from the gate, the project's mass-quantile runout. It sits behind the deposit's front by
  the thin tail of the deposit (for a wedge-shaped tip about a fifth of the deposit's length).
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
from .engines import codegen
from . import scene as scene_mod
from .analysis import agreement, sequential
from .analysis.agreement import CONVERGED, RESOLUTION_KEYS, resolution_check  # noqa: F401 -- validate's names
from .analysis.fits import law_fits, power_fit, prefactor_fit
from .analysis.laws import CAVEAT, LAWS, SMALL_A, experiment_runout
from .errors import RunoutError
from .report.validation import (RUNOUT_MEASURES, collapse_figures, collapse_markdown, collapse_xy, effects_figures,
                                effects_markdown, runs_text)

# ----------------------------------------------------------------------------------------------
# the published laws

SETTLED_FRACTION = 0.60   # settled column height over the generated packing region's (measured: 0.59-0.61)
L0_DEFAULT = 0.05         # m, column width: the template's
GRAINS_ACROSS = 20        # mean diameters across L0: the template's (radii 1.0-1.5 mm for L0 = 5 cm)
SPREAD = 0.2              # radii uniform in r_mean x [1 - SPREAD, 1 + SPREAD] (the template's 1.0-1.5 mm)


# ----------------------------------------------------------------------------------------------
# scenes


def write_scene(raw: dict, path, header: str = "") -> Path:
    """Write a scene file (atomically) if its content changed; returns its path."""
    path = Path(path)
    text = (header + "\n" if header else "") + codegen.toml_text(raw)
    if not path.is_file() or path.read_text() != text:
        fileio.atomic_write_text(path, text)
    return path


def collapse_raw(aspect: float, grains_across: float = GRAINS_ACROSS, spread: float = SPREAD,
                 L0: float = L0_DEFAULT, friction: float = 0.5, wall_friction: float = 0.5,
                 basal_friction: float | None = None, rolling_friction: float = 0.1, shape: str = "sphere",
                 restitution: float = 0.5, seed: int = 1, name: str | None = None,
                 base_roughness: float | None = None) -> dict:
    """The raw tables of a column collapse (SI units): a column of nominal aspect ratio ``aspect``
    (settled it is about :data:`SETTLED_FRACTION` of it) and width ``L0`` (m) against a back wall,
    behind a gate removed at t = 0, on a floor long enough for the runout; ``grains_across`` mean
    diameters across L0, radii uniform in r_mean x [1 - spread, 1 + spread]; ``basal_friction`` the
    floor's own friction (default ``wall_friction``); ``shape`` sphere, or disk of thickness one mean
    diameter; ``base_roughness`` f: a rough floor instead of a smooth one, fixed grains of radius
    f r_mean touching along it (spacing 2 f r_mean; Staron & Hinch 2005, Silbert et al. 2001), their
    tops at y = 0 and their friction the floor's. Material and run settings otherwise as the
    ``column-collapse`` template."""
    if not aspect > 0 or not grains_across >= 2 or not 0 <= spread < 1:
        raise RunoutError(f"collapse: aspect {aspect}, grains_across {grains_across}, spread {spread}: need "
                          "aspect > 0, grains_across >= 2, 0 <= spread < 1")
    r_mean = L0 / (2.0 * grains_across)
    h = aspect * L0 / SETTLED_FRACTION
    height = 1.1 * h + 4 * r_mean
    # the model's runout reaches about 2 a L0 (issue 19's table); the floor goes well beyond, so a
    # grain is lost only if it truly flies off
    x_end = L0 * (5.0 + 4.0 * aspect)
    free_fall = math.sqrt(2.0 * aspect * L0 / 9.81)
    duration = round(1.0 + 6.0 * free_fall, 3)
    floor = {"id": "floor", "points": [[-0.1 * L0, 0.0], [x_end, 0.0]]}
    if basal_friction is not None:
        floor["friction"] = float(basal_friction)
    y0 = 0.0
    slope = []
    if base_roughness is not None:
        if not base_roughness > 0:
            raise RunoutError(f"collapse: base_roughness {base_roughness}: must be > 0 (base radius / mean radius)")
        rb = float(base_roughness) * r_mean
        y0 = -rb        # the base grains' centres on the floor, their tops at y = 0 as the smooth floor's
        mu = float(wall_friction if basal_friction is None else basal_friction)
        slope = [{"id": "floor", "kind": "polyline", "points": [[-0.1 * L0, y0], [x_end, y0]],
                  "roughness": {"radius": rb, "spacing": 2.0 * rb, "friction": mu}}]
        floor = None
    sc = {"name": name or f"collapse a={aspect:g}", "gravity": [0.0, -9.81], "shape": shape}
    if shape == "disk":
        sc["thickness"] = 2.0 * r_mean
    return {
        "scene": sc,
        "material": {"density": 2650.0, "kn": 1.0e4, "kt": 5.0e3, "friction": float(friction),
                     "wall_friction": float(wall_friction), "restitution": float(restitution),
                     "damping": "viscous", "rolling_friction": float(rolling_friction)},
        **({"slope": slope} if slope else {}),
        "wall": ([floor] if floor else [])
        + [{"id": "back", "points": [[0.0, y0], [0.0, height]]},
           {"id": "gate", "points": [[L0, y0], [L0, height]]}],
        "packing": {"region": [[0.0, 0.0], [L0, 0.0], [L0, h], [0.0, h]],
                    "radius": [r_mean * (1.0 - spread), r_mean * (1.0 + spread)], "seed": int(seed),
                    "settle": True},
        "release": {"kind": "gate", "wall": "gate"},
        "domain": {"bounds": [[-0.4 * L0, -0.4 * L0], [x_end + 0.4 * L0, height + 0.4 * L0]]},
        "run": {"duration": duration, "stop_when_kinetic_below": 1e-4, "dt_fraction": 0.2,
                "output_interval": round(duration / 25.0, 4)},
    }


# ----------------------------------------------------------------------------------------------
# measuring a run


def surface_height(x, y, r, lo: float, hi: float, bed=0.0, width=None) -> float:
    """Mean height (m) above ``bed`` of a flat granular surface between x = lo and hi: over bins of
    ``width`` (default one mean diameter), the top of the highest grain centred in the bin; empty bins
    left out."""
    from .metrics import _bed_at

    x, y, r = (np.asarray(v, float) for v in (x, y, r))
    w = float(width) if width else 2.0 * float(r.mean())
    nb = max(int((hi - lo) / w), 1)
    edges = lo + (hi - lo) * np.arange(nb + 1) / nb
    k = np.searchsorted(edges, x, side="right") - 1
    inside = (k >= 0) & (k < nb)
    top = np.full(nb, -np.inf)
    np.maximum.at(top, k[inside], (y + r)[inside])
    centres = 0.5 * (edges[:-1] + edges[1:])
    h = top - _bed_at(bed, centres)
    h = h[np.isfinite(h)]
    return float(h.mean()) if len(h) else float("nan")


def deposit_front(x, r, start=None, window_diameters: float = 3.0, min_solid: float = 0.5,
                  step_diameters: float = 0.25, gate=None) -> float:
    """x (m) of the front of the continuous deposit: see the module's docstring. ``start``: where the
    window's walk begins (default the rear of the grains). ``gate`` (m): the column stood behind it, so
    a window wholly behind it holds by definition (a thin place in the column's own ground does not end
    the deposit), and while any grain reaches beyond it the front is not behind it: a monolayer column,
    or one thinned at its foot, would otherwise give a negative runout with mass beyond the gate."""
    x, r = np.asarray(x, float), np.asarray(r, float)
    if len(x) == 0:
        return float("nan")
    order = np.argsort(x, kind="stable")
    x, r = x[order], r[order]
    d = 2.0 * float(r.mean())
    w, thr, step = window_diameters * d, min_solid * d, step_diameters * d
    cum = np.concatenate([[0.0], np.cumsum(np.pi * r * r)])
    x0 = float((x - r).min()) if start is None else float(start)
    ends = np.arange(x0 + w, float((x + r).max()) + w + step, step)
    lo = np.searchsorted(x, ends - w, side="right")
    hi = np.searchsorted(x, ends, side="right")
    solid = (cum[hi] - cum[lo]) / w
    ok = solid >= thr
    if gate is not None:
        ok |= ends <= float(gate)
    if not ok.any():
        front = float((x + r).max())
    else:
        first = int(np.argmax(ok))
        fails = np.flatnonzero(~ok[first:])
        last = first + (int(fails[0]) - 1 if len(fails) else len(ok) - first - 1)
        held = (x <= ends[last]) & (x > ends[last] - w)
        front = float((x[held] + r[held]).max()) if held.any() else float(ends[last])
    if gate is not None and bool(np.any(x + r > float(gate))):
        front = max(front, float(gate))
    return front


def measure(run_dir, scalars=None) -> dict:
    """The collapse measures of one run folder (see the module's docstring); {} if it has no deposit.

    Keys: ``L0``, ``H0`` (m), ``aspect`` (H0/L0, settled), ``L_inf``, ``H_inf`` (m), ``runout``
    ((L_inf - L0)/L0), ``height`` (H_inf/L0), ``runout_q95`` (front_q95/L0, when the metrics have it),
    ``runout_q99`` (front_q99/L0), ``t_rest_scaled`` (time_to_rest / sqrt(2 H0/g)). ``scalars``: the run's
    metrics if already taken (``front_q95``, ``front_q99`` in m; those missing are computed here)."""
    from . import compare, metrics, results

    res = results.read(run_dir)
    stop, at_rest, usable, _ = compare.run_stop(res.info)
    if not (usable and at_rest) or len(res.final) == 0 or not res.frames:
        return {}
    raw = res.info.get("scene_raw")
    sc = scene_mod.from_dict(raw, Path(run_dir) / "scene.toml") if raw else None
    if sc is None or sc.release.kind != "gate":
        return {}
    axis, gate = compare.path_axis(sc)
    p0, _ = res.frame(0)
    g = np.asarray(gate, float)
    x_gate = float(g[int(np.argmin(g[:, 1])), 0])
    rear = float((p0.x - p0.r).min())
    L0 = x_gate - rear
    H0 = surface_height(p0.x, p0.y, p0.r, rear, x_gate, bed=axis.bed)
    p = res.final
    front = deposit_front(p.x, p.r, start=rear, gate=x_gate)
    prof = metrics.depth_profile(p.x, p.y, p.r, bed=axis.bed)
    en = res.info.get("energy") or {}
    t_rest = metrics.time_to_rest(en.get("t", []), en.get("kinetic", []), compare.REST_FRACTION)
    gmag = float(np.hypot(*sc.gravity))
    out = {"L0": L0, "H0": H0, "aspect": H0 / L0, "L_inf": front - rear, "H_inf": prof["depth_max"],
           "runout": (front - rear - L0) / L0, "height": prof["depth_max"] / L0, "n_particles": len(p0.x),
           "grains_across": L0 / (2.0 * float(p0.r.mean())), "lost": res.info.get("lost", 0),
           "t_rest_scaled": (t_rest / math.sqrt(2.0 * H0 / gmag)) if t_rest is not None and gmag > 0 else None}
    fronts = {k: (scalars or {}).get(k) for k in ("front_q95", "front_q99")}
    if any(fronts.get(k) is None for k in ("front_q95", "front_q99")):
        try:
            sc_ = compare.run_metrics(res).scalars
            fronts = {k: sc_.get(k) if fronts.get(k) is None else fronts[k] for k in ("front_q95", "front_q99")}
        except Exception:  # noqa: BLE001 -- the mass-quantile runouts are extras; the measures above stand
            pass
    for k in ("95", "99"):
        q = fronts.get(f"front_q{k}")
        out[f"runout_q{k}"] = q / L0 if q is not None else None
    return out



# the collapse measures a calibration can target (toolkit.calibrate), beside the metrics' names
COLLAPSE_METRICS = {
    "collapse_runout": ("runout", "-", "(L_inf - L0)/L0 of a gate collapse, L_inf the front of the continuous "
                        "deposit (toolkit.validate)"),
    "collapse_height": ("height", "-", "H_inf/L0 of a gate collapse (toolkit.validate)"),
    "collapse_aspect": ("aspect", "-", "settled aspect ratio H0/L0 of a gate collapse (toolkit.validate)"),
}


# ----------------------------------------------------------------------------------------------
# fits


# ----------------------------------------------------------------------------------------------
# the studies


@dataclass
class Point:
    """One column of a study: its nominal aspect ratio, its scene settings (collapse_raw's keywords)
    and the scene changes applied on top (--set)."""
    label: str
    aspect: float
    role: str = "main"              # main | resolution | a factor of the effects study
    variant: str = "baseline"
    settings: dict = field(default_factory=dict)
    frozen: bool = False            # runs from the baseline's settled packings (same a, same seeds)


# Cost of a column: grains ~ n^2 a (n grains across L0), steps ~ n^1.5 (the critical step goes with
# the grain's mass, sqrt(r^3)), so a run costs ~ n^3.5 a^1.5: twice the grains across is 11 times the
# work. The quick study therefore runs at 12 across (a sixth of the 20 of the template) and shows its
# resolution at 24; the full study runs at 20 and shows it at 40.
STUDIES = {
    # aspects (nominal), packings, grains across L0, resolution points (aspect, grains across)
    "collapse": {"full": ((0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0), 3, GRAINS_ACROSS, ((1.0, 40), (2.0, 40))),
                 "quick": ((0.5, 1.0, 2.0, 4.0, 8.0), 2, 12, ((2.0, 24),))},
}

# the effects study: each factor varied alone around the baseline (collapse_raw's defaults).
# frozen: the variant runs from the baseline's own settled packings (a material change does not
# change the packing, so the comparison is paired, packing by packing).
FACTORS = (
    ("rolling_friction", "rolling resistance mu_r (baseline 0.1)", ((0.03,), (0.3,)), True),
    ("friction", "grain-grain friction (baseline 0.5)", ((0.3,), (0.9,)), True),
    ("basal_friction", "floor friction (baseline 0.5)", ((0.2,), (1.0,)), True),
    ("shape", "disks (thickness one mean diameter) instead of quasi-2D spheres", (("disk",),), True),
    ("grains_across", "mean diameters across L0", ((0.5,), (2.0,)), False),   # times the baseline's
    ("spread", "polydispersity: radii r_mean x [1 - s, 1 + s] (baseline 0.2)", ((0.05,), (0.4,)), False),
)
# aspects (nominal), packings, grains across L0 of the baseline; the run at twice the grains across
# is made at the smaller aspects only (11 times the cost)
EFFECTS = {"full": ((1.0, 3.0, 8.0), 2, 12), "quick": ((1.0, 4.0), 2, 12)}
EFFECTS_FINE_ASPECTS = (1.0, 3.0, 4.0)


def _label(aspect, settings):
    parts = [f"a={aspect:g}"] + [f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
                                 for k, v in sorted(settings.items())]
    return ",".join(parts)


def collapse_points(quick: bool = False, aspects=None, resolution=None, grains_across=None,
                    base_roughness=None) -> list:
    spec = STUDIES["collapse"]["quick" if quick else "full"]
    aspects = spec[0] if aspects is None else tuple(aspects)
    n = spec[2] if grains_across is None else grains_across
    resolution = spec[3] if resolution is None else resolution
    base = {} if n == GRAINS_ACROSS else {"grains_across": n}
    rough = {} if base_roughness is None else {"base_roughness": float(base_roughness)}
    base.update(rough)
    pts = [Point(_label(a, base), a, settings=dict(base)) for a in aspects]
    for a, n2 in resolution:
        s = {"grains_across": n2, **rough}
        pts.append(Point(_label(a, s), a, role="resolution", variant=f"grains_across={n2}", settings=s))
    return pts


def effects_points(quick: bool = False) -> list:
    aspects, _, n = EFFECTS["quick" if quick else "full"]
    base = {} if n == GRAINS_ACROSS else {"grains_across": n}
    pts = [Point(_label(a, base), a, settings=dict(base)) for a in aspects]
    for key, _, values, frozen in FACTORS:
        for (v,) in values:
            if key == "grains_across":
                v = int(round(v * n))
            for a in aspects:
                if key == "grains_across" and v > n and a not in EFFECTS_FINE_ASPECTS:
                    continue
                s = dict(base, **{key: v})
                pts.append(Point(_label(a, s), a, role=key, variant=f"{key}={v}", settings=s, frozen=frozen))
    return pts


def _scene_for(point: Point, out: Path, fixed: dict, seed: int, packing_file=None):
    """(Scene, path) of one run: its scene file written to OUT/scenes/ (the ref engine copies it into
    the run's inputs; the packing cache goes beside it)."""
    raw = collapse_raw(point.aspect, seed=seed, **point.settings)
    if packing_file is not None:
        raw["packing"] = {"file": packing_file, "settle": False}
    name = point.label + (f",seed={seed}" if packing_file is not None else "")
    return study_scene(raw, out / "scenes" / (fileio.folder_name(name, 180) + ".toml"), fixed,
                       f"validate: point {point.label}",
                       f"# validation column collapse, point {point.label} (toolkit.validate)")


def study_scene(raw: dict, path: Path, fixed: dict, what: str, header: str):
    """A study's scene: ``raw`` with the ``fixed`` changes (--set) validated, written to ``path`` (if it
    changed) and loaded from there (its packing cache goes beside it). A bad change is a named error
    beginning with ``what``."""
    try:
        sc = scene_mod.from_dict(raw, path)
        if fixed:
            sc = sc.with_changes(fixed)
    except scene_mod.SceneError as exc:
        raise RunoutError(f"{what}: {exc}") from None
    write_scene(sc.raw, path, header=header)
    return scene_mod.load(path)


def _tasks(points, out: Path, seeds, fixed, force, frozen_files=None, engine: str = "ref", options=None):
    from .sweep import Task

    tasks = []
    # the reference's runs where they always were; another engine's in a folder of its own beside them
    runs = out / "runs" if engine == "ref" else out / "runs" / engine
    for pt in points:
        for s in seeds:
            pf = frozen_files.get((pt.aspect, s)) if (pt.frozen and frozen_files is not None) else None
            if pt.frozen and pf is None:
                continue
            sc = _scene_for(pt, out, fixed, s, pf)
            run_dir = runs / fileio.folder_name(pt.label, 180) / f"seed-{s}"
            tasks.append((pt, s, Task(label=pt.label, seed=s, run_dir=str(run_dir), raw=sc.raw, path=str(sc.path),
                                      engine=engine, options=dict(options or {}), force=force)))
    return tasks


def _freeze(base_points, out: Path, seeds, fixed) -> dict:
    """Write the baseline's settled packings to OUT/scenes/inputs/ (read from the packing cache,
    where the baseline's runs put them); {(aspect, seed): path relative to OUT/scenes}."""
    from . import packing, particles

    files = {}
    for pt in base_points:
        for s in seeds:
            sc = _scene_for(pt, out, fixed, s)
            # from the cache only: settling here would start OpenMP in this process, and GNU OpenMP
            # aborts the children of the process pool forked next
            p = packing.cached(sc, s)
            if p is None:
                continue        # the baseline's run did not settle it: its variants are left out (named)
            # "inputs/...": the reference engine copies the file into the run's inputs/, where the
            # scene of the run folder (scene_raw, placed in the run folder) finds it again
            rel = f"inputs/packing-{fileio.folder_name(pt.label, 180)}-seed-{s}.csv"
            dest = out / "scenes" / rel
            text = particles.csv_text(p)
            if not dest.is_file() or dest.read_text() != text:
                fileio.atomic_write_text(dest, text)
            files[(pt.aspect, s)] = rel
    return files


def execute(tasks, jobs, stream) -> list:
    """Run (or keep) every task on the sweep's process pool; each row gains ``collapse`` (the
    measures of :func:`measure`)."""
    from . import sweep

    rows = sweep.execute_tasks([t for _, _, t in tasks], jobs, stream)
    for (pt, s, t), row in zip(tasks, rows):
        try:
            # the mass fronts were taken by the sweep's worker already
            row["collapse"] = measure(t.run_dir, row.get("scalars")) if row.get("status") == "ok" else {}
        except Exception as exc:  # noqa: BLE001 -- one run that cannot be measured must not sink a study; say why
            row["collapse"] = {}
            row["message"] = f"{row.get('message', '')}; collapse measures: {type(exc).__name__}: {exc}"
        row.update(point=pt.label, role=pt.role, variant=pt.variant, nominal=pt.aspect, engine=t.engine)
    return rows


def _load():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def _mean_sd(v):
    v = np.asarray([x for x in v if x is not None and np.isfinite(x)], float)
    if len(v) == 0:
        return None, None, 0
    return float(v.mean()), (float(v.std(ddof=1)) if len(v) > 1 else None), len(v)


def point_table(points, rows) -> list:
    """One entry per point: the mean and sample sd of each measure over its runs at rest."""
    table = []
    for pt in points:
        rs = [r for r in rows if r["point"] == pt.label]
        ms = [r["collapse"] for r in rs if r.get("collapse")]
        entry = {"label": pt.label, "role": pt.role, "variant": pt.variant, "nominal": pt.aspect,
                 "runs": len(rs), "measured": len(ms),
                 "not_measured": [f"seed {r['seed']}: {r['status']}, stop {r.get('stop')} ({r.get('message', '')})"
                                  for r in rs if not r.get("collapse")]}
        for k in ("aspect", "runout", "height", "runout_q95", "runout_q99", "t_rest_scaled", "n_particles",
                  "grains_across", "lost"):
            m, sd, n = _mean_sd([x.get(k) for x in ms])
            entry[k] = {"mean": m, "sd": sd, "n": n}
        entry["wall_seconds"] = float(sum(r.get("wall_seconds") or 0.0 for r in rs))
        table.append(entry)
    return table


def _law_rounds(points, out, fixed, force, engine, options, jobs, stream, first_seed, looks, levels, tol):
    """Run the columns in rounds, one per look (a fixed study: one look), each judged against the law
    (:func:`toolkit.analysis.agreement.judge_columns`; a level of None: too few packings to judge);
    after a look only the columns still open run on. The resolution points run the first round only:
    they answer another question (the grain count), not the law's. Returns (rows, each look's rows)."""
    main = [p for p in points if p.role == "main"]
    rest = [p for p in points if p.role != "main"]
    rows, judged, before, still = [], [], 0, [p.label for p in main]
    for k, (n, level) in enumerate(zip(looks, levels)):
        run = [p for p in main if p.label in still] + (rest if k == 0 else [])
        tasks = _tasks(run, out, [first_seed + i for i in range(before, n)], fixed, force, engine=engine,
                       options=options)
        if len(looks) > 1:
            print(f"round {k + 1} of at most {len(looks)}: packings {before + 1}-{n} of {len(still)} open column(s)"
                  + (f" and {len(rest)} resolution point(s)" if k == 0 and rest else "")
                  + f" ({len(tasks)} runs; the look at {n} packings tests at {level:.2g})", file=stream, flush=True)
        rows += execute(tasks, jobs, stream)
        before = n
        if level is None:
            break
        columns = [(p.label, p.aspect, [r["collapse"] for r in rows if r["point"] == p.label and r.get("collapse")],
                    sum(1 for r in rows if r["point"] == p.label)) for p in main]
        judged.append(agreement.judge_columns(columns, tol, level, n))
        held = agreement.held_rows(judged)
        for r in held:
            if r["measure"] == agreement.HEADLINE:
                print(f"  a = {r['nominal']:g}: " + agreement.words(r), file=stream, flush=True)
        still = agreement.open_columns(held)
        if not still:
            break
    return rows, judged


def run_collapse(out_dir, quick: bool = False, seeds=None, first_seed: int = 1, jobs=None, fixed=None,
                 force: bool = False, aspects=None, resolution=None, grains_across=None, stream=None,
                 base_roughness=None, engine: str = "ref", options=None, design=None,
                 tolerance: float = agreement.TOLERANCE) -> dict:
    """The validation study: collapses over a (settled) from about 0.5 to 8, each with ``seeds``
    packings, plus the resolution point(s) with twice the grains across L0, run in ``engine`` (with its
    run ``options``); each column's runout judged against the experiments' law at ``tolerance``
    (relative, :mod:`toolkit.analysis.agreement`). With ``design`` (a group-sequential design,
    ``--seeds auto``) the columns run in its rounds until each agrees or differs, or its last look
    (``seeds`` is then unused). Writes OUT/validation.md, OUT/validation.json, OUT/runs.csv and
    OUT/figures/*.png. Returns the JSON's dict."""
    stream = sys.stdout if stream is None else stream
    out = Path(out_dir)
    studyfolder.claim_study_folder(out, "validation",
                                 also_ours=lambda p: studyfolder.json_says(p / "validation.json", "study", "collapse"))
    t0, load0 = time.perf_counter(), _load()
    spec = STUDIES["collapse"]["quick" if quick else "full"]
    points = collapse_points(quick, aspects, resolution, grains_across, base_roughness)
    fixed = dict(fixed or {})
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    k = spec[1] if seeds is None else int(seeds)
    judged = design if design is not None else (sequential.Design((k,)) if k >= 2 else None)
    if judged is not None:
        from .rounds import with_history

        # every judgement of this folder's runs is recorded: a fixed study rerun at more packings is a look too
        judged = with_history(out, judged, tolerance, first_seed)
        if judged.note:
            print(f"note: {judged.note}", file=stream, flush=True)
    looks, levels = (judged.looks, tuple(judged.levels)) if judged is not None else ((k,), (None,))
    print(f"validate collapse: {len(points)} columns x " + (f"{looks[0]} packings" if design is None else
          f"packings in rounds ({', '.join(map(str, looks))}) until each column's runout agrees with the law or "
          f"differs from it") + f", in {engine}, {jobs} processes -> {out}", file=stream, flush=True)
    rows, law_looks = _law_rounds(points, out, fixed, force, engine, options, jobs, stream, first_seed, looks, levels,
                                  tolerance)
    seed_list = sorted({r["seed"] for r in rows})
    table = point_table(points, rows)
    a, R = collapse_xy(rows)
    _, H = collapse_xy(rows, key="height")
    fits = law_fits(a, R, H)
    # every fit for every measure: which front is taken can change the conclusion
    fits_by = {key: law_fits(*collapse_xy(rows, key=key)) for key, _, _ in RUNOUT_MEASURES if key != "runout"}
    res = resolution_check(table, rows)
    wall = time.perf_counter() - t0
    data = {"study": "collapse", "quick": quick, "seeds": seed_list, "jobs": jobs, "fixed": fixed,
            "base_roughness": base_roughness, "engine": engine, "options": dict(options or {}),
            "wall_seconds": wall, "load_average_start": load0, "load_average_end": _load(),
            "cpu_count": os.cpu_count(), "laws": list(LAWS), "caveat": CAVEAT, "points": table, "fits": fits,
            **{f"fits_{k}": f for k, f in fits_by.items()}, "resolution": res,
            "law": agreement.record(law_looks, judged if design is not None else None, tolerance,
                                   judged.note if judged is not None else ""),
            "runs": [_run_record(r) for r in rows], "command": _command()}
    figs = collapse_figures(out / "figures", rows, table, fits)
    return write_study(out, "validation", data, figs, "runs.csv", lambda p: write_runs_csv(p, rows), collapse_markdown)


def write_study(out: Path, name: str, data: dict, figures: dict, runs_csv: str, write_runs, markdown) -> dict:
    """A study's closing files in ``out``: its figures (paths relative to ``out``) recorded in ``data``,
    NAME.json, the runs' table (``write_runs(path)`` into ``runs_csv``) and the report NAME.md
    (``markdown(data)``), whose path goes into ``data["report"]``; returns ``data``."""
    data["figures"] = {k: str(Path(v).relative_to(out)) for k, v in figures.items()}
    fileio.write_json(out / f"{name}.json", data)
    write_runs(out / runs_csv)
    md = out / f"{name}.md"
    fileio.atomic_write_text(md, markdown(data))
    data["report"] = str(md)
    return data


def _command():
    from .sweep import command_line

    return command_line()


def _run_record(r):
    keep = ("point", "role", "variant", "nominal", "seed", "run_dir", "status", "stop", "at_rest", "message",
            "wall_seconds", "n_particles", "collapse", "engine")
    return {k: r.get(k) for k in keep}


def write_runs_csv(path, rows):
    import csv
    import io

    keys = ("aspect", "runout", "height", "runout_q95", "runout_q99", "t_rest_scaled", "L0", "H0", "L_inf", "H_inf",
            "grains_across", "n_particles", "lost")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", "variant", "seed", "status", "stop", "wall_seconds", *keys, "run_dir"])
    for r in rows:
        c = r.get("collapse") or {}
        w.writerow([r["point"], r["variant"], r["seed"], r["status"], r.get("stop"), r.get("wall_seconds"),
                    *[("" if c.get(k) is None else repr(float(c[k]))) for k in keys], r["run_dir"]])
    fileio.atomic_write_text(path, buf.getvalue())


# ----------------------------------------------------------------------------------------------
# figures and the report


# ----------------------------------------------------------------------------------------------
# the effects study: why the model runs long


def run_effects(out_dir, quick: bool = False, seeds=None, first_seed: int = 1, jobs=None, fixed=None,
                force: bool = False, stream=None) -> dict:
    """Each factor of :data:`FACTORS` varied alone around the baseline, at the aspect ratios of
    :data:`EFFECTS`, ``seeds`` packings each; material variants run from the baseline's own settled
    packings (paired). Writes OUT/effects.md, OUT/effects.json, OUT/effects-runs.csv and
    OUT/figures/effects_*.png; returns the JSON's dict. The baseline's runs are the collapse study's
    when both write to the same OUT."""
    stream = sys.stdout if stream is None else stream
    out = Path(out_dir)
    studyfolder.claim_study_folder(out, "effects validation",
                                 also_ours=lambda p: studyfolder.json_says(p / "effects.json", "study", "effects"))
    t0, load0 = time.perf_counter(), _load()
    aspects, k, n_across = EFFECTS["quick" if quick else "full"]
    k = k if seeds is None else int(seeds)
    seed_list = [first_seed + i for i in range(k)]
    points = effects_points(quick)
    fixed = dict(fixed or {})
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    first = _tasks([p for p in points if not p.frozen], out, seed_list, fixed, force)
    n_frozen = sum(1 for p in points if p.frozen) * len(seed_list)
    print(f"validate effects: {len(first) + n_frozen} runs ({len(points)} columns x {k} packings), {jobs} processes "
          f"-> {out}", file=stream, flush=True)
    rows = execute(first, jobs, stream)
    base = [p for p in points if p.role == "main"]
    files = _freeze(base, out, seed_list, fixed)
    # a frozen variant runs only where the baseline settled its packing: say which runs that leaves out
    left_out = ([{"aspect": pt.aspect, "seed": s} for pt in base for s in seed_list if (pt.aspect, s) not in files]
                if any(p.frozen for p in points) else [])
    if left_out:
        print(f"validate: the material variants leave out {runs_text(left_out)}: the baseline's run did not "
              "settle that packing", file=stream, flush=True)
    second = _tasks([p for p in points if p.frozen], out, seed_list, fixed, force, frozen_files=files)
    rows += execute(second, jobs, stream)
    table = point_table(points, rows)
    variants = effect_summary(points, rows)
    wall = time.perf_counter() - t0
    data = {"study": "effects", "quick": quick, "aspects": list(aspects), "grains_across": n_across,
            "seeds": seed_list, "jobs": jobs,
            "fixed": fixed, "wall_seconds": wall, "load_average_start": load0, "load_average_end": _load(),
            "cpu_count": os.cpu_count(), "factors": [{"key": f[0], "what": f[1], "frozen_packings": f[3]} for f in FACTORS],
            "variants": variants, "points": table, "caveat": CAVEAT,
            "frozen_left_out": left_out,
            "runs": [_run_record(r) for r in rows], "command": _command()}
    figs = effects_figures(out / "figures", rows, variants)
    return write_study(out, "effects", data, figs, "effects-runs.csv", lambda p: write_runs_csv(p, rows),
                       effects_markdown)


def effect_summary(points, rows) -> list:
    """Per variant: its power law over its aspect ratios, the experiments' law fitted the same way at
    the same (settled) a, the runout at each a, and against the baseline the paired (same packings)
    or Welch difference of the runout at each a."""
    from . import stats as S

    variants = []
    base_rs = [r for r in rows if r.get("variant") == "baseline" and r.get("collapse")]
    base_fit = power_fit([r["collapse"]["aspect"] for r in base_rs], [r["collapse"]["runout"] for r in base_rs])
    for v in dict.fromkeys(p.variant for p in points):
        role = next(p.role for p in points if p.variant == v)
        rs = [r for r in rows if r.get("variant") == v and r.get("collapse")]
        a = np.asarray([r["collapse"]["aspect"] for r in rs])
        R = np.asarray([r["collapse"]["runout"] for r in rs])
        H = np.asarray([r["collapse"]["height"] for r in rs])
        entry = {"variant": v, "factor": role if role != "main" else "baseline", "runs": len(rs),
                 "fit": power_fit(a, R), "experiments_fit": power_fit(a, experiment_runout(a)) if len(a) else None,
                 "small_linear": prefactor_fit(a[a <= SMALL_A], R[a <= SMALL_A], 1.0),
                 "height_fit": power_fit(a, H), "by_aspect": []}
        frozen = any(p.frozen for p in points if p.variant == v)
        for nominal in sorted({r["nominal"] for r in rs}):
            mine = {r["seed"]: r["collapse"] for r in rs if r["nominal"] == nominal}
            basel = {r["seed"]: r["collapse"] for r in rows if r.get("variant") == "baseline"
                     and r.get("nominal") == nominal and r.get("collapse")}
            vals = [c["runout"] for c in mine.values()]
            am = float(np.mean([c["aspect"] for c in mine.values()]))
            item = {"nominal": nominal, "aspect": am, "runout": float(np.mean(vals)),
                    "runout_sd": float(np.std(vals, ddof=1)) if len(vals) > 1 else None,
                    "height": float(np.mean([c["height"] for c in mine.values()])),
                    "experiments": float(experiment_runout(am)), "n": len(vals)}
            if v != "baseline" and basel:
                common = sorted(set(mine) & set(basel))
                d = None
                if frozen and len(common) >= 2:
                    d = S.difference([basel[s]["runout"] for s in common], [mine[s]["runout"] for s in common], paired=True)
                elif not frozen and base_fit and len(mine) >= 2:
                    # another packing settles to another a: against the baseline's law at each run's own a
                    law = [base_fit["prefactor"] * c["aspect"] ** base_fit["exponent"] for c in mine.values()]
                    d = S.difference(law, vals, paired=True)
                    d["test"] = "paired t against the baseline's fitted law at the same settled a"
                if d is not None:
                    item["vs_baseline"] = {"difference": float(d["estimate"]), "low": float(d["low"]),
                                           "high": float(d["high"]), "p": float(d["p"]), "test": d["test"]}
            entry["by_aspect"].append(item)
        variants.append(entry)
    return variants


