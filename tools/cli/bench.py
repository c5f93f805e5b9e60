"""`berth bench`: run one of berth's benchmarks and print its result (JSON with --json)."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

EXAMPLE = """example:
  berth bench tags --json            # detection, calibration and speed of tags/
  berth bench tags --json --quick
"""

# name -> (module with main(argv) -> int, one-line summary). Add a benchmark with one line.
BENCHES: dict[str, tuple[str, str]] = {
    "docking": ("tools.bench.docking", "closed-loop docking Monte Carlo: fg/ekf/pnp/truth"),
    "slam": ("tools.bench.slam", "estimators on synthetic runs: accuracy, ablations, timing"),
    "tags": ("tools.bench.tags", "detection recall/corners/photos, calibration, ms/frame"),
}


def _usage() -> str:
    lines = [f"  {name:<6} {summary}" for name, (_, summary) in sorted(BENCHES.items())]
    return ("usage: berth bench NAME [options]   (berth bench NAME --help)\n\n"
            "benchmarks:\n" + "\n".join(lines) + "\n\n" + EXAMPLE)


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth bench NAME ...`."""
    args = list(argv or [])
    if not args or args[0] in ("-h", "--help"):
        sys.stdout.write(_usage())
        return 0 if args else 2
    if args[0] not in BENCHES:
        sys.stderr.write(f"berth bench: unknown benchmark {args[0]!r}; one of "
                         f"{', '.join(sorted(BENCHES))}\n")
        return 2
    module = importlib.import_module(BENCHES[args[0]][0])
    return int(module.main(args[1:]))
