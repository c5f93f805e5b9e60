"""This process's own resource figures, as berth reports them."""

from __future__ import annotations

import resource
from pathlib import Path

__all__ = ["peak_rss_mb", "rss_mb"]


def peak_rss_mb() -> float:
    """Return this process's peak resident set size, MB.

    Linux's `VmHWM` is the high-water mark of this process's own address space.
    `getrusage(RUSAGE_SELF).ru_maxrss` is not: the kernel carries the pre-exec address
    space's peak across `execve`, and Python starts children with vfork, so a process
    started from a 600 MB parent (a long pytest run) reports 600 MB however little it
    used. `ru_maxrss` stands in where /proc is missing.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_mb(pid: int | str = "self") -> float:
    """Return a process's current resident set size (`VmRSS`), MB (NaN without /proc)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return float("nan")
