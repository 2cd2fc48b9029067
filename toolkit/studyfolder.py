"""Study folders (a sweep, a calibration, a validation): which kind of study runout made a folder for.

A study resumes in its own folder, so it cannot clear it the way a run folder is cleared
(:mod:`toolkit.runfolder`); instead it claims the folder once, with a marker, and refuses a folder of
someone else's files or of another kind of study.
"""
from __future__ import annotations

import json
from pathlib import Path

from .errors import RunoutError
from .fileio import LIMITS, atomic_write_text, read_regular

STUDY = ".runout-study.json"     # what kind of study folder runout made (sweep, calibration, validation)


def claim_study_folder(path, kind: str, writes=(), use_nonempty: bool = False, also_ours=None):
    """Make ``path`` a study folder of ``kind`` (a sweep, a calibration, a validation): an empty or new
    folder, or one that runout made for that kind (its marker file, or ``also_ours(path)`` true: an older
    folder of that kind); with ``use_nonempty`` another folder too, provided none of the names the study
    writes (``writes``) is taken. A study resumes in its own folder; it never writes over a user's files."""
    p = Path(path)
    marker = p / STUDY
    if p.is_dir() and any(p.iterdir()):
        try:
            doc = json.loads(read_regular(marker, LIMITS["json"]))
        except (OSError, ValueError, RecursionError):
            doc = None
        if isinstance(doc, dict) and doc.get("kind") == kind:
            return
        if isinstance(doc, dict) and isinstance(doc.get("kind"), str):
            raise RunoutError(f"{p}: holds a runout {shown_kind(doc['kind'])}, not a {kind}; choose another folder")
        if also_ours is None or not also_ours(p):
            taken = [n for n in writes if (p / n).exists() or (p / n).is_symlink()]
            if not use_nonempty or taken:
                raise RunoutError(
                    f"{p}: not empty and not a runout {kind}" + (
                        f" ({', '.join(taken)} would be overwritten); choose an empty or new folder" if taken else
                        "; choose an empty or new folder" + (", or pass --use-nonempty to write beside its files"
                                                             if writes else "")))
    p.mkdir(parents=True, exist_ok=True)
    if not (marker.exists() or marker.is_symlink()):
        atomic_write_text(marker, json.dumps({"written_by": "runout", "kind": kind}) + "\n")


def json_says(path, key: str, starts: str) -> bool:
    """Whether the JSON file ``path`` is a table whose ``key`` is a string starting with ``starts`` (how
    a study folder of an older runout, before the marker, is known as one)."""
    try:
        doc = json.loads(read_regular(path, LIMITS["json"]))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and isinstance(doc.get(key), str) and doc[key].startswith(starts)


def shown_kind(text: str) -> str:
    return "".join(ch for ch in str(text)[:40] if ch.isalnum() or ch in " -_")
