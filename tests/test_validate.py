"""The validation study's pieces: the published laws, the measures of a collapse (from the deposit's
mass, not from one grain), the fits and their intervals, the scenes it writes."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from toolkit import engines
from toolkit import scene as scene_mod
from toolkit import validate as V
from toolkit.engines import codegen
from toolkit.analysis import fits, laws
from toolkit.report import validation as report_validation
from toolkit.cli import main as cli_main

from adversarial import strings
from conftest import ENGINES_NATIVE_YADE, ENGINES_NATIVE_YADE_IDS


# ----------------------------------------------------------------------------------------------
# the laws


def test_the_experiments_runout_is_1_2_a_then_1_9_a_to_two_thirds():
    # Lube 2005 / Lajeunesse 2005 as quoted: 1.2 a up to a = 2.3, 1.9 a^(2/3) above
    assert laws.experiment_runout(2.0) == pytest.approx(2.4)
    assert laws.experiment_runout(8.0) == pytest.approx(1.9 * 4.0)
    assert laws.experiment_runout(0.5) == pytest.approx(0.6)


def test_the_experiments_height_is_a_then_a_to_two_fifths_meeting_at_one():
    assert laws.experiment_height([0.5, 1.0, 8.0]) == pytest.approx([0.5, 1.0, 8.0 ** 0.4])


# ----------------------------------------------------------------------------------------------
# measures


def _row(x0, x1, r=0.001, y=0.001):
    """Touching grains of radius r centred from x0 to x1 on the floor."""
    x = np.arange(x0, x1 + 1e-12, 2 * r)
    return x, np.full_like(x, y), np.full_like(x, r)


def test_the_deposit_front_is_the_end_of_a_layer_of_touching_grains():
    x, y, r = _row(0.001, 0.101)
    assert V.deposit_front(x, r) == pytest.approx(0.102, abs=1e-9)


def test_grains_strewn_ahead_of_the_deposit_do_not_move_its_front():
    # one grain, then a sparse trail (4 diameters apart): neither is deposit, as in the papers
    x, y, r = _row(0.001, 0.101)
    x = np.concatenate([x, [0.2], 0.12 + 0.008 * np.arange(6)])
    r = np.full_like(x, 0.001)
    assert V.deposit_front(x, r) == pytest.approx(0.102, abs=1e-9)


def test_a_gap_in_the_layer_ends_the_continuous_deposit():
    # a hole four diameters wide after 5 cm: what lies beyond is not the continuous deposit
    x1, _, _ = _row(0.001, 0.049)
    x2, _, _ = _row(0.059, 0.101)
    x = np.concatenate([x1, x2])
    assert V.deposit_front(x, np.full_like(x, 0.001)) == pytest.approx(0.050, abs=1e-9)


def _block(x0, x1, layers, r=0.001):
    """A block of touching grains, ``layers`` high, centred from x0 to x1: a step deposit."""
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1e-12, 2 * r), r + 2 * r * np.arange(layers))
    return xs.ravel(), ys.ravel(), np.full(xs.size, r)


def _wedge(x0, length, height, r=0.001):
    """Touching grains under the line from height ``height`` at x0 to 0 at x0 + length: a wedge deposit,
    whose columns keep at least one grain (the layer on the floor) to its toe."""
    cols = np.arange(x0, x0 + length + 1e-12, 2 * r)
    x, y = [], []
    for c in cols:
        top = height * (1.0 - (c - x0) / length)
        n = max(1, int(top / (2 * r)))
        x += [c] * n
        y += list(r + 2 * r * np.arange(n))
    x = np.asarray(x)
    return x, np.asarray(y), np.full(x.size, r)


def test_the_front_of_a_step_deposit_is_its_edge():
    # a block 10 grains high ends at its last grain's edge, whatever its height
    x, _, r = _block(0.001, 0.079, 10)
    assert V.deposit_front(x, r, start=0.0, gate=0.05) == pytest.approx(0.080, abs=1e-9)


def test_the_front_of_a_wedge_is_its_toe():
    # a wedge thinning to the one layer on the floor: the layer holds pi/4 of a diameter, above the
    # half-diameter threshold, so the deposit runs to the toe's last grain
    x, _, r = _wedge(0.001, 0.12, 0.03)
    assert V.deposit_front(x, r, start=0.0, gate=0.05) == pytest.approx(0.001 + 0.12 + 0.001, abs=2e-3)


def test_grains_strewn_ahead_of_a_wedge_do_not_move_its_front():
    x, _, r = _wedge(0.001, 0.12, 0.03)
    x = np.concatenate([x, 0.135 + 0.008 * np.arange(8), [0.3]])
    r = np.full_like(x, 0.001)
    assert V.deposit_front(x, r, start=0.0, gate=0.05) == pytest.approx(0.122, abs=2e-3)


def test_the_deposit_front_is_never_behind_the_gate_while_mass_lies_beyond_it():
    # a layer that thins out 2 cm short of a gate at 5 cm, and grains strewn past the gate (none of them
    # a deposit): without the gate's ground the walk ends at 3.2 cm, a negative runout with mass beyond
    # the gate; with it the front stays at the gate
    x1, _, _ = _row(0.001, 0.031)
    x = np.concatenate([x1, [0.040, 0.046, 0.060, 0.066, 0.072]])
    r = np.full_like(x, 0.001)
    assert V.deposit_front(x, r, start=0.0) == pytest.approx(0.032, abs=1e-9)
    assert V.deposit_front(x, r, start=0.0, gate=0.05) == pytest.approx(0.05, abs=1e-9)


def test_a_thin_place_in_the_column_s_ground_does_not_end_the_deposit():
    # a column thinned to a gap at its foot behind the gate, and a layer from the gate to 10 cm: the
    # column's ground is the deposit's by definition, so the front is the layer's end
    x1, _, _ = _row(0.001, 0.031)
    x2, _, _ = _row(0.041, 0.099)
    x = np.concatenate([x1, x2])
    r = np.full_like(x, 0.001)
    assert V.deposit_front(x, r, start=0.0) == pytest.approx(0.032, abs=1e-9)
    assert V.deposit_front(x, r, start=0.0, gate=0.05) == pytest.approx(0.100, abs=1e-9)


def test_the_surface_height_of_a_flat_column_is_its_top():
    # three layers of touching grains: the top is 6 radii above the floor
    xs, ys = np.meshgrid(np.arange(0.001, 0.05, 0.002), [0.001, 0.003, 0.005])
    h = V.surface_height(xs.ravel(), ys.ravel(), np.full(xs.size, 0.001), 0.0, 0.05)
    assert h == pytest.approx(0.006)


# ----------------------------------------------------------------------------------------------
# fits


def test_a_power_law_fit_recovers_its_exponent_and_prefactor_within_its_intervals():
    rng = np.random.default_rng(4)
    a = np.repeat([0.5, 1.0, 2.0, 4.0, 8.0], 3)
    y = 1.9 * a ** (2.0 / 3.0) * np.exp(rng.normal(0.0, 0.05, a.size))
    f = fits.power_fit(a, y)
    assert f["exponent_ci"][0] < 2.0 / 3.0 < f["exponent_ci"][1]
    assert f["prefactor_ci"][0] < 1.9 < f["prefactor_ci"][1]
    assert f["exponent_ci"][1] - f["exponent_ci"][0] < 0.1


def test_an_exact_power_law_gives_zero_width_intervals():
    a = np.array([1.0, 2.0, 4.0])
    f = fits.power_fit(a, 1.2 * a)
    assert f["exponent"] == pytest.approx(1.0) and f["prefactor"] == pytest.approx(1.2)
    assert f["exponent_ci"][1] - f["exponent_ci"][0] == pytest.approx(0.0, abs=1e-5)


def test_a_fit_needs_two_aspect_ratios():
    assert fits.power_fit([2.0, 2.0, 2.0], [1.0, 1.1, 0.9]) is None
    assert fits.prefactor_fit([2.0], [2.4], 1.0) is None


def test_no_power_law_is_fitted_through_one_columns_settling_scatter():
    # one nominal a: its packings settle to a = 1.62-1.70, and a slope through that scatter gave
    # "runout = 0.134 a^4.82" -- a number with no law behind it
    assert fits.power_fit([1.62, 1.65, 1.70], [3.3, 3.2, 3.6]) is None
    assert fits.power_fit([1.6, 1.7, 2.5], [3.3, 3.2, 5.0]) is not None


def test_the_fixed_exponent_prefactor_is_the_mean_ratio_with_its_t_interval():
    f = fits.prefactor_fit([1.0, 2.0, 4.0], [1.1, 2.6, 4.8], 1.0)
    ratios = np.array([1.1, 1.3, 1.2])
    half = 4.302652729911275 * ratios.std(ddof=1) / math.sqrt(3)   # t(0.975, 2)
    assert f["prefactor"] == pytest.approx(1.2)
    assert f["prefactor_ci"] == pytest.approx([1.2 - half, 1.2 + half])


# ----------------------------------------------------------------------------------------------
# scenes


def test_the_collapse_scene_is_a_valid_scene_with_the_asked_column():
    raw = V.collapse_raw(4.0, grains_across=10)
    sc = scene_mod.from_dict(raw, "collapse.toml")
    region = np.asarray(sc.packing.region)
    L0 = region[:, 0].max() - region[:, 0].min()
    assert L0 == pytest.approx(V.L0_DEFAULT)
    assert region[:, 1].max() == pytest.approx(4.0 * L0 / V.SETTLED_FRACTION)
    assert 2 * np.mean(sc.packing.radius) == pytest.approx(L0 / 10)


@pytest.mark.parametrize("text", [s for s in strings() if s.isprintable() and s.strip()][:40])
def test_scene_text_reads_back_as_the_scene_for_hostile_names(text):
    raw = V.collapse_raw(1.0)
    raw["scene"]["name"] = text
    assert tomllib.loads(codegen.toml_text(raw))["scene"]["name"] == text


def test_the_validate_scene_command_writes_a_scene_that_loads(tmp_path):
    out = tmp_path / "a2.toml"
    assert cli_main(["validate", "scene", "--aspect", "2", "--grains-across", "12", "--width", "0.02", "--set",
                     "material.rolling_friction=0.2", "-o", str(out)]) == 0
    sc = scene_mod.load(out)
    assert sc.material.rolling_friction == 0.2 and sc.release.wall == "gate"
    assert max(x for x, _ in sc.packing.region) == pytest.approx(0.02)


def test_a_bad_aspect_list_is_refused_without_a_traceback(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["validate", "collapse", "--aspects", "1,x", "-o", str(tmp_path / "v")])
    assert exc.value.code == 2 and "not a number" in capsys.readouterr().err


@pytest.mark.parametrize("study", ["effects", "incline"])
def test_packings_in_rounds_are_refused_by_a_study_without_verdicts_saying_why(tmp_path, capsys, study):
    # rounds stop when verdicts settle; these studies fit laws with intervals and have none to settle
    with pytest.raises(SystemExit) as exc:
        cli_main(["validate", study, "--seeds", "auto:8", "-o", str(tmp_path / "v")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "only `validate collapse` has them" in err and "--seeds K" in err
    assert not (tmp_path / "v").exists()


@pytest.fixture
def collapse_call(monkeypatch):
    """What `runout validate collapse` passes to run_collapse, the study itself left out."""
    seen = {}

    def fake(out, **kw):
        seen.update(kw)
        return {"fits": {}, "report": "r", "wall_seconds": 0.0, "runs": []}

    monkeypatch.setattr(V, "run_collapse", fake)
    return seen


def test_the_collapse_study_takes_packings_in_rounds_and_a_tolerance(tmp_path, collapse_call, capsys):
    # --seeds auto:MAX is the design of at most MAX per column; --tolerance the law's, a fraction
    seen = collapse_call
    args = ["validate", "collapse", "--quick", "-o", str(tmp_path / "v")]
    assert cli_main(args + ["--seeds", "auto:8", "--tolerance", "0.1"]) == 0
    assert seen["seeds"] is None and seen["design"].looks == (3, 5, 8) and seen["tolerance"] == 0.1
    assert cli_main(args + ["--seeds", "4"]) == 0
    assert seen["seeds"] == 4 and seen["design"] is None and seen["tolerance"] == 0.2
    for bad in ("0", "-0.1", "nan", "x"):
        with pytest.raises(SystemExit):
            cli_main(args + ["--tolerance", bad])
        assert "--tolerance" in capsys.readouterr().err


def test_a_small_collapse_is_measured_at_its_settled_aspect_ratio(tmp_path):
    """One 60-grain collapse end to end: measured a near the nominal (the settled fraction holds),
    the deposit longer than the column, its height below the column's."""
    from toolkit import engines

    path = V.write_scene(V.collapse_raw(1.0, grains_across=8, L0=0.02), tmp_path / "scene.toml")
    sc = scene_mod.load(path)
    engines.simulate("ref", sc, tmp_path / "run", progress=False)
    m = V.measure(tmp_path / "run")
    assert m["aspect"] == pytest.approx(1.0, rel=0.2)
    assert m["L0"] == pytest.approx(0.02, rel=0.01)
    assert 0.3 < m["runout"] < 5.0 and 0.2 < m["height"] < m["aspect"]
    # the mass fronts, side by side with L_inf: q95 behind q99, both positive past the gate
    assert 0.0 < m["runout_q95"] <= m["runout_q99"]


