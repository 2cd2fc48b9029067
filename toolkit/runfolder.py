"""A folder runout writes into: it owns only what it wrote, and one run writes into it at a time.

    with RunFolder(out) as folder:       # takes the lock, removes what the previous run wrote
        ...                              # every toolkit.fileio write under ``out`` is recorded
        folder.engine_dir("case/post")   # a folder an engine writes into: its new files count as ours

The folder keeps ``.runout-manifest.json``: the files runout wrote there (relative paths). A rerun
removes exactly those (a symlink among them is unlinked, never followed), so a user's own file beside
the results survives; no folder is ever removed recursively. A non-empty folder without a manifest is
not a runout folder and is refused unless the caller passes ``allow_foreign`` (``--use-nonempty`` on the
command line) — and even then no file runout did not write is overwritten or deleted.

Each kind of folder declares the names it can hold (``writes``: patterns such as ``frames/frame_*.vtu``,
``*`` within one name, ``**`` any depth). A manifest is data anyone may have written (a downloaded or
shared run folder): one that lists a name the folder's kind never holds is refused whole and nothing is
deleted, so a forged manifest cannot name a user's ``notes.md`` beside the results. What an engine writes
into its folders counts as runout's only where it matches too.

A file whose name the scene chooses (its packing file, copied beside a case's scene.toml) is on no list:
it is written *sealed* (:func:`seal`), and the manifest keeps its sha256. A rerun removes it only while
it still holds exactly those bytes, so a forged entry cannot remove a user's file of that name.

``.runout.lock`` holds the pid and host of the run writing into the folder: a second run is refused
with a named error; a lock whose process no longer runs on this host is taken over, with a note.
"""
from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import os
import re
import socket
import stat
import sys
import threading
import time
from pathlib import Path

from .errors import FolderError, RunoutError

MANIFEST = ".runout-manifest.json"
LOCK = ".runout.lock"
_HIDDEN = {MANIFEST, LOCK, ".runout-study.json"}   # the last: toolkit.studyfolder
ENGINE_DIRS = "case"             # engine folders are case/NAME (toolkit.engines.base: case/post, case/out)
MAX_MANIFEST_BYTES = 64 << 20
MAX_SEALED_BYTES = 1 << 30       # a sealed file larger than this is never hashed, so never removed
# the manifest's temporary name while _save writes it: left behind by a run killed in that instant
_MANIFEST_PART = re.compile(re.escape(MANIFEST) + r"\.\d+\.\d+\.part")
# toolkit.fileio's temporary name of a file it writes (mkstemp: a dot, the name, 8 characters, .part):
# left behind by a run killed while writing it (a checkpoint of a large run takes seconds)
_ATOMIC_PART = re.compile(r"\.(?P<name>[^/]+)\.[a-z0-9_]{8}\.part(\.[A-Za-z0-9]+)?")

_active: list["RunFolder"] = []      # open folders, innermost last (a sweep's runs sit inside the sweep)
_guard = threading.Lock()


