"""Packings in rounds until the verdicts settle (``runout run --seeds auto[:MAX]``, toolkit.rounds): the
design's looks, the verdicts judged at them from real run folders, resuming, and the refusals."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from toolkit import engines
from toolkit.analysis import sequential as seq
from toolkit.analysis.verdicts import HEADLINE_FAMILY, judge_looks
from toolkit.cli import main as cli
from conftest import short_column


def test_a_design_looks_at_the_schedule_and_ends_at_its_maximum():
    # the default is the looks the error rates were simulated for; a maximum off the schedule is the last look,
    # and a scheduled look just below it is dropped rather than split the last look's alpha
    assert seq.design().looks == seq.LOOKS == (3, 5, 8, 12)
    assert seq.design(10).looks == (3, 5, 8, 10) and seq.design(20).looks == (3, 5, 8, 12, 20)
    assert seq.design(3).looks == (3,) and seq.design(3).levels[0] == pytest.approx(0.05)
    for m in (4, 12, 20, 1000):
        assert seq.design(m).levels.sum() == pytest.approx(0.05)
    with pytest.raises(ValueError, match="at least 3 packings"):
        seq.design(2)


def _runs(group: str, values: np.ndarray) -> list:
    """Stand-ins for RunMetrics: one per packing, the headline metrics (and front_q95, the fronts' scale) all
    of value ``values[seed]``."""
    return [SimpleNamespace(seed=s, scene=None, scene_sha256="sha", path=f"{group}/seed-{s}", engine=group, stop="at_rest",
                            why="", deposit_final=True, scalars={k: float(v) for k in (*HEADLINE_FAMILY, "front_q95")})
            for s, v in enumerate(values)]


def test_a_verdict_is_reached_at_the_first_look_that_supports_it_and_stands():
    # a 20 % change, its paired scatter 2 %: t about 17 at 3 packings, short of the first look (9e-5: 210 after
    # Holm), and about 22 at 5, past its 10
    rng = np.random.default_rng(4)
    base = 1.0 + 0.01 * rng.standard_normal(12)
    a, b = _runs("a", base), _runs("b", 1.2 * base + 0.02 * rng.standard_normal(12))
    out = judge_looks(a, b, list(HEADLINE_FAMILY), seq.design(12))
    assert out["design"]["judged_looks"] == [3, 5, 8, 12] and out["paired"]
    for r in out["rows"]:
        assert r["verdict"] == "differ" and r["reached_at"] == 5, r
        assert [x["verdict"] for x in r["looks"]][:2] == ["inconclusive", "differ"]
        assert r["n_a"] == 12 and r["look_alpha"] == pytest.approx(seq.design(12).level(5))


def test_a_look_needs_its_packings_in_both_groups():
    # 7 packings reach the looks at 3 and 5 of a 12-packing design, not the one at 8: the rows say the next look
    base = np.linspace(1.0, 1.02, 7)
    out = judge_looks(_runs("a", base), _runs("b", base * 1.001), list(HEADLINE_FAMILY), seq.design(12))
    assert out["design"]["judged_looks"] == [3, 5] and out["design"]["beyond"] == 2
    assert all(r["n_a"] == 5 for r in out["rows"])
    assert any("next look is at 8" in r["note"] for r in out["rows"] if r["verdict"] == "inconclusive") or \
        all(r["verdict"] != "inconclusive" for r in out["rows"])


@pytest.fixture
def fake_engine(monkeypatch):
    monkeypatch.setitem(engines.REGISTRY, "fake", "fake_engine")
    return "fake"


def test_run_in_rounds_judges_by_the_design_and_a_rerun_keeps_what_finished(tmp_path, fake_engine, capsys):
    # the fake engine keeps the packing at rest, the reference lets it flow: a comparison with an answer
    sc = short_column(tmp_path / "scene", 1, settled=True)
    cmd = ["run", str(sc.path), "--engine", "ref,fake", "--seeds", "auto:4", "-o", str(tmp_path / "out"),
           "--no-progress"]
    assert cli(cmd) == 0
    said = capsys.readouterr().out
    assert "round 1 of at most 2: packings 1-3 of ref, fake" in said
    data = json.loads((tmp_path / "out" / "report" / "metrics.json").read_text())
    assert data["definitions"]["sequential"]["looks"] == [3, 4]
    (v,) = data["verdicts"]
    ran = len(data["groups"]["ref"]["runs"])
    assert ran in (3, 4) and v["design"]["judged_looks"] == [3, 4][:ran - 2]
    for r in v["rows"]:
        assert set(r) >= {"reached_at", "look_alpha", "looks"}
        assert (r["verdict"] == "inconclusive") == (r["reached_at"] is None)
    assert "**Sequential design.**" in (tmp_path / "out" / "report" / "report.md").read_text()
    settled = all(r["verdict"] != "inconclusive" for r in v["rows"] if r["family"] == "headline")
    assert ("fake vs ref: settled by" in said) == settled and ("fake vs ref: open after" in said) == (not settled)
    assert cli(cmd) == 0      # resume: every run kept, none run again
    again = capsys.readouterr().out
    assert again.count("kept") == 2 * ran
    assert cli(cmd[:5] + ["auto:5"] + cmd[6:]) == 0   # a maximum raised after the looks were seen is said so
    assert "judged before under another design" in capsys.readouterr().out
    assert "judged before under another design" in (tmp_path / "out" / "report" / "report.md").read_text()


@pytest.mark.parametrize("argv, words", [
    (["--engine", "ref", "--seeds", "auto"], "only ref to run"),
    (["--engine", "ref,ref", "--seeds", "auto"], "an engine named twice"),
    (["--engine", "ref,nosuch"], "'nosuch' is no engine"),
    (["--engine", "ref,lammps", "--seeds", "auto:2"], "from 3"),
    (["--engine", "ref,lammps", "--seeds", "automatic"], "not an integer"),
])
def test_run_in_rounds_refuses_what_cannot_be_a_study(tmp_path, capsys, argv, words):
    # a study in rounds compares engines from its first look at 3 packings; a typo never runs anything
    sc = short_column(tmp_path / "scene", 1)
    try:
        code = cli(["run", str(sc.path), "-o", str(tmp_path / "out")] + argv)
    except SystemExit as stop:
        code = stop.code
    assert code == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize("record, words", [
    ({"format": "runout-rounds", "designs": [{"looks": ["3"], "alpha": 0.05}]}, "designs[0].looks[0] must be a whole number"),
    ({"format": "runout-rounds", "designs": [{"looks": [3, 5]}]}, "designs[0].alpha is missing"),
    ({"format": "other", "designs": []}, "format must be one of runout-rounds"),
    ({"format": "runout-rounds", "designs": "abc"}, "designs must be a list"),
])
def test_a_rounds_record_of_another_shape_is_refused_by_name(tmp_path, record, words):
    # rounds.json says under which designs a folder was judged: one that is not runout's (edited,
    # forged) is named, field and all, and never read in part
    from toolkit import rounds
    from toolkit.errors import RunoutError

    (tmp_path / rounds.RECORD).write_text(json.dumps(record))
    with pytest.raises(RunoutError, match="move it away") as err:
        rounds.earlier_designs(tmp_path)
    assert words in str(err.value)


def test_a_rounds_record_runout_wrote_is_read_back(tmp_path):
    from toolkit import rounds

    (tmp_path / rounds.RECORD).write_text(json.dumps({"format": "runout-rounds",
                                                      "designs": [{"looks": [3, 5, 8], "alpha": 0.05}]}))
    assert rounds.earlier_designs(tmp_path) == [{"looks": [3, 5, 8], "alpha": 0.05}]


def _row(metric, verdict, interval=None, tolerance=0.01, flags=()):
    return {"metric": metric, "family": "headline", "verdict": verdict, "interval_tost": interval,
            "tolerance": tolerance, "unit": "m", "flags": list(flags), "note": ""}


def test_the_demo_says_one_line_per_engine_settled_or_which_verdict_is_open_and_why():
    # the main job's last lines: an engine settled says its answer and the packings it took; one still open
    # names each open headline metric and where its interval lies against the tolerance; one with no run
    # ended ok says so; secondary metrics never hold a line open
    from toolkit import rounds

    design = seq.design(5)
    data = {"verdicts": [
        {"group": "yade", "reference": "ref", "design": {"packings": 3},
         "rows": [_row("front_q90", "differ"), _row("com_travel", "equivalent"),
                  {**_row("kinetic_peak", "inconclusive"), "family": "secondary"}]},
        {"group": "liggghts", "reference": "ref", "design": {"packings": 5},
         "rows": [_row("front_q90", "inconclusive", [-0.02, 0.005]), _row("com_travel", "inconclusive", [-0.004, 0.003]),
                  _row("h_over_l", "inconclusive", [0.02, 0.03]), _row("deposit_area", "inconclusive", flags=["clusters: 2"])]},
        {"group": "lammps", "reference": "ref", "design": {"packings": 3},
         "rows": [_row("front_q90", "inconclusive", [-0.02, 0.005])]}]}
    lines = rounds.summary_lines({"design": design, "data": data,
                                  "open": {"liggghts": ["front_q90"], "lammps": ["front_q90"], "mine": ["(no run ended ok)"]}})
    assert lines == [
        "yade vs ref: settled by 3 packings: DIFFER on front_q90 (1 of 2 equivalent)",
        "liggghts vs ref: open after 5 packings (the design's last look, 5): front_q90 (its 90 % interval [-0.02, 0.005] m "
        "straddles the tolerance +-0.01); com_travel (its 90 % interval [-0.004, 0.003] m lies inside +-0.01, short of the "
        "level of the look); h_over_l (its 90 % interval [0.02, 0.03] m lies beyond +-0.01, short of the level of the look); "
        "deposit_area (a group splits into clusters)",
        "lammps vs ref: open after 3 packings (stopped before the look at 5): front_q90 (its 90 % interval [-0.02, 0.005] m "
        "straddles the tolerance +-0.01)",
        "mine: no verdict (no run ended ok)"]
