"""The committed engine inputs (yade_scripts/, liggghts_inputs/) are what the current code writes."""
from __future__ import annotations

import filecmp
from pathlib import Path

import pytest

from toolkit import engines, inputs

ROOT = Path(__file__).resolve().parents[1]


def tree(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("engine", engines.with_inputs())
def test_committed_engine_inputs_are_current(tmp_path, engine, settled_templates):
    # people run these without our package: a stale copy would model something else than the scene says
    folder = engines.get(engine).inputs_folder
    fresh = tmp_path / folder
    inputs.write_engine_inputs(engine, fresh)
    committed = tree(ROOT / folder)
    written = tree(fresh)
    assert sorted(committed) == sorted(written), "run `make inputs`: the set of files differs"
    stale = [k for k in written if not filecmp.cmp(written[k], committed[k], shallow=False)]
    assert not stale, f"run `make inputs`: {len(stale)} files differ, e.g. {stale[:3]}"
