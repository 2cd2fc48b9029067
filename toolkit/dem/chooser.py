"""The reference DEM's thread count, chosen from the run's own timings.

Whether 2 threads beat 1 depends on the machine at that moment, not only on the scene: on idle cores a
10^4-grain step runs ~1.6-1.9x faster on two, but with one other busy process on a 2-core machine a
parallel region waits for a descheduled thread and two threads ran at 0.83x one. No rule fixed at
start-up gets both right, so a run that was not told its threads times short windows of its own steps
on each count, keeps the faster for a while, and looks again (other work comes and goes). The result
does not depend on the count, bit for bit (each strip is summed on its own however the strips are
shared out), so switching between windows changes only the speed.
"""
from __future__ import annotations

import math
import time

PROBE_S = 0.04   # wall seconds of stepping per timed window
PROBES = 2       # windows per count in each look, interleaved (many, 1, many, 1): the faster of each
HOLD_S = 4.0     # wall seconds on the choice between looks: about 4 % of the time is spent looking
KEPT_LOOKS = 20  # the last looks result.json shows, each with the step costs it compared


class ThreadChooser:
    """Chooses between ``many`` threads and one from timed windows of stepping (wall seconds).

    The caller asks :meth:`threads` and :meth:`window` (how many steps to run before asking again),
    runs them and reports the steps and the wall seconds they took with :meth:`record`. The first
    report (the JIT cache load and the first list build) is not a timing."""

    def __init__(self, many: int, clock=time.perf_counter, probe_s: float = PROBE_S, hold_s: float = HOLD_S):
        self.many = int(many)
        self.clock = clock
        self.probe_s, self.hold_s = float(probe_s), float(hold_s)
        self.choice = self.many
        self.steps_on = {self.many: 0, 1: 0}   # steps run on each count (what the run reports)
        self.looks = 0                         # completed looks
        self.recent = []                       # the last KEPT_LOOKS looks: (s since the first, {count: s a step}, choice)
        self._t0 = None
        self._warm = False
        self._seconds_per_step = None
        self._look()

    def _look(self):
        self._queue = [self.many, 1] * PROBES
        self._best = {self.many: float("inf"), 1: float("inf")}
        self._acc_steps, self._acc_s = 0, 0.0
        self._hold_end = None

    def threads(self) -> int:
        """The thread count for the next window."""
        return self._queue[0] if self._queue else self.choice

    def window(self, remaining: int) -> int:
        """Steps (1 .. remaining) to run on :meth:`threads` before asking again."""
        if not self._warm:
            return 1
        if self._seconds_per_step is None:  # the first timed window: a few steps to learn a step's cost
            return min(remaining, 16)
        if self._queue:
            left = self.probe_s - self._acc_s
        else:
            left = self._hold_end - self.clock()
        return int(min(max(left / self._seconds_per_step, 1.0), remaining))

    def record(self, steps: int, seconds: float) -> None:
        """Report ``steps`` steps run on :meth:`threads` in ``seconds`` of wall time."""
        if steps <= 0:
            return
        self.steps_on[self.threads()] += steps
        if not self._warm:
            self._warm = True
            self._t0 = self.clock()
            return
        self._seconds_per_step = seconds / steps
        if not self._queue:
            if self.clock() >= self._hold_end:
                self._look()
            return
        self._acc_steps += steps
        self._acc_s += seconds
        if self._acc_s < self.probe_s:
            return
        n = self._queue.pop(0)
        self._best[n] = min(self._best[n], self._acc_s / self._acc_steps)
        self._acc_steps, self._acc_s = 0, 0.0
        if not self._queue:
            self.choice = 1 if self._best[1] < self._best[self.many] else self.many
            self.looks += 1
            self.recent = (self.recent + [(self.clock() - self._t0, dict(self._best), self.choice)])[-KEPT_LOOKS:]
            self._hold_end = self.clock() + self.hold_s

    def summary(self) -> dict:
        """What the run reports: the counts it chose between, the steps it ran on each, and its last looks
        (``at_s``: wall seconds after the first step; ``us_per_step`` of each count, the faster of its windows;
        the count it chose). The step costs of one count differ from look to look as much as the machine's
        other work does: they are what the choice rests on."""
        looks = [{"at_s": round(t, 3), "us_per_step": {str(k): round(v * 1e6, 1) for k, v in best.items() if math.isfinite(v)},
                  "chose": c} for t, best, c in self.recent]
        return {"auto": True, "candidates": [self.many, 1], "steps_on": {str(k): v for k, v in self.steps_on.items()},
                "looks": self.looks, "last_looks": looks}
