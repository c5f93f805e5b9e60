"""`berth evaluate`: score a trajectory against ground truth (APE, RPE, evo's statistics).

berth's answer to `evo_ape` / `evo_rpe`, for trajectories berth did not make too: by
default the truth is interpolated at every estimate stamp (never across gaps longer than
--max-gap); `--association nearest --t-max-diff S` pairs nearest stamps exactly as evo does
(its statistics then equal evo_ape's on the same files). The alignment defaults to none
(the tags define the map), and the time offset can be searched.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tools.cli.args import BerthParser, number

EXAMPLE = """\
examples:
  berth evaluate out/run/estimate.tum --truth out/run/truth.tum
  berth evaluate estimate.tum --truth run.bag --truth-topic /drone/pose --align se2 --json
  berth evaluate est.tum --truth ref.tum --association nearest --t-max-diff 0.01
      (the pairs and APE statistics of `evo_ape tum ref.tum est.tum --t_max_diff 0.01`)
  berth evaluate odom.bag --estimate-topic /odometry/filtered --truth truth.tum \\
      --t-offset auto --rpe-delta 0.5m --segments 10%,20%,50% --plot out/eval.png

TRUTH and ESTIMATE are TUM files (t x y z qx qy qz qw) or bags (.bag, .mcap, .db3, ROS2
folder) with geometry_msgs/PoseStamped, nav_msgs/Odometry,
geometry_msgs/PoseWithCovarianceStamped or tf2_msgs/TFMessage (--tf-frames) poses.
--t-offset is added to the estimate stamps (t_truth = t_estimate + offset).
"""

_STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")


def _t_offset(text: str) -> float | None:
    if text == "auto":
        return None
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected `auto` or seconds, e.g. 0.05, got {text!r}"
                                         ) from exc
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"the offset must be finite, got {text!r}")
    return value


def _rpe_delta(text: str) -> tuple[float, str]:
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(m|f|frames?)?\s*", text)
    if match is None or float(match.group(1)) <= 0:
        raise argparse.ArgumentTypeError(
            f"expected frames (10) or metres (0.5m), positive, got {text!r}")
    value, unit = float(match.group(1)), match.group(2) or "frames"
    if unit != "m" and not value.is_integer():
        raise argparse.ArgumentTypeError(f"a delta in frames must be a whole number, got {text!r}")
    return value, ("m" if unit == "m" else "frames")


def _segments(text: str) -> list[tuple[float, bool]]:
    out = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        percent = part.endswith("%")
        number = part.rstrip("%").rstrip("m")
        try:
            value = float(number)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(
                f"segment {part!r}: expected e.g. 10% or 2m") from exc
        if value <= 0:
            raise argparse.ArgumentTypeError(f"segment {part!r} must be positive")
        out.append((value, percent))
    return out


def _interval(text: str) -> tuple[float, float]:
    try:
        start, end = (float(v) for v in text.split(":"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected START:END in seconds, got {text!r}") from exc
    if not end >= start:
        raise argparse.ArgumentTypeError(f"END must not be before START, got {text!r}")
    return start, end


def _frames(text: str) -> tuple[str, str]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise argparse.ArgumentTypeError(f"expected PARENT,CHILD, e.g. map,base_link, got {text!r}")
    return parts[0], parts[1]


def build_parser() -> argparse.ArgumentParser:
    """Return the `berth evaluate` argument parser."""
    parser = BerthParser(
        prog="berth evaluate", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("estimate", type=Path, metavar="ESTIMATE",
                        help="the trajectory to score (TUM file or bag)")
    parser.add_argument("--truth", type=Path, required=True, help="reference (TUM or bag)")
    parser.add_argument("--align", choices=["none", "se2", "se3", "sim3"], default="none",
                        help="alignment before scoring: none (default; the tags define the "
                             "map), se2 (yaw + xyz translation), se3, sim3 (Umeyama)")
    parser.add_argument("--t-offset", type=_t_offset, default=0.0, metavar="auto|SECONDS",
                        help="seconds added to the estimate stamps; `auto` searches for the "
                             "offset minimising the APE translation RMSE (default 0)")
    parser.add_argument("--t-offset-search",
                        type=number("--t-offset-search", strict=False, maximum=1e6),
                        default=1.0, metavar="S",
                        help="half width of the --t-offset auto search, s (default 1)")
    parser.add_argument("--association", choices=["interpolate", "nearest"],
                        default="interpolate",
                        help="interpolate (default): the truth interpolated at every "
                             "estimate stamp; nearest: evo's nearest stamp within "
                             "--t-max-diff, no interpolation")
    parser.add_argument("--t-max-diff", type=number("--t-max-diff", strict=False, maximum=1e6),
                        default=0.01, metavar="S",
                        help="largest stamp difference of a nearest pair, s (default 0.01, "
                             "as evo; only with --association nearest)")
    parser.add_argument("--max-gap", type=number("--max-gap", strict=False, maximum=1e6),
                        default=0.2, metavar="S",
                        help="longest truth gap to interpolate across, s (default 0.2; "
                             "interpolated association only)")
    parser.add_argument("--rpe-delta", type=_rpe_delta, default=(1.0, "frames"),
                        metavar="N|Xm", help="RPE pair spacing: frames (10) or metres "
                                             "(0.5m) of path (default 1 frame)")
    parser.add_argument("--segments", type=_segments, default=[(10.0, True), (20.0, True),
                                                                (50.0, True)],
                        metavar="L,...", help="sub-trajectory lengths: %% of the truth path "
                                              "or metres (default 10%%,20%%,50%%)")
    parser.add_argument("--exclude", type=_interval, action="append", default=[],
                        metavar="START:END", help="score only outside this interval of "
                        "truth time (s, TUM clock), e.g. where truth was fused; repeatable")
    parser.add_argument("--estimate-topic", help="bag topic of the estimate")
    parser.add_argument("--truth-topic", help="bag topic of the truth")
    parser.add_argument("--tf-frames", type=_frames, default=("map", "base_link"),
                        metavar="PARENT,CHILD", help="frames read from a tf topic "
                                                     "(default map,base_link)")
    parser.add_argument("--world", type=Path, help="world.yaml to draw under --plot")
    parser.add_argument("--plot", type=Path, metavar="F.png",
                        help="write a plan view and error-against-time figure")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def format_table(result: dict[str, Any], estimate_name: str, truth_name: str) -> str:
    """Return the human-readable summary of an evaluation dict."""
    lines = [f"estimate  {estimate_name}", f"truth     {truth_name}"]
    offset = result["t_offset_s"]
    lines.append(f"matched   {result['matched_poses']} poses"
                 + (f" ({result['unmatched_poses']} outside the truth or in gaps)"
                    if result["unmatched_poses"] else "")
                 + (f", {result['held_out_poses']} held out" if "held_out_poses" in result
                    else ""))
    lines.append(f"align     {result['alignment']}   t_offset {offset:+.4f} s"
                 + (" (estimated)" if result["t_offset_estimated"] else ""))
    rows = [("APE translation (m)", result["ape_translation_m"]),
            ("APE rotation (deg)", result["ape_rotation_deg"])]
    if result["rpe_translation_m"] is not None:
        delta = result["rpe_delta"]
        spacing = f"{delta['value']:g} {delta['unit']}"
        rows += [(f"RPE translation (m) / {spacing}", result["rpe_translation_m"]),
                 (f"RPE rotation (deg) / {spacing}", result["rpe_rotation_deg"])]
    width = max(len(name) for name, _ in rows)
    lines.append("")
    lines.append(" " * width + "".join(f"{k:>11}" for k in _STAT_KEYS))
    for name, stats in rows:
        lines.append(f"{name:<{width}}" + "".join(f"{stats[k]:>11.5f}" for k in _STAT_KEYS))
    lines.append("")
    lines.append(f"max_error_1s_window_m {result['max_error_1s_window_m']:.5f}  "
                 "(largest RMS APE translation over any 1 s window)")
    if result["segments"]:
        lines.append("")
        lines.append("sub-trajectories     length m   count   trans RMS m   drift %   rot RMS deg")
        for seg in result["segments"]:
            lines.append(f"{'':<20}{seg['length_m']:>9.3f}{seg['pairs']:>8d}"
                         f"{seg['translation_m']['rmse']:>14.5f}"
                         f"{seg['translation_percent']['rmse']:>10.3f}"
                         f"{seg['rotation_deg']['rmse']:>14.4f}")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth evaluate`; return the exit code."""
    args = build_parser().parse_args(argv)
    from slam.alignment import Alignment
    from slam.association import AssociationMethod
    from slam.errors import TrajectoryError
    from slam.evaluation import evaluate
    from slam.metrics import DeltaUnit, segment_lengths_from_fractions
    from tools.report.trajectories import load_trajectory

    estimate = load_trajectory(args.estimate, topic=args.estimate_topic,
                               tf_frames=args.tf_frames)
    truth = load_trajectory(args.truth, topic=args.truth_topic, tf_frames=args.tf_frames)
    for path, trajectory in ((args.estimate, estimate), (args.truth, truth)):
        # One pose scores as a perfect APE of one sample and no RPE: not an answer.
        if len(trajectory) < 2:
            raise TrajectoryError(f"{path}: needs at least 2 poses to score, got "
                                  f"{len(trajectory)} pose")
    lengths = [value for value, percent in args.segments if not percent]
    lengths += segment_lengths_from_fractions(
        truth, [value / 100.0 for value, percent in args.segments if percent])
    delta, unit = args.rpe_delta
    fused = ([(round(start * 1e9), round(end * 1e9)) for start, end in args.exclude]
             if args.exclude else None)
    try:
        evaluation = evaluate(
            estimate, truth, alignment=Alignment(args.align), t_offset_s=args.t_offset,
            t_offset_search_s=args.t_offset_search, max_gap_s=args.max_gap, rpe_delta=delta,
            rpe_unit=DeltaUnit.METRES if unit == "m" else DeltaUnit.FRAMES,
            segment_lengths_m=sorted(lengths), fused_intervals_ns=fused,
            association_method=AssociationMethod(args.association),
            max_diff_s=args.t_max_diff)
    except TrajectoryError as err:
        # The metrics do not know the files: name both, so the line says what was compared.
        hint = _t_offset_hint(estimate, truth, args.t_offset)
        tail = f"; {hint}" if hint is not None else ""
        raise TrajectoryError(f"{args.estimate} vs {args.truth}: {err}{tail}") from err
    result = evaluation.as_dict()
    result["association"] = args.association
    if args.association == "nearest":
        result["t_max_diff_s"] = args.t_max_diff
    result["estimate"] = str(args.estimate)
    result["truth"] = str(args.truth)
    if args.plot is not None:
        result["plot"] = str(_plot(args, estimate, truth, evaluation))
    if args.json:
        json.dump(result, sys.stdout, allow_nan=False, default=_json_default)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_table(result, str(args.estimate), str(args.truth)))
        if args.plot is not None:
            sys.stdout.write(f"\nplot      {result['plot']}\n")
    return 0


