"""Runout metrics from any engine's particles (SI units). Flow runs towards +x."""
from __future__ import annotations

import numpy as np


def front(x, r) -> dict:
    """Front positions (m): ``front_x`` = max(x + r); ``front_x_p99`` = 99th percentile of x + r, so
    one bouncing grain does not decide; ``front_x_deposit`` = the end of the continuous deposit,
    scanning from the back, at the first gap wider than two largest diameters."""
    x, r = np.asarray(x, float), np.asarray(r, float)
    if len(x) == 0:
        return {"front_x": None, "front_x_p99": None, "front_x_deposit": None}
    right = x + r
    return {"front_x": float(right.max()), "front_x_p99": float(np.percentile(right, 99)),
            "front_x_deposit": deposit_end(x, r)}


def deposit_end(x, r, gap_diameters: float = 2.0) -> float:
    """Right end (m) of the continuous deposit: particles sorted by left edge, the scan stops at the
    first gap wider than ``gap_diameters`` largest diameters."""
    x, r = np.asarray(x, float), np.asarray(r, float)
    order = np.argsort(x - r, kind="stable")
    left, right = (x - r)[order], (x + r)[order]
    gap = gap_diameters * 2.0 * float(r.max())
    reach = np.maximum.accumulate(right)
    breaks = np.flatnonzero(left[1:] > reach[:-1] + gap)
    return float(reach[breaks[0]] if len(breaks) else reach[-1])
