"""`berth dock-sim`: plan a docking path and simulate the boat following it.

Writes DIR/trajectory.tum (base_link in map), DIR/dock_sim.png and DIR/metrics.json.
With --estimator the loop is closed through the sensors and an estimator
(tools/docking/loop.py: IMU + fast camera -> the replay pipeline -> the docking
controller, control/dockctl.py, on the wavefront plan) and DIR holds a replay-style run
(estimate.tum, truth.tum, metrics.json, health.csv) plus commands.csv (commands and
thrusts).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tags.errors import BerthError
from tools.cli.args import BerthParser, check_out_path, count, number

if TYPE_CHECKING:
    from control.simulate import SimResult
    from planning.path import Path as PlannedPath
    from planning.world import WorldConfig

EXAMPLE = """example:
  berth dock-sim --start 1.5,1.0,3.14 --out out/dock
  berth dock-sim --start 1.8,-2.0,1.57 --gains 5,2,0.1 --wind 0.1 --json
  berth dock-sim --start 1.4,-1.0,0 --estimator fg --camera fast --wind 0.05 --out out/cl
"""


class ArgumentError(BerthError):
    """A command-line value could not be parsed."""


def parse_floats(text: str, count: int | None, what: str) -> tuple[float, ...]:
    """Parse 'a,b,c' into floats (exactly `count` of them when given).

    Raises:
        ArgumentError: naming the option when the text is not such a list.
    """
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError as exc:
        raise ArgumentError(f"{what}: expected comma-separated numbers, got {text!r}") from exc
    if count is not None and len(values) != count:
        raise ArgumentError(f"{what}: expected {count} numbers, got {len(values)} in {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise ArgumentError(f"{what}: values must be finite, got {text!r}")
    return values


def parse_start(text: str) -> tuple[float, float, float]:
    """Parse --start X,Y,HEADING (m, m, rad)."""
    x, y, heading = parse_floats(text, 3, "--start")
    return x, y, heading


def plot_world(ax: Any, world: WorldConfig) -> None:
    """Draw the pool, the dock blocks, the virtual obstacles and the tags on `ax`."""
    import numpy as np
    from matplotlib.patches import Rectangle

    from planning.apf import dock_boxes

    pool = world.pool
    ax.add_patch(Rectangle((pool.x_min_m, pool.y_min_m), pool.x_max_m - pool.x_min_m,
                           pool.y_max_m - pool.y_min_m, fill=False, color="tab:blue", lw=2))
    inflation = pool.inflation_m
    ax.add_patch(Rectangle((pool.x_min_m + inflation, pool.y_min_m + inflation),
                           pool.x_max_m - pool.x_min_m - 2 * inflation,
                           pool.y_max_m - pool.y_min_m - 2 * inflation, fill=False,
                           color="tab:blue", ls=":", lw=1))
    for x0, x1, y0, y1 in dock_boxes(world):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="saddlebrown", alpha=0.6))
    angles = np.linspace(-math.pi / 2, math.pi / 2, 60)
    for obstacle in world.obstacles:
        ax.fill(obstacle.centre_x_m + obstacle.radius_m * np.cos(angles),
                obstacle.centre_y_m + obstacle.radius_m * np.sin(angles), color="grey",
                alpha=0.35)
    for tag in world.tags:
        t = tag.T_map_tag.translation()
        ax.plot(t[0], t[1], "s", color="black", ms=4)
        ax.annotate(str(tag.tag_id), (t[0], t[1]), fontsize=6, xytext=(2, 2),
                    textcoords="offset points")
    ax.set_aspect("equal")
    ax.set_xlim(pool.x_min_m - 0.1, pool.x_max_m + 0.1)
    ax.set_ylim(pool.y_min_m - 0.1, pool.y_max_m + 0.1)
    ax.set_xlabel("map x (m)")
    ax.set_ylabel("map y (m)")


def plot_run(out_png: Path, world: WorldConfig, path: PlannedPath,
             result: SimResult | None = None, title: str = "") -> None:
    """Write a PNG of the world, the planned path and (optionally) the simulated run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 8))
    plot_world(ax, world)
    ax.plot(path.x_m, path.y_m, "--", color="tab:green", label="planned path")
    if result is not None:
        ax.plot(result.x_m, result.y_m, color="tab:red", label="boat (base_link)")
        stride = max(1, len(result) // 25)
        for i in range(0, len(result), stride):
            ax.arrow(result.x_m[i], result.y_m[i], 0.08 * math.cos(result.psi_rad[i]),
                     0.08 * math.sin(result.psi_rad[i]), head_width=0.03, color="tab:red")
    ax.plot(path.x_m[0], path.y_m[0], "o", color="tab:green")
    ax.plot(0.0, 0.0, "x", color="black", ms=8, label="dock (0, 0, pi)")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title, fontsize=8)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, bbox_inches="tight")
    plt.close(fig)


