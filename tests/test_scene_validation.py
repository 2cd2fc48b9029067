"""Bad scene files give a named error (file, key, value, what is allowed), never a traceback."""
from __future__ import annotations

import subprocess
import sys

import pytest

from toolkit import scene as scene_mod
from toolkit.errors import SceneError
from conftest import TEMPLATES, write_scene

BASE = """
[scene]
name = "base"
gravity = [0.0, -9.81]
shape = "sphere"
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
friction = 0.5
restitution = 0.5
[[slope]]
id = "slope"
kind = "spline"
points = [[0.0, 0.2], [0.2, 0.05], [0.5, 0.0]]
tolerance = 0.001
[[wall]]
id = "gate"
points = [[0.05, 0.0], [0.05, 0.4]]
[packing]
region = [[0.0, 0.2], [0.05, 0.2], [0.05, 0.3], [0.0, 0.3]]
radius = [0.001, 0.0015]
[release]
kind = "gate"
wall = "gate"
[domain]
bounds = [[-0.1, -0.1], [0.6, 0.5]]
[run]
duration = 1.0
"""

# (case, old text, new text, key the error names, words of the problem)
BAD = [
    ("restitution above 1", "restitution = 0.5", "restitution = 1.3", "material.restitution", "(0, 1]"),
    ("restitution zero", "restitution = 0.5", "restitution = 0.0", "material.restitution", "(0, 1]"),
    ("negative stiffness", "kn = 1.0e4", "kn = -1.0", "material.kn", "> 0"),
    ("stiffness as text", "kn = 1.0e4", 'kn = "stiff"', "material.kn", "number"),
    ("missing density", "density = 2650.0\n", "", "material.density", "missing"),
    ("unknown key with a suggestion", "friction = 0.5", "fricton = 0.5", "material.fricton", 'did you mean "friction"'),
    ("unknown table", "[run]", "[runn]", "runn", "unknown key"),
    ("unknown shape", 'shape = "sphere"', 'shape = "cube"', "scene.shape", "one of"),
    ("disk without thickness", 'shape = "sphere"', 'shape = "disk"', "scene.thickness", "required"),
    ("negative radius", "radius = [0.001, 0.0015]", "radius = [-0.001, 0.0015]", "packing.radius", "rmin must be > 0"),
    ("rmin above rmax", "radius = [0.001, 0.0015]", "radius = [0.002, 0.0015]", "packing.radius", "rmin <= rmax"),
    ("radius not a pair", "radius = [0.001, 0.0015]", "radius = 0.001", "packing.radius", "pair"),
    ("region outside the domain", "bounds = [[-0.1, -0.1], [0.6, 0.5]]", "bounds = [[-0.1, -0.1], [0.6, 0.25]]",
     "packing.region", "outside domain.bounds"),
    ("region of two points", "region = [[0.0, 0.2], [0.05, 0.2], [0.05, 0.3], [0.0, 0.3]]",
     "region = [[0.0, 0.2], [0.05, 0.2]]", "packing.region", "at least 3"),
    ("gate names no wall", 'wall = "gate"\n[domain]', 'wall = "gat"\n[domain]', "release.wall", 'did you mean "gate"'),
    ("unknown release kind", 'kind = "gate"', 'kind = "dam-break"', "release.kind", "one of"),
    ("spline without tolerance or segments", "tolerance = 0.001", "", "slope[0].tolerance", "tolerance"),
    ("spline with both", "tolerance = 0.001", "tolerance = 0.001\nsegments = 5", "slope[0].segments", "not both"),
    ("zero segments", "tolerance = 0.001", "segments = 0", "slope[0].segments", ">= 1"),
    ("point of three numbers", "[0.2, 0.05]", "[0.2, 0.05, 1.0]", "slope[0].points[1]", "point"),
    ("repeated point", "[0.2, 0.05], [0.5, 0.0]", "[0.2, 0.05], [0.2, 0.05], [0.5, 0.0]", "slope[0].points[2]", "repeats"),
    ("wall of three points", "points = [[0.05, 0.0], [0.05, 0.4]]", "points = [[0.05, 0.0], [0.05, 0.4], [0.1, 0.4]]",
     "wall[0].points", "exactly two"),
    ("duplicate ids", 'id = "gate"', 'id = "slope"', "wall[0].id", "unique"),
    ("negative duration", "duration = 1.0", "duration = -1.0", "run.duration", "> 0"),
    ("gravity of one number", "gravity = [0.0, -9.81]", "gravity = 9.81", "scene.gravity", "pair"),
    ("inverted domain", "bounds = [[-0.1, -0.1], [0.6, 0.5]]", "bounds = [[0.6, 0.5], [-0.1, -0.1]]",
     "domain.bounds", "xmin < xmax"),
    ("local damping of 1", 'restitution = 0.5', 'restitution = 0.5\ndamping = "local"\nlocal_damping = 1.0',
     "material.local_damping", "[0, 1)"),
    ("boolean as number", 'restitution = 0.5', 'restitution = 0.5\nno_tension = 1', "material.no_tension", "true or false"),
    ("not TOML at all", "[scene]", "[scene", "", "not valid TOML"),
    ("packing file missing", "region = [[0.0, 0.2], [0.05, 0.2], [0.05, 0.3], [0.0, 0.3]]\nradius = [0.001, 0.0015]",
     'file = "nope.csv"', "packing.file", "no such file"),
    ("size classes not adding to 1", "radius = [0.001, 0.0015]",
     "size_classes = [{radius = 0.001, fraction = 0.5}, {radius = 0.002, fraction = 0.2}]", "packing.size_classes",
     "add up to 1"),
    ("wall id with a line break", 'id = "gate"', 'id = "gate\\nshell touch pwned"', "wall[0].id", "not a valid id"),
    ("wall id starting with a dash", 'id = "gate"', 'id = "-gate"', "wall[0].id", "starting with a letter or a digit"),
    ("name with a carriage return", 'name = "base"', 'name = "base\\rimport os"', "scene.name", "carriage return"),
    ("name of 200 characters", 'name = "base"', f'name = "{"n" * 200}"', "scene.name", "at most 128"),
    ("too many segments", "tolerance = 0.001", "segments = 1000000000", "slope[0].segments", "<= 100000"),
    ("tolerance below round-off", "tolerance = 0.001", "tolerance = 1e-20", "slope[0].tolerance", "round-off"),
    ("tolerance below any scene number", "tolerance = 0.001", "tolerance = 1e-300", "slope[0].tolerance",
     "between 1e-30 and 1e+30"),
    ("bow-tie region", "region = [[0.0, 0.2], [0.05, 0.2], [0.05, 0.3], [0.0, 0.3]]",
     "region = [[0.0, 0.2], [0.05, 0.3], [0.05, 0.2], [0.0, 0.3]]", "packing.region", "crosses itself"),
    ("packing file outside the folder", "region = [[0.0, 0.2], [0.05, 0.2], [0.05, 0.3], [0.0, 0.3]]\nradius = [0.001, 0.0015]",
     'file = "/etc/passwd"', "packing.file", "outside the scene's folder"),
    ("friction drop after the end", 'kind = "gate"\nwall = "gate"', 'kind = "friction_drop"\nat = 5.0\nfriction = 0.1',
     "release.at", "before run.duration"),
]


