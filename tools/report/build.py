"""Build the ground-truth comparison report from replay output directories.

`build_report` reads each run directory (`tools.report.rundir`), re-scores its
estimate against its truth with `slam.evaluation.evaluate` (so that every number and every
figure on the page comes from the same computation, and a metrics.json that disagrees is
flagged rather than trusted), draws the figures (`tools.report.figures`) and writes one
self-contained HTML page with the PNGs embedded, plus the PNGs beside it.
"""

from __future__ import annotations

import base64
import datetime as _dt
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from slam.alignment import Alignment
from slam.errors import TrajectoryError
from slam.evaluation import Evaluation, evaluate
from slam.metrics import segment_lengths_from_fractions
from slam.trajectory import Trajectory
from tags.yamlio import atomic_write_text
from tools.report import html
from tools.report.errors import ReportError
from tools.report.figures import RunSeries, estimator_colour
from tools.report.rundir import RunDir, read_run_dir

__all__ = ["ScoredRun", "build_report", "max_yaw_rate_radps", "score_run", "score_runs",
           "write_report"]

METRICS_TOLERANCE_M = 1e-6
"""Largest accepted gap between metrics.json's APE RMSE and the recomputed one, m."""


@dataclass(frozen=True)
class ScoredRun:
    """A run directory with its recomputed scores.

    Attributes:
        run: the directory as read.
        label: the label shown in tables and legends.
        colour: the estimator's colour.
        evaluation: the recomputed evaluation, None without truth.
        notes: everything odd about the run (missing files, disagreements), one line each.
    """

    run: RunDir
    label: str
    colour: str
    evaluation: Evaluation | None
    notes: tuple[str, ...]

    def series(self) -> RunSeries:
        """Return what the figures need of this run."""
        run, ev = self.run, self.evaluation
        truth = run.truth
        t0_ns = int(truth.stamps_ns[0]) if truth is not None else int(run.estimate.stamps_ns[0])
        return RunSeries(
            label=self.label, colour=self.colour, estimate=run.estimate, truth=truth,
            matched_estimate=None if ev is None else ev.aligned_estimate,
            ape=None if ev is None else ev.ape, health=run.health, t0_ns=t0_ns,
            t_offset_s=0.0 if ev is None else ev.association.t_offset_s)


def max_yaw_rate_radps(trajectory: Trajectory, step_s: float = 0.1) -> float:
    """Return the largest heading rate of a trajectory, rad/s (Table 3's angular velocity).

    The heading is unwrapped, resampled every `step_s` and differenced, so that truth
    noise at 30 Hz does not dominate.
    """
    if len(trajectory) < 2 or trajectory.duration_s < 2 * step_s:
        return math.nan
    q = trajectory.orientations_quat_xyzw
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    heading = np.unwrap(np.arctan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z)))
    t = trajectory.stamps_s - trajectory.stamps_s[0]
    grid = np.arange(0.0, t[-1], step_s)
    resampled = np.interp(grid, t, heading)
    return float(np.max(np.abs(np.diff(resampled))) / step_s)


def score_run(run: RunDir, index: int = 0) -> ScoredRun:
    """Re-score one run against its truth and check metrics.json against the result.

    The alignment, time offset and fused (truth-anchored) intervals recorded in
    metrics.json (`alignment`, `t_offset_s`, `fused_intervals_ns`) are reused, so the
    recomputation is like for like; they default to none / 0 / every pose scored.

    Args:
        run: the run directory.
        index: the run's position (picks a spare colour for an unknown estimator).

    Returns:
        The scored run.
    """
    notes = list(run.notes)
    evaluation: Evaluation | None = None
    if run.truth is not None:
        try:
            alignment = Alignment(str(run.metrics.get("alignment", "none")))
        except ValueError:
            notes.append(f"unknown alignment {run.metrics.get('alignment')!r}; used none")
            alignment = Alignment.NONE
        offset = run.metrics.get("t_offset_s", 0.0)
        try:
            evaluation = evaluate(run.estimate, run.truth, alignment=alignment,
                                  t_offset_s=float(offset) if offset is not None else 0.0,
                                  segment_lengths_m=segment_lengths_from_fractions(run.truth),
                                  fused_intervals_ns=_fused_intervals(run.metrics, notes))
        except TrajectoryError as exc:
            notes.append(f"cannot score against the truth: {exc}")
    if evaluation is not None:
        notes.extend(_disagreements(run.metrics, evaluation))
    return ScoredRun(run, run.label, estimator_colour(run.estimator, index), evaluation,
                     tuple(notes))


def _fused_intervals(metrics: Any, notes: list[str]) -> list[tuple[int, int]] | None:
    raw = metrics.get("fused_intervals_ns")
    if raw is None:
        return None
    try:
        intervals = [(int(a), int(b)) for a, b in raw]
    except (TypeError, ValueError):
        notes.append("metrics.json fused_intervals_ns is not a list of [start, end]; "
                     "every pose scored")
        return None
    notes.append(f"held-out scoring: {len(intervals)} truth-fused intervals left out")
    return intervals


