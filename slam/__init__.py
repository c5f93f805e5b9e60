"""slam: berth's estimators (factor graph, EKF and PnP baselines), their health records,
tag-map estimation, and trajectory metrics.

    config = EstimatorConfig(layout=..., camera=..., rig=...)
    estimator = make_estimator("fg", config)   # or ESTIMATORS["fg"](config)
    estimator.add_imu(sample); report = estimator.add_tags(stamp_ns, observations)
    estimator.latest(); trajectory = estimator.finish(); estimator.history

Design (`fg`, slam.graph): per camera frame a keyframe (X = T_map_base, V, B) on an
fixed-lag iSAM2 (slam.smoother, lag 3 s, the newest keyframe at the root of the Bayes
tree), CombinedImuFactor between keyframes, and only native factors on the per-frame path:
- corners: GenericProjectionFactorCal3Fisheye/Cal3DS2 (or Cal3_S2 on undistorted
  corners for lenses Cal3DS2 cannot hold) with body_P_sensor = T_base_cam, on per-frame
  corner landmarks pinned by 0.1 mm priors (leaves, eliminated at once: half the cost of
  landmarks shared across the window), marginalized 0.3 s after their frame;
- pose: PriorFactorPose3 from the IPPE branch that passes a chi-square gate against the
  IMU prediction, noise from range / tag size and obliquity; an ambiguous tag whose two
  branches both pass is dropped; pose-only (ar_track_alvar) tags also get the mirrored
  branch re-solved from their synthesized corners, so a flip is corrected, not dropped;
  an ar_track_alvar bundle jump (most tags rejected, all agreeing on one wrong pose) is
  tracked as a second hypothesis and tags that fit it are held back while it lasts;
  a start on a bundle frame is held (slam.start_hold) until the frames' rotations
  turn with the gyro for `start_hold_s` (a jump's do not), then replayed;
- all tag factors in a robust kernel (Cauchy by default);
- a platform prior (slam.platform; water or ground: z, roll, pitch at boat.yaml's
  base_height_m, optionally against an estimated surface height; free: none),
  optional GPS, optional drone-truth priors in alternating segments (held-out
  scoring), a zero-velocity prior only while lost.
SMOOTHER mode writes each state out as it leaves the window (bounded memory) or, with
`smoother_batch`, re-optimises the whole run in batch at `finish`.
"""

from slam.config import EstimatorConfig, GpsOrigin, Mode, Platform, RobustKernel, TagFactorKind
from slam.estimator import ESTIMATORS, Estimator, make_estimator
from slam.health import EstimatorHistory, RejectReason, UpdateReport

__all__ = [
    "ESTIMATORS",
    "Estimator",
    "EstimatorConfig",
    "EstimatorHistory",
    "GpsOrigin",
    "Mode",
    "Platform",
    "RejectReason",
    "RobustKernel",
    "TagFactorKind",
    "UpdateReport",
    "make_estimator",
]
