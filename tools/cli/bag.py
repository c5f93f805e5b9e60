"""`berth bag`: look after recordings. `berth bag repair IN OUT` rescues a cut-off bag."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser

EXAMPLE = """\
examples:
  berth bag repair run.bag.active run.bag      # a recorder killed mid-run
  berth bag repair cut.bag fixed.bag --json

repair scans the records of a ROS1 bag whose index is missing or unreadable (the file
ends mid-chunk after a power loss, or `rosbag record` left *.bag.active), keeps every
message up to the last complete one and writes them as a new indexed bag, like
`rosbag reindex`; an MCAP file cut off mid-chunk is closed the same way (its last chunk
kept up to the last complete message when uncompressed). `berth replay` and the other
verbs read such files directly, with one warning; repair writes the copy once.
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of `berth bag`."""
    parser = BerthParser(
        prog="berth bag", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    repair = commands.add_parser("repair", help="write a readable copy of a cut-off bag",
                                 description="Write a readable copy of a cut-off ROS1 bag "
                                 "or MCAP file.",
                                 epilog=EXAMPLE,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    repair.add_argument("source", type=Path, metavar="IN",
                        help="the damaged ROS1 .bag or .mcap file")
    repair.add_argument("target", type=Path, metavar="OUT", help="the bag to write (new)")
    repair.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv: Sequence[str]) -> int:
    """Run `berth bag`."""
    args = build_parser().parse_args(argv)
    from tools.bags.repair import repair_bag
    from tools.errors import BagError

    if not args.source.is_file():
        raise BagError(f"{args.source}: no such file")
    report = repair_bag(args.source, args.target)
    if args.json:
        json.dump({"source": str(args.source), "target": str(args.target),
                   "messages": report.messages, "topics": report.connections,
                   "bytes_recovered": report.bytes_scanned, "file_bytes": report.file_bytes,
                   "last_bag_time_s": report.last_ns * 1e-9,
                   "duration_s": report.duration_s,
                   "partial_chunk": report.partial_chunk}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(report.describe(args.source))
        print(f"wrote {args.target}")
    return 0
