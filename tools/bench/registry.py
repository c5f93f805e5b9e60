"""Every benchmark berth reports, by name, and the run that collects them into one JSON.

A benchmark is a module exposing `run(quick: bool = False) -> dict` (JSON-able; it records
its own inputs, seeds and `os.getloadavg()`) and `render(result: dict) -> str` (a markdown
section that states the command). Register one with a line in `BENCHES`;
`berth bench all` runs them in this order and `tools.bench.render` turns the JSON into
BENCHMARKS.md.
"""

from __future__ import annotations

import datetime
import importlib
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol, cast

from tags.yamlio import atomic_write_text
from tools.errors import ToolError

__all__ = ["BENCHES", "ROOT", "BenchModule", "finite", "load", "machine", "run_benches",
           "standalone_main", "tree_edited", "tree_version", "write_results"]

ROOT = Path(__file__).resolve().parents[2]

# name -> (module, wall-time budget on a quiet 2-core machine, s). One line per benchmark.
# Budgets are estimates from CPU time measured under load (see cpu_s in results.json).
BENCHES: dict[str, tuple[str, float]] = {
    "table4": ("tools.bench.table4", 40.0),
    "table5": ("tools.bench.table5", 40.0),
    "sysid": ("tools.bench.sysid", 60.0),
    "tags": ("tools.bench.tags", 90.0),
    "photos": ("tools.bench.photos", 120.0),
    "sim": ("tools.bench.sim", 45.0),
    "slam": ("tools.bench.slam", 200.0),
    "flips": ("tools.bench.flips", 300.0),
    "rig": ("tools.bench.rig", 60.0),
    "jetson": ("tools.bench.jetson_budget", 60.0),
    "replay_speed": ("tools.bench.replay_speed", 900.0),
    "live": ("tools.bench.live", 120.0),
    "live_soak": ("tools.bench.live_soak", 660.0),
    "fg_robust": ("tools.bench.fg_robust", 120.0),
    "docking": ("tools.bench.docking", 900.0),
    "docking_render": ("tools.bench.docking_render", 900.0),
    "sweep": ("tools.bench.sweep", 2100.0),
    "groundtruth": ("tools.bench.groundtruth", 600.0),
}


class BenchModule(Protocol):
    """What a registered benchmark module provides."""

    def run(self, quick: bool = False) -> dict[str, Any]: ...

    def render(self, result: dict[str, Any]) -> str: ...


def standalone_main(prog: str, doc: str, run: Callable[..., dict[str, Any]],
                    render: Callable[[dict[str, Any]], str],
                    argv: Sequence[str] | None = None) -> int:
    """Run one benchmark module from `python -m prog`: markdown, or `--json` for one object."""
    import argparse

    parser = argparse.ArgumentParser(prog=f"python -m {prog}", description=doc.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="the short version")
    args = parser.parse_args(argv)
    result = run(quick=args.quick)
    print(json.dumps(result) if args.json else render(result))
    return 0


def load(name: str) -> BenchModule:
    """Import a registered benchmark.

    Raises:
        ToolError: the name is not registered, or the module lacks run/render.
    """
    if name not in BENCHES:
        raise ToolError(f"unknown benchmark {name!r}; one of {', '.join(BENCHES)}")
    module = importlib.import_module(BENCHES[name][0])
    if not (callable(getattr(module, "run", None)) and callable(getattr(module, "render", None))):
        raise ToolError(f"{BENCHES[name][0]} has no run(quick) and render(result)")
    return cast(BenchModule, module)


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """Return the machine a run was measured on: cpu model, cores, python, platform."""
    return {"cpu_model": _cpu_model(), "cores": os.cpu_count(),
            "platform": platform.platform(), "python": platform.python_version()}


