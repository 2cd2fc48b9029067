"""How the package is put together: layers that import only downwards, no import cycles, and an engine is
one module plus one registry line."""
from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from toolkit import engines
from toolkit.cli import main as cli
from conftest import small_column

PKG = Path(__file__).resolve().parents[1] / "toolkit"


def _imports(path: Path, module: str) -> set[str]:
    """Modules of the package that ``module`` imports, at the top or inside functions."""
    tree = ast.parse(path.read_text())
    pkg = module.split(".")
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("toolkit")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("toolkit"):
                out.add(mod)
                out |= {f"{mod}.{a.name}" for a in node.names}
    return out


def _graph():
    mods = {}
    for f in PKG.rglob("*.py"):
        if f.parent.name == "yade_runner":      # text for YADE, never imported
            continue
        rel = f.relative_to(PKG.parent).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        mods[name] = f
    graph = {m: {i for i in _imports(f, m) if i in mods and i != m} for m, f in mods.items()}
    return graph


def test_no_import_cycles_in_the_package():
    # a cycle means two modules are one: neither can be read, tested or replaced alone
    graph = _graph()
    # a package's __init__ importing its own submodules is how a package is assembled, not a cycle
    for m in graph:
        graph[m] = {i for i in graph[m] if not i.startswith(m + ".")}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles[:5])


# The layers, lowest first (docs/architecture.md): a module may import its own layer and those below,
# never one above. The longest matching prefix places a module; `toolkit` itself (the version) is below all.
LAYERS = (
    # geometry.crossing is plane geometry on plain arrays: the scene's validation uses it
    ("foundation", ("errors", "fileio", "readback", "schema", "machine", "progress", "provenance", "workers",
                    "runfolder", "studyfolder", "templates",
                    "plot", "physics", "stats", "metrics", "engines.codegen", "geometry.crossing")),
    ("scene", ("scene", "scene_values", "particles")),
    ("geometry and packing", ("geometry", "dem", "packing", "budget")),
    ("results", ("results", "guards", "checkpoint")),
    ("engines", ("engines", "inputs")),
    ("analysis", ("analysis", "report", "compare")),
    ("studies", ("sweep", "validate", "incline", "calibrate", "rounds")),
    ("cli", ("cli", "__main__", "docs")),
)


def layer_of(module: str) -> int:
    name = module.removeprefix("toolkit").removeprefix(".")
    if not name:
        return -1
    best = None
    for k, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and (best is None or len(p) > len(best[1])):
                best = (k, p)
    assert best is not None, f"{module} is in no layer: add it to LAYERS (and to docs/architecture.md)"
    return best[0]


def test_no_module_imports_a_layer_above_its_own():
    # data flows scene -> geometry/packing -> engines -> results -> analysis -> studies -> cli; an import
    # against that flow ties a lower layer to a higher one, so neither can change alone
    upward = []
    for m, deps in _graph().items():
        for d in deps:
            if layer_of(d) > layer_of(m):
                upward.append(f"{m} ({LAYERS[layer_of(m)][0]}) imports {d} ({LAYERS[layer_of(d)][0]})")
    assert not upward, "\n".join(sorted(upward))


