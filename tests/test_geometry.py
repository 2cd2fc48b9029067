"""Spline slopes cut into segments: the curve, its chords, their count and their error."""
from __future__ import annotations

import numpy as np
import pytest

from toolkit.geometry import ParametricSpline, build, chord_error, cut_by_tolerance, cut_uniform, stl_mesh
from conftest import write_scene

CURVED = [[0.0, 0.3], [0.1, 0.25], [0.25, 0.1], [0.4, 0.03], [0.6, 0.0]]
FLATTER = [[0.0, 0.03], [0.1, 0.025], [0.25, 0.01], [0.4, 0.003], [0.6, 0.0]]


def dense_error(sp, verts, n=20000):
    """Largest distance from densely sampled curve points to the chain (m)."""
    xy = sp(np.linspace(0, sp.length_parameter, n))
    best = np.full(len(xy), np.inf)
    for a, b in zip(verts[:-1], verts[1:]):
        d = b - a
        u = np.clip(((xy - a) @ d) / (d @ d), 0, 1)
        best = np.minimum(best, np.hypot(*(xy - (a + u[:, None] * d)).T))
    return best.max()


def test_spline_passes_through_its_control_points():
    # an interpolating spline: the slope the user drew goes through the points they gave
    sp = ParametricSpline(CURVED)
    assert np.allclose(sp(sp.knots), CURVED, atol=1e-12)


@pytest.mark.parametrize("tol", [1e-3, 2e-4])
def test_chord_error_measured_densely_is_within_tolerance(tol):
    # the walls a particle feels are the chords: they must stay within tolerance of the curve
    sp = ParametricSpline(CURVED)
    ts = cut_by_tolerance(sp, tol)
    assert dense_error(sp, sp(ts)) <= tol
    assert chord_error(sp, ts) <= tol


def test_flatter_curve_needs_fewer_segments():
    # segments follow curvature: a gentler profile at the same tolerance gets fewer of them
    tol = 2e-4
    curved = len(cut_by_tolerance(ParametricSpline(CURVED), tol)) - 1
    flat = len(cut_by_tolerance(ParametricSpline(FLATTER), tol)) - 1
    assert flat < curved


def test_uniform_segments_gives_exactly_that_many_equal_arcs():
    # the dissertation's "spline cut into 5 segments": 5 chords of equal arc length
    sp = ParametricSpline(CURVED)
    ts = cut_uniform(sp, 5)
    assert len(ts) == 6
    t, s = sp.arc_length()
    arcs = np.diff(np.interp(ts, t, s))
    assert np.allclose(arcs, arcs.mean(), rtol=1e-3)


def test_vertical_profile_segments_correctly():
    # a chord-length parameter handles x = const: y = f(x) could not
    pts = [[0.0, 0.0], [0.001, 0.1], [0.0, 0.2], [-0.001, 0.3]]
    sp = ParametricSpline(pts)
    ts = cut_by_tolerance(sp, 1e-4)
    v = sp(ts)
    assert np.allclose(v[[0, -1]], [pts[0], pts[-1]])
    assert dense_error(sp, v) <= 1e-4
    assert np.all(np.diff(v[:, 1]) > 0)  # climbs monotonically


def test_overhanging_profile_segments_correctly():
    # a profile that folds back over itself (x decreases while y rises) is one parametric curve
    pts = [[0.0, 0.0], [0.2, 0.05], [0.25, 0.15], [0.15, 0.25], [0.05, 0.22]]
    sp = ParametricSpline(pts)
    ts = cut_by_tolerance(sp, 5e-4)
    v = sp(ts)
    assert dense_error(sp, v) <= 5e-4
    assert np.any(np.diff(v[:, 0]) < 0) and np.any(np.diff(v[:, 0]) > 0)


def test_scene_geometry_merges_shared_vertices_and_extrudes_stl(tmp_path):
    # two curves that meet share one vertex, so a particle at the joint gets one vertex contact
    sc = write_scene(tmp_path, """
    [scene]
    name = "g"
    [material]
    density = 2650.0
    kn = 1e4
    kt = 5e3
    [[slope]]
    id = "a"
    kind = "spline"
    points = [[0.0, 0.2], [0.1, 0.1], [0.2, 0.0]]
    segments = 5
    [[slope]]
    id = "b"
    kind = "polyline"
    points = [[0.2, 0.0], [0.5, 0.0]]
    [packing]
    region = [[0.0, 0.3], [0.05, 0.3], [0.05, 0.35], [0.0, 0.35]]
    radius = [0.001, 0.001]
    """)
    g = build(sc)
    assert g.n_segments == 6
    assert len(g.vert) == 7
    mesh = stl_mesh(g, range(g.n_segments), 0.01)
    assert mesh.cells[0].data.shape == (12, 3)
    assert np.allclose(sorted(set(mesh.points[:, 2])), [-0.01, 0.01])


@pytest.mark.parametrize("tol", [1e-3, 2e-4])
def test_no_vertex_of_a_tolerance_cut_can_be_dropped(tol):
    # the fewest segments that meet the tolerance: merging any two neighbouring chords breaks it
    sp = ParametricSpline(CURVED)
    ts = cut_by_tolerance(sp, tol)
    for k in range(1, len(ts) - 1):
        assert chord_error(sp, [ts[k - 1], ts[k + 1]]) > tol
