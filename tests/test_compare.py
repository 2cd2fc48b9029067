"""The comparison report: verdicts (equivalent | differ | inconclusive) that the physics bears out,
runs dropped by their stop reason, refusals, figures, metrics.json, animation.

One shared fixture of small-column runs in the reference engine (160 grains, made once per session):
packings 1-20 of the scene as it is (friction 0.5); packings 1-10 again with a planted physics change
(grain and wall friction 0.3); packings 11-15 with friction 0.1 (to mix into a group that is two
groups). The changed runs start from the very packings of the unchanged scene. Hand-written result
folders (:func:`hand_run`) give the cases whose numbers must be known exactly.
"""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import in_processes, settle_packing, short_column, simulate_ref, write_scene
from toolkit import compare, fileio, metrics, results
from toolkit.analysis import verdicts
from toolkit.report import markdown
from toolkit import stats as S
from toolkit.cli import main as cli
from toolkit.errors import RunoutError
from toolkit.particles import Particles, write_csv

PNG = b"\x89PNG\r\n\x1a\n"
HEADLINE = [m.key for m in verdicts.METRICS if m.role == "headline"]

SLICK = {"material.friction": 0.3, "material.wall_friction": 0.3}
ICE = {"material.friction": 0.1, "material.wall_friction": 0.1}


def ensure_stop(run_dir, scene):
    """Until every engine writes result.json's ``stop`` and ``at_rest`` (the engine-contract issue),
    fill them in from what the run did, never from its message: it ended ok before run.duration ->
    at_rest (the only early stop besides every grain leaving), at run.duration -> duration."""
    path = run_dir / "result.json"
    info = json.loads(path.read_text())
    if "stop" in info:
        return info
    if info["status"] != "ok":
        stop = info["status"]
    elif info["lost"] >= info["n_particles"]:
        stop = "all_lost"
    elif info["simulated_time"] < scene.run.duration - 2 * info["dt"]:
        stop = "at_rest"
    else:
        stop = "duration"
    info.update(stop=stop, at_rest=stop == "at_rest")
    fileio.write_json(path, info)
    return info


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("verdicts")
    sc = short_column(root / "scene")
    out = {"base": [], "slick": [], "ice": [], "root": root, "scene": sc}
    seeds = range(1, 21)
    in_processes(settle_packing, [(str(sc.path), s) for s in seeds])   # then every run finds its packing
    jobs = [("base", None, s) for s in seeds]
    for name, change, changed in (("slick", SLICK, seeds), ("ice", ICE, range(11, 16))):
        jobs += [(name, change, s) for s in changed]   # the planted change, from the same settled packing
    in_processes(simulate_ref, [(str(sc.path), str(root / name / f"seed-{s}"), s, change)
                                for name, change, s in jobs])
    for name, change, s in jobs:
        d = root / name / f"seed-{s}"
        ensure_stop(d, sc.with_changes(change) if change else sc)
        out[name].append(d)
    return out


def report(groups, name, root, **kw):
    rep = compare.compare(groups, root / name, **kw)
    return rep, compare.read_metrics(rep.parent)


def rows(data, which="rows"):
    (v,) = data["verdicts"]
    return {r["metric"]: r for r in v[which]}


@pytest.fixture(scope="session")
def same(runs):
    """Packings 1-10 against packings 11-20 of one scene in one engine."""
    return report({"packings 1-10": runs["base"][:10], "packings 11-20": runs["base"][10:]}, "same", runs["root"])


@pytest.fixture(scope="session")
def planted(runs):
    """Packings 1-20 as they are against the same packings with friction 0.3."""
    return report({"friction 0.5": runs["base"], "friction 0.3": runs["slick"]}, "planted", runs["root"],
                  across_scenes=True)


# --- the physics bears the verdicts out ----------------------------------------------------------

