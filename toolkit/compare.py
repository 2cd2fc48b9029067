"""Compare runs of one scene across engines (and seeds): verdicts that say what the runs support.

DEM is chaotic: two runs that differ only in round-off diverge grain by grain, so each run is one
draw from the scatter over packings of the same statistics (``runout run SCENE --seeds K``), and a
comparison is a statement about means. For every metric and every group against the reference group
the report gives the difference of the means with its 95 % confidence interval (Welch's t, or the
paired t where both groups ran the same packings) and one of three verdicts (:mod:`toolkit.stats`):

* **equivalent**: the difference is within the metric's tolerance (:data:`METRICS`, or
  ``tolerances``), by two one-sided tests at 5 % (the 90 % interval lies inside +-tolerance);
* **differ**: the difference is significant (Holm-adjusted p < 0.05 across the pair's verdict
  metrics) *and* larger than the tolerance;
* **inconclusive**: neither, with the packings per group that would settle it; also where a group
  falls into separate clusters (:func:`toolkit.stats.clusters`) or holds one run.

Verdicts rest on mass-based metrics (:func:`toolkit.metrics.mass_runout`): fronts at mass quantiles
along the path from the release, the centre-of-mass travel, H/L to the q95 front, the deposit's area
and depths, the mass per stretch of the path. Metrics a single grain decides (the farthest grain,
the end of the continuous deposit) are shown as descriptive, never judged.

How a run ended is read from result.json's ``stop`` and ``at_rest`` (never from its message): a run
that failed, went unstable, was interrupted or says no ``stop`` at all is left out (named in the
report); a run that is not at rest (``stop = duration``: still moving at run.duration, or ``all_lost``)
has a deposit that is not final, so it is left out of the deposit metrics' verdicts (named too).

Only the common result layout (:mod:`toolkit.results`) is read, never engine-specific files. The
scene of a run comes from result.json's ``scene_raw``, else from a ``scene.toml`` in the run folder,
else from the scene files given to :func:`compare` (matched by ``scene_sha256``).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import metrics as M
from . import fileio, results
from . import stats as S
from .errors import RunoutError


@dataclass(frozen=True)
class Metric:
    key: str
    unit: str
    what: str
    role: str                 # headline | verdict | descriptive
    tolerance: tuple | None   # ("rel", fraction of the reference mean) | ("abs", in the unit) | None
    deposit: bool = True      # read from the final state: final only for a run at rest
    scale: str | None = None  # a relative tolerance is a fraction of this metric's reference mean (default: its own)


# Every scalar metric of a run. headline: mass-based, judged and shown first; verdict: judged;
# descriptive: shown with its difference and interval, never judged (a single grain decides it, or it
# repeats a judged one). Tolerances are what a verification would call the same: a few per cent for
# fronts and travel, more for depths and energies whose seed scatter is larger; absolute for fractions
# and ratios near 1. The fronts' relative tolerance is a fraction of the runout (front_q95): measured
# from the release, front_q50 sits near zero where half the mass stays behind a gate, and a fraction
# of itself would demand sub-grain agreement.
METRICS = (
    Metric("front_q50", "m", "front of 50 % of the deposited mass, along the path from the release", "headline", ("rel", 0.05), scale="front_q95"),
    Metric("front_q90", "m", "front of 90 % of the deposited mass", "headline", ("rel", 0.05), scale="front_q95"),
    Metric("front_q95", "m", "front of 95 % of the deposited mass", "headline", ("rel", 0.05), scale="front_q95"),
    Metric("com_travel", "m", "travel of the deposited mass's centre along the path", "headline", ("rel", 0.05)),
    Metric("h_over_l", "-", "H/L: top of the released mass to the bed under the q95 front", "headline", ("rel", 0.05)),
    Metric("deposit_length", "m", "extent of the central 90 % of the mass (q95 - q05 front)", "headline", ("rel", 0.05), scale="front_q95"),
    Metric("deposit_area", "m^2", "area under the deposit's surface where it is >= half a diameter of solid thick", "headline", ("rel", 0.10)),
    Metric("depth_max", "m", "largest deposit depth", "headline", ("rel", 0.10)),
    Metric("depth_mean", "m", "mean deposit depth over the deposit", "headline", ("rel", 0.10)),
    Metric("mass_behind_release", "-", "fraction of the deposited mass behind the release", "headline", ("abs", 0.03)),
    Metric("com_h_over_l", "-", "drop of the centre of mass over its horizontal travel", "verdict", ("rel", 0.05)),
    Metric("upper_over_lower", "-", "mean radius, upper / lower third of the deposit", "verdict", ("abs", 0.05)),
    Metric("front_over_tail", "-", "mean radius, front / rear third of the deposit", "verdict", ("abs", 0.05)),
    Metric("potential_released", "J", "potential energy released", "verdict", ("rel", 0.05)),
    Metric("kinetic_peak", "J", "peak kinetic energy", "verdict", ("rel", 0.10), deposit=False),
    Metric("t_kinetic_peak", "s", "time of the kinetic-energy peak", "verdict", ("rel", 0.10), deposit=False),
    Metric("time_to_rest", "s", "time to rest (kinetic energy below 1 % of its peak)", "verdict", ("rel", 0.15)),
    Metric("front_q99", "m", "front of 99 % of the mass (a handful of grains)", "descriptive", ("rel", 0.05), scale="front_q95"),
    Metric("travel_angle", "deg", "travel angle atan(h_over_l)", "descriptive", ("rel", 0.05)),
    Metric("front_x_deposit", "m", "x of the end of the continuous deposit (first gap)", "descriptive", None),
    Metric("front_x_p99", "m", "x of the 99th-percentile grain edge", "descriptive", None),
    Metric("front_x", "m", "x of the farthest grain edge", "descriptive", None),
    Metric("front_travel", "m", "travel in x of the 99th-percentile grain edge", "descriptive", None),
    Metric("along_path", "m", "travel along the path of the 99th-percentile grain", "descriptive", None),
    Metric("h_over_l_deposit_end", "-", "H/L to the end of the continuous deposit", "descriptive", None),
    Metric("com_dx", "m", "centre-of-mass displacement in x", "descriptive", None),
    Metric("com_dy", "m", "centre-of-mass displacement in y", "descriptive", None),
    Metric("x_head_start", "m", "start of the deposit's head (last 20 % of its area)", "descriptive", None),
    Metric("lost", "-", "grains that left the domain", "descriptive", None),
)
MASS_FRACTION = "mass_fraction:"   # + a path curve's id: the deposited mass ahead of the release on it
MASS_FRACTION_TOLERANCE = ("abs", 0.03)
UNITS = {m.key: m.unit for m in METRICS}
REST_FRACTION = 0.01
STOPS = ("at_rest", "duration", "all_lost", "unstable", "failed", "interrupted")
ALPHA = S.ALPHA


def metric_info(key: str) -> Metric:
    """The :class:`Metric` of a key, the per-curve mass fractions included."""
    for m in METRICS:
        if m.key == key:
            return m
    if key.startswith(MASS_FRACTION):
        curve = key[len(MASS_FRACTION):]
        return Metric(key, "-", f"fraction of the deposited mass ahead of the release on '{curve}'", "headline",
                      MASS_FRACTION_TOLERANCE)
    raise KeyError(key)


def parse_tolerance(spec: str) -> tuple[str, tuple]:
    """``METRIC=5%`` (a percentage of the reference group's mean) or ``METRIC=0.002`` (absolute, in
    the metric's unit) -> (metric, ("rel" | "abs", value))."""
    key, sep, val = spec.partition("=")
    key, val = key.strip(), val.strip()
    if not sep or not key or not val:
        raise RunoutError(f"--tolerance {spec}: expected METRIC=VALUE (e.g. front_q50=5% or depth_max=0.002)")
    judged = [m.key for m in METRICS if m.role != "descriptive"]
    if key not in judged and not key.startswith(MASS_FRACTION):
        import difflib

        near = difflib.get_close_matches(key, judged, n=1)
        raise RunoutError(f"--tolerance {spec}: '{key}' is not a judged metric"
                          + (f" (did you mean '{near[0]}'?)" if near else "") + f"; judged: {', '.join(judged)}, "
                          f"{MASS_FRACTION}<curve>")
    rel = val.endswith("%")
    try:
        x = float(val[:-1] if rel else val)
    except ValueError:
        raise RunoutError(f"--tolerance {spec}: '{val}' is not a number (or a percentage like 5%)") from None
    if not (x >= 0 and math.isfinite(x)):
        raise RunoutError(f"--tolerance {spec}: must be a finite number >= 0")
    return key, ("rel", x / 100.0) if rel else ("abs", x)


def _tolerance_text(tol, scale=None) -> str:
    if tol is None:
        return "-"
    kind, v = tol
    if kind == "abs":
        return f"{v:g}"
    return f"{100 * v:g} %" + (f" of {scale}" if scale else "")


def _spec(key, tolerances):
    mi = metric_info(key)
    return tolerances.get(key, mi.tolerance), mi.scale


# ----------------------------------------------------------------------------------------------
# finding and reading runs


def find_runs(paths) -> list[Path]:
    """Run folders named by ``paths``: a folder holding result.json is a run; any other folder
    stands for every run below it (e.g. OUT/<engine>/seed-<s>/result.json)."""
    found = []
    for p in paths:
        p = Path(p)
        if (p / "result.json").is_file():
            found.append(p)
        elif p.is_dir():
            below = sorted(q.parent for q in p.rglob("result.json"))
            if not below:
                raise RunoutError(f"{p}: no result.json in it or below it (not a run folder)")
            found += below
        else:
            raise RunoutError(f"{p}: no such run folder")
    out, seen = [], set()
    for p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def scene_raw(res, scenes=()) -> dict | None:
    """The scene's keys of a run (see the module docstring); None when nothing says."""
    raw = res.info.get("scene_raw")
    if raw:
        return raw
    toml = res.path / "scene.toml"
    if toml.is_file():
        import tomllib

        try:
            return tomllib.loads(toml.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise RunoutError(f"{toml}: not a readable scene file ({exc})") from None
    for sc in scenes:
        if sc.sha256 == res.info.get("scene_sha256"):
            return sc.raw
    return None


def _scene_from_raw(raw, run_dir):
    """A validated Scene from its keys, or None when it cannot be rebuilt (e.g. a particle file
    that is not beside the run)."""
    from . import scene as scene_mod
    from .errors import SceneError

    if not raw:
        return None
    try:
        return scene_mod.from_dict(raw, Path(run_dir) / "scene.toml")
    except SceneError:
        return None


def flatten(raw: dict, prefix: str = "") -> dict:
    """Dotted keys of a scene's tables: ``material.friction``, ``wall[2].points``, ... (the packing
    seed left out: seeds differ within a group by design)."""
    out = {}
    for k, v in raw.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(flatten(v, key))
        elif isinstance(v, list) and v and all(isinstance(t, dict) for t in v):
            for i, t in enumerate(v):
                out.update(flatten(t, f"{key}[{i}]"))
        else:
            out[key] = v
    out.pop("packing.seed", None)
    return out


def differing_keys(raws: list) -> dict:
    """{dotted key: [value in each scene]} for the keys whose values are not all equal."""
    flats = [flatten(r) for r in raws]
    keys = sorted(set().union(*flats)) if flats else []
    out = {}
    for k in keys:
        vals = [f.get(k) for f in flats]
        if any(json.dumps(v, sort_keys=True) != json.dumps(vals[0], sort_keys=True) for v in vals):
            out[k] = vals
    return out


# ----------------------------------------------------------------------------------------------
# the metrics of one run


@dataclass
class RunMetrics:
    path: Path
    engine: str
    seed: object
    status: str
    message: str
    scene_sha256: str
    scene_name: str
    raw: dict | None
    stop: str = "failed"        # result.json's stop, or "unknown" when it has none
    at_rest: bool = False
    usable: bool = False        # ended ok with a known stop: its flow metrics count
    why: str = ""               # why it is not usable, or why its deposit is not final
    scalars: dict = field(default_factory=dict)
    series: dict = field(default_factory=dict)
    final: object = None
    scene: object = None

    @property
    def deposit_final(self) -> bool:
        """Its deposit metrics count: it came to rest."""
        return self.usable and self.at_rest


def run_stop(info: dict) -> tuple[str, bool, bool, str]:
    """(stop, at_rest, usable, why) from result.json's fields alone: ``stop`` and ``at_rest``.

    A result without ``stop`` (an older run, or an engine that does not write it) is treated as
    failed: nothing says whether it finished, and its message is not parsed."""
    stop = info.get("stop")
    if stop is None:
        return "unknown", False, False, ("result.json has no 'stop' (how the run ended is unknown: written "
                                         "before the structured stop reason): treated as failed")
    if stop not in STOPS:
        return str(stop), False, False, f"unknown stop '{stop}' (known: {', '.join(STOPS)}): treated as failed"
    at_rest = info.get("at_rest") is True
    status = info.get("status", "failed")
    if status != "ok" or stop in ("unstable", "failed", "interrupted"):
        msg = info.get("message") or "no message"
        return stop, False, False, f"{stop}: {msg}"
    if stop == "at_rest" and not at_rest:
        return stop, False, True, "stop = at_rest but at_rest = false: its deposit is not taken as final"
    if not at_rest:
        why = {"duration": "not at rest: reached run.duration while still moving (its deposit is not final)",
               "all_lost": "every grain left the domain (no deposit)"}.get(stop, f"not at rest ({stop})")
        return stop, False, True, why
    return stop, True, True, ""


def _frames_series(res) -> dict:
    t, p99, dep, front = [], [], [], []
    for tt, path in res.frames:
        p, _ = results.read_frame(path)
        if len(p) == 0:
            continue
        f = M.front(p.x, p.r)
        t.append(tt)
        p99.append(f["front_x_p99"])
        dep.append(f["front_x_deposit"])
        front.append(f["front_x"])
    return {"t": t, "front_x_p99": p99, "front_x_deposit": dep, "front_x": front}


def path_axis(scene):
    """(PathAxis, gate vertices or None) of a scene; a straight x axis on y = 0 when it is unknown."""
    if scene is None:
        return M.PathAxis(), None
    from . import geometry as geometry_mod

    geo = geometry_mod.build(scene)
    gate = scene.release.wall if scene.release.kind == "gate" else None
    axis = M.PathAxis.of_geometry(geo, skip=(gate,) if gate else ())
    return axis, (geo.polyline(gate) if gate else None)


def _cdf_series(axis, origin, x, m, points: int = 200) -> dict:
    """Cumulative mass fraction against s - origin (m), thinned to about ``points`` points."""
    s = axis.s(x) - origin
    order = np.argsort(s, kind="stable")
    s, w = s[order], np.asarray(m, float)[order]
    cum = np.cumsum(w) / w.sum()
    keep = np.unique(np.linspace(0, len(s) - 1, min(points, len(s))).round().astype(int))
    return {"s": s[keep].tolist(), "fraction": cum[keep].tolist()}


def common_bins(finals) -> tuple:
    """(bin_width, origin) of the deposit profiles of runs compared together (m): bins of 3 mean
    diameters of all their final grains, from the rearmost grain's back; (None, None) for none, and
    then each run bins its own."""
    finals = [f for f in finals if f is not None and len(f)]
    if not finals:
        return None, None
    bin_width = 3.0 * 2.0 * float(np.mean(np.concatenate([f.r for f in finals])))
    return bin_width, float(min((f.x - f.r).min() for f in finals))


def binned_scalars(p, bed, bin_width=None, origin=None) -> tuple[dict, dict]:
    """The metrics of a deposit ``p`` (Particles) that depend on its profile's bins (deposit_area,
    depth_max, depth_mean, the profile's ends, segregation), and the profile."""
    prof = M.depth_profile(p.x, p.y, p.r, bed=bed, bin_width=bin_width, origin=origin)
    s = dict(deposit_area=prof["area"], depth_max=prof["depth_max"], depth_mean=prof["depth_mean"],
             x_head_start=prof["x_head_start"], x_tail_end=prof["x_tail_end"], x_rear=prof["x_rear"])
    s.update(M.segregation(p.x, p.y, p.r, bed=bed, bin_width=bin_width))
    return s, prof


def run_metrics(res, scenes=(), bin_width=None, origin=None) -> RunMetrics:
    """Every metric of one run (SI units), from its common layout only (see :data:`METRICS`).

    ``origin`` here is where the deposit-profile bins start (m, shared by a comparison)."""
    from . import physics

    info = res.info
    raw = scene_raw(res, scenes)
    sc = _scene_from_raw(raw, res.path)
    stop, at_rest, usable, why = run_stop(info)
    rm = RunMetrics(path=res.path, engine=res.engine, seed=info.get("seed"), status=res.status,
                    message=info.get("message", ""), scene_sha256=info.get("scene_sha256", ""),
                    scene_name=info.get("scene", "?"), raw=raw, scene=sc, stop=stop, at_rest=at_rest,
                    usable=usable, why=why)
    if not usable:
        return rm
    s = {"lost": info.get("lost", 0)}
    en = info.get("energy") or {}
    s.update(M.energy_summary(en.get("t", []), en.get("kinetic", []), REST_FRACTION))
    rm.scalars = s
    rm.series = {"energy": {"t": list(en.get("t", [])), "kinetic": list(en.get("kinetic", []))}}
    if len(res.final) == 0:
        return rm
    p = res.final
    rm.final = p
    axis, gate = path_axis(sc)
    bed = axis.bed
    mass = (lambda r: physics.mass(sc, r)) if sc is not None else (lambda r: np.asarray(r, float) ** 3)
    m = mass(p.r)
    if res.frames:
        p0, ids0 = res.frame(0)
        s.update(M.runout(p0.x, p0.y, p0.r, p.x, p.y, p.r, path=axis.vertices if axis.stretches else None,
                          m0=mass(p0.r), m=m))
        for old, new in (("H_over_L", "h_over_l_deposit_end"), ("travel_angle_deg", "travel_angle_deposit_end"),
                         ("H", "H_deposit_end"), ("L", "L_deposit_end")):
            s[new] = s.pop(old)
        _, i0, i1 = np.intersect1d(ids0, res.ids, return_indices=True)
        start = (np.empty(len(p.x)), np.empty(len(p.x)))
        have = np.zeros(len(p.x), bool)
        start[0][i1], start[1][i1], have[i1] = p0.x[i0], p0.y[i0], True
        s0 = M.release_origin(axis, p0.x, p0.r, gate)
        if have.all():
            s.update(M.mass_runout(axis, s0, p.x, p.y, p.r, m, p0.x, p0.y, p0.r, start=start))
        else:  # ids do not match the first frame: the released mass's own centre
            s.update(M.mass_runout(axis, s0, p.x, p.y, p.r, m, p0.x, p0.y, p0.r, start_m=mass(p0.r)))
        if sc is not None:
            s["potential_released"] = M.potential_energy_released(
                physics.mass(sc, p.r[i1]), p0.y[i0], p.y[i1], sc.gravity, p0.x[i0], p.x[i1])
        rm.series["mass_cdf"] = _cdf_series(axis, s0, p.x, m)
        rm.series["origin_s"] = s0
    else:
        s.update(M.front(p.x, p.r))
    binned, prof = binned_scalars(p, bed, bin_width, origin)
    s.update(binned)
    rm.series.update(profile={"centres": prof["centres"], "h": prof["h"], "part": prof["part"]},
                     front=_frames_series(res))
    if sc is not None and res.frames:
        tr, rot, tt = [], [], []
        for t_, fp in res.frames:
            q, _ = results.read_frame(fp)
            mq = physics.mass(sc, q.r)
            e = M.kinetic_energy(mq, physics.inertia(sc, q.r, mq), q.vx, q.vy, q.omega)
            tt.append(t_)
            tr.append(e["translational"])
            rot.append(e["rotational"])
        rm.series["energy_frames"] = {"t": tt, "translational": tr, "rotational": rot}
    return rm


# ----------------------------------------------------------------------------------------------
# statistics and verdicts


def group_stats(values, tol: float = 0.0) -> dict:
    """One group's statistics of one metric: ``mean``, ``sd`` (sample standard deviation, ddof 1;
    None for one run), ``min``, ``max``, ``n`` over the values that are numbers, the ``values`` as
    given, and ``clusters`` (:func:`toolkit.stats.clusters` with gaps narrower than ``tol`` ignored).
    The one implementation of group statistics: the comparison and the sweep tables use it."""
    v = np.asarray([x for x in values if _number(x)], float)
    out = {"mean": None, "sd": None, "min": None, "max": None, "n": int(len(v)), "values": list(values)}
    if len(v):
        out.update(mean=float(v.mean()), sd=float(v.std(ddof=1)) if len(v) > 1 else None,
                   min=float(v.min()), max=float(v.max()))
    out["clusters"] = S.clusters(v, tol)
    return out


def _number(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and math.isfinite(x)


def resolve_tolerance(spec, mean_a, mean_b=None):
    """Absolute tolerance (the metric's unit) of a ("rel" | "abs", value) spec: relative ones are a
    fraction of |mean_a| (the reference group's mean of the metric or of its scale metric; mean_b's
    when the reference has none)."""
    if spec is None:
        return None
    kind, v = spec
    if kind == "abs":
        return float(v)
    scale = mean_a if mean_a is not None else mean_b
    return None if scale is None else float(v) * abs(scale)


def _mean_of(rms, key):
    vals, _ = _values(rms, key)
    return float(np.mean(list(vals.values()))) if vals else None


def _packing_keys(rms) -> dict:
    """{seed: what identifies the packing a run started from} of a group's runs."""
    from . import packing

    out = {}
    for rm in rms:
        try:
            key = packing.packing_key(rm.scene, int(rm.seed)) if rm.scene is not None else None
        except (TypeError, ValueError):
            key = None
        out.setdefault(rm.seed, []).append(key or f"{rm.scene_sha256}:{rm.seed}")
    return out


def paired_seeds(rms_a, rms_b) -> list | None:
    """The seeds both groups ran from the same settled packing, run by run (each seed once per group,
    the same seeds in both, the same packing cache key: the same scene apart from its run and release
    keys), sorted; None when the groups are not paired."""
    ka, kb = _packing_keys(rms_a), _packing_keys(rms_b)
    if set(ka) != set(kb) or any(len(v) != 1 for v in (*ka.values(), *kb.values())):
        return None
    if any(ka[s] != kb[s] for s in ka):
        return None
    return sorted(ka, key=str)


def _values(rms, key):
    """(values, dropped) of a metric over a group: a run's value counts when it is usable and, for a
    deposit metric, at rest."""
    deposit = metric_info(key).deposit
    vals, dropped = {}, []
    for rm in rms:
        if deposit and not rm.deposit_final:
            dropped.append(rm)
            continue
        v = rm.scalars.get(key)
        if _number(v):
            vals[rm.seed if rm.seed is not None else str(rm.path)] = float(v)
    return vals, dropped


def judge_pair(rms_a, rms_b, keys, tolerances=None, alpha: float = ALPHA) -> dict:
    """Verdicts of group b against the reference group a on each metric of ``keys``.

    Returns ``rows`` (one per judged metric, in the order of ``keys``), ``descriptive`` (the same
    numbers without a verdict), ``paired`` (whether the paired test was used), ``dropped`` (runs left
    out and why) and ``holm_m`` (how many p-values Holm's adjustment counted)."""
    tolerances = dict(tolerances or {})
    seeds = paired_seeds(rms_a, rms_b)
    rows, desc = [], []
    for key in keys:
        mi = metric_info(key)
        va, _ = _values(rms_a, key)
        vb, _ = _values(rms_b, key)
        paired = seeds is not None
        if paired:
            common = [s for s in seeds if s in va and s in vb]
            a = np.array([va[s] for s in common])
            b = np.array([vb[s] for s in common])
        else:
            a, b = np.array(list(va.values())), np.array(list(vb.values()))
        spec, scale = _spec(key, tolerances)
        ma = float(a.mean()) if len(a) else None
        mb = float(b.mean()) if len(b) else None
        if scale:
            tol = resolve_tolerance(spec, _mean_of(rms_a, scale), _mean_of(rms_b, scale))
        else:
            tol = resolve_tolerance(spec, ma, mb)
        ga, gb = group_stats(list(a), tol or 0.0), group_stats(list(b), tol or 0.0)
        row = {"metric": key, "unit": mi.unit, "what": mi.what, "role": mi.role, "test": None,
               "n_a": len(a), "n_b": len(b), "mean_a": ma, "mean_b": mb, "sd_a": ga["sd"], "sd_b": gb["sd"],
               "difference": (mb - ma) if ma is not None and mb is not None else None,
               "interval": None, "interval_tost": None, "tolerance": tol, "tolerance_spec": _tolerance_text(spec, scale),
               "p": None, "p_adjusted": None, "p_tost": None, "packings_needed": None, "flags": [], "note": ""}
        for label, g in (("reference group", ga), ("compared group", gb)):
            c = g["clusters"]
            if c.get("split"):
                row["flags"].append(f"clusters in the {label}: {c['note']}")
            elif not c.get("checked") and g["n"] > 0:
                row["flags"].append(f"{label}: {c['note']}")
        if len(a) >= 2 and len(b) >= 2:
            d = S.difference(a, b, paired=paired, alpha=alpha)
            row.update(test=d["test"], difference=float(d["estimate"]), se=float(d["se"]), df=float(d["df"]),
                       interval=[float(d["low"]), float(d["high"])], p=float(d["p"]))
            if tol is not None:
                e = S.tost(d["estimate"], d["se"], d["df"], tol, alpha)
                row.update(p_tost=float(e["p"]), interval_tost=[float(e["low"]), float(e["high"])])
            if paired:
                row["sd_difference"] = float(np.std(b - a, ddof=1))
        elif row["difference"] is not None:
            row["note"] = "a group has fewer than 2 runs: no scatter to judge against (run --seeds K, K >= 2)"
        else:
            row["note"] = "not measured in both groups"
        (rows if mi.role != "descriptive" else desc).append(row)
    pv = np.array([r["p"] if r["p"] is not None else np.nan for r in rows])
    adj = S.holm(pv) if len(pv) else pv
    m = int(np.isfinite(pv).sum())
    for r, pa in zip(rows, adj):
        if np.isfinite(pa):
            r["p_adjusted"] = float(pa)
        split = any(f.startswith("clusters") for f in r["flags"])
        if r["p"] is None:
            r["verdict"] = "inconclusive"
            continue
        if r["tolerance"] is None:
            r["verdict"] = "inconclusive"
            r["note"] = ("a relative tolerance of a zero mean: give an absolute one "
                         f"(--tolerance {r['metric']}=VALUE)")
            continue
        r["verdict"] = str(S.verdict(r["p_adjusted"], r["difference"], r["tolerance"],
                                     r["p_tost"] if r["p_tost"] is not None else 1.0, alpha, split))
        if split:
            r["note"] = "a group falls into separate clusters: its mean is no summary, so no verdict"
        elif r["verdict"] == "inconclusive":
            sd_d = r.get("sd_difference")
            r["packings_needed"] = S.packings_needed(
                r["difference"], r["tolerance"], r["sd_a"], r["sd_b"], alpha, max(m, 1), paired=seeds is not None,
                sd_d=sd_d, start=max(r["n_a"], r["n_b"]) + 1)
            r["note"] = (f"about {r['packings_needed']} packings per group would settle it" if r["packings_needed"]
                         else f"the difference sits at the tolerance: more than {S.MAX_PACKINGS} packings per group")
    dropped = []
    deposit_keys = [k for k in keys if metric_info(k).deposit]
    for label, rms in (("reference", rms_a), ("group", rms_b)):
        for rm in rms:
            if not rm.deposit_final and deposit_keys:
                dropped.append({"run": str(rm.path), "side": label, "engine": rm.engine, "seed": rm.seed,
                                "stop": rm.stop, "metrics": "deposit", "reason": rm.why})
    return {"rows": rows, "descriptive": desc, "paired": seeds is not None, "paired_seeds": seeds,
            "dropped": dropped, "holm_m": m, "alpha": alpha}


def metric_keys(groups) -> list:
    """The metrics of a comparison in report order: :data:`METRICS`, with the per-curve mass
    fractions after mass_behind_release."""
    extra = sorted({k for rms in groups.values() for rm in rms for k in rm.scalars if k.startswith(MASS_FRACTION)})
    out = []
    for m in METRICS:
        out.append(m.key)
        if m.key == "mass_behind_release":
            out += extra
    return out


# ----------------------------------------------------------------------------------------------
# the comparison


def _group_runs(run_dirs, across_scenes):
    """[(label or None, [Path])]: explicit groups from a mapping, else one list to group later."""
    if isinstance(run_dirs, dict):
        return [(str(k), find_runs(v if isinstance(v, (list, tuple)) else [v])) for k, v in run_dirs.items()]
    return [(None, find_runs(run_dirs))]


def compare(run_dirs, report_dir, across_scenes: bool = False, scenes=(), tolerances=None,
            alpha: float = ALPHA) -> Path:
    """Compare runs and write REPORT/report.md, REPORT/metrics.json and the PNG figures.

    ``run_dirs``: run folders or folders holding runs; or a mapping {group label: [folders]} to set
    the groups by hand (e.g. two sets of seeds of one engine). Without it runs are grouped by engine
    (and by scene when ``across_scenes``). Runs of different scenes (``scene_sha256``) are refused
    unless ``across_scenes``; then the report lists the scene keys that differ. ``scenes``: Scene
    objects to take the keys from for runs whose result.json does not hold them. ``tolerances``:
    {metric: ("rel" | "abs", value)} (:func:`parse_tolerance`) over the defaults of :data:`METRICS`.
    Returns the path of report.md."""
    tolerances = dict(tolerances or {})
    for k in tolerances:
        try:
            role = metric_info(k).role
        except KeyError:
            raise RunoutError(f"tolerance for {k}: no such metric") from None
        if role == "descriptive":
            raise RunoutError(f"tolerance for {k}: a descriptive metric is never judged")
    report_dir = Path(report_dir)
    explicit = _group_runs(run_dirs, across_scenes)
    all_paths = [p for _, ps in explicit for p in ps]
    if not all_paths:
        raise RunoutError("no runs to compare")
    loaded = [(label, results.read(p)) for label, ps in explicit for p in ps]

    # one scene, unless asked otherwise
    by_sha: dict[str, list] = {}
    for _, res in loaded:
        by_sha.setdefault(res.info.get("scene_sha256", "?"), []).append(res)
    if len(by_sha) > 1 and not across_scenes:
        parts = [f"scene {sha[:12]} ('{rs[0].info.get('scene', '?')}'): " + ", ".join(str(r.path) for r in rs)
                 for sha, rs in by_sha.items()]
        raise RunoutError("these runs are of different scenes (scene_sha256 differs), so they do not compare "
                          "like with like: " + "; ".join(parts) + ". Give --across-scenes for a parameter study.")

    # a common bin width and origin so the deposit profiles share bins
    bin_width, origin = common_bins([r.final for _, r in loaded if run_stop(r.info)[2]])
    runs = [(label, run_metrics(res, scenes, bin_width=bin_width, origin=origin)) for label, res in loaded]

    # scene keys that differ
    sha_order = list(by_sha)
    raws = {}
    for _, rm in runs:
        if rm.raw is not None:
            raws.setdefault(rm.scene_sha256, rm.raw)
    unknown = [sha for sha in sha_order if sha not in raws]
    key_diff = differing_keys([raws[s] for s in sha_order if s in raws]) if len(by_sha) > 1 else {}
    key_sha = [s for s in sha_order if s in raws]

    def scene_tag(sha):
        if sha not in raws or not key_diff:
            return f"scene {sha[:8]}"
        flat = flatten(raws[sha])
        return ", ".join(f"{k}={_short(flat.get(k))}" for k in key_diff)

    # groups
    groups: dict[str, list] = {}
    excluded = []
    multi_scene = len(by_sha) > 1
    engines_seen = sorted({rm.engine for _, rm in runs})
    for label, rm in runs:
        if label is None:
            label = rm.engine
            if multi_scene:
                tag = scene_tag(rm.scene_sha256)
                label = tag if len(engines_seen) == 1 else f"{rm.engine} [{tag}]"
        if not rm.usable:
            excluded.append({"run": str(rm.path), "group": label, "engine": rm.engine, "seed": rm.seed,
                             "status": rm.status, "stop": rm.stop, "reason": rm.why})
            continue
        groups.setdefault(label, []).append(rm)
    if not groups:
        raise RunoutError("no run ended ok with a known stop: " + "; ".join(
            f"{e['run']}: {e['reason']}" for e in excluded))

    _velocity_profiles(groups)
    keys = metric_keys(groups)
    unknown_tol = [k for k in tolerances if k not in keys]
    if unknown_tol:
        raise RunoutError(f"tolerance for {', '.join(unknown_tol)}: no such metric in these runs "
                          f"(metrics: {', '.join(keys)})")
    names = list(groups)
    ref = next((g for g in names if g == "ref" or g.startswith("ref ")), names[0])

    def stats_of(rms):
        out = {}
        for k in keys:
            vals, _ = _values(rms, k)
            spec, scale = _spec(k, tolerances)
            g = group_stats(list(vals.values()))
            tol = resolve_tolerance(spec, _mean_of(rms, scale) if scale else g["mean"])
            g["clusters"] = S.clusters(list(vals.values()), tol or 0.0)
            out[k] = g
        return out

    stats = {g: stats_of(rms) for g, rms in groups.items()}
    verdicts = []
    for g in names:
        if g == ref:
            continue
        v = judge_pair(groups[ref], groups[g], keys, tolerances, alpha)
        verdicts.append({"reference": ref, "group": g, **v})

    declared = {}
    for g, rms in groups.items():
        for rm in rms:
            info = results.read(rm.path).info
            for d in info.get("differences", []) or []:
                lst = declared.setdefault(rm.engine, [])
                if d not in lst:
                    lst.append(d)

    data = {
        "scene": sorted({rm.scene_name for _, rm in runs}),
        "scene_sha256": sha_order,
        "across_scenes": bool(across_scenes),
        "differing_keys": {k: dict(zip([s for s in key_sha], v)) for k, v in key_diff.items()},
        "scene_keys_unknown": unknown,
        "definitions": {
            "alpha": alpha,
            "interval": f"{100 * (1 - alpha):g} % confidence interval of mean(group) - mean(reference): Welch's t, "
                        "or the paired t where both groups ran the same packings",
            "interval_tost": f"{100 * (1 - 2 * alpha):g} % interval of the two one-sided tests",
            "equivalent": "p_tost < alpha: the interval_tost lies inside +-tolerance",
            "differ": "p_adjusted (Holm, across the pair's judged metrics) < alpha and |difference| > tolerance",
            "inconclusive": "neither (packings_needed per group would settle it at 80 % power), or a group "
                            "splits into clusters, or holds one run",
            "tolerance": "absolute, in the metric's unit; relative specs are a fraction of |the reference mean|",
            "clusters": f"n >= {S.CLUSTER_MIN_N}: a gap between sorted values wider than {S.CLUSTER_GAP:g} x the "
                        "spread (2 sd) within the two sides and wider than the tolerance",
            "rest_fraction": REST_FRACTION, "bin_width": bin_width, "bin_origin": origin},
        "units": {k: metric_info(k).unit for k in keys},
        "metrics": {k: {"unit": metric_info(k).unit, "what": metric_info(k).what, "role": metric_info(k).role,
                        "deposit": metric_info(k).deposit,
                        "tolerance": _tolerance_text(*_spec(k, tolerances))} for k in keys},
        "groups": {g: {"runs": [str(rm.path) for rm in rms], "engine": sorted({rm.engine for rm in rms}),
                       "seeds": [rm.seed for rm in rms], "stats": stats[g]} for g, rms in groups.items()},
        "runs": {str(rm.path): {"group": g, "engine": rm.engine, "seed": rm.seed, "status": rm.status,
                                "stop": rm.stop, "at_rest": rm.at_rest, "final": rm.deposit_final,
                                "note": rm.why, "scene_sha256": rm.scene_sha256, "metrics": rm.scalars,
                                "series": rm.series}
                 for g, rms in groups.items() for rm in rms},
        "reference": ref,
        "verdicts": verdicts,
        "excluded": excluded,
        "declared_differences": declared,
    }
    data = json.loads(json.dumps(fileio._plain(data)))
    report_dir.mkdir(parents=True, exist_ok=True)
    figures = _figures(report_dir, groups, ref)
    data["figures"] = figures
    fileio.write_json(report_dir / "metrics.json", data)
    md = _markdown(data, groups, figures)
    fileio.atomic_write_text(report_dir / "report.md", md)
    return report_dir / "report.md"


def _velocity_profiles(groups):
    """Velocity profiles at stations and times common to every run: stations 0.2 and 0.4 of the mean
    front travel ahead of the initial front, at two and three times the mean time of the kinetic-energy
    peak, when the flow has reached both (the frame nearest each time)."""
    rms = [rm for g in groups.values() for rm in g if rm.series.get("front", {}).get("t")]
    f0 = [rm.scalars.get("front_x_initial") for rm in rms]
    tr = [rm.scalars.get("front_travel") for rm in rms]
    tp = [rm.scalars.get("t_kinetic_peak") for rm in rms]
    if not rms or None in f0 or None in tr or None in tp:
        return
    stations = [float(np.mean(f0) + q * np.mean(tr)) for q in (0.2, 0.4)]
    times = [float(q * np.mean(tp)) for q in (2.0, 3.0)]
    for rm in rms:
        res = results.read(rm.path)
        ft = np.asarray([t for t, _ in res.frames])
        bed = 0.0
        if rm.scene is not None:
            from . import geometry as geometry_mod

            path = M.slope_path(geometry_mod.build(rm.scene))
            bed = 0.0 if path is None else path
        out = []
        for t in times:
            k = int(np.argmin(np.abs(ft - t)))
            p, _ = res.frame(k)
            for x in stations:
                vp = M.velocity_profile(p.x, p.y, p.r, p.vx, p.vy, x, bed=bed)
                out.append({"t_asked": t, "t": float(ft[k]), **vp})
        rm.series["velocity_profiles"] = out


def read_metrics(report_dir) -> dict:
    """metrics.json of a report folder (or the file itself), as written."""
    p = Path(report_dir)
    p = p / "metrics.json" if p.is_dir() else p
    return json.loads(p.read_text())


# ----------------------------------------------------------------------------------------------
# the report


def _short(v) -> str:
    text = json.dumps(v) if not isinstance(v, str) else v
    return text if len(text) <= 40 else text[:37] + "..."


def _fmt(v, unit="") -> str:
    if v is None:
        return "-"
    if isinstance(v, (int, np.integer)) and unit == "-":
        return str(int(v))
    return f"{v:.4g}"


def _cell(text) -> str:
    """Free text (a note, an engine's message) made safe inside a Markdown table cell."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _p(v) -> str:
    if v is None:
        return "-"
    return "< 0.001" if v < 0.001 else f"{v:.3f}"


def _interval(r) -> str:
    if r.get("interval") is None:
        return _fmt(r.get("difference"))
    lo, hi = r["interval"]
    return f"{_fmt(r['difference'])} [{_fmt(lo)}, {_fmt(hi)}]"


def _mean_sd(r, side) -> str:
    m, sd, n = r[f"mean_{side}"], r[f"sd_{side}"], r[f"n_{side}"]
    return f"{_fmt(m)} ± {_fmt(sd)} ({n})"


def headline_lines(data, roles=("headline",)) -> list[str]:
    """The verdicts of each pair in a few lines (from a comparison's metrics.json, :func:`read_metrics`):
    what is equivalent, what differs (by how much, with its interval), what is inconclusive and how
    many packings per group would settle it; and which runs were dropped. ``roles``: the metrics
    shown (headline only by default; add "verdict" for every judged one). ``runout run --engine all``
    and ``runout compare`` print these."""
    out = []
    if not data["verdicts"]:
        out.append(f"one group ({data['reference']}): nothing to compare against")
    for v in data["verdicts"]:
        rows = [r for r in v["rows"] if r["role"] in roles]
        by = {w: [r for r in rows if r["verdict"] == w] for w in S.VERDICTS}
        na = max((r["n_a"] for r in rows), default=0)
        nb = max((r["n_b"] for r in rows), default=0)
        head = f"{v['group']} vs {v['reference']} ({'paired t' if v['paired'] else 'Welch t'}, {nb} and {na} runs):"
        out.append(head)
        if by["equivalent"]:
            out.append("  equivalent: " + ", ".join(f"{r['metric']} (within {r['tolerance_spec']})" for r in by["equivalent"]))
        if by["differ"]:
            out.append("  differ: " + ", ".join(f"{r['metric']} by {_interval(r)} {r['unit']}" for r in by["differ"]))
        if by["inconclusive"]:
            parts = []
            for r in by["inconclusive"]:
                if any(f.startswith("clusters") for f in r["flags"]):
                    why = "clusters"
                elif r["packings_needed"]:
                    why = f"~{r['packings_needed']} packings per group would settle it"
                else:
                    why = r["note"] or "no scatter to judge"
                parts.append(f"{r['metric']} ({why})")
            out.append("  inconclusive: " + ", ".join(parts))
        if v["dropped"]:
            out.append("  dropped from the deposit metrics: " + ", ".join(
                f"{d['run']} ({d['stop']})" for d in v["dropped"]))
    for e in data["excluded"]:
        out.append(f"excluded {e['run']}: {e['reason']}")
    return out


def _verdict_table(L, v, rows):
    a, b = v["reference"], v["group"]
    L.append(f"| metric | unit | {a} mean ± sd (n) | {b} mean ± sd (n) | difference [95 % CI] | tolerance | "
             f"p (Holm) | p equiv. | verdict |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        verd = f"**{r['verdict']}**"
        extra = [r["note"]] if r["note"] else []
        extra += [f for f in r["flags"] if f.startswith("clusters")]
        if extra:
            verd += " - " + _cell("; ".join(extra))
        tol = "-" if r["tolerance"] is None else f"±{_fmt(r['tolerance'])} ({r['tolerance_spec']})"
        L.append(f"| {r['metric']} | {r['unit']} | {_mean_sd(r, 'a')} | {_mean_sd(r, 'b')} | {_interval(r)} | {tol} | "
                 f"{_p(r['p'])} ({_p(r['p_adjusted'])}) | {_p(r['p_tost'])} | {verd} |")
    L.append("")


def pair_markdown(v, roles=("headline",)) -> list[str]:
    """One pair's verdicts in Markdown (a verdict of :func:`judge_pair` with its ``reference`` and
    ``group``): the counts of each verdict, the runs dropped from the deposit metrics and the table of
    the metrics of ``roles``. The comparison's report and the sweep's tables both write them so."""
    L = []
    words = {w: [r["metric"] for r in v["rows"] if r["verdict"] == w] for w in S.VERDICTS}
    L.append(f"**{v['group']} vs {v['reference']}** ({'paired t: the same packings, seeds ' + ', '.join(map(str, v['paired_seeds'])) if v['paired'] else 'Welch t'}; "
             f"Holm over {v['holm_m']} p-values): "
             + "; ".join(f"{w} on {len(words[w])}" + (f" ({', '.join(words[w])})" if words[w] and w != 'equivalent' else "")
                         for w in S.VERDICTS) + ".")
    L.append("")
    if v["dropped"]:
        L.append("Dropped from the deposit metrics (deposit not final): " + "; ".join(
            f"`{x['run']}` ({x['side']}, seed {x['seed']}: {x['reason']})" for x in v["dropped"]))
        L.append("")
    _verdict_table(L, v, [r for r in v["rows"] if r["role"] in roles])
    return L


def _markdown(data, groups, figures) -> str:
    d = data["definitions"]
    L = [f"# Comparison: {', '.join(data['scene'])}", ""]
    L.append(f"Each verdict compares the *means* of two groups of runs (packings of the same statistics), by the "
             f"difference of the means and its {100 * (1 - d['alpha']):g} % confidence interval (Welch's t, or "
             f"the paired t where both groups ran the same packings). **equivalent**: the difference lies within "
             f"the metric's tolerance (two one-sided tests at {d['alpha']:g}: the "
             f"{100 * (1 - 2 * d['alpha']):g} % interval inside ±tolerance). **differ**: the difference is "
             f"significant (Holm-adjusted p < {d['alpha']:g} across the pair's judged metrics) and larger than "
             f"the tolerance. **inconclusive**: neither - the packings per group that would settle it are given "
             f"(80 % power, if the means and spreads stay as observed); also where a group splits into clusters "
             f"({d['clusters']}) or holds one run. Headline metrics come from the deposited mass; metrics a "
             f"single grain decides are descriptive, never judged.")
    L.append("")
    L.append("## Headline verdicts")
    L.append("")
    if not data["verdicts"]:
        L.append(f"Only one group ({data['reference']}): nothing to compare against; its statistics are below.")
        L.append("")
    for v in data["verdicts"]:
        L += pair_markdown(v)
    if data["verdicts"]:
        L.append("## Other judged metrics")
        L.append("")
        for v in data["verdicts"]:
            L.append(f"**{v['group']} vs {v['reference']}**")
            L.append("")
            _verdict_table(L, v, [r for r in v["rows"] if r["role"] != "headline"])
        L.append("## Descriptive metrics (never judged)")
        L.append("")
        L.append("Positions and fronts that one grain (or one bridge of grains) can decide; shown with the "
                 "difference of the means and its interval only.")
        L.append("")
        for v in data["verdicts"]:
            a, b = v["reference"], v["group"]
            L.append(f"**{b} vs {a}**")
            L.append("")
            L.append(f"| metric | unit | {a} mean ± sd (n) | {b} mean ± sd (n) | difference [95 % CI] | what |")
            L.append("|---|---|---|---|---|---|")
            for r in v["descriptive"]:
                L.append(f"| {r['metric']} | {r['unit']} | {_mean_sd(r, 'a')} | {_mean_sd(r, 'b')} | {_interval(r)} | "
                         f"{r['what']} |")
            L.append("")
    L.append("## Runs")
    L.append("")
    L.append("| group | engine | seed | stop | deposit | run |")
    L.append("|---|---|---|---|---|---|")
    for g, info in data["groups"].items():
        for run, seed in zip(info["runs"], info["seeds"]):
            r = data["runs"][run]
            dep = "final (at rest)" if r["final"] else f"**not final**: {_cell(r['note'])}"
            L.append(f"| {g} | {r['engine']} | {seed} | {r['stop']} | {dep} | `{run}` |")
    for e in data["excluded"]:
        L.append(f"| {e['group']} | {e['engine']} | {e['seed']} | {e['stop']} | excluded | `{e['run']}` |")
    L.append("")
    if data["excluded"]:
        L.append("### Excluded runs")
        L.append("")
        for e in data["excluded"]:
            L.append(f"- `{e['run']}` ({e['engine']}, seed {e['seed']}): stop **{e['stop']}** - {e['reason']}")
        L.append("")
    L.append("## Scenes")
    L.append("")
    if len(data["scene_sha256"]) == 1:
        L.append(f"All runs are of one scene (scene_sha256 `{data['scene_sha256'][0][:16]}`).")
    else:
        L.append(f"Runs of {len(data['scene_sha256'])} scenes (compared with --across-scenes). Scene keys that differ:")
        L.append("")
        L.append("| key | " + " | ".join(f"`{s[:8]}`" for s in data["scene_sha256"]) + " |")
        L.append("|---|" + "---|" * len(data["scene_sha256"]))
        for k, vals in data["differing_keys"].items():
            L.append(f"| `{k}` | " + " | ".join(_short(vals.get(s)) for s in data["scene_sha256"]) + " |")
        if data["scene_keys_unknown"]:
            L.append("")
            L.append("Scene keys unknown for " + ", ".join(f"`{s[:8]}`" for s in data["scene_keys_unknown"])
                     + " (result.json holds no scene_raw and no scene.toml lies beside the run).")
    L.append("")
    L.append("## Metrics of each group")
    L.append("")
    L.append("Mean ± sample standard deviation (runs); deposit metrics over the runs at rest only.")
    L.append("")
    names = list(data["groups"])
    L.append("| metric | unit | role | tolerance | " + " | ".join(names) + " | what |")
    L.append("|---|---|---|---|" + "---|" * len(names) + "---|")
    for k, mi in data["metrics"].items():
        cells = []
        for g in names:
            s = data["groups"][g]["stats"][k]
            cell = f"{_fmt(s['mean'])} ± {_fmt(s['sd'])} ({s['n']})"
            if s["clusters"].get("split"):
                cell += " **clusters**"
            cells.append(cell)
        L.append(f"| {k} | {mi['unit']} | {mi['role']} | {mi['tolerance']} | " + " | ".join(cells) + f" | {mi['what']} |")
    L.append("")
    L.append("## Differences the engines declared")
    L.append("")
    if data["declared_differences"]:
        for eng, lst in data["declared_differences"].items():
            for x in lst:
                L.append(f"- {eng}: {x}")
    else:
        L.append("None: every engine reproduced the scene exactly.")
    L.append("")
    L.append("## Figures")
    L.append("")
    for title, name in figures.items():
        L.append(f"### {title}")
        L.append("")
        L.append(f"![{title}]({name})")
        L.append("")
    return "\n".join(L)


# ----------------------------------------------------------------------------------------------
# figures


def _colors(names):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return {g: cmap(i % 10) for i, g in enumerate(names)}


def _figures(report_dir: Path, groups: dict, ref: str) -> dict:
    from .plot import _mpl

    plt = _mpl()
    names = list(groups)
    col = _colors(names)
    out = {}

    def save(fig, name, title):
        with fileio.atomic_open(report_dir / name, "wb") as fh:
            fig.savefig(fh, format="png")
        plt.close(fig)
        out[title] = name

    with_deposit = {g: [rm for rm in groups[g] if rm.final is not None and "profile" in rm.series] for g in names}

    # mass along the path
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    drawn = False
    for g in names:
        for i, rm in enumerate(with_deposit[g]):
            cdf = rm.series.get("mass_cdf")
            if not cdf:
                continue
            drawn = True
            ax.plot(cdf["s"], cdf["fraction"], color=col[g], lw=1.0, ls="-" if rm.deposit_final else ":",
                    label=g if i == 0 else None)
    if drawn:
        for q in M.QUANTILES[:3]:
            ax.axhline(q, color="0.6", lw=0.6, ls="--")
        ax.axvline(0.0, color="0.3", lw=0.8)
        ax.set_xlabel("distance along the path from the release, s - s0 (m)")
        ax.set_ylabel("fraction of the deposited mass behind")
        ax.set_title("mass along the path (dashed: 50, 90, 95 %: the fronts front_q50..q95; dotted runs: not at rest)",
                     fontsize=8)
        ax.legend(fontsize=8)
        fig.tight_layout()
        save(fig, "mass_along_path.png", "Deposited mass along the path")
    else:
        plt.close(fig)

    # deposit profiles
    fig, ax = plt.subplots(figsize=(9, 3.6), dpi=110)
    for g in names:
        for i, rm in enumerate(with_deposit[g]):
            pr = rm.series["profile"]
            ax.step(pr["centres"], pr["h"], where="mid", color=col[g], lw=1.0, alpha=0.8,
                    label=g if i == 0 else None)
        hs = [rm.scalars.get("x_head_start") for rm in with_deposit[g]]
        ts = [rm.scalars.get("x_tail_end") for rm in with_deposit[g]]
        for xs, ls in ((ts, ":"), (hs, "--")):
            xs = [x for x in xs if x is not None]
            if xs:
                ax.axvline(float(np.mean(xs)), color=col[g], ls=ls, lw=0.8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("deposit depth h (m)")
    ax.set_title("deposit profiles (dotted: tail end, dashed: head start)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, "deposit_profiles.png", "Deposit profiles")

    # front position in time
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    for g in names:
        for i, rm in enumerate(with_deposit[g]):
            fr = rm.series["front"]
            if fr["t"]:
                ax.plot(fr["t"], fr["front_x_p99"], color=col[g], lw=1.0, label=g if i == 0 else None)
                ax.plot(fr["t"], fr["front_x_deposit"], color=col[g], lw=0.8, ls="--")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("front x (m)")
    ax.set_title("front position (solid: 99th percentile, dashed: continuous deposit)")
    if any(rm.series["front"]["t"] for g in names for rm in with_deposit[g]):
        ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, "front_position.png", "Front position against time")

    # kinetic energy in time
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    peak = 0.0

    def positive(t, e):
        t, e = np.asarray(t, float), np.asarray(e, float)
        keep = e > 0
        return t[keep], e[keep]

    for g in names:
        for i, rm in enumerate(groups[g]):
            en = rm.series["energy"]
            t, ke = positive(en["t"], en["kinetic"])
            if len(ke):
                peak = max(peak, float(ke.max()))
                ax.semilogy(t, ke, color=col[g], lw=1.0, label=g if i == 0 else None)
            ef = rm.series.get("energy_frames")
            if ef:
                t, rot = positive(ef["t"], ef["rotational"])
                if len(rot):
                    ax.semilogy(t, rot, color=col[g], lw=0.8, ls=":", marker=".", ms=3,
                                label=f"{g} rotational (frames)" if i == 0 else None)
    if peak > 0:
        ax.set_ylim(peak * 1e-6, peak * 3)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("kinetic energy (J)")
    ax.set_title("kinetic energy (translation + rotation; dotted: rotation alone)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, "kinetic_energy.png", "Kinetic energy against time")

    # velocity profiles
    vps = [(g, rm) for g in names for rm in groups[g] if rm.series.get("velocity_profiles")]
    if vps:
        keys = [(v["t"], v["station"]) for v in vps[0][1].series["velocity_profiles"]]
        fig, axes = plt.subplots(1, len(keys), figsize=(3.0 * len(keys), 3.4), dpi=110, sharey=True, squeeze=False)
        for j, (ax, (t, x)) in enumerate(zip(axes[0], keys)):
            seen = set()
            for g, rm in vps:
                v = rm.series["velocity_profiles"][j]
                if len(v["z"]):
                    ax.plot(v["vx"], v["z"], ".-", color=col[g], lw=0.8, ms=3, label=g if g not in seen else None)
                    seen.add(g)
            ax.set_title(f"x = {x:.3g} m, t = {t:.3g} s (frame)", fontsize=8)
            ax.set_xlabel("vx (m/s)")
        axes[0, 0].set_ylabel("height above the bed (m)")
        by_label = {}
        for ax in axes[0]:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                by_label.setdefault(lab, h)
        if by_label:
            axes[0, 0].legend(list(by_label.values()), list(by_label), fontsize=7)
        fig.tight_layout()
        save(fig, "velocity_profiles.png", "Velocity profiles")

    # final positions, one panel per group (its first run)
    from . import geometry as geometry_mod
    from .plot import draw_scene

    firsts = [(g, with_deposit[g][0]) for g in names if with_deposit[g]]
    if not firsts:
        return out
    xs = np.concatenate([rm.final.x for _, rm in firsts])
    ys = np.concatenate([rm.final.y for _, rm in firsts])
    rs = np.concatenate([rm.final.r for _, rm in firsts])
    xmin, xmax = float((xs - rs).min()), float((xs + rs).max())
    ymin, ymax = float((ys - rs).min()), float((ys + rs).max())
    padx, pady = 0.05 * (xmax - xmin), 0.15 * (ymax - ymin) + 1e-9
    aspect = (ymax - ymin + 2 * pady) / (xmax - xmin + 2 * padx)
    h_panel = float(np.clip(10 * aspect, 1.2, 6.0)) + 0.6
    fig, axes = plt.subplots(len(firsts), 1, figsize=(10, h_panel * len(firsts)), dpi=110, squeeze=False)
    rmin, rmax = float(rs.min()), float(rs.max())
    last = None
    for ax, (g, rm) in zip(axes[:, 0], firsts):
        if rm.scene is not None:
            geo = geometry_mod.build(rm.scene)
            rel = (rm.scene.release.wall,) if rm.scene.release.kind == "gate" else ()
            last = draw_scene(ax, geo, rm.final, released=rel)
        else:
            from matplotlib.collections import EllipseCollection

            d = 2 * rm.final.r
            last = EllipseCollection(d, d, np.zeros_like(d), units="xy",
                                     offsets=np.stack([rm.final.x, rm.final.y], axis=1),
                                     offset_transform=ax.transData, cmap="viridis", linewidths=0)
            last.set_array(rm.final.r)
            ax.add_collection(last)
        if last is not None:
            last.set_clim(rmin, rmax if rmax > rmin else rmin * 1.0001)
        ax.set_xlim(xmin - padx, xmax + padx)
        ax.set_ylim(ymin - pady, ymax + pady)
        ax.set_aspect("equal")
        ax.set_title(f"{g}: seed {rm.seed}, final positions", fontsize=9)
        ax.set_ylabel("y (m)")
    axes[-1, 0].set_xlabel("x (m)")
    if last is not None:
        fig.colorbar(last, ax=list(axes[:, 0]), label="radius (m)", shrink=0.8)
    save(fig, "final_positions.png", "Final positions coloured by radius")
    return out
