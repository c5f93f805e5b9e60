"""`berth sysid`: fit the boat's drag D1..D5 and motor gains to a log of poses and commands.

An output-error fit of the 3-DOF model by multiple shooting (control/sysid.py) with
1-sigma uncertainties. LOG is a plain CSV (columns in tools/sysid/log.py: t_s, x_m, y_m,
psi_rad, throttle_left, throttle_right or thrust_left_n, thrust_right_n, optional
contact) or a `berth dock-sim --estimator ... --out DIR` directory. With --excite, LOG is
first written: a simulated excitation run (random throttle steps, noisy poses) of the
boat in boat.yaml, whose values the fit should then recover.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tags.errors import BerthError
from tools.cli.args import BerthParser, count, number

EXAMPLE = """example:
  berth sysid out/sysid.csv --excite --seed 3 --duration 60      # simulate, then fit
  berth sysid out/cl --pose estimate --pose-rate 5 --json        # a dock-sim run
  berth sysid mylog.csv --boat boat.yaml --segment 5
"""


class SysidArgumentError(BerthError):
    """A command-line value is out of range."""


def build_parser() -> argparse.ArgumentParser:
    """Return the sysid argument parser."""
    parser = BerthParser(
        prog="berth sysid", description=__doc__.splitlines()[0], epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", type=Path, metavar="LOG", help="CSV or dock-sim run directory")
    parser.add_argument("--boat", type=Path, default=None,
                        help="boat.yaml: fixed mass/inertia/motor shape, starting values")
    parser.add_argument("--pose", default="truth", choices=("truth", "estimate"),
                        help="dock-sim runs: fit the true or the estimated poses")
    parser.add_argument("--input", default="auto", choices=("auto", "throttle", "thrust"),
                        help="command columns (auto: throttles when present)")
    parser.add_argument("--pose-rate",
                        type=number("--pose-rate", maximum=10_000.0), default=None, metavar="HZ",
                        help="keep poses at about this rate (default: all)")
    parser.add_argument("--battery-elapsed",
                        type=number("--battery-elapsed", strict=False, maximum=1e6),
                        default=0.0, metavar="S",
                        help="battery running time at t_s = 0, s (the sag clock)")
    parser.add_argument("--segment",
                        type=number("--segment", maximum=1e6), default=5.0, metavar="S",
                        help="multiple-shooting segment length, s")
    parser.add_argument("--pose-sigma",
                        type=number("--pose-sigma", maximum=1e3), default=0.01, metavar="M")
    parser.add_argument("--heading-sigma",
                        type=number("--heading-sigma", maximum=10.0), default=0.01, metavar="RAD")
    parser.add_argument("--no-current", action="store_true", help="do not fit a water current")
    parser.add_argument("--loss", default="linear", choices=("linear", "soft_l1", "huber"),
                        help="robust loss for logs with outliers (estimate flips)")
    parser.add_argument("--excite", action="store_true",
                        help="first simulate an excitation run of --boat into LOG")
    parser.add_argument("--seed",
                        type=count("--seed", minimum=0, maximum=2**31 - 1),
                        default=0, help="--excite: seed")
    parser.add_argument("--duration",
                        type=number("--duration", maximum=86400.0), default=60.0, metavar="S",
                        help="--excite: length, s")
    parser.add_argument("--excite-rate",
                        type=number("--excite-rate", maximum=10_000.0), default=5.0, metavar="HZ",
                        help="--excite: pose rate, Hz")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def _positive(value: float, what: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise SysidArgumentError(f"{what} must be a positive number, got {value}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth sysid`."""
    args = build_parser().parse_args(argv)
    for value, what in ((args.segment, "--segment"), (args.pose_sigma, "--pose-sigma"),
                        (args.heading_sigma, "--heading-sigma"), (args.duration, "--duration"),
                        (args.excite_rate, "--excite-rate")):
        _positive(value, what)
    if args.pose_rate is not None:
        _positive(args.pose_rate, "--pose-rate")
    from control.boat import load_boat
    from control.sysid import InputKind, SysidConfig, fit, parameters_of
    from planning.world import default_dataset_dir
    from tools.sysid.log import read_log, write_log

    boat = load_boat(args.boat or default_dataset_dir() / "boat.yaml")
    truth: dict[str, float] | None = None
    if args.excite:
        if args.log.is_dir():
            raise SysidArgumentError(f"--excite writes a CSV to LOG, and {args.log} is a "
                                     "directory")
        from tools.sysid.excitation import ExcitationConfig, simulate_excitation

        simulated, drift = simulate_excitation(boat, ExcitationConfig(
            duration_s=args.duration, pose_rate_hz=args.excite_rate, seed=args.seed))
        write_log(args.log, simulated)
        truth = {**parameters_of(boat), **drift}
    kind = None if args.input == "auto" else InputKind(args.input)
    log = read_log(args.log, pose=args.pose, kind=kind, pose_rate_hz=args.pose_rate,
                   battery_t0_s=args.battery_elapsed)
    config = SysidConfig(segment_s=args.segment, pose_sigma_m=args.pose_sigma,
                         heading_sigma_rad=args.heading_sigma, fit_current=not args.no_current,
                         loss=args.loss)
    # Start from boat.yaml, except in a self-test, where starting at the answer proves
    # nothing: there, start from a generic guess (drag and gains halved or doubled).
    initial = None
    if args.excite:
        initial = {name: value * (0.5 if i % 2 else 2.0)
                   for i, (name, value) in enumerate(parameters_of(boat).items())}
    result = fit(log, boat, config, initial=initial)
    prior = parameters_of(boat)
    report: dict[str, Any] = {
        "log": str(args.log), "pose": args.pose, "input": log.kind.value,
        "poses": result.poses, "segments": result.segments,
        "duration_s": float(log.pose_t_s[-1] - log.pose_t_s[0]),
        "residual_rms_m": result.residual_rms_m, "residual_rms_rad": result.residual_rms_rad,
        "residual_lag1_correlation": result.residual_lag1_correlation,
        "nfev": result.nfev, "converged": result.success, "message": result.message,
        "parameters": {name: {"value": value, "std": std, "initial": start,
                              "boat_yaml": prior[name]}
                       for name, value, std, start in zip(result.names, result.values,
                                                          result.std, result.initial,
                                                          strict=True)}}
    if truth is not None:
        report["seed"] = args.seed
        for name, entry in report["parameters"].items():
            entry["true"] = truth[name]
            entry["error_pct"] = (100.0 * (entry["value"] - truth[name]) / truth[name]
                                  if truth[name] else None)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{args.log}: {result.poses} poses in {result.segments} segments, pose residual "
          f"RMS {100 * result.residual_rms_m:.1f} cm / "
          f"{math.degrees(result.residual_rms_rad):.2f} deg"
          f"{'' if result.success else ' (NOT converged: ' + result.message + ')'}")
    print(f"{'parameter':<17}{'boat.yaml':>10}{'fit':>11}{'1-sigma':>10}"
          + (f"{'true':>10}{'error':>9}" if truth else ""))
    for name, entry in report["parameters"].items():
        line = (f"{name:<17}{entry['boat_yaml']:>10.4g}{entry['value']:>11.4g}"
                f"{entry['std']:>10.2g}")
        if truth is not None:
            error = entry["error_pct"]
            line += f"{entry['true']:>10.4g}" + ("" if error is None else f"{error:>8.1f}%")
        print(line)
    return 0
