"""Progress on stderr: time simulated, throughput, estimated time left.

On a terminal, a one-line bar redrawn twice a second. Elsewhere (a pipe, a SLURM log, a file) a
plain line every ``RUNOUT_PROGRESS_EVERY`` seconds (default 30), so a long job's log shows it is
alive and how far it got, without carriage returns. ``enabled=False`` (``--no-progress``) is silent.
"""
from __future__ import annotations

import math
import os
import sys
import time

BAR_EVERY = 0.5         # s between redraws of the terminal bar
PLAIN_EVERY = 30.0      # s between plain lines, unless RUNOUT_PROGRESS_EVERY says otherwise


def plain_every() -> float:
    """Seconds between plain progress lines: RUNOUT_PROGRESS_EVERY (> 0), else PLAIN_EVERY."""
    try:
        v = float(os.environ.get("RUNOUT_PROGRESS_EVERY", PLAIN_EVERY))
    except ValueError:
        return PLAIN_EVERY
    return v if math.isfinite(v) and v > 0 else PLAIN_EVERY


class Progress:
    """``total_time``: s of simulated time at most; ``enabled``: None shows a bar on a terminal and
    plain lines elsewhere, True the same, False nothing; ``eta``: whether the end is the total (a
    run) or may come earlier (settling, which stops at rest: no time left is guessed)."""

    def __init__(self, total_time: float, label: str, enabled=None, stream=None, eta: bool = True):
        self.stream = stream or sys.stderr
        self.enabled = enabled is not False
        try:
            self.plain = not self.stream.isatty()
        except (AttributeError, ValueError):   # a closed or odd stream: lines, not a bar
            self.plain = True
        self.total, self.label, self.eta = total_time, label, eta
        self.start = time.perf_counter()
        # a plain line comes first after one interval: a short job stays quiet
        self.last = self.start if self.plain else 0.0
        self.shown = False

    def update(self, t: float, rate: float | None = None, unit: str = "particle-steps/s", force=False,
               note: str = ""):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self.last < (plain_every() if self.plain else BAR_EVERY):
            return
        self.last = now
        frac = min(t / self.total, 1.0) if self.total > 0 else 1.0
        elapsed = now - self.start
        left = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        rate_txt = f" {rate:.3g} {unit}" if rate else ""
        note_txt = f", {note}" if note else ""
        if self.plain:
            ahead = f", about {left:.0f} s left" if self.eta and math.isfinite(left) else ""
            self.stream.write(f"{self.label}: t = {t:.4g} of {self.total:.4g} s ({frac:.0%}){rate_txt}{note_txt}, "
                              f"{elapsed:.0f} s elapsed{ahead}\n")
        else:
            bar = "#" * int(30 * frac)
            ahead = f", about {left:.0f} s left" if self.eta else ""
            self.stream.write(f"\r{self.label}: [{bar:<30}] t = {t:.4g}/{self.total:.4g} s{rate_txt}{note_txt}{ahead} ")
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.enabled and self.shown and not self.plain:
            self.stream.write("\n")
            self.stream.flush()
