"""Array aliases and the typed records that flow between berth's packages.

Every record carries `stamp_ns` (integer nanoseconds) and SI units. Poses are
`gtsam.Pose3` and their names carry the frames (`T_map_base`: base_link in map).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
"""Any float64 array."""
Vec3 = npt.NDArray[np.float64]
"""Shape (3,)."""
Mat3 = npt.NDArray[np.float64]
"""Shape (3, 3)."""
Corners = npt.NDArray[np.float64]
"""Shape (4, 2): a tag's corners in pixels, official AprilTag order (see tags.frames)."""
Image = npt.NDArray[np.uint8]
"""An image, HxW (mono) or HxWx3 (BGR)."""

Pose3 = Any
"""`gtsam.Pose3` (gtsam ships no type stubs)."""


def all_finite(*vectors: npt.ArrayLike) -> bool:
    """Return True if every value of the small vectors is finite.

    On the Python floats: per message or sample, a numpy reduction over 3 or 4 values
    costs more (~5 us) than the rest of the check.
    """
    return all(all(map(math.isfinite, np.asarray(v, dtype=float).reshape(-1).tolist()))
               for v in vectors)


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading in the IMU frame.

    Attributes:
        stamp_ns: time, ns.
        accel_mps2: specific force (includes gravity: +9.81 up when at rest), m/s^2.
        gyro_radps: angular rate, rad/s.
        orientation_xyzw: R_world_imu as a unit quaternion (x, y, z, w), where the
            driver's world is its own (gravity-aligned, often magnetic ENU); None if absent.
        orientation_covariance_rad2: 3x3 covariance of that orientation (roll, pitch,
            yaw about the world axes), rad^2; None if absent.
    """

    stamp_ns: int
    accel_mps2: Vec3
    gyro_radps: Vec3
    # The driver's own attitude (sensor_msgs/Imu orientation), None when it publishes none.
    orientation_xyzw: FloatArray | None = None
    orientation_covariance_rad2: Mat3 | None = None


@dataclass(frozen=True)
class GpsFix:
    """One GNSS fix (WGS-84).

    Attributes:
        stamp_ns: time, ns.
        latitude_deg, longitude_deg: degrees.
        altitude_m: metres above the ellipsoid.
        position_covariance_m2: 3x3 ENU covariance, m^2 (NaN where unknown).
    """

    stamp_ns: int
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    position_covariance_m2: Mat3


@dataclass(frozen=True)
class OdometryMeasurement:
    """One nav_msgs/Odometry message: a pose in the odometry's own frame and a body twist.

    Attributes:
        stamp_ns: time, ns.
        T_odom_child: pose of the child frame in the odometry frame (header.frame_id).
        pose_covariance_ros: 6x6, ROS order (x, y, z, rot x, rot y, rot z), parent frame.
        linear_mps: child-frame linear velocity, m/s.
        angular_radps: child-frame angular velocity, rad/s.
        twist_covariance_ros: 6x6, ROS order (vx, vy, vz, wx, wy, wz), child frame.
        frame_id, child_frame_id: the message's frames.
    """

    stamp_ns: int
    T_odom_child: Pose3
    pose_covariance_ros: FloatArray
    linear_mps: Vec3
    angular_radps: Vec3
    twist_covariance_ros: FloatArray
    frame_id: str = "odom"
    child_frame_id: str = "base_link"


@dataclass(frozen=True)
class TruthPose:
    """An externally measured pose of base_link in map (drone ground truth)."""

    stamp_ns: int
    T_map_base: Pose3


@dataclass(frozen=True)
class ImageFrame:
    """One camera frame; `image` is decoded lazily by the source when `encoded` is set.

    Attributes:
        stamp_ns: exposure time, ns.
        image: decoded pixels (HxW mono or HxWx3 BGR), or None if not yet decoded.
        encoded: compressed bytes (JPEG/PNG) when the source carried a CompressedImage.
        frame_id: the message's frame id.
    """

    stamp_ns: int
    image: Image | None
    encoded: bytes | None = None
    frame_id: str = ""


@dataclass(frozen=True)
class CameraInfo:
    """Camera intrinsics in ROS camera_info terms.

    Attributes:
        width, height: image size, px.
        K: 3x3 intrinsic matrix, px.
        D: distortion coefficients (length by model).
        distortion_model: `plumb_bob`, `rational_polynomial` or `equidistant`.
        frame_id: optical frame id.
    """

    width: int
    height: int
    K: Mat3
    D: FloatArray
    distortion_model: str
    frame_id: str = "csi_cam_0_optical"


@dataclass(frozen=True)
class TagCornerDetection:
    """A tag found by some detector: id and its 4 corners in pixels (official order)."""

    tag_id: int
    corners_px: Corners
    family: str = "tag36h11"
    hamming: int = 0
    decision_margin: float = float("nan")


@dataclass(frozen=True)
class TagPoseDetection:
    """A tag pose reported by a detector such as ar_track_alvar: T_cam_tag per tag."""

    tag_id: int
    T_cam_tag: Pose3
    confidence: float = float("nan")


@dataclass(frozen=True)
class TagDetections:
    """Precomputed detections for one frame, as carried in a bag.

    Exactly one of `corners` / `poses` is usually non-empty: apriltag_msgs carries
    corners, ar_track_alvar_msgs carries poses.
    """

    stamp_ns: int
    corners: tuple[TagCornerDetection, ...] = ()
    poses: tuple[TagPoseDetection, ...] = ()
    frame_id: str = ""


@dataclass(frozen=True)
class StateEstimate:
    """What the estimator hands to control and sinks: a plain record, no gtsam graph.

    Attributes:
        stamp_ns: time of the estimate, ns.
        T_map_base: pose of base_link in map.
        velocity_map_mps: base_link velocity in map, m/s.
        angular_velocity_base_radps: body rate in base_link, rad/s.
        covariance: 6x6 pose covariance (rotation then translation, gtsam's tangent order).
        lost: True when no tag has been accepted for longer than the configured time
            (the EKF baseline also when its dead-reckoned position sigma grows too big).
        angular_velocity_filtered_base_radps: the body rate through a first-order
            low-pass of time constant 0.1 s (-3 dB at 1.6 Hz; about 0.1 s of lag), for
            controllers that differentiate or gain it: the raw rate above carries the
            gyro's white noise. None when the estimator does not provide it.
    """

    stamp_ns: int
    T_map_base: Pose3
    velocity_map_mps: Vec3
    angular_velocity_base_radps: Vec3
    covariance: FloatArray = field(default_factory=lambda: np.full((6, 6), np.nan))
    lost: bool = False
    angular_velocity_filtered_base_radps: Vec3 | None = None


@dataclass(frozen=True)
class ThrustCommand:
    """Throttle command for the two thrusters, each in [-1, 1] (fraction of full)."""

    stamp_ns: int
    left: float
    right: float


@dataclass(frozen=True)
class TagPoseSolution:
    """One IPPE solution for a tag: its pose in the camera and how well it reprojects.

    Attributes:
        T_cam_tag: tag frame in the camera optical frame.
        reprojection_rms_px: RMS corner reprojection error through the real lens, px.
    """

    T_cam_tag: Pose3
    reprojection_rms_px: float


@dataclass(frozen=True)
class TagObservation:
    """A detected tag with both planar-pose (IPPE) solutions, best first.

    Attributes:
        stamp_ns: frame time, ns.
        tag_id: family id.
        corners_px: 4x2 corners in raw (distorted) pixels, official AprilTag order,
            OpenCV pixel convention (centre of the top-left pixel at (0, 0)).
        size_m: black-square side used for the pose, m.
        solutions: the IPPE solutions sorted by reprojection error (1 or 2).
        decision_margin: detector confidence (NaN when unknown).
        hamming: corrected bit errors.
        corners_measured: False when the source gave only a pose (ar_track_alvar) and
            `corners_px` were synthesized by projecting it; estimators must then not use
            the corners as independent measurements.
    """

    stamp_ns: int
    tag_id: int
    corners_px: Corners
    size_m: float
    solutions: tuple[TagPoseSolution, ...]
    decision_margin: float = float("nan")
    hamming: int = 0
    corners_measured: bool = True

    @property
    def best(self) -> TagPoseSolution:
        """The solution with the lowest reprojection error."""
        return self.solutions[0]

    @property
    def ambiguity_ratio(self) -> float:
        """Best over second-best reprojection error (TagSLAM gates flips at 0.3).

        Near 1 the two branches are indistinguishable; 0 when there is one solution.
        """
        if len(self.solutions) < 2:
            return 0.0
        second = self.solutions[1].reprojection_rms_px
        return float(self.solutions[0].reprojection_rms_px / second) if second > 0 else 1.0

    @property
    def range_m(self) -> float:
        """Distance from the camera to the tag centre (best solution), m."""
        x, y, z = self.best.T_cam_tag.translation().tolist()
        return math.sqrt(x * x + y * y + z * z)

    @property
    def viewing_angle_rad(self) -> float:
        """Angle between the tag normal and the line of sight (best solution), rad.

        0 when the camera looks straight at the tag.
        """
        # normal . (-t) / |t| with the normal R e_z: -(R^T t)_z / |t|, in scalars (this
        # runs for every tag of every frame; the numpy version cost 3x as much)
        T = self.best.T_cam_tag
        cos_angle = -float(T.rotation().unrotate(T.translation())[2]) / max(
            self.range_m, 1e-12)
        return math.acos(min(1.0, max(-1.0, cos_angle)))
