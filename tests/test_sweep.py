"""runout sweep: value parsing, the special keys of the dissertation's study, validation before any
run, and a real 2 x 2 sweep (2 friction values x 2 seeds) whose table, plots and physics are checked."""
from __future__ import annotations

import csv

import pytest

from conftest import small_column
from toolkit import sweep as S
from toolkit.cli import main as cli_main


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


def test_sweep_friction_two_values_two_seeds(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    small_column(tmp_path / "col")
    out = tmp_path / "out"
    argv = ["sweep", str(tmp_path / "col" / "scene.toml"), "--vary", "friction=0.2,0.6", "--seeds", "2",
            "--jobs", "2", "--set", "run.duration=1.0", "-o", str(out)]
    assert cli_main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    done = [ln for ln in lines if ln.startswith("[")]
    assert len(done) == 4 and done[-1].startswith("[4/4]") and "friction=" in done[0] and "ok" in done[0]
    for f in ("sweep.csv", "sweep.md", "runs.csv", "plots/front_x_deposit_vs_friction.png",
              "plots/H_over_L_vs_friction.png", "runs/friction=0.2/seed-1/result.json",
              "runs/friction=0.6/seed-2/result.json"):
        assert (out / f).is_file(), f
    with open(out / "sweep.csv") as fh:
        rows = {float(r["friction"]): r for r in csv.DictReader(fh)}
    assert set(rows) == {0.2, 0.6}
    for r in rows.values():
        assert r["status"] == "ok 2" and r["n_ok"] == "2"
        assert float(r["front_x_deposit_min"]) <= float(r["front_x_deposit_mean"]) <= float(r["front_x_deposit_max"])
        assert 0 < float(r["front_x_deposit_std"]) <= float(r["front_x_deposit_max"]) - float(r["front_x_deposit_min"])
    # Lower Coulomb friction (grain-grain and basal) dissipates less energy per metre travelled, so the
    # collapsed column spreads farther before it stops: longer runout and a smaller H/L.
    lo, hi = rows[0.2], rows[0.6]
    assert float(lo["front_x_deposit_mean"]) > float(hi["front_x_deposit_mean"])
    assert float(lo["front_x_deposit_min"]) > float(hi["front_x_deposit_max"])   # beyond the seed spread
    assert float(lo["H_over_L_mean"]) < float(hi["H_over_L_mean"])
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
