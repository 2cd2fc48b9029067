"""Progress where users look: a bar on a terminal, plain lines in a pipe or a SLURM log, silence when told."""
from __future__ import annotations

import io
import time

from toolkit.progress import Progress, plain_every


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_log_that_is_no_terminal_gets_plain_lines_with_the_time_left(monkeypatch):
    # a SLURM log or a pipe: no carriage returns, one line per interval, how far and how long
    monkeypatch.setenv("RUNOUT_PROGRESS_EVERY", "0.01")
    log = io.StringIO()
    bar = Progress(2.0, "ref", stream=log)
    time.sleep(0.02)
    bar.update(0.5, 1e7)
    time.sleep(0.02)
    bar.update(1.0, 1e7)
    bar.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and "\r" not in log.getvalue()
    assert lines[0].startswith("ref: t = 0.5 of 2 s (25%) 1e+07 particle-steps/s") and "s left" in lines[0]


def test_a_short_job_in_a_log_stays_quiet(monkeypatch):
    # the first plain line comes after one interval, not at once
    monkeypatch.delenv("RUNOUT_PROGRESS_EVERY", raising=False)
    log = io.StringIO()
    bar = Progress(2.0, "ref", stream=log)
    bar.update(1.0)
    assert log.getvalue() == "" and plain_every() == 30.0


def test_a_terminal_gets_one_redrawn_bar_and_no_progress_means_silence():
    tty = Terminal()
    bar = Progress(2.0, "ref", stream=tty)
    bar.update(1.0, force=True)
    bar.close()
    assert tty.getvalue().startswith("\rref: [") and tty.getvalue().endswith("\n")
    quiet = io.StringIO()
    off = Progress(2.0, "ref", enabled=False, stream=quiet)
    off.update(1.0, force=True)
    assert quiet.getvalue() == ""


def test_settling_guesses_no_time_left(monkeypatch):
    # settling stops at rest, usually long before its limit: a time left would mislead
    monkeypatch.setenv("RUNOUT_PROGRESS_EVERY", "0.001")
    log = io.StringIO()
    bar = Progress(10.0, "settling s.toml", stream=log, eta=False)
    time.sleep(0.01)
    bar.update(1.0, note="fastest grain 0.1 m/s")
    assert "left" not in log.getvalue() and "fastest grain 0.1 m/s" in log.getvalue()


def test_a_bad_interval_falls_back_to_the_default(monkeypatch):
    for text in ("x", "-1", "nan", "0"):
        monkeypatch.setenv("RUNOUT_PROGRESS_EVERY", text)
        assert plain_every() == 30.0
