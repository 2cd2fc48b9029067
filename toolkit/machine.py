"""What this machine offers a run: memory and free disk (bytes), read by the resource budget and by
packing generation, which both refuse work that could not fit before starting it; and how busy its
cores are now, read when the reference DEM's thread pool starts."""
from __future__ import annotations

import os
import shutil
from pathlib import Path


def memory() -> int:
    """Bytes of memory this process may use: physical memory, or the smallest limit of the cgroups
    this process is in (a SLURM job's, a container's) if smaller."""
    limits = []
    try:
        limits.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        pass
    limits += cgroup_limits()
    return min(limits) if limits else 2**62


def cgroup_limits(proc: str = "/proc/self/cgroup", root: str = "/sys/fs/cgroup") -> list[int]:
    """The memory limits (bytes) on this process: those of its own cgroup (``proc`` names it) and of
    every cgroup above it, cgroup v2 (``memory.max``) and v1 (``memory.limit_in_bytes``) -- a job's
    limit sits in its own cgroup, not in the root one."""
    try:
        lines = Path(proc).read_text().splitlines()
    except OSError:
        lines = []
    files = []
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, path = parts
        rel = Path(path.lstrip("/"))
        if controllers == "":                          # v2: one unified tree
            base, name = Path(root), "memory.max"
        elif "memory" in controllers.split(","):       # v1: the memory controller's own tree
            base, name = Path(root) / "memory", "memory.limit_in_bytes"
        else:
            continue
        for up in [rel, *rel.parents]:
            files.append(base / up / name)
    files += [Path(root) / "memory.max", Path(root) / "memory" / "memory.limit_in_bytes"]
    out = []
    for f in dict.fromkeys(files):
        try:
            text = f.read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2**60:       # "max" and v1's huge "unlimited" are no limit
            out.append(int(text))
    return out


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
