"""runout sweep: value parsing, the special keys of the dissertation's study, validation before any
run, and a real 2 x 2 sweep (2 friction values x 2 seeds) whose table, plots and physics are checked."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from conftest import small_column, small_column_run
from test_compare import ensure_stop
from toolkit import engines
from toolkit import sweep as S
from toolkit.sweep.manifest import kept, run_scalars
from toolkit.sweep.report import _md_cell
from toolkit.cli import main as cli_main


@pytest.fixture
def stop_written(monkeypatch):
    """Runs whose result.json says how they ended (stop, at_rest), whichever engine wrote them
    (test_compare.ensure_stop); the sweep's worker processes are forked and see the same function."""
    real = engines.simulate

    def simulate(name, scene, out_dir, **kw):
        real(name, scene, out_dir, **kw)
        return ensure_stop(Path(out_dir), scene)

    monkeypatch.setattr(engines, "simulate", simulate)


def test_values_are_toml_literals_split_outside_brackets():
    assert S.split_values("0.2,0.4, 0.6") == ["0.2", "0.4", "0.6"]
    assert S.split_values('[0.001, 0.0015],[0.002,0.003],"a,b"') == ["[0.001, 0.0015]", "[0.002,0.003]", '"a,b"']
    assert S.parse_value("1e4") == 1e4 and isinstance(S.parse_value("3"), int)
    assert S.parse_value("viscous") == "viscous" and S.parse_value("true") is True
    assert S.parse_value("[0.001, 0.0015]") == [0.001, 0.0015]
    assert S.parse_assignment("damping=viscous,local") == ("damping", ["viscous", "local"])
    assert S.parse_assignment("run.duration=0.5", "--set", single=True) == ("run.duration", [0.5])
    for bad in ("material.friction", "=0.3", "material.friction=0.3,,0.4", "a b=1"):
        with pytest.raises(S.SweepError):
            S.parse_assignment(bad)


def test_special_keys(tmp_path):
    sc = small_column(tmp_path / "col")
    assert S.special_changes(sc, "stiffness", 4e4) == {"material.kn": 4e4, "material.kt": 2e4}  # kt/kn kept
    assert S.special_changes(sc, "friction", 0.3) == {"material.friction": 0.3, "material.wall_friction": 0.3}
    assert S.special_changes(sc, "damping", "local") == {"material.damping": "local",
                                                          "material.local_damping": S.DEFAULT_LOCAL_DAMPING}
    assert S.special_changes(sc, "dt_fraction", 0.1) == {"run.dt_fraction": 0.1}
    ch = S.special_changes(sc, "grain_scale", 2.0)
    assert ch == {"packing.radius": [0.002, 0.003]}
    big = S.point_scene(sc, [("grain_scale", 2.0)], tmp_path)
    assert big.packing.radius == (0.002, 0.003) and big.packing.region == sc.packing.region
    lin = S.point_scene(sc, [("template", "standard-linear")], tmp_path)
    assert lin.name == "standard-linear" and lin.path == tmp_path / "scenes" / "standard-linear.toml"


def test_invalid_point_stops_before_any_run(tmp_path):
    sc = small_column(tmp_path / "col")
    with pytest.raises(S.SweepError, match=r"material\.restitution = 1\.5"):
        S.sweep(sc, [("material.restitution", [0.5, 1.5])], out_dir=tmp_path / "out", seeds=1, jobs=1)
    with pytest.raises(S.SweepError, match="did you mean"):
        S.sweep(sc, [("material.frictoin", [0.3])], out_dir=tmp_path / "out", seeds=1, jobs=1)
    with pytest.raises(S.SweepError, match="no such template"):
        S.sweep(sc, [("template", ["no-such-template"])], out_dir=tmp_path / "out", seeds=1, jobs=1)
    assert not (tmp_path / "out" / "runs").exists()


def test_dissertation_study_varies_each_parameter_around_the_standard(tmp_path):
    base_name, groups, seeds = S.study_groups("dissertation")
    assert [g.name for g in groups] == ["damping", "stiffness", "dt_fraction", "friction", "template",
                                        "grain_scale"] and seeds >= 2
    base = S.load_base(base_name, tmp_path)
    for quick in (False, True):
        for g in S.study_groups("dissertation", quick)[1]:
            scenes = [S.point_scene(base, p, tmp_path) for p in g.points]   # every point valid
            same = [sc.raw == base.raw for sc in scenes]
            assert sum(same) == 1, f"{g.name}: the standard value once in each parameter"
            assert len(scenes) >= 2


