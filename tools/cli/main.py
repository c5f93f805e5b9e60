"""Entry point of the `berth` command: dispatch to a verb, print known errors as one line.

Verbs are registered here by module path and imported only when run, so `berth --help`
stays instant. Each verb module defines `build_parser() -> argparse.ArgumentParser` and
`main(argv) -> int`.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence

# What a shell reports for a process killed by SIGPIPE (128 + 13).
_SIGPIPE_EXIT = 141

# name -> (module, one-line summary). Keep alphabetical.
VERBS: dict[str, tuple[str, str]] = {
    "bag": ("tools.cli.bag", "look after recordings: `berth bag repair IN OUT` (cut-off bags)"),
    "bench": ("tools.cli.bench", "benchmarks: `berth bench all --json`, `berth bench render`"),
    "calibrate": ("tools.cli.calibrate", "fit camera intrinsics from checkerboard images"),
    "detect": ("tools.cli.detect", "find AprilTags in images or a bag; poses, JSON, drawings"),
    "demo": ("tools.cli.demo", "replay the embedded docking run with fg, ekf, pnp; report"),
    "dock-mc": ("tools.cli.dock_mc", "Monte Carlo of closed-loop docking: success, errors, HTML"),
    "dock-sim": ("tools.cli.dock_sim", "simulate docking: plan, follow, write TUM + metrics"),
    "evaluate": ("tools.cli.evaluate", "score a trajectory against truth: APE, RPE, evo's stats"),
    "extrinsics": ("tools.cli.extrinsics", "calibrate T_base_cam and the time offset from truth"),
    "groundtruth": ("tools.cli.groundtruth",
                    "truth from a drone's overhead video: pool references + boat markers"),
    "import": ("tools.cli.importer", "turn a TagSLAM example into world/camera/boat/truth files"),
    "live": ("tools.cli.live", "run the estimator and docking on the boat over MAVLink"),
    "map": ("tools.cli.map", "survey tag poses from a recording, anchored by known tags"),
    "plan": ("tools.cli.plan", "plan a docking path (APF or wavefront) from a start"),
    "replay": ("tools.cli.replay", "replay bags through detection and an estimator; score"),
    "report": ("tools.cli.report", "HTML report comparing replay runs with ground truth"),
    "sim": ("tools.cli.sim", "simulate a pool run: camera, IMU, GPS, drone truth as a ROS bag"),
    "sweep": ("tools.cli.sweep", "run a job of docking runs or bag replays locally or on Ray"),
    "tune": ("tools.cli.tune", "search docking-controller gains over Monte Carlo starts"),
    "sysid": ("tools.cli.sysid", "fit drag D1..D5 and motor gains to poses + commands"),
    "vehicle-sim": ("tools.cli.vehicle_sim",
                    "an ArduRover-like boat over MAVLink (UDP/TCP) with a fast camera"),
}

USAGE = """usage: berth VERB [options]   (berth VERB --help for each)

berth: localization and docking for small underactuated boats.

verbs:
{verbs}

example:
  berth demo                                     # the embedded run, with a report
  berth replay run.bag --estimator fg --out out/replay
"""


def _usage() -> str:
    width = max((len(name) for name in VERBS), default=4)
    lines = [f"  {name:<{width}}  {summary}" for name, (_, summary) in sorted(VERBS.items())]
    return USAGE.format(verbs="\n".join(lines))


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth` with `argv` (default: sys.argv[1:]) and return the exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        sys.stdout.write(_usage())
        return 0 if args else 2
    if args[0] == "--version":
        from importlib.metadata import version

        print(f"berth {version('berth')}")
        return 0
    name = args[0]
    if name not in VERBS:
        sys.stderr.write(f"berth: error: unknown verb {name!r}; run `berth --help`\n")
        return 2
    from tags.errors import BerthError

    module = importlib.import_module(VERBS[name][0])
    try:
        return int(module.main(args[1:]))
    except BerthError as exc:
        sys.stderr.write(f"berth: error: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("berth: interrupted\n")
        return 130
    except BrokenPipeError:
        # The reader went away (`berth evaluate --json | head -1`): stop quietly, as a
        # Unix tool killed by SIGPIPE does, and keep Python's exit-time flush of stdout
        # from raising again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return _SIGPIPE_EXIT


if __name__ == "__main__":
    raise SystemExit(main())
