"""Tag-map estimation: survey tags of unknown pose from camera frames, anchored by known
tags, so nobody has to tape-measure the pool again.

Batch bundle adjustment with native factors only: camera poses C_f = T_map_cam per frame,
and four corner points per unknown tag held to a rigid square of the tag's size by
`RangeFactor3` between all corner pairs (sides and diagonals). Anchor tags' corners are
pinned by tight priors. Each corner measurement is a robust projection factor. Tag poses
are then fitted to their corners (Kabsch) with a covariance from the corner marginals.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, L

from slam.config import RobustKernel
from slam.errors import EstimatorError
from slam.factors import corner_camera, corner_noise, corner_projection_factor
from tags.camera import CameraModel
from tags.frames import tag_corners_in_tag_frame
from tags.layout import TagLayout, TagSpec
from tags.pose import project_tag_corners, solve_multi_tag_pnp
from tags.types import FloatArray, Pose3, TagObservation

__all__ = ["MappingConfig", "SurveyResult", "fit_pose_to_corners", "survey_tags"]

_MAX_TAG_ID = 100_000


@dataclass(frozen=True)
class MappingConfig:
    """Settings of the tag survey.

    Attributes:
        corner_sigma_px: corner measurement noise, px.
        robust_kernel, robust_k: M-estimator on corner factors (width in sigmas).
        anchor_sigma_m: prior sigma pinning anchor corners, m.
        square_sigma_m: sigma of the corner-distance (rigid square) factors, m.
        min_frames: a tag must be seen in this many posed frames to be surveyed.
        max_ambiguity_ratio: only unambiguous IPPE solutions initialise a tag.
        max_frames: use at most this many frames (evenly subsampled); None uses all.
        max_iterations: Levenberg-Marquardt iterations.
    """

    corner_sigma_px: float = 1.0
    robust_kernel: RobustKernel = RobustKernel.CAUCHY
    robust_k: float = 3.0
    anchor_sigma_m: float = 1.0e-4
    square_sigma_m: float = 1.0e-4
    min_frames: int = 3
    max_ambiguity_ratio: float = 0.5
    max_frames: int | None = 600
    max_iterations: int = 50


@dataclass(frozen=True)
class SurveyResult:
    """The surveyed layout and how it was obtained.

    Attributes:
        layout: anchors as given plus every surveyed tag, with a 6x6 covariance each.
        surveyed_ids: the tags whose poses were estimated.
        frames_used: camera frames in the adjustment.
        rms_px: final RMS corner reprojection error, px.
        T_map_cam: the adjusted camera poses, by frame stamp.
    """

    layout: TagLayout
    surveyed_ids: tuple[int, ...]
    frames_used: int
    rms_px: float
    T_map_cam: dict[int, Pose3]


def fit_pose_to_corners(corners_map: FloatArray, size_m: float) -> Pose3:
    """Return the T_map_tag that best maps the tag's local corners onto `corners_map`.

    Args:
        corners_map: 4x3 corner positions in map (official order), m.
        size_m: tag side, m.
    """
    local = tag_corners_in_tag_frame(size_m)
    mu_local, mu_map = local.mean(axis=0), corners_map.mean(axis=0)
    # Kabsch: R = V diag(1, 1, det) U^T of svd(sum (l - mu_l)(m - mu_m)^T)
    H = (local - mu_local).T @ (corners_map - mu_map)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return gtsam.Pose3(gtsam.Rot3(R), mu_map - R @ mu_local)


def _corner_key(tag_id: int, corner: int) -> int:
    return int(L(tag_id * 4 + corner))


def _initial_poses(frames: list[tuple[int, list[TagObservation]]], anchors: TagLayout,
                   camera: CameraModel, config: MappingConfig
                   ) -> tuple[dict[int, Pose3], dict[int, TagSpec]]:
    # Grow the map frame by frame: pose each frame from the tags known so far, then
    # initialise new tags from their least ambiguous view in a posed frame.
    known: dict[int, TagSpec] = dict(anchors.tags)
    cams: dict[int, Pose3] = {}
    for _ in range(4):
        grew = False
        views: dict[int, list[tuple[float, Pose3, TagObservation]]] = defaultdict(list)
        for stamp, obs in frames:
            layout = TagLayout(anchors.family, known)
            solved = solve_multi_tag_pnp(obs, layout, camera)
            if solved is None or solved[1] > 3.0:
                continue
            cams[stamp] = solved[0]
            for o in obs:
                if o.tag_id not in known:
                    views[o.tag_id].append((o.ambiguity_ratio, solved[0], o))
        for tag_id, seen in views.items():
            if len(seen) < config.min_frames:
                continue
            spec = _best_candidate(tag_id, seen, camera)
            if spec is not None:
                known[tag_id] = spec
                grew = True
        if not grew:
            break
    return cams, known


def _best_candidate(tag_id: int, seen: list[tuple[float, Pose3, TagObservation]],
                    camera: CameraModel) -> TagSpec | None:
    # Candidates: both IPPE branches of the least ambiguous views; keep the one whose
    # corners reproject best over (up to) 30 views, so one flipped view cannot win.
    seen = sorted(seen, key=lambda v: v[0])
    size_m = seen[0][2].size_m
    candidates = [T_map_cam.compose(s.T_cam_tag) for _, T_map_cam, o in seen[:5]
                  for s in o.solutions]
    checks = seen[:: max(1, len(seen) // 30)]
    best, best_cost = None, math.inf
    for T_map_tag in candidates:
        cost = 0.0
        for _, T_map_cam, o in checks:
            px = project_tag_corners(camera, T_map_cam.between(T_map_tag), size_m)
            d = px - o.corners_px
            cost += float(np.sum(np.minimum(np.sum(d**2, axis=1), 100.0))) \
                if np.all(np.isfinite(d)) else 400.0
        if cost < best_cost:
            best, best_cost = T_map_tag, cost
    return None if best is None else TagSpec(tag_id, size_m, best)


def survey_tags(frames: Sequence[tuple[int, Sequence[TagObservation]]], anchors: TagLayout,
                camera: CameraModel, config: MappingConfig | None = None) -> SurveyResult:
    """Estimate the poses of every tag seen in `frames` that `anchors` does not hold.

    Args:
        frames: (stamp_ns, observations) per camera frame (corners measured).
        anchors: the tags whose poses are known (at least one must be seen).
        camera: the lens.
        config: survey settings.

    Returns:
        The surveyed layout (anchors unchanged, new tags with covariance).

    Raises:
        EstimatorError: if no frame sees an anchor or the adjustment fails.
    """
    config = config or MappingConfig()
    usable = [(s, [o for o in obs if o.corners_measured]) for s, obs in frames]
    usable = [(s, obs) for s, obs in usable if obs]
    if config.max_frames is not None and len(usable) > config.max_frames:
        step = len(usable) / config.max_frames
        usable = [usable[int(i * step)] for i in range(config.max_frames)]
    cams, known = _initial_poses(usable, anchors, camera, config)
    if not cams:
        raise EstimatorError("no frame sees an anchor tag; check --anchor-tags and the layout")
    surveyed = sorted(set(known) - set(anchors.tags))
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    lens = corner_camera(camera)
    noise = corner_noise(config.corner_sigma_px, config.robust_kernel, config.robust_k)
    pinned = gtsam.noiseModel.Isotropic.Sigma(3, config.anchor_sigma_m)
    square = gtsam.noiseModel.Isotropic.Sigma(1, config.square_sigma_m)
    used_tags: set[int] = set()
    frame_index = {stamp: i for i, stamp in enumerate(sorted(cams))}
    for stamp, obs in usable:
        if stamp not in cams:
            continue
        i = frame_index[stamp]
        values.insert(C(i), cams[stamp])
        for o in obs:
            if o.tag_id not in known:
                continue
            used_tags.add(o.tag_id)
            measured_px = lens.measurement_px(o.corners_px)
            for c in range(4):
                graph.add(corner_projection_factor(measured_px[c], noise, C(i),
                                                   _corner_key(o.tag_id, c), lens.calibration))
    for tag_id in used_tags:
        spec = known[tag_id]
        corners = spec.corners_map()
        for c in range(4):
            values.insert(_corner_key(tag_id, c), corners[c])
            if tag_id in anchors:
                graph.add(gtsam.PriorFactorPoint3(_corner_key(tag_id, c), corners[c], pinned))
        if tag_id not in anchors:
            for a in range(4):
                for b in range(a + 1, 4):
                    distance = spec.size_m * (math.sqrt(2.0) if (b - a) == 2 else 1.0)
                    graph.add(gtsam.RangeFactor3(_corner_key(tag_id, a), _corner_key(tag_id, b),
                                                 distance, square))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.max_iterations)
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        marginals = gtsam.Marginals(graph, result)
    except RuntimeError as exc:
        raise EstimatorError(f"tag survey failed: {exc}") from exc
    specs = dict(anchors.tags)
    for tag_id in surveyed:
        if tag_id not in used_tags:
            continue
        corners = np.array([result.atPoint3(_corner_key(tag_id, c)) for c in range(4)])
        T_map_tag = fit_pose_to_corners(corners, known[tag_id].size_m)
        specs[tag_id] = TagSpec(tag_id, known[tag_id].size_m, T_map_tag,
                                _pose_covariance(marginals, tag_id, known[tag_id].size_m,
                                                 T_map_tag))
    rms = _rms_px(graph, result)
    poses = {stamp: result.atPose3(C(i)) for stamp, i in frame_index.items()}
    return SurveyResult(TagLayout(anchors.family, specs), tuple(t for t in surveyed
                                                                 if t in used_tags),
                        len(frame_index), rms, poses)


def _pose_covariance(marginals: Any, tag_id: int, size_m: float, T_map_tag: Pose3) -> FloatArray:
    # Tangent covariance of T_map_tag from its corners: the centre's is the mean corner
    # covariance / 4; a rotation moves a corner by (size / sqrt 2) per radian, so the
    # rotation variance is the in-tag corner variance / (size^2 / 2) / 4 corners.
    corner_covs = np.array([marginals.marginalCovariance(_corner_key(tag_id, c))
                            for c in range(4)])
    R = np.asarray(T_map_tag.rotation().matrix())
    mean_cov = R.T @ corner_covs.mean(axis=0) @ R
    cov = np.zeros((6, 6))
    cov[3:, 3:] = mean_cov / 4.0
    cov[:3, :3] = np.eye(3) * float(np.trace(mean_cov)) / 3.0 / (size_m**2 / 2.0) / 4.0
    return cov


def _rms_px(graph: Any, values: Any) -> float:
    squares = []
    kinds = (gtsam.GenericProjectionFactorCal3Fisheye, gtsam.GenericProjectionFactorCal3DS2,
             gtsam.GenericProjectionFactorCal3_S2)
    for i in range(graph.size()):
        factor = graph.at(i)
        if isinstance(factor, kinds):
            squares.append(float(np.sum(np.asarray(factor.unwhitenedError(values)) ** 2)))
    return math.sqrt(float(np.mean(squares))) if squares else float("nan")
