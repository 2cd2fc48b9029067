"""Ready scenes for ``runout new``: one folder per template with its scene.toml."""
from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).parent


def names() -> list[str]:
    return sorted(p.name for p in HERE.iterdir() if (p / "scene.toml").is_file())


def path(name: str) -> Path:
    return HERE / name / "scene.toml"