@pytest.mark.study   # ~30-40 s: make test-studies
def test_sweep_friction_two_values_two_seeds(tmp_path, monkeypatch, capsys, stop_written):
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    small_column(tmp_path / "col")
    out = tmp_path / "out"
    argv = ["sweep", str(tmp_path / "col" / "scene.toml"), "--vary", "friction=0.2,0.6", "--seeds", "2",
            "--jobs", "2", "--set", "run.duration=1.0", "-o", str(out)]
    assert cli_main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    done = [ln for ln in lines if ln.startswith("[")]
    assert len(done) == 4 and done[-1].startswith("[4/4]") and "friction=" in done[0] and "ok" in done[0]
    for f in ("sweep.csv", "sweep.md", "runs.csv", "plots/front_q95_vs_friction.png",
              "plots/h_over_l_vs_friction.png", "runs/friction=0.2/seed-1/result.json",
              "runs/friction=0.6/seed-2/result.json"):
        assert (out / f).is_file(), f
    with open(out / "sweep.csv") as fh:
        rows = {float(r["friction"]): r for r in csv.DictReader(fh)}
    assert set(rows) == {0.2, 0.6}
    for r in rows.values():
        assert r["status"] == "ok 2" and r["n_ok"] == "2"
        assert float(r["front_q95_min"]) <= float(r["front_q95_mean"]) <= float(r["front_q95_max"])
        assert 0 < float(r["front_q95_std"]) <= float(r["front_q95_max"]) - float(r["front_q95_min"])
        assert r["front_x_deposit_mean"]                       # the old fronts stay in the CSV, descriptive
    # Lower Coulomb friction (grain-grain and basal) dissipates less energy per metre travelled, so the
    # collapsed column spreads farther before it stops: longer runout and a smaller H/L.
    lo, hi = rows[0.2], rows[0.6]
    assert float(lo["front_q95_mean"]) > float(hi["front_q95_mean"])
    assert float(lo["front_q95_min"]) > float(hi["front_q95_max"])   # beyond the seed spread
    assert float(lo["h_over_l_mean"]) < float(hi["h_over_l_mean"])
    with open(out / "runs.csv") as fh:
        assert {(r["stop"], r["at_rest"]) for r in csv.DictReader(fh)} == {("at_rest", "true")}
    md = (out / "sweep.md").read_text()
    assert "| friction | N | status |" in md and "±" in md
    # a second call keeps the runs it finds
    assert cli_main(argv) == 0
    assert capsys.readouterr().out.count("(kept;") == 4


def test_cli_errors(tmp_path, capsys):
    small_column(tmp_path / "col")
    scene = str(tmp_path / "col" / "scene.toml")
    assert cli_main(["sweep", scene, "-o", str(tmp_path / "o")]) == 2
    assert "nothing to vary" in capsys.readouterr().err
    assert cli_main(["sweep", scene, "--vary", "material.friction", "-o", str(tmp_path / "o")]) == 2
    assert "expected KEY=VALUE" in capsys.readouterr().err
    assert cli_main(["sweep", scene, "--vary", "friction=0.3", "--vary", "friction=0.4", "-o", str(tmp_path / "o")]) == 2
    assert "given twice" in capsys.readouterr().err


def _row(seed, status="ok", stop="at_rest", at_rest=True, message="", **scalars):
    return {"label": "p", "seed": seed, "status": status, "stop": stop, "at_rest": at_rest,
            "usable": status == "ok" and stop in ("at_rest", "duration", "all_lost"), "message": message,
            "scalars": scalars, "wall_seconds": 1.0}


def test_a_run_not_at_rest_is_counted_but_its_deposit_is_not_averaged():
    # how a run ended comes from its stop fields: a message saying "at rest" changes nothing
    rows = [_row(1, front_q95=0.10, kinetic_peak=1.0), _row(2, front_q95=0.11, kinetic_peak=1.2),
            _row(3, stop="duration", at_rest=False, message="at rest: (a misleading message)",
                 front_q95=0.5, kinetic_peak=1.1)]
    agg = S.aggregate(rows)
    assert agg["status"] == "ok 3 (1 not at rest)" and agg["n_at_rest"] == 2
    assert agg["metrics"]["front_q95"]["n"] == 2 and agg["metrics"]["front_q95"]["mean"] == pytest.approx(0.105)
    assert agg["metrics"]["kinetic_peak"]["n"] == 3 and agg["metrics"]["wall_seconds"]["n"] == 3
    assert any(m.startswith("not at rest") for m in agg["messages"])