class RunFolder:
    """Ownership, cleanup and the lock of one output folder (see the module docstring)."""

    def __init__(self, path, writes: tuple[str, ...], *, allow_foreign: bool = False, what: str = "output folder",
                 keep: bool = False):
        """``keep``: the previous run's files stay (a resumed run goes on writing them; see :meth:`discard`)."""
        self.path = Path(path)
        self.keep = keep
        self.writes = tuple(writes)         # the names this kind of folder holds (see the module docstring)
        self.allow_foreign = allow_foreign
        self.what = what
        self.files: set[str] = set()        # written by this run (relative, posix)
        self.previous: set[str] = set()     # written by an earlier run (from the manifest)
        self.dirs: set[str] = set()         # engine folders whose new files are ours
        self.sealed: dict[str, str | None] = {}   # files of a name the scene chose -> their sha256 (see seal)
        self._sealing: set[str] = set()
        self._snap: dict[str, set[str]] = {}
        self._locked = False
        self._pid = os.getpid()

    # -- opening and closing ----------------------------------------------------------------------

    def __enter__(self) -> "RunFolder":
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def open(self):
        p = self.path
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FolderError(f"{p}: cannot create the {self.what} ({exc.strerror or exc})") from None
        if not os.access(p, os.W_OK | os.X_OK):
            raise FolderError(f"{p}: the {self.what} is not writable")
        self._lock()
        try:
            for c in p.iterdir():        # the lock is ours: a temporary file here is a killed run's
                part = _ATOMIC_PART.fullmatch(c.name)
                killed = _MANIFEST_PART.fullmatch(c.name) or (part is not None and matches(part["name"], self.writes))
                if killed and c.is_file() and not c.is_symlink():
                    with contextlib.suppress(OSError):
                        c.unlink()
            manifest = self._read_manifest()
            if manifest is None:
                problem = None if self.allow_foreign else foreign_problem(p, self.what)
                if problem:
                    raise FolderError(problem)
                manifest = {"files": [], "dirs": [], "sealed": {}}
            self.previous = set(manifest["files"])
            for rel in manifest["dirs"]:     # an earlier run's engine folder: what it holds is that run's
                self.previous |= self._engine_files(rel)
            if self.keep:
                self.sealed = dict(manifest["sealed"])
            else:
                self._clear_previous()
                self._clear_sealed(manifest["sealed"])
            self._save()
        except BaseException:
            self._unlock()
            raise
        with _guard:
            _active.append(self)

    def close(self):
        for rel in list(self.dirs):
            self._collect(rel)
        with _guard:
            if self in _active:
                _active.remove(self)
        if os.getpid() == self._pid:
            try:
                self._save()
            finally:            # a full disk refuses the manifest: the folder is still free for the rerun
                self._unlock()

    # -- what the run writes --------------------------------------------------------------------

    def owns(self, path) -> bool:
        rel = self._rel(path)
        return rel is not None and (rel in self.files or rel in self.previous)

    def before_write(self, path):
        """Called by :mod:`toolkit.fileio` before it renames a finished file onto ``path``."""
        rel = self._rel(path)
        if rel is None:
            return
        target = self.path / rel
        link = self._link_above(rel)
        if link is not None:
            raise FolderError(f"{link}: is a symbolic link; runout does not write through links inside its folders")
        if rel in self._sealing:
            if (target.exists() or target.is_symlink()) and rel not in self.sealed:
                raise _not_ours(target)
            self.sealed[rel] = None       # its sha256 once it is written (_save; again if written again)
            self._save()
            return
        if not matches(rel, self.writes):
            _unlisted(self, rel)
        if (target.exists() or target.is_symlink()) and rel not in self.files and rel not in self.previous:
            raise _not_ours(target)
        self.files.add(rel)
        self._save()

    def discard(self, rel: str):
        """Remove the file ``rel`` an earlier run wrote here (a kept folder's result that a resumed run
        must not leave standing while it runs); a file runout did not write is never touched."""
        if rel not in self.previous and rel not in self.files:
            return
        target = self.path / rel
        if ".." in Path(rel).parts or self._link_above(rel) is not None:
            return
        with contextlib.suppress(FileNotFoundError, IsADirectoryError, NotADirectoryError):
            if target.is_symlink() or target.is_file():
                target.unlink()
        self.previous.discard(rel)
        self.files.discard(rel)
        self._save()

    def engine_dir(self, rel: str) -> Path:
        """A sub-folder an external engine writes into (dumps, logs): created if missing, never a link.
        Files that appear in it during this run are recorded as runout's when the folder closes."""
        d = self.path / rel
        for q in [d, *d.parents]:
            if q == self.path:
                break
            if q.is_symlink():
                raise FolderError(f"{q}: is a symbolic link; runout does not let an engine write through it")
        d.mkdir(parents=True, exist_ok=True)
        self.dirs.add(rel)
        self._snap[rel] = {c.name for c in d.iterdir()}
        self._save()
        return d

    def seal(self, path):
        """Let the next write of ``path`` (a name the scene chose, on no list) go ahead as a sealed file."""
        rel = self._rel(path)
        if rel is not None and _bad_entry(rel) is None:
            self._sealing.add(rel)

    def record(self, path):
        """Record a file that runout (or its engine) wrote without toolkit.fileio (a streamed log)."""
        rel = self._rel(path)
        if rel is not None:
            if not matches(rel, self.writes):
                _unlisted(self, rel)
            self.files.add(rel)

    def _collect(self, rel):
        d = self.path / rel
        if not d.is_dir() or d.is_symlink():
            return
        before = self._snap.get(rel, set())
        for c in d.iterdir():    # only names runout knows: another's are left alone on the rerun
            if c.name not in before and (c.is_file() or c.is_symlink()) and matches(f"{rel}/{c.name}", self.writes):
                self.files.add(f"{rel}/{c.name}")

    # -- internals ------------------------------------------------------------------------------

    def _rel(self, path) -> str | None:
        path = Path(os.path.abspath(path))
        base = Path(os.path.abspath(self.path))
        try:
            rel = path.relative_to(base)
        except ValueError:
            return None
        return rel.as_posix()

    def _link_above(self, rel: str) -> Path | None:
        """The first folder between this folder and ``rel`` that is a symbolic link, or None."""
        for parent in reversed(Path(rel).parents):
            if str(parent) != "." and (self.path / parent).is_symlink():
                return self.path / parent
        return None

    def _clear_previous(self):
        for rel in sorted(self.previous):
            target = self.path / rel
            if ".." in Path(rel).parts or self._link_above(rel) is not None:
                continue   # never reach through a link to delete
            with contextlib.suppress(FileNotFoundError, IsADirectoryError, NotADirectoryError):
                if target.is_symlink() or target.is_file():
                    target.unlink()
        self.previous = set()

    def _clear_sealed(self, sealed: dict):
        """Remove the sealed files of an earlier run that still hold the bytes it wrote (see seal)."""
        for rel, digest in sorted(sealed.items()):
            target = self.path / rel
            if digest is None or target.is_symlink() or not target.is_file() or self._link_above(rel) is not None:
                continue
            with contextlib.suppress(OSError):
                if target.stat().st_size <= MAX_SEALED_BYTES and sha256_of_file(target) == digest:
                    target.unlink()

    def _engine_files(self, rel: str) -> set[str]:
        d = self.path / rel
        if d.is_symlink() or not d.is_dir() or (self.path / ENGINE_DIRS).is_symlink():
            return set()
        return {f"{rel}/{c.name}" for c in d.iterdir()
                if (c.is_symlink() or c.is_file()) and matches(f"{rel}/{c.name}", self.writes)}

    def _read_manifest(self):
        """The manifest's files and dirs, checked whole: every entry a plain relative path inside the
        folder (no '..', no absolute path, no '.' part), engine dirs only of the form case/NAME. A manifest
        is data anyone may have written (a downloaded or shared run folder): one that lists anything else is
        refused and nothing is deleted."""
        f = self.path / MANIFEST
        if not (f.exists() or f.is_symlink()):
            return None
        where = f"{f}: not a manifest runout wrote"
        if f.is_symlink() or not f.is_file():
            raise FolderError(f"{where} (not a regular file); move it away to use this folder")
        try:
            if f.stat().st_size > MAX_MANIFEST_BYTES:
                raise ValueError(f"larger than {MAX_MANIFEST_BYTES} bytes")
            data = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as exc:
            raise FolderError(f"{where} ({exc}); move it away to use this folder") from None
        if not isinstance(data, dict):
            raise FolderError(f"{where} (not a table); move it away to use this folder")
        sealed = data.get("sealed", {})
        if not isinstance(sealed, dict) or not all(
                isinstance(k, str) and (v is None or (isinstance(v, str) and len(v) == 64)) for k, v in sealed.items()):
            raise FolderError(f"{where}: 'sealed' must be a table of paths and sha256s; nothing was deleted")
        for e in sealed:
            why = _bad_entry(e)
            if why:
                raise FolderError(f"{where}: 'sealed' lists {e[:200]!r}, {why}; nothing was deleted")
        for key in ("files", "dirs"):
            entries = data.get(key, [])
            if not isinstance(entries, list) or not all(isinstance(e, str) for e in entries):
                raise FolderError(f"{where}: '{key}' must be a list of paths; nothing was deleted")
            for e in entries:
                why = _bad_entry(e, engine_dir=key == "dirs")
                if why is None and not (holds_dir(e, self.writes) if key == "dirs" else matches(e, self.writes)):
                    why = f"a name a {self.what} of runout never holds"
                if why:
                    raise FolderError(f"{where}: '{key}' lists {e[:200]!r}, {why}; nothing was deleted (move the "
                                      f"manifest away, or write into another folder)")
        return {"files": data.get("files", []), "dirs": data.get("dirs", []), "sealed": sealed}

    def _save(self):
        for rel, digest in self.sealed.items():
            f = self.path / rel
            if digest is None and f.is_file() and not f.is_symlink() and f.stat().st_size <= MAX_SEALED_BYTES:
                self.sealed[rel] = sha256_of_file(f)
        data = {"written_by": "runout", "files": sorted(self.files | self.previous), "dirs": sorted(self.dirs)}
        if self.sealed:        # (only then: a manifest of no sealed file reads as before)
            data["sealed"] = dict(sorted(self.sealed.items()))
        target = self.path / MANIFEST
        tmp = target.with_name(f"{MANIFEST}.{os.getpid()}.{threading.get_ident()}.part")
        try:
            tmp.write_text(json.dumps(data, indent=1) + "\n")
            os.replace(tmp, target)
        except BaseException:   # a full disk: no half-written manifest left beside the last whole one
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise

    def _lock(self):
        lock = self.path / LOCK
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}
        for _ in range(3):
            try:
                _take(lock, me)
            except FileExistsError:
                holder = _read_lock(lock)
                if holder is not None and _alive(holder):
                    raise FolderError(
                        f"{self.path}: another runout (pid {holder.get('pid')} on {holder.get('host')}) is writing "
                        f"into this folder; wait for it, or choose another folder") from None
                with contextlib.suppress(FileNotFoundError):
                    lock.unlink()
                if holder is not None:
                    print(f"note: {self.path}: took over the lock of a runout that no longer runs "
                          f"(pid {holder.get('pid')} on {holder.get('host')})", file=sys.stderr)
                continue
            except OSError as exc:
                raise FolderError(f"{self.path}: cannot write into the {self.what} ({exc.strerror or exc})") from None
            self._locked = True
            return
        raise FolderError(f"{self.path}: cannot take the folder's lock {lock}")

    def _unlock(self):
        if self._locked:
            with contextlib.suppress(OSError):
                (self.path / LOCK).unlink()
            self._locked = False


