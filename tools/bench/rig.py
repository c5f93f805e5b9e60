"""Real rigs through the CLI: robot_localization's test2 (IMU + wheel odometry, no tags) and
the tagslam_test recordings (berth import -> berth map -> berth replay).

    python -m tools.bench.rig --json [--quick]

test2: their regression test (test/test_ekf_localization_node_bag2.yaml) expects their
EKF's final position at (1.0206, 3.4292, 0.7419) +- 0.1383 m, fusing odometry vx, vy,
vz, vyaw and IMU attitude, rates and accelerations. tagslam_test: TagSLAM's reference is
its own estimate from the same detections (a peer's answer, not truth); no alignment.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

REALDATA = Path(__file__).resolve().parents[3] / "shared" / "realdata"
RL_FINAL_M = (1.0206, 3.4292, 0.7419)
RL_TOLERANCE_M = 0.1383
TAGSLAM_EXAMPLES = ("test_16", "test_17", "test_23")

__all__ = ["main", "render", "run"]


def _berth(argv: list[str]) -> dict[str, Any]:
    """Run a berth verb with --json in-process; return its JSON object."""
    from tools.cli.main import main as berth

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = berth(argv)
    if code != 0:
        raise RuntimeError(f"berth {' '.join(argv)} exited {code}")
    return dict(json.loads(out.getvalue()))


def robot_localization(estimators: Sequence[str], work: Path) -> dict[str, Any]:
    """Replay test2.bag with each estimator; return final positions against theirs."""
    from slam.trajectory import read_tum

    bag = REALDATA / "robot_localization" / "test2.bag"
    result: dict[str, Any] = {"bag": str(bag), "reference_final_m": list(RL_FINAL_M),
                              "tolerance_m": RL_TOLERANCE_M, "estimators": {}}
    for name in estimators:
        out = work / f"test2_{name}"
        start = time.perf_counter()
        metrics = _berth(["replay", str(bag), "--estimator", name, "--platform", "free",
                          "--no-mcap", "--json", "--out", str(out)])
        trajectory = read_tum(out / "estimate.tum")
        final = np.asarray(trajectory.pose(len(trajectory) - 1).translation())
        error = float(np.linalg.norm(final - np.array(RL_FINAL_M)))
        result["estimators"][name] = {
            "final_m": [round(float(v), 4) for v in final], "error_m": error,
            "within_tolerance": error <= RL_TOLERANCE_M, "fused": metrics["fused"],
            "keyframes": metrics["frames"], "update_ms": metrics["update_ms"],
            "wall_s": time.perf_counter() - start}
    return result


def tagslam(examples: Sequence[str], work: Path) -> dict[str, Any]:
    """Import, survey (where needed) and replay each example with fg, ekf and pnp."""
    rows: dict[str, Any] = {}
    for example in examples:
        folder = REALDATA / "tagslam_test" / example
        out = work / example
        summary = _berth(["import", "tagslam", str(folder), "--out", str(out), "--json"])
        bag = folder / "tag_detections.bag"
        if summary["survey_needed"]:
            _berth(["map", str(bag), "--anchor-tags", *map(str, summary["known_tags"]),
                    "--world", str(out / "world.yaml"), "--camera", str(out / "camera.yaml"),
                    "--out", str(out / "world.yaml"), "--json"])
        metrics = _berth(["replay", str(bag), "--world", str(out / "world.yaml"),
                          "--camera", str(out / "camera.yaml"), "--boat", str(out / "boat.yaml"),
                          "--truth", str(out / "truth.tum"), "--estimator", "fg,ekf,pnp",
                          "--no-imu", "--platform", "free", "--no-mcap", "--json"])
        rows[example] = {"frame": summary["frame"], "estimators": {
            name: {"rmse_m": m["ape_translation_m"]["rmse"],
                   "max_m": m["ape_translation_m"]["max"], "matched": m["matched_poses"],
                   "update_ms_median": m["update_ms"]["median"]}
            for name, m in metrics.items()}}
    return rows


def run(quick: bool = False) -> dict[str, Any]:
    """Run both parts (quick: ekf only on test2, test_23 only); return a JSON-able dict."""
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        result: dict[str, Any] = {
            "quick": quick, "seeds": [], "inputs": str(REALDATA),
            "loadavg_before": list(os.getloadavg()),
            "robot_localization": robot_localization(("ekf",) if quick else ("ekf", "fg"),
                                                     work),
            "tagslam": tagslam(("test_23",) if quick else TAGSLAM_EXAMPLES, work),
        }
    result["loadavg_after"] = list(os.getloadavg())
    return result


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for BENCHMARKS.md."""
    rl = result["robot_localization"]
    lines = [
        "## Real rigs through the CLI",
        "",
        "`python -m tools.bench.rig --json` (load average "
        f"{', '.join(f'{v:.1f}' for v in result['loadavg_before'])} before, "
        f"{', '.join(f'{v:.1f}' for v in result['loadavg_after'])} after).",
        "",
        "robot_localization test2.bag (Jackal, IMU + wheel odometry, no tags), "
        f"`berth replay test2.bag --platform free`; their EKF ends at "
        f"({', '.join(f'{v:.4f}' for v in rl['reference_final_m'])}) "
        f"+- {rl['tolerance_m']} m:",
        "",
        "| estimator | final position (m) | distance to theirs (m) | within |",
        "|---|---|---|---|",
    ]
    for name, row in rl["estimators"].items():
        lines.append(f"| {name} | ({', '.join(f'{v:.3f}' for v in row['final_m'])}) | "
                     f"{row['error_m']:.4f} | {'yes' if row['within_tolerance'] else 'no'} |")
    lines += ["", "tagslam_test through `berth import tagslam` -> `berth map` -> `berth replay "
              "--no-imu --platform free` (APE vs TagSLAM's own estimate, no alignment, mm):", "",
              "| run | map | fg rmse / max | ekf rmse / max | pnp rmse / max |",
              "|---|---|---|---|---|"]
    for example, row in result["tagslam"].items():
        cells = [f"{row['estimators'][n]['rmse_m'] * 1e3:.1f} / "
                 f"{row['estimators'][n]['max_m'] * 1e3:.1f}" for n in ("fg", "ekf", "pnp")]
        lines.append(f"| {example} | {row['frame']} | {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; print JSON (--json) or the markdown section."""
    parser = argparse.ArgumentParser(prog="berth bench rig", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="ekf on test2, test_23 only")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    result = run(quick=args.quick)
    print(json.dumps(result) if args.json else render(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