def test_sweep_cells_use_the_comparisons_group_statistics_and_flag_clusters():
    # the same numbers and the same cluster rule as runout compare (toolkit.analysis.verdicts.group_stats)
    from toolkit.analysis import verdicts

    vals = [0.186, 0.187, 0.185, 0.327, 0.328]
    s = S.stats(vals)
    g = verdicts.group_stats(vals)
    assert (s["mean"], s["std"], s["min"], s["max"], s["n"]) == (g["mean"], g["sd"], g["min"], g["max"], g["n"])
    assert s["clusters"] and _md_cell(s).endswith("**clusters**")
    assert not S.stats([0.1, 0.11, 0.12])["clusters"]


def test_a_kept_record_without_a_stop_reason_is_run_again(tmp_path):
    # a record written before the structured stop reason cannot say whether its run came to rest
    import json

    t = S.Task(label="p", seed=1, run_dir=str(tmp_path), raw={}, path="x", engine="ref", options={})
    (tmp_path / "result.json").write_text(json.dumps({"status": "ok", "stop": "at_rest", "at_rest": True}))
    (tmp_path / "sweep-run.json").write_text(json.dumps({"identity": t.identity, "status": "ok"}))
    assert kept(t) is None
    (tmp_path / "sweep-run.json").write_text(json.dumps({"identity": t.identity, "status": "ok", "stop": "at_rest",
                                                         **_RECORD}))
    assert kept(t)["stop"] == "at_rest"


_RECORD = {"label": "p", "seed": 1, "scalars": {"front_q90": 0.1}}     # the rest of a record the sweep wrote


@pytest.mark.parametrize("field, value", [("scalars", {"front_q90": "far"}), ("scalars", [1]), ("seed", "1"),
                                          ("label", None)])
def test_a_kept_record_of_another_shape_is_run_again(tmp_path, field, value):
    # the record's metrics go into the sweep's tables: one that is not numbers (edited, forged) is no
    # finished run, so the run is made again rather than a table built from text
    import json

    t = S.Task(label="p", seed=1, run_dir=str(tmp_path), raw={}, path="x", engine="ref", options={})
    (tmp_path / "result.json").write_text(json.dumps({"status": "ok", "stop": "at_rest", "at_rest": True}))
    record = {"identity": t.identity, "status": "ok", "stop": "at_rest", **_RECORD}
    (tmp_path / "sweep-run.json").write_text(json.dumps(record))
    assert kept(t) is not None
    (tmp_path / "sweep-run.json").write_text(json.dumps({**record, field: value}))
    assert kept(t) is None


def test_a_kept_run_ends_as_its_result_says_not_as_its_record_says(tmp_path):
    # --collect trusted a sweep-run.json saying ok beside a result.json saying unstable
    import json

    t = S.Task(label="p", seed=1, run_dir=str(tmp_path), raw={}, path="x", engine="ref", options={})
    (tmp_path / "result.json").write_text(json.dumps({"status": "unstable", "stop": "unstable", "at_rest": False,
                                                      "message": "unstable at step 9"}))
    (tmp_path / "sweep-run.json").write_text(json.dumps({"identity": t.identity, "status": "ok", "stop": "at_rest",
                                                         "at_rest": True, "usable": True, **_RECORD}))
    row = kept(t)
    assert row["status"] == "unstable" and row["stop"] == "unstable" and not row["at_rest"] and not row["usable"]


def test_a_kept_runs_metrics_are_taken_from_its_files_not_from_its_record(tmp_path):
    # a forged number of the right type in sweep-run.json went into the sweep's tables: the tables
    # are the run's, as compare takes them from its files
    import json
    import shutil

    _, shared = small_column_run("ref")
    run = tmp_path / "run"
    shutil.copytree(shared, run)
    t = S.Task(label="p", seed=1, run_dir=str(run), raw={}, path="x", engine="ref", options={})
    truth, note = run_scalars(run)
    assert not note and truth["front_q90"] > 0
    forged = {k: v * 10 if isinstance(v, float) else v for k, v in truth.items()}
    (run / "sweep-run.json").write_text(json.dumps({"identity": t.identity, "status": "ok", "stop": "at_rest",
                                                    "label": "p", "seed": 1, "scalars": forged}))
    row = kept(t)
    assert row is not None and row["scalars"] == truth


