"""Peak RSS is the process's own, not its parent's carried across exec."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CHILD = ("import resource; from tools.procstat import peak_rss_mb; "
         "print(peak_rss_mb(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
def test_a_child_of_a_large_parent_reports_its_own_peak_rss() -> None:
    ballast = bytearray(400 * 1024 * 1024)
    ballast[::4096] = b"\x01" * len(ballast[::4096])  # touch every page: resident
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                         env=env, check=True).stdout.split()
    own_mb, ru_maxrss_mb = float(out[0]), float(out[1])
    del ballast
    assert own_mb < 200.0
    # What berth reported before: the parent's 400 MB shows through ru_maxrss.
    assert ru_maxrss_mb > 400.0
