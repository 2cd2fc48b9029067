"""The grid of a sweep: ``--vary`` / ``--set`` values (TOML literals), the special keys of the
dissertation's study, the validated scene of each grid point, and the labels of the folders.

Values are TOML literals (``0.3``, ``1e4``, ``true``, ``[0.001, 0.0015]``, ``"a b"``); a bare word is a
string (``damping=viscous,local``). Commas inside brackets or quotes do not split values. Keys are the
scene's dotted keys (each grid point is re-validated through :meth:`Scene.with_changes`, and an invalid
point stops the sweep before any run, naming the key and the value) or one of :data:`SPECIAL_KEYS`.
"""
from __future__ import annotations

import itertools
import json
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .. import fileio, templates
from .. import scene as scene_mod
from ..errors import RunoutError, SceneError


class SweepError(RunoutError):
    """A sweep that cannot start: a bad --vary, an invalid grid point, a missing scene."""


# Cundall's alpha used by damping=local|both when the scene has none. Local damping opposes every
# acceleration, free flight included, so it acts on a flow like extra friction: on standard-spline
# alpha = 0.05 stops the mass at rest about 10 % short of the viscous runout, while alpha >= 0.1 leaves
# it creeping past run.duration = 3 s (measured with this sweep). Set material.local_damping (--set)
# for another alpha.
DEFAULT_LOCAL_DAMPING = 0.05

SPECIAL_KEYS = {
    "template": "whole scene: a shipped template by name (runout new's list), e.g. "
                "template=standard-linear,standard-spline (the surface type)",
    "scene": "whole scene: a scene file by path, e.g. scene=a/scene.toml,b/scene.toml",
    "damping": "material.damping (viscous | local | both | none); for local and both, "
               f"material.local_damping is the scene's, or {DEFAULT_LOCAL_DAMPING} when the scene has 0",
    "stiffness": "material.kn = value and material.kt = value x (kt/kn of the scene): the ratio is kept",
    "dt_fraction": "run.dt_fraction (of the critical time step)",
    "friction": "material.friction and material.wall_friction both = value (curves and walls with their "
                "own friction keep it)",
    "grain_scale": "every packing radius (packing.radius or packing.size_classes) times value: the same "
                   "region and so about the same mass, in about 1/value^2 as many grains (particle count)",
}

# ----------------------------------------------------------------------------------------------
# parsing --vary and --set


