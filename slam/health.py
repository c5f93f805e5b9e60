"""Per-update health records: what each camera frame did to the estimate, and why."""

from __future__ import annotations

import enum
from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from tags.types import FloatArray, StateEstimate

__all__ = ["EstimatorHistory", "RejectReason", "UpdateReport"]


class RejectReason(enum.Enum):
    """Why a tag observation was not used."""

    UNKNOWN_TAG = "unknown_tag"  # not in the layout
    VIEW_ANGLE = "view_angle"  # seen too obliquely
    AMBIGUOUS = "ambiguous"  # both IPPE branches fit the prediction
    FLIP_BRANCH = "flip_branch"  # the only solution offered is the branch the prediction rules out
    MAHALANOBIS = "mahalanobis"  # innovation outside the chi-square gate
    BUNDLE_JUMP = "bundle_jump"  # fits a tracked ar_track_alvar bundle jump, not the prediction
    REPROJECTION = "reprojection"  # predicted corners too far from the measured ones
    NOT_INITIALISED = "not_initialised"  # arrived before the estimator started


@dataclass(frozen=True)
class UpdateReport:
    """What one camera frame did.

    Attributes:
        stamp_ns: frame time, ns.
        update_ms: wall time of the update, ms.
        accepted: observations used.
        rejected: (reason, count) pairs of observations not used.
        flips_corrected: accepted observations whose second IPPE branch was used.
        innovation_mean: mean normalized innovation (sigmas) of accepted observations.
        innovation_max: largest normalized innovation (sigmas) over all observations.
        lost: no tag accepted for longer than `lost_after_s`.
        covariance_diag: pose covariance diagonal (rot rad^2, trans m^2), NaN if unknown.
        estimate: the frame's estimate, None before initialisation.
        update_cpu_ms: CPU time of the update (all threads of the process), ms; unlike
            the wall time it is not inflated by other processes on a loaded machine.
        rejected_tag_ids: the id of each rejected observation (fg only; empty otherwise).
        reinitialised: the estimator restarted from the frame's own multi-tag PnP (its
            estimate had rejected consistent observations for too long).
    """

    stamp_ns: int
    update_ms: float
    accepted: int
    rejected: tuple[tuple[RejectReason, int], ...] = ()
    flips_corrected: int = 0
    innovation_mean: float = float("nan")
    innovation_max: float = float("nan")
    lost: bool = False
    covariance_diag: FloatArray = field(default_factory=lambda: np.full(6, np.nan))
    estimate: StateEstimate | None = None
    update_cpu_ms: float = float("nan")
    reinitialised: bool = False
    rejected_tag_ids: tuple[int, ...] = ()

    @property
    def rejected_total(self) -> int:
        """All rejected observations of the frame."""
        return sum(count for _, count in self.rejected)


def reasons_tuple(counter: Counter[RejectReason]) -> tuple[tuple[RejectReason, int], ...]:
    """Return a compact, sorted (reason, count) tuple of a counter."""
    return tuple(sorted(counter.items(), key=lambda item: item[0].value))


class EstimatorHistory:
    """UpdateReports of the newest frames, with whole-run summaries for reports.

    Args:
        maxlen: keep only the newest `maxlen` reports (a live run's window); the
            whole-run summaries (accepted, rejected, lost, re-initialisations) are
            running totals, so they still cover every frame. None keeps every report.
    """

    def __init__(self, maxlen: int | None = None) -> None:
        self._reports: deque[UpdateReport] = deque(maxlen=maxlen)
        self._frames = 0
        self._accepted = 0
        self._lost = 0
        self._rejected: Counter[str] = Counter()
        # Re-initialisations are rare events; a bound still holds a pathological run.
        self._reinitialised_ns: deque[int] = deque(maxlen=10_000)

    def append(self, report: UpdateReport) -> None:
        """Record one frame."""
        self._reports.append(report)
        self._frames += 1
        self._accepted += report.accepted
        self._lost += bool(report.lost)
        for reason, count in report.rejected:
            self._rejected[reason.value] += count
        if report.reinitialised:
            self._reinitialised_ns.append(report.stamp_ns)

    @property
    def frames(self) -> int:
        """Frames recorded over the whole run (the window may hold fewer)."""
        return self._frames

    def __len__(self) -> int:
        return len(self._reports)

    def __iter__(self) -> Iterator[UpdateReport]:
        return iter(self._reports)

    def __getitem__(self, index: int) -> UpdateReport:
        return self._reports[index]

    def update_ms(self) -> FloatArray:
        """Return every kept frame's update time, ms."""
        return np.array([r.update_ms for r in self._reports], dtype=float)

    def update_cpu_ms(self) -> FloatArray:
        """Return every kept frame's update CPU time, ms."""
        return np.array([r.update_cpu_ms for r in self._reports], dtype=float)

    def rejected_counts(self) -> dict[str, int]:
        """Return total rejections per reason name over the run."""
        return dict(self._rejected)

    def accepted_total(self) -> int:
        """Return the number of accepted observations over the run."""
        return self._accepted

    def reinitialisation_stamps_ns(self) -> list[int]:
        """Return the stamps of the frames that re-initialised the estimator."""
        return list(self._reinitialised_ns)

    def lost_fraction(self) -> float:
        """Return the fraction of frames flagged lost over the run."""
        if not self._frames:
            return 0.0
        return self._lost / self._frames
