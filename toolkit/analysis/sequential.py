"""Verdicts judged at several looks: packings run in rounds (3, then 5, 8, 12 ... per group) until the
headline family is settled, without the false-differ and false-equivalent rates growing with the looks.

Looking after every round and stopping at the first "differ" is a multiple test: at a fixed alpha per
look, four looks call a null difference "differ" far more often than alpha (tests/test_sequential.py
measures it). The design here is alpha spending (Lan & DeMets 1983) with the O'Brien-Fleming-type
function

    alpha(t) = 2 - 2 Phi(z_{1 - alpha/2} / sqrt(t)),    t = n / n_max (the information fraction),

and look k tests at the alpha it newly spends, alpha(t_k) - alpha(t_(k-1)). The looks' levels add up to
alpha, so by the union bound the chance of a false call at *any* look is at most alpha whatever the
correlation between the looks: no boundary recursion, and valid for the t of a few packings, where the
normal-theory boundaries are not. It is conservative (the looks are correlated, so the true rate is
below alpha). O'Brien-Fleming rather than Pocock: it spends almost nothing at the first looks, where
three packings give the worst standard deviations, and keeps most of alpha for the last, so a study
that runs to its maximum loses little power against a fixed design of that many packings.

Both errors are spent alike: at look k a metric is called ``differ`` by Holm's step-down over the whole
family at that look's alpha (and the difference beyond the tolerance), ``equivalent`` by the two
one-sided tests at that alpha. A metric's verdict, once reached, stands; the study stops when every
metric of the family has one, or at the last look.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats as st

from .. import stats

LOOKS = (3, 5, 8, 12)      # packings per group at each look: the first is the fewest a t can judge well
# the looks of a larger study: each about 1.5 x the last, so a round costs about half what came before
SCHEDULE = (3, 5, 8, 12, 18, 27, 40, 60, 90, 135, 200, 300, 450, 675, 1000)
MAX_DEFAULT = LOOKS[-1]


def spent(t, alpha: float = stats.ALPHA):
    """The alpha spent by the information fraction ``t`` (0 < t <= 1): O'Brien-Fleming-type,
    ``alpha(1) = alpha`` (-)."""
    t = np.asarray(t, dtype=float)
    z = st.norm.ppf(1.0 - alpha / 2.0)
    return 2.0 - 2.0 * st.norm.cdf(z / np.sqrt(t))


def look_alphas(looks=LOOKS, alpha: float = stats.ALPHA) -> np.ndarray:
    """The level each look tests at: what it newly spends (they add up to ``alpha``)."""
    looks = [int(n) for n in looks]
    if not looks or any(b <= a for a, b in zip(looks, looks[1:])) or looks[0] < 2:
        raise ValueError(f"looks must be increasing packing counts from 2 up: {looks}")
    cum = spent(np.asarray(looks, float) / looks[-1], alpha)
    return np.diff(np.concatenate([[0.0], cum]))


@dataclass(frozen=True)
class Design:
    """A group-sequential study: the looks (packings per group at each) and the total alpha."""
    looks: tuple
    alpha: float = stats.ALPHA
    note: str = ""          # what a report must say of how the design came about (e.g. changed after a look)

    @property
    def max(self) -> int:
        return int(self.looks[-1])

    @property
    def levels(self) -> np.ndarray:
        return look_alphas(self.looks, self.alpha)

    def level(self, n: int) -> float:
        """The level the look at ``n`` packings tests at."""
        return float(self.levels[list(self.looks).index(n)])

    def next_look(self, n: int) -> int | None:
        """The first look after ``n`` packings (None: ``n`` is the last)."""
        return next((k for k in self.looks if k > n), None)

    def as_dict(self) -> dict:
        return {"method": "group-sequential, O'Brien-Fleming-type alpha spending (Lan-DeMets), each look at the "
                          "alpha it newly spends; a verdict once reached stands",
                "looks": [int(n) for n in self.looks], "levels": [float(x) for x in self.levels],
                "alpha": float(self.alpha), "max": self.max, "summary": summary(self.looks, self.alpha),
                "note": self.note}


def design(max_packings: int = MAX_DEFAULT, alpha: float = stats.ALPHA) -> Design:
    """The design of a study of at most ``max_packings`` per group (>= the first look, 3): the looks of
    :data:`SCHEDULE` below it, and the maximum itself as the last (a scheduled look within 25 % of the
    maximum is left out: it would split the last look's alpha for little new information)."""
    first = SCHEDULE[0]
    if int(max_packings) != max_packings or max_packings < first:
        raise ValueError(f"a sequential study needs at least {first} packings per group (its first look): "
                         f"{max_packings} given")
    m = int(max_packings)
    return Design(tuple(n for n in SCHEDULE if n * 1.25 <= m) + (m,), alpha)


def judge(a, b, tol, alpha: float, paired: bool = False) -> np.ndarray:
    """Verdicts of a family of metrics at one look: ``a``, ``b`` of shape (..., metrics, n), ``tol``
    per metric (broadcast); Holm over the metrics axis at ``alpha``, TOST at ``alpha``. Strings."""
    d = stats.difference(a, b, paired=paired)
    p_holm = stats.holm(d["p"])
    p_tost = stats.tost(d["estimate"], d["se"], d["df"], tol, alpha=alpha)["p"]
    return stats.verdict(p_holm, d["estimate"], tol, p_tost, alpha=alpha)


def run_looks(a, b, tol, looks=LOOKS, alpha: float = stats.ALPHA, paired: bool = False) -> dict:
    """A study judged at ``looks`` on its first n packings per group: ``a``, ``b`` of shape
    (..., metrics, n_max) with n_max >= looks[-1]. Returns ``verdict`` (..., metrics): the first one
    reached, ``inconclusive`` where none was by the last look; ``at`` (..., metrics): the packings it
    was reached at (0: never); ``stopped`` (...): the packings per group the study ran, where every
    metric had its verdict or at the last look."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    levels = look_alphas(looks, alpha)
    if min(a.shape[-1], b.shape[-1]) < looks[-1]:
        raise ValueError(f"{looks[-1]} packings per group needed for the last look, "
                         f"{min(a.shape[-1], b.shape[-1])} given")
    verdict = np.full(a.shape[:-1], "inconclusive", dtype=object)
    at = np.zeros(a.shape[:-1], dtype=int)
    stopped = np.full(a.shape[:-2], looks[-1], dtype=int)
    open_ = np.ones(a.shape[:-2], dtype=bool)         # studies still running
    for n, level in zip(looks, levels):
        now = judge(a[..., :n], b[..., :n], tol, level, paired=paired)
        fresh = (at == 0) & (now != "inconclusive") & open_[..., None]
        verdict[fresh], at[fresh] = now[fresh], n
        done = open_ & np.all(at > 0, axis=-1)
        stopped[done] = n
        open_ &= ~done
    return {"verdict": verdict.astype(str), "at": at, "stopped": stopped, "levels": levels}


def summary(looks=LOOKS, alpha: float = stats.ALPHA) -> str:
    """One sentence for a report: the looks and the level each tests at."""
    levels = look_alphas(looks, alpha)
    parts = ", ".join(f"{n} packings at {lv:.2g}" for n, lv in zip(looks, levels))
    return (f"looks at {parts} (O'Brien-Fleming-type alpha spending, total {alpha:g}; a verdict once "
            f"reached stands; at most {looks[-1]} packings per group)")
