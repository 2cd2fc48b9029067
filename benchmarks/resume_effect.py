"""Does a run resumed from the engine's restart file give the same answers as a run never stopped?

    python benchmarks/resume_effect.py [--engine liggghts] [--scene column-collapse] [--seeds 10] [-o DIR]
    python benchmarks/resume_effect.py --engine yade [--yade-model native] ...

For each packing seed it runs the scene twice with `runout run --engine ENGINE`: once to its end,
and once stopped by SIGINT as soon as its first restart is kept (its checkpoint.npz) and then
resumed with `--resume`. The two sets, the same packings, are then judged by `runout compare`
(paired: every verdict is on the differences within a packing), and the headline verdicts are
printed. A resumed run is not bit for bit the never-stopped one (the engine re-neighbours at the
restart, and the flow is chaotic), so the question is statistical: equivalent within the metrics'
tolerances, or a difference, or inconclusive with the packings that would settle it.

YADE's resumed run is the never-stopped one bit for bit (its runner loads each restart back as it goes
on), so there the question is another: do those loads change the answer? With ``--engine yade`` the two
sets are runs with restarts (the default) and runs with ``--no-yade-restarts``, each to its end.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from toolkit import checkpoint  # noqa: E402


def runout(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "toolkit", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


def whole(scene, engine, seed, out, *flags):
    p = runout("run", scene, "--engine", engine, "--seed", seed, "-o", out, "--no-progress", *flags)
    text = p.communicate()[0]
    if p.returncode != 0:
        raise SystemExit(f"seed {seed}: the whole run failed:\n{text[-2000:]}")


def stopped_and_resumed(scene, engine, seed, out) -> int:
    """Returns the step the run was resumed from."""
    p = runout("run", scene, "--engine", engine, "--seed", seed, "-o", out, "--no-progress")
    while not (Path(out) / checkpoint.NAME).is_file() and p.poll() is None:
        time.sleep(0.01)
    if p.poll() is not None:
        raise SystemExit(f"seed {seed}: the run ended before its first restart:\n{p.communicate()[0][-2000:]}")
    time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    p.communicate()
    q = runout("run", scene, "--engine", engine, "--seed", seed, "-o", out, "--no-progress", "--resume")
    text = q.communicate()[0]
    if q.returncode != 0:
        raise SystemExit(f"seed {seed}: the resumed run failed:\n{text[-2000:]}")
    return json.loads((Path(out) / "result.json").read_text())["resumed"][0]["step"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--engine", default="liggghts")
    ap.add_argument("--scene", default="column-collapse", help="a template name or a scene file")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--yade-model", default="native", choices=("exact", "native"))
    ap.add_argument("-o", "--out", default=None, help="folder for the runs and the report (default: a temporary one)")
    args = ap.parse_args(argv)
    scene = Path(args.scene) if args.scene.endswith(".toml") else ROOT / "toolkit" / "templates" / args.scene / "scene.toml"
    out = Path(args.out or tempfile.mkdtemp(prefix="resume-effect-"))
    yade = args.engine == "yade"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; engine {args.engine}"
          f"{f' ({args.yade_model})' if yade else ''}; scene {scene.parent.name}; {args.seeds} packings", flush=True)
    print(f"runs in {out}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    seeds = range(1, args.seeds + 1)
    if yade:
        model = ("--yade-model", args.yade_model)
        for s in seeds:
            whole(scene, "yade", s, out / "whole" / f"seed-{s}", "--no-yade-restarts", *model)
        with ThreadPoolExecutor(max_workers=2) as pool:
            list(pool.map(lambda s: whole(scene, "yade", s, out / "resumed" / f"seed-{s}", *model), seeds))
        print(f"without and with restarts loaded back ({time.perf_counter() - t0:.0f} s)", flush=True)
        report(out, "no-restarts", "restarts")
        return
    # packings settle once (their cache), before the two kinds of run ask for them side by side
    for s in seeds:
        whole(scene, args.engine, s, out / "whole" / f"seed-{s}")
    with ThreadPoolExecutor(max_workers=2) as pool:
        steps = list(pool.map(lambda s: stopped_and_resumed(scene, args.engine, s, out / "resumed" / f"seed-{s}"), seeds))
    print(f"resumed from steps {', '.join(map(str, steps))} ({time.perf_counter() - t0:.0f} s)", flush=True)
    report(out, "never-stopped", "resumed")


def report(out: Path, first: str, second: str):
    """`runout compare` of OUT/whole (``first``) and OUT/resumed (``second``), paired, as a table."""
    rep = out / "report"
    c = subprocess.run([sys.executable, "-m", "toolkit", "compare", f"{first}={out / 'whole'}",
                        f"{second}={out / 'resumed'}", "-o", rep], capture_output=True, text=True)
    if c.returncode not in (0, 3):
        raise SystemExit(c.stdout + c.stderr)
    doc = json.loads((rep / "metrics.json").read_text())
    pair = doc["verdicts"][0]
    print(f"{'paired' if pair['paired'] else 'unpaired'}, {pair['reference']} against {pair['group']}")
    print(f"{'metric':<22} {'family':<9} {first:>13} {second:>10}  {'difference [95 % CI]':<30} verdict")
    for v in sorted(pair["rows"], key=lambda v: v.get("family") != "headline"):
        lo, hi = v["interval"]
        print(f"{v['metric']:<22} {v.get('family', ''):<9} {v['mean_a']:>13.5g} {v['mean_b']:>10.5g}  "
              f"{v['difference']:+.3g} [{lo:+.3g}, {hi:+.3g}]{'':<8} {v['verdict']}")
    print(f"report: {rep / 'report.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
