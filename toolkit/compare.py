"""Compare runs of one scene across engines (and seeds): verdicts that say what the runs support.

DEM is chaotic: two runs that differ only in round-off diverge grain by grain, so each run is one
draw from the scatter over packings of the same statistics (``runout run SCENE --seeds K``), and a
comparison is a statement about means. For every metric and every group against the reference group
the report gives the difference of the means with its 95 % confidence interval (Welch's t, or the
paired t where both groups ran the same packings) and one of three verdicts (:mod:`toolkit.analysis.verdicts`
on :mod:`toolkit.stats`; the report's text and figures are :mod:`toolkit.report`):

* **equivalent**: the difference is within the metric's tolerance (:data:`~toolkit.analysis.verdicts.METRICS`, or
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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import metrics as M
from . import stats as S
from .provenance import METRICS_FORMAT, engine_label, here, run_model
from . import fileio, results
from .analysis.verdicts import (ALPHA, HEADLINE_FAMILY, check_headline, group_mean, group_stats, judge_looks, judge_pair,
                                metric_info, metric_keys, metric_values, resolve_tolerance, tolerance_spec,
                                tolerance_text)
from .errors import RunoutError
from .report.figures import comparison_figures
from .report.markdown import comparison_markdown, short_value

REST_FRACTION = 0.01
STOPS = ("at_rest", "duration", "all_lost", "unstable", "failed", "interrupted")
# what a report folder holds (toolkit.runfolder): the report, its data and toolkit.report.figures' figures
REPORT_FILES = ("report.md", "metrics.json", "mass_along_path.png", "deposit_profiles.png", "front_position.png",
                "kinetic_energy.png", "velocity_profiles.png", "final_positions.png")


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

        from . import fileio

        try:
            return tomllib.loads(fileio.read_regular(toml, fileio.LIMITS["scene"]).decode("utf-8"))
        except (OSError, ValueError, RecursionError) as exc:   # TOMLDecodeError, UnicodeDecodeError are ValueErrors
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
    engine_version: str = ""
    engine_model: str | None = None   # of an engine with several (YADE's exact | native)
    provenance: dict = field(default_factory=dict)   # result.json's: runout version, command, machine

    @property
    def engine_label(self) -> str:
        """The engine with its model: runs of two YADE models are two groups, never one."""
        return engine_label(self.engine, self.engine_model)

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
                    usable=usable, why=why, engine_version=str(info.get("engine_version") or ""),
                    engine_model=run_model(info), provenance=dict(info.get("provenance") or {}))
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
# the comparison


def _group_runs(run_dirs, across_scenes):
    """[(label or None, [Path])]: explicit groups from a mapping, else one list to group later."""
    if isinstance(run_dirs, dict):
        return [(str(k), find_runs(v if isinstance(v, (list, tuple)) else [v])) for k, v in run_dirs.items()]
    return [(None, find_runs(run_dirs))]


def compare(run_dirs, report_dir, across_scenes: bool = False, scenes=(), tolerances=None,
            alpha: float = ALPHA, headline=None, design=None) -> Path:
    """Compare runs and write REPORT/report.md, REPORT/metrics.json and the PNG figures.

    ``run_dirs``: run folders or folders holding runs; or a mapping {group label: [folders]} to set
    the groups by hand (e.g. two sets of seeds of one engine). Without it runs are grouped by engine
    (and by scene when ``across_scenes``). Runs of different scenes (``scene_sha256``) are refused
    unless ``across_scenes``; then the report lists the scene keys that differ. ``scenes``: Scene
    objects to take the keys from for runs whose result.json does not hold them. ``tolerances``:
    {metric: ("rel" | "abs", value)} (:func:`parse_tolerance`) over the defaults of :data:`METRICS`.
    ``headline``: the metrics of the headline family, judged under their own Holm adjustment
    (default :data:`toolkit.analysis.verdicts.HEADLINE_FAMILY`). ``design``: judge the runs as a
    group-sequential study (:class:`toolkit.analysis.sequential.Design`: the packings in rounds, each look
    at the alpha it spends; :func:`toolkit.analysis.verdicts.judge_looks`) instead of once at ``alpha``.
    Returns the path of report.md."""
    tolerances = dict(tolerances or {})
    if headline is not None:
        headline = check_headline(headline)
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
        return ", ".join(f"{k}={short_value(flat.get(k))}" for k in key_diff)

    # groups
    groups: dict[str, list] = {}
    excluded = []
    multi_scene = len(by_sha) > 1
    engines_seen = sorted({rm.engine_label for _, rm in runs})
    for label, rm in runs:
        if label is None:
            label = rm.engine_label
            if multi_scene:
                tag = scene_tag(rm.scene_sha256)
                label = tag if len(engines_seen) == 1 else f"{rm.engine_label} [{tag}]"
        if not rm.usable:
            excluded.append({"run": str(rm.path), "group": label, "engine": rm.engine_label, "seed": rm.seed,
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
            vals, _ = metric_values(rms, k)
            spec, scale = tolerance_spec(k, tolerances)
            g = group_stats(list(vals.values()))
            tol = resolve_tolerance(spec, group_mean(rms, scale) if scale else g["mean"])
            g["clusters"] = S.clusters(list(vals.values()), tol or 0.0)
            out[k] = g
        return out

    stats = {g: stats_of(rms) for g, rms in groups.items()}
    verdicts = []
    for g in names:
        if g == ref:
            continue
        if design is not None:
            v = judge_looks(groups[ref], groups[g], keys, design, tolerances, headline=headline)
        else:
            v = judge_pair(groups[ref], groups[g], keys, tolerances, alpha, headline=headline)
        verdicts.append({"reference": ref, "group": g, **v})

    declared = {}
    for g, rms in groups.items():
        for rm in rms:
            info = results.read(rm.path).info
            for d in info.get("differences", []) or []:
                lst = declared.setdefault(rm.engine_label, [])
                if d not in lst:
                    lst.append(d)

    data = {
        "format": METRICS_FORMAT,
        "provenance": here(),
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
            "families": "Holm's adjustment runs within each family: the headline family (headline_family) and the "
                        "secondary one (every other judged metric); descriptive metrics are never judged",
            "headline_family": list(headline) if headline is not None else list(HEADLINE_FAMILY),
            "sequential": design.as_dict() if design is not None else None,
            "rest_fraction": REST_FRACTION, "bin_width": bin_width, "bin_origin": origin},
        "units": {k: metric_info(k).unit for k in keys},
        "metrics": {k: {"unit": metric_info(k).unit, "what": metric_info(k).what, "role": metric_info(k).role,
                        "deposit": metric_info(k).deposit,
                        "tolerance": tolerance_text(*tolerance_spec(k, tolerances))} for k in keys},
        "groups": {g: {"runs": [str(rm.path) for rm in rms], "engine": sorted({rm.engine_label for rm in rms}),
                       "engine_version": sorted({rm.engine_version for rm in rms}),
                       "runout_version": sorted({str(rm.provenance.get("runout_version", "?")) for rm in rms}),
                       "scene_sha256": sorted({rm.scene_sha256 for rm in rms}),
                       "seeds": [rm.seed for rm in rms], "stats": stats[g]} for g, rms in groups.items()},
        "runs": {str(rm.path): {"group": g, "engine": rm.engine, "engine_model": rm.engine_model,
                                "engine_version": rm.engine_version, "provenance": rm.provenance,
                                "seed": rm.seed, "status": rm.status,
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
    figures = comparison_figures(report_dir, groups, ref)
    data["figures"] = figures
    fileio.write_json(report_dir / "metrics.json", data)
    md = comparison_markdown(data, groups, figures)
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


def _metrics_shape():
    """What of metrics.json the report's lines and the rounds read (toolkit.schema): checked first."""
    from .schema import BOOL, INT, NUMBER, TEXT, Map, OneOf, Opt

    row = {"metric": TEXT, "unit": TEXT, "verdict": OneOf(*S.VERDICTS), "n_a": INT, "n_b": INT,
           "tolerance_spec": TEXT, "flags": [TEXT], "packings_needed": Opt(INT), "packings_at_least?": Opt(INT),
           "note": Opt(TEXT), "family?": Opt(TEXT), "role?": Opt(TEXT), "difference": Opt(NUMBER),
           "interval": Opt([NUMBER]), "reached_at?": Opt(INT), "mean_a": Opt(NUMBER), "mean_b": Opt(NUMBER),
           "sd_a": Opt(NUMBER), "sd_b": Opt(NUMBER), "p": Opt(NUMBER), "p_adjusted": Opt(NUMBER),
           "p_tost": Opt(NUMBER)}
    design = Opt({"looks": [INT], "judged_looks?": Opt([INT]), "max?": INT, "beyond?": Opt(INT)})
    verdict = {"reference": TEXT, "group": TEXT, "paired": BOOL, "holm_m": INT, "holm?": Map(INT), "rows": [row],
               "dropped": [{"run": TEXT, "stop": Opt(TEXT)}], "design?": design}
    return {"format?": TEXT, "reference": TEXT, "verdicts": [verdict], "excluded": [{"run": TEXT, "reason": TEXT}],
            "groups": Map({"runs": [TEXT], "engine": [TEXT], "engine_version?": [TEXT],
                           "runout_version?": [TEXT], "scene_sha256?": [TEXT]}),
            "runs": Map({"group": TEXT, "engine": TEXT, "seed?": Opt(INT), "status?": Opt(TEXT)})}


def read_metrics(report_dir) -> dict:
    """metrics.json of a report folder (or the file itself), read as a stranger's file: a regular file
    of a bounded size whose fields have the shape runout writes (toolkit.schema); else a RunoutError that
    names the file and the field."""
    from .errors import shown
    from .schema import problem

    p = Path(report_dir)
    p = p / "metrics.json" if p.is_dir() else p
    try:
        data = json.loads(fileio.read_regular(p, fileio.LIMITS["json"]))
    except (OSError, ValueError, RecursionError) as exc:     # JSONDecodeError is a ValueError
        raise RunoutError(f"{shown(p)}: not a readable comparison ({exc})") from None
    why = problem(data, _metrics_shape())
    if why:
        raise RunoutError(f"{shown(p)}: not a comparison runout wrote: {why}")
    return data