@pytest.mark.study
def test_two_disjoint_sets_of_packings_of_one_scene_never_differ_on_the_robust_metrics(same):
    # the same physics from other packings differs only by the scatter it is judged against
    # (Holm keeps the chance of any false differ among the pair's metrics below 5 %)
    verdicts = rows(same[1])
    assert {r["verdict"] for r in verdicts.values()} <= set(S.VERDICTS)
    assert [m for m in HEADLINE if verdicts[m]["verdict"] == "differ"] == []
    assert any(verdicts[m]["verdict"] == "equivalent" for m in HEADLINE)


@pytest.mark.study
def test_a_planted_friction_change_is_called_differ_with_the_stated_power(planted, runs):
    """Friction 0.5 -> 0.3 lets the collapsed column spread farther: over 10 packings the mass fronts
    front_q90 and the centre-of-mass travel grew by about 2 standard deviations of one run (front_q95 by
    1.2: a handful of grains at 160 decide it, and one packing of the ten ran 40 % long). Welch's t at
    20 runs per group, at the strictest Holm level alpha / m, then finds a 2-sd change with power 0.99
    (noncentral t): called differ, and the difference is positive."""
    _, data = planted
    v = rows(data)
    m = data["verdicts"][0]["holm_m"]
    assert S.power_differ(2.0, 1.0, 20, alpha=0.05 / m) >= 0.9
    # the scatter of this fixture bears the stated power out for the two robust metrics
    stats = planted[1]["groups"]["friction 0.5"]["stats"]
    for metric in ("front_q90", "com_travel"):
        sd = stats[metric]
        assert S.power_differ(0.20 * sd["mean"], sd["sd"], 20, alpha=0.05 / m) >= 0.9, metric
        assert v[metric]["verdict"] == "differ" and v[metric]["difference"] > 0, metric
        assert v[metric]["interval"][0] > 0
    assert v["h_over_l"]["verdict"] != "equivalent" and v["h_over_l"]["difference"] < 0


@pytest.mark.study
def test_a_group_of_two_physics_is_flagged_as_two_clusters_and_gets_no_verdict(runs):
    # five runs with friction 0.5 and five with 0.1 in one group: its mean describes no run
    rep, data = report({"friction 0.5": runs["base"][:10], "mixed": runs["base"][15:20] + runs["ice"]}, "mixed",
                       runs["root"], across_scenes=True)
    v = rows(data)
    assert data["groups"]["mixed"]["stats"]["front_q95"]["clusters"]["split"]
    c = v["front_q95"]
    assert c["verdict"] == "inconclusive" and any("clusters in the compared group" in f for f in c["flags"])
    assert "two clusters (5 runs up to" in rep.read_text()
    assert not data["groups"]["friction 0.5"]["stats"]["front_q95"]["clusters"]["split"]


@pytest.mark.study
def test_group_statistics_are_the_runs_own_mass_fronts(same, runs):
    # front_q95 of each run recomputed from final.csv: the mass quantile of x along the floor, from the gate
    sc = runs["scene"]
    ends = []
    for p in runs["base"][:10]:
        f = results.read(p).final
        m = 4.0 / 3.0 * np.pi * f.r**3 * sc.material.density
        ends.append(metrics.mass_quantile(f.x, m, 0.95) - 0.033)
    st = same[1]["groups"]["packings 1-10"]["stats"]["front_q95"]
    assert st["mean"] == pytest.approx(np.mean(ends))
    assert st["sd"] == pytest.approx(np.std(ends, ddof=1))
    row = rows(same[1])["front_q95"]
    assert row["tolerance"] == pytest.approx(0.05 * st["mean"]) and row["tolerance_spec"] == "5 % of front_q95"


