"""Safe to share, safe to run (issue 12, inputs): a scene file and a command line are data.

Every string is held to a documented character set, every value of the command line to its range,
and every way to make runout hang, run out of memory or print a traceback ends in a named error or a
refusal naming the limit and what lifts it -- before any work (settling) starts.
"""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import adversarial
from toolkit import budget, cli, packing, particles
from toolkit import scene as scene_mod
from toolkit.errors import RunoutError, SceneError
from toolkit.sweep import SweepError, parse_assignment, point_scene

BASE = textwrap.dedent("""
    [scene]
    name = "safe"
    [material]
    density = 2650.0
    kn = 1.0e4
    kt = 5.0e3
    [[slope]]
    id = "slope"
    kind = "polyline"
    points = [[0.0, 0.0], [0.3, 0.0]]
    [[wall]]
    id = "gate"
    points = [[0.05, 0.0], [0.05, 0.1]]
    [[wall]]
    id = "back"
    points = [[0.0, 0.0], [0.0, 0.1]]
    [packing]
    region = [[0.0, 0.0], [0.05, 0.0], [0.05, 0.05], [0.0, 0.05]]
    radius = [0.002, 0.003]
    settle = false
    [release]
    kind = "gate"
    wall = "gate"
    [domain]
    bounds = [[-0.05, -0.05], [0.35, 0.15]]
    [run]
    duration = 0.05
    output_interval = 0.01
""")


def base_raw():
    import tomllib

    return tomllib.loads(BASE)


def load_with(tmp_path, change, name="scene.toml"):
    """The base scene with ``change(raw)`` applied, validated as if read from tmp_path/name."""
    raw = base_raw()
    change(raw)
    return scene_mod.from_dict(raw, tmp_path / name)