def _take(lock: Path, me: dict):
    """Create ``lock`` holding ``me``, or raise FileExistsError if it exists.

    A complete private file is hard-linked to the lock's name: link() makes the name or fails, also on
    NFS, where O_CREAT|O_EXCL is not atomic across clients (a run folder on /shared); a reply lost on
    the way is told by the private file's link count. The lock is never seen half-written. Where the
    file system has no hard links, O_EXCL is the fallback."""
    tmp = lock.with_name(f"{lock.name}.{socket.gethostname()}.{os.getpid()}.{threading.get_ident()}."
                         f"{os.urandom(4).hex()}")
    tmp.write_text(json.dumps(me))
    try:
        try:
            os.link(tmp, lock)
        except FileExistsError:
            if tmp.stat().st_nlink == 2:       # a retried link() after a lost reply: it is ours
                return
            raise
        except OSError as exc:
            if tmp.stat().st_nlink == 2:       # the link was made; its reply was lost
                return
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK, errno.EXDEV):
                raise
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)   # no hard links here
            with os.fdopen(fd, "w") as fh:
                json.dump(me, fh)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def replaced_bytes(path, writes: tuple[str, ...] = ("**",)) -> int:
    """Bytes held by the files an earlier run wrote into folder ``path`` (its manifest's, read as a stranger's
    file; ``writes``: the names that kind of folder holds, by default any: a manifest that lists another is
    refused when the folder opens, so counting it only delays that error), which a rerun there deletes
    before it writes: space a disk check may count as free. 0 where the folder has no valid manifest."""
    folder = RunFolder(path, writes)
    if not folder.path.is_dir():
        return 0
    try:
        manifest = folder._read_manifest()
    except RunoutError:
        return 0
    if not manifest:
        return 0
    total = 0
    rels = set(manifest["files"])
    for rel in manifest["dirs"]:
        rels |= folder._engine_files(rel)
    dev = folder.path.stat().st_dev
    for rel in rels:
        f = folder.path / rel
        # what the rerun's clearing really frees: a plain file with no other name, on this folder's disk,
        # not reached through a link (which the clearing never follows)
        if folder._link_above(rel) is not None:
            continue
        with contextlib.suppress(OSError):
            st = f.lstat()
            if stat.S_ISREG(st.st_mode) and st.st_nlink == 1 and st.st_dev == dev:
                total += st.st_size
    return total


