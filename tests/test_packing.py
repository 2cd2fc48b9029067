"""Generated packings: radii in bounds, no overlaps, reproducible from the seed, no lattice left."""
from __future__ import annotations

import numpy as np
import pytest

from toolkit import packing, particles, physics
from toolkit.geometry.distance import distance_to_segment
from toolkit import scene as scene_mod
from conftest import TEMPLATES, small_column


@pytest.fixture
def column(tmp_path):
    sc = small_column(tmp_path)
    return sc.with_changes({"packing.settle": False})


def test_radii_within_bounds(column):
    # R = Rmin + rand() (Rmax - Rmin): never outside the asked range
    p = packing.generate(column)
    rmin, rmax = column.packing.radius
    assert p.r.min() >= rmin and p.r.max() <= rmax
    assert p.r.max() - p.r.min() > 0.5 * (rmax - rmin)  # really polydisperse


def test_no_overlaps(column):
    # every grain stays inside its own grid cell: no two touch at the start
    p = packing.generate(column)
    assert len(packing.overlaps(p, 0.0)) == 0


def test_same_seed_same_packing_other_seed_other_packing(column):
    # reproducible runs need the packing to follow from the seed alone
    a, b = packing.generate(column, 7), packing.generate(column, 7)
    c = packing.generate(column, 8)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.r, b.r)
    assert not np.array_equal(a.x, c.x)


def test_no_lattice_survives(column):
    # a square stack whose centres share x never collapses: the jitter must break every column
    p = packing.generate(column)
    _, counts = np.unique(np.round(p.x, 9), return_counts=True)
    assert counts.max() == 1


def test_grains_inside_region_and_clear_of_walls(tmp_path):
    # the region may follow a slope loosely: grains that would cut a wall are left out
    sc = scene_mod.load(TEMPLATES / "spline-slope" / "scene.toml").with_changes({"packing.settle": False})
    from toolkit.geometry import build

    p = packing.generate(sc)
    g = build(sc)
    pts = np.stack([p.x, p.y], axis=1)
    for s in g.seg:
        assert np.all(distance_to_segment(pts, s[:2], s[2:]) >= p.r)


def test_size_classes_follow_volume_fractions(tmp_path):
    # segregation studies give fractions of solid volume: half the mass in each of two sizes
    sc = small_column(tmp_path).with_changes({
        "packing.settle": False,
        "packing.region": [[0.0, 0.0], [0.2, 0.0], [0.2, 0.1], [0.0, 0.1]],
        "domain.bounds": [[-0.02, -0.02], [0.32, 0.15]],
    })
    raw = dict(sc.raw)
    raw["packing"] = {k: v for k, v in raw["packing"].items() if k != "radius"}
    raw["packing"]["size_classes"] = [{"radius": 0.001, "fraction": 0.5}, {"radius": 0.002, "fraction": 0.5}]
    sc = scene_mod.from_dict(raw, sc.path)
    p = packing.generate(sc)
    m = physics.mass(sc, p.r)
    small = m[p.r == 0.001].sum() / m.sum()
    assert set(np.unique(p.r)) == {0.001, 0.002}
    assert small == pytest.approx(0.5, abs=0.1)


def test_files_round_trip(tmp_path, column):
    # CSV keeps full precision; VTU opens in ParaView with the radius as point data
    import meshio

    p = packing.generate(column)
    particles.write_csv(tmp_path / "p.csv", p)
    q = particles.read_csv(tmp_path / "p.csv")
    assert np.array_equal(p.x, q.x) and np.array_equal(p.r, q.r)
    particles.write_particles_vtu(tmp_path / "p.vtu", p)
    m = meshio.read(tmp_path / "p.vtu")
    assert np.allclose(m.point_data["radius"], p.r)


def test_settled_packing_is_denser_at_rest_and_cached(tmp_path):
    # sedimentation under gravity: the mass compacts behind the gate, then is reused from the cache
    sc = small_column(tmp_path, settled=False)
    loose = packing.generate(sc)
    settled = packing.initial(sc)
    assert settled.y.max() < loose.y.max()
    assert len(packing.overlaps(settled, 0.02)) == 0
    assert np.all(settled.vx == 0) and np.all(settled.vy == 0)
    cached = list((tmp_path / ".runout-cache").glob("packing-*.csv"))
    assert len(cached) == 1
    again = packing.initial(sc)
    assert np.array_equal(again.x, settled.x)
