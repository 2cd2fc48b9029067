"""A closed box: which grains start enclosed by walls, so that one leaving the domain went through a wall."""
from __future__ import annotations

import pytest

from toolkit import engines, packing
from toolkit.geometry import build, start
from toolkit.geometry.enclosure import closed_in, strays
from toolkit.geometry.start import inside_walls
from toolkit.particles import Particles
from conftest import write_scene

BOX = """
    [scene]
    name = "box"
    gravity = [0.0, {g}]
    [material]
    density = 2650.0
    kn = {kn}
    kt = {kt}
    [[slope]]
    id = "floor"
    kind = "polyline"
    points = [[0.0, 0.0], [0.1, 0.0]]
    [[wall]]
    id = "left"
    points = [[0.0, 0.0], [0.0, 0.06]]
    [[wall]]
    id = "right"
    points = [[0.1, 0.0], [0.1, 0.06]]
    [[wall]]
    id = "lid"
    points = [[{lid0}, 0.06], [0.1, 0.06]]
    [packing]
    region = [[0.01, 0.01], [0.09, 0.01], [0.09, 0.04], [0.01, 0.04]]
    radius = [0.002, 0.003]
    settle = false
    [release]
    kind = "{release}"
    {gate}
    [domain]
    bounds = [[-0.02, -0.02], [0.12, 0.08]]
    [run]
    duration = {duration}
    output_interval = {oi}
"""


def box(tmp_path, g=-9.81, lid0=0.0, release="none", gate="", kn=1.0e4, duration=0.01):
    return write_scene(tmp_path, BOX.format(g=g, lid0=lid0, release=release, gate=gate, kn=kn, kt=kn / 2,
                                            duration=duration, oi=duration / 2))


def grains(*xy, r=0.002):
    return Particles.at_rest([p[0] for p in xy], [p[1] for p in xy], [r] * len(xy))


def test_grains_in_a_box_of_four_walls_are_closed_in(tmp_path):
    sc = box(tmp_path)
    assert closed_in(sc, build(sc), grains((0.05, 0.02), (0.02, 0.05)))


def test_a_gap_narrower_than_a_grain_keeps_the_box_closed_and_a_wider_one_opens_it(tmp_path):
    # the lid starts 0.5 mm from the left wall: a 2 mm grain cannot pass; 8 mm it can
    narrow, wide = box(tmp_path / "a", lid0=0.0005), box(tmp_path / "b", lid0=0.008)
    assert closed_in(narrow, build(narrow), grains((0.05, 0.02)))
    assert not closed_in(wide, build(wide), grains((0.05, 0.02)))


def test_a_gate_does_not_close_a_box_it_opens_at_the_release(tmp_path):
    sc = box(tmp_path, release="gate", gate='wall = "lid"')
    assert not closed_in(sc, build(sc), grains((0.05, 0.02)))


def test_a_grain_outside_the_box_the_others_fill_is_a_stray(tmp_path):
    sc = box(tmp_path)
    inside = [(0.02 + 0.01 * k, 0.02) for k in range(6)]
    assert strays(sc, build(sc), grains(*inside, (0.05, 0.07))) == 1     # above the lid, in the open
    assert not closed_in(sc, build(sc), grains(*inside, (0.05, 0.07)))
    assert strays(sc, build(sc), grains(*inside)) == 0


DRIVEN_OUT = [(name, {}) for name in engines.names()] + [("lammps", {"np": 2})]


@pytest.mark.parametrize("how", ["gravity 1e6", "kn 1e-2"])
@pytest.mark.parametrize("name,options", DRIVEN_OUT, ids=[n + ("-np2" if o else "") for n, o in DRIVEN_OUT])
def test_grains_driven_out_of_a_closed_box_are_tunnelling_in_every_engine(tmp_path, name, options, how):
    # gravity 1e6 m/s^2 into the floor, or contacts too soft to hold a grain (kn 1e-2 N/m): every grain goes
    # through the floor and out of the domain; an engine that counts them as lost (LAMMPS did, serial and
    # -np 2, and ended ok) must end unstable, since the box has no way out
    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")
    sc = box(tmp_path / "s", g=-1.0e6) if how == "gravity 1e6" else box(tmp_path / "s", kn=1.0e-2, duration=3.0)
    info = engines.simulate(name, sc, tmp_path / "out", progress=False, **options)
    assert info["status"] == "unstable", info["message"]
    assert any(w in info["message"] for w in ("tunnelling", "overlap exceeded", "crossed", "went through"))


def stray_box(tmp_path):
    """The box with its packing given as a file: six grains inside, one above the lid."""
    rows = [(0.02 + 0.01 * k, 0.02, 0.002) for k in range(6)] + [(0.05, 0.07, 0.002)]
    text = BOX.format(g=-9.81, lid0=0.0, release="none", gate="", kn=1.0e4, kt=5.0e3, duration=0.01, oi=0.005).replace(
        'region = [[0.01, 0.01], [0.09, 0.01], [0.09, 0.04], [0.01, 0.04]]\n    radius = [0.002, 0.003]\n'
        '    settle = false', 'file = "particles.csv"')
    return write_scene(tmp_path, text, rows)


@pytest.mark.parametrize("name", engines.names())
def test_a_run_whose_grain_starts_outside_the_closed_box_is_refused_in_every_engine(tmp_path, name):
    # the stray falls out of the domain, and a grain leaving a closed box could no longer be told from
    # one that tunnelled: the run would end "ok" on a scene that is not what was meant
    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")
    sc = stray_box(tmp_path / "s")
    info = engines.simulate(name, sc, tmp_path / "out", progress=False)
    assert info["status"] == "failed" and "1 grain starts outside the walls" in info["message"]
    assert "not started" in info["message"]


