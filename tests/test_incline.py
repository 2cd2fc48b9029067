"""The rough-incline validation (runout validate incline): Pouliquen's law and its fit, the deposit's
measures on synthetic layers of known thickness, the scenes it writes, and the study end to end in
every engine."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from toolkit import engines
from toolkit import incline as I
from toolkit import scene as scene_mod
from toolkit.analysis import fits, hstop, laws
from toolkit.cli import main as cli_main

from conftest import ENGINES_NATIVE_YADE, ENGINES_NATIVE_YADE_IDS

D = 0.002           # m, the mean diameter of the synthetic deposits
R = D / 2
GATE = 0.1          # m
REST = 0.0125       # m/s


# ----------------------------------------------------------------------------------------------
# the law and its fit


def test_pouliquens_law_diverges_at_theta1_and_vanishes_at_theta2():
    # h_stop = L d (tan t2 - tan t)/(tan t - tan t1): no layer stops below theta1, none stays above theta2
    h = laws.hstop_law([20.0, 20.9, 25.0, 32.76, 35.0], 20.9, 32.76, 1.5)
    assert h[0] == math.inf and h[1] == math.inf
    t = math.tan(math.radians(25.0))
    assert h[2] == pytest.approx(1.5 * (math.tan(math.radians(32.76)) - t) / (t - math.tan(math.radians(20.9))))
    assert h[3] == 0.0 and h[4] == 0.0


def test_the_fit_recovers_the_laws_angles_and_length_within_its_intervals():
    # synthetic runs on the glass beads' law with 5 % scatter: the 95 % intervals hold the truth
    rng = np.random.default_rng(3)
    th = np.repeat([21.5, 22.0, 23.0, 24.0, 26.0, 28.0, 30.0], 3)
    h = laws.hstop_law(th, 20.9, 32.76, 1.6) * np.exp(rng.normal(0.0, 0.05, len(th)))
    f = fits.hstop_fit(th, h)
    assert f["theta1_ci"][0] < 20.9 < f["theta1_ci"][1]
    assert f["theta2_ci"][0] < 32.76 < f["theta2_ci"][1]
    assert f["L_ci"][0] < 1.6 < f["L_ci"][1]
    assert f["n"] == len(th) and not f["at_bound"]


def test_a_fit_over_angles_near_theta1_only_says_theta2_is_not_determined():
    # h_stop grows fast near theta1 and slowly towards theta2: three angles by theta1 cannot tell theta2 from L
    rng = np.random.default_rng(5)
    th = np.repeat([20.0, 21.0, 22.0], 2)
    h = laws.hstop_law(th, 18.7, 26.0, 1.0) * np.exp(rng.normal(0.0, 0.15, len(th)))
    f = fits.hstop_fit(th, h)
    assert f["determined"]["theta2"] is False and f["determined"]["L"] is False
    wide = fits.hstop_fit(np.repeat([21.5, 22.0, 23.0, 24.0, 26.0, 28.0, 30.0], 3),
                          laws.hstop_law(np.repeat([21.5, 22.0, 23.0, 24.0, 26.0, 28.0, 30.0], 3), 20.9, 32.76, 1.6)
                          * np.exp(np.random.default_rng(3).normal(0.0, 0.05, 21)))
    assert all(wide["determined"].values())


def test_a_fit_pinned_at_a_bound_determines_nothing():
    # theta2 driven to its bound and L to zero: the other intervals come from a covariance that does not
    # describe the fit, so no parameter may be compared with the beads'
    f = fits.hstop_fit(np.repeat([21.0, 22.0, 23.0, 24.0], 2), [30, 31, 6.3, 6.6, 5.2, 5.5, 5.0, 5.3])
    assert f["at_bound"]
    assert not any(f["determined"].values())


def test_the_fit_needs_four_layers_at_three_angles():
    # three parameters: fewer points, or two angles, determine nothing
    assert fits.hstop_fit([21, 22, 23], [5, 3, 2]) is None
    assert fits.hstop_fit([21, 21, 23, 23], [5, 5.2, 2, 2.1]) is None
    assert fits.hstop_fit([21, 22, 23, 24], [5, 3, 2, 1.5]) is not None


# ----------------------------------------------------------------------------------------------
# measuring a deposit (grains on a base of touching grains whose tops are at y = 0)


def _layer(x0, x1, rows, r=R):
    """``rows`` rows of touching grains from x0 to x1 (m), the first row's centres in the base's pockets
    (a grain on two touching grains of its size sits sqrt(3) r above their centres, the base's centres at -r)."""
    xs, ys = [], []
    for k in range(rows):
        x = np.arange(x0 + (r if k % 2 else 0.0), x1, 2 * r)
        xs.append(x)
        ys.append(np.full_like(x, -r + math.sqrt(3) * r * (k + 1)))
    x = np.concatenate(xs)
    return x, np.concatenate(ys), np.full_like(x, r)


def _measure(x, y, r, speed=None, theta=22.0):
    speed = np.zeros_like(x) if speed is None else speed
    return hstop.measure_deposit(x, y, r, speed, GATE, D, REST, base_top=0.0, theta=theta)


def test_a_uniform_layer_is_a_layer_of_its_thickness():
    # four rows of touching grains: the top of the fourth row above the base's tops, and its solid
    x, y, r = _layer(GATE, GATE + 0.4, 4)
    m = _measure(x, y, r)
    assert m["kind"] == "layer", m["why"]
    top = (-R + math.sqrt(3) * R * 4 + R) / D
    assert m["h_top"] == pytest.approx(top, abs=0.05)
    # four rows of one grain per diameter: 4 x pi/4 diameters of solid
    assert m["h_solid"] == pytest.approx(4 * math.pi / 4, rel=0.05)
    assert abs(m["trend"]) < 0.2 and m["coverage"] == 1.0 and m["moving"] == 0.0


def test_the_span_measured_is_the_tail_beyond_the_gate_not_the_thin_far_deposit():
    # 6 rows for 80 d behind a thin far deposit: the tail's thickness is h_stop, not the front's
    x1, y1, r1 = _layer(GATE, GATE + 80 * D, 6)
    x2, y2, r2 = _layer(GATE + 80 * D, GATE + 300 * D, 2)
    m = _measure(np.concatenate([x1, x2]), np.concatenate([y1, y2]), np.concatenate([r1, r2]))
    assert m["kind"] == "layer"
    assert m["span"][0] == pytest.approx(GATE + hstop.TAIL[0] * D)
    assert m["span"][1] == pytest.approx(GATE + (hstop.TAIL[0] + hstop.TAIL[1]) * D)
    assert m["h_top"] == pytest.approx((-R + math.sqrt(3) * R * 6 + R) / D, abs=0.05)


def _wedge(rows_at_gate, rows_at_end, length_d):
    """A deposit whose thickness falls from ``rows_at_gate`` rows at the gate to ``rows_at_end`` at
    ``length_d`` diameters beyond it: columns of touching grains stacked on the base."""
    xs, ys = [], []
    for x in np.arange(GATE + R, GATE + length_d * D, D):
        rows = int(round(rows_at_gate + (rows_at_end - rows_at_gate) * (x - GATE) / (length_d * D)))
        xs += [x] * rows
        ys += [R * (2 * k + 1) for k in range(rows)]
    x = np.asarray(xs)
    return x, np.asarray(ys), np.full_like(x, R)


def test_a_deposit_thickening_towards_the_reservoir_is_a_heap_with_its_surface_angle():
    # 24 rows down to 8 over 150 d: a surface 6 degrees off the bed; below theta1 a layer has no h_stop
    m = _measure(*_wedge(24, 8, 150), theta=18.0)
    assert m["kind"] == "heap", m
    assert m["trend"] < -1.0
    assert m["surface_angle"] > 18.0      # a heap's surface stands steeper than the bed


def test_a_deposit_that_ends_near_the_gate_is_short_not_a_layer():
    # 8 rows to 4 over 25 d: its tail is its front, and a span that short cannot tell a layer from a heap
    m = _measure(*_wedge(8, 4, 25))
    assert m["kind"] == "short", m


def test_a_thick_deposit_tilted_by_a_little_more_than_the_scatter_is_a_heap():
    # the tolerance is an angle, not a share of the thickness: a thick heap near theta1 must not pass as a layer
    assert _measure(*_wedge(30, 20, 150))["kind"] == "heap"
    assert _measure(*_wedge(20, 20, 150))["kind"] == "layer"


def test_a_release_that_stopped_on_the_bed_is_held_not_a_layer():
    # a uniform deposit from a release of which almost nothing ran off the bed: its reservoir set it
    x, y, r = _layer(GATE, GATE + 0.4, 4)
    m = hstop.measure_deposit(x, y, r, np.zeros_like(x), GATE, D, REST, theta=18.0, ran_off=0.01)
    assert m["kind"] == "held"
    assert hstop.measure_deposit(x, y, r, np.zeros_like(x), GATE, D, REST, theta=18.0, ran_off=0.2)["kind"] == "layer"


def test_grains_caught_one_by_one_in_the_pockets_are_thin_not_a_layer():
    # one grain in every third pocket: a third of a monolayer
    x = GATE + np.arange(0.0, 0.3, 3 * D)
    m = _measure(x, np.full_like(x, -R + math.sqrt(3) * R), np.full_like(x, R))
    assert m["kind"] == "thin"
    assert m["h_solid"] < hstop.THIN_SOLID


def test_a_layer_still_sliding_at_the_end_is_moving():
    x, y, r = _layer(GATE, GATE + 0.4, 3)
    m = _measure(x, y, r, speed=np.full_like(x, 0.05))
    assert m["kind"] == "moving" and m["moving"] == 1.0


def test_no_grain_far_beyond_the_gate_is_no_deposit():
    x, y, r = _layer(GATE - 0.05, GATE + 5 * D, 3)
    assert _measure(x, y, r)["kind"] == "none"
    assert "no grain more than" in _measure(x[x < GATE], y[x < GATE], r[x < GATE])["why"]


# ----------------------------------------------------------------------------------------------
# the scene


def test_the_incline_tilts_gravity_and_levels_the_reservoirs_top(tmp_path):
    # gravity at theta to the bed's normal; the reservoir's top normal to gravity, so it settles at rest
    raw = I.incline_raw(24.0, seed=3)
    sc = scene_mod.from_dict(raw, tmp_path / "scene.toml")
    gx, gy = sc.gravity
    assert math.degrees(math.atan2(gx, -gy)) == pytest.approx(24.0)
    (x0, y0), (x1, _), (_, y2), (_, y3) = raw["packing"]["region"]
    assert (y2 - y3) / (x1 - x0) == pytest.approx(math.tan(math.radians(24.0)))
    assert sc.slope[0].roughness.radius == pytest.approx(I.R_MEAN)
    assert sc.material.rolling_model == "epsd" and sc.packing.seed == 3


@pytest.mark.parametrize("theta", [0.0, -5.0, 75.0])
def test_an_angle_out_of_range_is_a_named_error(theta):
    with pytest.raises(Exception, match="theta"):
        I.incline_raw(theta)


@pytest.mark.parametrize("argv, words", [
    (["--angles", "20,abc"], "not a number"),
    (["--angles", "20,20"], "repeated"),
    (["--angles", "70"], "from 1 to 50"),
    (["--engine", "dyna"], "is no engine"),
])
def test_bad_options_of_validate_incline_are_named(tmp_path, capsys, argv, words):
    with pytest.raises(SystemExit):
        cli_main(["validate", "incline", "-o", str(tmp_path / "o"), *argv])
    assert words in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# the study end to end, in every engine

SMALL = {"reservoir": (12.0, 6.0), "length": 60.0, "duration": 1.5}


@pytest.mark.study
@pytest.mark.parametrize("engine, options", ENGINES_NATIVE_YADE, ids=ENGINES_NATIVE_YADE_IDS)
def test_the_study_runs_in_every_engine_and_reports_each_run(tmp_path, engine, options):
    # a small reservoir at one angle: the scene (tilted gravity, rough base, rolling spring, gate) runs in the
    # engine, each run is measured and listed, and the report names the engine
    why = engines.unavailable(engine)
    if why:
        pytest.skip(f"engine '{engine}' not available: {why}")
    data = I.run_incline(tmp_path / "inc", angles=[22.0], seeds=1, jobs=1, engine=engine, options=options,
                         setup=SMALL)
    (run,) = data["runs"]
    assert run["status"] == "ok", run["message"]
    assert run["deposit"]["kind"] in hstop.KINDS
    assert run["deposit"]["theta"] == pytest.approx(22.0)
    md = (tmp_path / "inc" / "incline.md").read_text()
    assert f"in **{engine}**" in md and "| 22 | 1 | 1 " in md
    saved = json.loads((tmp_path / "inc" / "incline.json").read_text())
    assert saved["study"] == "incline" and saved["engine"] == engine
    assert (tmp_path / "inc" / "figures" / "hstop_vs_theta.png").is_file()


def _report(fit_h, angles=(20.0, 21.0, 22.0)):
    from toolkit.report.incline import incline_markdown

    th = np.repeat(angles, 2)
    f = fits.hstop_fit(th, fit_h(th))
    runs = [{"theta": t, "seed": 1 + k % 2, "status": "ok", "stop": "at_rest",
             "deposit": {"kind": "layer", "h_top": float(h), "h_solid": 0.8 * float(h), "trend": 0.1, "coverage": 1.0,
                         "moving": 0.0, "lost": 0, "at_rest": True, "why": ""}} for k, (t, h) in enumerate(zip(th, fit_h(th)))]
    data = {"command": "runout validate incline", "quick": True, "engine": "ref", "seeds": [1, 2], "jobs": 2,
            "cpu_count": 2, "wall_seconds": 1.0, "setup": dict(I.STUDIES["quick"]), "fixed": {}, "law": laws.POULIQUEN,
            "caveat": laws.INCLINE_CAVEAT, "glass_beads": laws.GLASS_BEADS, "fits": {"h_top": f, "h_solid": f},
            "angles": I.angle_table([I.Angle(a) for a in angles], [dict(r, point=f"theta={r['theta']:g}") for r in runs]),
            "runs": runs}
    return incline_markdown(data)


def test_the_report_never_places_the_beads_inside_an_interval_the_runs_do_not_determine():
    # three angles by theta1: theta2's interval holds anything, so "inside" would be a wrong "agree"
    rng = np.random.default_rng(5)
    md = _report(lambda th: laws.hstop_law(th, 18.7, 26.0, 1.0) * np.exp(rng.normal(0.0, 0.15, len(th))))
    assert "cannot be told apart: these runs do not determine the model's theta2" in md
    assert "inside the model's 95 % interval" not in md.split("their θ2")[1].splitlines()[0]
    assert "not determined by these runs" in md


def test_the_report_says_whether_the_beads_angles_fall_in_a_determined_interval():
    rng = np.random.default_rng(3)
    angles = (21.5, 22.0, 23.0, 24.0, 26.0, 28.0, 30.0)
    md = _report(lambda th: laws.hstop_law(th, 20.9, 32.76, 1.6) * np.exp(rng.normal(0.0, 0.03, len(th))), angles)
    assert "The beads' θ1: inside the model's 95 % interval" in md
    assert "| 22 | 2 | 2 layer |" in md


def test_the_reservoir_bed_and_duration_reach_the_study_from_the_command_line(tmp_path, monkeypatch):
    # a deeper reservoir widens the window between the held wedge and the monolayer: a user sets it
    from toolkit import incline
    from toolkit.cli import main as cli_main

    seen = {}

    def fake(out, **kw):
        seen.update(kw)
        return {"fits": {}, "report": "r", "wall_seconds": 0.0, "runs": []}

    monkeypatch.setattr(incline, "run_incline", fake)
    args = ["validate", "incline", "-o", str(tmp_path / "i")]
    assert cli_main(args + ["--reservoir", "30,30", "--bed-length", "400", "--duration", "6"]) == 0
    assert seen["setup"] == {"reservoir": (30.0, 30.0), "length": 400.0, "duration": 6.0}
    assert cli_main(args) == 0 and seen["setup"] == {}
    with pytest.raises(SystemExit):
        cli_main(args + ["--reservoir", "30"])


def test_a_bed_shorter_than_twice_the_reservoir_is_a_named_error(tmp_path):
    from toolkit import incline

    from toolkit.errors import RunoutError

    with pytest.raises(RunoutError, match="a bed at least twice its length"):
        incline.run_incline(tmp_path / "i", quick=True, angles=[21.0], seeds=1, setup={"length": 50.0})
