"""Errors a user can act on: each names the file, the key path and what is wrong."""
from __future__ import annotations


def disk_full_advice(exc: OSError) -> str:
    """What to do where ``exc`` says the disk (or the quota) is full, "" otherwise: one wording for every
    message that meets it."""
    import errno

    if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
        return ""
    return ("the disk is full; free space and run the same command again (what was written so far is kept, "
            "and the rerun replaces it)")


class RunoutError(Exception):
    """Base of every error the CLI reports as a message instead of a traceback."""


class SceneError(RunoutError):
    """A scene file (or a file it names) is invalid.

    ``str(err)`` reads ``slope.toml: material.restitution = 1.3: must be in (0, 1]``.
    """

    def __init__(self, file: str, key: str, value, problem: str):
        self.file, self.key, self.value, self.problem = str(file), key, value, problem
        where = f"{shown(self.file)}: {shown(key)}" if key else shown(self.file)
        value_text = "" if value is _NOVALUE else f" = {_short(value)}"
        super().__init__(f"{where}{value_text}: {problem}")

    def __reduce__(self):
        # rebuilt from its parts when it comes back from a worker process (the default pickles only the
        # message, which __init__ cannot take)
        return (SceneError, (self.file, self.key, self.value, self.problem))


class FolderError(RunoutError):
    """A folder runout may not write into now (busy, not its own, a forged manifest): nothing about the
    run itself, so a sweep does not keep it as the run's end (the same run may succeed once it is mended)."""


class EngineError(RunoutError):
    """An external engine is missing or failed; the message names the command and its log."""


class _NoValue:
    def __repr__(self):
        return "<no value>"

    def __reduce__(self):
        return "_NOVALUE"   # the one instance, also after pickling (``value is _NOVALUE``)


_NOVALUE = _NoValue()


def _short(value) -> str:
    try:
        text = repr(value) if not isinstance(value, str) else f'"{shown(value)}"'
    except (ValueError, RecursionError):   # an int past Python's digit limit, a list nested thousands deep
        text = f"<{type(value).__name__} too large to show>"
    return text if len(text) <= 80 else text[:77] + "..."


def shown(text) -> str:
    """``text`` safe to print in a message: every character Python calls non-printable (controls, line
    and paragraph separators, spaces other than U+0020, format characters such as bidi overrides or a
    byte-order mark) and the backslash as their escapes (``\\n``, ``\\u2028``, ``\\\\``), so a message
    never moves the cursor, hides text or shows an invisible character, and an escape in the message
    cannot be mistaken for the text."""
    return "".join(ch if ch.isprintable() and ch != "\\" else repr(ch)[1:-1] for ch in str(text))