def foreign_problem(path, what: str = "output folder") -> str | None:
    """Why runout may not write into ``path`` without --use-nonempty (it holds files and no manifest of
    runout's), or None. A check to make before any work, the same that opening the folder makes."""
    p = Path(path)
    if not p.is_dir() or (p / MANIFEST).exists() or (p / MANIFEST).is_symlink():
        return None
    foreign = [c.name for c in p.iterdir() if c.name not in _HIDDEN and not c.name.startswith(LOCK + ".")
               and not _MANIFEST_PART.fullmatch(c.name)]
    if not foreign:
        return None
    names = ", ".join(sorted(foreign)[:3]) + (", ..." if len(foreign) > 3 else "")
    return (f"{p}: the {what} is not empty and was not written by runout ({names}); choose an empty or new "
            f"folder, or pass --use-nonempty to write beside those files (runout will neither overwrite nor "
            f"delete them)")


def _not_ours(target: Path) -> FolderError:
    return FolderError(f"{target}: exists and was not written by runout; not overwritten "
                       f"(move it away, or write into another folder)")


def seal(path):
    """Before writing ``path``, a file whose name the scene chose (its packing file copied beside a case):
    the open folder around it records it sealed (:meth:`RunFolder.seal`); outside any folder, nothing."""
    folder = active_for(path)
    if folder is not None:
        folder.seal(path)


