"""Where a result came from: result.json's format, runout version, command and engine model; the
scene copied into every emitted case, and its hash in the case's header."""
from __future__ import annotations

import json
import sys
import textwrap
import tomllib

import pytest

import toolkit
from toolkit import engines, provenance
from toolkit import scene as scene_mod
from conftest import write_scene
from adversarial import allowed_names

FEW = """
    [scene]
    name = "few"
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    [[slope]]
    id = "floor"
    kind = "polyline"
    points = [[0.0, 0.0], [0.1, 0.0]]
    [packing]
    file = "particles.csv"
    [release]
    kind = "none"
    [domain]
    bounds = [[-0.02, -0.02], [0.12, 0.06]]
    [run]
    duration = 0.005
    output_interval = 0.005
"""
GRAINS = [(0.02, 0.0021, 0.002), (0.05, 0.0021, 0.002), (0.08, 0.0031, 0.003)]


def test_a_result_says_its_format_the_runout_version_the_command_and_the_engine(tmp_path):
    # a number read back months later must trace to the code and the command that made it
    sc = write_scene(tmp_path / "s", FEW, GRAINS)
    info = engines.simulate("ref", sc, tmp_path / "out", progress=False)
    saved = json.loads((tmp_path / "out" / "result.json").read_text())
    assert saved["format"] == provenance.RESULT_FORMAT == info["format"]
    assert saved["provenance"]["runout_version"] == toolkit.__version__
    assert saved["provenance"]["command"] and saved["provenance"]["platform"]
    assert saved["engine_model"] is None and saved["scene_sha256"] == sc.sha256


def test_the_command_is_recorded_as_a_shell_would_read_it(monkeypatch):
    # the console script and `python -m toolkit` are both `runout`; a path with a space stays one word
    monkeypatch.setattr(sys, "argv", ["/usr/local/bin/runout", "run", "my scene.toml", "-o", "out"])
    assert provenance.command() == "runout run 'my scene.toml' -o out"
    monkeypatch.setattr(sys, "argv", ["/x/toolkit/__main__.py", "check", "s.toml"])
    assert provenance.command() == "runout check s.toml"


@pytest.mark.parametrize("name", engines.with_inputs())
def test_every_emitted_case_holds_the_scene_it_was_written_from(tmp_path, name):
    # a case sent to a cluster carries its scene: it loads to the same scene (same hash), and the
    # engine's own input names that hash
    sc = write_scene(tmp_path / "s", FEW, GRAINS)
    case = tmp_path / "case"
    script = engines.emit(name, sc, case, progress=False)
    copy = scene_mod.load(case / "scene.toml")
    assert copy.sha256 != "" and copy.raw == sc.raw
    text = script.read_text() if name != "yade" else (case / "parameters.json").read_text()
    assert sc.sha256 in text


@pytest.mark.parametrize("text", allowed_names()[:40])
def test_a_hostile_scene_name_reaches_the_scene_copy_only_as_toml_data(tmp_path, text):
    # the copy's header is runout's own words; the name is a TOML string that reads back unchanged
    from toolkit.engines.codegen import scene_copy_text

    raw = tomllib.loads(textwrap.dedent(FEW))
    raw["scene"]["name"] = text
    raw["packing"]["file"] = str((write_scene(tmp_path, FEW, GRAINS).packing.file))
    sc = scene_mod.from_dict(raw, tmp_path / "scene.toml")
    copy = scene_copy_text(sc)
    plain = scene_copy_text(sc.with_changes({"scene.name": "plain"}))
    head = copy.split("\n\n", 1)[0]
    assert head.replace(sc.sha256, "H") == plain.split("\n\n", 1)[0].replace(
        sc.with_changes({"scene.name": "plain"}).sha256, "H")         # the header does not depend on the name
    assert all(line.startswith("# ") for line in head.splitlines())
    assert tomllib.loads(copy)["scene"]["name"] == text


def test_a_scene_with_an_empty_array_of_tables_is_copied_and_runs(tmp_path):
    # `wall = []` is a valid scene: its copy writes the empty array before any table
    from toolkit.engines.codegen import toml_text

    raw = tomllib.loads(textwrap.dedent(FEW))
    raw["wall"] = []
    assert tomllib.loads(toml_text(raw)) == raw
    sc = write_scene(tmp_path / "s", FEW, GRAINS)
    info = engines.simulate("ref", scene_mod.from_dict(raw, sc.path), tmp_path / "out", progress=False)
    assert info["status"] == "ok"


def test_a_reference_run_keeps_its_packing_where_its_own_scene_finds_it(tmp_path):
    # calibrate and validate freeze packings as inputs/NAME of a run and read the run's scene from
    # its folder: the packing file lies at inputs/NAME, and the copy loads from inputs/
    from toolkit import compare, results

    (tmp_path / "s" / "inputs").mkdir(parents=True)
    (tmp_path / "s" / "inputs" / "frozen.csv").write_text(
        "x,y,r\n" + "".join(f"{x!r},{y!r},{r!r}\n" for x, y, r in GRAINS))
    (tmp_path / "s" / "scene.toml").write_text(
        textwrap.dedent(FEW).replace('file = "particles.csv"', 'file = "inputs/frozen.csv"'))
    sc = scene_mod.load(tmp_path / "s" / "scene.toml")
    engines.simulate("ref", sc, tmp_path / "run", progress=False)
    res = results.read(tmp_path / "run")
    assert compare._scene_from_raw(compare.scene_raw(res), res.path) is not None
    assert scene_mod.load(tmp_path / "run" / "inputs" / "scene.toml").sha256 == sc.sha256