def test_a_collapse_on_a_rough_base_is_measured_from_the_base_s_top(tmp_path):
    """The same column on touching base grains (tops at y = 0): it settles to about the same a, since
    heights are measured from the base's top, and it is measured like the smooth one."""
    from toolkit import engines
    from toolkit.geometry import build

    raw = V.collapse_raw(1.0, grains_across=8, L0=0.02, base_roughness=1.0)
    path = V.write_scene(raw, tmp_path / "scene.toml")
    sc = scene_mod.load(path)
    base = build(sc).base
    assert len(base) > 50 and float((base.y + base.r).max()) == pytest.approx(0.0, abs=1e-12)
    engines.simulate("ref", sc, tmp_path / "run", progress=False)
    m = V.measure(tmp_path / "run")
    assert m["aspect"] == pytest.approx(1.0, rel=0.2) and m["L0"] == pytest.approx(0.02, rel=0.01)
    assert 0.0 < m["runout"] < 5.0 and 0.2 < m["height"] < m["aspect"]
    # the base is geometry: the run counts, writes and measures only the column's grains
    from toolkit import packing, results

    res = results.read(tmp_path / "run")
    n = len(packing.initial(sc))
    assert res.info["n_particles"] == m["n_particles"] == n and len(res.final) + res.info.get("lost", 0) == n


