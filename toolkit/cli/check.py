"""``runout check SCENE``: validate and say what the scene will cost."""
from __future__ import annotations

import math

import numpy as np

from .. import budget, packing, particles, physics
from ..geometry import build, start
from ..geometry.crossing import polyline_crossing
from .common import EXIT_ERROR, EXIT_OK, load_scene


def add(sub):
    p = sub.add_parser("check", help="validate a scene and print what it will cost")
    p.add_argument("scene")
    p.set_defaults(func=main)


def summary(sc) -> dict:
    """Numbers ``check`` prints (SI units): geometry, particles, time step, steps, memory, and the
    refusals ``run`` makes before starting (``refusals``: :func:`toolkit.budget.refusals`, the one list
    both use; docs/safety.md)."""
    geo = build(sc)
    if sc.packing.file is not None:  # (a generated packing too large to make is refused by generate itself)
        first = budget.estimate(sc, geometry=geo)
        if not first.particles_exact:
            raise budget.BudgetError(f"{sc.label}: packing.file: {first.particles} lines are too many to read "
                                     f"in this machine's memory ({budget.machine_memory() / 2**30:.3g} GiB)")
        parts = particles.read_csv(sc.packing.file, sc.label)
        origin = f"explicit ({sc.packing.file.name})"
    else:
        parts = packing.generate(sc)
        origin = "generated" + (" then settled under gravity" if sc.packing.settle else "")
    m = physics.mass(sc, parts.r)
    dt, dtc = physics.time_step(sc, float(parts.r.min()))
    modes = physics.critical_time_step(sc, float(parts.r.min()))
    steps = math.ceil(sc.run.duration / dt)
    warnings = list(sc.warnings) + packing.check_warnings(sc, parts, geo) + crossing_warnings(sc, geo)
    est = budget.estimate(sc, particles=parts, geometry=geo)
    refusals = budget.refusals(sc, est)
    # run refuses these too (engines.simulate, on the packing it starts from): no flag lifts them
    refusals += [budget.Refusal(f"packing: {words}", None) for words in start.refusals(sc, geo, parts)]
    return {"geometry": geo, "particles": parts, "origin": origin, "mass": m, "dt": dt, "dt_crit": dtc,
            "modes": modes, "steps": steps, "warnings": warnings, "estimate": est,
            "memory_bytes": est.memory_bytes, "refusals": refusals}


def crossing_warnings(sc, geo) -> list:
    """A spline whose cut crosses itself (its control points may not): grains at the crossing touch
    two faces at once. Polylines are warned about when the scene loads."""
    out = []
    for k, c in enumerate(sc.slope):
        if c.kind == "polyline":
            continue
        cross = polyline_crossing(geo.polyline(c.id))
        if cross is not None:
            out.append(f"{sc.label}: slope[{k}] ({c.id}): the curve crosses itself (segments {cross[0]} and "
                       f"{cross[1]} of its cut): grains at the crossing touch two faces at once")
    return out


def rough_base_lines(sc, geo) -> list:
    """What a rough base holds, and which engines run it."""
    from ..engines import REGISTRY, get

    out = []
    for c in sc.slope:
        if c.roughness is None:
            continue
        k = geo.owners.index(c.id)
        n = int((geo.base.owner == k).sum())
        mu = c.roughness.friction_with(sc.material)
        out.append(f"rough base on '{c.id}': {n} fixed grains of radius {c.roughness.radius:g} m every "
                   f"{c.roughness.spacing:g} m, centres on the curve, grain-base friction {mu:g}; not integrated, "
                   "in no metric or mass")
    if out:
        no = [name for name in REGISTRY if get(name).refuses(sc)]
        if no:
            out.append(f"  engines that refuse it (not built there yet): {', '.join(no)}")
    return out


