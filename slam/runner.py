"""Drive an estimator over a synthetic run and score it against truth (tests, bench)."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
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

    Args:
        trajectory: estimated base_link in map.
        run: the synthetic run it came from.
        skip_s: ignore the first seconds (initial convergence), s.
    """
    truth = {t.stamp_ns: t.T_map_base for t in run.truth}
    t0 = run.truth[0].stamp_ns
    stamps, trans, rot, heading = [], [], [], []
    for i, stamp in enumerate(trajectory.stamps_ns):
        T_true = truth.get(int(stamp))
        if T_true is None or (stamp - t0) * 1e-9 < skip_s:
            continue
        T = trajectory.pose(i)
        stamps.append(float(stamp))
        trans.append(float(np.linalg.norm(T.translation() - T_true.translation())))
        rot.append(float(np.degrees(np.linalg.norm(
            gtsam.Rot3.Logmap(T.rotation().between(T_true.rotation()))))))
        d_heading = np.arctan2(np.sin(T.rotation().yaw() - T_true.rotation().yaw()),
                               np.cos(T.rotation().yaw() - T_true.rotation().yaw()))
        heading.append(float(abs(np.degrees(d_heading))))
    return RunErrors(np.array(stamps), np.array(trans), np.array(rot), np.array(heading))