def test_no_module_of_the_package_is_over_700_lines():
    # a file that long does several jobs: split it by job before it grows further
    root = Path(__file__).resolve().parents[1] / "toolkit"
    long = [f"{p.relative_to(root)}: {n} lines" for p in sorted(root.rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > 700]
    assert not long, "; ".join(long)


def test_dem_writes_no_files():
    # dem/ takes arrays and returns state; result files are the engines' business
    for f in (PKG / "dem").glob("*.py"):
        text = f.read_text()
        for word in ("write_json", "write_csv", "FrameWriter", "atomic_write_text", "open("):
            assert word not in text, f"{f.name} uses {word}"


@pytest.fixture
def fake_engine(monkeypatch):
    monkeypatch.setitem(engines.REGISTRY, "fake", "fake_engine")   # the one registry line
    return "fake"


def test_a_new_engine_runs_through_run_emit_compare_and_sweep(tmp_path, fake_engine, capsys):
    # everything but the engine's own module reads the engine's facts from the engine itself
    sc = small_column(tmp_path / "scene", 1)
    scene_file = str(sc.path)
    assert cli(["run", scene_file, "--engine", "fake", "-o", str(tmp_path / "fake"), "--no-progress"]) == 0
    info = json.loads((tmp_path / "fake" / "result.json").read_text())
    assert info["engine"] == "fake" and info["status"] == "ok" and info["stop"] == "at_rest"
    assert (tmp_path / "fake" / "final.csv").is_file() and (tmp_path / "fake" / "frames.pvd").is_file()
    assert cli(["emit", scene_file, "--engine", "fake", "-o", str(tmp_path / "case")]) == 0
    assert (tmp_path / "case" / "grains.json").is_file()
    assert "python fake_engine.py grains.json" in capsys.readouterr().out
    assert cli(["run", scene_file, "--engine", "ref", "-o", str(tmp_path / "ref"), "--no-progress"]) == 0
    assert cli(["compare", str(tmp_path / "ref"), str(tmp_path / "fake"), "-o", str(tmp_path / "report")]) == 0
    assert (tmp_path / "report" / "metrics.json").is_file()
    assert cli(["sweep", scene_file, "--engine", "fake", "--vary", "material.friction=0.3,0.5", "--seeds", "1",
                "--jobs", "1", "-o", str(tmp_path / "sweep")]) == 0
    import csv

    rows = list(csv.DictReader((tmp_path / "sweep" / "runs.csv").open()))
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
    for r in rows:
        run_dir = Path(r["run_dir"]) if Path(r["run_dir"]).is_absolute() else tmp_path / "sweep" / r["run_dir"]
        assert json.loads((run_dir / "result.json").read_text())["engine"] == "fake"


def test_the_version_has_one_source():
    # pyproject reads toolkit.__version__: the installed metadata, the engines' headers and the CLI agree
    import tomllib
    from pathlib import Path

    import toolkit
    pyproject = tomllib.loads((Path(toolkit.__file__).parents[1] / "pyproject.toml").read_text())
    assert "version" not in pyproject["project"] and "version" in pyproject["project"]["dynamic"]
    assert pyproject["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "toolkit.__version__"}


def test_runout_says_its_version(capsys):
    # the first thing a bug report needs; the same number as the package's
    import toolkit

    with pytest.raises(SystemExit) as stop:
        cli(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"runout {toolkit.__version__}"


def test_an_engines_own_option_becomes_a_flag_of_run_and_reaches_the_engine(fake_engine):
    # the CLI builds its engine flags from what the engines declare: a new engine's option needs no CLI edit
    from toolkit.cli import parser
    from toolkit.cli.run import engine_options

    args = parser().parse_args(["run", "s.toml", "--engine", "fake", "-o", "x", "--fake-speed", "3"])
    assert engine_options(args)["speed"] == 3
    assert engines.check_options("fake", engine_options(args)) == {"speed": 3}
    # emit takes only the options that change the inputs written
    emitted = parser().parse_args(["emit", "s.toml", "--engine", "yade", "-o", "x", "--yade-model", "native"])
    assert emitted.yade_model == "native" and not hasattr(emitted, "fake_speed") and not hasattr(emitted, "np")


def test_every_declared_run_option_is_a_flag_naming_its_engines():
    # an engine option the CLI cannot reach is an option no user can set (LAMMPS' balance was one)
    specs = {spec.key: takers for spec, takers in engines.run_options()}
    for name in engines.names():
        for key in engines.get(name).options:
            assert name in specs.get(key, []), f"{name}'s option {key} has no flag"
    assert specs["balance"] == ["lammps"] and specs["model"] == ["yade"]
    from toolkit.cli import parser
    from toolkit.cli.run import engine_options

    args = parser().parse_args(["run", "s.toml", "--engine", "lammps", "-o", "x", "--np", "2", "--no-balance"])
    assert engines.check_options("lammps", engine_options(args)) == {"np": 2, "balance": False}



def test_the_lammps_family_shares_one_runner():
    # LIGGGHTS and LAMMPS run, report progress and are read back by one class: an engine of the family
    # holds only its deck and its hooks, so a fix to the read loop reaches both
    from toolkit.engines.family import FamilyEngine

    for name in ("liggghts", "lammps"):
        cls = type(engines.get(name))
        assert issubclass(cls, FamilyEngine)
        assert not {"read", "command", "parse_line"} & set(vars(cls)), f"{name} redefines the family's runner"


def test_the_exit_statuses_are_one_table_in_help_and_readme(capsys):
    # a script branches on them: README, `runout --help` and the code must say the same
    from toolkit.cli import common

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    for code, text in common.EXIT_CODES:
        assert f"| {code} | {text} |" in readme
    with pytest.raises(SystemExit):
        cli(["--help"])
    shown = " ".join(capsys.readouterr().out.split())
    assert all(f"{code} {text}" in shown for code, text in common.EXIT_CODES)


def _documented_commands():
    """Every `runout ...` line of the sh blocks in README.md and docs/*.md (continuations joined,
    comments cut), but those with placeholders (SCENE, KEY=LO:HI, <point>, ...)."""
    import re
    import shlex

    root = Path(__file__).resolve().parents[1]
    out = []
    for page in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        text = page.read_text()
        for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
            block = block.replace("\\\n", " ")
            for line in block.splitlines():
                line = line.strip()
                if not line.startswith("runout "):
                    continue
                try:
                    words = shlex.split(line, comments=True)
                except ValueError:
                    words = shlex.split(line.split(" #")[0])
                if any(re.search(r"[A-Z]{2,}|<|\.\.\.|\bI/N\b", w) and not w.startswith("-") for w in words[1:]):
                    continue
                out.append((page.name, words))
    return out


def test_every_documented_command_is_one_runout_accepts():
    # the docs' commands are checked against the parser: a renamed or removed flag fails here, not for a reader
    from toolkit.cli import parser

    found = _documented_commands()
    assert len(found) >= 20
    for page, words in found:
        try:
            parser().parse_args(words[1:])
        except SystemExit as exc:
            raise AssertionError(f"{page}: `{' '.join(words)}` is refused by runout's parser") from exc