def split_values(text: str) -> list[str]:
    """Split on commas outside brackets, braces and quotes."""
    out, cur, depth, quote = [], [], 0, None
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
            cur.append(ch)
        elif ch in "[{":
            depth += 1
            cur.append(ch)
        elif ch in "]}":
            depth -= 1
            cur.append(ch)
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_value(text: str):
    """A TOML literal (number, boolean, array, inline table, quoted string); else the bare word."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_assignment(spec: str, option: str = "--vary", single: bool = False):
    """``KEY=V1,V2,...`` -> (KEY, [values]); with ``single`` the whole right side is one value."""
    key, sep, rhs = spec.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SweepError(f"{option} {spec}: expected KEY=VALUE{'' if single else '1,VALUE2,...'}")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*(\.[A-Za-z_][A-Za-z0-9_-]*)*", key):
        raise SweepError(f"{option} {spec}: '{key}' is not a dotted scene key (e.g. material.friction) "
                         f"or a special key ({', '.join(SPECIAL_KEYS)})")
    texts = [rhs.strip()] if single else split_values(rhs)
    if any(t == "" for t in texts):
        raise SweepError(f"{option} {spec}: an empty value")
    return key, [parse_value(t) for t in texts]


# ----------------------------------------------------------------------------------------------
# scenes of the grid


def load_base(spec, out_dir: Path) -> scene_mod.Scene:
    """A scene file, or a shipped template by name (copied to OUT/scenes/, where its packing cache
    goes too: the package folder may be read-only)."""
    p = Path(str(spec))
    if p.is_file():
        return scene_mod.load(p)
    if str(spec) in templates.names():
        return _template_scene(str(spec), out_dir)
    raise SweepError(f"{spec}: no such scene file or template (templates: {', '.join(templates.names())})")


def _template_scene(name: str, out_dir: Path) -> scene_mod.Scene:
    if name not in templates.names():
        raise SweepError(f"template={name}: no such template (known: {', '.join(templates.names())})")
    text = templates.path(name).read_text()
    dest = Path(out_dir) / "scenes" / f"{name}.toml"
    if not dest.is_file() or dest.read_text() != text:
        fileio.atomic_write_text(dest, text)
    return scene_mod.load(dest)


def _scale_radii(pk: dict, s: float) -> dict:
    ch = {}
    if "radius" in pk:
        ch["packing.radius"] = [float(r) * s for r in pk["radius"]]
    elif "size_classes" in pk:
        ch["packing.size_classes"] = [dict(c, radius=float(c["radius"]) * s) for c in pk["size_classes"]]
    else:
        raise SweepError("grain_scale: the scene has an explicit packing (packing.file); nothing to scale")
    return ch


def special_changes(sc: scene_mod.Scene, key: str, value) -> dict:
    """The dotted-key changes a special key stands for (see :data:`SPECIAL_KEYS`)."""
    m = sc.material
    if key == "damping":
        ch = {"material.damping": value}
        if value in ("local", "both") and m.local_damping <= 0:
            ch["material.local_damping"] = DEFAULT_LOCAL_DAMPING
        return ch
    if key == "stiffness":
        v = _number(key, value)
        return {"material.kn": v, "material.kt": v * m.kt / m.kn}
    if key == "dt_fraction":
        return {"run.dt_fraction": _number(key, value)}
    if key == "friction":
        v = _number(key, value)
        return {"material.friction": v, "material.wall_friction": v}
    if key == "grain_scale":
        v = _number(key, value)
        if not v > 0:
            raise SweepError(f"--vary grain_scale={value}: must be > 0")
        return _scale_radii(sc.raw.get("packing", {}), v)
    return {key: value}


def _number(key, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SweepError(f"--vary {key}={value!r}: must be a number")
    return float(value)


def point_scene(base: scene_mod.Scene, point, out_dir: Path, fixed: dict | None = None) -> scene_mod.Scene:
    """The validated scene of one grid point: ``point`` is [(key, value), ...]; the whole-scene keys
    (template, scene) replace the base first, then ``fixed`` (--set) and the others apply in order."""
    sc = base
    for key, value in point:
        if key == "template":
            sc = _template_scene(str(value), out_dir)
        elif key == "scene":
            p = Path(str(value))
            if not p.is_file():
                raise SweepError(f"--vary scene={value}: no such scene file")
            sc = scene_mod.load(p)
    try:
        if fixed:
            sc = sc.with_changes(fixed)
        for key, value in point:
            if key in ("template", "scene"):
                continue
            ch = special_changes(sc, key, value)
            sc = sc.with_changes(ch)
    except SceneError as exc:
        what = ", ".join(f"{k}={format_value(v)}" for k, v in point) or "the base scene"
        raise SweepError(f"grid point {what}: {exc}") from None
    return sc


# ----------------------------------------------------------------------------------------------
# labels


def format_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(format_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}={format_value(x)}" for k, x in v.items()) + "}"
    s = str(v)
    p = Path(s)
    if s.endswith(".toml"):
        return p.parent.name if p.stem == "scene" and p.parent.name else p.stem
    return s


def folder_name(point) -> str:
    """``key=value,key=value`` with characters outside [A-Za-z0-9._=,+-] as '_'."""
    if not point:
        return "base"
    return fileio.folder_name(",".join(f"{k}={format_value(v)}" for k, v in point))


# groups of grid points


@dataclass
class Group:
    """One table: varied keys and their grid points (a plain sweep has one, a study one per parameter)."""
    name: str
    keys: list
    points: list              # [[(key, value), ...]]
    labels: list = field(default_factory=list)
    reference: str = ""       # label of the point the others are judged against (set by the plan)


def grid(axes) -> list:
    """Cartesian product of [(key, [values])] -> [[(key, value), ...]]."""
    if not axes:
        return [[]]
    keys = [k for k, _ in axes]
    return [list(zip(keys, combo)) for combo in itertools.product(*[v for _, v in axes])]


def _check_axes(axes):
    seen = set()
    for k, vals in axes:
        if k in seen:
            raise SweepError(f"--vary {k}: given twice (put every value in one --vary)")
        seen.add(k)
        if len({json.dumps(v, sort_keys=True, default=str) for v in vals}) != len(vals):
            raise SweepError(f"--vary {k}: a value is repeated")
    whole = [k for k in seen if k in ("template", "scene")]
    if len(whole) > 1:
        raise SweepError("--vary template and --vary scene: vary one of them (both replace the whole scene)")


def check_tolerances(tolerances) -> dict:
    """{metric: (kind, value)} of judged metrics, or a SweepError naming the metric."""
    from ..analysis import verdicts

    out = {}
    for k, spec in dict(tolerances or {}).items():
        try:
            role = verdicts.metric_info(k).role
        except KeyError:
            raise SweepError(f"--tolerance {k}: no such metric") from None
        if role == "descriptive":
            raise SweepError(f"--tolerance {k}: a descriptive metric is never judged")
        kind, v = spec
        out[k] = (str(kind), float(v))
    return out
