"""The ``runout`` command: one module per subcommand, each with ``add(subparsers)`` and ``main(args)``."""
from __future__ import annotations

import argparse
import importlib
import sys

from ..engines.launch import Interrupted
from ..errors import RunoutError
from .common import EXIT_ERROR, EXIT_INTERRUPTED, exit_table

COMMANDS = ("new", "check", "build", "emit", "run", "importcase", "compare", "animate", "sweep", "validate", "calibrate")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="runout", description="Granular runout with DEM: one scene, four engines "
                                "(reference 2D DEM, YADE, LIGGGHTS, LAMMPS).", epilog=exit_table(),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    from .. import __version__

    p.add_argument("--version", action="version", version=f"runout {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"{__name__}.{name}").add(sub)
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RunoutError as exc:
        print(f"runout {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as exc:  # the file system said no (full, read-only, a name too long): say where, no traceback
        from ..errors import disk_full_advice, shown

        where = f" ({shown(exc.filename)})" if exc.filename else ""
        full = f": {disk_full_advice(exc)}" if disk_full_advice(exc) else ""
        print(f"runout {args.command}: error: {exc.strerror or exc}{where}{full}", file=sys.stderr)
        return EXIT_ERROR
    except MemoryError:
        print(f"runout {args.command}: error: out of memory (`runout check` estimates what a scene needs)",
              file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Interrupted) as exc:
        why = str(exc) if isinstance(exc, Interrupted) else "SIGINT"
        # a note the run left (where its checkpoint is, and how to go on from it)
        note = getattr(exc, "note", None)
        print(f"runout {args.command}: interrupted ({why}); the engine was stopped" + (f"; {note}" if note else ""),
              file=sys.stderr)
        return EXIT_INTERRUPTED
