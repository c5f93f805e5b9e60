"""Ground-truth comparison reports and the inputs they read.

`build_report(run_dirs, out_html)` turns replay output directories (format in
`tools.report.rundir`) into one self-contained HTML page plus PNGs; `load_trajectory`
reads a TUM file or a bag topic for `berth evaluate`.
"""

from tools.report.build import ScoredRun, build_report, score_run, score_runs, write_report
from tools.report.errors import ReportError
from tools.report.rundir import Health, RunDir, read_run_dir, write_run_dir
from tools.report.screenshot import screenshot_html
from tools.report.trajectories import load_trajectory

__all__ = [
    "Health",
    "ReportError",
    "RunDir",
    "ScoredRun",
    "build_report",
    "load_trajectory",
    "read_run_dir",
    "score_run",
    "score_runs",
    "screenshot_html",
    "write_report",
    "write_run_dir",
]
