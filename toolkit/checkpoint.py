"""A reference run's checkpoint: the state it continues from bit for bit (``runout run --resume``).

``OUT/checkpoint.npz`` is a NumPy archive read with ``allow_pickle=False``: the Simulation's arrays
(:meth:`toolkit.dem.solver.Simulation.snapshot`), the run loop's record as UTF-8 JSON (``meta``) and an
HMAC-SHA256 (``mac``) over every name, dtype, shape and byte. The kernels index memory with the
integers a checkpoint holds, without bounds checks: a checkpoint runout did not write itself could
make them read or write anywhere. So a checkpoint is resumed only where its MAC verifies under this
user's key (``$XDG_CONFIG_HOME/runout/checkpoint.key``, else ~/.config; made 0600 on first use), that is,
by the account that wrote it (on a cluster, wherever that home is mounted). A checkpoint from
elsewhere -- downloaded, shared, edited -- is refused by name, and nothing is run from it.

Beyond the MAC a checkpoint must be of this scene (its sha256), this packing (the sha256 of the
initial grains), this seed and the same code (:func:`toolkit.packing.settling_code` with the run loop):
anything else would not continue the run it claims to.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import zipfile
from pathlib import Path

import numpy as np

from . import fileio
from .errors import RunoutError

NAME = "checkpoint.npz"
FORMAT = "runout-checkpoint 1"
MAX_BYTES = 64 << 30          # larger than any run this machine could hold in memory
MAX_META = 256 << 20
KEY_BYTES = 32


class CheckpointError(RunoutError):
    """A checkpoint that cannot be resumed (its file named, and why)."""


def key_path() -> Path:
    return Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config") / "runout" / "checkpoint.key"


def _key(create: bool) -> bytes | None:
    """This user's checkpoint key (made, 0600, when ``create`` and missing); None when there is none."""
    path = key_path()
    try:
        data = fileio.read_regular(path, 4096)
    except FileNotFoundError:
        data = b""
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{path}: runout's checkpoint key cannot be read ({exc}); move it away") from None
    if len(data) >= KEY_BYTES:
        return data
    if not create:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    fresh = secrets.token_hex(KEY_BYTES).encode()
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, fresh)
    finally:
        os.close(fd)
    try:            # two first uses at once: the first link wins and both read it
        os.link(tmp, path)
    except FileExistsError:
        pass
    finally:
        os.unlink(tmp)
    return fileio.read_regular(path, 4096)


def code_hash() -> str:
    """The code a checkpoint's state continues under: the kernels and the physics (as for a settled
    packing) and the run loop."""
    from . import packing

    h = hashlib.sha256(packing.settling_code().encode())
    h.update((Path(__file__).parent / "engines" / "ref.py").read_bytes())
    return h.hexdigest()


def _mac(key: bytes, arrays: dict) -> str:
    h = hmac.new(key, digestmod=hashlib.sha256)
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(memoryview(a.reshape(-1)).cast("B") if a.size else b"")
    return h.hexdigest()


def write(path, arrays: dict, meta: dict):
    """Write the checkpoint atomically (a temporary name, then renamed): ``arrays`` {name: ndarray},
    ``meta`` a JSON table."""
    body = dict(arrays)
    body["meta"] = np.frombuffer(json.dumps(meta, allow_nan=False).encode(), dtype=np.uint8)
    body["mac"] = np.frombuffer(_mac(_key(create=True), body).encode(), dtype=np.uint8)
    with fileio.atomic_open(path, "wb") as fh:
        np.savez(fh, **body)


def read(path, expect: dict) -> tuple[dict, dict]:
    """The arrays and the meta of the checkpoint at ``path``, refused with a named error unless runout
    wrote it under this user's key and its meta holds ``expect`` (scene, packing, seed, code)."""
    path = Path(path)
    odd = fileio.not_regular(path)
    if odd or path.is_symlink():
        raise CheckpointError(f"{path}: not a checkpoint runout wrote (it {odd or 'is a symbolic link'})")
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise ValueError(f"{size} bytes, more than the {MAX_BYTES} runout reads")
        with zipfile.ZipFile(path) as zf:     # stored, as np.savez writes: no member inflates past the file
            if any(i.compress_type != zipfile.ZIP_STORED for i in zf.infolist()):
                raise ValueError("a member is compressed")
        with np.load(path, allow_pickle=False) as z:
            names = list(z.files)
            if "mac" not in names or "meta" not in names:
                raise ValueError("it has no MAC or no record")
            arrays = {}
            for name in names:
                a = z[name]
                if a.dtype.kind not in "biuf" or a.dtype.hasobject:
                    raise ValueError(f"'{name}' is of dtype {a.dtype}")
                arrays[name] = a
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise CheckpointError(f"{path}: not a checkpoint runout wrote ({exc}); move it away, or run without "
                              "--resume") from None
    mac = arrays.pop("mac")
    key = _key(create=False)
    if key is None or mac.dtype != np.uint8 or not hmac.compare_digest(
            bytes(mac.tobytes()), _mac(key, arrays).encode()):
        raise CheckpointError(f"{path}: its MAC does not verify under this user's key ({key_path()}): it was not "
                              "written by runout under this account (copied, shared or edited). runout resumes only "
                              "its own checkpoints, whose integers it trusts to index memory; run without --resume "
                              "to start over")
    meta_bytes = arrays.pop("meta")
    try:
        if meta_bytes.dtype != np.uint8 or meta_bytes.size > MAX_META:
            raise ValueError("not UTF-8 bytes")
        meta = json.loads(meta_bytes.tobytes().decode("utf-8"))
    except (ValueError, RecursionError) as exc:
        raise CheckpointError(f"{path}: its record is not runout's ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a checkpoint of format {FORMAT!r}")
    for key_name, want in expect.items():
        if meta.get(key_name) != want:
            what = {"scene_sha256": "another scene (or the scene file changed since)",
                    "initial_sha256": "another initial packing", "seed": "another packing seed",
                    "code": "another version of runout's kernels or run loop (resuming would not continue it bit "
                            "for bit)", "engine": "another engine"}.get(key_name, f"another {key_name}")
            raise CheckpointError(f"{path}: written for {what}; run without --resume to start over")
    return arrays, meta


def initial_sha256(particles) -> str:
    """The sha256 of a run's initial grains (positions, radii, velocities, spins), as its checkpoint names them."""
    h = hashlib.sha256()
    for name in ("x", "y", "r", "vx", "vy", "omega"):
        h.update(np.ascontiguousarray(getattr(particles, name), dtype=np.float64).tobytes())
    return h.hexdigest()
