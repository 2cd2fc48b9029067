"""Speed against error: what each numerical knob costs and what it buys, per engine.

    python benchmarks/speed_vs_error.py [--quick] [--scene SCENE] [--engines ref,liggghts] [--out DIR]

One knob at a time is varied from the scene's own settings (the *base*):

* ``dt``        -- run.dt_fraction, 0.05 ... 0.8 of the critical step;
* ``tolerance`` -- the spline tolerance of every [[slope]] spline (the segment count it gives is listed);
* ``grains``    -- the grain size at the same released mass (radii scaled by s, so N ~ 1/s^2);
* ``sleep``     -- run.sleep off (0) and on (1) at the scene's own step: the reference's sleeping grains,
  their error against the converged reference and the wall time each takes, side by side from seed 1.

Every run is measured against a *converged reference*: the finest dt and tolerance, run on several
packings (seeds) so the seed spread -- the noise below which an error means nothing -- is known. The
grain-size knob changes the physics (N), so its reference is its own finest grain size, on several
seeds too. Errors, relative to the reference mean: runout (``front_x_deposit``), H/L (travel angle,
:func:`toolkit.metrics.travel_angle`) and the deposit profile (relative L1 distance of h(x) on fixed
1 cm bins, :func:`toolkit.metrics.depth_profile`). The dt and tolerance knobs run every setting from
the same settled packing (seed 1) as the reference's first seed, so their differences are the
numerics plus the chaos the numerics seed.

The external engines are slow: their grid is small (dt only in --quick), one seed, and their error is
measured against the reference DEM's converged reference (so it includes the model differences the
engine lists in result.json "differences").

Writes into --out (default benchmarks/out/speed_vs_error/): ``runs.csv``, ``table.md`` (the table and
the "enough for 1 %" statement) and ``pareto.png`` (error against wall time per engine, the seed spread
drawn as the floor). Wall time is the whole engine call (set-up, stepping, output), measured here, one
run at a time; the machine is printed -- timings on a shared 2-core machine are noisy.
"""
from __future__ import annotations

import argparse
import copy
import csv
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from toolkit import engines, metrics, packing, results  # noqa: E402
from toolkit import scene as scene_mod  # noqa: E402
from toolkit.geometry import build as build_geometry  # noqa: E402

DEFAULT_SCENE = ROOT / "toolkit" / "templates" / "spline-slope" / "scene.toml"
PROFILE_BIN = 0.01  # m

GRIDS = {
    # knob: (full, quick) values; the first of "reference" is the converged setting
    "dt": ([0.05, 0.1, 0.2, 0.4, 0.6, 0.8], [0.1, 0.2, 0.4, 0.8]),
    "tolerance": ([0.004, 0.002, 0.001, 0.0005, 0.00025, 0.0001], [0.004, 0.001, 0.0005]),
    "grains": ([2.0, 1.41, 1.0, 0.71, 0.5], [1.41, 1.0, 0.71]),
    "sleep": ([0, 1], [0, 1]),
}
KNOB_ARG = {"dt": "dt", "tolerance": "tolerance", "sleep": "sleep"}   # the knobs run from seed 1's packing
REFERENCE = {"full": {"dt": 0.05, "tolerance": 0.0001, "seeds": 3},
             "quick": {"dt": 0.1, "tolerance": 0.00025, "seeds": 3}}
GRAIN_SEEDS = {"full": 3, "quick": 2}
EXTERNAL_GRID = {"full": [("dt", 0.1), ("dt", 0.2), ("dt", 0.4), ("tolerance", 0.002)],
                 "quick": [("dt", 0.2), ("dt", 0.4)]}


def machine() -> str:
    return (f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
            f"{platform.processor() or platform.platform()}, python {platform.python_version()}")


# -- scene variants -----------------------------------------------------------------------------

def variant(base, dt=None, tolerance=None, grain_scale=None, sleep=None):
    """The base scene with one (or more) knobs changed; re-validated."""
    raw = copy.deepcopy(base.raw)
    if sleep is not None:
        raw.setdefault("run", {})["sleep"] = bool(sleep)
    if dt is not None:
        raw.setdefault("run", {})["dt_fraction"] = float(dt)
    if tolerance is not None:
        for c in raw.get("slope", []):
            if c.get("kind", "spline") != "polyline":
                c.pop("segments", None)
                c["tolerance"] = float(tolerance)
    if grain_scale is not None:
        pk = raw["packing"]
        if "radius" in pk:
            pk["radius"] = [float(v) * grain_scale for v in pk["radius"]]
        if "size_classes" in pk:
            pk["size_classes"] = [dict(c, radius=float(c["radius"]) * grain_scale) for c in pk["size_classes"]]
    return scene_mod.from_dict(raw, base.path)


