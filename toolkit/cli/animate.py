"""``runout animate RUN_DIR -o flow.gif [--color speed|radius] [--fps N] [--scene SCENE]``: a GIF of a
run's frames for teaching, particles coloured by speed or radius, with the slope and walls drawn.

The walls come from ``--scene``, else from the scene's keys in result.json (``scene_raw``) or a
``scene.toml`` in the run folder, else from a ``segments.csv`` (or ``geometry/segments.csv``) there;
without any of them only the particles are drawn."""
from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from .. import results
from ..errors import RunoutError
from . import common


def add(sub):
    p = sub.add_parser("animate", help="animate a run's frames as a GIF (particles coloured by speed or radius)")
    p.add_argument("run", metavar="RUN_DIR")
    p.add_argument("-o", "--out", required=True, help="the GIF to write, e.g. flow.gif")
    p.add_argument("--color", choices=("speed", "radius"), default="speed")
    p.add_argument("--fps", type=common.positive_number(100.0), default=10.0, help="frames per second of the GIF")
    p.add_argument("--width", type=common.positive_number(8000.0), default=1200.0, metavar="PX",
                   help="the GIF's width in pixels (default 1200)")
    p.add_argument("--crop", choices=("grains", "walls"), default="grains",
                   help="the view: the grains' extent over every frame (default), or every wall as well")
    p.add_argument("--dpi", type=common.positive_number(1000.0), default=None, help="dots per inch (overrides --width)")
    p.add_argument("--scene", default=None, help="scene file to draw the walls from")
    p.add_argument("--force", action="store_true", help="replace the GIF if it exists")
    p.set_defaults(func=main)


def walls(res, scene_path=None):
    """(segments (S, 4) m, dashed flags (S,)) of the run's walls; the released gate is dashed."""
    from .. import compare
    from .. import scene as scene_mod
    from ..geometry import build

    sc = scene_mod.load(scene_path) if scene_path else compare._scene_from_raw(compare.scene_raw(res), res.path)
    if sc is not None:
        geo = build(sc)
        gate = sc.release.wall if sc.release.kind == "gate" else None
        dashed = np.array([geo.owners[o] == gate for o in geo.seg_owner], dtype=bool)
        return geo.seg, dashed
    for name in ("segments.csv", "geometry/segments.csv"):
        f = res.path / name
        if f.is_file():
            with open(f, newline="") as fh:
                rows = list(csv.DictReader(fh))
            seg = np.array([[float(r[k]) for k in ("x0", "y0", "x1", "y1")] for r in rows]).reshape(-1, 4)
            return seg, np.zeros(len(seg), dtype=bool)
    return np.zeros((0, 4)), np.zeros(0, dtype=bool)


FIG_INCHES = 9.2      # the figure's width: 8 in of axes and 1.2 of colour bar


def view_box(frames, seg, crop: str = "grains") -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) m of the view: the grains' extent over every frame, widened by 5 %
    and a largest radius (``crop="grains"``: a slope tens of times the flow's size would shrink
    millimetre grains to a pixel), or that and every wall (``"walls"``)."""
    live = [p for _, p, _ in frames if len(p)]
    rmax = max(float(p.r.max()) for p in live) if live else 0.0
    xs = np.concatenate([p.x for p in live] or [np.zeros(0)])
    ys = np.concatenate([p.y for p in live] or [np.zeros(0)])
    if crop == "walls" or not len(xs):
        xs = np.concatenate([xs, seg[:, 0], seg[:, 2]])
        ys = np.concatenate([ys, seg[:, 1], seg[:, 3]])
    if not len(xs):
        return -1.0, 1.0, -1.0, 1.0
    x0, x1, y0, y1 = float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())
    mx, my = 0.05 * (x1 - x0) + rmax, 0.05 * (y1 - y0) + rmax
    if crop == "grains" and len(seg):      # the bed under the grains stays in view
        my = max(my, 2.0 * rmax)
    return x0 - mx, x1 + mx, y0 - my, y1 + my


def animate(run_dir, out, color="speed", fps=10.0, dpi=None, scene_path=None, width: float = 1200.0,
            crop: str = "grains") -> Path:
    """Write the GIF ``out`` of the run's frames, ``width`` pixels wide (or at ``dpi``), the view
    cropped to the grains or to the walls (:func:`view_box`); returns its path. Radii in mm."""
    from matplotlib.animation import PillowWriter
    from matplotlib.collections import EllipseCollection, LineCollection

    from ..plot import _mpl

    plt = _mpl()
    res = results.read(run_dir)
    if not res.frames:
        raise RunoutError(f"{run_dir}: no frames (frames.pvd lists none) to animate")
    frames = [(t, *results.read_frame(p)) for t, p in res.frames]
    seg, dashed = walls(res, scene_path)
    rmax = max((float(p.r.max()) for _, p, _ in frames if len(p)), default=0.0)
    xmin, xmax, ymin, ymax = view_box(frames, seg, crop)
    if color == "speed":
        vmax = max((float(np.percentile(np.hypot(p.vx, p.vy), 99)) for _, p, _ in frames if len(p)), default=0.0) or 1.0
        vmin, label = 0.0, "speed (m/s)"
    else:
        vmin = 1e3 * min((float(p.r.min()) for _, p, _ in frames if len(p)), default=0.0)
        vmax, label = max(1e3 * rmax, vmin * 1.0001, 1e-9), "radius (mm)"
    w = FIG_INCHES - 1.2
    h = float(np.clip(w * (ymax - ymin) / (xmax - xmin), 1.5, 6.0)) + 0.8
    dpi = float(dpi) if dpi is not None else float(width) / FIG_INCHES
    fig, ax = plt.subplots(figsize=(FIG_INCHES, h), dpi=dpi)
    if len(seg):
        lines = seg.reshape(-1, 2, 2)
        ax.add_collection(LineCollection(lines[~dashed], colors="0.2", linewidths=1.2, zorder=3))
        if dashed.any():
            ax.add_collection(LineCollection(lines[dashed], colors="0.5", linewidths=1.0, linestyles="--", zorder=3))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(vmin, vmax))
    fig.colorbar(sm, ax=ax, label=label, shrink=0.8)
    ax.set_title("t = 0 s", fontsize=9)     # the frames' titles get their room in the layout
    fig.tight_layout()
    fig.set_size_inches(FIG_INCHES, h)      # tight_layout keeps the size; the pixels are width exactly
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.part{out.suffix or '.gif'}")
    writer = PillowWriter(fps=fps)
    col = None
    try:
        with writer.saving(fig, str(tmp), dpi):
            for t, p, _ in frames:
                if col is not None:
                    col.remove()
                d = 2 * p.r
                col = EllipseCollection(d, d, np.zeros_like(d), units="xy", offsets=np.stack([p.x, p.y], axis=1),
                                        offset_transform=ax.transData, cmap="viridis", norm=sm.norm, linewidths=0)
                col.set_array(np.hypot(p.vx, p.vy) if color == "speed" else 1e3 * p.r)
                ax.add_collection(col)
                ax.set_title(f"{res.info.get('scene', '')} ({res.engine}, seed {res.info.get('seed')}): "
                             f"t = {t:.3f} s", fontsize=9)
                writer.grab_frame()
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return out


def main(args):
    common.output_file(args.out, args.force, "GIF")
    out = animate(args.run, args.out, color=args.color, fps=args.fps, dpi=args.dpi, scene_path=args.scene,
                  width=args.width, crop=args.crop)
    print(f"animation: {out}")
    return 0