@pytest.mark.study
def test_inconclusive_verdicts_name_the_packings_that_would_settle_them(same):
    # the small column scatters by ~8 % per run: 10 packings cannot show its fronts equivalent within 5 %
    v = rows(same[1])
    inc = [r for r in v.values() if r["verdict"] == "inconclusive" and not r["flags"]]
    assert inc, "expected an inconclusive verdict on this small scene"
    for r in inc:
        assert r["packings_needed"] is None or r["packings_needed"] > 10
        # a number planned for the effect's interval end nearest the tolerance, a lower bound where that
        # interval reaches it, or none at all: never the bare estimate's own (the winner's curse)
        assert (r["packings_needed"] is None) or (r["packings_at_least"] is None)
        assert ("would settle it" in r["note"]) == (r["packings_needed"] is not None)
        assert ("at least" in r["note"]) == (r["packings_at_least"] is not None)
    lines = markdown.headline_lines(same[1], roles=("headline", "secondary"))
    assert any("packings per group" in ln for ln in lines)
    assert not any("agree" in ln for ln in lines)


@pytest.mark.study
def test_the_report_leads_with_the_mass_based_headline_table(same):
    rep, _ = same
    text = rep.read_text()
    assert text.index("## Headline verdicts") < text.index("## Secondary metrics") \
        < text.index("## Descriptive metrics (never judged)")
    head = text[text.index("## Headline verdicts"):text.index("## Secondary metrics")]
    assert "| front_q90 |" in head and "| com_travel |" in head and "front_x_deposit" not in head
    assert "| front_q50 |" not in head                     # secondary: its own table below
    first = head.split("\n")[2]
    assert first.startswith("**packings 11-20 vs packings 1-10: ") and "within the headline family" in first
    assert "agree" not in text


@pytest.mark.study
def test_holm_runs_within_each_family_so_secondary_metrics_do_not_dilute_the_headline(same):
    # 4 headline p-values are adjusted among themselves: a secondary metric changes none of them
    _, data = same
    (v,) = data["verdicts"]
    assert v["holm"]["headline"] == v["holm_m"] == 4 and v["holm"]["secondary"] >= 10
    head = [r for r in v["rows"] if r["family"] == "headline"]
    assert [r["metric"] for r in head] == list(verdicts.HEADLINE_FAMILY) == v["headline_family"]
    np.testing.assert_allclose([r["p_adjusted"] for r in head], S.holm(np.array([r["p"] for r in head])))
    assert {r["family"] for r in v["rows"]} == {"headline", "secondary"}


@pytest.mark.study
def test_a_users_question_declares_its_own_headline_family(runs, capsys):
    # --metrics: the metrics a question is about are the family Holm runs over, and lead the report
    from toolkit.cli import main as cli

    out = runs["root"] / "question"
    argv = ["compare", "a=" + str(runs["base"][0]), "a=" + str(runs["base"][1]), "b=" + str(runs["base"][2]),
            "b=" + str(runs["base"][3]), "--metrics", "front_q95,depth_max", "-o", str(out)]
    assert cli(argv) == 0
    (v,) = compare.read_metrics(out)["verdicts"]
    assert v["headline_family"] == ["front_q95", "depth_max"] and v["holm"]["headline"] == 2
    assert "headline family, Holm over 2" in capsys.readouterr().out
    for bad, words in (("front_x", "descriptive"), ("front_q9", "did you mean"), (",", "at least one")):
        assert cli(["compare", str(runs["base"][0]), str(runs["base"][1]), "--metrics", bad, "-o", str(out)]) == 2
        assert words in capsys.readouterr().err