def has_splines(sc) -> bool:
    return any(c.kind != "polyline" for c in sc.slope)


# -- one run and its metrics ---------------------------------------------------------------------

def measure(engine, sc, particles, seed, out: Path):
    """Run ``sc`` from ``particles`` in ``engine``; wall time (s) of the whole call and the metrics."""
    eng = engines.get(engine)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        info = eng.run(sc, particles, out, seed, progress=False)
    except Exception as exc:  # an engine that fails is a row of the table, not the end of the benchmark
        info = {"status": "failed", "message": f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}",
                "n_particles": len(particles)}
    wall = time.perf_counter() - t0
    row = {"status": info["status"], "wall_s": wall, "steps": info.get("steps"),
           "n_particles": info.get("n_particles"), "message": info.get("message", "")}
    if info["status"] != "ok":
        return row, None
    res = results.read(out)
    p = res.final
    geo = build_geometry(sc)
    bed = metrics.slope_path(geo)
    ta = metrics.travel_angle(particles.x, particles.y, particles.r, p.x, p.y, p.r)
    (xmin, _), _ = sc.domain.bounds
    prof = metrics.depth_profile(p.x, p.y, p.r, bed=bed if bed is not None else 0.0, bin_width=PROFILE_BIN,
                                 origin=xmin)
    row.update(front_x_deposit=info["runout"]["front_x_deposit"], H_over_L=ta["H_over_L"])
    return row, np.asarray(prof["h"], float)


def profile_distance(h, ref):
    n = max(len(h), len(ref))
    a, b = np.zeros(n), np.zeros(n)
    a[:len(h)], b[:len(ref)] = h, ref
    return float(np.abs(a - b).sum() / max(b.sum(), 1e-300))


class Reference:
    """Mean runout, H/L and profile over seeds, and their seed spread (relative standard deviation)."""

    def __init__(self, rows, profiles):
        ok = [(r, h) for r, h in zip(rows, profiles) if h is not None]
        if not ok:
            raise SystemExit("the converged reference did not run (every seed unstable/failed)")
        self.n = len(ok)
        fr = np.array([r["front_x_deposit"] for r, _ in ok])
        hl = np.array([r["H_over_L"] for r, _ in ok])
        self.front, self.hl = float(fr.mean()), float(hl.mean())
        dd = 1 if self.n > 1 else 0
        self.front_spread = float(fr.std(ddof=dd) / self.front) if self.n > 1 else math.nan
        self.hl_spread = float(hl.std(ddof=dd) / self.hl) if self.n > 1 else math.nan
        n = max(len(h) for _, h in ok)
        H = np.zeros((self.n, n))
        for k, (_, h) in enumerate(ok):
            H[k, :len(h)] = h
        self.profile = H.mean(axis=0)
        self.profile_spread = (float(np.mean([profile_distance(h, self.profile) for h in H]))
                               * math.sqrt(self.n / max(self.n - 1, 1))) if self.n > 1 else math.nan

    def errors(self, row, h):
        if h is None:
            return {"err_runout": math.nan, "err_HL": math.nan, "err_profile": math.nan}
        return {"err_runout": abs(row["front_x_deposit"] - self.front) / self.front,
                "err_HL": abs(row["H_over_L"] - self.hl) / self.hl,
                "err_profile": profile_distance(h, self.profile)}


