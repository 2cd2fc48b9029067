"""What a scene file's values may be: typed getters that raise SceneError naming the file, the key path,
the value and what is allowed, and the rules for the strings a scene may hold (docs/safety.md).
:func:`toolkit.scene.from_dict` reads every key through them.
"""
from __future__ import annotations

import difflib
import math
import os
import re
from pathlib import Path

from .errors import SceneError, _NOVALUE, shown

# What the strings of a scene may hold (docs/safety.md). A scene file is data shared like a document:
# its strings reach file names, engine inputs and terminals, so they are held to what is harmless in all.
ID_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"   # slope/wall ids, release.wall: they name files
ID_RULE = ("1 to 64 characters from A-Z a-z 0-9 _ . -, starting with a letter or a digit (ids name files "
           "and engine objects)")
# device names of Windows: a file geometry/<id>.stl of one of them cannot be opened there
RESERVED_IDS = {"con", "prn", "aux", "nul", *(f"com{k}" for k in range(1, 10)), *(f"lpt{k}" for k in range(1, 10))}
MAX_NAME = 128                 # characters of scene.name
MAX_PATH = 1024                # characters of packing.file
MAX_PATH_PART = 255            # bytes (UTF-8) of one folder or file name in packing.file (the usual file-system limit)
ALLOW_EXTERNAL = "RUNOUT_ALLOW_EXTERNAL_FILES"  # =1: packing.file may name a file outside the scene's folder


def check_keys(v: "Validator", table: dict, where: str, allowed: set):
    for k in table:
        if k not in allowed:
            close = difflib.get_close_matches(k, sorted(allowed), n=1)  # the key is shown escaped by SceneError
            hint = f' (did you mean "{close[0]}"?)' if close else f" (allowed: {', '.join(sorted(allowed))})"
            key = f"{where}.{k}" if where else k
            raise SceneError(v.file, key, table[k], f"unknown key{hint}")


MAGNITUDE = 1e30   # the largest magnitude of a scene number, and 1/that the smallest but 0


