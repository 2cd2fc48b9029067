"""A fourth engine in one module, for the test that adding an engine needs nothing else.

It is an external program like YADE or LIGGGHTS: ``write`` puts the grains into ``case/grains.json``;
the program is this very file run by the current Python, which "simulates" by keeping every grain where
it is (a packing at rest stays at rest), printing progress lines and writing one frame and a summary.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def _engine():
    from toolkit.engines.base import ExternalEngine, Outcome, RunOption, stop_message
    from toolkit.engines.launch import Program
    from toolkit.fileio import atomic_write_text
    from toolkit.particles import Particles

    class Fake(ExternalEngine):
        name = "fake"
        inputs_folder = "fake_inputs"
        inputs_title = "Fake cases"
        rerun = "cd {dir} && python fake_engine.py {input}"
        options = ("speed",)
        case_files = ("grains.json", "out/final.json")    # what it writes (toolkit.runfolder's lists)
        option_specs = (RunOption("speed", "--fake-speed", "count", "how fast the fake engine pretends to be"),)
        program = Program("fake", "RUNOUT_FAKE", (Path(sys.executable).name,), "it is Python",
                          ("--version",), lambda text: "fake 1.0")

        def write(self, scene, particles, case_dir, seed):
            case = Path(case_dir)
            data = {"x": list(map(float, particles.x)), "y": list(map(float, particles.y)),
                    "r": list(map(float, particles.r)), "duration": scene.run.duration}
            atomic_write_text(case / "grains.json", json.dumps(data) + "\n")
            return case / "grains.json"

        def engine_dirs(self):
            return ("out",)

        def command(self, exe, script, options):
            return [sys.executable, __file__, script.name]

        def parse_line(self, state, line):
            if line.startswith("FAKE t="):
                return float(line.split("=")[1]), 1.0
            return None

        def read(self, scene, case, state, launched, writer):
            failure = launched.failure("fake")
            if failure:
                return Outcome("failed", "failed", failure)
            out = json.loads((case / "out" / "final.json").read_text())
            p = Particles.at_rest(out["x"], out["y"], out["r"])
            import numpy as np

            ids = np.arange(len(p))
            writer.frame(0.0, p, ids)
            return Outcome("ok", "at_rest", stop_message(scene, "at_rest"), final=(p, ids),
                           fields=dict(steps=1, simulated_time=out["t"]))

    return Fake()


if __name__ == "__main__":      # the "engine program": run in the case folder
    grains = json.loads(Path(sys.argv[1]).read_text())
    print("FAKE t=0.0", flush=True)
    Path("out").mkdir(exist_ok=True)
    Path("out/final.json").write_text(json.dumps(dict(grains, t=0.001)))
    print("FAKE t=0.001", flush=True)
else:
    ENGINE = _engine()