# -- the benchmark -------------------------------------------------------------------------------

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--quick", action="store_true", help="a smaller grid and reference (a few minutes)")
    ap.add_argument("--engines", default=None, help="comma list (default: ref plus every installed engine)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "speed_vs_error"))
    ap.add_argument("--knobs", default="dt,tolerance,grains,sleep")
    args = ap.parse_args(argv)
    mode = "quick" if args.quick else "full"
    names = args.engines.split(",") if args.engines else engines.installed()
    if "ref" not in names:
        names = ["ref"] + names
    for n in names:
        why = engines.get(n).unavailable()
        if why:
            raise SystemExit(f"engine '{n}' is not available: {why}")
    knobs = args.knobs.split(",")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("RUNOUT_CACHE", str(out / "packings"))
    base = scene_mod.load(args.scene)
    if not has_splines(base):
        knobs = [k for k in knobs if k != "tolerance"]
    print(f"machine: {machine()}")
    print(f"scene: {base.path} ({base.name}); mode {mode}; engines {', '.join(names)}")
    refspec = REFERENCE[mode]
    rows = []

    def record(knob, value, engine, seed, sc, particles, reference_run=False):
        tag = f"{engine}-{knob}-{value:g}-s{seed}"
        row, h = measure(engine, sc, particles, seed, out / "runs" / tag)
        geo = build_geometry(sc)
        row.update(knob=knob, value=value, engine=engine, seed=seed, n_segments=geo.n_segments,
                   dt_fraction=sc.run.dt_fraction, reference=reference_run)
        print(f"  {engine:<8} {knob:<9} {value:<8g} seed {seed}: {row['status']:<8} {row['wall_s']:8.2f} s  "
              f"N {row['n_particles']}  segments {geo.n_segments}  front {row.get('front_x_deposit', float('nan')):.4f} m",
              flush=True)
        rows.append(row)
        return row, h

    seeds = list(range(1, refspec["seeds"] + 1))
    parts = {s: packing.initial(base, s) for s in seeds}  # settled once, cached, shared by every run
    # the converged reference
    print(f"converged reference: dt_fraction {refspec['dt']}, tolerance {refspec['tolerance']}, seeds {seeds}")
    ref_scene = variant(base, dt=refspec["dt"], tolerance=refspec["tolerance"] if has_splines(base) else None)
    rr = [record("reference", 0.0, "ref", s, ref_scene, parts[s], True) for s in seeds]
    ref = Reference([r for r, _ in rr], [h for _, h in rr])
    for (row, h) in rr:
        row.update(ref.errors(row, h))
    print(f"  seed spread (relative std over {ref.n} seeds): runout {ref.front_spread:.2%}, H/L {ref.hl_spread:.2%}, "
          f"profile {ref.profile_spread:.2%}")

    base_row = {}
    for knob in [k for k in knobs if k != "grains"]:
        values = GRIDS[knob][1 if args.quick else 0]
        print(f"knob {knob}: {values}")
        for v in values:
            sc = variant(base, **{KNOB_ARG[knob]: v})
            row, h = record(knob, v, "ref", 1, sc, parts[1])
            row.update(ref.errors(row, h))
            base_row.setdefault(knob, {})[v] = row
    if "sleep" in base_row and all(base_row["sleep"][v]["status"] == "ok" for v in (0, 1)):
        off, on = base_row["sleep"][0], base_row["sleep"][1]
        print(f"sleep: the whole run on {off['wall_s'] / on['wall_s']:.2f}x faster with it ({off['wall_s']:.1f} s "
              f"against {on['wall_s']:.1f} s, same packing, one after the other); runout error "
              f"{pct(off.get('err_runout'))} off, {pct(on.get('err_runout'))} on (the seed spread is "
              f"{pct(ref.front_spread)}; one packing: equivalence needs `runout sweep SCENE --vary run.sleep=false,true "
              "--seeds auto`)")
    for engine in [n for n in names if n != "ref"]:
        print(f"engine {engine}: {EXTERNAL_GRID[mode]}")
        for knob, v in EXTERNAL_GRID[mode]:
            if knob not in knobs:
                continue
            sc = variant(base, dt=v) if knob == "dt" else variant(base, tolerance=v)
            row, h = record(knob, v, engine, 1, sc, parts[1])
            row.update(ref.errors(row, h))

    grain_ref = None
    if "grains" in knobs:
        values = GRIDS["grains"][1 if args.quick else 0]
        finest = min(values)
        print(f"knob grains (radius scale at the same mass): {values}; reference: scale {finest}, "
              f"{GRAIN_SEEDS[mode]} seeds")
        gseeds = list(range(1, GRAIN_SEEDS[mode] + 1))
        gsc = variant(base, grain_scale=finest)
        gr = [record("grains-reference", finest, "ref", s, gsc, packing.initial(gsc, s), True) for s in gseeds]
        grain_ref = Reference([r for r, _ in gr], [h for _, h in gr])
        for (row, h) in gr:
            row.update(grain_ref.errors(row, h))
        print(f"  seed spread at scale {finest}: runout {grain_ref.front_spread:.2%}, H/L {grain_ref.hl_spread:.2%}")
        for v in values:
            if v == finest:
                continue
            sc = variant(base, grain_scale=v)
            row, h = record("grains", v, "ref", 1, sc, packing.initial(sc, 1))
            row.update(grain_ref.errors(row, h))

    write_outputs(out, rows, ref, grain_ref, names, mode, base)


# -- outputs -------------------------------------------------------------------------------------

FIELDS = ["engine", "knob", "value", "seed", "reference", "status", "n_particles", "n_segments", "dt_fraction",
          "steps", "wall_s", "front_x_deposit", "H_over_L", "err_runout", "err_HL", "err_profile", "message"]


def pct(v):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{100 * v:.2f} %"


def enough_statement(rows, ref, grain_ref):
    lines = []
    floor = ref.front_spread
    lines.append(f"Seed spread of the runout (front_x_deposit) at the converged setting: {pct(floor)} "
                 f"(relative standard deviation over {ref.n} packings); H/L {pct(ref.hl_spread)}, "
                 f"deposit profile {pct(ref.profile_spread)}.")
    target = 0.01
    if math.isfinite(floor) and floor > target:
        nseeds = math.ceil((floor / target) ** 2)
        lines.append(f"The seed spread is above 1 %: one run's runout is uncertain by about {pct(floor)} whatever the "
                     f"numerics, so a 1 % runout error cannot be resolved from a single packing. Below are the "
                     f"settings whose error is within the noise (<= 2 x the seed spread = {pct(2 * floor)}); the mean "
                     f"runout is known to 1 % only with about {nseeds} packings (spread / sqrt(seeds) <= 1 %), each "
                     f"run at such a setting.")
        thresh = 2 * floor
    else:
        lines.append("The seed spread is below 1 %: settings with runout error <= 1 % are enough.")
        thresh = target
    for engine in sorted({r["engine"] for r in rows}):
        for knob in ("dt", "tolerance", "grains"):
            sel = [r for r in rows if r["engine"] == engine and r["knob"] == knob and not r.get("reference")]
            if not sel:
                continue
            th = thresh if knob != "grains" or grain_ref is None else (
                2 * grain_ref.front_spread if math.isfinite(grain_ref.front_spread) and grain_ref.front_spread > target
                else target)
            good = [r for r in sel if r["status"] == "ok" and r["err_runout"] <= th]
            bad = [r for r in sel if r not in good]
            if knob == "dt":
                desc = lambda r: f"dt_fraction {r['value']:g}"  # noqa: E731
                cheapest = max(good, key=lambda r: r["value"]) if good else None
            elif knob == "tolerance":
                desc = lambda r: f"tolerance {r['value']:g} m ({r['n_segments']} segments)"  # noqa: E731
                cheapest = max(good, key=lambda r: r["value"]) if good else None
            else:
                desc = lambda r: f"grain scale {r['value']:g} (N = {r['n_particles']})"  # noqa: E731
                cheapest = max(good, key=lambda r: r["value"]) if good else None
            if cheapest:
                lines.append(f"- {engine}, {knob}: enough (error {pct(cheapest['err_runout'])} <= {pct(th)}) at "
                             f"{desc(cheapest)}, {cheapest['wall_s']:.1f} s; not enough or failed: "
                             + (", ".join(f"{desc(r)} ({pct(r['err_runout']) if r['status'] == 'ok' else r['status']})"
                                          for r in bad) or "none"))
            else:
                lines.append(f"- {engine}, {knob}: no setting met {pct(th)} ("
                             + ", ".join(f"{desc(r)}: {pct(r['err_runout']) if r['status'] == 'ok' else r['status']}"
                                         for r in sel) + ")")
    if grain_ref is not None:
        lines.append(f"Grain size changes the physics (N): its errors are against its own finest size, whose seed spread "
                     f"is {pct(grain_ref.front_spread)} over {grain_ref.n} packings.")
    return lines


def pareto(points):
    """Indices of the points no other point beats in both wall time and error."""
    keep = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i):
            keep.append(i)
    return sorted(keep, key=lambda i: points[i][0])


