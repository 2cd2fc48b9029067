"""Where a file came from: the runout version, the command, the machine; and the format of each file
runout writes for other programs to read back (result.json, metrics.json).

Every result.json, metrics.json and report.md carries :func:`here` so a number can be traced to the
code and the command that made it; an engine's own version and model sit beside it in result.json.
"""
from __future__ import annotations

import os
import platform
import shlex
import sys

# bumped when a field changes meaning or goes: a reader can refuse or adapt to what it does not know
RESULT_FORMAT = "runout-result 1"
METRICS_FORMAT = "runout-metrics 1"


def command() -> str:
    """The command line of this process as a shell would read it: ``runout ...`` for the console
    command and ``python -m toolkit``; the script's name otherwise (a test, a user's script)."""
    argv = list(sys.argv)
    if not argv:
        return ""
    head = os.path.basename(argv[0])
    if head in ("runout", "__main__.py"):
        head = "runout"
    return shlex.join([head] + argv[1:])


def here() -> dict:
    """runout's version, this process's command, Python and the platform (strings)."""
    from . import __version__

    return {"runout_version": __version__, "command": command(),
            "python": platform.python_version(), "platform": platform.platform(),
            "machine": platform.machine(), "cpus": os.cpu_count() or 1}


def engine_label(engine: str, model: str | None) -> str:
    """An engine with its model when it has several (``yade exact``, ``yade native``)."""
    return f"{engine} {model}" if model else engine


def run_model(info: dict) -> str | None:
    """The model a result.json's engine ran (None where the engine has one)."""
    model = info.get("engine_model") or info.get("yade_model")
    return str(model) if model else None
