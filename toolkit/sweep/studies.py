"""The catalogue of ready studies: a base scene and parameters varied one at a time around it."""
from __future__ import annotations

from .grid import Group, SweepError

# the dissertation's study (Table 5.1): each parameter varied around the standard scene
STUDIES = {
    "dissertation": {
        "what": "the dissertation's parameter study (its Table 5.1): damping type, stiffness, critical "
                "time-step fraction, friction, surface type and particle count, each varied one at a "
                "time around the standard scene (standard-spline)",
        "base": "standard-spline",
        # (key, full values, --quick values); the standard scene's own value is in every list
        "parameters": (
            ("damping", ["viscous", "local", "both"], ["viscous", "local"]),
            ("stiffness", [5.0e3, 1.0e4, 2.0e4], [5.0e3, 1.0e4]),
            ("dt_fraction", [0.1, 0.2, 0.3], [0.2, 0.3]),
            ("friction", [0.3, 0.5, 0.7], [0.3, 0.5]),
            ("template", ["standard-linear", "standard-spline"], ["standard-linear", "standard-spline"]),
            ("grain_scale", [0.8, 1.0, 1.25], [1.0, 1.25]),
        ),
        "seeds": (3, 2),      # full, --quick
    },
}


def study_groups(name: str, quick: bool = False):
    """(base template, [Group], seeds) of a named study."""
    if name not in STUDIES:
        raise SweepError(f"--study {name}: unknown (known: {', '.join(STUDIES)})")
    st = STUDIES[name]
    groups = [Group(name=key, keys=[key], points=[[(key, v)] for v in (quick_vals if quick else full)])
              for key, full, quick_vals in st["parameters"]]
    return st["base"], groups, st["seeds"][1 if quick else 0]
