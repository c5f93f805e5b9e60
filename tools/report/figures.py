"""The report's figures (matplotlib, Agg backend, imported inside the functions).

Every function takes plain records and returns a `matplotlib.figure.Figure`; `save_png`
writes one. Colours are fixed per estimator (`estimator_colour`) so that fg, ekf and pnp
look the same in every figure and every report; truth is always black.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from slam.metrics import PoseErrors
from slam.trajectory import Trajectory
from tags.types import FloatArray
from tools.report.rundir import Health

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from planning.world import WorldConfig

__all__ = [
    "ESTIMATOR_COLOURS",
    "TRUTH_COLOUR",
    "RunSeries",
    "error_histogram_figure",
    "error_time_figure",
    "estimator_colour",
    "evaluation_figure",
    "plan_view_figure",
    "save_png",
    "states_time_figure",
]

ESTIMATOR_COLOURS = {
    "fg": "#1f77b4",        # blue: berth's factor graph
    "ekf": "#ff7f0e",       # orange: the EKF baseline
    "pnp": "#2ca02c",       # green: raw per-frame PnP
    "alvar": "#9467bd",     # purple: the thesis's ar_track_alvar pipeline
    "tagslam": "#8c564b",
}
"""Fixed colour per known estimator name."""

_SPARE_COLOURS = ("#d62728", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")
TRUTH_COLOUR = "#000000"
FLIP_COLOUR = "#d62728"
REJECT_COLOUR = "#7f7f7f"
LOST_COLOUR = "#f2c6c6"
_ERROR_CMAP = "plasma"


def estimator_colour(estimator: str, index: int = 0) -> str:
    """Return the estimator's fixed colour (a spare one, by `index`, if unknown)."""
    key = estimator.lower().split()[0] if estimator else ""
    return ESTIMATOR_COLOURS.get(key, _SPARE_COLOURS[index % len(_SPARE_COLOURS)])


@dataclass(frozen=True)
class RunSeries:
    """What the figures need of one scored run.

    Attributes:
        label: legend label.
        colour: line colour.
        estimate: the full estimate (unaligned, its own clock).
        truth: the full reference, or None.
        matched_estimate: the scored estimate poses (aligned, reference clock), or None.
        ape: per-pose errors of `matched_estimate`, or None.
        health: per-frame health, or None.
        t0_ns: the time origin of time axes (reference clock), ns.
        t_offset_s: added to the estimate's stamps to put them on the reference clock, s.
    """

    label: str
    colour: str
    estimate: Trajectory
    truth: Trajectory | None
    matched_estimate: Trajectory | None
    ape: PoseErrors | None
    health: Health | None
    t0_ns: int
    t_offset_s: float = 0.0


def _use_agg() -> None:
    import matplotlib

    matplotlib.use("Agg")


def save_png(figure: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write a figure as PNG and close it; return the path."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(target, dpi=dpi)
    import matplotlib.pyplot as plt

    plt.close(figure)
    return target


def _heading_deg(trajectory: Trajectory) -> FloatArray:
    q = trajectory.orientations_quat_xyzw
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    # psi = atan2(R10, R00): the body x axis projected on the map plane.
    return np.degrees(np.arctan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z)))


def _centred_deg(heading_deg: FloatArray, centre_deg: float) -> FloatArray:
    """Wrap headings into [centre - 180, centre + 180) degrees."""
    wrapped: FloatArray = np.mod(heading_deg - centre_deg + 180.0, 360.0) - 180.0 + centre_deg
    return wrapped


def _circular_mean_deg(heading_deg: FloatArray) -> float:
    rad = np.radians(heading_deg)
    return float(np.degrees(np.arctan2(np.mean(np.sin(rad)), np.mean(np.cos(rad)))))