@pytest.mark.parametrize("case,old,new,key,words", BAD, ids=[b[0] for b in BAD])
def test_bad_scene_gives_named_error(tmp_path, case, old, new, key, words):
    # a user must see which file, which key and what is allowed -- not a traceback from numpy
    assert old in BASE, case
    path = tmp_path / "slope.toml"
    path.write_text(BASE.replace(old, new, 1))
    with pytest.raises(SceneError) as err:
        scene_mod.load(path)
    msg = str(err.value)
    assert msg.startswith("slope.toml")
    assert key in msg
    assert words in msg


def test_base_scene_is_valid(tmp_path):
    # the table above mutates a valid file: each error comes from its one change
    path = tmp_path / "slope.toml"
    path.write_text(BASE)
    sc = scene_mod.load(path)
    assert sc.material.wall_friction == 0.5 and sc.release.wall == "gate"


MALFORMED_CSV = [
    ("x,y\n0,0\n", "missing column 'r'"),
    ("x,y,r\n0,0,abc\n", "not a number"),
    ("x,y,r\n0,0,-0.001\n", "radius must be > 0"),
    ("x,y,r\n0,0\n", "has 2 fields"),
    ("x,y,r,colour\n0,0,0.001,red\n", "unknown column"),
    ("x,y,r\n", "no particles"),
]


