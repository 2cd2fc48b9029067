"""Validation against experiments: the 2D granular column collapse over aspect ratios a = H0/L0.

A column of grains of width L0 and height H0 stands against a back wall behind a gate; the gate is
removed at t = 0 and the grains spread along a flat floor. The laboratory laws (:data:`LAWS`) give
the runout (L_inf - L0)/L0 and the final height H_inf/L0 against a. This module

* builds the collapse scenes (:func:`collapse_raw`): the column at a nominal aspect ratio, a given
  number of grains across L0 and a given polydispersity, on the model of the shipped
  ``column-collapse`` template;
* measures each run as the papers define the quantities (:func:`measure`), from the deposit's mass,
  never from one grain;
* fits the model's law (:func:`power_fit`, :func:`prefactor_fit`) with 95 % confidence intervals;
* runs the two studies (:func:`run_collapse`: a over 0.5 ... 8 with a resolution check;
  :func:`run_effects`: what each modelling choice does to the prefactor and the exponent) on the
  sweep's process pool (:func:`toolkit.sweep.execute_tasks`: settled packings first, one run per
  process, a run folder kept and reused when rerun), and writes a Markdown report, JSON and PNG
  figures.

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

import json
import math
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import fileio, studyfolder
from . import scene as scene_mod
from .errors import RunoutError

# ----------------------------------------------------------------------------------------------
# the published laws

SETTLED_FRACTION = 0.60   # settled column height over the generated packing region's (measured: 0.59-0.61)
L0_DEFAULT = 0.05         # m, column width: the template's
GRAINS_ACROSS = 20        # mean diameters across L0: the template's (radii 1.0-1.5 mm for L0 = 5 cm)
SPREAD = 0.2              # radii uniform in r_mean x [1 - SPREAD, 1 + SPREAD] (the template's 1.0-1.5 mm)
SMALL_A = 2.3             # Lajeunesse et al. 2005: the linear law holds for a up to about 2.3
LARGE_A = 2.8             # Lube et al. 2005: the a^(2/3) law holds above the crossover band 1.8-2.8
STOP_TIME = 2.5           # Staron & Hinch 2005: the flow stops at t ~ 2.5 sqrt(2 H0 / g)

LAWS = (
    {"id": "lube2005", "what": "runout", "law": "(L_inf - L0)/L0 = 1.2 a (small a); 1.9 a^(2/3) (large a); "
     "crossover quoted between a = 1.8 and 2.8", "source": "Lube, Huppert, Sparks & Freundt 2005, Phys. Rev. E "
     "72, 041301, 'Collapses of two-dimensional granular columns', as quoted by Lagrée, Staron & Popinet 2011, "
     "J. Fluid Mech. 686, Eq. 3.1", "note": "no dependence on the material reported"},
    {"id": "lube2005_height", "what": "height", "law": "H_inf/L0 = a (small a); a^(2/5) (large a)",
     "source": "Lube et al. 2005 (as above)", "note": ""},
    {"id": "lajeunesse2005", "what": "runout", "law": "(L_inf - L0)/L0 = 1.2 a for a <~ 2.3; 1.9 a^(2/3) above "
     "(another reading: prefactor 1.8, crossover near 3)", "source": "Lajeunesse, Monnier & Homsy 2005, Phys. "
     "Fluids 17, 103302, 'Granular slumping on a horizontal surface'", "note": "failure surface at 50-55 deg; "
     "the prefactor depends on the grains' friction"},
    {"id": "balmforth2005", "what": "runout", "law": "(L_inf - L0)/L0 ~ a^0.9 (wide channel), a^0.65 (narrow "
     "slot)", "source": "Balmforth & Kerswell 2005, J. Fluid Mech. 538, 'Granular collapse in two dimensions'",
     "note": "prefactors depend on the material"},
    {"id": "staron2005", "what": "2D DEM", "law": "runout a power law of a; flow stops at t ~ 2.5 sqrt(2 H0/g)",
     "source": "Staron & Hinch 2005, J. Fluid Mech. 545, 2D contact dynamics", "note": "the collapse is "
     "dominated by the column's free fall; the prefactor depends on friction"},
    {"id": "zenit2005", "what": "2D DEM", "law": "runout scales with a; prefactors depend on friction",
     "source": "Zenit 2005, Phys. Fluids 17, 031703, 2D DEM of disk columns", "note": ""},
)

CAVEAT = ("The experiments are quasi-2D: grains in a channel between two side walls (Lube 2005, Lajeunesse "
          "2005, Balmforth & Kerswell 2005), whose friction on the flowing layer the model does not have. The "
          "model is 2D: grains move in a plane with nothing in front of or behind them. Balmforth & Kerswell "
          "found the exponent itself depends on the channel's width (0.9 wide, 0.65 narrow), so a 2D model is "
          "expected to sit on the wide-channel, long-runout side, and agreement of the prefactor to better "
          "than this is not to be expected without calibration.")


def experiment_runout(a):
    """(L_inf - L0)/L0 of the experiments at settled aspect ratio a: 1.2 a up to a = 2.3, 1.9 a^(2/3)
    above (Lajeunesse et al. 2005's reading of both laws, Lube et al. 2005's prefactors)."""
    a = np.asarray(a, float)
    return np.where(a <= SMALL_A, 1.2 * a, 1.9 * a ** (2.0 / 3.0))


def experiment_height(a):
    """H_inf/L0 of the experiments: a for small a, a^(2/5) for large a (Lube et al. 2005); the two
    meet at a = 1, so the law is min(a, a^(2/5))."""
    a = np.asarray(a, float)
    return np.minimum(a, a ** 0.4)


# ----------------------------------------------------------------------------------------------
# scenes


def scene_toml(raw: dict) -> str:
    """TOML text of a scene's raw tables (numbers, booleans, strings, arrays, inline tables, arrays of
    tables), checked by reading it back: the text always parses to exactly ``raw``."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if math.isnan(v):
                return "nan"
            if math.isinf(v):
                return "inf" if v > 0 else "-inf"
            return repr(v)
        if isinstance(v, str):
            out = ['"']
            for ch in v:
                if ch in '"\\':
                    out.append("\\" + ch)
                elif ord(ch) < 0x20 or ord(ch) == 0x7F or 0xD800 <= ord(ch) <= 0xDFFF:
                    if 0xD800 <= ord(ch) <= 0xDFFF:
                        raise RunoutError(f"scene text: a lone surrogate {ch!r} cannot be written as TOML")
                    out.append(f"\\u{ord(ch):04X}")
                else:
                    out.append(ch)
            return "".join(out) + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + "}"
        raise RunoutError(f"scene text: cannot write a {type(v).__name__} as TOML")

    def key(k):
        k = str(k)
        return k if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k) else value(k)

    lines = []
    for name, table in raw.items():
        if isinstance(table, list) and all(isinstance(t, dict) for t in table):
            for t in table:
                lines.append(f"[[{key(name)}]]")
                lines += [f"{key(k)} = {value(v)}" for k, v in t.items()]
                lines.append("")
        elif isinstance(table, dict):
            lines.append(f"[{key(name)}]")
            lines += [f"{key(k)} = {value(v)}" for k, v in table.items()]
            lines.append("")
        else:
            raise RunoutError(f"scene text: top-level '{name}' is not a table")
    text = "\n".join(lines)
    if tomllib.loads(text) != json.loads(json.dumps(raw)):
        raise RunoutError("scene text: the TOML written does not read back as the scene (a bug)")
    return text


