"""`berth bench`: run berth's benchmarks, write bench/results.json, render BENCHMARKS.md."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from tools.cli.args import BerthParser
from tools.errors import ToolError

EXAMPLE = """examples:
  berth bench all --json                 # every benchmark -> bench/results.json (~70 min)
  berth bench all --quick --json         # smoke test, seconds to a minute
  berth bench all --only flips,slam --json --out /tmp/r.json
  berth bench render                     # bench/results.json -> BENCHMARKS.md
  berth bench flips --json               # one benchmark, its JSON on stdout
  berth bench tags --quick               # one benchmark, its markdown section
"""


def _names() -> list[str]:
    from tools.bench.registry import BENCHES

    return list(BENCHES)


def build_parser() -> argparse.ArgumentParser:
    """Return the `berth bench` argument parser."""
    parser = BerthParser(
        prog="berth bench", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", choices=["all", "render", *_names()], metavar="NAME",
                        help=f"all, render, or one of: {', '.join(_names())}")
    parser.add_argument("--quick", action="store_true",
                        help="smoke-test sizes (figures are not the benchmark's)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object on stdout (all: the results document)")
    parser.add_argument("--only", help="all: comma-separated subset, in registry order")
    parser.add_argument("--out", type=Path,
                        help="all: results file (default bench/results.json); "
                             "render: markdown file (default BENCHMARKS.md, - for stdout)")
    parser.add_argument("--results", type=Path,
                        help="render: results JSON (default bench/results.json)")
    parser.add_argument("--in-process", action="store_true",
                        help="all: run every benchmark in this process (default: a fresh "
                             "process each, so memory and crashes stay apart)")
    parser.add_argument("--render", action="store_true",
                        help="all: also render BENCHMARKS.md from the new results")
    return parser


def _log(enabled: bool) -> Callable[[str], None] | None:
    def log(line: str) -> None:
        sys.stderr.write(line + "\n")
        sys.stderr.flush()

    return log if enabled else None


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth bench`; return the exit code."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) and usage errors (2) as return codes
        return int(exc.code or 0)
    from tools.bench import registry

    if args.name == "render":
        from tools.bench import render

        render_argv = []
        if args.results:
            render_argv += ["--results", str(args.results)]
        if args.out:
            render_argv += ["--out", str(args.out)]
        return render.main(render_argv)
    if args.name == "all":
        names = list(registry.BENCHES)
        if args.only:
            wanted = [n.strip() for n in args.only.split(",") if n.strip()]
            unknown = [n for n in wanted if n not in registry.BENCHES]
            if unknown:
                raise ToolError(f"unknown benchmark(s) {', '.join(unknown)}; one of "
                                f"{', '.join(registry.BENCHES)}")
            names = [n for n in names if n in wanted]
        out = args.out or registry.ROOT / "bench" / "results.json"
        # Progress lines go to stderr unless --json keeps the terminal for the result.
        doc = registry.run_benches(names, quick=args.quick,
                                   log=_log(not args.json and sys.stderr.isatty()),
                                   isolate=not args.in_process)
        registry.write_results(out, doc)
        if args.render:
            from tools.bench import render

            render.main(["--results", str(out)])
        failed = [n for n, e in doc["benches"].items() if e.get("error")]
        if args.json:
            print(json.dumps(doc, allow_nan=False))
        else:
            for name, entry in doc["benches"].items():
                print(f"{name:<8} {entry['wall_s']:>7.1f} s  "
                      f"{'FAILED: ' + entry['error'] if entry['error'] else 'ok'}")
            print(f"wrote {out} ({doc['wall_s']:.0f} s)")
        if failed:
            raise ToolError(f"benchmark(s) failed: {', '.join(failed)} (see {out})")
        return 0
    module = registry.load(args.name)
    result = module.run(quick=args.quick)
    if args.json:
        print(json.dumps(registry.finite(result), allow_nan=False))
    else:
        print(module.render(result))
    return 0
