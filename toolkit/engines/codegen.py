"""The one way a value reaches generated engine input, per target language.

A scene file is data, never code. Two target languages:

* JSON (a YADE scene folder's parameters.json, read by the fixed runners in yade_scripts/): :func:`json_text`
  -- plain data (str, numbers, bool, None, lists of those) as ASCII-only JSON; no scene string reaches
  YADE as Python at all, since the runners are the same text for every scene;
* TOML (a case's copy of its scene, validate's generated scenes): :func:`toml_text`, checked by reading
  it back;
* LAMMPS-family decks (LIGGGHTS, LAMMPS): no scene string at all. Numbers go through
  :func:`deck_number`; walls and meshes are named by :func:`deck_ids` -- derived ids of
  ``[A-Za-z0-9_]``, unique by construction and checked -- and the human names go to a JSON side file
  (:data:`NAMES_FILE`) in the case. Their readers join a line ending in ``&`` before they strip
  comments, and LAMMPS has ``python`` and ``shell`` commands, so not even a comment may carry text
  from the scene.
"""
from __future__ import annotations

import json
import math
import re
import tomllib

from ..errors import RunoutError

NAMES_FILE = "names.json"
SCENE_COPY = "scene.toml"    # beside every case's inputs: the scene they were written from
_DECK_ID = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,47}$")


def json_data(value):
    """``value`` as plain JSON data (dict, list, str, int, float, bool, None), refusing what cannot be
    written faithfully: a non-finite number or text that is not valid Unicode."""
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"non-finite number {value!r} cannot be written into an input")
        return float(value)
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:     # a lone surrogate cannot be written: fail here, not in the file
            raise ValueError(f"{ascii(value)} is not text that can be written into an input") from None
        return value
    if isinstance(value, (list, tuple)):
        return [json_data(v) for v in value]
    if isinstance(value, dict):
        return {str(json_data(k)): json_data(v) for k, v in value.items()}
    if hasattr(value, "item"):          # numpy scalars
        return json_data(value.item())
    raise TypeError(f"{type(value).__name__} is not plain data for an input")


def json_text(value) -> str:
    """The one way a value reaches a JSON input: ASCII only (every other character escaped), floats as
    their shortest repr (they read back exactly), one key of each table per line."""
    return _json(json_data(value), "") + "\n"


def _json(value, indent: str) -> str:
    if isinstance(value, dict) and value:
        inner = indent + " "
        rows = [inner + json.dumps(k, ensure_ascii=True) + ": " + _json(v, inner) for k, v in value.items()]
        return "{\n" + ",\n".join(rows) + "\n" + indent + "}"
    return json.dumps(value, ensure_ascii=True, allow_nan=False, separators=(", ", ": "))


def deck_number(v) -> str:
    """A float that reads back exactly (shortest repr); refuses non-finite values."""
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"non-finite number {v!r} cannot be written into a deck")
    return repr(v)


def deck_ids(names, prefix: str = "w") -> dict:
    """Deck ids for ``names`` (in order): ``<prefix><k>_<letters of the name>``, [A-Za-z0-9_] only.

    The index makes them unique even where two names differ only in characters a deck cannot hold
    (``x-floor`` and ``x_floor``); the check below keeps that true if this rule ever changes."""
    out = {}
    for k, name in enumerate(names, start=1):
        stem = re.sub(r"[^A-Za-z0-9]+", "_", str(name)).strip("_")[:24]
        ident = f"{prefix}{k}" + (f"_{stem}" if stem else "")
        if not _DECK_ID.match(ident):
            raise ValueError(f"derived deck id {ident!r} is not [A-Za-z][A-Za-z0-9_]*")
        out[name] = ident
    if len(set(out.values())) != len(out):
        raise ValueError("two walls got the same deck id")
    return out


def is_deck_id(text: str) -> bool:
    return bool(_DECK_ID.match(text))


def toml_text(raw: dict) -> str:
    """TOML text of a scene's raw tables (numbers, booleans, strings, arrays, inline tables, arrays of
    tables), checked by reading it back: the text always parses to exactly ``raw``. The one way a
    scene's strings reach a TOML file (a case's copy of its scene, validate's generated scenes)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if math.isnan(v):
                return "nan"
            if math.isinf(v):
                return "inf" if v > 0 else "-inf"
            return repr(v)
        if isinstance(v, str):
            out = ['"']
            for ch in v:
                if ch in '"\\':
                    out.append("\\" + ch)
                elif ord(ch) < 0x20 or ord(ch) == 0x7F or 0xD800 <= ord(ch) <= 0xDFFF:
                    if 0xD800 <= ord(ch) <= 0xDFFF:
                        raise RunoutError(f"scene text: a lone surrogate {ch!r} cannot be written as TOML")
                    out.append(f"\\u{ord(ch):04X}")
                else:
                    out.append(ch)
            return "".join(out) + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + "}"
        raise RunoutError(f"scene text: cannot write a {type(v).__name__} as TOML")

    def key(k):
        k = str(k)
        return k if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k) else value(k)

    # an empty array of tables is written as a key, before any table (a key after one belongs to it)
    lines = [f"{key(name)} = []" for name, table in raw.items() if isinstance(table, list) and not table]
    for name, table in raw.items():
        if isinstance(table, list) and not table:
            continue
        if isinstance(table, list) and all(isinstance(t, dict) for t in table):
            for t in table:
                lines.append(f"[[{key(name)}]]")
                lines += [f"{key(k)} = {value(v)}" for k, v in t.items()]
                lines.append("")
        elif isinstance(table, dict):
            lines.append(f"[{key(name)}]")
            lines += [f"{key(k)} = {value(v)}" for k, v in table.items()]
            lines.append("")
        else:
            raise RunoutError(f"scene text: top-level '{name}' is not a table")
    text = "\n".join(lines)
    if tomllib.loads(text) != json.loads(json.dumps(raw)):
        raise RunoutError("scene text: the TOML written does not read back as the scene (a bug)")
    return text


def scene_copy_text(scene, left_out: str | None = None) -> str:
    """The case's copy of its scene: the tables runout read (:func:`toml_text`), under a header of
    runout's own words only (the sha256 is hex): ``runout run scene.toml`` runs it again anywhere.
    ``left_out``: why the scene's packing file is not beside it (runout's words)."""
    from .. import __version__

    head = [f"# The scene this case was written from, as runout {__version__} read it",
            f"# (scene sha256 {scene.sha256}).",
            f"# `runout run {SCENE_COPY} --engine NAME` runs it again in any engine."]
    if left_out:
        head.append(f"# Note: {left_out}.")
    return "\n".join(head) + "\n\n" + toml_text(scene.raw)
