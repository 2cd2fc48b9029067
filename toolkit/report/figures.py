"""The comparison's PNG figures: runout per group, deposit profiles, mass distributions along the path,
kinetic energy, fronts against time, velocity profiles (matplotlib, through :mod:`toolkit.plot`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import fileio
from .. import metrics as M


# ----------------------------------------------------------------------------------------------
# figures

SEEDS_SHOWN = 3     # packings per group in final_positions.png (a row per group)


def _colors(names):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return {g: cmap(i % 10) for i, g in enumerate(names)}


def comparison_figures(report_dir: Path, groups: dict, ref: str) -> dict:
    from ..plot import _mpl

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

    # final positions: a row per group, a panel per packing (its first SEEDS_SHOWN), radius in mm
    from .. import geometry as geometry_mod
    from ..plot import draw_scene

    shown = [(g, with_deposit[g][:SEEDS_SHOWN]) for g in names if with_deposit[g]]
    if not shown:
        return out
    every = [rm for _, rms in shown for rm in rms]
    xs = np.concatenate([rm.final.x for rm in every])
    ys = np.concatenate([rm.final.y for rm in every])
    rs = np.concatenate([rm.final.r for rm in every])
    xmin, xmax = float((xs - rs).min()), float((xs + rs).max())
    ymin, ymax = float((ys - rs).min()), float((ys + rs).max())
    padx, pady = 0.05 * (xmax - xmin), 0.15 * (ymax - ymin) + 1e-9
    aspect = (ymax - ymin + 2 * pady) / (xmax - xmin + 2 * padx)
    cols = max(len(rms) for _, rms in shown)
    w_panel = min(10.0 / cols, 5.4 / max(aspect, 1e-3))     # a panel at most 10/cols wide and 5.4 tall
    h_panel = float(np.clip(w_panel * aspect, 1.0, 6.0)) + 0.6
    fig, axes = plt.subplots(len(shown), cols, figsize=(w_panel * cols + 1.4, h_panel * len(shown)), dpi=110,
                             squeeze=False)
    rmin, rmax = 1e3 * float(rs.min()), 1e3 * float(rs.max())
    last = None
    for row, (g, rms) in enumerate(shown):
        for col in range(cols):
            ax = axes[row, col]
            if col >= len(rms):
                ax.set_axis_off()
                continue
            rm = rms[col]
            if rm.scene is not None:
                geo = geometry_mod.build(rm.scene)
                rel = (rm.scene.release.wall,) if rm.scene.release.kind == "gate" else ()
                coll = draw_scene(ax, geo, rm.final, released=rel)
            else:
                from matplotlib.collections import EllipseCollection

                d = 2 * rm.final.r
                coll = EllipseCollection(d, d, np.zeros_like(d), units="xy",
                                         offsets=np.stack([rm.final.x, rm.final.y], axis=1),
                                         offset_transform=ax.transData, cmap="viridis", linewidths=0)
                ax.add_collection(coll)
            if coll is not None:
                coll.set_array(1e3 * rm.final.r)
                coll.set_clim(rmin, rmax if rmax > rmin else rmin * 1.0001)
                last = coll
            ax.set_xlim(xmin - padx, xmax + padx)
            ax.set_ylim(ymin - pady, ymax + pady)
            ax.set_aspect("equal")
            ax.set_title(f"{g}: seed {rm.seed}", fontsize=8)
            ax.tick_params(labelsize=7)
            if col == 0:
                ax.set_ylabel("y (m)", fontsize=8)
            if row == len(shown) - 1:
                ax.set_xlabel("x (m)", fontsize=8)
    if last is not None:
        fig.colorbar(last, ax=list(axes.ravel()), label="radius (mm)", shrink=min(0.8, 2.5 / len(shown)),
                     fraction=0.04)
    save(fig, "final_positions.png", "Final positions coloured by radius")
    return out
