"""The reference 2D DEM as an engine: it runs in-process, so it has no input files to write."""
from __future__ import annotations

from .. import __version__
from ..errors import EngineError

NAME = "ref"


def unavailable():
    return None


def version() -> str:
    return f"runout-ref {__version__}"


def differences(scene) -> list[str]:
    return []  # the reference defines the model


def write(scene, particles, case_dir, seed):
    raise EngineError("the reference DEM runs in-process and has no input files; "
                      "use `runout run SCENE --engine ref`")


def run(scene, particles, out_dir, seed, progress=True, **options) -> dict:
    from ..dem.solver import Simulation

    return Simulation(scene, particles).run(out_dir, progress=progress, seed=seed)
