"""A one-line progress bar on stderr: time simulated, throughput, estimated time left."""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total_time: float, label: str, enabled=None, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else bool(enabled)
        self.total, self.label = total_time, label
        self.start = time.perf_counter()
        self.last = 0.0
        self.shown = False

    def update(self, t: float, rate: float | None = None, unit: str = "particle-steps/s", force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self.last < 0.5:
            return
        self.last = now
        frac = min(t / self.total, 1.0) if self.total > 0 else 1.0
        elapsed = now - self.start
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        bar = "#" * int(30 * frac)
        rate_txt = f" {rate:.3g} {unit}" if rate else ""
        self.stream.write(f"\r{self.label}: [{bar:<30}] t = {t:.4g}/{self.total:.4g} s{rate_txt}, "
                          f"about {eta:.0f} s left ")
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.enabled and self.shown:
            self.stream.write("\n")
            self.stream.flush()