@pytest.mark.parametrize("name", engines.with_inputs())
def test_emit_refuses_the_case_of_a_grain_outside_the_closed_box(tmp_path, name):
    # the case run by hand would lose the stray as run would, with no runout there to refuse it
    from toolkit.errors import RunoutError
    from toolkit.runfolder import MANIFEST

    sc = stray_box(tmp_path / "s")
    with pytest.raises(RunoutError, match="1 grain starts outside the walls .*no case written"):
        engines.emit(name, sc, tmp_path / "case", progress=False)
    assert {p.name for p in (tmp_path / "case").iterdir()} <= {MANIFEST}     # the folder's record, no input


def cut_box(tmp_path, depth: float = 0.7):
    """The box of stray_box with its seventh grain on the floor instead, cut by it ``depth`` of its radius."""
    rows = [(0.02 + 0.01 * k, 0.02, 0.002) for k in range(6)] + [(0.09, (1.0 - depth) * 0.002, 0.002)]
    text = BOX.format(g=-9.81, lid0=0.0, release="none", gate="", kn=1.0e4, kt=5.0e3, duration=0.01, oi=0.005).replace(
        'region = [[0.01, 0.01], [0.09, 0.01], [0.09, 0.04], [0.01, 0.04]]\n    radius = [0.002, 0.003]\n'
        '    settle = false', 'file = "particles.csv"')
    return write_scene(tmp_path, text, rows)


def test_a_grain_cut_by_a_wall_deeper_than_the_overlap_limit_starts_inside_it(tmp_path):
    # MAX_OVERLAP (50 %) of the radius is what every engine stops as unstable: deeper is inside the wall
    assert inside_walls(build(sc := cut_box(tmp_path / "a", 0.7)), packing.initial(sc))[:2] == (1, 6)
    assert inside_walls(build(sc := cut_box(tmp_path / "b", 0.7)), packing.initial(sc))[2] == "floor"
    assert inside_walls(build(sc := cut_box(tmp_path / "c", 0.3)), packing.initial(sc))[0] == 0   # a warning only
    assert start.refusals(sc, build(sc), packing.initial(sc)) == []


def test_a_grain_in_a_cell_the_floor_passes_through_is_on_the_side_of_its_centre(tmp_path):
    # the free cells either side of the floor tie in distance from the grain's cell: its centre decides
    # (the tie was broken at random, and a grain touching the floor from inside was a stray)
    sc = cut_box(tmp_path, 0.3)
    assert strays(sc, build(sc), packing.initial(sc)) == 0


@pytest.mark.parametrize("name", engines.names())
def test_a_run_whose_grain_starts_inside_a_wall_is_refused_in_every_engine(tmp_path, name):
    # its first step would fling it, or push it through the floor: not the scene's answer in any engine
    why = engines.get(name).unavailable()
    if why is not None:
        pytest.skip(f"engine '{name}' not available: {why}")
    info = engines.simulate(name, cut_box(tmp_path / "s"), tmp_path / "out", progress=False)
    assert info["status"] == "failed" and "1 grain starts inside a wall" in info["message"], info["message"]
    assert "grain 6, by 'floor'" in info["message"] and "not started" in info["message"]


def test_emit_and_check_refuse_a_grain_inside_a_wall(tmp_path, capsys):
    from toolkit.cli import main as cli_main
    from toolkit.errors import RunoutError

    sc = cut_box(tmp_path)
    with pytest.raises(RunoutError, match="starts inside a wall"):
        engines.emit("lammps", sc, tmp_path / "case", progress=False)
    assert cli_main(["check", str(sc.path)]) == 2
    assert "starts inside a wall" in capsys.readouterr().out


def test_check_refuses_a_grain_outside_the_closed_box_with_no_flag_to_lift_it(tmp_path, capsys):
    from toolkit.cli import main as cli_main

    stray_box(tmp_path)
    rc = cli_main(["check", str(tmp_path / "scene.toml")])
    out = capsys.readouterr().out
    assert rc == 2 and "starts outside the walls that close the others in" in out and "no flag lifts it" in out


def test_inside_walls_finds_what_every_segment_against_every_grain_finds(tmp_path):
    # the x-sorted shortcut looks only at grains within reach of each segment: the same answer as the
    # distances of every grain to every segment, on a slope of many segments with grains strewn over it
    import numpy as np

    from conftest import TEMPLATES
    from toolkit import scene as scene_mod
    from toolkit.geometry.distance import distance_to_segment

    sc = scene_mod.load(TEMPLATES / "irregular-slope" / "scene.toml")
    geo = build(sc)
    rng = np.random.default_rng(3)
    (x0, y0), (x1, y1) = sc.domain.bounds
    n = 3000
    p = Particles.at_rest(rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), rng.uniform(0.002, 0.02, n))
    pts = np.stack([p.x, p.y], axis=1)
    d = np.min([distance_to_segment(pts, s[:2], s[2:]) for s in geo.seg], axis=0)
    deep = np.flatnonzero(d < 0.5 * p.r)
    assert len(deep) > 10
    count, first, wall = inside_walls(geo, p)
    assert (count, first) == (len(deep), int(deep[0])) and wall in geo.owners
