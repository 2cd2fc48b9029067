"""The comparison report: verdicts against the seed spread, refusals, figures, metrics.json, animation.

Runs of the small column in the reference engine are made once for the module: seeds 1-6 of the
scene as it is, and seeds 1-2 of the same scene with slippery grains (friction 0.15 instead of 0.5).
"""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import small_column
from toolkit import compare, engines, metrics, results
from toolkit.cli import main as cli
from toolkit.errors import RunoutError

RUNOUT = ("front_x_deposit", "front_x_p99", "front_travel", "along_path", "com_travel")
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    out = {"base": [], "slick": []}
    for s in range(1, 7):
        sc = small_column(root / "scenes" / f"base-{s}", s)
        engines.simulate("ref", sc, root / "base" / f"seed-{s}", seed=s, progress=False)
        out["base"].append(root / "base" / f"seed-{s}")
    for s in (1, 2):
        sc = small_column(root / "scenes" / f"slick-{s}", s).with_changes(
            {"material.friction": 0.15, "material.wall_friction": 0.15})
        engines.simulate("ref", sc, root / "slick" / f"seed-{s}", seed=s, progress=False)
        out["slick"].append(root / "slick" / f"seed-{s}")
    out["root"] = root
    return out


@pytest.fixture(scope="module")
def same(runs):
    """Report of seeds 1-3 against seeds 4-6 of one scene in one engine."""
    report = compare.compare({"seeds 1-3": runs["base"][:3], "seeds 4-6": runs["base"][3:]},
                             runs["root"] / "report-same")
    return report, compare.read_metrics(report.parent)


@pytest.fixture(scope="module")
def across(runs):
    """Report of the scene against its slippery variant (a parameter study)."""
    report = compare.compare(runs["base"][:3] + runs["slick"], runs["root"] / "report-across", across_scenes=True)
    return report, compare.read_metrics(report.parent)


def rows(data):
    (v,) = data["verdicts"]
    return {r["metric"]: r for r in v["rows"]}


def test_two_sets_of_seeds_of_one_engine_agree_on_the_runout(same):
    # the same physics from different packings differs only by the seed scatter it is judged against
    verdicts = rows(same[1])
    for m in RUNOUT:
        assert verdicts[m]["verdict"] == "agree", (m, verdicts[m])


def test_spread_is_twice_the_sample_standard_deviation_over_seeds(same, runs):
    # the spread is computed from the runs' own deposit ends, recomputed here from final.csv
    ends = [metrics.front(results.read(p).final.x, results.read(p).final.r)["front_x_deposit"]
            for p in runs["base"][:3]]
    st = same[1]["groups"]["seeds 1-3"]["stats"]["front_x_deposit"]
    assert st["mean"] == pytest.approx(np.mean(ends))
    assert st["spread"] == pytest.approx(2 * np.std(ends, ddof=1))


def test_slippery_grains_differ_on_runout_and_the_report_names_metric_and_key(across):
    # lower friction lets the column spread farther than the seed scatter can explain
    report, data = across
    verdicts = rows(data)
    assert verdicts["front_x_deposit"]["verdict"] == "differ"
    assert verdicts["front_x_deposit"]["difference"] > 0
    assert set(data["differing_keys"]) == {"material.friction", "material.wall_friction"}
    text = report.read_text()
    assert "differ on front_x_deposit" in text
    assert "`material.friction`" in text and "`material.wall_friction`" in text


def test_runs_of_different_scenes_are_refused_naming_them(runs):
    # comparing different scenes as if they were one would call physics a code difference
    with pytest.raises(RunoutError, match="different scenes") as err:
        compare.compare(runs["base"][:2] + runs["slick"], runs["root"] / "refused")
    assert str(runs["slick"][0]) in str(err.value) and "--across-scenes" in str(err.value)
    assert not (runs["root"] / "refused" / "report.md").exists()


def test_figures_exist_and_are_nonempty_pngs(same):
    report, data = same
    names = set(data["figures"].values())
    assert {"deposit_profiles.png", "front_position.png", "kinetic_energy.png", "final_positions.png"} <= names
    for name in names:
        blob = (report.parent / name).read_bytes()
        assert blob.startswith(PNG) and len(blob) > 1000
        assert f"]({name})" in report.read_text()