@pytest.mark.slow
def test_the_study_writes_a_report_with_the_fitted_law_against_the_experiments(tmp_path):
    """A miniature study (6 and 12 grains across, two aspect ratios, two packings): the report states
    the exponent and prefactor with their intervals beside the experiments', the JSON holds every
    run and fit, the figures exist, and a second call reuses every run."""
    import io
    import json

    out = tmp_path / "v"
    # one process: an earlier test's in-process run may have started OpenMP, and a fork after that aborts
    kw = dict(aspects=(0.5, 1.0), seeds=2, grains_across=6, resolution=((0.5, 12),), jobs=1)
    data = V.run_collapse(out, stream=io.StringIO(), **kw)
    md = (out / "validation.md").read_text()
    f = data["fits"]["all"]
    assert f is not None and f"{f['exponent']:.3g} [" in md and "1.2 (Lube; Lajeunesse)" in md
    # every measure with its definition and its own fits, side by side
    for label in ("(L∞ − L0)/L0", "q95 front / L0", "q99 front / L0", "H∞/L0"):
        assert md.count(f"| {label} |") >= 1 and f"- {label}:" in md
    for key in ("fits_runout_q95", "fits_runout_q99"):
        assert data[key]["all"] is not None and f"{data[key]['all']['exponent']:.3g} [" in md
    assert all(set(r) >= {"runout", "runout_q95", "runout_q99"} for r in saved_resolution(out))
    assert "quasi-2D" in md and "Does the result depend on the grain count?" in md
    saved = json.loads((out / "validation.json").read_text())
    assert len(saved["runs"]) == 6 and all(r["collapse"] for r in saved["runs"])
    assert saved["resolution"][0]["grains_across"][1] > saved["resolution"][0]["grains_across"][0]
    for rel in saved["figures"].values():
        assert (out / rel).is_file()
    log = io.StringIO()
    V.run_collapse(out, stream=log, **kw)
    assert log.getvalue().count("kept") == 6


