"""Pictures of a scene: slope, walls and particles (matplotlib, Agg, PNG)."""
from __future__ import annotations

import numpy as np


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_scene(ax, geometry, particles=None, color=None, cmap="viridis", released=()):
    """Segments as lines (the gate dashed once released), particles as true-size circles."""
    from matplotlib.collections import EllipseCollection

    for k, owner in enumerate(geometry.owners):
        idx = np.flatnonzero(geometry.seg_owner == k)
        if len(idx) == 0:
            continue
        s = geometry.seg[idx]
        xs = np.concatenate([s[:, 0], s[-1:, 2]])
        ys = np.concatenate([s[:, 1], s[-1:, 3]])
        ax.plot(xs, ys, "--" if owner in released else "-", color="0.2", lw=1.2, zorder=3)
    base = getattr(geometry, "base", None)
    if base is not None and len(base):
        # a rough base's fixed grains: grey, true size, under the walls' lines
        db = 2 * np.asarray(base.r)
        ax.add_collection(EllipseCollection(db, db, np.zeros_like(db), units="xy",
                                            offsets=np.stack([base.x, base.y], axis=1),
                                            offset_transform=ax.transData, facecolors="0.55", linewidths=0,
                                            zorder=2))
    if particles is not None and len(particles):
        d = 2 * np.asarray(particles.r)
        col = EllipseCollection(d, d, np.zeros_like(d), units="xy",
                                offsets=np.stack([particles.x, particles.y], axis=1),
                                offset_transform=ax.transData, cmap=cmap, linewidths=0)
        col.set_array(np.asarray(particles.r if color is None else color))
        ax.add_collection(col)
        return col
    return None


def scene_png(path, scene, geometry, particles, title=None):
    plt = _mpl()
    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    w = 10.0
    h = max(2.5, min(8.0, w * (ymax - ymin) / (xmax - xmin)))
    fig, ax = plt.subplots(figsize=(w, h), dpi=120)
    col = draw_scene(ax, geometry, particles)
    if col is not None:
        fig.colorbar(col, ax=ax, label="radius (m)", shrink=0.8)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    nb = len(getattr(geometry, "base", ()))
    ax.set_title(title or f"{scene.name}: {len(particles)} particles, {geometry.n_segments} segments"
                 + (f", {nb} fixed grains of a rough base (grey)" if nb else ""))
    fig.tight_layout()
    from .fileio import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
