"""No scene string reaches an engine as code: every string field, hundreds of hostile strings, every engine.

The scene loader refuses most of these strings already (ids have a safe character set); these tests go
below it, putting the strings straight into the Scene, so the writers' own escaping is what is checked.
"""
from __future__ import annotations

import ast
import dataclasses
import json
import subprocess

import pytest

from toolkit import engines
from toolkit.engines import codegen
from toolkit.engines import yade as yade_module
from toolkit.engines.liggghts import case as lcase
from toolkit.geometry import build
from toolkit.particles import Particles
import adversarial
from conftest import write_scene

SCENE = """
[scene]
name = "safe"
gravity = [0.0, -9.81]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
[[slope]]
id = "slope"
kind = "polyline"
points = [[-0.01, 0.0], [0.01, 0.0]]
[[wall]]
id = "gate"
points = [[0.005, 0.0], [0.005, 0.01]]
[packing]
file = "particles.csv"
[release]
kind = "gate"
wall = "gate"
[domain]
bounds = [[-0.02, -0.01], [0.02, 0.02]]
[run]
duration = 0.0005
output_interval = 0.0005
"""


def hostile_strings() -> list[str]:
    """The shared hostile strings (every control and separator character, line continuations, quotes,
    comment and variable markers, escapes, very long and non-ASCII text), and the deck's own keywords."""
    # a lone surrogate cannot come from a TOML file (or pass the loader): codegen refuses it outright
    return [s for s in adversarial.strings() if _encodable(s)] + ["shell touch pwned", "python x input 1 format f file pwned.py",
                                    "include /etc/passwd", "jump SELF", "x &", "x\\"]


def _encodable(s: str) -> bool:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        with pytest.raises(ValueError):
            codegen.json_text(s)
        return False
    return True


def test_there_are_enough_hostile_strings():
    assert len(set(hostile_strings())) >= 200


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    folder = tmp_path_factory.mktemp("safe")
    sc = write_scene(folder, SCENE, [(0.0, 0.0015, 0.001), (-0.004, 0.0015, 0.001)])
    parts = Particles.at_rest([0.0, -0.004], [0.0015, 0.0015], [0.001, 0.001])
    return sc, parts


FIELDS = ("scene.name", "slope.id", "wall.id")


def _with(sc, field, s):
    """The scene with one string field set to ``s`` (below validation; the gate follows its wall)."""
    if field == "scene.name":
        return dataclasses.replace(sc, name=s)
    if field == "slope.id":
        return dataclasses.replace(sc, slope=[dataclasses.replace(sc.slope[0], id=s)])
    return dataclasses.replace(sc, walls=[dataclasses.replace(sc.walls[0], id=s)],
                               release=dataclasses.replace(sc.release, wall=s))


def _deck_texts(sc, parts):
    geo = build(sc)
    pl = lcase.plan(sc, parts)
    texts = [lcase.input_text(sc, pl, geo, 1), lcase.data_text(sc, parts, pl, 1),
             lcase.properties_text(sc, pl, geo), lcase.readme_text(lcase.DECK)]
    return texts, pl.ids


def _normal(texts, ids):
    """The deck with its derived wall ids replaced by their positions: what a string may change."""
    joined = "\n".join(texts)
    for k, (name, ident) in enumerate(sorted(ids.items(), key=lambda kv: -len(kv[1]))):
        joined = joined.replace(ident, f"@ID{list(ids).index(name)}@")
    return joined


@pytest.mark.parametrize("field", FIELDS)
def test_no_scene_string_reaches_a_lammps_family_deck(base, field):
    # LIGGGHTS and LAMMPS join '&' lines before stripping comments and can run `shell`/`python`:
    # the deck must not depend on the string at all, beyond the derived [A-Za-z0-9_] ids
    sc, parts = base
    if field != "scene.name" and not sc.slope:
        pytest.skip("no slope")
    ref_texts, ref_ids = _deck_texts(_with(sc, field, "plain"), parts)
    want = _normal(ref_texts, ref_ids)
    for s in hostile_strings():
        if field != "scene.name" and s == "":
            continue
        texts, ids = _deck_texts(_with(sc, field, s), parts)
        assert all(codegen.is_deck_id(i) for i in ids.values())
        assert _normal(texts, ids) == want, f"the deck changed with {s!r}"
        assert all(t.isascii() for t in texts)


@pytest.mark.parametrize("field", FIELDS)
def test_no_scene_string_reaches_yade_as_code(base, field, tmp_path):
    # YADE runs the same runners for every scene: a scene's strings reach it only as JSON data, ASCII,
    # that reads back to the string itself
    sc, parts = base
    runners = yade_module.runner_files()
    for k, s in enumerate(hostile_strings()):
        if field != "scene.name" and s == "":
            continue
        case = tmp_path / f"c{k}"
        yade_module.write(_with(sc, field, s), parts, case, 1)
        assert {name: (case / name).read_text() for name in runners} == runners
        text = (case / "parameters.json").read_text()
        assert text.isascii()
        scene = json.loads(text)["scene"]
        if field == "scene.name":
            assert scene["NAME"] == s
        else:
            assert s in scene["WALL_NAMES"]
    for name, text in runners.items():
        ast.parse(text)       # and the runners are Python


WORST = ["x\nshell touch pwned\n#", "x &\nshell touch pwned", "x\rimport os; os.system('touch pwned')\r#",
         "x\u2028import os\u2028#", "'''\nimport os\n'''", "$(touch pwned)"]


def _all_fields(sc, s, k):
    sc = _with(sc, "scene.name", s)
    sc = _with(sc, "slope.id", f"{s}-slope{k}")
    return _with(sc, "wall.id", f"{s}-gate{k}")


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_real_engines_read_hostile_cases_without_running_them(tmp_path, base, engine):
    # the engine itself reads and runs each case (a few steps): nothing appears outside the case folder
    why = engines.unavailable(engine)
    if why:
        pytest.skip(f"engine '{engine}' not available: {why}")
    sc, parts = base
    eng = engines.get(engine)
    for k, s in enumerate(WORST):
        scratch = tmp_path / f"scratch{k}"
        case = scratch / "case"
        script = eng.write(_all_fields(sc, s, k), parts, case, 1)
        (case / "post").mkdir(exist_ok=True)
        (case / "out").mkdir(exist_ok=True)
        argv = eng.command(eng.program.path(), script, {})
        proc = subprocess.run(argv, cwd=case, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        assert proc.returncode == 0, (s, proc.stdout[-2000:], proc.stderr[-2000:])
        outside = [p.name for p in scratch.iterdir() if p.name != "case"]
        assert not outside and not list(case.rglob("pwned*")), (s, outside)
        if engine == "liggghts":
            names = json.loads((case / codegen.NAMES_FILE).read_text())
            assert names["scene"] == s