def write(tmp_path, text=BASE, name="scene.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def run_cli(argv, capsys):
    """``runout ARGV`` in this process: (exit status, stderr); argparse's refusals exit 2."""
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code
    return rc, capsys.readouterr().err


@pytest.fixture
def no_settling(monkeypatch):
    """Settling must not start: the checks come before any work."""
    from toolkit.dem import settle

    def refuse(*a, **k):
        raise AssertionError("settling started before the inputs were checked")

    monkeypatch.setattr(settle, "settle", refuse)


# ----------------------------------------------------------------------------------------------
# strings of a scene


def test_adversarial_strings_cover_every_carrier():
    # the carriers: every control and separator, CR, U+2028, & at the end, quotes, $, #, \, long, non-ASCII
    texts = adversarial.strings()
    assert len(texts) >= 200 and len(set(texts)) == len(texts)
    joined = "".join(texts)
    for ch in [chr(c) for c in range(0x20)] + ["\x7f", "\x85", "\u2028", "\u2029", "\u00a0", "\ufeff", "\u202e"]:
        assert ch in joined, repr(ch)
    for needle in ("'", '"', "$", "#", "\\", "é", "😀"):
        assert needle in joined
    assert any(t.endswith("&") for t in texts) and max(map(len, texts)) >= 4096
    assert adversarial.allowed_ids() and adversarial.allowed_names() and adversarial.refused_ids()


ID_FIELDS = {
    "slope[0].id": lambda raw, s: raw["slope"][0].__setitem__("id", s),
    "wall[1].id": lambda raw, s: raw["wall"][1].__setitem__("id", s),
    # the gate keeps its id and the release names it: both carry the string
    "release.wall": lambda raw, s: (raw["wall"][0].__setitem__("id", s), raw["release"].__setitem__("wall", s)),
}


@pytest.mark.parametrize("key", ID_FIELDS)
def test_ids_outside_the_safe_set_are_refused_by_name(tmp_path, key):
    # an id names files and engine objects: anything but [A-Za-z0-9][A-Za-z0-9_.-]{0,63} is refused, named
    for text in adversarial.refused_ids():
        with pytest.raises(SceneError) as err:
            load_with(tmp_path, lambda raw: ID_FIELDS[key](raw, text))
        msg = str(err.value)
        assert msg.startswith("scene.toml: ") and ("wall[0].id" if key == "release.wall" else key) in msg, msg
        assert msg.isprintable(), f"the message shows a raw character: {msg!r}"


@pytest.mark.parametrize("key", ID_FIELDS)
def test_ids_in_the_safe_set_survive_unchanged(tmp_path, key):
    # what is allowed reaches the Scene exactly as written
    for text in adversarial.allowed_ids():
        sc = load_with(tmp_path, lambda raw: ID_FIELDS[key](raw, text))
        ids = [c.id for c in sc.slope] + [w.id for w in sc.walls]
        assert text in ids
        if key == "release.wall":
            assert sc.release.wall == text


def test_names_that_are_not_printable_text_are_refused(tmp_path):
    # a name reaches titles, READMEs and terminals: no control, separator or format character, <= 128 long
    for text in adversarial.refused_names():
        with pytest.raises(SceneError) as err:
            load_with(tmp_path, lambda raw: raw["scene"].__setitem__("name", text))
        assert "scene.name" in str(err.value) and str(err.value).isprintable(), repr(str(err.value))


def test_printable_names_survive_unchanged(tmp_path):
    # quotes, $, #, & and backslashes are legal in a name: the engines' writers escape them, not the user
    for text in adversarial.allowed_names():
        assert load_with(tmp_path, lambda raw: raw["scene"].__setitem__("name", text)).name == text


def test_ids_differing_only_in_case_are_refused(tmp_path):
    # geometry/Gate.stl and geometry/gate.stl are one file where the file system ignores case
    def change(raw):
        raw["wall"][1]["id"] = "GATE"
    with pytest.raises(SceneError, match=r"wall\[1\].id.*ignoring case"):
        load_with(tmp_path, change)


def test_packing_file_with_a_control_character_is_refused(tmp_path):
    # a NUL would reach open() as a ValueError traceback; a line break a deck
    for text in ("a\x00b.csv", "p\n.csv", "p\u2028.csv", "p\r.csv"):
        with pytest.raises(SceneError, match="packing.file") as err:
            load_with(tmp_path, lambda raw: raw.__setitem__("packing", {"file": text}))
        assert str(err.value).isprintable()


def test_packing_file_outside_the_scene_folder_is_refused_without_reading_it(tmp_path):
    # a shared scene must not read the machine's files (the issue: /etc/shadow echoed in the error)
    secret = tmp_path / "secret.txt"
    secret.write_text("root:$6$SECRETHASH:19000:0:99999:7:::\n")
    folder = tmp_path / "case"
    folder.mkdir()
    for text in (str(secret), "../secret.txt", "/etc/shadow"):
        with pytest.raises(SceneError, match="outside the scene's folder") as err:
            load_with(folder, lambda raw: raw.__setitem__("packing", {"file": text}))
        assert "SECRETHASH" not in str(err.value) and "RUNOUT_ALLOW_EXTERNAL_FILES" in str(err.value)


def test_a_link_out_of_the_scene_folder_is_outside(tmp_path):
    # links are followed before the check: an archive can carry one
    secret = tmp_path / "secret.csv"
    secret.write_text("x,y,r\n0,0,0.001\n")
    folder = tmp_path / "case"
    folder.mkdir()
    (folder / "p.csv").symlink_to(secret)
    with pytest.raises(SceneError, match="outside the scene's folder"):
        load_with(folder, lambda raw: raw.__setitem__("packing", {"file": "p.csv"}))


def test_allowed_external_file_that_is_no_particle_file_is_not_shown(tmp_path, monkeypatch):
    # with the override, a system file still fails at its first line without one character of it shown
    monkeypatch.setenv("RUNOUT_ALLOW_EXTERNAL_FILES", "1")
    secret = tmp_path / "shadow"
    secret.write_text("root:$6$SECRETHASH:19000:0:99999:7:::\ndaemon:*:19000:0:99999:7:::\n")
    folder = tmp_path / "case"
    folder.mkdir()
    sc = load_with(folder, lambda raw: raw.__setitem__("packing", {"file": str(secret)}))
    with pytest.raises(SceneError) as err:
        packing.initial(sc)
    assert "not a header" in str(err.value)
    assert "SECRET" not in str(err.value) and "root" not in str(err.value) and "daemon" not in str(err.value)


def test_sweep_values_go_through_the_same_validation(tmp_path):
    # --vary/--set values reach the scene through with_changes: the same rules, the same named error
    base = scene_mod.from_dict(base_raw(), tmp_path / "scene.toml")
    key, (value,) = parse_assignment('scene.name="x\\nimport os"', "--set", single=True)
    assert value == "x\nimport os"
    with pytest.raises(SweepError, match=r"scene.name = \"x\\nimport os\": holds a line feed"):
        point_scene(base, [(key, value)], tmp_path)
    with pytest.raises(SweepError, match="release.wall"):
        point_scene(base, [("release.wall", "gate\r")], tmp_path)
    assert point_scene(base, [("scene.name", "ça $x #1 &")], tmp_path).name == "ça $x #1 &"


def test_unknown_keys_are_shown_escaped(tmp_path):
    # a key is user text too: "unknown key" must not print an escape sequence raw
    with pytest.raises(SceneError) as err:
        load_with(tmp_path, lambda raw: raw["scene"].__setitem__("na\x1b[2Jme", "x"))
    assert "\x1b" not in str(err.value) and "\\x1b[2J" in str(err.value)


# ----------------------------------------------------------------------------------------------
# particle files


def test_csv_with_a_repeated_column_is_a_named_error(tmp_path):
    # x,y,r,r: which r? (was a traceback)
    (tmp_path / "p.csv").write_text("x,y,r,r\n0.1,0.02,0.002,0.003\n")
    with pytest.raises(SceneError, match=r"p.csv: header .*column 'r' appears 2 times"):
        particles.read_csv(tmp_path / "p.csv")


def test_csv_with_a_byte_order_mark_is_read(tmp_path):
    # spreadsheets write one; it is not part of the first column's name
    (tmp_path / "p.csv").write_bytes(b"\xef\xbb\xbfx,y,r\n0.1,0.02,0.002\n")
    p = particles.read_csv(tmp_path / "p.csv")
    assert len(p) == 1 and p.r[0] == 0.002


def test_csv_errors_never_repeat_a_line(tmp_path):
    # a row of the wrong width is named by its number, not echoed
    (tmp_path / "p.csv").write_text("x,y,r\n0.1,0.02,0.002,SECRET\n")
    with pytest.raises(SceneError, match="line 2") as err:
        particles.read_csv(tmp_path / "p.csv")
    assert "SECRET" not in str(err.value)


def test_csv_with_an_oversized_field_is_a_named_error(tmp_path):
    # csv's field-size limit raised csv.Error through everything
    (tmp_path / "p.csv").write_text("x,y,r\n" + "1" * 200_000 + ",0,0.001\n")
    with pytest.raises(SceneError, match="not a CSV file of particles"):
        particles.read_csv(tmp_path / "p.csv")


# ----------------------------------------------------------------------------------------------
# the packing cache


@pytest.fixture
def counted_settling(monkeypatch):
    """Settling replaced by a fast stand-in that counts its calls (the cache is what is tested)."""
    from toolkit.dem import settle

    calls = []

    def fake(scene, p, progress=None):
        calls.append(1)
        return p.copy()

    monkeypatch.setattr(settle, "settle", fake)
    return calls


def test_cache_cut_at_a_row_boundary_is_rebuilt_with_a_note(tmp_path, monkeypatch, counted_settling, capsys):
    # a truncated cache still parses; only its checksum shows it is not what was settled
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    sc = scene_mod.from_dict({**base_raw(), "packing": {**base_raw()["packing"], "settle": True}}, tmp_path / "s.toml")
    first = packing.initial(sc)
    (cached,) = (tmp_path / "cache").glob("packing-*.csv")
    lines = cached.read_text().splitlines(keepends=True)
    cached.write_text("".join(lines[: len(lines) // 2]))       # whole rows: a valid, shorter CSV
    again = packing.initial(sc)
    assert len(counted_settling) == 2, "the cut file was used instead of settling again"
    assert np.array_equal(again.x, first.x) and len(again) == len(first)
    assert "does not match its checksum" in capsys.readouterr().err
    assert len(list((tmp_path / "cache").glob("packing-*.csv"))) == 1


@pytest.mark.parametrize("forge, words", [
    (lambda rows: rows[0].__setitem__(2, "-0.01"), "on the other side of a wall"),      # y: below the floor
    (lambda rows: rows[0].__setitem__(1, "5.0"), "outside domain.bounds"),               # x
    (lambda rows: rows[0].__setitem__(3, "0.0025001"), "radii that are not the generated packing's"),
    # a grain lifted straight up into the air above the column, crossing nothing: at rest on nothing
    (lambda rows: (rows[0].__setitem__(1, "0.02"), rows[0].__setitem__(2, "0.13")), "alone in space"),
])
def test_a_forged_cache_with_a_valid_checksum_is_settled_again(tmp_path, monkeypatch, counted_settling, capsys,
                                                               forge, words):
    # anyone can write a file and its checksum: a cache must also be what settling could have made
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    sc = scene_mod.from_dict({**base_raw(), "packing": {**base_raw()["packing"], "settle": True}}, tmp_path / "s.toml")
    first = packing.initial(sc)
    (cached,) = (tmp_path / "cache").glob("packing-*.csv")
    head, *body = cached.read_text().splitlines()
    assert head == "id,x,y,r,vx,vy,omega"
    rows = [line.split(",") for line in body]
    forge(rows)
    data = ("\n".join([head] + [",".join(r) for r in rows]) + "\n").encode()
    cached.unlink()
    (cached.parent / f"{cached.stem.rsplit('-', 1)[0]}-{packing._checksum(data)}.csv").write_bytes(data)
    again = packing.initial(sc)
    assert len(counted_settling) == 2 and np.array_equal(again.y, first.y)
    assert words in capsys.readouterr().err


def test_intact_cache_is_used(tmp_path, monkeypatch, counted_settling):
    # the checksum costs a read, not a settling
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    sc = scene_mod.from_dict({**base_raw(), "packing": {**base_raw()["packing"], "settle": True}}, tmp_path / "s.toml")
    a = packing.initial(sc)
    b = packing.initial(sc)
    assert len(counted_settling) == 1 and np.array_equal(a.x, b.x)


def test_unwritable_cache_is_refused_before_settling(tmp_path, monkeypatch, no_settling):
    # the issue: a raw OSError after the settling work was done
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "file" / "cache"))
    sc = scene_mod.from_dict({**base_raw(), "packing": {**base_raw()["packing"], "settle": True}}, tmp_path / "s.toml")
    with pytest.raises(RunoutError, match="RUNOUT_CACHE"):
        packing.initial(sc)


# ----------------------------------------------------------------------------------------------
# the command line


@pytest.mark.parametrize("option,value,words", [
    ("--seed", "-1", "from 0 to"),
    ("--np", "0", "from 1 to"),
    ("--threads", "-3", "from 1 to"),
    ("--seeds", "0", "from 1 to"),
    ("--timeout", "nan", "above 0"),
    ("--timeout", "inf", "above 0"),
    ("--timeout", "-5", "above 0"),
    ("--mpirun", "{x} -n {np}", "only field allowed is {np}"),
    ("--mpirun", "srun -n {np!r}", "only field allowed is {np}"),
    ("--mpirun", "srun -n {np", "only field allowed is {np}"),
    ("--mpirun", "launch {{x}} {np}", "only field allowed is {np}"),
    ("--mpirun", "srun 'unbalanced {np}", "not a command line"),
    ("--mpirun", "srun\n-n {np}", "control character"),
])
def test_run_option_out_of_range_is_refused(tmp_path, capsys, no_settling, option, value, words):
    # each was accepted (np 0 became 1, nan never timed out) or ended in a traceback
    rc, err = run_cli(["run", write(tmp_path), "-o", tmp_path / "out", f"{option}={value}"], capsys)
    assert rc == 2 and f"argument {option}" in err and words in err, err
    assert "Traceback" not in err


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_packings_past_the_last_seed_are_refused(tmp_path, capsys, no_settling, command):
    # --seed 2^63-1 --seeds 2 asked for the packing 2^63, which no folder or JSON int64 holds
    extra = ["--vary", "material.friction=0.3,0.5"] if command == "sweep" else []
    rc, err = run_cli([command, write(tmp_path), *extra, "-o", tmp_path / "out", "--seed", str(2 ** 63 - 1),
                       "--seeds", "2"], capsys)
    assert rc == 2 and "2 packings from seed 9223372036854775807 pass the last seed" in err, err
    assert not (tmp_path / "out" / "runs").exists() and not (tmp_path / "out" / "seed-9223372036854775807").exists()


@pytest.mark.parametrize("template", ["srun -n {np}", "mpirun --oversubscribe -np {np}", "srun", "launch 'a b' {np}"])
def test_launcher_templates_with_only_np_are_accepted(template):
    from toolkit.cli.common import launcher

    assert launcher(template) == template


@pytest.mark.parametrize("argv", [
    ["sweep", "SCENE", "--vary", "material.friction=0.3,0.5", "--jobs", "0", "-o", "OUT"],
    ["sweep", "SCENE", "--vary", "material.friction=0.3,0.5", "--timeout", "nan", "-o", "OUT"],
    ["build", "SCENE", "--seed", "-2", "-o", "OUT"],
    ["emit", "SCENE", "--engine", "yade", "--seed", "-1", "-o", "OUT"],
    ["animate", "OUT", "-o", "x.gif", "--fps", "0"],
    ["animate", "OUT", "-o", "x.gif", "--dpi", "1e9"],
])
def test_other_commands_refuse_out_of_range_options(tmp_path, capsys, argv):
    # the same option types everywhere
    scene = write(tmp_path)
    argv = [str(scene) if a == "SCENE" else str(tmp_path / "out") if a == "OUT" else a for a in argv]
    rc, err = run_cli(argv, capsys)
    assert rc == 2 and "argument" in err and "Traceback" not in err


def test_unwritable_output_folder_is_refused_before_settling(tmp_path, capsys, monkeypatch, no_settling):
    # a folder that cannot be made (its parent is a file) is named before any work
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    text = BASE.replace("settle = false", "settle = true")
    (tmp_path / "file").write_text("")
    rc, err = run_cli(["run", write(tmp_path, text), "-o", tmp_path / "file" / "out"], capsys)
    assert rc == 2 and "output folder" in err and "not a folder" in err


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_output_folder_is_refused_before_settling(tmp_path, capsys, monkeypatch, no_settling):
    # permission bits: what a user without root meets
    monkeypatch.setenv("RUNOUT_CACHE", str(tmp_path / "cache"))
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc, err = run_cli(["run", write(tmp_path, BASE.replace("settle = false", "settle = true")), "-o", ro / "out"],
                          capsys)
    finally:
        ro.chmod(0o755)
    assert rc == 2 and "cannot write" in err


def test_read_only_scene_folder_is_refused_before_settling(tmp_path, capsys, monkeypatch, no_settling):
    # the default cache sits beside the scene: where it cannot be written, RUNOUT_CACHE is named
    monkeypatch.delenv("RUNOUT_CACHE", raising=False)
    folder = tmp_path / "scene"
    folder.mkdir()
    scene = write(folder, BASE.replace("settle = false", "settle = true"))
    (folder / ".runout-cache").write_text("")   # the cache folder's place is taken by a file
    rc, err = run_cli(["run", scene, "-o", tmp_path / "out"], capsys)
    assert rc == 2 and "packing cache" in err and "RUNOUT_CACHE" in err


def test_output_folder_name_too_long_is_a_named_error(tmp_path, capsys, no_settling):
    # "File name too long" was a traceback
    rc, err = run_cli(["run", write(tmp_path), "-o", tmp_path / ("x" * 300)], capsys)
    assert rc == 2 and "longer than 255 bytes" in err


def test_long_scene_strings_are_bounded(tmp_path):
    # strings that become file or object names stay far below 255 bytes
    with pytest.raises(SceneError, match="at most 128"):
        load_with(tmp_path, lambda raw: raw["scene"].__setitem__("name", "n" * 300))
    with pytest.raises(SceneError, match="has 65 characters"):
        load_with(tmp_path, lambda raw: raw["wall"][1].__setitem__("id", "w" * 65))
    with pytest.raises(SceneError, match="longer than 255 bytes"):
        load_with(tmp_path, lambda raw: raw.__setitem__("packing", {"file": "f" * 300 + ".csv"}))


def test_os_errors_reach_the_user_as_one_line(tmp_path, capsys, monkeypatch):
    # a file system that refuses late (disk full) is a message, not a traceback
    from toolkit.cli import check

    def full(args):
        raise OSError(28, "No space left on device", str(tmp_path / "out" / "x"))

    monkeypatch.setattr(check, "main", full)
    rc, err = run_cli(["check", write(tmp_path)], capsys)
    assert rc == 2 and "No space left on device" in err and "Traceback" not in err


# ----------------------------------------------------------------------------------------------
# geometry and sizes


def test_a_billion_segments_is_refused(tmp_path):
    # was a MemoryError in build while check said "about 0.0 MiB"
    def change(raw):
        raw["slope"][0] = {"id": "slope", "points": [[0.0, 0.0], [0.1, 0.0], [0.3, 0.0]], "segments": 1_000_000_000}
    with pytest.raises(SceneError, match=r"slope\[0\].segments = 1000000000: must be <= 100000"):
        load_with(tmp_path, change)


def test_tolerance_below_round_off_is_refused(tmp_path):
    # tolerance = 1e-300 never finished cutting the spline (now below any scene number, refused as such);
    # 1e-20 is a number, but below the curve's round-off
    def change(raw):
        raw["slope"][0] = {"id": "slope", "points": [[0.0, 0.1], [0.1, 0.02], [0.3, 0.0]], "tolerance": 1e-20}
    with pytest.raises(SceneError, match=r"slope\[0\].tolerance = 1e-20: must be >= 3e-10 m"):
        load_with(tmp_path, change)

    def tiny(raw):
        raw["slope"][0] = {"id": "slope", "points": [[0.0, 0.1], [0.1, 0.02], [0.3, 0.0]], "tolerance": 1e-300}
    with pytest.raises(SceneError, match=r"slope\[0\].tolerance = 1e-300: must be 0 or between 1e-30"):
        load_with(tmp_path, tiny)


def test_bow_tie_packing_region_is_an_error(tmp_path):
    # a crossing polygon has no one inside (and a symmetric one has zero signed area): refused, edges named
    def change(raw):
        raw["packing"]["region"] = [[0.0, 0.0], [0.05, 0.05], [0.05, 0.0], [0.0, 0.05]]
    with pytest.raises(SceneError, match="crosses itself .*edges 0 and 2"):
        load_with(tmp_path, change)


def test_self_crossing_polyline_is_a_warning(tmp_path):
    # legal walls (each face pushes), but grains at the crossing touch two faces at once: said, not refused
    def change(raw):
        raw["slope"][0]["points"] = [[0.0, 0.0], [0.3, 0.0], [0.3, 0.05], [0.2, -0.02]]
    sc = load_with(tmp_path, change)
    assert any("crosses itself" in w and "slope[0]" in w for w in sc.warnings)


def test_self_crossing_spline_is_a_check_warning(tmp_path):
    # a spline can loop though its control polygon does not cross: the cut is what is checked
    from toolkit.cli.check import crossing_warnings
    from toolkit.geometry import build

    def change(raw):
        raw["slope"][0] = {"id": "slope", "points": [[0.0, 0.0], [0.2, 0.0], [0.22, 0.05], [0.18, 0.05], [0.2, -0.02],
                                                     [0.3, -0.02]], "tolerance": 1e-4}
    sc = load_with(tmp_path, change)
    assert any("crosses itself" in w for w in crossing_warnings(sc, build(sc)))


def test_huge_domain_is_estimated_and_refused_by_run(tmp_path, capsys, no_settling):
    # a 1e8 m domain: its cell lists alone need hundreds of GiB (was a MemoryError; check said 0.0 MiB)
    text = BASE.replace("bounds = [[-0.05, -0.05], [0.35, 0.15]]", "bounds = [[-5e7, -5e7], [5e7, 5e7]]")
    scene = write(tmp_path, text)
    rc = cli.main(["check", str(scene)])
    out = capsys.readouterr().out
    assert rc == 0 and "cell lists" in out and "limit: runout run refuses" in out   # --allow-large would lift it
    mib = float(out.split("memory: about ")[1].split(" MiB")[0])
    assert mib > 100 * 1024
    rc, err = run_cli(["run", scene, "-o", tmp_path / "out"], capsys)
    assert rc == 2 and "GiB of memory" in err and "--allow-large" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("change,words", [
    ({"dt_fraction": 1e-12}, "steps"),
    ({"output_interval": 1e-12, "duration": 1.0}, "frames, more than the budget of 10000"),
    ({"duration": 1e12}, "particle-steps"),
])
def test_runs_that_would_never_end_are_refused_naming_the_limit(tmp_path, capsys, no_settling, change, words):
    # each ran "forever" (a frame every step of a second's run is 35 000 frames): the limit, the key, the override
    run = {"duration": 0.05, "output_interval": 0.01, **change}
    text = BASE[:BASE.index("[run]")] + "[run]\n" + "".join(f"{k} = {v!r}\n" for k, v in run.items())
    rc, err = run_cli(["run", write(tmp_path, text), "-o", tmp_path / "out"], capsys)
    assert rc == 2 and "refused before starting" in err and words in err and "--allow-large" in err, err


def test_region_too_large_to_generate_is_a_named_error(tmp_path, monkeypatch):
    # 1e12 grain sites: refused by generate itself, naming the region and the memory
    from toolkit import machine

    monkeypatch.setattr(machine, "memory", lambda: 8 * 2**30)
    def change(raw):
        raw["packing"]["radius"] = [1e-8, 1e-8]
    sc = load_with(tmp_path, change)
    with pytest.raises(SceneError, match="packing.region.*grain sites.*more than this machine's 8 GiB"):
        packing.generate(sc)


# ----------------------------------------------------------------------------------------------
# the estimate


def test_estimate_bounds_the_reference_arrays(tmp_path):
    # the memory model follows Simulation's arrays: never below them, and not far above
    from toolkit.dem.solver import Simulation

    sc = load_with(tmp_path, lambda raw: None)
    p = packing.generate(sc)
    est = budget.estimate(sc, particles=p)
    model = est.memory_bytes - sum(est.memory[k] for k in ("interpreter", "frames", "energy samples"))
    held = Simulation(sc, p).memory_bytes()
    assert held <= model <= 3 * held


def test_estimate_of_a_generated_packing_is_close_to_its_count(tmp_path):
    # without generating: the grid sites times the region's share of its bounding box
    sc = load_with(tmp_path, lambda raw: raw["packing"].__setitem__("region", [[0.0, 0.0], [0.05, 0.0], [0.0, 0.05]]))
    est = budget.estimate(sc)
    n = len(packing.generate(sc))
    assert not est.particles_exact and 0.7 * n <= est.particles <= 1.5 * n


def test_check_prints_the_estimate_run_enforces(tmp_path):
    # one estimate: what check prints is what run's preflight compares against the limits
    from toolkit.cli.check import summary

    sc = load_with(tmp_path, lambda raw: None)
    s = summary(sc)
    again = budget.estimate(sc, particles=s["particles"])
    assert s["memory_bytes"] == again.memory_bytes and s["estimate"].steps == again.steps
    assert s["refusals"] == []


def test_check_and_run_refuse_a_too_coarse_dashpot_alike_before_settling(tmp_path, capsys, no_settling):
    # dt_fraction 0.69 under-resolves the dashpot of e = 0.5 (zeta*omega*dt 0.38 > 0.25): check used to
    # call it valid while run settled for seconds and then stopped at step 0; one list serves both now
    text = BASE.replace("settle = false", "settle = true").replace("duration = 0.05", "duration = 0.05\ndt_fraction = 0.69")
    scene = write(tmp_path, text)
    rc = cli.main(["check", str(scene)])
    out = capsys.readouterr().out
    assert rc == 2 and "limit: runout run refuses this scene: time step too coarse for the dashpot" in out
    assert "no flag lifts it" in out
    rc, err = run_cli(["run", scene, "-o", tmp_path / "out", "--allow-large"], capsys)
    assert rc == 2 and "refused before starting: time step too coarse for the dashpot" in err
    assert "try run.dt_fraction" in err and not (tmp_path / "out").exists()


def test_check_and_run_share_one_list_of_refusals(tmp_path):
    # every refusal check prints is one run makes, and the reverse: both read budget.refusals
    from toolkit.cli import common
    from toolkit.cli.check import summary

    sc = load_with(tmp_path, lambda raw: raw["run"].update(output_interval=1e-9, duration=1.0, dt_fraction=0.69))
    shown = [r.text for r in summary(sc)["refusals"]]
    assert len(shown) == 2 and "frames" in shown[0] and "dashpot" in shown[1]
    with pytest.raises(budget.BudgetError) as err:
        common.preflight(sc, [tmp_path / "out"])
    # (check counts the frames of the packing it drew, run's estimate those of the scene's radii)
    assert "frames, more than the budget" in str(err.value) and shown[1] in str(err.value)
    with pytest.raises(budget.BudgetError) as err:      # --allow-large lifts the cost, not the time step
        common.preflight(sc, [tmp_path / "out"], allow_large=True)
    assert "dashpot" in str(err.value) and "frames" not in str(err.value)


def test_allow_large_lifts_the_budget(tmp_path):
    # the override is real: the same scene passes enforce with it
    sc = load_with(tmp_path, lambda raw: raw["run"].update(output_interval=1e-9, duration=1.0))
    with pytest.raises(budget.BudgetError, match="frames"):
        budget.enforce(sc)
    assert budget.enforce(sc, allow_large=True).frames > budget.MAX_FRAMES


def test_cli_refusal_has_no_traceback_end_to_end(tmp_path):
    # the real command, in its own process, within a few seconds: one line, exit 2
    text = BASE.replace("duration = 0.05", "duration = 1e12")
    proc = subprocess.run([sys.executable, "-m", "toolkit", "run", str(write(tmp_path, text)), "-o",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "--allow-large" in proc.stderr


def test_a_jobs_cgroup_limit_is_found_below_the_root(tmp_path):
    # a SLURM job's memory limit sits in its own cgroup: v2 (unified) and v1 (the memory controller)
    from toolkit import machine

    proc = tmp_path / "cgroup"
    root = tmp_path / "fs"
    (root / "system.slice" / "job_7" / "step_0").mkdir(parents=True)
    (root / "system.slice" / "job_7" / "memory.max").write_text("1073741824\n")
    (root / "system.slice" / "job_7" / "step_0" / "memory.max").write_text("max\n")
    proc.write_text("0::/system.slice/job_7/step_0\n")
    assert machine.cgroup_limits(str(proc), str(root)) == [1073741824]
    (root / "memory" / "slurm" / "uid_0" / "job_8").mkdir(parents=True)
    (root / "memory" / "slurm" / "uid_0" / "job_8" / "memory.limit_in_bytes").write_text("2147483648\n")
    (root / "memory" / "memory.limit_in_bytes").write_text("9223372036854771712\n")    # v1's "unlimited"
    proc.write_text("12:cpu:/\n4:memory:/slurm/uid_0/job_8\n")
    assert machine.cgroup_limits(str(proc), str(root)) == [2147483648]


def test_an_unknown_numba_threading_layer_is_named_and_replaced_not_a_traceback():
    # NUMBA_THREADING_LAYER=bogus made numba raise a ValueError at the first parallel region, mid-run
    code = ("import os, numba, numpy as np\n"
            "import toolkit.dem.jit\n"
            "def f(a):\n"
            "    s = 0.0\n"
            "    for i in numba.prange(len(a)):\n"
            "        s += a[i]\n"
            "    return s\n"
            "f = numba.njit(parallel=True)(f)\n"
            "print(numba.config.THREADING_LAYER, os.environ['NUMBA_THREADING_LAYER'], f(np.ones(64)))\n")
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, NUMBA_THREADING_LAYER="bogus", PYTHONPATH=str(root))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["omp", "omp", "64.0"]
    assert "NUMBA_THREADING_LAYER='bogus' is not a threading layer numba knows" in done.stderr
