"""Estimator settings: the choices as Enums and one frozen configuration record."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from tags.camera import CameraModel
from tags.layout import TagLayout
from tags.rig import RigConfig

__all__ = ["EstimatorConfig", "GpsOrigin", "Mode", "Platform", "RobustKernel", "TagFactorKind"]


class Mode(enum.Enum):
    """What `finish()` returns: the causal per-frame estimate or the best full-run one."""

    ONLINE = "online"
    SMOOTHER = "smoother"


class TagFactorKind(enum.Enum):
    """How tag detections enter the graph."""

    CORNERS = "corners"  # corner reprojection on the known tag corners (no IPPE branch)
    POSE = "pose"  # a pose prior from the IPPE branch consistent with the prediction
    BOTH = "both"


class Platform(enum.Enum):
    """What carries the sensors, and so which motion prior holds base_link.

    WATER: a boat; base_link floats `base_height_m` above the waterline (map z = 0) with
        small roll and pitch (`heave_sigma_m`, `tilt_sigma_rad`).
    GROUND: a wheeled rig on a level floor (map z = 0): the same planar prior, the
        height being base_link above the floor.
    FREE: 6-DOF, hand-held or flying: no platform prior at all.
    """

    WATER = "water"
    GROUND = "ground"
    FREE = "free"


class RobustKernel(enum.Enum):
    """The M-estimator wrapped around every tag factor."""

    CAUCHY = "cauchy"
    DCS = "dcs"
    GEMAN_MCCLURE = "geman_mcclure"
    HUBER = "huber"
    NONE = "none"


@dataclass(frozen=True)
class GpsOrigin:
    """Where map's origin is on the earth, to turn fixes into map positions.

    Attributes:
        latitude_deg, longitude_deg: WGS-84 origin, degrees.
        altitude_m: origin altitude, m.
        map_x_bearing_deg: compass bearing of map +x (clockwise from north), degrees.
    """

    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0
    map_x_bearing_deg: float = 90.0


@dataclass(frozen=True)
class EstimatorConfig:
    """All settings of the estimators (fg, ekf, pnp); units in the names.

    Attributes:
        layout: the known tags (T_map_tag per tag).
        camera: the bow camera's lens.
        rig: camera and IMU extrinsics and IMU noise.
        mode: causal or full-run output.
        tag_factor: corners, pose or both.
        robust_kernel: M-estimator on tag factors.
        robust_k: kernel width in whitened units (sigmas). 3: a Cauchy kernel keeps
            96 % of the Gaussian efficiency of the 2- to 6-D tag factors there (2 kept
            91 %), and the tags' noise models are approximations (pose-only noise is
            fitted, not known), so inliers a little beyond them must keep their
            weight: 2 -> 3 lowered fg's RMSE on 34 of 40 development runs (seeds
            60-69, both tools.sim flip sources and modes; median -8 %, worst +13 %)
            and on the synthetic image runs, and left the real tagslam_test runs
            within 0.1 mm. Gross outliers are the gates' and the flip hypotheses'
            job, not the kernel's.
        use_imu: False for camera-only recordings (random-walk pose motion prior).
        lag_s: fixed-lag smoother window, s.
        lost_after_s: declare `lost` when no tag was accepted for this long, s.
        lost_position_sigma_m: the EKF baseline also declares `lost` once its position
            sigma (dead reckoning) exceeds this, m.
        seen_max_sigma_m: a keyframe counts as seen for `lost_after_s` only when its tags
            pin the position: a lone pose-only tag looser than this does not, m (an 8 cm
            tag at 1.5 m reported with 0.17 m sigma kept fg "seen" while its IMU ran 2 m
            off through an ar_track_alvar bundle jump).
        seen_max_gps_sigma_m: likewise for a GNSS fix, horizontal sigma, m: a consumer
            receiver's 1.5 m (the thesis's, and the simulator's, whose error wanders over
            45 s) bounds nothing over the seconds a pool boat dead reckons; 0.5 m does.
        lost_speed_sigma_mps: while lost, a zero-velocity prior of this sigma bounds the
            IMU's dead-reckoning drift (a pool boat cannot outrun ~0.5 m/s; without it
            20 s of docking with no tag in view drifted 12 m); None disables it.
        corner_sigma_px: corner reprojection noise, px.
        corner_gate_px: reject a tag whose predicted corners are further than this, px.
        pose_sigma_rot_rad: IPPE pose rotation noise floor, rad.
        pose_sigma_rot_per_ratio: rotation noise per unit of range / tag size, rad
            (fitted on synthetic 0.5 px corners: 0.0035 rad x range/size).
        pose_sigma_trans_m: base translation noise floor, m (the rotation error levers
            into position by the range on top of it).
        pose_sigma_angle_gain: noise multiplier growth with sin(viewing angle).
        max_ambiguity_ratio: IPPE best/second error ratio above which a tag is ambiguous.
        pose_only_mirror_branch: for pose-only (ar_track_alvar) tags, re-solve IPPE on
            the synthesized corners and offer the mirrored branch to the gate too.
        pose_only_frame_pnp: tags accepted on the pose path with measured corners (the
            POSE kind) always enter as one gated multi-tag PnP prior per frame (1.6 cm ->
            0.5 cm RMSE); this also does it for pose-only tags, on corners synthesized
            from their chosen branches. Off by default: it wins on berth's synthetic
            alvar runs (1.6 -> 0.55 cm) but loses on tools.sim's alvar bags (2.3 -> 4.3
            cm over the first 10 s of a docking run), whose pose noise is not IPPE's.
        pose_only_position: pose-only tags enter as bearing-range factors to their centres,
            gated on position, with only a weak rotation prior (slam.tag_position): a flip
            turns the tag's normal, not where it is.
        pose_only_corners: pose-only tags reported per tag (not as a bundle) enter as
            corner factors on the corners synthesized from their pose, without its
            rotation: either branch of a flip reprojects to nearly those corners
            (slam.frame_tags).
        pose_only_corner_sigma_px: their pixel noise until it is measured (slam.frame_tags), px.
        pose_only_rotation_scale: those tags' rotation (the branch the prediction admits)
            enters with the pose path's rotation sigmas times this (0.5: chosen on
            development seeds 3-5 of both tools.sim flip sources); None leaves it out.
        bundle_corners: the tags of a bundle frame that the pose path keeps enter as
            corners and rotation too (False: as the pose path's per-tag pose priors).
        mahalanobis_gate: chi-square(6) gate on pose innovations (22.46 = 99.9 %).
        bundle_jump_max_s: track an ar_track_alvar bundle jump (several pose-path tags
            rejected in one frame, all agreeing on one wrong pose) as a second
            hypothesis and hold back every tag that fits it better than the prediction,
            for at most this long, s (then it is believed). Per-tag gates alone let the
            jump in as its offset shrinks and the prediction's covariance grows (30 cm
            errors 1.5 s into a 3 s jump); None disables it.
        start_hold_s: a start on a bundle frame of pose-only tags (ar_track_alvar bundles)
            waits until this long of frames agree with the gyro's rotation (a start inside
            a bundle jump otherwise initialises on the jump; `slam.start_hold`), s; the
            held frames are then replayed (1.5 between 1.0 and 2.0 tried on development
            seeds 3, 9, 23 and 38, which start inside jumps). None starts at the first
            frame.
        max_viewing_angle_rad: reject tags seen more obliquely than this, rad.
        platform: the platform model (water, ground or free); boat.yaml's `platform`.
        base_height_m: base_link height above the waterline (or floor) at rest, m.
        heave_sigma_m: surface prior z sigma, m.
        tilt_sigma_rad: surface prior roll and pitch sigma, rad.
        water_plane_sigma_m: estimate the surface's height in map as a graph variable
            with a zero-mean prior of this sigma, m (the surveyed tags define map z, and
            a boat's waterline is rarely surveyed to the centimetre); None holds the
            surface at map z = 0.
        random_walk_sigma_mps, random_walk_sigma_radps: camera-only motion prior, per s
            (loose: an identity-mean random walk biases a moving camera, and it only has
            to keep the solve conditioned; on tagslam_test test_16, hand-held, 0.5 m/s
            gave 6 mm RMS against TagSLAM, 2 m/s 2.1 mm, 20 m/s 1.1 mm; test_17 and
            test_23 unchanged within 0.02 mm. A constant-velocity mean instead was worse
            on test_16, 2.3 mm: the hand-held camera is jerky).
        init_max_rms_px: initial multi-tag PnP must reproject better than this, px.
        relocalize_after_s: re-initialise from a frame's own multi-tag PnP when, for at
            least this long, every frame's tags were rejected while their PnP solutions
            (each within `init_max_rms_px`) agreed with each other (slam.relocalize;
            pose-only frames wait out `bundle_jump_max_s` first); None never does.
        gps_origin: map origin on the earth; None ignores GPS fixes.
        gps_sigma_m: GPS position noise when the fix carries none, m.
        fuse_truth: add drone truth priors (offline smoothing only).
        truth_sigma_m, truth_sigma_rad: truth prior noise.
        truth_max_dt_s: truth must be this close to a keyframe, s.
        truth_fusion_segments_s: fuse truth only in alternating segments of this length
            (even segments fused, odd ones held out for scoring); None fuses all.
        extra_iterations: additional iSAM2 iterations per frame (camera-only mode always
            does at least one: its constant-velocity guess is far poorer than the IMU's).
        corner_landmark_window_s: per-frame pinned corner landmarks leave the smoother
            this long after their keyframe (their projection factors then stay as one
            marginal on that pose until it leaves); None keeps them the whole lag. Kept
            40 a frame for 3 s they are ~90 % of the smoother's variables and ~40 % of
            fg's CPU per frame (dev seed 7), while their factors are relinearized, if
            ever, within the first frames (0.3 s: RMSE unchanged on dev seeds 3, 7, 9).
        covariance_every_frames: recompute the pose marginal covariance every N frames
            (it costs as much as the update itself); in between the last one is reused
            (3: a third of fg's CPU per frame saved, RMSE unchanged on pool_docking).
        relinearize_threshold: iSAM2 relinearization threshold (tangent units; 0.05
            relinearizes a third as often as 0.01 with the IMU, same RMSE on pool_docking).
        smoother_batch: SMOOTHER mode re-optimises the whole run in batch at `finish`
            (memory grows with the run; otherwise the fixed-lag states are written out
            as they leave the window).
        ekf_median_window: EKF baseline median filter on PnP poses (1 = off).
        ekf_gate: EKF baseline chi-square gate on PnP innovations (None = off, like
            robot_localization).
        fuse_imu_orientation: fuse the IMU driver's own attitude (sensor_msgs/Imu
            orientation) as an absolute attitude; its world becomes map, so only for runs
            without tags.
        initialise_without_tags: start at the first keyframe even with no tag in view
            (attitude from the IMU, position from the first GPS fix or the origin): runs
            aided by odometry / GPS / IMU alone.
        history_frames: keep only the newest N per-frame records (update reports and
            the causal trajectory `finish` returns): a live run's window; None keeps
            the whole run (replay writes it out).
        rebuild_every_frames: every N keyframes restart the fixed-lag smoother from its
            own window: iSAM2 keeps an empty slot per removed factor (~70 a frame,
            ~20 B each: 70 MB an hour at 15 Hz). One rebuild costs about a batch solve of
            the window (60-250 ms), so it is rare: 1800 (2 min at 15 Hz) bounds the
            slots at ~2.5 MB. The default for replay too, so a live run replays to the
            same estimates (it moves them by < 0.2 mm). None never rebuilds.
    """

    layout: TagLayout
    camera: CameraModel
    rig: RigConfig
    mode: Mode = Mode.ONLINE
    tag_factor: TagFactorKind = TagFactorKind.CORNERS
    robust_kernel: RobustKernel = RobustKernel.CAUCHY
    robust_k: float = 3.0
    use_imu: bool = True
    lag_s: float = 3.0
    lost_after_s: float = 1.0
    lost_position_sigma_m: float = 0.25
    seen_max_sigma_m: float = 0.1
    seen_max_gps_sigma_m: float = 1.0
    lost_speed_sigma_mps: float | None = 0.2
    corner_sigma_px: float = 1.0
    corner_gate_px: float = 40.0
    pose_sigma_rot_rad: float = 0.005
    pose_sigma_rot_per_ratio: float = 0.0035
    pose_sigma_trans_m: float = 0.005
    pose_sigma_angle_gain: float = 0.5
    max_ambiguity_ratio: float = 0.3
    pose_only_mirror_branch: bool = True
    pose_only_frame_pnp: bool = False
    pose_only_position: bool = False
    pose_only_corners: bool = True
    pose_only_corner_sigma_px: float = 2.0
    pose_only_rotation_scale: float | None = 0.5
    bundle_corners: bool = True
    mahalanobis_gate: float = 22.46
    bundle_jump_max_s: float | None = 5.0
    start_hold_s: float | None = 1.5
    max_viewing_angle_rad: float = math.radians(80.0)
    platform: Platform = Platform.WATER
    base_height_m: float = 0.0
    heave_sigma_m: float = 0.01
    tilt_sigma_rad: float = math.radians(3.0)
    water_plane_sigma_m: float | None = None
    random_walk_sigma_mps: float = 20.0
    random_walk_sigma_radps: float = 40.0
    init_max_rms_px: float = 3.0
    relocalize_after_s: float | None = 0.4
    gps_origin: GpsOrigin | None = None
    gps_sigma_m: float = 2.0
    fuse_truth: bool = False
    truth_sigma_m: float = 0.005
    truth_sigma_rad: float = math.radians(0.5)
    truth_max_dt_s: float = 0.02
    truth_fusion_segments_s: float | None = None
    extra_iterations: int = 0
    corner_landmark_window_s: float | None = 0.3
    covariance_every_frames: int = 3
    relinearize_threshold: float = 0.05
    smoother_batch: bool = False
    ekf_median_window: int = 1
    ekf_gate: float | None = None
    fuse_imu_orientation: bool = False
    initialise_without_tags: bool = False
    history_frames: int | None = None
    rebuild_every_frames: int | None = 1800

    @property
    def surface_prior(self) -> bool:
        """Return True if keyframes get the planar surface prior (water or ground)."""
        return self.platform is not Platform.FREE