def test_each_point_is_judged_against_the_base_scenes_point_else_the_first(tmp_path):
    # a verdict needs a reference: the scene the user started from when it is a grid point (the
    # standard scene of a study), else the table's first point; the plan file keeps it
    sc = small_column(tmp_path / "col")
    mu = sc.material.friction
    p = S.plan(sc, [("material.friction", [0.2, mu, 0.6])], out_dir=tmp_path / "a")
    assert p.groups[0].reference == f"material.friction={S.format_value(mu)}"
    assert S.load_plan(tmp_path / "a").groups[0].reference == p.groups[0].reference
    p = S.plan(sc, [("material.friction", [0.2, 0.6])], out_dir=tmp_path / "b")
    assert p.groups[0].reference == "material.friction=0.2"
    base, groups, _, _ = S.study_plan("dissertation", quick=True)
    p = S.plan(base, out_dir=tmp_path / "study", groups=groups)
    folder = {t.id: Path(t.run_dir).parent.name for t in p.tasks}
    for g in p.groups:           # the standard scene's runs: the one folder "base" every parameter shares
        assert {folder[i] for i in p.point_tasks[(g.name, g.reference)]} == {"base"}, g.name


def test_collect_before_any_run_says_there_is_nothing_to_judge(tmp_path, capsys):
    sc = small_column(tmp_path / "col")
    p = S.plan(sc, [("material.friction", [0.2, 0.6])], out_dir=tmp_path / "p", seeds=2)
    res = S.collect(p)
    (v,) = res["verdicts"]
    assert v["rows"] == [] and "no run of material.friction=0.2 finished" in v["note"]
    assert v["missing"]["group"] == ["material.friction=0.6 seed 1", "material.friction=0.6 seed 2"]
    assert "nothing to judge" in capsys.readouterr().out and "nothing to judge" in res["md"].read_text()


def test_a_tolerance_for_the_verdicts_is_checked_when_planning(tmp_path, capsys):
    sc = small_column(tmp_path / "col")
    p = S.plan(sc, [("material.friction", [0.2, 0.6])], out_dir=tmp_path / "p", tolerances={"front_q95": ("rel", 0.03)})
    assert S.load_plan(tmp_path / "p").meta["tolerances"] == {"front_q95": ["rel", 0.03]} == p.meta["tolerances"]
    with pytest.raises(S.SweepError, match="descriptive metric is never judged"):
        S.plan(sc, [("material.friction", [0.2])], out_dir=tmp_path / "q", tolerances={"front_x": ("abs", 0.01)})
    assert cli_main(["sweep", str(tmp_path / "col" / "scene.toml"), "--vary", "friction=0.2", "--tolerance",
                     "front_q95=fast", "-o", str(tmp_path / "r")]) == 2
    assert "is not a number" in capsys.readouterr().err


def _table_of(points, metric="front_q95"):
    """Table rows of one group as the sweep writes them: each point with a mean, a std and its seeds."""
    return [{"group": "g", "point": pt, "status": "ok 2", "messages": [],
             "metrics": {metric: {"mean": 0.1 + 0.01 * i, "std": 0.002}},
             "values": {metric: [0.099 + 0.01 * i, 0.101 + 0.01 * i]}} for i, pt in enumerate(points)]