def write_outputs(out, rows, ref, grain_ref, names, mode, base):
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in FIELDS})
    head = ("| engine | knob | value | seed | status | N | segments | dt_fraction | wall (s) | front_x_deposit (m) | "
            "H/L | runout err | H/L err | profile err |")
    md = [f"# Speed against error: {base.name} ({mode})", "", f"machine: {machine()}", "",
          f"Converged reference: the first rows (knob = reference), {ref.n} seeds. "
          f"Seed spread: runout {pct(ref.front_spread)}, H/L {pct(ref.hl_spread)}, profile {pct(ref.profile_spread)}.",
          "", head, "|" + "---|" * 14]
    for r in rows:
        ok = r["status"] == "ok"
        md.append(f"| {r['engine']} | {r['knob']} | {r['value']:g} | {r['seed']} | {r['status']} | {r['n_particles']} | "
                  f"{r['n_segments']} | {r['dt_fraction']:g} | {r['wall_s']:.1f} | "
                  f"{r['front_x_deposit']:.4f} | {r['H_over_L']:.4f} | " if ok else
                  f"| {r['engine']} | {r['knob']} | {r['value']:g} | {r['seed']} | {r['status']} | {r['n_particles']} | "
                  f"{r['n_segments']} | {r['dt_fraction']:g} | {r['wall_s']:.1f} | — | — | ")
        md[-1] += (f"{pct(r.get('err_runout'))} | {pct(r.get('err_HL'))} | {pct(r.get('err_profile'))} |")
    statement = enough_statement(rows, ref, grain_ref)
    md += ["", "## Enough for 1 % runout error", ""] + statement
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        md += ["", "## Runs that did not finish ok", ""] + [f"- {r['engine']} {r['knob']} {r['value']:g}: {r['status']}: "
                                                              f"{r['message']}" for r in bad]
    (out / "table.md").write_text("\n".join(md) + "\n")
    print("\n".join(md[6:]))
    plot(out / "pareto.png", rows, ref, grain_ref, base)
    print(f"\nwrote {out / 'runs.csv'}, {out / 'table.md'}, {out / 'pareto.png'}")