def write_scene(raw: dict, path, header: str = "") -> Path:
    """Write a scene file (atomically) if its content changed; returns its path."""
    path = Path(path)
    text = (header + "\n" if header else "") + scene_toml(raw)
    if not path.is_file() or path.read_text() != text:
        fileio.atomic_write_text(path, text)
    return path


def collapse_raw(aspect: float, grains_across: float = GRAINS_ACROSS, spread: float = SPREAD,
                 L0: float = L0_DEFAULT, friction: float = 0.5, wall_friction: float = 0.5,
                 basal_friction: float | None = None, rolling_friction: float = 0.1, shape: str = "sphere",
                 restitution: float = 0.5, seed: int = 1, name: str | None = None) -> dict:
    """The raw tables of a column collapse (SI units): a column of nominal aspect ratio ``aspect``
    (settled it is about :data:`SETTLED_FRACTION` of it) and width ``L0`` (m) against a back wall,
    behind a gate removed at t = 0, on a floor long enough for the runout; ``grains_across`` mean
    diameters across L0, radii uniform in r_mean x [1 - spread, 1 + spread]; ``basal_friction`` the
    floor's own friction (default ``wall_friction``); ``shape`` sphere, or disk of thickness one mean
    diameter. Material and run settings otherwise as the ``column-collapse`` template."""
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
    sc = {"name": name or f"collapse a={aspect:g}", "gravity": [0.0, -9.81], "shape": shape}
    if shape == "disk":
        sc["thickness"] = 2.0 * r_mean
    return {
        "scene": sc,
        "material": {"density": 2650.0, "kn": 1.0e4, "kt": 5.0e3, "friction": float(friction),
                     "wall_friction": float(wall_friction), "restitution": float(restitution),
                     "damping": "viscous", "rolling_friction": float(rolling_friction)},
        "wall": [floor,
                 {"id": "back", "points": [[0.0, 0.0], [0.0, height]]},
                 {"id": "gate", "points": [[L0, 0.0], [L0, height]]}],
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
                  step_diameters: float = 0.25) -> float:
    """x (m) of the front of the continuous deposit: see the module's docstring. ``start``: where the
    window's walk begins (default the rear of the grains)."""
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
    if not ok.any():
        return float((x + r).max())
    first = int(np.argmax(ok))
    fails = np.flatnonzero(~ok[first:])
    last = first + (int(fails[0]) - 1 if len(fails) else len(ok) - first - 1)
    held = (x <= ends[last]) & (x > ends[last] - w)
    return float((x[held] + r[held]).max()) if held.any() else float(ends[last])


def measure(run_dir, front_q95=None) -> dict:
    """The collapse measures of one run folder (see the module's docstring); {} if it has no deposit.

    Keys: ``L0``, ``H0`` (m), ``aspect`` (H0/L0, settled), ``L_inf``, ``H_inf`` (m), ``runout``
    ((L_inf - L0)/L0), ``height`` (H_inf/L0), ``runout_q95`` (front_q95/L0, when the metrics have it),
    ``t_rest_scaled`` (time_to_rest / sqrt(2 H0/g)). ``front_q95``: the run's metric if already taken
    (m; else it is computed here)."""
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
    front = deposit_front(p.x, p.r, start=rear)
    prof = metrics.depth_profile(p.x, p.y, p.r, bed=axis.bed)
    en = res.info.get("energy") or {}
    t_rest = metrics.time_to_rest(en.get("t", []), en.get("kinetic", []), compare.REST_FRACTION)
    gmag = float(np.hypot(*sc.gravity))
    out = {"L0": L0, "H0": H0, "aspect": H0 / L0, "L_inf": front - rear, "H_inf": prof["depth_max"],
           "runout": (front - rear - L0) / L0, "height": prof["depth_max"] / L0, "n_particles": len(p0.x),
           "grains_across": L0 / (2.0 * float(p0.r.mean())), "lost": res.info.get("lost", 0),
           "t_rest_scaled": (t_rest / math.sqrt(2.0 * H0 / gmag)) if t_rest is not None and gmag > 0 else None}
    q95 = front_q95
    if q95 is None:
        try:
            q95 = compare.run_metrics(res).scalars.get("front_q95")
        except Exception:  # noqa: BLE001 -- the mass-quantile runout is an extra; the measures above stand
            q95 = None
    out["runout_q95"] = q95 / L0 if q95 is not None else None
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


