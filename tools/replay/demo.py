"""`berth demo`: replay the embedded docking run with fg, ekf and pnp and report."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from planning.world import default_dataset_dir
from tools.errors import ToolError
from tools.replay.run import ReplayConfig, ReplayResult, replay

__all__ = ["DemoResult", "default_demo_bag", "run_demo", "summary_table"]

DEMO_ESTIMATORS = ("fg", "ekf", "pnp")


@dataclass(frozen=True)
class DemoResult:
    """What the demo produced."""

    replay: ReplayResult
    report_html: Path


def default_demo_bag() -> Path:
    """Return the embedded docking run's bag (datasets/pool_docking/run.bag)."""
    return default_dataset_dir().parent / "pool_docking" / "run.bag"


def run_demo(out_dir: Path, bag: Path | None = None, progress: bool = True) -> DemoResult:
    """Replay the docking run with every estimator in one pass and build the report.

    Raises:
        ToolError: if the embedded dataset is missing.
    """
    bag = bag or default_demo_bag()
    if not bag.exists():
        raise ToolError(f"{bag}: the embedded run is missing; regenerate it with the command "
                        "in datasets/README.md")
    result = replay(ReplayConfig(bags=(bag,), out_dir=out_dir, estimators=DEMO_ESTIMATORS,
                                 progress=progress))
    from tools.report import build_report

    html = build_report([run.out_dir for run in result.runs if run.out_dir is not None],
                        out_dir / "report.html")
    return DemoResult(result, html)


def summary_table(result: ReplayResult) -> str:
    """Return the thesis-Table-3-style table: position/heading error per estimator."""
    header = (f"{'estimator':<10}{'RMSE cm':>9}{'max cm':>9}{'worst 1 s cm':>14}"
              f"{'heading RMSE deg':>18}{'rejected':>10}{'update ms (med/p99)':>22}")
    lines = [header, "-" * len(header)]
    for run in result.runs:
        m = run.metrics
        ape = m.get("ape_translation_m")
        if not ape:
            lines.append(f"{run.name:<10}  (no truth)")
            continue
        heading = m.get("heading_error_deg", {}).get("rmse", float("nan"))
        update = m["update_ms"]
        lines.append(
            f"{run.name:<10}{ape['rmse'] * 100:>9.2f}{ape['max'] * 100:>9.2f}"
            f"{m['max_error_1s_window_m'] * 100:>14.2f}{heading:>18.2f}"
            f"{m['observations_rejected']:>10d}"
            f"{update['median']:>12.2f} / {update['p99']:<7.2f}")
    return "\n".join(lines)
