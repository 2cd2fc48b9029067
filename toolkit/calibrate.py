"""Calibration: the scene parameters that reproduce observed metrics, from noisy DEM runs.

``runout calibrate SCENE --target METRIC=VALUE[±SIGMA] --vary KEY=LO:HI --seeds K -o DIR``

**The objective is noisy.** A DEM run is chaotic: the same parameters on another packing give another
runout (a few per cent to tens of per cent on a hundred grains), and even on one packing a small change
of a parameter moves the grains onto another path. Two things keep that noise out of the answer:

* *Common random numbers.* Every candidate runs on the same K packings: the base scene's packings are
  settled once, written to ``DIR/scenes/inputs/``, and every candidate starts from them (when a
  varied key changes the packing itself -- ``packing.*``, ``grain_scale``, walls -- or the engine is
  not the reference, the candidates share the packing *seeds* instead, and the result says so). The
  packing-to-packing scatter then moves every candidate alike, and the differences between candidates are the parameters' effect.
* *A fitted response surface, not a sign test.* Bisection or bracketing decides from the sign of
  (metric - target) at single points, and near the root noise flips that sign at random, so the
  bracket closes on the wrong side (with no warning). Here every evaluation enters a least-squares
  fit of a local linear surface m(x) ~ c + g (x - x*) through the evaluations nearest the current
  estimate, and the next estimate is the Gauss-Newton step of sum((m_i - target_i)/s_i)^2. Each
  round evaluates the new estimate and a stencil either side of it (about twice the current
  uncertainty wide, so the slope rises above the noise), in parallel. It stops when the step is
  under a quarter of the uncertainty, or at the evaluation budget. The first round brackets: a
  design over the whole range, and in one dimension the crossing of the target by the piecewise
  linear interpolation of the design's means (a monotone response crosses once).

**The uncertainty** of the values comes from the seed spread, propagated through the local slope:
with all candidates on the same K packings, the mean over those packings is off the mean over all
packings by about sd/sqrt(K) (sd: the packing-to-packing spread of the metric near the solution,
pooled over the evaluations there), the same for every candidate, so the calibrated value is off by
that over the slope. Added in quadrature: the fit's own prediction error at the solution and the
target's sigma. For several keys and targets, cov(x) = (J^T W J)^-1, J the fitted slopes and W the
inverse variances above (a key the targets do not fix has no finite uncertainty: reported as None).

**Resume.** Each run lives in ``DIR/runs/<key=value,...>/seed-S/`` (with the sweep's
``sweep-run.json``, its identity); the method is deterministic given its evaluations, so the same
command after an interruption replays the finished rounds from the kept runs and goes on where it
stopped. ``DIR/calibration.json`` is rewritten after every round.

Metrics: the names of the comparison (:data:`toolkit.analysis.verdicts.METRICS`, e.g. ``front_q95``,
``com_travel``, ``h_over_l``) and, for a gate collapse, the validation's ``collapse_runout``,
``collapse_height``, ``collapse_aspect`` (:data:`toolkit.validate.COLLAPSE_METRICS`).
"""
from __future__ import annotations

import difflib
import math
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

from . import fileio, studyfolder
from . import scene as scene_mod
from .analysis.response import BUDGET, Target, Vary, calibrate_core, initial_design
from .errors import RunoutError, SceneError


class CalibrationError(RunoutError):
    """A calibration that cannot start: a bad --target or --vary, an unknown metric."""


# ----------------------------------------------------------------------------------------------
# parsing


_PM = ("±", "+/-", "+-")


