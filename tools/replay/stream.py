"""Stream `berth replay`'s estimate.tum and health.csv to disk as the run goes.

Each line is flushed when written (line buffering: far more often than once a second,
at ~30 frames/s a few hundred bytes each), so a run killed with SIGKILL leaves files
that `read_tum` / `read_health_csv` parse, holding every frame but the one being
processed. A run that ends (normally or on SIGINT/SIGTERM) replaces both atomically
with the estimator's final output; a run that fails removes them, so an error leaves
no half-written output.
"""

from __future__ import annotations

from contextlib import suppress
from pathlib import Path
from types import TracebackType
from typing import IO

from slam import RejectReason
from slam.health import UpdateReport
from slam.trajectory import TUM_HEADER, tum_row
from tags.frames import quat_xyzw_from_rot
from tools.report.rundir import HEALTH_COLUMNS, health_row

__all__ = ["RunStream"]

ESTIMATE_NAME = "estimate.tum"
HEALTH_NAME = "health.csv"


class RunStream:
    """Append one estimator's per-frame estimate and health rows (context manager)."""

    def __init__(self, out_dir: Path) -> None:
        """Prepare to stream into `out_dir` (created on `open`)."""
        self.out_dir = out_dir
        self._estimate: IO[str] | None = None
        self._health: IO[str] | None = None
        self._last_stamp_ns: int | None = None
        self._made: list[Path] = []
        self.rows = 0

    def open(self) -> None:
        """Create the folder and start both files with their headers."""
        # The folders made here, innermost first: a failed run removes them again.
        self._made = [p for p in (self.out_dir, *self.out_dir.parents) if not p.exists()]
        self.out_dir.mkdir(parents=True, exist_ok=True)
        # buffering=1: line buffered, one write(2) per row, so a kill never splits a row.
        self._estimate = (self.out_dir / ESTIMATE_NAME).open("w", encoding="utf-8",
                                                             buffering=1)
        self._health = (self.out_dir / HEALTH_NAME).open("w", encoding="utf-8", buffering=1)
        self._estimate.write(TUM_HEADER + "\n")
        self._health.write(",".join(HEALTH_COLUMNS) + "\n")

    def write(self, report: UpdateReport) -> None:
        """Append the frame's health row, and its estimate when it has a newer one."""
        if self._estimate is None or self._health is None:
            return
        flip = dict(report.rejected).get(RejectReason.FLIP_BRANCH, 0)
        self._health.write(health_row(report.stamp_ns * 1e-9, int(report.accepted),
                                      int(report.rejected_total), int(flip),
                                      bool(report.lost), float(report.update_ms),
                                      bool(report.reinitialised)) + "\n")
        estimate = report.estimate
        if estimate is None:
            return
        # read_tum wants strictly increasing stamps: a repeated stamp keeps the first pose.
        if self._last_stamp_ns is not None and estimate.stamp_ns <= self._last_stamp_ns:
            return
        pose = estimate.T_map_base
        self._estimate.write(tum_row(estimate.stamp_ns, pose.translation(),
                                     quat_xyzw_from_rot(pose.rotation().matrix())) + "\n")
        self._last_stamp_ns = estimate.stamp_ns
        self.rows += 1

    def close(self) -> None:
        """Close both files, keeping them (the final atomic write replaces them)."""
        for handle in (self._estimate, self._health):
            if handle is not None:
                handle.close()
        self._estimate = self._health = None

    def discard(self) -> None:
        """Close and remove both files if still streaming (the run failed)."""
        if self._estimate is None:
            return  # closed already: the final files are in place, keep them
        self.close()
        for name in (ESTIMATE_NAME, HEALTH_NAME):
            with suppress(OSError):
                (self.out_dir / name).unlink()
        for folder in self._made:
            with suppress(OSError):  # not empty: another output is in it, keep it
                folder.rmdir()

    def __enter__(self) -> RunStream:
        """Open the files."""
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close; on an error remove the partial files (a forced stop keeps them)."""
        if exc_type is None or issubclass(exc_type, KeyboardInterrupt):
            self.close()
        else:
            self.discard()
