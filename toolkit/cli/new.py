"""``runout new TEMPLATE DIR``: write a ready scene."""
from __future__ import annotations

from pathlib import Path

from .. import fileio, templates
from ..errors import RunoutError


def add(sub):
    p = sub.add_parser("new", help="write a ready scene from a template",
                       description=f"Templates: {', '.join(templates.names())}.")
    p.add_argument("template", choices=templates.names(), metavar="TEMPLATE",
                   help=f"one of: {', '.join(templates.names())}")
    p.add_argument("dir", help="folder to create (scene.toml is written inside)")
    p.add_argument("--force", action="store_true", help="overwrite an existing scene.toml")
    p.set_defaults(func=main)


def main(args):
    src = templates.path(args.template).parent
    out = Path(args.dir)
    if (out / "scene.toml").exists() and not args.force:
        raise RunoutError(f"{out / 'scene.toml'} exists (use --force to overwrite)")
    files = [f for f in sorted(src.iterdir()) if f.is_file() and f.suffix in (".toml", ".csv")]
    if out.is_symlink():
        raise RunoutError(f"{out}: is a symbolic link; runout new writes into a real folder")
    for f in files:
        dest = out / f.name
        if dest.is_symlink() or (dest.exists() and not dest.is_file()):
            # --force overwrites a scene, never the file a link points to
            raise RunoutError(f"{dest}: is {'a symbolic link' if dest.is_symlink() else 'not a file'}; "
                              "not overwritten (move it away)")
    out.mkdir(parents=True, exist_ok=True)
    for f in files:
        fileio.atomic_write_bytes(out / f.name, f.read_bytes())
    print(f"wrote {out / 'scene.toml'} ({args.template}); next: runout check {out / 'scene.toml'}")
