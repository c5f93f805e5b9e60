"""Drive an estimator over a synthetic run and score it against truth (tests, bench)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.estimator import Estimator
from slam.synthetic import SyntheticRun
from slam.trajectory import Trajectory
from tags.types import FloatArray, ImuSample

__all__ = ["RunErrors", "feed_run", "score_against_truth"]


def feed_run(estimator: Estimator, run: SyntheticRun) -> Trajectory:
    """Feed every event of a run in time order and return `estimator.finish()`."""
    for stamp_ns, event in run.events():
        if isinstance(event, ImuSample):
            estimator.add_imu(event)
        else:
            estimator.add_tags(stamp_ns, event)
    return estimator.finish()


@dataclass(frozen=True)
class RunErrors:
    """Per-pose errors of a trajectory against truth at the same stamps.

    Attributes:
        stamps_ns: matched stamps.
        translation_m: position error norms, m.
        rotation_deg: rotation error angles, deg.
        heading_deg: absolute heading errors, deg.
    """

    stamps_ns: FloatArray
    translation_m: FloatArray
    rotation_deg: FloatArray
    heading_deg: FloatArray

    def rmse_m(self) -> float:
        """Position RMSE, m."""
        return float(np.sqrt(np.mean(self.translation_m**2)))

    def max_m(self) -> float:
        """Largest position error, m."""
        return float(np.max(self.translation_m))

    def rotation_rmse_deg(self) -> float:
        """Rotation RMSE, deg."""
        return float(np.sqrt(np.mean(self.rotation_deg**2)))

    def heading_rmse_deg(self) -> float:
        """Heading RMSE, deg."""
        return float(np.sqrt(np.mean(self.heading_deg**2)))

    def max_window_rms_m(self, window_s: float = 1.0) -> float:
        """Largest RMS position error over any window of `window_s` (slam.metrics), m."""
        from slam.metrics import max_window_rms

        return max_window_rms(self.stamps_ns.astype(np.int64), self.translation_m, window_s)


def score_against_truth(trajectory: Trajectory, run: SyntheticRun,
                        skip_s: float = 0.0) -> RunErrors:
    """Compare a trajectory with the run's truth at identical stamps (no alignment).

    The errors are `slam.metrics.absolute_pose_errors` (evo's definitions); only the
    poses whose stamps the truth has exactly are scored.

    Args:
        trajectory: estimated base_link in map.
        run: the synthetic run it came from.
        skip_s: ignore the first seconds (initial convergence), s.
    """
    from slam.metrics import absolute_pose_errors

    truth = {t.stamp_ns: t.T_map_base for t in run.truth}
    t0 = run.truth[0].stamp_ns
    keep = np.array([int(stamp) in truth and (stamp - t0) * 1e-9 >= skip_s
                     for stamp in trajectory.stamps_ns], dtype=bool)
    matched = trajectory.slice(keep)
    reference = Trajectory.from_poses(matched.stamps_ns,
                                      [truth[int(s)] for s in matched.stamps_ns])
    errors = absolute_pose_errors(matched, reference)
    heading = errors.heading_deg if errors.heading_deg is not None else np.full(len(errors),
                                                                                np.nan)
    return RunErrors(errors.stamps_ns.astype(np.float64), errors.translation_m,
                     errors.rotation_deg, heading)
