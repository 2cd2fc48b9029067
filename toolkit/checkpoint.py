"""A run's checkpoint: the state it continues from (``runout run --resume``): the reference's, bit for
bit, described here; YADE's, LIGGGHTS' and LAMMPS' hold their own restart files (:mod:`toolkit.engines.restarts`).

``OUT/checkpoint.npz`` is a NumPy archive, stored (not compressed): the Simulation's arrays
(:meth:`toolkit.dem.solver.Simulation.snapshot`), the run loop's record as UTF-8 JSON (``meta``) and,
last, ``mac``: an HMAC-SHA256 of every other member's name and stored bytes. The kernels index memory
with the integers a checkpoint holds, without bounds checks: a checkpoint runout did not write itself
could make them read or write anywhere. So a checkpoint is resumed only where its MAC verifies under
this user's key (``$XDG_CONFIG_HOME/runout/checkpoint.key``, else ~/.config; made 0600 on first use),
that is, by the account that wrote it (on a cluster, wherever that home is mounted). The MAC is checked
on the raw members, read in chunks, before numpy parses any of them (a forged header could ask for any
amount of memory). A checkpoint from elsewhere -- downloaded, shared, edited -- is refused by name, and
nothing is run from it.

Beyond the MAC a checkpoint must be of this scene (its sha256), this packing (the sha256 of the
initial grains), this seed and the same code (:func:`code_hash`): anything else would not continue the
run it claims to.
"""
from __future__ import annotations

import functools
import hashlib
import hmac
import json
import os
import secrets
import stat
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from . import fileio
from .errors import EngineError

NAME = "checkpoint.npz"
FORMAT = "runout-checkpoint 1"
MAX_BYTES = 64 << 30          # larger than any run this machine could hold in memory
MAX_META = 256 << 20
KEY_BYTES = 32


class CheckpointError(EngineError):
    """A checkpoint that cannot be resumed (its file named, and why): the run it belongs to fails, not
    the command."""


def key_path() -> Path:
    return Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config") / "runout" / "checkpoint.key"


def _key(create: bool) -> bytes | None:
    """This user's checkpoint key (made, 0600, when ``create`` and missing); None when there is none. A
    key file of another owner, readable by others, or too short is refused by name."""
    path = key_path()
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        fd = None
    except OSError as exc:
        raise CheckpointError(f"{path}: runout's checkpoint key cannot be read ({exc.strerror or exc}); move it "
                              "away") from None
    if fd is not None:
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
                raise CheckpointError(f"{path}: runout's checkpoint key must be a regular file of this user that "
                                      "no one else may read (chmod 600); move it away to make a new one")
            data = os.read(fd, 4096)
        finally:
            os.close(fd)
        if len(data) < KEY_BYTES:
            raise CheckpointError(f"{path}: runout's checkpoint key is {len(data)} bytes, not {KEY_BYTES} or more (cut "
                                  "short?); move it away to make a new one (checkpoints written under it are lost)")
        return data
    if not create:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    fresh = secrets.token_hex(KEY_BYTES).encode()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")      # 0600, a name of its own
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(fresh)
            fh.flush()
            os.fsync(fh.fileno())
        try:        # two first uses at once: the first link wins and both read it
            os.link(tmp, path)
        except FileExistsError:
            pass
    finally:
        os.unlink(tmp)
    return _key(create=False)


@functools.lru_cache(maxsize=1)
def code_hash() -> str:
    """The code a checkpoint's state continues under: every module of runout (the kernels, the physics,
    the geometry and packing, the run loop) and the numba and numpy that compile and run it. Taken once a
    process (7 ms here), when a run first needs it."""
    import numba

    root = Path(__file__).parent
    h = hashlib.sha256(f"numba {numba.__version__} numpy {np.__version__}".encode())
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()


MAC_MEMBER = "mac"        # the archive's last member: the MAC (hex) of all the others


def _mac_of_members(key: bytes, zf: zipfile.ZipFile) -> str:
    """HMAC-SHA256 of every member but the MAC (length-prefixed name, length-prefixed bytes, in the
    archive's order), read in chunks: nothing of a member is parsed before its MAC is checked."""
    h = hmac.new(key, digestmod=hashlib.sha256)
    for info in zf.infolist():
        if info.filename == MAC_MEMBER:
            continue
        name = info.filename.encode()
        h.update(len(name).to_bytes(8, "little") + name + info.file_size.to_bytes(8, "little"))
        with zf.open(info) as fh:
            while chunk := fh.read(1 << 22):
                h.update(chunk)
    return h.hexdigest()


def write(path, arrays: dict, meta: dict):
    """Write the checkpoint atomically (a temporary name, then renamed): ``arrays`` {name: ndarray},
    ``meta`` a JSON table; the MAC of the whole goes last, as its own member."""
    body = dict(arrays)
    body["meta"] = np.frombuffer(json.dumps(meta, allow_nan=False).encode(), dtype=np.uint8)
    key = _key(create=True)
    assert key is not None
    with fileio.atomic_path(path, suffix=".part") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **body)
        with zipfile.ZipFile(tmp, "a") as zf:
            mac = _mac_of_members(key, zf)
            zf.writestr(MAC_MEMBER, mac)


