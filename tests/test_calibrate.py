"""Calibration: parsing its options, the noise-tolerant method on a synthetic response, and the DEM
end to end -- a planted rolling resistance recovered from a target it produced."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from toolkit import calibrate as C
from toolkit import validate as V
from toolkit.analysis import response as R
from toolkit.cli import main as cli_main


# ----------------------------------------------------------------------------------------------
# parsing


@pytest.mark.parametrize("spec, value, sigma", [
    ("front_q95=0.15±0.01", 0.15, 0.01),
    ("front_q95=0.15+/-0.01", 0.15, 0.01),
    ("front_q95 = 0.15 +- 0.01", 0.15, 0.01),
    ("com_travel=0.2±5%", 0.2, 0.01),
    ("h_over_l=0.4", 0.4, 0.0),
    ("collapse_runout=2.4±0.12", 2.4, 0.12),
])
def test_a_target_reads_its_metric_value_and_sigma(spec, value, sigma):
    t = C.parse_target(spec)
    assert t.value == pytest.approx(value) and t.sigma == pytest.approx(sigma)


@pytest.mark.parametrize("spec, words", [
    ("com_travl=0.1", "did you mean com_travel"),     # a typo is named, with the metric meant
    ("front_q95", "expected METRIC=VALUE"),
    ("front_q95=abc", "not a number"),
    ("front_q95=nan", "finite"),
    ("front_q95=0.1±-0.01", "sigma must be >= 0"),
    ("front_q95=0.1±x%", "not a number"),
    ("com_travel=1e308±1e308", "at most 1e\\+30 in magnitude"),      # value + sigma would overflow
    ("com_travel=0.1±1e31", "at most 1e\\+30 in magnitude"),
])
def test_a_bad_target_is_refused_by_name(spec, words):
    with pytest.raises(C.CalibrationError, match=words):
        C.parse_target(spec)


def test_a_range_reads_its_key_and_ends():
    v = C.parse_vary("material.rolling_friction=0.02:0.3")
    assert (v.key, v.lo, v.hi) == ("material.rolling_friction", 0.02, 0.3)
    assert v.x(v.u(0.1)) == pytest.approx(0.1)


@pytest.mark.parametrize("spec, words", [
    ("material.friction=0.5:0.2", "LO must be below HI"),
    ("material.friction=0.2", "KEY=LO:HI"),
    ("material.friction=0.2:0.3:0.4", "KEY=LO:HI"),
    ("material.friction=a:0.3", "not a number"),
    ("material..friction=0.1:0.3", "not a dotted scene key"),
    ("damping=0:1", "not a number to calibrate"),
])
def test_a_bad_range_is_refused_by_name(spec, words):
    with pytest.raises(C.CalibrationError, match=words):
        C.parse_vary(spec)


def test_the_command_refuses_a_bad_target_without_a_traceback(tmp_path, capsys):
    rc = cli_main(["calibrate", "column-collapse", "--target", "runout=0.1", "--vary",
                   "material.rolling_friction=0.05:0.3", "-o", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown metric 'runout'" in err and "Traceback" not in err


def test_a_range_whose_end_is_not_a_valid_scene_is_refused_before_any_run(tmp_path, capsys):
    rc = cli_main(["calibrate", "column-collapse", "--target", "front_q95=0.1", "--vary",
                   "material.restitution=0.5:1.5", "-o", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and "material.restitution" in err
    assert not (tmp_path / "c" / "runs").exists()


# ----------------------------------------------------------------------------------------------
# the method on a synthetic noisy monotone response (no DEM)


def synthetic(k=3, offset_sd=0.05, jitter=0.03, seed=0, truth=lambda x: 1.0 / (0.3 + x)):
    """A response like a DEM metric's: a smooth monotone truth, plus an offset per packing (the same at
    every candidate: common random numbers) and a jitter that changes with the candidate (chaos)."""
    offsets = np.random.default_rng(seed).normal(0.0, offset_sd, k)

    def evaluate(evals):
        for e in evals:
            x = e.x["p"]
            jit = [np.random.default_rng([seed, j, int(round(x * 1e8))]).normal(0.0, jitter) for j in range(k)]
            e.values = {"m": [truth(x) + offsets[j] + jit[j] for j in range(k)]}
    return evaluate


def test_the_method_recovers_a_root_of_a_noisy_monotone_response_within_its_interval():
    # 20 independent noise draws: the 95 % interval holds the truth in (nearly) all, and the
    # reported 1-sd uncertainty matches the actual scatter of the answers
    hits, errors, sds = 0, [], []
    for seed in range(20):
        r = R.calibrate_core(synthetic(seed=seed), [R.Vary("p", 0.0, 2.0)], [R.Target("m", 1.0 / 0.8)], 3)
        v = r["values"]["p"]
        hits += v["interval_95"][0] <= 0.5 <= v["interval_95"][1]
        errors.append(v["value"] - 0.5)
        sds.append(v["uncertainty"])
        assert r["budget_used"] <= R.BUDGET
    assert hits >= 18
    assert 0.5 < np.sqrt(np.mean(np.square(errors))) / np.mean(sds) < 2.0


def test_an_increasing_response_is_calibrated_as_well_as_a_decreasing_one():
    r = R.calibrate_core(synthetic(truth=lambda x: 2.0 + 3.0 * x, offset_sd=0.02, jitter=0.01),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 3.2, 0.0)], 3)
    v = r["values"]["p"]
    assert v["interval_95"][0] <= 0.4 <= v["interval_95"][1] and v["uncertainty"] < 0.02


def test_the_uncertainty_holds_the_packings_spread_the_fit_and_the_targets_sigma():
    # sigma of the target (0.05 in m, slope 3 per unit of p) dominates: about 0.05 / 3 in p
    r = R.calibrate_core(synthetic(truth=lambda x: 2.0 + 3.0 * x, offset_sd=0.001, jitter=0.001),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 3.2, 0.05)], 3)
    b = r["error_budget"][0]["contribution"]
    assert b["target"] == pytest.approx(0.05 / 3.0, rel=0.05)
    assert r["values"]["p"]["uncertainty"] == pytest.approx(np.sqrt(sum(x * x for x in b.values())), rel=1e-6)


def test_common_packings_cancel_the_packing_offsets_between_candidates():
    # a large offset per packing, no jitter: every packing's own line has the same slope, so the
    # per-packing answers differ only by their offsets over the slope, and their mean is the answer
    r = R.calibrate_core(synthetic(truth=lambda x: 2.0 + 3.0 * x, offset_sd=0.3, jitter=0.0, seed=3),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 3.2)], 3)
    per = r["per_packing"]
    assert np.mean(per) == pytest.approx(r["values"]["p"]["value"], abs=1e-6)
    assert r["error_budget"][0]["se_fit"] < 1e-6     # the candidates' means lie on one line


def test_a_target_beyond_the_whole_response_is_unreachable_with_the_range_it_reached():
    # 2 + 3p reaches 2 to 5 over p in [0, 1]: 9 is no calibration, and the range's end is no answer
    r = R.calibrate_core(synthetic(truth=lambda x: 2.0 + 3.0 * x, offset_sd=0.01, jitter=0.01),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 9.0)], 3)
    assert r["status"] == "unreachable" and r["values"] is None
    assert r["reached"]["m"]["lo"] == pytest.approx(2.0, abs=0.05)
    assert r["reached"]["m"]["hi"] == pytest.approx(5.0, abs=0.05) and r["reached"]["m"]["side"] == "above"
    assert r["nearest"]["p"] == pytest.approx(1.0)
    assert r["budget_used"] == 4             # both ends measured: no round spent at the end
    assert r["notes"][0].startswith("unreachable: m = 9") and any("widen --vary" in n for n in r["notes"])
    assert not any(line.startswith("p = ") for line in C.summary_lines(r))


def test_a_target_just_beyond_the_range_within_its_noise_is_still_calibrated():
    # 5.02 against a reach of 5 with packings' spread 0.05: within 2 standard errors, so the method
    # goes on and gives the range's end with the usual warning rather than calling it unreachable
    r = R.calibrate_core(synthetic(truth=lambda x: 2.0 + 3.0 * x, offset_sd=0.05, jitter=0.01),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 5.02)], 3)
    assert r["status"] != "unreachable" and r["values"]["p"]["value"] == pytest.approx(1.0, abs=0.05)


def test_a_target_on_a_plateau_of_the_response_is_reported_as_not_determined():
    # the response stops changing above p = 0.5 and the target sits on that plateau: every p there
    # fits it, and the result must say so rather than name one of them
    r = R.calibrate_core(synthetic(truth=lambda x: 2.4 + 3.0 * max(0.0, 0.5 - x), offset_sd=0.03, jitter=0.05),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 2.42, 0.05)], 3)
    assert r["flat"] == ["m"] and any("does not determine" in n for n in r["notes"])
    lo, hi = r["consistent"]["m"]["p"]
    assert lo < 0.75 and hi > 0.9   # a range of the plateau, not a point


def test_determined_never_contradicts_a_note_that_the_target_does_not_determine_the_value():
    # the plateau's slope is noise: the rank of its noisy slopes is full, but claiming the value
    # determined (with a finite uncertainty) beside "does not determine" would be a wrong "ok"
    r = R.calibrate_core(synthetic(truth=lambda x: 2.4 + 3.0 * max(0.0, 0.5 - x), offset_sd=0.03, jitter=0.05),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 2.42, 0.05)], 3)
    assert any("does not determine" in n for n in r["notes"])
    assert r["determined"] is False
    assert r["values"]["p"]["uncertainty"] is None and r["values"]["p"]["interval_95"] is None
    assert not any("±" in line for line in C.summary_lines(r))


def test_a_well_posed_target_is_determined_with_a_finite_uncertainty():
    r = R.calibrate_core(synthetic(truth=lambda x: 2.0 + 3.0 * x, offset_sd=0.02, jitter=0.01),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 3.2, 0.0)], 3)
    assert r["determined"] is True and r["values"]["p"]["uncertainty"] > 0


def test_the_calibration_figure_of_a_candidate_whose_packings_all_failed_warns_nothing(tmp_path):
    # numpy's "Mean of empty slice" must not reach the user's terminal from a failed candidate
    import warnings

    r = R.calibrate_core(synthetic(truth=lambda x: 2.0 + 3.0 * x, offset_sd=0.02, jitter=0.01),
                         [R.Vary("p", 0.0, 1.0)], [R.Target("m", 3.2, 0.0)], 3)
    r["evaluations"][1]["values"]["m"] = [None, None, None]
    r["evaluations"][2]["values"]["m"] = [2.5]          # fewer packings than the others
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = C.plot(r, tmp_path / "calibration.png")
    assert path.stat().st_size > 1000


def test_two_keys_for_one_target_are_reported_as_not_determined():
    def evaluate(evals):
        for e in evals:
            e.values = {"m": [e.x["a"] + e.x["b"] + d for d in (-0.01, 0.0, 0.01)]}
    r = R.calibrate_core(evaluate, [R.Vary("a", 0.0, 1.0), R.Vary("b", 0.0, 1.0)], [R.Target("m", 1.2)], 3)
    assert all(v["uncertainty"] is None for v in r["values"].values())
    assert r["values"]["a"]["value"] + r["values"]["b"]["value"] == pytest.approx(1.2, abs=0.02)
    assert any("do not fix every varied key" in n for n in r["notes"])


def test_two_keys_and_two_targets_are_solved_together():
    def evaluate(evals):
        for e in evals:
            a, b = e.x["a"], e.x["b"]
            e.values = {"m1": [a + 0.5 * b + d for d in (-0.01, 0.0, 0.01)],
                        "m2": [a - b + d for d in (0.01, 0.0, -0.01)]}
    r = R.calibrate_core(evaluate, [R.Vary("a", 0.0, 1.0), R.Vary("b", 0.0, 1.0)],
                         [R.Target("m1", 0.6), R.Target("m2", 0.3)], 3)
    assert r["values"]["a"]["value"] == pytest.approx(0.5, abs=0.02)
    assert r["values"]["b"]["value"] == pytest.approx(0.2, abs=0.02)


# ----------------------------------------------------------------------------------------------
# the DEM end to end


PLANTED = 0.2    # the rolling resistance the target is made with
SMALL = dict(grains_across=8, L0=0.02, name="small collapse")   # about 90 grains


def _small_scene(folder, aspect=1.5):
    return V.write_scene(V.collapse_raw(aspect, **SMALL), folder / "scene.toml")


@pytest.mark.study
def test_a_planted_rolling_resistance_is_recovered_within_its_uncertainty(tmp_path):
    """The target: the travel of the collapse's centre of mass with mu_r = 0.2, measured on three
    *other* packings (a measurement, with its own sigma); the calibration, on packings 1-3, must find
    0.2 within its reported 95 % interval, with a standard uncertainty under 20 % of 0.2, in at most
    12 evaluations. (com_travel, a mean over every grain, is the quiet metric on 90 grains: the front
    of a deposit this small moves by a grain or two from one packing to the next.)"""
    from toolkit import sweep

    quiet = open("/dev/null", "w")
    path = _small_scene(tmp_path)
    made = sweep.sweep(str(path), [("material.rolling_friction", [PLANTED])], out_dir=tmp_path / "target",
                       seeds=3, first_seed=101, jobs=1, stream=quiet)
    values = [r["scalars"]["com_travel"] for r in made["rows"]]
    target = R.Target("com_travel", float(np.mean(values)), float(np.std(values, ddof=1) / np.sqrt(3)))
    out = tmp_path / "cal"
    vary = [C.parse_vary("material.rolling_friction=0.05:0.6")]
    # one process: an earlier test's in-process run may have started OpenMP, and a fork after that aborts
    r = C.calibrate(str(path), [target], vary, out, seeds=3, jobs=1, stream=quiet)
    v = r["values"]["material.rolling_friction"]
    assert r["budget_used"] <= 12 and r["packings"] == 3 and r["common_random_numbers"] == "packings"
    assert v["interval_95"][0] <= PLANTED <= v["interval_95"][1], v
    assert v["uncertainty"] <= 0.2 * PLANTED, v
    data = json.loads((out / "calibration.json").read_text())
    assert len(data["evaluations"]) == r["budget_used"] and (out / "calibration.png").is_file()

    # resume: the last candidate's runs lost (an interrupted calibration), the same call again
    # reruns only those and gives the same answer
    for run in data["evaluations"][-1]["runs"]:
        shutil.rmtree(run["run_dir"])
    again = C.calibrate(str(path), [target], vary, out, seeds=3, jobs=1, stream=quiet)
    assert again["values"]["material.rolling_friction"]["value"] == pytest.approx(v["value"], rel=1e-9)


def test_a_key_beyond_its_range_is_named_even_when_another_target_is_flat():
    # key a alone sets m1 and its target lies past a's range; m2 does not depend on a or b at all
    # (flat): the flat target must not hide that a is pinned at the end of its range
    def evaluate(evals):
        for e in evals:
            e.values = {"m1": [3.0 * e.x["a"] + 0.1 * e.x["b"] + d for d in (-0.01, 0.0, 0.01)],
                        "m2": [1.0 + d for d in (-0.05, 0.0, 0.05)]}
    r = R.calibrate_core(evaluate, [R.Vary("a", 0.0, 1.0), R.Vary("b", 0.0, 1.0)],
                         [R.Target("m1", 6.0), R.Target("m2", 1.0, 0.05)], 3)
    assert "m2" in r["flat"]
    assert "a" in r["beyond_range"]
    assert any("a" in n and "beyond the range" in n for n in r["notes"])


def test_a_range_end_whose_runs_failed_keeps_a_target_from_being_called_unreachable():
    # y = 10 u, the runs at u = 1 do not count: 8.5 lies beyond what was measured, not beyond the range
    def evaluate(evals):
        for e in evals:
            u = e.x["p"]
            e.values = {"m": [None, None, None] if u > 0.99 else [10.0 * u + 0.01 * j for j in range(3)]}

    r = R.calibrate_core(evaluate, [R.Vary("p", 0.0, 1.0)], [R.Target("m", 8.5)], 3)
    assert r["status"] != "unreachable"
