"""The report's HTML: one self-contained page (inline CSS, images as data URIs)."""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from slam.metrics import ErrorStats
from tools.report.rundir import bag_names

if TYPE_CHECKING:
    from tools.report.build import ScoredRun

__all__ = ["RunRow", "render_page"]

_STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1250px; color: #222; line-height: 1.4; padding: 0 1em; }
h1 { margin-bottom: 0.1em; } h2 { margin-top: 1.6em; border-bottom: 1px solid #ddd; }
.sub { color: #666; margin-top: 0; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f3f5f7; } td.l, th.l { text-align: left; white-space: nowrap; }
.swatch { display: inline-block; width: 0.8em; height: 0.8em; border-radius: 2px;
          margin-right: 0.4em; vertical-align: middle; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.9em; }
.notes { background: #fff8e5; border-left: 4px solid #f0b400; padding: 0.4em 1em; }
.defs { font-size: 0.9em; color: #333; }
"""

_DEFINITIONS = """
<ul class="defs">
<li><b>APE</b> (absolute pose error), evo's definition: translation ||t<sub>est</sub> −
t<sub>ref</sub>|| and rotation angle of R<sub>ref</sub><sup>T</sup> R<sub>est</sub>, after the
alignment named in the table (berth's default is none: the tag map defines the frame).</li>
<li><b>Association</b>: the truth is interpolated (linear position, slerp rotation) at every
estimate stamp, never across truth gaps longer than 0.2 s and never extrapolated
(evo instead takes the nearest truth pose within 10 ms).</li>
<li><b>Heading error</b>: |wrap(ψ<sub>est</sub> − ψ<sub>ref</sub>)| with ψ the heading of
the body x axis in the map plane (the yaw part of the APE rotation, which also holds roll and
pitch).</li>
<li><b>RPE</b> (relative pose error), evo's convention: E = (Q<sub>i</sub><sup>−1</sup>
Q<sub>j</sub>)<sup>−1</sup> (P<sub>i</sub><sup>−1</sup> P<sub>j</sub>) for consecutive frames.</li>
<li><b>Statistics</b>: evo's seven: rmse, mean, median, std (population, ddof 0), min, max,
sse.</li>
<li><b>Worst 1 s</b>: the largest RMS of the APE translation over any 1 s window
[t<sub>k</sub>, t<sub>k</sub> + 1 s) that fits in the run: how bad the worst second (a flip
jump) was, which the whole-run RMS hides.</li>
<li><b>Max angular velocity</b>: the largest truth heading rate, heading differenced over
0.1 s (Table 3 of the thesis reports it beside the RMS path error).</li>
<li><b>Sub-trajectory errors</b> (rpg_trajectory_evaluation style): the relative error between
each pose and the first pose 10, 20 and 50 % of the truth path length further on.</li>
</ul>
"""


@dataclass(frozen=True)
class RunRow:
    """Everything the tables show about one run (plain values, already formatted-ready).

    Attributes:
        label: the run's label.
        colour: its colour.
        metrics: metrics.json as read.
        stats: "APE translation (cm)" etc. -> statistics, in display units.
        max_yaw_rate_radps: the truth's largest heading rate, rad/s (NaN if unknown).
        worst_window_cm: the worst 1 s windowed RMS, cm (NaN without truth).
        matched: matched poses (0 without truth).
        unmatched: estimate poses not scored.
        alignment: the alignment used.
        flips: flips rejected over the run (from health.csv), or None.
        segments: (length m, pairs, translation RMS cm, drift %, rotation RMS deg) rows.
        notes: one line each.
    """

    label: str
    colour: str
    metrics: Mapping[str, Any]
    stats: Mapping[str, ErrorStats]
    max_yaw_rate_radps: float
    worst_window_cm: float
    matched: int
    unmatched: int
    alignment: str
    flips: int | None
    segments: tuple[tuple[float, int, float, float, float], ...]
    notes: tuple[str, ...]

    @classmethod
    def of(cls, scored: ScoredRun, max_yaw_rate_radps: float) -> RunRow:
        """Collect the table values of a scored run."""
        ev = scored.evaluation
        stats: dict[str, ErrorStats] = {}
        segments: tuple[tuple[float, int, float, float, float], ...] = ()
        if ev is not None:
            stats["APE translation (cm)"] = ev.ape.translation.scaled(100.0)
            stats["APE rotation (deg)"] = ev.ape.rotation
            if ev.ape.heading is not None:
                stats["Heading error (deg)"] = ev.ape.heading
            if ev.rpe is not None:
                stats["RPE translation (cm)"] = ev.rpe.translation.scaled(100.0)
                stats["RPE rotation (deg)"] = ev.rpe.rotation
            segments = tuple((s.length_m, s.pairs, s.translation_m.rmse * 100.0,
                              s.translation_percent.rmse, s.rotation_deg.rmse)
                             for s in ev.segments)
        health = scored.run.health
        return cls(
            label=scored.label, colour=scored.colour, metrics=scored.run.metrics, stats=stats,
            max_yaw_rate_radps=max_yaw_rate_radps,
            worst_window_cm=math.nan if ev is None else ev.max_error_1s_window_m * 100.0,
            matched=0 if ev is None else ev.matched_poses,
            unmatched=0 if ev is None else ev.association.unmatched,
            alignment="" if ev is None else ev.alignment.value,
            flips=None if health is None else int(health.rejected_flip.sum()),
            segments=segments, notes=scored.notes)


def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _num(value: Any, digits: int = 2) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:d}"
    try:
        number = float(value)
    except (TypeError, ValueError):
        return _esc(value)
    if not math.isfinite(number):
        return "–"
    return f"{number:.{digits}f}"


def _run_cell(row: RunRow) -> str:
    return (f'<td class="l"><span class="swatch" style="background:{_esc(row.colour)}">'
            f"</span>{_esc(row.label)}</td>")


def _best(values: Sequence[float]) -> int | None:
    finite = [(v, k) for k, v in enumerate(values) if math.isfinite(v)]
    return min(finite)[1] if len(finite) > 1 else None


def _table3(rows: Sequence[RunRow]) -> str:
    head = ("<tr><th class='l'>Run</th><th>Max angular velocity (rad/s)</th>"
            "<th>Path error RMS (cm)</th><th>Path error max (cm)</th><th>Worst 1 s RMS (cm)</th>"
            "<th>Heading error RMS (deg)</th><th>Matched poses</th><th>Flips rejected</th>"
            "<th class='l'>Alignment</th></tr>")
    nan = math.nan
    columns = {
        "rms": [r.stats["APE translation (cm)"].rmse if "APE translation (cm)" in r.stats
                else nan for r in rows],
        "max": [r.stats["APE translation (cm)"].max if "APE translation (cm)" in r.stats
                else nan for r in rows],
        "window": [r.worst_window_cm for r in rows],
        "rot": [r.stats["Heading error (deg)"].rmse if "Heading error (deg)" in r.stats
                else nan for r in rows],
    }
    best = {name: _best(values) for name, values in columns.items()}

    def cell(name: str, k: int) -> str:
        text = _num(columns[name][k])
        return f"<td><b>{text}</b></td>" if best[name] == k else f"<td>{text}</td>"

    body = []
    for k, row in enumerate(rows):
        body.append(
            f"<tr>{_run_cell(row)}<td>{_num(row.max_yaw_rate_radps)}</td>"
            f"{cell('rms', k)}{cell('max', k)}{cell('window', k)}{cell('rot', k)}"
            f"<td>{row.matched}</td><td>{_num(row.flips)}</td>"
            f"<td class='l'>{_esc(row.alignment)}</td></tr>")
    return f"<table id='table3'>{head}{''.join(body)}</table>"


def _stats_table(rows: Sequence[RunRow]) -> str:
    head = "<tr><th class='l'>Run</th><th class='l'>Error</th>" + "".join(
        f"<th>{k}</th>" for k in _STAT_KEYS) + "</tr>"
    body = []
    for row in rows:
        for name, stats in row.stats.items():
            values = stats.as_dict()
            digits = 3
            body.append(f"<tr>{_run_cell(row)}<td class='l'>{_esc(name)}</td>" + "".join(
                f"<td>{_num(values[k], digits)}</td>" for k in _STAT_KEYS) + "</tr>")
    return (f"<table id='stats'>{head}{''.join(body)}</table>"
            "<p class='sub'>sse is in the unit squared (cm² or deg²).</p>")


_DETAIL_KEYS = (("estimator", "estimator"), ("mode", "mode"), ("bag", "bag"),
                ("truth", "scored against"),
                ("frames", "frames"), ("imu_samples", "IMU samples"),
                ("tag_observations", "tag observations"),
                ("observations_rejected", "observations rejected"),
                ("duration_s", "duration (s)"), ("wall_s", "wall time (s)"),
                ("realtime_factor", "realtime factor"))


def _truth_name(source: str) -> str:
    """The reference's folder and file, or bag and topic (metrics.json `truth`)."""
    if source.endswith(".tum"):
        return "/".join(Path(source).parts[-2:])
    bag, _, topic = source.rpartition(":/")
    return f"{Path(bag).name}:/{topic}" if bag else source


def _details_table(rows: Sequence[RunRow]) -> str:
    head = ("<tr><th class='l'>Run</th>" + "".join(f"<th>{_esc(t)}</th>" for _, t in _DETAIL_KEYS)
            + "<th>update median / p99 / max (ms)</th></tr>")
    body = []
    for row in rows:
        cells = []
        for key, _ in _DETAIL_KEYS:
            value = row.metrics.get(key)
            if key == "bag":
                value = ", ".join(Path(name).name for name in bag_names(row.metrics)) or None
            elif key == "truth" and isinstance(value, str) and value:
                value = _truth_name(value)
            cells.append(f"<td class='l'>{_esc(value)}</td>" if isinstance(value, str)
                         else f"<td>{_num(value)}</td>")
        update = row.metrics.get("update_ms")
        update_text = "–"
        if isinstance(update, Mapping):
            update_text = " / ".join(_num(update.get(k)) for k in ("median", "p99", "max"))
        body.append(f"<tr>{_run_cell(row)}{''.join(cells)}<td>{update_text}</td></tr>")
    return f"<table id='details'>{head}{''.join(body)}</table>"


def _segments_table(rows: Sequence[RunRow]) -> str:
    head = ("<tr><th class='l'>Run</th><th>length (m)</th><th>sub-trajectories</th>"
            "<th>translation RMS (cm)</th><th>drift RMS (% of length)</th>"
            "<th>rotation RMS (deg)</th></tr>")
    body = [f"<tr>{_run_cell(row)}<td>{_num(length)}</td><td>{pairs}</td><td>{_num(t_cm)}</td>"
            f"<td>{_num(pct)}</td><td>{_num(rot, 3)}</td></tr>"
            for row in rows for (length, pairs, t_cm, pct, rot) in row.segments]
    if not body:
        return "<p>No run has truth long enough for sub-trajectory errors.</p>"
    return f"<table id='segments'>{head}{''.join(body)}</table>"


def _figure(uri: str, alt: str, caption: str) -> str:
    return (f"<figure><img src='{uri}' alt='{_esc(alt)}'>"
            f"<figcaption>{caption}</figcaption></figure>")


def render_page(rows: Sequence[RunRow], images: Mapping[str, str], notes: Sequence[str],
                generated: str) -> str:
    """Return the report page.

    Args:
        rows: one per run, in display order.
        images: figure name (plan, error_time, states, histogram) -> data URI.
        notes: report-wide notes (e.g. no world).
        generated: the generation time shown in the header.

    Returns:
        The HTML document.
    """
    bags = sorted({Path(name).name for r in rows for name in bag_names(r.metrics)})
    subtitle = (f"{len(rows)} run{'s' if len(rows) != 1 else ''}"
                + (f" on {', '.join(_esc(b) for b in bags)}" if bags else "")
                + f" · generated {_esc(generated)}")
    all_notes = [*notes] + [f"{row.label}: {n}" for row in rows for n in row.notes]
    notes_html = ("<div class='notes'><b>Notes</b><ul>" + "".join(
        f"<li>{_esc(n)}</li>" for n in all_notes) + "</ul></div>") if all_notes else ""
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>berth report</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>berth localization report</h1>",
        f"<p class='sub'>{subtitle}</p>",
        notes_html,
        "<h2>Path localization errors</h2>",
        "<p>In the style of the thesis's Table 3 (RMS and maximum position error against "
        "the drone truth, cm).</p>",
        _table3(rows),
        "<p class='sub'>Bold: the best run in each column. For scale, the thesis's "
        "ar_track_alvar localization reached 11.07 to 53.0 cm RMS path error (its Table 3, "
        "controller gain K<sub>1</sub> from 2.5 to 100).</p>",
        _figure(images["plan"], "plan view",
                "Plan view of the pool, dock and tags (tag ids beside them): truth in black, "
                "estimates coloured by their APE translation on one shared scale."),
        _figure(images["error_time"], "error against time",
                "APE translation against time. Grey ticks: frames with a rejected "
                "observation; red triangles: a flipped tag solution was rejected; pink "
                "bands: the estimator reported itself lost."),
        _figure(images["states"], "x, y and heading against time",
                "x, y and heading against time: truth in black, estimates in their colours."),
        _figure(images["histogram"], "error histogram",
                "Distribution of the APE translation per run."),
        "<h2>Statistics</h2>",
        _stats_table(rows),
        "<h2>Sub-trajectory errors</h2>",
        _segments_table(rows),
        "<h2>Runs</h2>",
        _details_table(rows),
        "<h2>Definitions</h2>",
        _DEFINITIONS,
        "</body></html>",
    ]
    return "\n".join(parts)