def _float(text: str, what: str, spec: str, option: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise CalibrationError(f"{option} {spec}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise CalibrationError(f"{option} {spec}: {what} {text!r} must be finite")
    if abs(v) > MAX_MAGNITUDE:   # the scene's own bound: sums and squares of it stay finite
        raise CalibrationError(f"{option} {spec}: {what} {text!r} must be at most {MAX_MAGNITUDE:g} in magnitude")
    return v


MAX_MAGNITUDE = 1e30


def known_metrics() -> dict:
    """{name: (unit, what)} of every metric a target can name."""
    from . import validate
    from .analysis import verdicts

    out = {m.key: (m.unit, m.what) for m in verdicts.METRICS}
    out.update({k: (u, w) for k, (_, u, w) in validate.COLLAPSE_METRICS.items()})
    return out


def parse_target(spec: str) -> Target:
    """``METRIC=VALUE``, ``METRIC=VALUE±SIGMA`` (also ``+/-``, ``+-``); SIGMA may be ``5%`` of VALUE."""
    name, sep, rhs = spec.partition("=")
    name, rhs = name.strip(), rhs.strip()
    if not sep or not name or not rhs:
        raise CalibrationError(f"--target {spec}: expected METRIC=VALUE or METRIC=VALUE±SIGMA "
                               "(e.g. front_q95=0.15±0.01)")
    known = known_metrics()
    if name not in known and not name.startswith("mass_fraction:"):
        close = difflib.get_close_matches(name, list(known), n=3)
        raise CalibrationError(f"--target {spec}: unknown metric '{name}'"
                               + (f" (did you mean {', '.join(close)}?)" if close else "")
                               + f"; known: {', '.join(sorted(known))}")
    value_text, sigma_text = rhs, None
    for pm in _PM:
        if pm in rhs:
            value_text, _, sigma_text = rhs.partition(pm)
            break
    value = _float(value_text.strip(), "value", spec, "--target")
    sigma = 0.0
    if sigma_text is not None:
        s = sigma_text.strip()
        if s.endswith("%"):
            sigma = abs(value) * _float(s[:-1].strip(), "sigma", spec, "--target") / 100.0
        else:
            sigma = _float(s, "sigma", spec, "--target")
        if sigma < 0:
            raise CalibrationError(f"--target {spec}: sigma must be >= 0")
    return Target(name, value, sigma, spec)


def parse_vary(spec: str) -> Vary:
    """``KEY=LO:HI`` with LO < HI (a dotted scene key, or a special key of the sweep)."""
    key, sep, rhs = spec.partition("=")
    key = key.strip()
    if not sep or not key or rhs.count(":") != 1:
        raise CalibrationError(f"--vary {spec}: expected KEY=LO:HI (e.g. material.rolling_friction=0.02:0.3)")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*(\.[A-Za-z_][A-Za-z0-9_-]*)*", key):
        raise CalibrationError(f"--vary {spec}: '{key}' is not a dotted scene key (e.g. material.friction)")
    if key in ("template", "scene", "damping"):
        raise CalibrationError(f"--vary {spec}: '{key}' is not a number to calibrate")
    lo_t, hi_t = rhs.split(":")
    lo, hi = _float(lo_t.strip(), "LO", spec, "--vary"), _float(hi_t.strip(), "HI", spec, "--vary")
    if not lo < hi:
        raise CalibrationError(f"--vary {spec}: LO must be below HI")
    return Vary(key, lo, hi, spec)


# ----------------------------------------------------------------------------------------------
# the DEM evaluator


PACKING_KEYS = ("packing.", "wall", "slope", "domain", "grain_scale", "scene.shape", "scene.thickness")


def _changes_packing(key: str) -> bool:
    return any(key == p.rstrip(".") or key.startswith(p) for p in PACKING_KEYS)


def _point_changes(base, key, value):
    from . import sweep

    try:
        return sweep.special_changes(base, key, value)
    except sweep.SweepError as exc:
        raise CalibrationError(str(exc)) from None


class DemEvaluator:
    """Runs candidates on the K packings (one process each, the sweep's pool) and reads the target
    metrics back."""

    def __init__(self, base, out: Path, keys, targets, seeds, jobs, engine="ref", options=None, force=False,
                 stream=None):
        from . import packing, particles

        self.base, self.out, self.keys, self.targets = base, out, keys, targets
        self.seeds, self.jobs, self.engine = list(seeds), jobs, engine
        self.options, self.force = dict(options or {}), force
        self.stream = sys.stdout if stream is None else stream
        # frozen packings need the run folder to hold its packing file under the scene's name for it:
        # the reference engine copies it into inputs/; the external engines' folders do not, so they
        # share the packing seeds instead (each candidate settles its own packing from the same seed)
        self.frozen = (not any(_changes_packing(v.key) for v in keys) and packing.needs_settling(base)
                       and engine == "ref")
        self.explicit = base.packing.file is not None
        self.crn = "packings" if (self.frozen or self.explicit) else "seeds"
        self.files = {}
        (out / "scenes").mkdir(parents=True, exist_ok=True)
        if self.explicit and len(self.seeds) > 1:
            raise CalibrationError(f"{base.label}: the packing is explicit (packing.file): there is one packing, "
                                   "so --seeds must be 1")
        # the packings go to DIR/scenes/inputs/ and the candidates name them "inputs/<file>": the
        # reference engine copies a scene's packing file into its run's inputs/, so the scene a run
        # folder holds (result.json's scene_raw, read with the run folder as its place) finds it there
        if self.explicit:
            rel = f"inputs/{Path(base.packing.file).name}"
            dest = out / "scenes" / rel
            text = Path(base.packing.file).read_text()
            if not dest.is_file() or dest.read_text() != text:
                fileio.atomic_write_text(dest, text)
            self.files = {s: rel for s in self.seeds}
        elif self.frozen:
            self._settle()
            for s in self.seeds:
                p = packing.initial(base, s, progress=False)
                rel = f"inputs/packing-seed-{s}.csv"
                dest = out / "scenes" / rel
                text = particles.csv_text(p)
                if not dest.is_file() or dest.read_text() != text:
                    fileio.atomic_write_text(dest, text)
                self.files[s] = rel

    def _settle(self):
        """Settle the base scene's K packings in parallel (kept in its packing cache)."""
        from . import packing, workers

        todo = [s for s in self.seeds if packing.cached(self.base, s, look_only=True) is None]
        if not todo:
            return
        print(f"settling {len(todo)} packings of {self.base.label}", file=self.stream, flush=True)
        if self.jobs == 1:
            for s in todo:
                packing.initial(self.base, s, progress=False)
            return
        with workers.pool(min(self.jobs, len(todo))) as pool:
            for f in [pool.submit(_settle_one, self.base.raw, str(self.base.path), s) for s in todo]:
                f.result()

    def scene(self, x: dict, seed: int):
        from . import validate

        sc = self.base
        try:
            for key, value in x.items():
                sc = sc.with_changes(_point_changes(sc, key, value))
        except SceneError as exc:
            raise CalibrationError(f"candidate {_label(x)}: {exc}") from None
        if seed in self.files:
            raw = dict(sc.raw)
            raw["packing"] = {"file": self.files[seed], "settle": False}
            path = self.out / "scenes" / f"{_label(x)},seed-{seed}.toml"
            validate.write_scene(raw, path, header="# a calibration candidate (runout calibrate)")
            return scene_mod.load(path)
        path = self.out / "scenes" / f"{_label(x)}.toml"
        validate.write_scene(sc.raw, path, header="# a calibration candidate (runout calibrate)")
        return scene_mod.load(path)

    def __call__(self, evals):
        from . import sweep

        tasks, where = [], []
        for e in evals:
            for j, s in enumerate(self.seeds):
                sc = self.scene(e.x, s)
                t = sweep.Task(label=_label(e.x), seed=s, run_dir=str(self.out / "runs" / _label(e.x) / f"seed-{s}"),
                               raw=sc.raw, path=str(sc.path), engine=self.engine, options=self.options,
                               force=self.force)
                tasks.append(t)
                where.append((e, j))
        print(f"calibrate: {len(evals)} candidates x {len(self.seeds)} packings: "
              + "; ".join(_label(e.x) for e in evals), file=self.stream, flush=True)
        rows = sweep.execute_tasks(tasks, self.jobs, self.stream)
        for e in evals:
            e.values = {t.metric: [None] * len(self.seeds) for t in self.targets}
            e.runs = [None] * len(self.seeds)
        for (e, j), t, row in zip(where, tasks, rows):
            e.runs[j] = {"run_dir": t.run_dir, "seed": t.seed, "status": row.get("status"), "stop": row.get("stop")}
            for tg in self.targets:
                e.values[tg.metric][j] = metric_value(row, t.run_dir, tg.metric)
        for e in evals:
            missing = sum(v is None for vs in e.values.values() for v in vs)
            if missing:
                e.note = f"{missing} packing-metric values did not count (run not ok, or not at rest for a deposit metric)"


def _settle_one(raw, path, seed):
    from . import packing

    packing.initial(scene_mod.from_dict(raw, path), seed, progress=False)
    return seed


def metric_value(row, run_dir, metric: str):
    """A run's value of a target metric, or None where it does not count: the run did not end ok, or
    (a metric of the final deposit) it did not come to rest."""
    from . import validate
    from .analysis import verdicts

    if row.get("status") != "ok" or not row.get("usable", False):
        return None
    if metric in validate.COLLAPSE_METRICS:
        if not row.get("at_rest"):
            return None
        m = validate.measure(run_dir, row.get("scalars"))
        v = m.get(validate.COLLAPSE_METRICS[metric][0])
        return float(v) if v is not None else None
    try:
        deposit = verdicts.metric_info(metric).deposit
    except (KeyError, AttributeError):
        deposit = True
    if deposit and not row.get("at_rest"):
        return None
    v = (row.get("scalars") or {}).get(metric)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _label(x: dict) -> str:
    return fileio.folder_name(",".join(f"{k}={v:.8g}" for k, v in x.items()))


# ----------------------------------------------------------------------------------------------
# the command


def calibrate(scene_path, targets, keys, out_dir, seeds: int = 3, first_seed=None, jobs=None, budget: int = BUDGET,
              fixed=None, engine: str = "ref", options=None, force: bool = False, stream=None) -> dict:
    """Calibrate ``keys`` ([Vary]) of the scene at ``scene_path`` to ``targets`` ([Target]) on ``seeds``
    packings; writes OUT/calibration.json (after every round) and OUT/calibration.png; returns the
    JSON's dict."""
    from . import sweep

    stream = sys.stdout if stream is None else stream
    out = Path(out_dir)
    studyfolder.claim_study_folder(out, "calibration", ("scenes", "runs", "calibration.json", "calibration.png"),
                                 also_ours=lambda p: studyfolder.json_says(p / "calibration.json", "method",
                                                                        "local linear response surface"))
    t0 = time.perf_counter()
    if not targets:
        raise CalibrationError("nothing to calibrate to: give --target METRIC=VALUE[±SIGMA]")
    if not keys:
        raise CalibrationError("nothing to vary: give --vary KEY=LO:HI")
    if len({v.key for v in keys}) != len(keys):
        raise CalibrationError("--vary: a key is given twice")
    if len({t.metric for t in targets}) != len(targets):
        raise CalibrationError("--target: a metric is given twice")
    if budget < len(initial_design(len(keys))) + 1:
        raise CalibrationError(f"--budget {budget}: at least {len(initial_design(len(keys))) + 1} evaluations "
                               f"for {len(keys)} varied key(s)")
    base = sweep.load_base(scene_path, out)
    if fixed:
        try:
            base = base.with_changes(fixed)
        except SceneError as exc:
            raise CalibrationError(f"--set: {exc}") from None
    for v in keys:                        # both ends must be valid scenes before anything runs
        for x in (v.lo, v.hi):
            try:
                base.with_changes(_point_changes(base, v.key, x))
            except SceneError as exc:
                raise CalibrationError(f"--vary {v.text}: {exc}") from None
    if base.packing.file is None and base.packing.settle:
        from . import packing

        problem = packing.cache_problem(base)
        if problem:
            raise CalibrationError(f"packing cache: {problem}; set RUNOUT_CACHE to a folder you can write")
    first_seed = base.packing.seed if first_seed is None else int(first_seed)
    seed_list = [first_seed + i for i in range(seeds)]
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    # a base scene given as a template lives in OUT/scenes/ (sweep.load_base); a file stays where it is,
    # its packing cache beside it
    ev = DemEvaluator(base, out, keys, targets, seed_list, jobs, engine, options, force, stream)
    meta = {"scene": str(base.path), "scene_name": base.name, "engine": engine, "seeds": seed_list, "jobs": jobs,
            "fixed": dict(fixed or {}), "common_random_numbers": ev.crn, "budget": budget,
            "method": "local linear response surface, Gauss-Newton steps, common random numbers (toolkit.calibrate)",
            "command": sweep.command_line()}

    def log(msg):
        print(f"calibrate: {msg}", file=stream, flush=True)

    evaluate = ev
    def on_round(partial):
        partial.update(meta)
        fileio.write_json(out / "calibration.json", partial)

    result = calibrate_core(evaluate, keys, targets, len(seed_list), budget=budget, log=log, on_round=on_round)
    result.update(meta)
    result["wall_seconds"] = time.perf_counter() - t0
    fileio.write_json(out / "calibration.json", result)
    try:
        result["plot"] = str(plot(result, out / "calibration.png"))
        fileio.write_json(out / "calibration.json", result)
    except Exception as exc:  # noqa: BLE001 -- a plot must not lose the calibration; say why
        print(f"calibrate: the plot failed ({type(exc).__name__}: {exc})", file=stream)
    return result


def summary_lines(result) -> list:
    lines = [f"status: {result['status']} ({result['budget_used']} evaluations x {result['packings']} packings, "
             f"common {result.get('common_random_numbers', '?')})"]
    for k, v in (result.get("values") or {}).items():
        u = v["uncertainty"]
        lines.append(f"{k} = {v['value']:.4g}" + (f" ± {u:.2g} (1 sd; 95 %: {v['interval_95'][0]:.4g} to "
                                                  f"{v['interval_95'][1]:.4g})" if u is not None else " (not determined)"))
    for k, v in (result.get("nearest") or {}).items() if result.get("status") == "unreachable" else ():
        lines.append(f"{k}: no value (nearest the target: {v:.4g}, where the search stopped)")
    for n in result.get("notes", []):
        lines.append(f"note: {n}")
    return lines


def plot(result, path) -> Path:
    """Each target metric against each varied key: every packing's value (one line per packing: the
    common random numbers), the means, the target band and the calibrated value with its band."""
    from .plot import _mpl

    plt = _mpl()
    targets, keys = result["targets"], result["vary"]
    nt, nk = len(targets), len(keys)
    fig, axes = plt.subplots(nt, nk, figsize=(5.2 * nk, 3.8 * nt), squeeze=False)
    evals = result["evaluations"]
    vals = result.get("values") or {}
    for i, t in enumerate(targets):
        for j, v in enumerate(keys):
            ax = axes[i][j]
            xs = np.array([e["x"][v["key"]] for e in evals])
            order = np.argsort(xs)
            per = _per_packing(evals, t["metric"], result["packings"])
            if per.size:
                for s in range(per.shape[1]):
                    ax.plot(xs[order], per[order, s], "-", color=f"C{s % 10}", lw=0.6, alpha=0.5)
                    ax.plot(xs[order], per[order, s], ".", color=f"C{s % 10}", ms=4, alpha=0.7)
                # a candidate none of whose packings counted has no mean (and numpy's warning would reach
                # the terminal): NaN, not plotted
                counted = np.isfinite(per).sum(axis=1)
                mean = np.where(counted > 0, np.where(np.isfinite(per), per, 0.0).sum(axis=1) / np.maximum(counted, 1),
                                np.nan)
                ax.plot(xs[order], mean[order], "ko", ms=5, label="mean over the packings")
                for e, x_, m_ in zip(evals, xs, mean):
                    ax.annotate(str(e["index"]), (x_, m_), fontsize=6, xytext=(3, 3), textcoords="offset points")
            ax.axhline(t["value"], color="C3", lw=1, label=f"target {t['value']:.4g}")
            if t["sigma"] > 0:
                ax.axhspan(t["value"] - t["sigma"], t["value"] + t["sigma"], color="C3", alpha=0.12)
            sol = vals.get(v["key"])
            if sol:
                ax.axvline(sol["value"], color="C2", lw=1.2, label=f"calibrated {sol['value']:.4g}")
                if sol["uncertainty"]:
                    ax.axvspan(sol["value"] - sol["uncertainty"], sol["value"] + sol["uncertainty"], color="C2", alpha=0.15)
            ax.set_xlabel(v["key"])
            ax.set_ylabel(t["metric"])
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle("Calibration: thin lines join each packing's values (the same packings at every candidate);\n"
                 "black: their mean, numbered in the order evaluated", fontsize=8)
    fig.tight_layout()
    with fileio.atomic_path(path, suffix=".part.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


def _per_packing(evals, metric: str, k: int) -> np.ndarray:
    """[candidate, packing] values of ``metric``, NaN where a packing did not count (rows padded to ``k``:
    a candidate whose runs failed may hold fewer)."""
    per = np.full((len(evals), max(int(k), 1)), np.nan)
    for i, e in enumerate(evals):
        for j, y in enumerate((e["values"].get(metric) or [])[:per.shape[1]]):
            if y is not None and np.isfinite(y):
                per[i, j] = float(y)
    return per