def test_a_sweep_over_regions_names_them_by_letter_on_the_axis_and_in_full_under_it(tmp_path):
    # a region's corner list is unreadable as a tick or a legend entry: a letter there, the value below
    from toolkit.sweep.grid import Group
    from toolkit.sweep.report import short_labels, write_plots

    small = [[0.0, 0.0], [0.03, 0.0], [0.03, 0.05], [0.0, 0.05]]
    tall = [[0.0, 0.0], [0.03, 0.0], [0.03, 0.1], [0.0, 0.1]]
    assert short_labels([0.2, 0.6]) == (["0.2", "0.6"], [])
    assert short_labels([small, tall]) == (["A", "B"], ["A = [[0,0],[0.03,0],[0.03,0.05],[0,0.05]]",
                                                        "B = [[0,0],[0.03,0],[0.03,0.1],[0,0.1]]"])
    points = [[("packing.region", r), ("friction", f)] for r in (small, tall) for f in (0.2, 0.6)]
    group = Group(name="g", keys=["packing.region", "friction"], points=points)
    made = write_plots(tmp_path, [group], _table_of(points))
    by_key = {(m["key"], m["metric"]): m for m in made}
    region = by_key[("packing.region", "front_q95")]
    assert Path(region["path"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert region["letters"][0].startswith("packing.region: A = [[0,0]")
    # along friction the regions name the two series: by letter, spelled out under the axes too
    assert by_key[("friction", "front_q95")]["letters"] == region["letters"]


# ---------------------------------------------------------------------------------------------
# a sweep in rounds (--seeds auto): only the points still open run the next round


def test_a_round_grows_only_the_points_asked_for_and_a_shared_run_once(tmp_path):
    # the plan lists exactly the runs asked for, so --collect never counts an unasked run as missing
    from toolkit.analysis import sequential
    from toolkit.sweep.rounds import grow

    base, groups, _, _ = S.study_plan("dissertation", quick=True)
    p = S.plan(base, out_dir=tmp_path / "study", groups=groups, seeds=3, design=sequential.design(5))
    g = p.groups[0]
    other = next(lab for lab in g.labels if lab != g.reference)
    before = len(p.tasks)
    added = grow(p, 5, {(g.name, other), (g.name, g.reference)})
    assert len(added) == 4 and {t.seed for t in added} == {4, 5}
    assert len(p.point_tasks[(g.name, other)]) == len(p.point_tasks[(g.name, g.reference)]) == 5
    assert all(len(p.point_tasks[(h.name, lab)]) == 3 for h in p.groups[1:] for lab in h.labels)
    again = S.load_plan(tmp_path / "study")
    assert len(again.tasks) == before + 4 and again.meta["design"] == {"looks": [3, 5], "alpha": 0.05}
    # the standard point recurs in every table: a table that asks for it again adds no run
    h = p.groups[1]
    assert len(grow(p, 5, {(h.name, h.reference)})) == 0 and len(p.point_tasks[(h.name, h.reference)]) == 5


@pytest.mark.parametrize("design, words", [
    ({"looks": [5, 3], "alpha": 0.05}, "increasing"),
    ({"looks": [3, 5], "alpha": 0.9}, "between 0 and 0.5"),
    ({"looks": "3,5", "alpha": 0.05}, "looks"),
    ("O'Brien-Fleming", "must be a table"),
])
def test_a_plans_design_of_another_shape_is_refused_by_name(tmp_path, design, words):
    # the manifest is data from anyone: its design decides the alpha of every look
    from toolkit.sweep.manifest import plan_design

    with pytest.raises(S.SweepError, match=f"meta.design is not a sequential design.*{words}"):
        plan_design({"design": design}, "out/manifest.json")
    assert plan_design({}, "out/manifest.json") is None


def test_a_sweep_in_rounds_is_not_a_plan_for_shards(tmp_path, capsys):
    # each round is chosen from the last one's verdicts: shards planned ahead cannot know them
    small_column(tmp_path / "col")
    assert cli_main(["sweep", str(tmp_path / "col" / "scene.toml"), "--vary", "friction=0.2,0.5", "--seeds", "auto",
                     "--plan", str(tmp_path / "p")]) == 2
    assert "give -o OUT, not --plan" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


@pytest.mark.study   # ~30-40 s: make test-studies
def test_a_sweep_in_rounds_runs_a_point_only_while_its_verdicts_are_open(tmp_path, monkeypatch, capsys):
    # a point whose pair settled costs no more packings; the reference runs as long as any pair is open; a
    # planted change is called differ
    from conftest import short_column

    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    sc = short_column(tmp_path / "col")
    out = tmp_path / "out"
    argv = ["sweep", str(sc.path), "--vary", "material.friction=0.5,0.1,0.48", "--seeds", "auto:5", "--jobs", "2",
            "-o", str(out)]
    assert cli_main(argv) == 0
    said = capsys.readouterr().out
    assert "round 1 of at most 2: packings 1-3 of 3 grid points (9 runs" in said
    data = json.loads((out / "verdicts.json").read_text())
    assert data["sequential"] == {"looks": [3, 5], "alpha": 0.05}
    p = S.load_plan(out)
    ref = p.groups[0].reference
    runs = {lab: len(p.point_tasks[("sweep", lab)]) for lab in p.groups[0].labels}
    for v in data["verdicts"]:
        judged = v["design"]["judged_looks"]
        heads = [r for r in v["rows"] if r["family"] == "headline"]
        settled_at = max((r["reached_at"] for r in heads), default=None) if all(r["reached_at"] for r in heads) else None
        # the pair ran its first look, and the next only while a headline verdict was open
        assert runs[v["group"]] == (settled_at or 5) and judged[-1] == runs[v["group"]]
        assert f"{v['group']} vs {ref}: " + ("settled by" if settled_at else "open after") in said
    assert runs[ref] == max(runs[lab] for lab in runs if lab != ref)
    # the planted change (friction 0.5 -> 0.1) is found by the packings the rounds asked for
    planted = next(v for v in data["verdicts"] if v["group"].endswith("=0.1"))
    assert any(r["verdict"] == "differ" for r in planted["rows"] if r["family"] == "headline"), planted["rows"]
    assert len(p.tasks) == sum(runs.values())       # the plan lists only the runs asked for
    assert cli_main(argv) == 0                      # a rerun resumes: every run kept
    assert capsys.readouterr().out.count("(kept;") == len(p.tasks)
    assert S.collect(out)["missing"] == []           # nothing asked for is unfinished