@pytest.mark.slow
def test_columns_run_in_rounds_until_each_agrees_with_the_law_or_differs(tmp_path):
    """--seeds auto:5 on two small columns: a column settled at the first look runs no more packings,
    an open one runs the next round; every column's verdict is in validation.json and the report, and a
    second call runs nothing."""
    import io
    import json

    from toolkit.analysis import sequential

    out = tmp_path / "v"
    kw = dict(aspects=(0.5, 1.0), grains_across=6, resolution=(), jobs=1, design=sequential.design(5))
    log = io.StringIO()
    data = V.run_collapse(out, stream=log, **kw)
    law = data["law"]
    head = [r for r in law["rows"] if r["family"] == "headline"]
    assert [r["nominal"] for r in head] == [0.5, 1.0] and law["design"]["looks"] == [3, 5]
    runs = {p: sum(1 for r in data["runs"] if r["nominal"] == p) for p in (0.5, 1.0)}
    measured = {p: sum(1 for r in data["runs"] if r["nominal"] == p and r["collapse"]) for p in (0.5, 1.0)}
    for r in head:
        # settled at the first look: 3 packings and no more; else the second round's 5 (a run that did not
        # come to rest is not measured, so a column may judge fewer)
        settled_first = r["verdict"] != "inconclusive" and law["looks"][0]["open"].count(r["label"]) == 0
        assert runs[r["nominal"]] == (3 if settled_first else 5)
        assert r["verdict"] in ("equivalent", "differ", "inconclusive") and r["n"] == measured[r["nominal"]]
    assert "round 1 of at most 2" in log.getvalue()
    md = (out / "validation.md").read_text()
    assert "## Each column against the experiments' law" in md and "O'Brien-Fleming" in md
    assert json.loads((out / "rounds.json").read_text())["designs"] == [
        {"looks": [3, 5], "alpha": 0.05, "tolerance": 0.2, "first_seed": 1}]
    again = io.StringIO()
    assert V.run_collapse(out, stream=again, **kw)["law"]["rows"] == law["rows"]
    assert again.getvalue().count(": ok (kept") == again.getvalue().count(": ok (") == len(data["runs"])
    # the same runs judged again at another tolerance, or as a fixed study: each is a look, and said so
    for other in (dict(kw, tolerance=0.1), dict(kw, design=None, seeds=3)):
        note = V.run_collapse(out, stream=io.StringIO(), **other)["law"]["note"]
        assert "judged before under another design" in note and "looks 3, 5 at 0.05, tolerance 0.2" in note