@pytest.mark.study
def test_runs_of_two_engines_from_the_same_packings_are_judged_by_the_paired_test(runs):
    # a copy of each run as another engine, its deposit shifted by 1 +- 0.2 mm: the packing-to-packing
    # scatter (mm) cancels in the paired differences, which Welch's test cannot do
    g = np.random.default_rng(7)
    other = []
    for p in runs["base"][:6]:
        q = runs["root"] / "other" / p.name
        shutil.copytree(p, q, dirs_exist_ok=True)
        info = json.loads((q / "result.json").read_text())
        info["engine"] = "other"
        fileio.write_json(q / "result.json", info)
        res = results.read(q)
        f = res.final
        write_csv(q / "final.csv", Particles(f.x + g.normal(1e-3, 2e-4), f.y, f.r, f.vx, f.vy, f.omega), res.ids)
        other.append(q)
    _, data = report(runs["base"][:6] + other, "paired", runs["root"])
    (v,) = data["verdicts"]
    assert v["paired"] and v["paired_seeds"] == [1, 2, 3, 4, 5, 6]
    r = rows(data)["com_travel"]
    assert r["test"] == "paired t" and r["difference"] == pytest.approx(1e-3, abs=3e-4)
    from scipy.stats import ttest_ind, ttest_rel

    a = [data["runs"][str(p)]["metrics"]["com_travel"] for p in runs["base"][:6]]
    b = [data["runs"][str(p)]["metrics"]["com_travel"] for p in other]
    assert r["p"] == pytest.approx(ttest_rel(b, a).pvalue)
    assert r["p"] < 0.01 < ttest_ind(b, a, equal_var=False).pvalue


# --- runs dropped by how they ended -----------------------------------------------------------------

@pytest.mark.study
def test_a_result_without_stop_is_excluded_as_failed_and_named(runs):
    # nothing says how it ended: its message is not read, and it does not count
    bad = runs["root"] / "no-stop"
    shutil.copytree(runs["base"][2], bad, dirs_exist_ok=True)
    info = json.loads((bad / "result.json").read_text())
    info.pop("stop"), info.pop("at_rest")
    info["message"] = "at rest: kinetic energy below 0.0001 x its peak"
    fileio.write_json(bad / "result.json", info)
    rep, data = report({"a": runs["base"][:2] + [bad], "b": runs["base"][3:5]}, "no-stop", runs["root"])
    (e,) = data["excluded"]
    assert e["run"] == str(bad) and e["stop"] == "unknown" and "treated as failed" in e["reason"]
    assert str(bad) not in data["groups"]["a"]["runs"]
    assert "has no 'stop'" in rep.read_text()


@pytest.mark.study
def test_unstable_runs_are_excluded_with_their_reason(runs):
    # an unstable run has no trustworthy deposit; it must not bias the means but must be seen
    bad = runs["root"] / "unstable-run"
    shutil.copytree(runs["base"][2], bad, dirs_exist_ok=True)
    info = json.loads((bad / "result.json").read_text())
    info.update(status="unstable", stop="unstable", at_rest=False, message="the total energy grew by more than 5 %")
    fileio.write_json(bad / "result.json", info)
    rep, data = report({"a": runs["base"][:2] + [bad], "b": runs["base"][3:5]}, "unstable", runs["root"])
    assert [e["run"] for e in data["excluded"]] == [str(bad)]
    assert "the total energy grew by more than 5 %" in rep.read_text()


@pytest.mark.study
def test_a_run_still_moving_at_its_duration_is_dropped_from_the_deposit_verdicts_only(runs):
    # its deposit is not final (it depends on the chosen duration); its energy peak is a fact
    moving = runs["root"] / "moving"
    shutil.copytree(runs["base"][4], moving, dirs_exist_ok=True)
    info = json.loads((moving / "result.json").read_text())
    info.update(stop="duration", at_rest=False)
    fileio.write_json(moving / "result.json", info)
    rep, data = report({"a": runs["base"][:4] + [moving], "b": runs["base"][10:15]}, "moving", runs["root"])
    v = rows(data)
    assert v["front_q95"]["n_a"] == 4 and v["kinetic_peak"]["n_a"] == 5
    (d,) = data["verdicts"][0]["dropped"]
    assert d["run"] == str(moving) and d["stop"] == "duration" and d["metrics"] == "deposit"
    assert data["runs"][str(moving)]["final"] is False
    assert "**not final**" in rep.read_text()
    assert any("dropped from the deposit metrics" in ln for ln in markdown.headline_lines(data))


# --- hand-written result folders -------------------------------------------------------------------

