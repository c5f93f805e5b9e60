"""`berth demo`: replay the embedded docking run with fg, ekf and pnp and report."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from planning.world import default_dataset_dir
from tools.bags import BagSource, TopicKind
from tools.errors import ToolError
from tools.replay.run import DetectionSource, ReplayConfig, ReplayResult, replay

__all__ = ["DemoResult", "default_demo_bag", "run_demo", "summary_table"]

DEMO_ESTIMATORS = ("fg", "ekf", "pnp")


@dataclass(frozen=True)
class DemoResult:
    """What the demo produced.

    Attributes:
        replays: (label, result) per pass: berth's detector on the images, and — when the
            bag carries them — the ar_track_alvar detections the thesis's system used.
        report_html: the report comparing every run.
    """

    replays: tuple[tuple[str, ReplayResult], ...]
    report_html: Path


def default_demo_bag() -> Path:
    """Return the embedded docking run's bag (datasets/pool_docking/run.bag)."""
    return default_dataset_dir().parent / "pool_docking" / "run.bag"


def run_demo(out_dir: Path, bag: Path | None = None, progress: bool = True) -> DemoResult:
    """Replay the docking run with every estimator and build the report.

    Two passes: berth's detector on the images (one detector per estimator, each steered
    by that estimator's own prediction, so none is helped or hurt by another's), then (if
    present) the bag's ar_track_alvar poses, flips included, the same for all three.

    Raises:
        ToolError: if the embedded dataset is missing.
    """
    bag = bag or default_demo_bag()
    if not bag.exists():
        raise ToolError(f"{bag}: the embedded run is missing; regenerate it with the command "
                        "in datasets/README.md")
    passes = [("images", DetectionSource.IMAGES)]
    if BagSource(bag, kinds={TopicKind.TAGS}).topic(TopicKind.TAGS) is not None:
        passes.append(("alvar", DetectionSource.PRECOMPUTED))
    replays = []
    for label, detections in passes:
        replays.append((label, replay(ReplayConfig(
            bags=(bag,), out_dir=out_dir / label, estimators=DEMO_ESTIMATORS,
            detections=detections, progress=progress, label=label))))
    from tools.report import build_report

    run_dirs = [run.out_dir for _, result in replays for run in result.runs
                if run.out_dir is not None]
    return DemoResult(tuple(replays), build_report(run_dirs, out_dir / "report.html"))


def summary_table(replays: Sequence[tuple[str, ReplayResult]]) -> str:
    """Return the thesis-Table-3-style table: position/heading error per estimator."""
    header = (f"{'run':<16}{'RMSE cm':>9}{'max cm':>9}{'worst 1 s cm':>14}"
              f"{'heading RMSE deg':>18}{'rejected':>10}{'update ms (med/p99)':>22}")
    lines = [header, "-" * len(header)]
    for label, result in replays:
        lines.extend(_rows(label, result))
    return "\n".join(lines)


def _rows(label: str, result: ReplayResult) -> list[str]:
    lines = []
    for run in result.runs:
        name = f"{run.name} ({label})"
        m = run.metrics
        ape = m.get("ape_translation_m")
        if not ape:
            lines.append(f"{name:<16}  (no truth)")
            continue
        heading = m.get("heading_error_deg", {}).get("rmse", float("nan"))
        update = m["update_ms"]
        lines.append(
            f"{name:<16}{ape['rmse'] * 100:>9.2f}{ape['max'] * 100:>9.2f}"
            f"{m['max_error_1s_window_m'] * 100:>14.2f}{heading:>18.2f}"
            f"{m['observations_rejected']:>10d}"
            f"{update['median']:>12.2f} / {update['p99']:<7.2f}")
    return lines