def read(path, expect: dict, names: tuple = ()) -> tuple[dict, dict]:
    """The arrays and the meta of the checkpoint at ``path``, refused with a named error unless runout
    wrote it under this user's key and its meta holds ``expect`` (scene, packing, seed, code). ``names``:
    the arrays it must hold (no other member is allowed). Nothing of it is parsed before its MAC checks."""
    meta, fh = _verified(Path(path), expect, names)
    path = Path(path)
    try:
        with fh, np.load(fh, allow_pickle=False) as z:
            arrays = {n: z[n] for n in names}
    except Exception as exc:     # written by runout and verified: only a fault of the disk gets here
        raise CheckpointError(f"{path}: cannot be read ({exc}); run without --resume to start over") from None
    return arrays, meta


def verify(path, expect: dict, names: tuple = ()) -> dict:
    """The meta of the checkpoint at ``path`` once its MAC, members and identity check (see :func:`read`),
    without reading its arrays; raises CheckpointError saying why not."""
    meta, fh = _verified(Path(path), expect, names)
    fh.close()
    return meta


def _verified(path: Path, expect: dict, names: tuple):
    """(meta, the open file) of a checkpoint whose MAC verifies, whose members are exactly ``names``
    (+ meta, MAC), stored, and whose meta holds ``expect``."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise CheckpointError(f"{path}: not a checkpoint runout wrote ({exc.strerror or exc})") from None
    fh = os.fdopen(fd, "rb")
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise CheckpointError(f"{path}: not a checkpoint runout wrote (not a regular file)")
        if st.st_size > MAX_BYTES:
            raise CheckpointError(f"{path}: {st.st_size} bytes, more than the {MAX_BYTES} runout reads")
        meta = _check(path, fh, expect, names)
        fh.seek(0)
        return meta, fh
    except BaseException:
        fh.close()
        raise


def _check(path: Path, fh, expect: dict, names: tuple) -> dict:
    try:
        with zipfile.ZipFile(fh) as zf:
            infos = zf.infolist()
            members = [i.filename for i in infos]
            want = sorted([f"{n}.npy" for n in names] + ["meta.npy", MAC_MEMBER])
            if sorted(members) != want or len(members) != len(set(members)):
                raise ValueError("its members are not a checkpoint's of this run" if names else "no members")
            # stored, as np.savez writes: no member inflates past the file
            if any(i.compress_type != zipfile.ZIP_STORED for i in infos):
                raise ValueError("a member is compressed")
            mac = zf.read(MAC_MEMBER) if zf.getinfo(MAC_MEMBER).file_size <= 128 else b""
            key = _key(create=False)
            if key is None or not hmac.compare_digest(mac, _mac_of_members(key, zf).encode()):
                raise CheckpointError(
                    f"{path}: its MAC does not verify under this user's key ({key_path()}): it was not written by "
                    "runout under this account (copied, shared or edited). runout resumes only its own checkpoints, "
                    "whose integers it trusts to index memory; run without --resume to start over")
            with zf.open("meta.npy") as m:
                raw = np.lib.format.read_array(m, allow_pickle=False)
    except CheckpointError:
        raise
    except Exception as exc:       # a stranger's archive: whatever zipfile or numpy made of it
        raise CheckpointError(f"{path}: not a checkpoint runout wrote ({exc}); move it away, or run without "
                              "--resume") from None
    try:
        if raw.dtype != np.uint8 or raw.size > MAX_META:
            raise ValueError("not UTF-8 bytes")
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (ValueError, RecursionError) as exc:
        raise CheckpointError(f"{path}: its record is not runout's ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a checkpoint of format {FORMAT!r}")
    for key_name, want_value in expect.items():
        if meta.get(key_name) != want_value:
            what = {"scene_sha256": "another scene (or the scene file changed since)",
                    "initial_sha256": "another initial packing", "seed": "another packing seed",
                    "code": "another version of runout, numba or numpy (resuming would not continue it bit for bit)",
                    "engine": "another engine",
                    "program": "another version of the engine (its restart files are its own format)"}.get(
                        key_name, f"another {key_name}")
            raise CheckpointError(f"{path}: written for {what}; run without --resume to start over")
    return meta


def initial_sha256(particles) -> str:
    """The sha256 of a run's initial grains (positions, radii, velocities, spins), as its checkpoint names them."""
    h = hashlib.sha256()
    for name in ("x", "y", "r", "vx", "vy", "omega"):
        h.update(np.ascontiguousarray(getattr(particles, name), dtype=np.float64).tobytes())
    return h.hexdigest()