class Validator:
    """Typed getters that raise SceneError with the key path."""

    def __init__(self, file: str):
        self.file = file

    def _get(self, table, key, required, default):
        name = key.rsplit(".", 1)[-1]
        if name not in table:
            if required:
                raise SceneError(self.file, key, _NOVALUE, "missing (required)")
            return False, default
        return True, table[name]

    def table(self, raw, key, required):
        if key not in raw:
            if required:
                raise SceneError(self.file, f"[{key}]", _NOVALUE, "missing table (required)")
            return {}
        val = raw[key]
        if not isinstance(val, dict):
            raise SceneError(self.file, key, val, f"must be a table [{key}]")
        return val

    def array_of_tables(self, raw, key):
        val = raw.get(key, [])
        if not isinstance(val, list) or not all(isinstance(t, dict) for t in val):
            raise SceneError(self.file, key, val, f"must be an array of tables [[{key}]]")
        return val

    def string(self, table, key, required=False, default=None):
        found, val = self._get(table, key, required, default)
        if found and (not isinstance(val, str) or not val.strip()):
            raise SceneError(self.file, key, val, "must be a non-empty string")
        return val

    def identifier(self, table, key, required=False, default=None):
        """An id (slope, wall, release.wall): :data:`ID_PATTERN`, not a reserved device name."""
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        if not isinstance(val, str):
            raise SceneError(self.file, key, val, f"must be a string: {ID_RULE}")
        if not re.fullmatch(ID_PATTERN, val):
            bad = next((ch for ch in val if not re.fullmatch(r"[A-Za-z0-9_.-]", ch)), None)
            why = (f"has {len(val)} characters" if len(val) > 64 else "is empty" if not val
                   else f"starts with {shown(val[0])!r}" if bad is None
                   else f"holds {_describe_char(bad)}")
            raise SceneError(self.file, key, val, f"not a valid id: it {why}; an id is {ID_RULE}")
        if val.lower() in RESERVED_IDS:
            raise SceneError(self.file, key, val, "a reserved device name on Windows (con, prn, aux, nul, com1-9, "
                             "lpt1-9): its file geometry/<id>.stl could not be opened there")
        return val

    def name(self, table, key, required=False, default=None):
        """A human name: printable text (no control, separator or format character), at most MAX_NAME."""
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        if not isinstance(val, str) or not val.strip():
            raise SceneError(self.file, key, val, "must be a non-empty string")
        if len(val) > MAX_NAME:
            raise SceneError(self.file, key, val, f"is {len(val)} characters long: at most {MAX_NAME}")
        bad = next((k for k, ch in enumerate(val) if not ch.isprintable()), None)
        if bad is not None:
            raise SceneError(self.file, key, val, f"holds {_describe_char(val[bad])} at character {bad + 1}: a name "
                             "is printable text on one line (letters, digits, punctuation, symbols, spaces U+0020)")
        return val

    def scene_file(self, text, key, scene_path: Path) -> Path:
        """A file the scene names (packing.file): printable, bounded, inside the scene's folder.

        A shared scene must not make runout read (and so show or copy into a case) a file of the
        machine it runs on, e.g. /etc/shadow or ~/.ssh: a path is resolved (symbolic links followed)
        and must lie in the scene's folder or below it, unless RUNOUT_ALLOW_EXTERNAL_FILES=1."""
        bad = next((k for k, ch in enumerate(text) if not ch.isprintable()), None)
        if bad is not None:
            raise SceneError(self.file, key, text, f"holds {_describe_char(text[bad])} at character {bad + 1}: "
                             "a file name is printable text")
        if len(text) > MAX_PATH:
            raise SceneError(self.file, key, text, f"is {len(text)} characters long: at most {MAX_PATH}")
        for part in Path(text).parts:
            if len(part.encode("utf-8", "surrogatepass")) > MAX_PATH_PART:
                raise SceneError(self.file, key, text, f"a folder or file name in it is longer than {MAX_PATH_PART} "
                                 "bytes (what file systems allow)")
        folder = scene_path.parent
        fpath = folder / text
        try:
            inside = fpath.resolve().is_relative_to(folder.resolve())
            exists = fpath.is_file()
        except (OSError, RuntimeError) as exc:  # a loop of links, a name the system refuses
            raise SceneError(self.file, key, text, f"cannot be looked up ({getattr(exc, 'strerror', None) or exc})") from None
        if not inside and os.environ.get(ALLOW_EXTERNAL) != "1":
            raise SceneError(self.file, key, text, f"lies outside the scene's folder ({shown(folder.resolve())}): a "
                             "scene may name only files in its own folder or below it, so a shared scene cannot "
                             f"read the files of the machine it runs on (set {ALLOW_EXTERNAL}=1 to allow it)")
        if not exists:
            raise SceneError(self.file, key, text, f"no such file (looked for {shown(fpath)})")
        return fpath

    def boolean(self, table, key, default):
        found, val = self._get(table, key, False, default)
        if found and not isinstance(val, bool):
            raise SceneError(self.file, key, val, "must be true or false")
        return val

    def choice(self, table, key, options, default):
        found, val = self._get(table, key, False, default)
        if found and val not in options:
            close = difflib.get_close_matches(str(val), options, n=1)
            hint = f' (did you mean "{close[0]}"?)' if close else ""
            raise SceneError(self.file, key, val, f"must be one of {', '.join(map(repr, options))}{hint}")
        return val

    def _as_float(self, key, val, what="a number"):
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise SceneError(self.file, key, val, f"must be {what}")
        try:
            val = float(val)
        except OverflowError:
            raise SceneError(self.file, key, _NOVALUE, f"an integer too large for a number (at most {MAGNITUDE:g})") from None
        if not math.isfinite(val):
            raise SceneError(self.file, key, val, "must be finite")
        if val != 0.0 and not (1.0 / MAGNITUDE <= abs(val) <= MAGNITUDE):
            # a denormal density or a 1e-300 restitution divides by zero in every engine; 1e300 overflows
            raise SceneError(self.file, key, val, f"must be 0 or between {1 / MAGNITUDE:g} and {MAGNITUDE:g} in "
                             "magnitude (SI units: no scene needs more, and the engines' arithmetic breaks beyond)")
        return val

    def number(self, table, key, required=False, default=None, positive=False, minimum=None,
               interval=None, closed_low=False, open_high=False):
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        val = self._as_float(key, val)
        if positive and val <= 0:
            raise SceneError(self.file, key, val, "must be > 0")
        if minimum is not None and val < minimum:
            raise SceneError(self.file, key, val, f"must be >= {minimum:g}")
        if interval is not None:
            lo, hi, text = interval
            low_ok = val >= lo if closed_low else val > lo
            high_ok = val < hi if open_high else val <= hi
            if not (low_ok and high_ok):
                raise SceneError(self.file, key, val, f"must be in {text}")
        return val

    def integer(self, table, key, required=False, default=None, minimum=None, maximum=None):
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        if isinstance(val, bool) or not isinstance(val, int):
            raise SceneError(self.file, key, val, "must be an integer")
        if minimum is not None and val < minimum:
            raise SceneError(self.file, key, val, f"must be >= {minimum}")
        if maximum is not None and val > maximum:
            raise SceneError(self.file, key, val, f"must be <= {maximum}")
        return val

    def point(self, table, key, required=False, default=None):
        found, val = self._get(table, key, required, default)
        if not found:
            return val
        if not isinstance(val, list) or len(val) != 2:
            raise SceneError(self.file, key, val, "must be a pair of numbers [a, b]")
        return tuple(self._as_float(key, x, "a pair of numbers [a, b]") for x in val)

    def points(self, table, key, required=False, min_count=1, max_count=None):
        found, val = self._get(table, key, required, None)
        if not found:
            return None
        if not isinstance(val, list) or len(val) < min_count:
            raise SceneError(self.file, key, val, f"must be a list of at least {min_count} [x, y] points")
        if max_count is not None and len(val) > max_count:
            raise SceneError(self.file, key, _NOVALUE, f"has {len(val)} points: at most {max_count}")
        out = []
        for j, p in enumerate(val):
            if not isinstance(p, list) or len(p) != 2:
                raise SceneError(self.file, f"{key}[{j}]", p, "must be a point [x, y]")
            out.append(tuple(self._as_float(f"{key}[{j}]", x, "a point [x, y] of numbers") for x in p))
        return tuple(out)

    def size_classes(self, table, key):
        val = table["size_classes"]
        if not isinstance(val, list) or not val:
            raise SceneError(self.file, key, val, "must be a non-empty list of {radius, fraction} tables")
        out = []
        for j, c in enumerate(val):
            k = f"{key}[{j}]"
            if not isinstance(c, dict):
                raise SceneError(self.file, k, c, "must be a table {radius = R, fraction = F}")
            check_keys(self, c, k, {"radius", "fraction"})
            out.append((self.number(c, f"{k}.radius", required=True, positive=True),
                        self.number(c, f"{k}.fraction", required=True, positive=True)))
        total = sum(f for _, f in out)
        if abs(total - 1.0) > 1e-6:
            raise SceneError(self.file, key, val, f"fractions must add up to 1 (they add up to {total:g})")
        return tuple(out)


def _describe_char(ch: str) -> str:
    """``a line feed (U+000A)``: a character named, never shown raw."""
    import unicodedata

    names = {"\n": "a line feed", "\r": "a carriage return", "\t": "a tab", "\x00": "a NUL character",
             " ": "a space"}
    name = names.get(ch) or f"the character {unicodedata.name(ch, 'unnamed').lower()}"
    return f"{name} (U+{ord(ch):04X})"