def write_trajectory_tum(out: Path, result: SimResult) -> None:
    """Write the run's base_link poses in map as a TUM file (z = 0, yaw only)."""
    import numpy as np

    from slam.trajectory import Trajectory, write_tum

    half = 0.5 * result.psi_rad
    zeros = np.zeros_like(half)
    trajectory = Trajectory(
        np.round(result.t_s * 1e9).astype(np.int64),
        np.column_stack([result.x_m, result.y_m, zeros]),
        np.column_stack([zeros, zeros, np.sin(half), np.cos(half)]))
    write_tum(out, trajectory, header="berth dock-sim: base_link in map")


def build_parser() -> argparse.ArgumentParser:
    """Return the dock-sim argument parser."""
    from control.controllers import CONTROLLERS
    from planning.planners import PLANNERS

    parser = BerthParser(
        prog="berth dock-sim", description=__doc__.splitlines()[0], epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--start", required=True, type=parse_start, metavar="X,Y,HEADING",
                        help="base_link start in map: m, m, rad (heading CCW from +x)")
    parser.add_argument("--controller", default="path-following", choices=sorted(CONTROLLERS))
    parser.add_argument("--gains", default=None, metavar="K1,K2,K3",
                        help="path-following K1,K2,K3 (default 0.5,20,5) or "
                             "forward-angle k_p,k_psi")
    parser.add_argument("--planner", default="apf", choices=sorted(PLANNERS))
    parser.add_argument("--wind",
                        type=number("--wind", strict=False, maximum=20.0),
                        default=0.0, metavar="MPS",
                        help="wind drift as a water current, m/s (thesis: up to 0.2)")
    parser.add_argument("--wind-dir",
                        type=number("--wind-dir", minimum=-360.0, strict=False, maximum=360.0),
                        default=90.0, metavar="DEG",
                        help="direction the drift goes, deg CCW from map +x (default 90)")
    parser.add_argument("--duration",
                        type=number("--duration", maximum=86400.0), default=60.0, metavar="S")
    parser.add_argument("--rate", type=number("--rate", maximum=1000.0), default=None, metavar="HZ",
                        help="controller rate (default: every 5 ms step; the boat ran 5 Hz)")
    parser.add_argument("--sim-force", action="store_true",
                        help="thesis MATLAB force law 0.75/(1+dist) instead of 0.75/(2+dist)")
    parser.add_argument("--ideal-actuators", action="store_true",
                        help="apply F, T directly (no dead zone, saturation or sag)")
    parser.add_argument("--seed",
                        type=count("--seed", minimum=0, maximum=2**31 - 1),
                        default=None, help="thrust noise seed")
    parser.add_argument("--world", type=Path, default=None, help="world.yaml")
    parser.add_argument("--boat", type=Path, default=None, help="boat.yaml")
    parser.add_argument("--out", type=Path, default=Path("out/dock-sim"), metavar="DIR")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    parser.add_argument("--estimator", default=None, choices=("fg", "ekf", "pnp", "truth"),
                        help="close the loop through this estimator (dock controller, "
                             "wavefront planner unless --planner is given)")
    parser.add_argument("--camera", default="fast", choices=("fast", "render"),
                        help="with --estimator: fast (projected corners with the detector's "
                        "measured noise; default) or render (rendered frames through berth's "
                        "detector: slow, ~0.3 s per frame, for spot checks)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth dock-sim`."""
    args = build_parser().parse_args(argv)
    args.argv = None if argv is None else list(argv)
    inputs = [p for p in (args.world, args.boat) if p is not None]
    check_out_path(args.out, is_dir=True, inputs=inputs)
    from control.boat import load_boat
    from control.docking import run_docking, wind_current
    from planning.world import default_dataset_dir, load_world
    from tags.yamlio import atomic_write_text

    dataset = default_dataset_dir()
    world = load_world(args.world or dataset / "world.yaml")
    boat = load_boat(args.boat or dataset / "boat.yaml")
    if args.estimator is not None:
        return _closed_loop(args, world, boat)
    gains = parse_floats(args.gains, None, "--gains") if args.gains else None
    run = run_docking(world, boat, args.start, controller=args.controller, gains=gains,
                      planner=args.planner, current_mps=wind_current(args.wind, args.wind_dir),
                      duration_s=args.duration, controller_rate_hz=args.rate,
                      simulation_force=args.sim_force, ideal_actuators=args.ideal_actuators,
                      seed=args.seed)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_trajectory_tum(out / "trajectory.tum", run.result)
    metrics: dict[str, Any] = dict(run.metrics.to_dict())
    metrics.update({
        "controller": run.controller, "gains": list(run.gains), "planner": args.planner,
        "start": list(args.start), "wind_mps": args.wind, "wind_dir_deg": args.wind_dir,
        "docked_at_s": None if math.isnan(run.result.docked_at_s) else run.result.docked_at_s,
        "path_length_m": run.path.length_m,
    })
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    m = run.metrics
    plot_run(out / "dock_sim.png", world, run.path, run.result,
             title=f"{run.controller} {list(run.gains) or 'default gains'}: "
                   f"{'docked' if m.docked else 'NOT docked'}, cross-track RMS "
                   f"{m.cross_track_rmse_m:.3f} m, max {m.cross_track_max_m:.3f} m")
    if args.json:
        print(json.dumps(metrics))
    else:
        print(f"{'docked' if m.docked else 'not docked'} after {m.duration_s:.1f} s; "
              f"cross-track RMS {m.cross_track_rmse_m:.3f} m, max {m.cross_track_max_m:.3f} m; "
              f"final error {m.final_position_error_m:.3f} m, "
              f"{m.final_heading_error_deg:.1f} deg; wrote {out}")
    return 0


def _closed_loop(args: argparse.Namespace, world: Any, boat: Any) -> int:
    """Run the estimator-in-the-loop simulation and write a replay-style run directory."""
    import numpy as np

    from control.docking import wind_current
    from slam.trajectory import Trajectory
    from tags.yamlio import atomic_write_text
    from tools.docking.loop import COLUMNS, LoopConfig, run_loop
    from tools.report.rundir import write_run_dir

    planner = args.planner if "--planner" in (sys.argv[1:] if args.argv is None else
                                              args.argv) else "wavefront"
    config = LoopConfig(args.start, estimator=args.estimator, planner=planner,
                        current_mps=wind_current(args.wind, args.wind_dir),
                        duration_s=args.duration, seed=args.seed or 0,
                        control_rate_hz=args.rate or 20.0, camera_kind=args.camera)
    result = run_loop(config, world, boat)
    rows = result.rows
    out: Path = args.out
    stamps = np.round(rows["t_s"] * 1e9).astype(np.int64)

    def planar(x: Any, y: Any, psi: Any) -> Trajectory:
        half = 0.5 * psi
        zeros = np.zeros_like(half)
        return Trajectory(stamps, np.column_stack([x, y, zeros]),
                          np.column_stack([zeros, zeros, np.sin(half), np.cos(half)]))

    health = None
    if result.estimator is not None:
        from slam import RejectReason
        from tools.report.rundir import Health

        history = list(result.estimator.history)
        health = Health(
            t_s=np.array([r.stamp_ns for r in history], dtype=np.float64) * 1e-9,
            accepted=np.array([r.accepted for r in history], dtype=np.int64),
            rejected=np.array([r.rejected_total for r in history], dtype=np.int64),
            rejected_flip=np.array([dict(r.rejected).get(RejectReason.FLIP_BRANCH, 0)
                                    for r in history], dtype=np.int64),
            lost=np.array([r.lost for r in history], dtype=bool),
            update_ms=np.array([r.update_ms for r in history], dtype=float))
    metrics = dict(result.metrics)
    metrics["camera_counts"] = result.camera_counts
    write_run_dir(out, planar(rows["est_x_m"], rows["est_y_m"], rows["est_psi_rad"]), metrics,
                  truth=planar(rows["x_m"], rows["y_m"], rows["psi_rad"]), health=health)
    table = np.column_stack([rows[name] for name in COLUMNS])
    atomic_write_text(out / "commands.csv", ",".join(COLUMNS) + "\n" + "\n".join(
        ",".join(f"{v:.6g}" for v in row) for row in table) + "\n")
    if args.json:
        print(json.dumps(metrics))
    else:
        outcome = "docked" if metrics["success"] else f"not docked ({metrics['failure_cause']})"
        print(f"{outcome}; final error {metrics['final_position_error_m']:.3f} m, "
              f"{metrics['final_heading_error_deg']:.1f} deg; wrote {out}")
    return 0