def _ladder(values_by_count):
    """A synthetic table and runs of one nominal a at several grain counts: {count: [runout of each run]}."""
    table, rows = [], []
    for k, (n, values) in enumerate(sorted(values_by_count.items())):
        label = f"a=2,grains_across={n}"
        entry = {"label": label, "role": "main" if k == 0 else "resolution", "nominal": 2.0}
        for key in (*V.RESOLUTION_KEYS, "aspect", "grains_across"):
            entry[key] = {"mean": float(np.mean(values)) if key != "grains_across" else float(n), "sd": None, "n": 3}
        table.append(entry)
        rows += [{"point": label, "collapse": {"runout": v, "runout_q95": v, "runout_q99": v, "height": 0.5}}
                 for v in values]
    return table, rows


def test_the_resolution_steps_say_which_doubling_converged():
    # 10 -> 20 across moves the runout by a fifth, 20 -> 40 by under 1 %: the first still changes, the
    # second has converged within 5 % (two one-sided tests); a step with one run at a count cannot say
    table, rows = _ladder({10: [2.00, 2.04, 1.96], 20: [2.40, 2.44, 2.36], 40: [2.41, 2.43, 2.39]})
    steps = V.resolution_check(table, rows)
    assert [s["grains_across"] for s in steps] == [[10.0, 20.0], [20.0, 40.0]]
    assert steps[0]["steps"]["runout"]["verdict"] == "differ"
    assert steps[1]["steps"]["runout"]["verdict"] == "equivalent"
    assert steps[1]["steps"]["height"]["verdict"] == "equivalent"      # no change at all
    table, rows = _ladder({10: [2.0], 20: [2.4, 2.5]})
    assert V.resolution_check(table, rows)[0]["steps"]["runout"]["verdict"] == "inconclusive"