def plot(path, rows, ref, grain_ref, base):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    colours = {"ref": "tab:blue", "yade": "tab:green", "liggghts": "tab:red"}
    markers = {"dt": "o", "tolerance": "s", "grains": "^", "sleep": "D", "reference": "*", "grains-reference": "*"}
    floor_eps = 1e-4
    for engine in sorted({r["engine"] for r in rows}):
        pts = []
        for r in rows:
            if r["engine"] != engine or r["status"] != "ok" or r["knob"] in ("grains", "grains-reference"):
                continue
            e = max(r["err_runout"], floor_eps)
            pts.append((r["wall_s"], e))
            ax.scatter(r["wall_s"], e, color=colours.get(engine, "k"), marker=markers.get(r["knob"], "o"),
                       s=60 if r["knob"] != "reference" else 120, zorder=3)
            if r["knob"] != "reference":
                ax.annotate(f"{r['knob'][:3]} {r['value']:g}", (r["wall_s"], e), fontsize=7,
                            xytext=(4, 3), textcoords="offset points")
        if pts:
            front = pareto(pts)
            ax.plot([pts[i][0] for i in front], [pts[i][1] for i in front], "-", color=colours.get(engine, "k"),
                    alpha=0.6, label=f"{engine} (Pareto front)")
        for r in rows:
            if r["engine"] == engine and r["status"] == "ok" and r["knob"] == "grains":
                ax.scatter(r["wall_s"], max(r["err_runout"], floor_eps), facecolors="none",
                           edgecolors=colours.get(engine, "k"), marker="^", s=60, zorder=3)
                ax.annotate(f"grains {r['value']:g}", (r["wall_s"], max(r["err_runout"], floor_eps)), fontsize=7,
                            xytext=(4, 3), textcoords="offset points")
    if math.isfinite(ref.front_spread):
        ax.axhspan(floor_eps, ref.front_spread, color="0.85", zorder=0,
                   label=f"seed spread {ref.front_spread:.2%} (noise floor)")
        ax.axhline(ref.front_spread, color="0.4", ls="--", lw=1)
    ax.axhline(0.01, color="k", ls=":", lw=1, label="1 % runout error")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of the run (s)")
    ax.set_ylabel("runout error |front_x_deposit - reference| / reference")
    ax.set_title(f"{base.name}: error against cost (o dt, □ tolerance, △ grain size vs its own reference, ★ reference seeds)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
