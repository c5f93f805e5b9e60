"""The sweep's HTML summary: success rate per group, error distribution, failed items."""

from __future__ import annotations

import html
from collections.abc import Iterable
from typing import Any

import numpy as np

__all__ = ["render_summary", "render_tune", "summarize"]


def _group(record: dict[str, Any]) -> str:
    item = record["item"]
    if item["kind"] == "docking":
        return f"{item['estimator']}, drift <= {item['max_drift_mps']:g} m/s"
    return ", ".join(f"{k}={v}" for k, v in sorted(item["settings"].items()))


def _error(record: dict[str, Any]) -> float | None:
    result = record.get("result") or {}
    if record["item"]["kind"] == "docking":
        value = result.get("final_position_error_m") if result.get("success") else None
    else:
        ape = result.get("ape_translation_m")
        value = ape.get("rmse") if isinstance(ape, dict) else None
    return None if value is None else float(value)


def _success(record: dict[str, Any]) -> bool:
    if record["status"] != "done":
        return False
    if record["item"]["kind"] == "docking":
        return bool(record["result"].get("success"))
    return _error(record) is not None


def summarize(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Return one row per group (estimator x drift, or replay setting) of the records."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault(_group(record), []).append(record)
    rows = []
    for name, members in sorted(groups.items()):
        errors = [e for e in (_error(r) for r in members) if e is not None]
        data = np.asarray(errors, dtype=float)
        rows.append({
            "group": name, "items": len(members),
            "failed": sum(1 for r in members if r["status"] != "done"),
            "success": sum(1 for r in members if _success(r)),
            "error_m": None if not errors else {
                "median": float(np.median(data)), "p95": float(np.percentile(data, 95)),
                "max": float(np.max(data))}})
    return rows


def render_summary(records: list[dict[str, Any]], command: str) -> str:
    """Return a self-contained HTML page summarising a sweep's results."""
    kind = records[0]["item"]["kind"] if records else "docking"
    measure = ("docked (all criteria); final position error of docked runs"
               if kind == "docking" else "scored; APE translation RMSE")
    rows = []
    for row in summarize(records):
        stats = row["error_m"] or {}
        cells = "".join(f"<td>{stats[s] * 100:.2f}</td>" if s in stats else "<td>-</td>"
                        for s in ("median", "p95", "max"))
        rate = 100 * row["success"] / row["items"] if row["items"] else 0.0
        rows.append(f"<tr><th>{html.escape(row['group'])}</th><td>{row['items']}</td>"
                    f"<td>{row['success']} ({rate:.0f} %)</td><td>{row['failed']}</td>"
                    f"{cells}</tr>")
    causes: dict[str, int] = {}
    for record in records:
        cause = (record.get("result") or {}).get("failure_cause")
        if record["status"] == "done" and cause:
            causes[str(cause).split(" at ")[0]] = causes.get(str(cause).split(" at ")[0], 0) + 1
    cause_list = "".join(f"<li>{html.escape(k)}: {v}</li>" for k, v in sorted(causes.items()))
    failures = "".join(f"<li><code>{html.escape(r['key'])}</code>: "
                       f"{html.escape(str(r.get('error')))}</li>"
                       for r in records if r["status"] != "done")
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>berth sweep</title>
<style>body{{font-family:sans-serif;margin:2em}}td,th{{padding:2px 8px;text-align:right}}</style>
</head><body><h1>Sweep ({html.escape(kind)})</h1>
<p><code>{html.escape(command)}</code></p>
<p>Success: {html.escape(measure)}, cm.</p>
<table><tr><th>group</th><th>items</th><th>success</th><th>failed</th>
<th>median cm</th><th>p95 cm</th><th>max cm</th></tr>
{''.join(rows)}</table>
<h2>Why runs did not dock</h2><ul>{cause_list or '<li>-</li>'}</ul>
<h2>Failed items (raised twice)</h2><ul>{failures or '<li>none</li>'}</ul></body></html>
"""


def render_tune(rows: list[dict[str, Any]], front: list[str], command: str,
                plot_png_b64: str | None) -> str:
    """Return a self-contained HTML page of a tune: the Pareto plot and every row."""
    def cell(value: Any, scale: float = 1.0, digits: int = 2) -> str:
        return "-" if value is None else f"{value * scale:.{digits}f}"

    body = []
    for row in sorted(rows, key=lambda r: (-r["success_rate"], r["median_error_m"] or 1e9)):
        gains = row["gains"]
        text = (", ".join(f"{k}={v:.4g}" for k, v in gains.items()) if isinstance(gains, dict)
                else "K=" + ",".join(f"{g:g}" for g in gains))
        mark = " *" if row["name"] in front else ""
        body.append(f"<tr><th>{html.escape(row['name'])}{mark}</th>"
                    f"<td>{html.escape(row['controller'])}</td>"
                    f"<td>{row['docked']}/{row['runs']}</td>"
                    f"<td>{cell(row['median_error_m'], 100)}</td>"
                    f"<td>{cell(row['median_time_s'], 1, 1)}</td>"
                    f"<td style='text-align:left'>{html.escape(text)}</td></tr>")
    plot = (f'<img alt="Pareto front" src="data:image/png;base64,{plot_png_b64}">'
            if plot_png_b64 else "")
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>berth tune</title>
<style>body{{font-family:sans-serif;margin:2em}}td,th{{padding:2px 8px;text-align:right}}</style>
</head><body><h1>Gain tuning</h1>
<p><code>{html.escape(command)}</code></p>
<p>Every row flies the same starts. * = on the Pareto front (success rate up, median final
position error of all runs down). "thesis" is the thesis's path-following law with its
hand-tuned gains; "dock-defaults" is berth's dock controller as shipped.</p>
{plot}
<table><tr><th>row</th><th>controller</th><th>docked</th><th>median error cm</th>
<th>median time to dock s</th><th>gains</th></tr>
{''.join(body)}</table></body></html>
"""