def power_fit(a, y, level: float = 0.95) -> dict | None:
    """y = prefactor x a^exponent by least squares on log y against log a (each run one point), with
    ``level`` confidence intervals from Student's t on n - 2 degrees of freedom; the prefactor's is
    the interval of the line at a = 1. None with fewer than three points or two distinct a."""
    from scipy import stats

    a, y = np.asarray(a, float), np.asarray(y, float)
    keep = np.isfinite(a) & np.isfinite(y) & (a > 0) & (y > 0)
    a, y = a[keep], y[keep]
    if len(a) < 3 or len(np.unique(np.round(a, 6))) < 2:
        return None
    fit = stats.linregress(np.log(a), np.log(y))
    n = len(a)
    t = float(stats.t.ppf(0.5 + level / 2.0, n - 2))
    se_b, se_c = float(fit.stderr), float(fit.intercept_stderr)
    return {"exponent": float(fit.slope), "exponent_ci": [float(fit.slope - t * se_b), float(fit.slope + t * se_b)],
            "prefactor": float(np.exp(fit.intercept)),
            "prefactor_ci": [float(np.exp(fit.intercept - t * se_c)), float(np.exp(fit.intercept + t * se_c))],
            "n": n, "a_range": [float(a.min()), float(a.max())], "r2": float(fit.rvalue ** 2), "level": level}


def prefactor_fit(a, y, exponent: float, level: float = 0.95) -> dict | None:
    """The prefactor of y = prefactor x a^exponent at a fixed exponent: the mean of y / a^exponent
    with its Student-t ``level`` interval. None without two points."""
    from scipy import stats

    a, y = np.asarray(a, float), np.asarray(y, float)
    keep = np.isfinite(a) & np.isfinite(y) & (a > 0)
    ratio = y[keep] / a[keep] ** exponent
    n = len(ratio)
    if n < 2:
        return None
    m, se = float(ratio.mean()), float(ratio.std(ddof=1) / math.sqrt(n))
    t = float(stats.t.ppf(0.5 + level / 2.0, n - 1))
    return {"prefactor": m, "prefactor_ci": [m - t * se, m + t * se], "exponent": exponent, "n": n,
            "a_range": [float(a[keep].min()), float(a[keep].max())], "level": level}


def law_fits(a, runout, height=None) -> dict:
    """The fits the report states: one power law over every a; the small-a prefactor (a <= 2.3, the
    exponent fixed at 1); the large-a power law and prefactor at the exponent 2/3 (a >= 2.8); the
    height's power law at large a."""
    a, runout = np.asarray(a, float), np.asarray(runout, float)
    small, large = a <= SMALL_A, a >= LARGE_A
    out = {"all": power_fit(a, runout), "small_linear": prefactor_fit(a[small], runout[small], 1.0),
           "large": power_fit(a[large], runout[large]),
           "large_two_thirds": prefactor_fit(a[large], runout[large], 2.0 / 3.0)}
    if height is not None:
        h = np.asarray(height, float)
        out["height_large"] = power_fit(a[large], h[large])
        out["height_all"] = power_fit(a, h)
    return out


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


def collapse_points(quick: bool = False, aspects=None, resolution=None, grains_across=None) -> list:
    spec = STUDIES["collapse"]["quick" if quick else "full"]
    aspects = spec[0] if aspects is None else tuple(aspects)
    n = spec[2] if grains_across is None else grains_across
    resolution = spec[3] if resolution is None else resolution
    base = {} if n == GRAINS_ACROSS else {"grains_across": n}
    pts = [Point(_label(a, base), a, settings=dict(base)) for a in aspects]
    for a, n2 in resolution:
        s = {"grains_across": n2}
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
    path = out / "scenes" / (_safe(name) + ".toml")
    try:
        sc = scene_mod.from_dict(raw, path)
        if fixed:
            sc = sc.with_changes(fixed)
    except scene_mod.SceneError as exc:
        raise RunoutError(f"validate: point {point.label}: {exc}") from None
    write_scene(sc.raw, path, header=f"# validation column collapse, point {point.label} (toolkit.validate)")
    return scene_mod.load(path)


def _safe(text):
    import re

    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)[:180]


def _tasks(points, out: Path, seeds, fixed, force, frozen_files=None):
    from .sweep import Task

    tasks = []
    for pt in points:
        for s in seeds:
            pf = frozen_files.get((pt.aspect, s)) if (pt.frozen and frozen_files is not None) else None
            if pt.frozen and pf is None:
                continue
            sc = _scene_for(pt, out, fixed, s, pf)
            tasks.append((pt, s, Task(label=pt.label, seed=s, run_dir=str(out / "runs" / _safe(pt.label) / f"seed-{s}"),
                                      raw=sc.raw, path=str(sc.path), engine="ref", options={}, force=force)))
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
            rel = f"inputs/packing-{_safe(pt.label)}-seed-{s}.csv"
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
            q95 = (row.get("scalars") or {}).get("front_q95")   # taken by the sweep's worker already
            row["collapse"] = measure(t.run_dir, q95) if row.get("status") == "ok" else {}
        except Exception as exc:  # noqa: BLE001 -- one run that cannot be measured must not sink a study; say why
            row["collapse"] = {}
            row["message"] = f"{row.get('message', '')}; collapse measures: {type(exc).__name__}: {exc}"
        row.update(point=pt.label, role=pt.role, variant=pt.variant, nominal=pt.aspect)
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
        for k in ("aspect", "runout", "height", "runout_q95", "t_rest_scaled", "n_particles", "grains_across", "lost"):
            m, sd, n = _mean_sd([x.get(k) for x in ms])
            entry[k] = {"mean": m, "sd": sd, "n": n}
        entry["wall_seconds"] = float(sum(r.get("wall_seconds") or 0.0 for r in rs))
        table.append(entry)
    return table