def test_the_report_states_the_finest_step_of_each_aspect_in_words():
    table, rows = _ladder({10: [2.00, 2.04, 1.96], 20: [2.40, 2.44, 2.36], 40: [2.41, 2.43, 2.39]})
    lines = report_validation._convergence_lines(V.resolution_check(table, rows))
    assert len([x for x in lines if x]) == 1 and "20 → 40 across" in lines[-1] and "converged:" in lines[-1]


def saved_resolution(out):
    import json

    return json.loads((out / "validation.json").read_text())["resolution"]


def test_the_effects_report_names_the_variant_runs_left_out_for_an_unsettled_baseline_packing():
    # a material variant runs from the baseline's settled packing: where there is none it is not run,
    # and the report must say so rather than show fewer runs without a word
    data = {"quick": True, "aspects": [1.0, 4.0], "seeds": [0, 1], "jobs": 2, "cpu_count": 2, "wall_seconds": 1.0,
            "grains_across": 12, "variants": [], "points": [], "figures": {},
            "frozen_left_out": [{"aspect": 4.0, "seed": 1}]}
    text = report_validation.effects_markdown(data)
    assert "a = 4 seed 1" in text and "did not settle" in text
    assert "did not settle" not in report_validation.effects_markdown(dict(data, frozen_left_out=[]))


# ----------------------------------------------------------------------------------------------
# the collapse study in every engine, on a rough floor

@pytest.mark.parametrize("engine, options", ENGINES_NATIVE_YADE, ids=ENGINES_NATIVE_YADE_IDS)
def test_the_collapse_study_runs_on_a_rough_floor_in_every_engine(tmp_path, engine, options):
    # the validation's columns and their rough base reach every engine; each run is measured from its folder
    why = engines.unavailable(engine)
    if why:
        pytest.skip(f"engine '{engine}' not available: {why}")
    data = V.run_collapse(tmp_path / "val", aspects=[1.0], resolution=(), grains_across=6, seeds=1, jobs=1,
                          base_roughness=1.0, engine=engine, options=options)
    (run,) = data["runs"]
    assert run["status"] == "ok", run["message"]
    assert run["engine"] == engine and run["collapse"]["runout"] > 0
    md = (tmp_path / "val" / "validation.md").read_text()
    assert ("reference DEM" if engine == "ref" else f"in **{engine}**") in md


def test_resolution_counts_put_every_aspect_at_each_count(tmp_path, collapse_call, capsys):
    # --aspects 2,6 --grains-across 10 --resolution 20,40: a ladder of three counts at each aspect
    seen = collapse_call
    args = ["validate", "collapse", "--aspects", "2,6", "--grains-across", "10", "-o", str(tmp_path / "v")]
    assert cli_main(args + ["--resolution", "20,40"]) == 0
    assert seen["resolution"] == ((2.0, 20.0), (2.0, 40.0), (6.0, 20.0), (6.0, 40.0))
    assert cli_main(args + ["--resolution", "10,20"]) == 2
    assert "the columns' own grain count" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(args + ["--resolution", "20", "--no-resolution"])
