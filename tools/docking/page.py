"""The Monte Carlo's HTML page: the summary table and a plan view of starts by outcome."""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Sequence
from typing import Any

from planning.world import WorldConfig

__all__ = ["plan_view_png", "render_page"]


def plan_view_png(world: WorldConfig, runs: Sequence[dict[str, Any]]) -> bytes:
    """Return a PNG of the pool with every start as an arrow coloured by its outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tools.cli.dock_sim import plot_world

    fig, ax = plt.subplots(figsize=(5, 8))
    plot_world(ax, world)
    for run in runs:
        x, y, heading = run["start"]
        colour = "tab:green" if run.get("success") else (
            "tab:orange" if run.get("docked") else "tab:red")
        ax.arrow(x, y, 0.12 * math.cos(heading), 0.12 * math.sin(heading), head_width=0.05,
                 color=colour, length_includes_head=True)
    ax.plot([], [], color="tab:green", label="docked (all criteria)")
    ax.plot([], [], color="tab:orange", label="reached berth, failed a criterion")
    ax.plot([], [], color="tab:red", label="did not reach")
    ax.legend(loc="upper right", fontsize=7)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()


def render_page(summary: dict[str, Any], png: bytes, command: str) -> str:
    """Return a self-contained HTML page (PNG embedded) for a Monte Carlo summary."""
    rows = []
    for key in ("final_position_error_m", "final_heading_error_deg", "arrival_speed_mps",
                "cross_track_rmse_m", "time_to_dock_s"):
        stats = summary[key]
        cells = "".join(f"<td>{'-' if stats[s] is None else f'{stats[s]:.3f}'}</td>"
                        for s in ("median", "p95", "max"))
        rows.append(f"<tr><th>{key}</th>{cells}</tr>")
    causes = "".join(f"<li>{html.escape(k)}: {v}</li>" for k, v in summary["causes"].items())
    encoded = base64.b64encode(png).decode("ascii")
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>berth dock-mc</title>
<style>body{{font-family:sans-serif;margin:2em}}td,th{{padding:2px 8px;text-align:right}}</style>
</head><body><h1>Closed-loop docking Monte Carlo</h1>
<p><code>{html.escape(command)}</code></p>
<p>estimator <b>{html.escape(str(summary['estimator']))}</b>: {summary['docked']} of
{summary['starts']} docked ({100 * summary['success_rate']:.1f} %), wall contacts in
{summary['wall_contacts']} runs.</p>
<table><tr><th>over docked runs</th><th>median</th><th>p95</th><th>max</th></tr>
{''.join(rows)}</table><h2>Failure causes</h2><ul>{causes}</ul>
<h2>Starts by outcome</h2><img alt="plan view" src="data:image/png;base64,{encoded}">
<details><summary>summary JSON</summary><pre>{html.escape(json.dumps(summary, indent=1))}</pre>
</details></body></html>
"""
