"""The shipped templates: valid without warnings, accepted by the reference DEM, and the standard pair
really is one release mass on two surfaces. The suite runs each template 0.04 s past its release;
running every template to rest (about 5 min on 2 cores; each takes 5-40 s alone) is a study (make
test-studies)."""
from __future__ import annotations

from types import MappingProxyType

import pytest

from conftest import TEMPLATES, in_processes, simulate_ref
from toolkit import engines, packing, results, templates
from toolkit import scene as scene_mod
from toolkit.cli import main as cli_main
from toolkit.cli.check import summary

NAMES = templates.names()
SHIPPED = ("column-collapse", "spline-slope", "friction-drop", "friction-drop-wedge", "standard-linear",
           "standard-spline", "irregular-slope", "segregation")


def load(name):
    return scene_mod.load(TEMPLATES / name / "scene.toml")


def test_every_template_is_shipped():
    assert set(SHIPPED) <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_template_valid_without_warnings(name):
    sc = load(name)
    s = summary(sc)                       # what `runout check` prints, warnings included
    assert s["warnings"] == []
    assert 200 <= len(s["particles"]) <= 1500, "keep templates quick: a few hundred to ~1500 grains"
    assert (TEMPLATES / name / "scene.toml").read_text().lstrip().startswith("#"), "say what it models"


@pytest.mark.parametrize("name", NAMES)
def test_template_runs_in_ref(name, tmp_path, monkeypatch):
    # unsettled, 0.04 s (after the release): checks the reference DEM takes the scene as it is (walls, release, domain)
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    sc = load(name)
    t_end = sc.release.at + 0.04              # past the friction drop, if there is one
    sc = sc.with_changes({"packing.settle": False, "run.duration": t_end, "run.output_interval": 0.02})
    info = engines.simulate("ref", sc, tmp_path / "run", progress=False)
    assert info["status"] == "ok", info["message"]
    assert info["lost"] == 0


@pytest.fixture(scope="module")
def runs_to_rest(settled_templates, tmp_path_factory):
    """Every template run in the reference from its shared settled packing (cached beside the
    template, as the committed inputs use), on every core at once, the largest first: name -> folder."""
    root = tmp_path_factory.mktemp("templates-to-rest")
    order = sorted(NAMES, key=lambda n: -len(packing.generate(load(n))))
    in_processes(simulate_ref, [(str(TEMPLATES / n / "scene.toml"), str(root / n), load(n).packing.seed)
                                for n in order])
    return MappingProxyType({n: root / n for n in NAMES})


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.study
def test_template_runs_to_rest(name, runs_to_rest):
    # every shipped scene is a finished study: its mass must come to rest well before run.duration
    info = results.read(runs_to_rest[name]).info
    assert info["status"] == "ok" and info["message"].startswith("at rest"), info["message"]
    assert info["lost"] <= 0.02 * info["n_particles"]
    if name.startswith("friction-drop"):
        # the layer held by basal friction 0.9 slides once it drops to 0.3 < tan 20 deg, onto the flat
        assert info["runout"]["front_x_deposit"] > 1.0


def test_standard_pair_is_one_mass_on_two_surfaces():
    lin, spl = load("standard-linear"), load("standard-spline")
    for key in ("material", "packing", "release", "run", "wall"):
        assert lin.raw[key] == spl.raw[key], key
    a, b = packing.generate(lin), packing.generate(spl)
    assert len(a) == len(b) and (a.x == b.x).all() and (a.r == b.r).all()
    # the part under the mass is the same straight segment; then the surfaces differ
    assert lin.slope[0].points[:2] == spl.slope[0].points[:2]
    assert spl.slope[1].kind == "spline" and lin.slope[0].kind == "polyline"


def test_segregation_has_size_classes_and_friction_drop_two_shapes():
    seg = load("segregation")
    assert len(seg.packing.size_classes) in (2, 3)
    layer, wedge = load("friction-drop"), load("friction-drop-wedge")
    assert layer.packing.region != wedge.packing.region
    for key in ("material", "slope", "release", "domain", "run"):
        assert layer.raw[key] == wedge.raw[key], key


def test_runout_new_writes_a_new_template(tmp_path):
    assert cli_main(["new", "irregular-slope", str(tmp_path / "s")]) == 0
    assert scene_mod.load(tmp_path / "s" / "scene.toml").name == "irregular-slope"