def main(args):
    sc = load_scene(args.scene)
    s = summary(sc)
    geo, parts, m = s["geometry"], s["particles"], s["mass"]
    print(f"scene '{sc.name}' ({sc.label}): valid; shape {sc.shape}, sha256 {sc.sha256[:12]}")
    print("walls:")
    overshoots = []
    for c in geo.info:
        how = ""
        if c.kind in ("spline", "pchip"):
            cv = next(x for x in sc.slope if x.id == c.id)
            how = (f", tolerance {cv.tolerance:g} m" if cv.tolerance is not None else f", {cv.segments} asked")
        print(f"  {c.id:<14} {c.kind:<9} {c.segments:>5} segments, chord error {c.chord_error:.3g} m, "
              f"length {c.length:.4g} m{how}")
        if c.kind in ("spline", "pchip"):
            print(f"  {'':<14} {'':<9} overshoot {overshoot_words(c)}")
            limit = cv.tolerance if cv.tolerance is not None else c.chord_error
            if c.overshoot > limit:
                overshoots.append(
                    f"{sc.label}: slope '{c.id}': the cut curve leaves the band of its control points by "
                    f"{c.overshoot:.3g} m at ({c.overshoot_at[0]:.4g}, {c.overshoot_at[1]:.4g}), between points "
                    f"{c.overshoot_span} and {c.overshoot_span + 1}, more than its "
                    f"{'tolerance' if cv.tolerance is not None else 'chord error'} {limit:.3g} m"
                    + (' (kind = "pchip" keeps each span within its points)' if c.kind == "spline" else ""))
    print(f"  total {geo.n_segments} segments, {len(geo.vert)} vertices")
    for line in rough_base_lines(sc, geo):
        print(line)
    print(f"particles: {len(parts)} ({s['origin']}); radius {parts.r.min():.4g}-{parts.r.max():.4g} m; "
          f"mass {m.sum():.4g} kg (each {m.min():.3g}-{m.max():.3g} kg)")
    md = s["modes"]
    print(f"time step: dt_crit = {s['dt_crit']:.4g} s (normal {md['normal']:.4g} s, tangential-rotational "
          f"{md['tangential']:.4g} s); dt = {sc.run.dt_fraction:g} x dt_crit = {s['dt']:.4g} s")
    print(f"contact: kn {sc.material.kn:g} N/m, kt {sc.material.kt:g} N/m, damping ratio "
          f"{physics.damping_ratio(sc.material):.4g} ({physics.restitution_words(sc.material)})")
    print(rolling_words(sc, parts))
    print(f"run: up to {sc.run.duration:g} s = {s['steps']} steps ({s['steps'] * len(parts):.3g} particle-steps), "
          f"a frame every {sc.run.output_interval:g} s")
    rest = physics.rest_rule(sc, float(parts.r.min()), float(parts.r.max()))
    plan = physics.schedule(sc, float(parts.r.min()))
    print(f"at rest: {rest.words()}" + (
        f" (checks every {plan.sample * plan.dt:.3g} s; the window is {rest.window_steps} steps: twice the "
        f"{2 * rest.speed / rest.g_eff:.3g} s a grain in flight stays below the speed, half a rocking period "
        f"pi sqrt(2 r_max / g) = {math.pi * math.sqrt(2 * float(parts.r.max()) / rest.g_eff):.3g} s, or "
        f"{physics.REST_CHECKS} checks, the longest)" if rest.on and math.isfinite(rest.speed) else ""))
    if sc.run.sleep:
        rule = physics.sleep_rule(sc, float(parts.r.min()), s["dt"])
        print(f"sleep: on: {rule.words()}; every {rule.steps} steps one step computes every contact")
    else:
        print("sleep: off (run.sleep = true lets quiet grains sleep in the reference)")
    for line in s["estimate"].lines():
        print(line)
    from ..engines.ref import CHECKPOINT_EVERY

    size = s["estimate"].memory.get("particles and contacts", 0) / 2**20
    print(f"checkpoints (reference): every {CHECKPOINT_EVERY:g} s of wall time (--checkpoint) and when runout is "
          f"stopped, about {size:.3g} MiB each, in the run folder; `runout run --resume` continues from one")
    from ..engines import lammps_family

    every = lammps_family.restart_every(physics.schedule(sc, float(parts.r.min())))
    print(f"restarts (YADE, LIGGGHTS, LAMMPS): their own restart files every {every} steps ({every * s['dt']:.3g} s "
          "simulated), kept in the run folder's checkpoint.npz; `runout run --resume` continues from the last (YADE "
          "bit for bit: its runner loads each restart back as it goes on; LIGGGHTS and LAMMPS the same physics, not "
          "bit for bit: the engine rebuilds its neighbour lists there)")
    for w in s["warnings"][len(sc.warnings):] + overshoots:
        print(f"warning: {w}")
    for r in s["refusals"]:
        print(f"limit: runout run refuses this scene: {r.words()}")
    # a scene no flag lets run is an error here too (`runout check S && runout run S` stops); a cost
    # --allow-large lifts is printed, and `check && run --allow-large` goes on
    return EXIT_ERROR if any(r.lifted_by is None for r in s["refusals"]) else EXIT_OK


def rolling_words(sc, parts) -> str:
    """The rolling law in a line: its model, the cap and, for the spring, k_r and the rocking period of
    the smallest, median and largest grains on a wall (a pair has r_eff about r/2: k_r a quarter)."""
    mat = sc.material
    if mat.rolling_friction <= 0:
        return "rolling resistance: none (material.rolling_friction = 0)"
    if not physics.epsd(mat):
        return (f"rolling resistance: constant torque mu_r*r_eff*|Fn|, mu_r = {mat.rolling_friction:g} "
                "(no static regime: a grain it holds on a slope creeps; rolling_model = \"epsd\" has one)")
    r = np.asarray(parts.r, float)
    sizes = [("smallest", float(r.min())), ("median", float(np.median(r))), ("largest", float(r.max()))]
    per = ", ".join(f"{name} r {x:.3g} m: k_r {float(physics.rolling_stiffness(sc, x)):.3g} N m/rad, "
                    f"period {physics.rocking_period(sc, x):.3g} s" for name, x in sizes)
    return (f"rolling resistance: elastic-plastic spring-dashpot (epsd), k_r = {mat.rolling_stiffness:g} x kt "
            f"x r_eff^2 capped at mu_r*r_eff*max(Fn, 0), mu_r = {mat.rolling_friction:g}, dashpot "
            f"{mat.rolling_damping:g} x critical below the cap; a grain on a wall stands up to tan(slope) = "
            f"{mat.rolling_friction:g} and rocks ({per}); the critical step includes its rotation")


def overshoot_words(info) -> str:
    """How far a cut curve leaves the band of its control points (geometry.spline.overshoot), in words."""
    if info.overshoot <= 0.0:
        return "none: every vertex stays within the box of its span's two control points"
    x, y = info.overshoot_at
    return (f"{info.overshoot:.3g} m outside the box of control points {info.overshoot_span} and "
            f"{info.overshoot_span + 1}, at ({x:.4g}, {y:.4g})")
