"""Which simulated seeds are for development and which for reported figures.

Seeds below `FIRST_BENCHMARK_SEED` are development seeds: tests and tuning use them freely.
Seeds from it up are benchmark seeds: only `tools/bench` uses them, for the figures in
BENCHMARKS.md, and nothing is tuned on them (a tuned-on seed is never described as fresh).
"""

from __future__ import annotations

from tools.errors import ToolError

__all__ = ["BENCHMARK_SEEDS", "FIRST_BENCHMARK_SEED", "benchmark_seeds"]

FIRST_BENCHMARK_SEED = 1000

BENCHMARK_SEEDS = tuple(range(FIRST_BENCHMARK_SEED, FIRST_BENCHMARK_SEED + 10))
"""The ten seeds every simulated benchmark runs on (quick runs use the first)."""


def benchmark_seeds(count: int, offset: int = 0) -> tuple[int, ...]:
    """Return `count` benchmark seeds starting `offset` past the first.

    Raises:
        ToolError: for a negative count or offset.
    """
    if count < 0 or offset < 0:
        raise ToolError(f"seed count and offset must be >= 0, got {count}, {offset}")
    return tuple(range(FIRST_BENCHMARK_SEED + offset, FIRST_BENCHMARK_SEED + offset + count))