def sha256_of_file(path: Path) -> str:
    """The sha256 (hex) of the file at ``path``, read in blocks."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def matches(rel: str, patterns) -> bool:
    """Whether the relative posix path ``rel`` is one of ``patterns``: matched part by part, ``*`` and
    ``?`` within one name (fnmatch, case-sensitive), ``**`` any number of parts."""
    parts = rel.split("/")
    return any(_match(parts, p.split("/")) for p in patterns)


def holds_dir(rel: str, patterns) -> bool:
    """Whether some pattern of ``patterns`` names files inside the folder ``rel`` (an engine folder)."""
    parts = rel.split("/")
    for p in patterns:
        folder = p.split("/")
        folder = folder if folder[-1] == "**" else folder[:-1]
        if "**" in folder:
            folder = folder[:folder.index("**")]
            if len(parts) >= len(folder) and _match(parts[:len(folder)], folder):
                return True
        elif _match(parts, folder):
            return True
    return False


def _match(parts: list[str], pattern: list[str]) -> bool:
    if not pattern:
        return not parts
    if pattern[0] == "**":
        return any(_match(parts[i:], pattern[1:]) for i in range(len(parts) + 1))
    return bool(parts) and fnmatch.fnmatchcase(parts[0], pattern[0]) and _match(parts[1:], pattern[1:])


def _unlisted(folder: "RunFolder", rel: str):
    """runout wrote a name its folder's kind does not list: a gap in the list (the next run would refuse the
    manifest that records it). The tests make it an error (RUNOUT_CHECK_WRITES) so the lists stay whole."""
    text = f"runout wrote {rel!r}, which is not among the names a {folder.what} holds ({folder.path})"
    if os.environ.get("RUNOUT_CHECK_WRITES"):
        raise RuntimeError(text + ": add it to that folder's list of names")
    print(f"note: {text}; please report it", file=sys.stderr)


def _bad_entry(rel: str, engine_dir: bool = False) -> str | None:
    """Why ``rel`` cannot be a path a runout folder's manifest lists, or None."""
    if not rel or any(not ch.isprintable() for ch in rel) or "\\" in rel:
        return "not a printable path"
    if rel.startswith("/") or (len(rel) > 1 and rel[1] == ":"):
        return "an absolute path"
    parts = rel.split("/")
    if any(part in ("", ".", "..") for part in parts):
        return "not a plain relative path (an empty, '.' or '..' part)"
    if parts[-1] in _HIDDEN or parts[0] in _HIDDEN:
        return "runout's own bookkeeping file"
    if engine_dir and (len(parts) != 2 or parts[0] != ENGINE_DIRS):
        return f"not an engine folder ({ENGINE_DIRS}/NAME)"
    return None


MAX_LOCK = 4096        # bytes: a lock runout writes holds a pid, a host name and a time


def _read_lock(path: Path):
    """The holder a folder's lock names, None where there is none; a lock that is no file runout writes (a
    FIFO, a device or a link to one, which a read would wait on or never end) is refused, left in place."""
    from .readback import read_regular

    try:
        text = read_regular(path, MAX_LOCK)
    except FileNotFoundError:
        return None
    except ValueError as exc:
        raise FolderError(f"{path}: {exc}: not a lock runout writes; move it away") from None
    except OSError:
        text = b""
    try:
        data = json.loads(text)
    except (ValueError, RecursionError):
        # a lock being written this instant reads empty: treat it as held for a moment
        try:
            age = time.time() - path.stat().st_mtime
        except OSError:
            return None
        return {"pid": -1, "host": socket.gethostname(), "fresh": age < 5.0}
    return data if isinstance(data, dict) else None


def _alive(holder: dict) -> bool:
    if holder.get("fresh"):
        return True
    if holder.get("host") != socket.gethostname():
        return True    # another machine's run: cannot tell, so it holds the folder
    from .workers import alive

    return alive(holder.get("pid"))


def active_for(path) -> "RunFolder | None":
    """The innermost open folder of this process that contains ``path``."""
    with _guard:
        folders = [f for f in _active if f._pid == os.getpid()]
    for f in reversed(folders):
        if f._rel(path) is not None:
            return f
    return None
