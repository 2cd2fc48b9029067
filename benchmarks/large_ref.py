"""A million grains to rest in the reference: ``python benchmarks/large_run.py --engine ref``.

    python benchmarks/large_run.py --engine ref [--grains 1e6] [--tiles-high 4] [--rolling epsd]
                                   [--sleep on] [--budget-min 30] [--liggghts-steps 200] [--out DIR]

The scene is a column collapse of a low, wide block: one settled small column (tests/conftest.py's, ~300
grains, r = 1-1.5 mm, the column-collapse template's material) tiled ``--tiles-high`` tiles high and as
many across as ``--grains`` asks, behind a gate, on a floor long enough for its runout (Lube et al.
2005: (L_inf - L0)/L0 ~ 1.2 a for small a, so the front travels ~1.2 H; the floor goes 3 H past the
gate). A block much wider than it is high is where most grains of a runout never move: only the front's
few H of it collapse, and the rest is the resting mass behind it that ``run.sleep`` leaves out of the
step. That is the case sleeping is for; a block as high as it is wide moves nearly all its grains, and
this benchmark does not claim its figures for one.

Three phases, each timed on the wall clock:

* **settling**, behind the closed gate, by the settling every packing gets (toolkit/dem/settle.py:
  damped, then checked under the scene's own physics), with grains asleep as in the run (``--sleep``;
  a generated packing settles awake), in two stages: a section of SECTION tiles across, stacked
  (0.5 mm apart), comes down and packs; then the settled section laid side by side as often as
  ``--grains`` asks settles again (only its seams move). A million grains never sink tiles into each
  other's rough tops themselves: tried so, at 10^6 grains that took 16 min to 0.13 s simulated
  and was nowhere near rest;
* **flow**: the gate goes (every grain woken) and the front runs out, through the reference's own run
  loop (``runout run``'s: frames every 0.1 s as VTK, the energy series, every guard, the rest rule);
  it ends at the first frame from which on the mass front (the x below which 99 % of the mass lies)
  stays within half a mean diameter of where it ends;
* **rest**: from there until the rest rule ends the run.

The run stops, saying so, once ``--budget-min`` minutes of the whole benchmark are spent (the issue's
bar is 30 min). The scene and its settled grains stay in ``--out`` (``scene.toml``, ``grains.csv``):
``runout run OUT/scene.toml --engine ref`` runs the same thing.

Memory: the simulation's arrays per grain (its whole working set: the kernels allocate nothing) and
the process's peak resident size per grain (numba's runtime, the frames being written, Python).

LIGGGHTS, beside it: the same settled grains, walls and material, the gate open, ``--liggghts-steps``
steps through the deck ``runout emit --engine liggghts`` writes (-np 1), its own loop time; the whole
run's estimate is that step cost times the reference's steps (settling and run). A window of the
start of the collapse: LIGGGHTS computes every grain and contact every step whatever moves, so its
step cost does not fall as the mass comes to rest. The machine and its load are printed.
"""
from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(1, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

from large_run import _scaled_polyline as pieces  # noqa: E402  (walls cut short for LIGGGHTS' mesh)
from toolkit.engines.launch import Interrupted  # noqa: E402

TILE_W = 0.033        # m: the small column's width (its gate is at x = 0.033)
TILE_GAP = 0.0005     # m between stacked tiles: they come down onto each other while settling
SECTION = 10          # tiles across a section: settled stacked, then laid side by side
RUNOUT_H = 3.0        # floor past the gate, in block heights (the front travels ~1.2 H at small a)
FRAME_EVERY = 0.1     # s between frames (the issue's)
FRONT_Q = 0.99        # the mass front
FRONT_STILL = 0.5     # mean diameters from its end the front may be once the flow is over
TARGET_MIN = 30.0     # the bar: a million grains to rest in 30 min
TARGET_GRAINS = 1e6
TARGET_BYTES = 300    # and at most 300 B a grain


class OverBudget(Interrupted):
    """The benchmark's wall-clock budget (--budget-min) was spent before the run came to rest: raised
    in a frame, so the run loop records the run as interrupted, as it does a signal."""


def tiled(p, across: int, high: int, w: float, h: float):
    """The grains ``p`` repeated ``across`` times w apart in x and ``high`` times h apart in y."""
    from toolkit.particles import Particles

    a, b = np.meshgrid(np.arange(across), np.arange(high), indexing="ij")
    x = (p.x[None, :] + w * a.reshape(-1, 1)).ravel()
    y = (p.y[None, :] + h * b.reshape(-1, 1)).ravel()
    return Particles.at_rest(x, y, np.tile(p.r, across * high))


def block_scene(base: dict, W: float, H: float, n: int, rolling: str, sleep: bool) -> dict:
    """The small column's scene for a block W wide and H high (m) behind its gate, n grains."""
    end = W + RUNOUT_H * H
    raw = json.loads(json.dumps(base))
    raw["scene"]["name"] = f"wide-block-{n}"
    raw["material"]["rolling_model"] = rolling
    # floor and back wall as slope polylines cut short (the same walls for LIGGGHTS' mesh); the gate a wall
    raw["slope"] = [{"id": "floor", "kind": "polyline", "points": pieces([[-0.005, 0.0], [end, 0.0]], 1.0)},
                    {"id": "back", "kind": "polyline", "points": pieces([[0.0, 1.3 * H], [0.0, 0.0]], 1.0)}]
    raw["wall"] = [{"id": "gate", "points": [[W, 0.0], [W, 1.3 * H]]}]
    raw["domain"] = {"bounds": [[-0.02, -0.02], [end + 0.02, 1.4 * H]]}
    raw["run"] = {**raw["run"], "duration": 20.0, "output_interval": FRAME_EVERY, "sleep": sleep}
    return raw


def settled_block(folder: Path, grains: float, high: int, rolling: str, sleep: bool):
    """The block, settled in two stages, each timed: a section SECTION tiles across stacked ``high``
    tiles high settles (its tiles come down onto each other, at a small N), then that section side by
    side as often as ``grains`` asks settles again (only its seams, where it leaned on its walls,
    should move; at 1.1e5 grains this stage took 8 times the first). Returns (raw scene, Particles,
    tiles across, {stage: wall s}, (block width, height) in m)."""
    from conftest import small_column

    from toolkit import packing
    from toolkit.dem.settle import settle
    from toolkit.particles import write_csv

    column = small_column(folder / "tile")
    tile = packing.initial(column)
    h = float((tile.y + tile.r).max()) + TILE_GAP
    H = high * h
    stages = {}
    t = time.perf_counter()
    stack = tiled(tile, SECTION, high, TILE_W, h)
    sub_raw = block_scene(column.raw, SECTION * TILE_W, H, len(stack), rolling, sleep)
    write_csv(folder / "section-stacked.csv", stack)
    sub = settle(write_scene(folder / "section.toml", sub_raw, "section-stacked.csv"), stack, progress=None, sleep=sleep)
    stages["the stacked section"] = time.perf_counter() - t
    reps = max(1, math.ceil(grains / len(sub)))
    W = reps * SECTION * TILE_W
    whole = tiled(sub, reps, 1, SECTION * TILE_W, 0.0)
    raw = block_scene(column.raw, W, H, len(whole), rolling, sleep)
    write_csv(folder / "stacked.csv", whole)
    t = time.perf_counter()
    done = settle(write_scene(folder / "scene.toml", raw, "stacked.csv"), whole, progress=None, sleep=sleep)
    stages["the sections side by side"] = time.perf_counter() - t
    return raw, done, reps * SECTION, stages, (W, H)


def write_scene(path: Path, raw: dict, grains_file: str):
    """raw written as the scene file ``path``, its grains the file ``grains_file`` beside it; the scene."""
    from toolkit import scene as scene_mod
    from toolkit.engines.codegen import toml_text

    raw = json.loads(json.dumps(raw))
    raw["packing"] = {"file": grains_file}
    path.write_text(toml_text(raw))
    return scene_mod.load(path)


class Timeline:
    """What each frame of the run saw on the wall clock: (t s, wall s, front m, grains asleep)."""

    def __init__(self, sim, scene, t0: float, budget_s: float, d_mean: float):
        self.sim, self.scene, self.t0, self.budget_s, self.d = sim, scene, t0, budget_s, d_mean
        self.rows: list[tuple[float, float, float, int]] = []

    def look(self, t: float, p):
        from toolkit import metrics, physics

        wall = time.perf_counter() - self.t0
        front = float(metrics.mass_quantile(p.x, physics.mass(self.scene, p.r), FRONT_Q))
        asleep = self.sim.asleep() if self.sim.sleep_rule is not None else 0
        self.rows.append((t, wall, front, asleep))
        print(f"  t = {t:5.2f} s at {wall / 60:6.1f} min: front (q{FRONT_Q * 100:.0f}) {front:.4f} m, "
              f"{asleep} of {self.sim.n} asleep", flush=True)
        if wall > self.budget_s:
            raise OverBudget(f"the budget of {self.budget_s / 60:g} min was spent at t = {t:.2f} s")

    def flow_end(self) -> int | None:
        """The index of the first frame from which on the front stays within FRONT_STILL mean diameters
        of where it ends (its last grains shift it back and forth by less than that)."""
        fronts = np.array([r[2] for r in self.rows])
        for i in range(len(fronts)):
            if np.all(np.abs(fronts[i:] - fronts[-1]) < FRONT_STILL * self.d):
                return i
        return None


def liggghts_window(folder: Path, raw: dict, steps: int, dt: float) -> dict:
    """LIGGGHTS' loop time over ``steps`` steps from the settled grains, the gate open; {} if absent."""
    import engines as bench

    from toolkit import engines

    why = engines.unavailable("liggghts")
    if why:
        return {"absent": why}
    raw = json.loads(json.dumps(raw))
    raw["wall"] = []
    raw.pop("release", None)
    raw["run"] = {**raw["run"], "duration": steps * dt, "output_interval": steps * dt,
                  "stop_when_kinetic_below": 0.0, "sleep": False}
    sc = write_scene(folder / "scene-liggghts.toml", raw, "grains.csv")
    deck = engines.emit("liggghts", sc, folder / "liggghts", progress=False)
    deck.write_text(bench.timed_deck(deck.read_text()))
    r = bench.run_deck("liggghts", deck.parent, deck.name, np=1)
    if r["returncode"] != 0 or r["error"] or not r["loop"]:
        return {"failed": r["error"] or f"exit {r['returncode']}"}
    return {"loop_s": r["loop"], "steps": r["steps"] or steps, "command_s": r["command_s"],
            "version": engines.get("liggghts").version()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--engine", default="ref")
    ap.add_argument("--grains", type=float, default=1e6)
    ap.add_argument("--tiles-high", type=int, default=4)
    ap.add_argument("--rolling", default="epsd", choices=("epsd", "constant"),
                    help="the rolling law (default epsd, which holds a grain at rest; the constant torque creeps)")
    ap.add_argument("--sleep", default="on", choices=("on", "off"))
    ap.add_argument("--budget-min", type=float, default=45.0, help="stop the run after this many minutes in all")
    ap.add_argument("--liggghts-steps", type=int, default=200, help="LIGGGHTS' window (0: none)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.engine != "ref":
        ap.error(f"--engine {args.engine}: only the reference runs to rest here; LIGGGHTS and LAMMPS on several "
                 "processes: --engines liggghts,lammps (without --engine)")
    from throughput import load, machine

    from toolkit.dem.solver import Simulation
    from toolkit.engines.base import RunWriter
    from toolkit.engines.ref import run_simulation
    from toolkit.particles import write_csv

    out = Path(args.out or tempfile.mkdtemp(prefix="runout-million-"))
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    print(f"machine: {machine()}")
    print(f"at start: {load()}")
    raw, settled, across, stages, (W, H) = settled_block(out, args.grains, args.tiles_high, args.rolling,
                                                         args.sleep == "on")
    phases = {"settling": sum(stages.values())}
    write_csv(out / "grains.csv", settled)
    sc = write_scene(out / "scene.toml", raw, "grains.csv")
    n, d = len(settled), 2.0 * float(np.mean(settled.r))
    print(f"scene: {n} grains, {across} x {args.tiles_high} tiles (block {W:.2f} m wide, {H:.3f} m high, "
          f"a = {H / W:.3f}), rolling {args.rolling}, sleep {args.sleep}, frames every {FRAME_EVERY} s", flush=True)
    print(f"settling: {phases['settling'] / 60:.1f} min (" + ", ".join(f"{k} {v / 60:.1f} min" for k, v in stages.items())
          + f"; {n} grains at rest)", flush=True)

    sim = Simulation(sc, settled)
    memory = sim.memory_bytes() / sim.n
    timeline = Timeline(sim, sc, start, args.budget_min * 60.0, d)

    class Writer(RunWriter):
        def frame(self, t_, particles, ids, extra=None):
            super().frame(t_, particles, ids, extra)
            timeline.look(t_, particles)

    t = time.perf_counter()
    stopped = ""
    try:
        info = run_simulation(sc, settled, Writer(out / "run", sc, "ref", "bench", 1), progress=False, sim=sim)
    except OverBudget as exc:           # a signal (the user's stop) is not the budget: it ends the benchmark
        stopped, info = str(exc), {"steps": sim.steps, "simulated_time": sim.t, "stop": "budget"}
    run_s = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / n
    i = timeline.flow_end() if not stopped else None
    rows = timeline.rows
    if i is not None:
        phases["flow"] = rows[i][1] - (t - start)
        phases["rest"] = run_s - phases["flow"]
    else:
        phases["flow (not over)"] = run_s
    total = time.perf_counter() - start
    print(f"\nat end: {load()}")
    print(f"grains: {n}; steps: {info['steps']} run (dt {sim.dt:.3g} s), to t = {info['simulated_time']:.3g} s "
          f"({info.get('stop')}){'; ' + stopped if stopped else ''}")
    for name, s in phases.items():
        print(f"  {name}: {s / 60:.1f} min")
    if n < TARGET_GRAINS:
        verdict = f"the bar of {TARGET_MIN:g} min is for {TARGET_GRAINS:.0e} grains: not judged at {n}"
    else:
        verdict = f"target <= {TARGET_MIN:g} min: {'met' if total <= TARGET_MIN * 60 and not stopped else 'NOT met'}"
    print(f"whole benchmark: {total / 60:.1f} min ({verdict})")
    if i is not None:
        print(f"the flow was over at t = {rows[i][0]:.2f} s (front {rows[i][2]:.4f} m, "
              f"{(rows[i][2] - W) / H:.2f} H past the gate)")
    sl = info.get("sleep") or {}
    if sl:
        print(f"sleep: {sl.get('full_steps')} full steps of {sl.get('of_steps')}, "
              f"{sl.get('asleep_at_end')} of {n} asleep at the end")
    print(f"memory: the simulation's arrays {memory:.0f} B a grain (target <= {TARGET_BYTES}); the process's peak "
          f"resident size {rss:.0f} B a grain")
    steps_all = info["steps"]
    if args.liggghts_steps > 0:
        lig = liggghts_window(out, raw, args.liggghts_steps, sim.dt)
        if "loop_s" in lig:
            per = lig["loop_s"] / lig["steps"]
            print(f"LIGGGHTS ({lig['version']}, -np 1): {lig['steps']} steps from the settled grains in "
                  f"{lig['loop_s']:.1f} s ({n * lig['steps'] / lig['loop_s']:.3g} particle-steps/s); the reference's "
                  f"{steps_all} run steps at that cost: {per * steps_all / 3600:.2f} h (its own settling not included)")
        else:
            print(f"LIGGGHTS: {lig.get('absent') or lig.get('failed')}")
    record = {"grains": n, "tiles": [across, args.tiles_high], "phases_s": phases, "total_s": total,
              "stopped": stopped, "steps": steps_all, "dt": sim.dt, "memory_bytes_per_grain": memory,
              "peak_rss_bytes_per_grain": rss, "frames": rows, "sleep": sl, "rolling": args.rolling}
    (out / "million.json").write_text(json.dumps(record, indent=2))
    print(f"(details: {out / 'million.json'}; the run: {out / 'run'})")
    return 0 if not stopped else 2


if __name__ == "__main__":
    sys.exit(main())