def _t_offset_hint(estimate: Any, truth: Any, t_offset_s: float | None) -> str | None:
    """Suggest --t-offset when the time ranges miss each other but have the same length.

    That is the signature of one clock shifted (e.g. detections re-recorded, so bag time
    runs a day after the header stamps); the suggestion lines up the two ranges' middles.
    """
    if len(estimate) < 2 or len(truth) < 2:
        return None
    offset_ns = round((t_offset_s or 0.0) * 1e9)
    est_start = int(estimate.stamps_ns[0]) + offset_ns
    est_end = int(estimate.stamps_ns[-1]) + offset_ns
    ref_start, ref_end = int(truth.stamps_ns[0]), int(truth.stamps_ns[-1])
    if est_start <= ref_end and ref_start <= est_end:
        return None
    # The estimator may start a little late or stop early: lengths within 10 % or 2 s.
    est_s, ref_s = estimate.duration_s, truth.duration_s
    if abs(est_s - ref_s) > max(2.0, 0.1 * ref_s):
        return None
    suggested_s = (t_offset_s or 0.0) + 0.5 * ((ref_start + ref_end) - (est_start + est_end)) * 1e-9
    return (f"the time ranges do not overlap but both last about {ref_s:.1f} s: one clock "
            f"looks shifted; try --t-offset {suggested_s:.3f} (t_truth = t_estimate + offset)")


def _json_default(value: Any) -> Any:
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _plot(args: argparse.Namespace, estimate: Any, truth: Any, evaluation: Any) -> Path:
    from tools.report.figures import RunSeries, evaluation_figure, save_png

    world = None
    if args.world is not None:
        from planning.world import load_world

        world = load_world(args.world)
    series = RunSeries(
        label=args.estimate.name, colour="#1f77b4", estimate=estimate, truth=truth,
        matched_estimate=evaluation.aligned_estimate, ape=evaluation.ape, health=None,
        t0_ns=int(truth.stamps_ns[0]), t_offset_s=evaluation.association.t_offset_s)
    return save_png(evaluation_figure(series, world), args.plot)