def _xy(rows, role="main", variant="baseline", key="runout"):
    a, y = [], []
    for r in rows:
        c = r.get("collapse") or {}
        if r.get("role") == role and r.get("variant") == variant and c.get(key) is not None:
            a.append(c["aspect"])
            y.append(c[key])
    return np.asarray(a), np.asarray(y)


def run_collapse(out_dir, quick: bool = False, seeds=None, first_seed: int = 1, jobs=None, fixed=None,
                 force: bool = False, aspects=None, resolution=None, grains_across=None, stream=None) -> dict:
    """The validation study: collapses over a (settled) from about 0.5 to 8, each with ``seeds``
    packings, plus the resolution point(s) with twice the grains across L0; writes OUT/validation.md,
    OUT/validation.json, OUT/runs.csv and OUT/figures/*.png. Returns the JSON's dict."""
    stream = sys.stdout if stream is None else stream
    out = Path(out_dir)
    studyfolder.claim_study_folder(out, "validation",
                                 also_ours=lambda p: studyfolder.json_says(p / "validation.json", "study", "collapse"))
    t0, load0 = time.perf_counter(), _load()
    spec = STUDIES["collapse"]["quick" if quick else "full"]
    k = spec[1] if seeds is None else int(seeds)
    seed_list = [first_seed + i for i in range(k)]
    points = collapse_points(quick, aspects, resolution, grains_across)
    fixed = dict(fixed or {})
    tasks = _tasks(points, out, seed_list, fixed, force)
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    print(f"validate collapse: {len(tasks)} runs ({len(points)} columns x {k} packings), {jobs} processes -> {out}",
          file=stream, flush=True)
    rows = execute(tasks, jobs, stream)
    table = point_table(points, rows)
    a, R = _xy(rows)
    _, H = _xy(rows, key="height")
    aq, Rq = _xy(rows, key="runout_q95")
    fits = law_fits(a, R, H)
    fits_q95 = law_fits(aq, Rq)
    res = resolution_check(table)
    wall = time.perf_counter() - t0
    data = {"study": "collapse", "quick": quick, "seeds": seed_list, "jobs": jobs, "fixed": fixed,
            "wall_seconds": wall, "load_average_start": load0, "load_average_end": _load(),
            "cpu_count": os.cpu_count(), "laws": list(LAWS), "caveat": CAVEAT, "points": table, "fits": fits,
            "fits_runout_q95": fits_q95, "resolution": res,
            "runs": [_run_record(r) for r in rows], "command": _command()}
    figs = collapse_figures(out / "figures", rows, table, fits)
    data["figures"] = {k_: str(Path(v).relative_to(out)) for k_, v in figs.items()}
    fileio.write_json(out / "validation.json", data)
    write_runs_csv(out / "runs.csv", rows)
    md = out / "validation.md"
    fileio.atomic_write_text(md, collapse_markdown(data))
    data["report"] = str(md)
    return data


def _command():
    from .sweep import command_line

    return command_line()


def _run_record(r):
    keep = ("point", "role", "variant", "nominal", "seed", "run_dir", "status", "stop", "at_rest", "message",
            "wall_seconds", "n_particles", "collapse")
    return {k: r.get(k) for k in keep}


def write_runs_csv(path, rows):
    import csv
    import io

    keys = ("aspect", "runout", "height", "runout_q95", "t_rest_scaled", "L0", "H0", "L_inf", "H_inf",
            "grains_across", "n_particles", "lost")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", "variant", "seed", "status", "stop", "wall_seconds", *keys, "run_dir"])
    for r in rows:
        c = r.get("collapse") or {}
        w.writerow([r["point"], r["variant"], r["seed"], r["status"], r.get("stop"), r.get("wall_seconds"),
                    *[("" if c.get(k) is None else repr(float(c[k]))) for k in keys], r["run_dir"]])
    fileio.atomic_write_text(path, buf.getvalue())


def resolution_check(table) -> list:
    """Each resolution point against the main point of the same nominal a: the difference of the
    mean runouts with its Welch 95 % interval (toolkit.stats.difference)."""
    out = []
    mains = {e["nominal"]: e for e in table if e["role"] == "main"}
    for e in table:
        if e["role"] != "resolution" or e["nominal"] not in mains:
            continue
        m = mains[e["nominal"]]
        row = {"nominal": e["nominal"], "coarse": m["label"], "fine": e["label"],
               "grains_across": [m["grains_across"]["mean"], e["grains_across"]["mean"]]}
        for key in ("runout", "height", "aspect"):
            row[key] = [m[key]["mean"], e[key]["mean"]]
        out.append(row)
    return out



# ----------------------------------------------------------------------------------------------
# figures and the report


def _fmt(v, digits=3):
    return "–" if v is None else f"{v:.{digits}g}"