def test_metrics_json_round_trips(same):
    # what the report says can be reloaded and rewritten without loss
    report, data = same
    text = (report.parent / "metrics.json").read_text()
    assert json.dumps(json.loads(text), indent=2) + "\n" == text
    run = str(same[1]["groups"]["seeds 4-6"]["runs"][0])
    res = results.read(run)
    assert data["runs"][run]["metrics"]["front_x"] == pytest.approx(float((res.final.x + res.final.r).max()))


def test_runs_that_did_not_finish_are_listed_and_excluded_with_their_reason(runs):
    # an unstable run has no trustworthy deposit; it must not bias the means but must be seen
    bad = runs["root"] / "unstable-run"
    shutil.copytree(runs["base"][2], bad, dirs_exist_ok=True)
    info = json.loads((bad / "result.json").read_text())
    info.update(status="unstable", message="the total energy grew by more than 5 %")
    (bad / "result.json").write_text(json.dumps(info))
    report = compare.compare({"a": runs["base"][:2] + [bad], "b": runs["base"][3:5]}, runs["root"] / "report-bad")
    data = compare.read_metrics(report.parent)
    assert [e["run"] for e in data["excluded"]] == [str(bad)]
    assert str(bad) not in data["groups"]["a"]["runs"]
    assert "the total energy grew by more than 5 %" in report.read_text()


def test_declared_differences_are_repeated_in_the_report(runs):
    # what an engine says it cannot reproduce belongs next to its numbers
    fake = runs["root"] / "declared"
    shutil.copytree(runs["base"][3], fake, dirs_exist_ok=True)
    info = json.loads((fake / "result.json").read_text())
    info.update(engine="other", differences=["disks have sphere inertia"])
    (fake / "result.json").write_text(json.dumps(info))
    report = compare.compare(runs["base"][:2] + [fake], runs["root"] / "report-declared")
    assert "- other: disks have sphere inertia" in report.read_text()


def test_scene_keys_come_from_scene_files_when_result_json_lacks_them(runs):
    # older runs hold no scene_raw; the scene files given to compare name the differing key
    folders = []
    for p in (runs["base"][0], runs["slick"][0]):
        q = runs["root"] / "no-raw" / p.parent.name
        shutil.copytree(p, q, dirs_exist_ok=True)
        info = json.loads((q / "result.json").read_text())
        info.pop("scene_raw", None)
        (q / "result.json").write_text(json.dumps(info))
        folders.append(q)
    scenes = [small_column(runs["root"] / "scenes" / "base-1", 1),
              small_column(runs["root"] / "scenes" / "slick-1", 1).with_changes(
                  {"material.friction": 0.15, "material.wall_friction": 0.15})]
    data = compare.read_metrics(compare.compare(folders, runs["root"] / "report-no-raw", across_scenes=True,
                                                scenes=scenes).parent)
    assert "material.friction" in data["differing_keys"]


def test_cli_compare_finds_runs_below_a_folder_and_refuses_mixed_scenes(runs, capsys):
    # OUT of `runout run --seeds K` is one argument; a parameter study needs --across-scenes
    assert cli(["compare", str(runs["root"] / "base"), "-o", str(runs["root"] / "cli-report")]) == 0
    data = compare.read_metrics(runs["root"] / "cli-report")
    assert len(data["groups"]["ref"]["runs"]) == 6
    assert cli(["compare", str(runs["base"][0]), str(runs["slick"][0]), "-o", str(runs["root"] / "cli-x")]) == 2
    assert "different scenes" in capsys.readouterr().err
    assert cli(["compare", str(runs["base"][0]), str(runs["slick"][0]), "-o", str(runs["root"] / "cli-x"),
                "--across-scenes"]) == 0


def test_animate_writes_a_gif_with_a_frame_per_output(runs):
    from PIL import Image

    gif = runs["root"] / "flow.gif"
    assert cli(["animate", str(runs["base"][0]), "-o", str(gif), "--color", "radius"]) == 0
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    with Image.open(gif) as im:
        assert im.n_frames == len(results.read(runs["base"][0]).frames)