def _commit() -> dict[str, Any]:
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True,
                              text=True, check=False).stdout.strip()

    return {"sha": git("rev-parse", "HEAD") or "unknown",
            "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}


def _cpu_s() -> float:
    """CPU seconds used so far by this process and its finished children (user + system)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _loadavg() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def finite(value: Any) -> Any:
    """Replace NaN/inf by None, recursively, so the JSON is strict."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


def _run_isolated(name: str, quick: bool) -> dict[str, Any]:
    """Run one benchmark in a fresh interpreter (`berth bench NAME --json`); return its dict.

    A fresh process per part keeps one part's memory (peak RSS figures) and native crashes
    out of the others.

    Raises:
        ToolError: the child failed or printed no JSON.
    """
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    command = [sys.executable, "-m", "tools.cli.main", "bench", name, "--json"]
    proc = subprocess.run(command + (["--quick"] if quick else []), cwd=ROOT, env=env,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise ToolError(f"`berth bench {name}` exited {proc.returncode}: {tail}")
    try:
        result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError) as exc:
        raise ToolError(f"`berth bench {name}` printed no JSON") from exc
    return result


def run_benches(names: Sequence[str], quick: bool = False,
                log: Callable[[str], None] | None = None,
                isolate: bool = True) -> dict[str, Any]:
    """Run benchmarks in order and return the results document (bench/results.json).

    A benchmark that raises is recorded with its error; the others still run.

    Args:
        names: registered names, in run order.
        quick: each benchmark's smoke-test size.
        log: called with one line per benchmark started and finished (None: silent).
        isolate: run each benchmark in a fresh process (False: in this one).
    """
    for name in names:
        load(name)  # fail before hours of work on a typo
    started = time.perf_counter()
    doc: dict[str, Any] = {
        "commit": _commit(), "date": datetime.datetime.now(datetime.timezone.utc).isoformat(
            timespec="seconds"),
        "machine": machine(), "quick": quick, "isolated": isolate,
        "loadavg_before": _loadavg(), "benches": {}}
    for name in names:
        if log:
            log(f"bench {name}: running (budget {BENCHES[name][1]:.0f} s)")
        entry: dict[str, Any] = {"module": BENCHES[name][0], "budget_s": BENCHES[name][1],
                                 "loadavg_before": _loadavg()}
        clock = time.perf_counter()
        cpu = _cpu_s()
        try:
            entry["result"] = (_run_isolated(name, quick) if isolate
                               else load(name).run(quick=quick))
            entry["error"] = None
        except Exception as exc:  # recorded; one failing bench must not lose the others
            entry["result"] = None
            entry["error"] = f"{type(exc).__name__}: {exc}"
        entry["wall_s"] = round(time.perf_counter() - clock, 1)
        # CPU time, workers included: on a loaded machine a better guide than wall time to
        # what the part costs on a quiet one.
        entry["cpu_s"] = round(_cpu_s() - cpu, 1)
        entry["loadavg_after"] = _loadavg()
        doc["benches"][name] = finite(entry)
        if log:
            status = "failed: " + entry["error"] if entry["error"] else "done"
            log(f"bench {name}: {status} in {entry['wall_s']:.0f} s")
    doc["wall_s"] = round(time.perf_counter() - started, 1)
    doc["loadavg_after"] = _loadavg()
    return doc


def write_results(path: Path, doc: dict[str, Any]) -> None:
    """Write the results document atomically (temp file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(str(path), json.dumps(finite(doc), indent=1, allow_nan=False) + "\n")


def tree_version(*paths: str) -> str:
    """Return the committed content ids of `paths` (git tree/blob ids at HEAD), "nogit" off git.

    A cache keyed on it survives commits that touch other files; uncommitted edits to the
    paths are not seen.
    """
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse",
                              *(f"HEAD:{p}" for p in paths)],
                             capture_output=True, text=True, check=True,
                             timeout=30).stdout.split()
    except (OSError, subprocess.SubprocessError):
        out = []
    return "-".join(h[:7] for h in out) or "nogit"


def tree_edited(*paths: str) -> bool:
    """Return True if `paths` have uncommitted changes (or git cannot tell): a cache keyed on
    `tree_version` would not describe them."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", *paths],
                             capture_output=True, text=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return True
    return bool(out.strip())
