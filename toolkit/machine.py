"""What this machine offers a run: memory and free disk (bytes), read by the resource budget and by
packing generation, which both refuse work that could not fit before starting it; and how busy its
cores are now, read when the reference DEM's thread pool starts."""
from __future__ import annotations

import os
import shutil
from pathlib import Path


def memory() -> int:
    """Bytes of memory this process may use: physical memory, or the cgroup's limit if smaller."""
    limits = []
    try:
        limits.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        pass
    for f in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(f).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2**60:
            limits.append(int(text))
    return min(limits) if limits else 2**62


def free_disk(folder) -> int | None:
    """Free bytes on the file system of ``folder`` (or of its nearest existing parent); None if unknown."""
    p = Path(folder).absolute()
    try:
        while not p.exists() and p != p.parent:
            p = p.parent
        return shutil.disk_usage(p).free
    except OSError:
        return None


def _cpu_times():
    """(busy, all) jiffies of the whole machine from /proc/stat (steal counts as busy), or None."""
    try:
        v = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    if len(v) < 4:
        return None
    idle = v[3] + (v[4] if len(v) > 4 else 0)  # idle + iowait
    total = sum(v[:8])  # guest time is already counted in user
    return total - idle, total


def busy_cores(seconds: float) -> float | None:
    """Cores busy on the whole machine (0 .. cpu_count), watched for ``seconds``; None where
    /proc/stat cannot be read (not Linux)."""
    import time

    a = _cpu_times()
    if a is None:
        return None
    time.sleep(seconds)
    b = _cpu_times()
    if b is None or b[1] <= a[1]:
        return None
    return (b[0] - a[0]) / (b[1] - a[1]) * (os.cpu_count() or 1)