def _break_wraps(t: FloatArray, heading_deg: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Insert NaN where heading wraps past +-180 deg, so lines do not cross the plot."""
    jumps = np.flatnonzero(np.abs(np.diff(heading_deg)) > 180.0) + 1
    t_out: FloatArray = np.insert(np.asarray(t, dtype=float), jumps, np.nan)
    heading_out: FloatArray = np.insert(np.asarray(heading_deg, dtype=float), jumps, np.nan)
    return t_out, heading_out


def _break_gaps(t_s: FloatArray, values: FloatArray, min_gap_s: float = 0.5
                ) -> tuple[FloatArray, FloatArray]:
    """Insert NaN where samples are further apart than max(min_gap_s, 5 x median step)."""
    if len(t_s) < 3:
        return t_s, values
    steps = np.diff(t_s)
    gap = max(min_gap_s, 5.0 * float(np.median(steps)))
    cuts = np.flatnonzero(steps > gap) + 1
    t_out: FloatArray = np.insert(np.asarray(t_s, dtype=float), cuts, np.nan)
    v_out: FloatArray = np.insert(np.asarray(values, dtype=float), cuts, np.nan)
    return t_out, v_out


def _seconds(stamps_ns: Any, t0_ns: int) -> FloatArray:
    offset_ns = np.asarray(stamps_ns, dtype=np.int64) - np.int64(t0_ns)
    seconds: FloatArray = offset_ns.astype(np.float64) * 1e-9
    return seconds


def draw_world(ax: Axes, world: WorldConfig) -> None:
    """Draw the pool walls, the dock, the virtual obstacles and the tags on a plan view."""
    from matplotlib.patches import Rectangle, Wedge

    pool, dock = world.pool, world.dock
    ax.add_patch(Rectangle((pool.x_min_m, pool.y_min_m), pool.x_max_m - pool.x_min_m,
                           pool.y_max_m - pool.y_min_m, facecolor="#e6f2fb",
                           edgecolor="#4a6f8a", linewidth=1.5, zorder=0))
    # The dock face either side of the berth, from the back wall to the mouth (x = 0).
    depth = -dock.back_x_m
    for sign in (1.0, -1.0):
        y0 = dock.half_width_m if sign > 0 else -dock.face_half_width_m
        ax.add_patch(Rectangle((dock.back_x_m, y0), depth,
                               dock.face_half_width_m - dock.half_width_m,
                               facecolor="#c8c8c8", edgecolor="#666666", zorder=1))
    ax.plot([dock.back_x_m, dock.back_x_m], [-dock.half_width_m, dock.half_width_m],
            color="#666666", linewidth=2, zorder=1)
    for obstacle in world.obstacles:
        ax.add_patch(Wedge((obstacle.centre_x_m, obstacle.centre_y_m), obstacle.radius_m,
                           -90, 90, facecolor="none", edgecolor="#999999", linestyle="--",
                           linewidth=0.8, zorder=1))
    for spec in world.tags:
        corners = spec.corners_map()
        centre = corners.mean(axis=0)
        ax.plot(corners[[0, 1], 0], corners[[0, 1], 1], color="#222222", linewidth=3,
                solid_capstyle="butt", zorder=4)
        ax.annotate(str(spec.tag_id), (centre[0], centre[1]), fontsize=7, color="#222222",
                    xytext=(3, 3), textcoords="offset points", zorder=4)
    ax.plot([0.0], [0.0], marker="*", color="#444444", markersize=9, linestyle="none",
            zorder=4, label="docked pose")


PlanLimits = tuple[float, float, float, float]


def plan_limits(world: WorldConfig | None, trajectories: Sequence[Trajectory],
                margin_m: float = 0.2) -> PlanLimits | None:
    """Return (x_min, x_max, y_min, y_max) covering the pool and the given trajectories, m.

    Pass the truth, not diverged estimates: an estimate 12 m away would shrink the pool to
    a dot. Estimate poses outside are counted on the panel instead.
    """
    xs: list[float] = []
    ys: list[float] = []
    if world is not None:
        xs += [world.pool.x_min_m, world.pool.x_max_m]
        ys += [world.pool.y_min_m, world.pool.y_max_m]
    for trajectory in trajectories:
        if len(trajectory):
            p = trajectory.positions_xyz
            xs += [float(np.percentile(p[:, 0], 0.5)), float(np.percentile(p[:, 0], 99.5))]
            ys += [float(np.percentile(p[:, 1], 0.5)), float(np.percentile(p[:, 1], 99.5))]
    if not xs:
        return None
    return (min(xs) - margin_m, max(xs) + margin_m, min(ys) - margin_m, max(ys) + margin_m)


def _apply_plan_limits(ax: Axes, limits: PlanLimits | None,
                       estimate_xy: FloatArray | None = None) -> None:
    if limits is not None:
        ax.set_xlim(limits[0], limits[1])
        ax.set_ylim(limits[2], limits[3])
        if estimate_xy is not None and len(estimate_xy):
            outside = int(np.count_nonzero(
                (estimate_xy[:, 0] < limits[0]) | (estimate_xy[:, 0] > limits[1])
                | (estimate_xy[:, 1] < limits[2]) | (estimate_xy[:, 1] > limits[3])))
            if outside:
                ax.text(0.02, 0.02, f"{outside} estimate poses beyond this view",
                        transform=ax.transAxes, fontsize=8, color="#b00000",
                        bbox={"facecolor": "white", "alpha": 0.8, "linewidth": 0})
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x, map (m)")
    ax.set_ylabel("y, map (m)")
    ax.grid(True, linewidth=0.3, alpha=0.5)


def error_scale_cm(runs: Sequence[RunSeries]) -> float:
    """Return the top of the shared error colour scale: the 99th percentile, cm."""
    errors = [r.ape.translation_m for r in runs if r.ape is not None and len(r.ape)]
    if not errors:
        return 1.0
    return max(float(np.percentile(np.concatenate(errors), 99.0)) * 100.0, 0.5)


def _error_norm(vmax_cm: float) -> Any:
    from matplotlib.colors import PowerNorm

    # A square-root scale: centimetre differences stay visible next to 30 cm flips.
    return PowerNorm(gamma=0.5, vmin=0.0, vmax=vmax_cm)


def plan_view_figure(runs: Sequence[RunSeries], world: WorldConfig | None) -> Figure:
    """Plan view per run: world, truth (black) and the estimate coloured by its error.

    All panels share one colour scale (0 to the 99th percentile of every run's APE,
    larger errors saturate), so the same colour means the same error everywhere.
    """
    _use_agg()
    import matplotlib.pyplot as plt

    count = max(len(runs), 1)
    columns = min(count, 3)
    rows = math.ceil(count / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.6 * columns + 0.8, 5.6 * rows),
                                squeeze=False, constrained_layout=True)
    vmax = error_scale_cm(runs)
    # One view for every panel (pool and truth), so that the panels compare at a glance.
    limits = plan_limits(world, [r.truth for r in runs if r.truth is not None]
                         or [r.estimate for r in runs])
    mappable = None
    for k, ax in enumerate(axes.ravel()):
        if k >= len(runs):
            ax.set_visible(False)
            continue
        run = runs[k]
        if world is not None:
            draw_world(ax, world)
        if run.truth is not None:
            ax.plot(run.truth.positions_xyz[:, 0], run.truth.positions_xyz[:, 1],
                    color=TRUTH_COLOUR, linewidth=1.0, label="truth", zorder=2)
        if run.matched_estimate is not None and run.ape is not None:
            p = run.matched_estimate.positions_xyz
            mappable = ax.scatter(p[:, 0], p[:, 1], c=run.ape.translation_m * 100.0,
                                  cmap=_ERROR_CMAP, norm=_error_norm(vmax), s=7, zorder=3,
                                  linewidths=0, label="estimate")
        else:
            p = run.estimate.positions_xyz
            ax.plot(p[:, 0], p[:, 1], color=run.colour, linewidth=1.0, label="estimate",
                    zorder=3)
        ax.set_title(run.label, color=run.colour, fontsize=11)
        _apply_plan_limits(ax, limits, p[:, :2])
        if k == 0:
            ax.legend(loc="lower right", fontsize=7, framealpha=0.9)
    if mappable is not None:
        bar = figure.colorbar(mappable, ax=axes.ravel().tolist(), shrink=0.8, extend="max")
        bar.set_label("APE translation (cm)")
    return figure


def _mark_health(ax: Axes, health: Health, t0_ns: int, t_offset_s: float, top: float) -> None:
    # Health rows are on the estimate's clock; shift them onto the reference's.
    t = health.t_s + t_offset_s - t0_ns * 1e-9
    lost = health.lost
    if np.any(lost):
        # Shade each run of lost frames.
        edges = np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]])))
        for start, end in zip(edges[::2], edges[1::2]):
            ax.axvspan(t[start], t[min(end, len(t) - 1)], color=LOST_COLOUR, alpha=0.6,
                       linewidth=0, zorder=0)
    rejected = (health.rejected > health.rejected_flip)
    if np.any(rejected):
        ax.plot(t[rejected], np.full(np.count_nonzero(rejected), 0.02 * top), linestyle="none",
                marker="|", color=REJECT_COLOUR, markersize=6, label="observation rejected",
                zorder=5)
    flips = health.rejected_flip > 0
    if np.any(flips):
        ax.plot(t[flips], np.full(np.count_nonzero(flips), 0.93 * top), linestyle="none",
                marker="v", color=FLIP_COLOUR, markersize=6, label="flip rejected", zorder=5)


def error_time_figure(runs: Sequence[RunSeries]) -> Figure:
    """APE translation against time, one panel per run, with health marks.

    Grey ticks at the bottom: frames with a rejected observation; red triangles at the
    top: frames where a flipped (wrong IPPE branch) solution was rejected; pink bands:
    the estimator reported itself lost.
    """
    _use_agg()
    import matplotlib.pyplot as plt

    count = max(len(runs), 1)
    figure, axes = plt.subplots(count, 1, figsize=(11, 2.4 * count + 0.6), sharex=True,
                                squeeze=False, constrained_layout=True)
    for ax, run in zip(axes[:, 0], runs):
        top = 1.0
        if run.ape is not None and len(run.ape):
            errors_cm = run.ape.translation_m * 100.0
            top = max(float(np.max(errors_cm)) * 1.15, 1.0)
            ax.plot(*_break_gaps(_seconds(run.ape.stamps_ns, run.t0_ns), errors_cm),
                    color=run.colour, linewidth=0.9, label=f"{run.label}: APE")
        else:
            ax.text(0.5, 0.5, "no truth: no errors", transform=ax.transAxes, ha="center")
        if run.health is not None:
            _mark_health(ax, run.health, run.t0_ns, run.t_offset_s, top)
        ax.set_ylim(0.0, top)
        ax.set_ylabel("APE (cm)")
        ax.grid(True, linewidth=0.3, alpha=0.5)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=7, ncol=3, framealpha=0.8)
    axes[-1, 0].set_xlabel("time since the start of the truth (s)")
    return figure


def states_time_figure(runs: Sequence[RunSeries]) -> Figure:
    """x, y and heading against time: truth in black, each estimate in its colour."""
    _use_agg()
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True, constrained_layout=True)
    drawn: set[tuple[int, int]] = set()
    # Centre the heading axis on the mean truth heading: a docking run hovers near 180 deg,
    # where a [-180, 180) axis would tear the curve apart.
    first = next((r.truth for r in runs if r.truth is not None), runs[0].estimate if runs
                 else None)
    centre = _circular_mean_deg(_heading_deg(first)) if first is not None else 0.0
    centre = 45.0 * round(centre / 45.0)
    for run in runs:
        # Runs on the same bag share a truth: draw each distinct one once.
        key = (int(run.truth.stamps_ns[0]), len(run.truth)) if run.truth is not None else None
        if run.truth is not None and key is not None and key not in drawn:
            t = _seconds(run.truth.stamps_ns, run.t0_ns)
            style = "-" if not drawn else "--"
            label = "truth" if not drawn else f"truth ({run.label})"
            for k, values in enumerate((run.truth.positions_xyz[:, 0],
                                        run.truth.positions_xyz[:, 1])):
                axes[k].plot(t, values, color=TRUTH_COLOUR, linewidth=1.4, linestyle=style,
                             label=label)
            axes[2].plot(*_break_wraps(t, _centred_deg(_heading_deg(run.truth), centre)),
                         color=TRUTH_COLOUR,
                         linewidth=1.4, linestyle=style, label=label)
            drawn.add(key)
        t = _seconds(run.estimate.stamps_ns + np.int64(round(run.t_offset_s * 1e9)), run.t0_ns)
        for k, values in enumerate((run.estimate.positions_xyz[:, 0],
                                    run.estimate.positions_xyz[:, 1])):
            axes[k].plot(*_break_gaps(t, values), color=run.colour, linewidth=0.9,
                         label=run.label, alpha=0.9)
        axes[2].plot(*_break_wraps(*_break_gaps(t, _centred_deg(_heading_deg(run.estimate),
                                                                 centre))),
                     color=run.colour,
                     linewidth=0.9, label=run.label, alpha=0.9)
    if first is not None and drawn:
        # Scale x and y to the truth: a diverged estimate leaves the panel, not the truth.
        for k in (0, 1):
            values = first.positions_xyz[:, k]
            span = max(float(np.ptp(values)), 0.5)
            axes[k].set_ylim(float(values.min()) - 0.25 * span,
                             float(values.max()) + 0.25 * span)
    axes[0].set_ylabel("x (m)")
    axes[1].set_ylabel("y (m)")
    axes[2].set_ylabel("heading (deg, CCW from +x)")
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    # The axis runs continuously through +-180 deg; its labels are wrapped headings.
    axes[2].yaxis.set_major_locator(MaxNLocator(nbins=7, steps=[1, 2, 4.5, 5, 9, 10]))
    axes[2].yaxis.set_major_formatter(FuncFormatter(
        lambda value, _: f"{(value + 180.0) % 360.0 - 180.0:.0f}"))
    axes[2].set_xlabel("time since the start of the truth (s)")
    for ax in axes:
        ax.grid(True, linewidth=0.3, alpha=0.5)
    axes[0].legend(loc="upper right", fontsize=7, ncol=4, framealpha=0.8)
    return figure


def error_histogram_figure(runs: Sequence[RunSeries]) -> Figure:
    """Histogram of the APE translation per run (step outlines, shared bins, cm)."""
    _use_agg()
    import matplotlib.pyplot as plt

    figure, ax = plt.subplots(figsize=(7.5, 4.0), constrained_layout=True)
    errors = [(r, r.ape.translation_m * 100.0) for r in runs if r.ape is not None and len(r.ape)]
    if errors:
        top = max(float(np.percentile(e, 99.5)) for _, e in errors)
        bins = np.linspace(0.0, max(top, 0.5), 41)
        for run, e in errors:
            clipped = np.clip(e, 0.0, bins[-1])
            ax.hist(clipped, bins=bins.tolist(), histtype="step", linewidth=1.5, color=run.colour,
                    label=f"{run.label} (n = {len(e)})")
        ax.legend(fontsize=8)
    ax.set_xlabel("APE translation (cm; the last bin holds everything larger)")
    ax.set_yscale("log")
    ax.set_ylabel("poses (log scale)")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    return figure


def evaluation_figure(run: RunSeries, world: WorldConfig | None = None) -> Figure:
    """A two-panel summary for `berth evaluate --plot`: plan view and error against time."""
    _use_agg()
    import matplotlib.pyplot as plt

    figure, (plan, timeline) = plt.subplots(
        1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1, 1.6]},
        constrained_layout=True)
    if world is not None:
        draw_world(plan, world)
    if run.truth is not None:
        plan.plot(run.truth.positions_xyz[:, 0], run.truth.positions_xyz[:, 1],
                  color=TRUTH_COLOUR, linewidth=1.0, label="truth")
    if run.matched_estimate is not None and run.ape is not None:
        p = run.matched_estimate.positions_xyz
        points = plan.scatter(p[:, 0], p[:, 1], c=run.ape.translation_m * 100.0, s=7,
                              cmap=_ERROR_CMAP, norm=_error_norm(error_scale_cm([run])),
                              linewidths=0, label="estimate")
        figure.colorbar(points, ax=plan, shrink=0.8, extend="max").set_label(
            "APE translation (cm)")
        timeline.plot(_seconds(run.ape.stamps_ns, run.t0_ns), run.ape.translation_m * 100.0,
                      color=run.colour, linewidth=0.9)
    _apply_plan_limits(plan, plan_limits(world, [run.truth] if run.truth else [run.estimate]),
                       run.estimate.positions_xyz[:, :2])
    plan.legend(loc="lower right", fontsize=7)
    plan.set_title(run.label)
    timeline.set_xlabel("time since the start of the truth (s)")
    timeline.set_ylabel("APE translation (cm)")
    timeline.grid(True, linewidth=0.3, alpha=0.5)
    return figure
