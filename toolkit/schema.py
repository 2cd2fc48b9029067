"""The shape of a JSON file runout reads back, checked before anything reads a field of it.

A file runout reads back may come from anyone (a downloaded report, a shared folder), so its fields are
checked against a small declared shape and a wrong one is named by its path (``verdicts[0].rows[2].n_a
must be a whole number, not text``), never met as a KeyError deep inside a report. A shape is:

* ``TEXT``, ``INT``, ``NUMBER``, ``BOOL`` -- a JSON string, whole number, number, true/false (a bool is
  never a number here); ``ANY`` -- any value (its reader checks it);
* ``Opt(shape)`` -- the shape or null;
* ``OneOf(*values)`` -- one of these values;
* ``[shape]`` -- a list of it;
* ``Map(shape)`` -- a table of any keys, each value of the shape;
* ``{"key": shape, "other?": shape}`` -- a table with these keys (a key ending in ``?`` may be missing;
  other keys are allowed, for files of a later runout).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class _Kind:
    name: str


TEXT, INT, NUMBER, BOOL = _Kind("text"), _Kind("a whole number"), _Kind("a number"), _Kind("true or false")
ANY = _Kind("anything")      # a value its reader checks itself (a scene value, re-validated with the scene)


@dataclass(frozen=True)
class Opt:
    shape: object


@dataclass(frozen=True)
class Map:
    shape: object


class OneOf:
    def __init__(self, *values):
        self.values = values


def problem(value, shape, where: str = "") -> str | None:
    """What is wrong with ``value`` against ``shape`` (naming the path to the field), or None."""
    at = where or "the file"
    if isinstance(shape, Opt):
        return None if value is None else problem(value, shape.shape, where)
    if isinstance(shape, _Kind):
        ok = {"text": isinstance(value, str),
              "a whole number": isinstance(value, int) and not isinstance(value, bool),
              "a number": isinstance(value, (int, float)) and not isinstance(value, bool),
              "true or false": isinstance(value, bool), "anything": True}[shape.name]
        return None if ok else f"{at} must be {shape.name}, not {_kind_of(value)}"
    if isinstance(shape, OneOf):
        if any(value == v and type(value) is type(v) for v in shape.values):
            return None
        return f"{at} must be one of {', '.join(map(str, shape.values))}, not {_short(value)}"
    if isinstance(shape, list):
        if not isinstance(value, list):
            return f"{at} must be a list, not {_kind_of(value)}"
        for i, item in enumerate(value):
            why = problem(item, shape[0], f"{where}[{i}]")
            if why:
                return why
        return None
    if isinstance(shape, Map):
        if not isinstance(value, dict):
            return f"{at} must be a table, not {_kind_of(value)}"
        for k, item in value.items():
            why = problem(item, shape.shape, f"{where}[{_short(k)}]" if where else f"[{_short(k)}]")
            if why:
                return why
        return None
    if isinstance(shape, dict):
        if not isinstance(value, dict):
            return f"{at} must be a table, not {_kind_of(value)}"
        for key, sub in shape.items():
            name, optional = (key[:-1], True) if key.endswith("?") else (key, False)
            path = f"{where}.{name}" if where else name
            if name not in value:
                if optional:
                    continue
                return f"{path} is missing"
            why = problem(value[name], sub, path)
            if why:
                return why
        return None
    raise TypeError(f"not a shape: {shape!r}")


def _kind_of(value) -> str:
    if value is None:
        return "null"
    return {bool: "true/false", int: "a number", float: "a number", str: "text", list: "a list",
            dict: "a table"}.get(type(value), type(value).__name__)


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