def _disagreements(metrics: Any, evaluation: Evaluation) -> list[str]:
    out: list[str] = []
    reported = metrics.get("ape_translation_m")
    if isinstance(reported, dict) and isinstance(reported.get("rmse"), (int, float)):
        ours = evaluation.ape.translation.rmse
        if abs(float(reported["rmse"]) - ours) > METRICS_TOLERANCE_M:
            out.append(f"metrics.json APE RMSE {float(reported['rmse']) * 100:.3f} cm differs "
                       f"from the recomputed {ours * 100:.3f} cm (the report shows the latter)")
    matched = metrics.get("matched_poses")
    if isinstance(matched, int) and matched != evaluation.matched_poses:
        out.append(f"metrics.json matched_poses {matched} differs from the recomputed "
                   f"{evaluation.matched_poses}")
    if evaluation.association.unmatched:
        out.append(f"{evaluation.association.unmatched} estimate poses outside the truth "
                   "(or in truth gaps > 0.2 s) are not scored")
    return out


def _load_world(runs: Sequence[ScoredRun]) -> tuple[Any, list[str]]:
    paths = [r.run.world_path for r in runs if r.run.world_path is not None]
    if not paths:
        return None, ["no world.yaml named by any run: plan views show trajectories only"]
    notes: list[str] = []
    if len({p.resolve() for p in paths}) > 1:
        notes.append(f"runs name different worlds; the plan views draw {paths[0]}")
    from planning.world import load_world
    from tags.errors import BerthError

    try:
        return load_world(paths[0]), notes
    except BerthError as exc:
        return None, [*notes, f"world not drawn: {exc}"]


def _png_data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def score_runs(run_dirs: Sequence[str | Path]) -> list[ScoredRun]:
    """Read and re-score replay output directories, labels made unique.

    Raises:
        ReportError: if no directory is given or one cannot be read.
        TrajectoryError: if a trajectory file is malformed.
    """
    if not run_dirs:
        raise ReportError("no run directories given")
    return _unique_labels([score_run(read_run_dir(d), k) for k, d in enumerate(run_dirs)])


def write_report(scored: Sequence[ScoredRun], out_html: str | Path) -> Path:
    """Draw the figures and write the HTML page for already scored runs.

    Args:
        scored: the runs, in display order (see `score_runs`).
        out_html: the HTML file; the PNGs go beside it as `<stem>_<figure>.png`.

    Returns:
        The HTML path.
    """
    from tools.report import figures

    out = Path(out_html)
    world, world_notes = _load_world(scored)
    series = [s.series() for s in scored]
    stem = out.stem
    pngs = {
        "plan": figures.save_png(figures.plan_view_figure(series, world),
                                 out.with_name(f"{stem}_plan.png")),
        "error_time": figures.save_png(figures.error_time_figure(series),
                                       out.with_name(f"{stem}_error_time.png")),
        "states": figures.save_png(figures.states_time_figure(series),
                                   out.with_name(f"{stem}_states.png")),
        "histogram": figures.save_png(figures.error_histogram_figure(series),
                                      out.with_name(f"{stem}_histogram.png")),
    }
    images = {name: _png_data_uri(path) for name, path in pngs.items()}
    rows = [html.RunRow.of(s, max_yaw_rate_radps(s.run.truth) if s.run.truth else math.nan)
            for s in scored]
    page = html.render_page(
        rows=rows, images=images, notes=world_notes,
        generated=_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"))
    atomic_write_text(out, page)
    # The temp file behind the atomic write is private (0600); a report is for sharing.
    out.chmod(0o644)
    return out


def build_report(run_dirs: Sequence[str | Path], out_html: str | Path) -> Path:
    """Write the comparison report for one or more replay output directories.

    Args:
        run_dirs: replay output directories (see `tools.report.rundir` for the format);
            several runs or estimators appear side by side, in the order given.
        out_html: the HTML file to write; the PNGs go beside it as `<stem>_<figure>.png`.

    Returns:
        The HTML path.

    Raises:
        ReportError: if no directory is given or one cannot be read.
        TrajectoryError: if a trajectory file is malformed.
    """
    return write_report(score_runs(run_dirs), out_html)


def _unique_labels(runs: list[ScoredRun]) -> list[ScoredRun]:
    """Labels that tell runs apart: a shared label gets each run's folder name (the same
    estimator scored against two truths, say), then a number if the folders match too."""
    shared = {r.label for r in runs if sum(o.label == r.label for o in runs) > 1}
    seen: dict[str, int] = {}
    out = []
    for run in runs:
        label = run.label
        if label in shared and run.run.path.name not in label:
            label = f"{label} — {run.run.path.name}"
        count = seen.get(label, 0)
        seen[label] = count + 1
        label = label if count == 0 else f"{label} #{count + 1}"
        out.append(ScoredRun(run.run, label, run.colour, run.evaluation, run.notes))
    return out
