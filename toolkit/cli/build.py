"""``runout build SCENE -o OUT``: geometry (segments CSV, STL), the packing (CSV, VTU), a PNG."""
from __future__ import annotations

from pathlib import Path

from .. import packing, particles
from ..geometry import build, write_stl
from ..plot import scene_png
from ..engines.codegen import deck_ids
from ..fileio import atomic_write_text
from ..runfolder import RunFolder
from . import common
from .common import load_scene, progress_flag


def add(sub):
    p = sub.add_parser("build", help="write the scene's geometry, packing and a picture")
    p.add_argument("scene")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument("--seed", type=common.seed, default=None, help="packing seed (default: packing.seed)")
    p.add_argument("--use-nonempty", action="store_true",
                   help="write into a non-empty folder runout did not create (its files are kept untouched)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=main)


# what a build folder holds (toolkit.runfolder): a manifest that lists another name is refused
BUILD_FILES = ("geometry/segments.csv", "geometry/*.stl", "packing.csv", "packing.vtu", "scene.png")


def main(args):
    sc = load_scene(args.scene)
    out = Path(args.out)
    common.preflight(sc, [out], args.seed, runs=False)  # writable folders before settling
    with RunFolder(out, BUILD_FILES, allow_foreign=args.use_nonempty, what="build folder"):
        return _build(sc, out, args)


def _build(sc, out, args):
    geo = build(sc)
    atomic_write_text(out / "geometry" / "segments.csv", geo.to_csv())
    z_half = 2.0 * (sc.packing.rmax or 0.01)
    write_stl(out / "geometry" / "walls.stl", geo, range(geo.n_segments), z_half)
    ids = deck_ids(geo.owners)      # file names are derived ids, never the scene's strings
    for owner in geo.owners:
        write_stl(out / "geometry" / f"{ids[owner]}.stl", geo, geo.segments_of(owner), z_half)
    if sc.packing.settle and sc.packing.file is None:
        print("settling the packing under gravity (cached for later runs)...")
    parts = packing.initial(sc, args.seed, progress=progress_flag(args))
    particles.write_csv(out / "packing.csv", parts)
    particles.write_particles_vtu(out / "packing.vtu", parts)
    scene_png(out / "scene.png", sc, geo, parts)
    for w in packing.check_warnings(sc, parts, geo):
        print(f"warning: {w}")
    print(f"wrote {out}/geometry/segments.csv, {out}/geometry/*.stl ({geo.n_segments} segments), "
          f"{out}/packing.csv and packing.vtu ({len(parts)} particles), {out}/scene.png")
    return 0