def _ci(f, key):
    if not f:
        return "–"
    lo, hi = f[f"{key}_ci"]
    return f"{f[key]:.3g} [{lo:.3g}, {hi:.3g}]"


def collapse_figures(fig_dir, rows, table, fits) -> dict:
    from .plot import _mpl

    plt = _mpl()
    fig_dir = Path(fig_dir)
    made = {}
    a, R = _xy(rows)
    _, H = _xy(rows, key="height")
    aq, Rq = _xy(rows, key="runout_q95")
    grid = np.geomspace(0.3, 12, 200)

    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    ax.loglog(grid[grid <= SMALL_A], 1.2 * grid[grid <= SMALL_A], "k-", lw=1.5, label="experiments: 1.2 a (a ≤ 2.3)")
    ax.loglog(grid[grid >= SMALL_A], 1.9 * grid[grid >= SMALL_A] ** (2 / 3), "k--", lw=1.5,
              label="experiments: 1.9 a^(2/3) (large a)")
    ax.axvspan(1.8, 2.8, color="0.9", zorder=0, label="quoted crossover 1.8–2.8")
    ax.loglog(a, R, "o", color="C0", ms=5, alpha=0.8, label="model: front of the continuous deposit")
    if len(aq):
        ax.loglog(aq, Rq, "s", color="C2", ms=4, alpha=0.6, mfc="none", label="model: q95 mass front")
    for r in rows:
        c = r.get("collapse") or {}
        if r.get("role") == "resolution" and c.get("runout") is not None:
            ax.loglog([c["aspect"]], [c["runout"]], "D", color="C3", ms=6, mfc="none")
    ax.plot([], [], "D", color="C3", mfc="none", label="model: twice the grains across L0")
    f = fits.get("all")
    if f:
        ax.loglog(grid, f["prefactor"] * grid ** f["exponent"], "-", color="C0", lw=1,
                  label=f"fit: {f['prefactor']:.2f} a^{f['exponent']:.2f}")
    ax.set_xlabel("a = H0/L0 (settled)")
    ax.set_ylabel("(L∞ − L0)/L0")
    ax.set_title("Runout of a 2D column collapse: model against experiments", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    made["runout"] = _save(fig, fig_dir / "runout_vs_a.png", plt)

    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    ax.loglog(grid, experiment_height(grid), "k-", lw=1.5, label="experiments: a (small a), a^(2/5) (large a)")
    ax.loglog(a, H, "o", color="C1", ms=5, alpha=0.8, label="model: largest deposit height")
    ax.set_xlabel("a = H0/L0 (settled)")
    ax.set_ylabel("H∞/L0")
    ax.set_title("Final height of the deposit", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    made["height"] = _save(fig, fig_dir / "height_vs_a.png", plt)

    fig, ax = plt.subplots(figsize=(6.2, 3.8))
    ratio = R / experiment_runout(a)
    ax.semilogx(a, ratio, "o", color="C0", label="front of the continuous deposit")
    if len(aq):
        ax.semilogx(aq, Rq / experiment_runout(aq), "s", color="C2", mfc="none", label="q95 mass front")
    ax.axhline(1.0, color="k", lw=1)
    ax.set_xlabel("a = H0/L0 (settled)")
    ax.set_ylabel("model / experiments")
    ax.set_title("Runout over the experiments' law (1.2 a; 1.9 a^(2/3) above a = 2.3)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    made["ratio"] = _save(fig, fig_dir / "runout_ratio.png", plt)

    conv = [e for e in table if e["role"] == "resolution"]
    if conv:
        fig, ax = plt.subplots(figsize=(6.2, 3.8))
        for k_, nominal in enumerate(sorted({e["nominal"] for e in conv})):
            es = sorted([e for e in table if e["nominal"] == nominal and e["role"] in ("main", "resolution")],
                        key=lambda e: e["grains_across"]["mean"] or 0)
            n = [e["grains_across"]["mean"] for e in es]
            for key, mk, lab in (("runout", "o-", "front of the continuous deposit"), ("runout_q95", "s--", "q95 mass front")):
                ax.errorbar(n, [e[key]["mean"] for e in es], yerr=[e[key]["sd"] or 0.0 for e in es], fmt=mk,
                            color=f"C{k_}", capsize=3, mfc="none" if key == "runout_q95" else None,
                            label=f"a = {nominal:g}: {lab}")
            ax.axhline(float(experiment_runout(es[0]["aspect"]["mean"])), color=f"C{k_}", lw=0.8, ls=":")
        ax.set_xscale("log")
        ticks = sorted({round(e["grains_across"]["mean"]) for e in table if e["grains_across"]["mean"]})
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.minorticks_off()
        ax.set_xlabel("mean grain diameters across L0")
        ax.set_ylabel("(L∞ − L0)/L0")
        ax.set_title("Does the runout depend on the grain count? (dotted: experiments)", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        fig.tight_layout()
        made["resolution"] = _save(fig, fig_dir / "resolution.png", plt)

    prof = deposit_profiles(rows)
    if prof:
        fig, ax = plt.subplots(figsize=(7.0, 3.6))
        for k_, (aspect, xs, hs) in enumerate(prof):
            ax.plot(xs, hs, "-", lw=1.2, label=f"a = {aspect:.2g}")
        ax.set_xlabel("x / L0 (back wall at 0, gate at 1)")
        ax.set_ylabel("h / L0")
        ax.set_title("Deposits (first packing of each a): surface height, bins of 3 diameters", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        made["profiles"] = _save(fig, fig_dir / "deposits.png", plt)
    return made


def deposit_profiles(rows) -> list:
    """[(aspect, x/L0, h/L0)] of the first main run of each point, from its final.csv."""
    from . import metrics, results

    out, seen = [], set()
    for r in rows:
        c = r.get("collapse") or {}
        if r.get("role") != "main" or not c or r["point"] in seen:
            continue
        seen.add(r["point"])
        res = results.read(r["run_dir"])
        p = res.final
        prof = metrics.depth_profile(p.x, p.y, p.r, bed=0.0)
        out.append((c["aspect"], np.asarray(prof["centres"]) / c["L0"], np.asarray(prof["h"]) / c["L0"]))
    return sorted(out, key=lambda t: t[0])


def _save(fig, path, plt):
    with fileio.atomic_path(path, suffix=".part.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


def collapse_markdown(data) -> str:
    fits, points = data["fits"], data["points"]
    L = ["# Validation: 2D granular column collapse against experiments", ""]
    if data.get("command"):
        L += [f"`{data['command']}`", ""]
    la, le = data.get("load_average_start"), data.get("load_average_end")
    L += [f"- {'quick study' if data['quick'] else 'full study'}: {len(points)} columns x {len(data['seeds'])} "
          f"packings (seeds {', '.join(map(str, data['seeds']))}), reference DEM, {data['jobs']} processes on "
          f"{data['cpu_count']} CPUs; wall time {data['wall_seconds']:.0f} s; load average "
          + (f"{la[0]:.2f} at the start, {le[0]:.2f} at the end" if la and le else "unknown"),
          "- changes on every column: " + (", ".join(f"`{k} = {v}`" for k, v in data["fixed"].items())
                                           if data["fixed"] else "none (the column-collapse template's material: "
                                           "friction 0.5, wall friction 0.5, rolling resistance 0.1, restitution "
                                           "0.5, quasi-2D spheres)"), ""]
    L += ["## How it is measured", "",
          "- a = H0/L0 **after settling**: H0 the mean height of the settled column's top (top of the highest "
          "grain per bin of one mean diameter across the column), L0 the gate minus the rear of the column.",
          "- L∞: the front of the **continuous deposit**, from the deposit's mass: a window of 3 mean diameters "
          "walks forward from the back wall; the deposit goes on while the grains in the window hold at least "
          "half a mean diameter of solid (Σπr² / window width; a layer of touching grains holds π/4 diameter, "
          "a grain alone about 1/4). One grain, or a few strewn ahead, cannot move it; the papers too measure "
          "the end of the continuous deposit.",
          "- H∞: the deposit's largest height (top of the highest grain per bin of 3 diameters, over the bins "
          "holding at least half a diameter of solid: the metrics' `depth_max`).",
          "- Also shown: the q95 mass front (`front_q95`/L0, grain centres): 95 % of the deposited mass lies "
          "behind it. It sits behind L∞ by the deposit's thin tip.", ""]
    L += ["## Runout and height against the experiments", "",
          "| a nominal | a settled | grains across L0 | N | runs | (L∞−L0)/L0 | q95 front / L0 | experiments | "
          "model / exp. | H∞/L0 | exp. (a, a^(2/5)) | t_rest / √(2H0/g) |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in points:
        am = e["aspect"]["mean"]
        R = e["runout"]["mean"]
        ex = float(experiment_runout(am)) if am is not None else None
        L.append("| " + " | ".join([
            f"{e['nominal']:g}" + (" (resolution)" if e["role"] == "resolution" else ""),
            _pm(e["aspect"]), _fmt(e["grains_across"]["mean"]), _fmt(e["n_particles"]["mean"], 4),
            f"{e['measured']}/{e['runs']}", _pm(e["runout"]), _pm(e["runout_q95"]), _fmt(ex),
            _fmt(R / ex if R is not None and ex else None), _pm(e["height"]),
            _fmt(float(experiment_height(am)) if am is not None else None), _pm(e["t_rest_scaled"])]) + " |")
    L += ["", "Each cell: mean ± sample sd over the packings. Experiments: 1.2 a up to a = 2.3, 1.9 a^(2/3) above "
          "(Lube et al. 2005; Lajeunesse et al. 2005). t_rest: kinetic energy below 1 % of its peak (Staron & Hinch "
          "2005: the flow stops at about 2.5 √(2H0/g)).", ""]
    bad = [f"- {e['label']}: {m}" for e in points for m in e["not_measured"]]
    if bad:
        L += ["Runs not measured (not ok or not at rest):", *bad, ""]
    L += ["## Fitted laws (95 % confidence intervals, scipy.stats)", "",
          "| fit | over | runs | exponent | prefactor | experiments |", "|---|---|---|---|---|---|"]
    rows_ = (("all", "power law, every a", "1 to 2/3 (piecewise); Balmforth & Kerswell 0.9 wide, 0.65 narrow",
              "exponent", "prefactor"),
             ("small_linear", f"prefactor at exponent 1, a ≤ {SMALL_A}", "1.2 (Lube; Lajeunesse)", None, "prefactor"),
             ("large", f"power law, a ≥ {LARGE_A}", "2/3, prefactor 1.9 (Lube)", "exponent", "prefactor"),
             ("large_two_thirds", f"prefactor at exponent 2/3, a ≥ {LARGE_A}", "1.9 (Lube; another reading 1.8)",
              None, "prefactor"),
             ("height_large", f"H∞/L0 power law, a ≥ {LARGE_A}", "2/5 (Lube)", "exponent", "prefactor"))
    for key, over, exp, ek, pk in rows_:
        f = fits.get(key)
        if not f:
            L.append(f"| {key} | {over} | – | – | – | {exp} |")
            continue
        L.append(f"| {key} | {over} (a {f['a_range'][0]:.2g}–{f['a_range'][1]:.2g}) | {f['n']} | "
                 f"{_ci(f, 'exponent') if ek else _fixed(f)} | {_ci(f, 'prefactor')} | {exp} |")
    fq = data.get("fits_runout_q95", {}).get("all")
    if fq:
        L += ["", f"With the q95 mass front instead of L∞: exponent {_ci(fq, 'exponent')}, prefactor "
              f"{_ci(fq, 'prefactor')}."]
    L += ["", "## Does the result depend on the grain count?", ""]
    if data["resolution"]:
        for r in data["resolution"]:
            c, f = r["runout"], r["height"]
            L.append(f"- a = {r['nominal']:g} (nominal): {_fmt(r['grains_across'][0])} → {_fmt(r['grains_across'][1])} grains "
                     f"across L0: runout {_fmt(c[0])} → {_fmt(c[1])}"
                     + (f" ({100 * (c[1] - c[0]) / c[0]:+.0f} %)" if None not in c else "")
                     + f", H∞/L0 {_fmt(f[0])} → {_fmt(f[1])}, settled a {_fmt(r['aspect'][0])} → {_fmt(r['aspect'][1])}"
                     + _resolution_verdict(data, r))
    else:
        L.append("- no resolution point in this study")
    L += ["", "## Sources", ""] + [f"- **{x['id']}** ({x['what']}): {x['law']}. {x['source']}."
                                   + (f" {x['note'][0].upper() + x['note'][1:]}." if x["note"] else "") for x in LAWS]
    L += ["", "## Caveat", "", CAVEAT, ""]
    L += ["## Figures", ""] + [f"![{k}]({v})" for k, v in data.get("figures", {}).items()] + [""]
    L += ["Every run: runs.csv (and validation.json); each run's folder under runs/ is kept, so a second call "
          "reuses it.", ""]
    return "\n".join(L)


def _resolution_verdict(data, r) -> str:
    """The Welch interval of the fine minus the coarse runout, from the runs."""
    from . import stats as S

    runs = data["runs"]
    xs = [x["collapse"]["runout"] for x in runs if x["point"] == r["coarse"] and x.get("collapse")]
    ys = [x["collapse"]["runout"] for x in runs if x["point"] == r["fine"] and x.get("collapse")]
    if len(xs) < 2 or len(ys) < 2:
        return " (too few runs for an interval)"
    d = S.difference(np.asarray(xs, float), np.asarray(ys, float))
    return (f"; difference {float(d['estimate']):+.2f}, 95 % interval [{float(d['low']):+.2f}, "
            f"{float(d['high']):+.2f}] (Welch)")


def _fixed(f):
    return f"{f['exponent']:.3g} (fixed)"


def _pm(s):
    if not s or s.get("mean") is None:
        return "–"
    return f"{s['mean']:.3g}" + (f" ± {s['sd']:.2g}" if s.get("sd") is not None else "")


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
        print(f"validate: the material variants leave out {_runs_text(left_out)}: the baseline's run did not "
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
    data["figures"] = {k_: str(Path(v).relative_to(out)) for k_, v in figs.items()}
    fileio.write_json(out / "effects.json", data)
    write_runs_csv(out / "effects-runs.csv", rows)
    md = out / "effects.md"
    fileio.atomic_write_text(md, effects_markdown(data))
    data["report"] = str(md)
    return data


def _runs_text(runs) -> str:
    """[{aspect, seed}] as "a = 4 seed 1, ..." (the effects study's left-out runs)."""
    return ", ".join(f"a = {u['aspect']:g} seed {u['seed']}" for u in runs)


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


def effects_figures(fig_dir, rows, variants) -> dict:
    from .plot import _mpl

    plt = _mpl()
    made = {}
    factors = [f for f in dict.fromkeys(v["factor"] for v in variants) if f != "baseline"]
    if not factors:
        return made
    ncol = 3
    nrow = math.ceil(len(factors) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.0 * ncol, 3.3 * nrow), squeeze=False)
    grid = np.geomspace(0.5, 10, 100)
    base = next(v for v in variants if v["variant"] == "baseline")
    for ax, fac in zip(axes.flat, factors):
        ax.loglog(grid, experiment_runout(grid), "k-", lw=1.2, label="experiments")
        for k_, v in enumerate([base] + [v for v in variants if v["factor"] == fac]):
            xs = [b["aspect"] for b in v["by_aspect"]]
            ys = [b["runout"] for b in v["by_aspect"]]
            es = [b["runout_sd"] or 0.0 for b in v["by_aspect"]]
            ax.errorbar(xs, ys, yerr=es, marker="o", ms=4, capsize=3, lw=1, label=v["variant"],
                        color="0.5" if v is base else f"C{k_}")
        ax.set_title(fac, fontsize=9)
        ax.set_xlabel("a (settled)", fontsize=8)
        ax.set_ylabel("(L∞ − L0)/L0", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(factors):]:
        ax.axis("off")
    fig.tight_layout()
    made["effects_runout"] = _save(fig, Path(fig_dir) / "effects_runout.png", plt)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 0.42 * len(variants) + 1.6))
    fig.suptitle("(L∞ − L0)/L0 = λ a^α fitted to each variant", fontsize=9)
    names = [v["variant"] for v in variants]
    ypos = np.arange(len(variants))[::-1]
    for y, v in zip(ypos, variants):
        f, e = v["fit"], v["experiments_fit"]
        col = "0.4" if v["variant"] == "baseline" else "C0"
        if f:
            for ax, key in ((ax1, "exponent"), (ax2, "prefactor")):
                lo, hi = f[key + "_ci"]
                ax.errorbar([f[key]], [y], xerr=[[f[key] - lo], [hi - f[key]]], fmt="o", color=col, capsize=3)
        if e:
            ax1.plot([e["exponent"]], [y], "k|", ms=12)
            ax2.plot([e["prefactor"]], [y], "k|", ms=12)
    for ax, what in ((ax1, "exponent α"), (ax2, "prefactor λ")):
        ax.set_yticks(ypos, names, fontsize=7)
        ax.set_xlabel(f"{what}, 95 % interval (|: experiments at the same a)", fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    made["effects_fits"] = _save(fig, Path(fig_dir) / "effects_fits.png", plt)
    return made


def effects_markdown(data) -> str:
    L = ["# Why the model runs long: each modelling choice against the prefactor and the exponent", ""]
    if data.get("command"):
        L += [f"`{data['command']}`", ""]
    la, le = data.get("load_average_start"), data.get("load_average_end")
    aspects = ", ".join(f"{a:g}" for a in data["aspects"])
    L += [f"- {'quick' if data['quick'] else 'full'} study: aspect ratios (nominal) {aspects}, "
          f"{len(data['seeds'])} packings each; {data['jobs']} processes on {data['cpu_count']} CPUs; wall time "
          f"{data['wall_seconds']:.0f} s; load average "
          + (f"{la[0]:.2f} → {le[0]:.2f}" if la and le else "unknown"),
          "- baseline: the validation's collapse (friction 0.5, wall friction 0.5, rolling resistance 0.1, "
          f"restitution 0.5, quasi-2D spheres, {data['grains_across']} mean diameters across L0, radii ±20 %); "
          "each variant changes one thing. Material variants (rolling resistance, friction, basal friction, shape) "
          "start from the baseline's own settled packings, so their difference to it is paired packing by packing.",
          "- fit: (L∞ − L0)/L0 = λ a^α over the variant's runs; the experiments' law (1.2 a; 1.9 a^(2/3) above "
          "2.3) fitted the same way at the same settled a is the column 'experiments'.", ""]
    L += ["| variant | runs | α [95 %] | λ [95 %] | small-a slope (a ≤ 2.3) | experiments α, λ "
          "| runout at each a (model / exp.; Δ vs baseline [95 %]) |",
          "|---|---|---|---|---|---|---|"]
    for v in data["variants"]:
        f, e, s = v["fit"], v["experiments_fit"], v["small_linear"]
        cells = []
        for b in v["by_aspect"]:
            c = f"a {b['aspect']:.2g}: {b['runout']:.3g} / {b['experiments']:.3g}"
            if "vs_baseline" in b:
                d = b["vs_baseline"]
                c += f"; Δ {d['difference']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}]"
            cells.append(c)
        L.append(f"| {v['variant']} | {v['runs']} | {_ci(f, 'exponent')} | {_ci(f, 'prefactor')} | "
                 f"{_ci(s, 'prefactor') if s else '–'} | "
                 + (f"{e['exponent']:.3g}, {e['prefactor']:.3g}" if e else "–") + " | " + "<br>".join(cells) + " |")
    L += ["", "Δ: the variant's runout minus the baseline's. Material variants: at the same nominal a on the "
          "same packings (paired t). Packing variants (grains across, polydispersity) settle to another a: "
          "against the baseline's fitted law at each run's own settled a (paired t). With 2 packings the "
          "interval uses t(0.975, 1) = 12.7: only large effects come out significant.", ""]
    bad = [f"- {e['label']}: {m}" for e in data["points"] for m in e["not_measured"]]
    if bad:
        L += ["Runs not measured (not ok, or still moving at run.duration):", *bad, ""]
    gone = data.get("frozen_left_out") or []
    if gone:
        L += ["Material variants not run, at every value, because the baseline's run did not settle their "
              f"packing: {_runs_text(gone)}.", ""]
    L += ["## Figures", ""] + [f"![{k}]({v})" for k, v in data.get("figures", {}).items()] + [""]
    L += ["## Caveat", "", CAVEAT, ""]
    return "\n".join(L)


def overlay_figure(studies, path, title: str = "") -> Path:
    """Several collapse studies' runouts on one plot against the experiments: ``studies`` is
    [(label, validation.json path)] (e.g. the template's material and a calibrated one)."""
    from .plot import _mpl

    plt = _mpl()
    grid = np.geomspace(0.3, 12, 200)
    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    ax.loglog(grid[grid <= SMALL_A], 1.2 * grid[grid <= SMALL_A], "k-", lw=1.5, label="experiments: 1.2 a")
    ax.loglog(grid[grid >= SMALL_A], 1.9 * grid[grid >= SMALL_A] ** (2 / 3), "k--", lw=1.5,
              label="experiments: 1.9 a^(2/3)")
    for k, (label, jpath) in enumerate(studies):
        data = json.loads(Path(jpath).read_text())
        pts = [e for e in data["points"] if e["role"] == "main" and e["runout"]["mean"] is not None]
        ax.errorbar([e["aspect"]["mean"] for e in pts], [e["runout"]["mean"] for e in pts],
                    yerr=[e["runout"]["sd"] or 0.0 for e in pts], fmt="o", color=f"C{k}", capsize=3, ms=5,
                    label=label)
        f = (data.get("fits") or {}).get("all")
        if f:
            ax.loglog(grid, f["prefactor"] * grid ** f["exponent"], "-", color=f"C{k}", lw=0.8,
                      label=f"  fit {f['prefactor']:.2f} a^{f['exponent']:.2f}")
    ax.set_xlabel("a = H0/L0 (settled)")
    ax.set_ylabel("(L∞ − L0)/L0")
    ax.set_title(title or "Runout against the experiments", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, Path(path), plt)