@pytest.mark.parametrize("text,words", MALFORMED_CSV)
def test_malformed_particle_csv_gives_named_error(tmp_path, text, words):
    # explicit packings are hand-made: the error names the CSV file and the line
    (tmp_path / "p.csv").write_text(text)
    base = BASE.replace("region = [[0.0, 0.2], [0.05, 0.2], [0.05, 0.3], [0.0, 0.3]]\nradius = [0.001, 0.0015]",
                        'file = "p.csv"')
    (tmp_path / "s.toml").write_text(base)
    from toolkit import packing

    sc = scene_mod.load(tmp_path / "s.toml")
    with pytest.raises(SceneError) as err:
        packing.initial(sc)
    assert "p.csv" in str(err.value) and words in str(err.value)


def test_suspicious_values_are_warnings_not_errors(tmp_path):
    # dt_fraction 0.8 is legal (an isolated pair is stable to 0.7) but risky in a dense packing
    sc = write_scene(tmp_path, BASE.replace("duration = 1.0", "duration = 1.0\ndt_fraction = 0.8"))
    assert any("dt_fraction" in w for w in sc.warnings)


def test_explicit_packing_overlaps_and_walls_are_warned(tmp_path):
    # overlapping grains fly apart at the first step: legal, but the user should know
    from toolkit import packing
    from toolkit.geometry import build

    base = BASE.replace("region = [[0.0, 0.2], [0.05, 0.2], [0.05, 0.3], [0.0, 0.3]]\nradius = [0.001, 0.0015]",
                        'file = "particles.csv"')
    sc = write_scene(tmp_path, base, [(0.02, 0.25, 0.001), (0.0215, 0.25, 0.001), (0.05, 0.3, 0.001)])
    warns = packing.check_warnings(sc, packing.initial(sc), build(sc))
    assert any("initial overlaps" in w for w in warns)
    assert any("overlap a wall" in w for w in warns)


def test_cli_reports_bad_file_without_traceback(tmp_path):
    # the command line prints one line naming the problem and exits 2
    path = tmp_path / "slope.toml"
    path.write_text(BASE.replace("restitution = 0.5", "restitution = 1.3"))
    proc = subprocess.run([sys.executable, "-m", "toolkit", "check", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "slope.toml: material.restitution = 1.3: must be in (0, 1]" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("name", sorted(p.name for p in TEMPLATES.iterdir() if (p / "scene.toml").is_file()))
def test_templates_are_valid(name):
    # every shipped scene loads without error or warning
    sc = scene_mod.load(TEMPLATES / name / "scene.toml")
    assert sc.warnings == []


WALL_LESS = """
[scene]
name = "two-spheres"
gravity = [0.0, {g}]
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
[packing]
{packing}
{domain}
"""


def test_scene_without_walls_is_valid_and_sized_by_its_bounds(tmp_path):
    # binary collisions need no dummy wall: no [[slope]] and no [[wall]] is a scene with zero segments
    from toolkit.geometry import build

    sc = write_scene(tmp_path, WALL_LESS.format(g=-9.81, packing='file = "particles.csv"',
                                                domain="[domain]\nbounds = [[-0.01, -0.01], [0.01, 0.01]]"),
                     [(0.0, 0.0, 0.001)])
    assert sc.slope == [] and sc.walls == [] and build(sc).n_segments == 0
    with pytest.raises(SceneError, match=r"domain\.bounds.*required when the scene has no \[\[slope\]\]"):
        write_scene(tmp_path / "b", WALL_LESS.format(g=-9.81, packing='file = "particles.csv"', domain=""),
                    [(0.0, 0.0, 0.001)])
    region = 'region = [[0.0, 0.0], [0.01, 0.0], [0.01, 0.01]]\nradius = [0.001, 0.001]'
    with pytest.raises(SceneError, match=r"packing\.settle.*nothing to settle against"):
        write_scene(tmp_path / "c", WALL_LESS.format(g=-9.81, packing=region, domain=""))
    no_g = write_scene(tmp_path / "d", WALL_LESS.format(g=0.0, packing=region, domain=""))  # sized by its region
    assert no_g.domain.bounds[0][0] < 0.0 and no_g.domain.bounds[1][0] > 0.01


def test_a_scene_error_comes_back_whole_from_a_worker_process():
    # sweeps and --jobs settle packings in worker processes: a refusal there must reach the user as its
    # message, not as a BrokenProcessPool traceback
    import pickle

    from toolkit.errors import _NOVALUE, SceneError

    for value in (_NOVALUE, [[0.1, 0.2]], "x"):
        err = SceneError("s.toml", "packing", value, "the settled packing is not stable")
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is SceneError and str(back) == str(err) and back.key == "packing"