FLOOR = """
[scene]
name = "hand"
[material]
density = 2650.0
kn = 1.0e4
kt = 5.0e3
[[wall]]
id = "floor"
points = [[-0.01, 0.0], [1.0, 0.0]]
[[wall]]
id = "gate"
points = [[0.02, 0.0], [0.02, 0.2]]
[packing]
file = "particles.csv"
[release]
kind = "gate"
wall = "gate"
[run]
duration = 1.0
"""


def layer(x0, length, layers, r=0.001):
    """Touching grains of radius r (m) from x0 over ``length`` m, ``layers`` deep, on y = 0."""
    nx = int(round(length / (2 * r)))
    i, j = np.meshgrid(np.arange(nx), np.arange(layers), indexing="ij")
    x, y = x0 + r + 2 * r * i.ravel(), r + 2 * r * j.ravel()
    return Particles.at_rest(x, y, np.full(x.shape, r))


def hand_run(folder, scene, initial, final, seed, engine="hand", stop="at_rest"):
    """A run folder in the common layout, written by hand: result.json (with stop and at_rest),
    final.csv and two frames (initial, final)."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(scene.packing.file, folder / scene.packing.file.name)  # the scene rebuilds beside the run
    info = results.base_info(scene, engine, "0", seed)
    info.update(status="ok", stop=stop, at_rest=stop == "at_rest", message="written by hand",
                n_particles=len(initial), simulated_time=0.5)
    fw = results.FrameWriter(folder)
    ids0 = np.arange(len(initial))
    fw.write(0.0, initial, ids0)
    ids = np.arange(len(final))
    fw.write(0.5, final, ids)
    write_csv(folder / "final.csv", final, ids)
    fileio.write_json(folder / "result.json", info)
    return folder


@pytest.fixture(scope="module")
def hand(tmp_path_factory):
    root = tmp_path_factory.mktemp("hand")
    sc = write_scene(root / "scene", FLOOR, particles=[(0.01, 0.001, 0.001)])
    return root, sc


@pytest.mark.parametrize("depths, lengths, verdict", [
    (1 + 0.02 * np.linspace(-1, 1, 5), [0.2] * 5, "differ"),
    ([1.0, 1.0], [0.02, 0.38], "inconclusive")])
def test_a_four_fold_deposit_can_never_read_as_equivalent(hand, depths, lengths, verdict):
    # deposits one and four layers deep: the area differs 4x; with five runs of a small scatter (the
    # layers a little more or less compacted) the verdict is differ, with two runs of a huge scatter
    # (0.02 and 0.38 m long) inconclusive - never equivalent
    root, sc = hand
    col = layer(0.0, 0.02, 20)
    folders = {"thin": [], "thick": []}
    for k, (depth, length) in enumerate(zip(depths, lengths)):
        thick = layer(0.02, length, 4)
        thick = Particles.at_rest(thick.x, thick.y * depth, thick.r)
        folders["thin"].append(hand_run(root / verdict / "thin" / f"seed-{k}", sc, col, layer(0.02, 0.2, 1), k))
        folders["thick"].append(hand_run(root / verdict / "thick" / f"seed-{k}", sc, col, thick, k))
    _, data = report(folders, f"area-{verdict}", root)
    r = rows(data)["deposit_area"]
    assert r["mean_b"] / r["mean_a"] == pytest.approx(4.0, rel=0.05)
    assert r["verdict"] == verdict


def test_mass_fronts_of_hand_written_deposits_are_their_mass_quantiles_from_the_gate(hand):
    # a uniform layer from the gate (x = 0.02) over L = 0.198 m (33 profile bins): the q-front is q L
    root, sc = hand
    col = layer(0.0, 0.02, 20)
    folders = [hand_run(root / "uniform" / f"seed-{k}", sc, col, layer(0.02, 0.198, 1), k) for k in range(3)]
    _, data = report(folders, "uniform", root)
    st = data["groups"]["hand"]["stats"]
    for q in (50, 90, 95):
        assert st[f"front_q{q}"]["mean"] == pytest.approx(q / 100 * 0.198, abs=1e-9)
    assert st["mass_behind_release"]["mean"] == 0.0
    assert st["deposit_area"]["mean"] == pytest.approx(0.198 * 0.002)
    assert st["depth_mean"]["mean"] == pytest.approx(0.002)


# --- refusals, figures, files, CLI ----------------------------------------------------------------

@pytest.mark.study
def test_runs_of_different_scenes_are_refused_naming_them(runs):
    # comparing different scenes as if they were one would call physics a code difference
    with pytest.raises(RunoutError, match="different scenes") as err:
        compare.compare(runs["base"][:2] + runs["slick"][:2], runs["root"] / "refused")
    assert str(runs["slick"][0]) in str(err.value) and "--across-scenes" in str(err.value)
    assert not (runs["root"] / "refused" / "report.md").exists()


@pytest.mark.study
def test_a_parameter_study_names_the_scene_keys_that_differ(planted):
    rep, data = planted
    assert set(data["differing_keys"]) == {"material.friction", "material.wall_friction"}
    assert "`material.friction`" in rep.read_text()


@pytest.mark.study
def test_figures_exist_and_are_nonempty_pngs(same):
    rep, data = same
    names = set(data["figures"].values())
    assert {"mass_along_path.png", "deposit_profiles.png", "front_position.png", "kinetic_energy.png",
            "final_positions.png"} <= names
    for name in names:
        blob = (rep.parent / name).read_bytes()
        assert blob.startswith(PNG) and len(blob) > 1000
        assert f"]({name})" in rep.read_text()


@pytest.mark.study
def test_metrics_json_round_trips_and_keeps_the_verdict_rows(same):
    # what the report says can be reloaded and rewritten without loss; each row carries its numbers
    rep, data = same
    text = (rep.parent / "metrics.json").read_text()
    assert json.dumps(json.loads(text), indent=2) + "\n" == text
    for r in data["verdicts"][0]["rows"]:
        assert r["verdict"] in S.VERDICTS
        assert {"interval", "tolerance", "p", "p_adjusted", "p_tost", "packings_needed", "flags"} <= set(r)
    run = data["groups"]["packings 11-20"]["runs"][0]
    res = results.read(run)
    assert data["runs"][run]["metrics"]["front_x"] == pytest.approx(float((res.final.x + res.final.r).max()))
    assert data["runs"][run]["stop"] == "at_rest" and data["runs"][run]["final"] is True


@pytest.mark.study
def test_declared_differences_are_repeated_in_the_report(runs):
    # what an engine says it cannot reproduce belongs next to its numbers
    fake = runs["root"] / "declared"
    shutil.copytree(runs["base"][3], fake, dirs_exist_ok=True)
    info = json.loads((fake / "result.json").read_text())
    info.update(engine="other", differences=["disks have sphere inertia"])
    fileio.write_json(fake / "result.json", info)
    rep, _ = report(runs["base"][:2] + [fake], "declared", runs["root"])
    assert "- other: disks have sphere inertia" in rep.read_text()


@pytest.mark.study
def test_scene_keys_come_from_scene_files_when_result_json_lacks_them(runs):
    # older runs hold no scene_raw; the scene files given to compare name the differing key
    folders = []
    for p in (runs["base"][0], runs["slick"][0]):
        q = runs["root"] / "no-raw" / p.parent.name
        shutil.copytree(p, q, dirs_exist_ok=True)
        info = json.loads((q / "result.json").read_text())
        info.pop("scene_raw", None)
        fileio.write_json(q / "result.json", info)
        shutil.rmtree(q / "inputs", ignore_errors=True)
        folders.append(q)
    scenes = [runs["scene"], runs["scene"].with_changes(SLICK)]
    data = compare.read_metrics(compare.compare(folders, runs["root"] / "report-no-raw", across_scenes=True,
                                                scenes=scenes).parent)
    assert "material.friction" in data["differing_keys"]


@pytest.mark.study
def test_cli_compare_prints_the_verdicts_and_takes_tolerances(runs, capsys):
    # OUT of `runout run --seeds K` is one argument; the verdict words are the three, never "agree"
    out = runs["root"] / "cli-report"
    assert cli(["compare", str(runs["base"][0].parent), "-o", str(out)]) == 0
    assert "one group (ref)" in capsys.readouterr().out
    argv = ["compare", *(f"a={p}" for p in runs["base"][:5]), *(f"b={p}" for p in runs["base"][5:10]),
            "-o", str(out), "--tolerance", "front_q95=30%", "--tolerance", "depth_max=0.01"]
    assert cli(argv) == 0
    text = capsys.readouterr().out
    assert "b vs a" in text and "equivalent:" in text and "agree" not in text
    v = rows(compare.read_metrics(out))
    assert v["front_q95"]["tolerance_spec"] == "30 % of front_q95" and v["depth_max"]["tolerance"] == 0.01
    assert cli(["compare", str(runs["base"][0]), "-o", str(out), "--tolerance", "com_travl=3%"]) == 2
    assert "did you mean 'com_travel'" in capsys.readouterr().err
    assert cli(["compare", str(runs["base"][0]), str(runs["slick"][0]), "-o", str(runs["root"] / "cli-x")]) == 2
    assert "different scenes" in capsys.readouterr().err


@pytest.mark.study
def test_compare_sequential_judges_at_the_looks_and_finds_a_planted_change_but_no_null_one(runs, capsys):
    # `compare --sequential MAX`: the design `run --seeds auto:MAX` judges by, applied to finished runs; the
    # planted friction change differs on a headline metric by a look, two disjoint sets of one scene never do
    out = runs["root"] / "cli-sequential"
    argv = ["compare", *(f"base={p}" for p in runs["base"][:12]), *(f"slick={p}" for p in runs["slick"][:12]),
            "-o", str(out), "--sequential", "12", "--across-scenes"]
    assert cli(argv) == 0
    (v,) = compare.read_metrics(out)["verdicts"]
    assert v["design"]["judged_looks"] == [3, 5, 8, 12]
    heads = [r for r in v["rows"] if r["family"] == "headline"]
    assert any(r["verdict"] == "differ" and r["reached_at"] in (3, 5, 8, 12) for r in heads), heads
    null = ["compare", *(f"a={p}" for p in runs["base"][:8]), *(f"b={p}" for p in runs["base"][8:16]),
            "-o", str(runs["root"] / "cli-sequential-null"), "--sequential", "8"]
    assert cli(null) == 0
    (v,) = compare.read_metrics(runs["root"] / "cli-sequential-null")["verdicts"]
    assert not [r["metric"] for r in v["rows"] if r["verdict"] == "differ"]
    capsys.readouterr()


@pytest.mark.parametrize("info, usable, final", [
    ({"status": "ok", "stop": "at_rest", "at_rest": True}, True, True),
    ({"status": "ok", "stop": "duration", "at_rest": False}, True, False),
    ({"status": "ok", "stop": "all_lost", "at_rest": False}, True, False),
    ({"status": "unstable", "stop": "unstable", "at_rest": False}, False, False),
    ({"status": "failed", "stop": "failed", "at_rest": False}, False, False),
    ({"status": "ok", "stop": "interrupted", "at_rest": False}, False, False),
    ({"status": "ok", "message": "at rest: kinetic energy below 0.0001 x its peak"}, False, False),
    ({"status": "ok", "stop": "sleeping", "at_rest": True}, False, False)])
def test_how_a_run_ended_is_read_from_stop_and_at_rest_alone(info, usable, final):
    # usable: its flow metrics count; final: its deposit does too. A message is never read.
    stop, at_rest, ok, why = compare.run_stop(info)
    assert (ok, ok and at_rest) == (usable, final)
    assert (why == "") == final


def test_tolerance_specs_are_percentages_or_absolute_values():
    assert verdicts.parse_tolerance("front_q50=3%") == ("front_q50", ("rel", 0.03))
    assert verdicts.parse_tolerance("depth_max=0.002") == ("depth_max", ("abs", 0.002))
    assert verdicts.parse_tolerance("mass_fraction:bench=0.05") == ("mass_fraction:bench", ("abs", 0.05))
    for bad in ("front_q50", "front_q50=-1%", "front_q50=abc", "front_x=3%"):
        with pytest.raises(RunoutError):
            verdicts.parse_tolerance(bad)


@pytest.mark.study
def test_animate_writes_a_gif_with_a_frame_per_output(runs):
    from PIL import Image

    gif = runs["root"] / "flow.gif"
    assert cli(["animate", str(runs["base"][0]), "-o", str(gif), "--color", "radius"]) == 0
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    with Image.open(gif) as im:
        assert im.n_frames == len(results.read(runs["base"][0]).frames)


@pytest.mark.study
def test_two_models_of_one_engine_are_two_groups_never_pooled(runs):
    # YADE's exact and native models are different physics: pooled into one "yade" group their
    # spread would be the models' difference, and each model's declared differences its own
    groups = []
    for k, model in enumerate(("exact", "native", "exact", "native")):
        d = runs["root"] / f"model-{k}"
        shutil.copytree(runs["base"][k], d, dirs_exist_ok=True)
        info = json.loads((d / "result.json").read_text())
        info.update(engine="yade", engine_model=model, differences=[f"the {model} model's difference"])
        fileio.write_json(d / "result.json", info)
        groups.append(d)
    rep, data = report(groups, "models", runs["root"])
    assert set(data["groups"]) == {"yade exact", "yade native"}
    assert data["declared_differences"]["yade native"] == ["the native model's difference"]
    assert "| yade native | yade native | " in rep.read_text()


@pytest.mark.study
def test_the_report_and_metrics_json_say_what_made_them(same, runs):
    # a number in a report traces to the code, the command and the engines that made it
    import toolkit

    rep, data = same
    assert data["format"] == "runout-metrics 1"
    assert data["provenance"]["runout_version"] == toolkit.__version__ and data["provenance"]["command"]
    run = next(iter(data["runs"].values()))
    assert run["provenance"]["runout_version"] == toolkit.__version__ and run["engine_version"]
    assert data["groups"]["packings 1-10"]["scene_sha256"] == [runs["scene"].sha256]
    text = rep.read_text()
    assert "## Provenance" in text and f"This report: runout {toolkit.__version__}, command `" in text
    assert f"`{runs['scene'].sha256[:16]}`" in text


def test_an_animation_is_as_wide_as_asked_and_cropped_to_the_grains(tmp_path):
    # a long slope drawn whole made millimetre grains a pixel wide: the view is the grains' extent
    from PIL import Image

    from toolkit import engines
    from toolkit.cli import main as cli
    from toolkit.cli.animate import view_box
    from test_provenance import FEW, GRAINS

    sc = write_scene(tmp_path / "s", FEW.replace("[0.1, 0.0]]", "[3.0, 0.0]]").replace("[0.12, 0.06]", "[3.1, 0.06]"),
                     GRAINS)
    engines.simulate("ref", sc, tmp_path / "run", progress=False)
    gif = tmp_path / "flow.gif"
    assert cli(["animate", str(tmp_path / "run"), "-o", str(gif), "--width", "640"]) == 0
    with Image.open(gif) as im:
        assert im.size[0] == 640
    res = results.read(tmp_path / "run")
    frames = [(t, *results.read_frame(p)) for t, p in res.frames]
    seg = np.array([[0.0, 0.0, 3.0, 0.0]])
    x0, x1, _, _ = view_box(frames, seg, "grains")
    assert x0 > 0.0 and x1 < 0.2                  # the grains' 2-8 cm, not the 3 m floor
    assert view_box(frames, seg, "walls")[1] > 3.0
