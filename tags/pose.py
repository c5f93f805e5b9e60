"""Tag pose from corners: both IPPE solutions per tag, and multi-tag PnP on a layout.

Pure functions on arrays. IPPE runs on undistorted, normalized corners (identity K) so
that it works for any lens; reprojection errors are then measured through the real lens
in pixels, which is what the ambiguity ratio compares.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import gtsam
import numpy as np

from tags.camera import CameraModel
from tags.frames import tag_corners_in_tag_frame
from tags.layout import TagLayout
from tags.types import Corners, FloatArray, Pose3, TagObservation, TagPoseSolution

__all__ = ["observe_tag", "observe_tags", "pose_from_rvec_tvec", "project_points",
           "project_tag_corners", "reprojection_rms_px", "solve_multi_tag_pnp", "solve_tag_ippe"]

_EYE3 = np.eye(3)


def pose_from_rvec_tvec(rvec: FloatArray, tvec: FloatArray) -> Pose3:
    """Return the `gtsam.Pose3` of an OpenCV (rvec, tvec) pair (object in camera)."""
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    return gtsam.Pose3(gtsam.Rot3(R), np.asarray(tvec, dtype=float).reshape(3))


def project_points(camera: CameraModel, T_cam_obj: Pose3, points_obj: FloatArray) -> FloatArray:
    """Return the Nx2 pixels of Nx3 points given in an object frame (NaN where not imaged).

    Args:
        camera: the lens.
        T_cam_obj: the object frame in the camera optical frame.
        points_obj: points, m, object frame.

    Returns:
        Pixels, OpenCV convention (see `CameraModel.project` for the NaN rows).
    """
    R_cam_obj = np.asarray(T_cam_obj.rotation().matrix())
    # p_cam = R_cam_obj p_obj + t_cam_obj, for every row at once.
    points_cam = np.asarray(points_obj, dtype=float).reshape(-1, 3) @ R_cam_obj.T + np.asarray(
        T_cam_obj.translation())
    return camera.project(points_cam)


def project_tag_corners(camera: CameraModel, T_cam_tag: Pose3, size_m: float) -> Corners:
    """Return the 4x2 pixels of a tag's corners, official order (NaN where not imaged).

    Args:
        camera: the lens.
        T_cam_tag: the tag in the camera optical frame.
        size_m: black-square side, m.
    """
    return project_points(camera, T_cam_tag, tag_corners_in_tag_frame(size_m))


def reprojection_rms_px(
    camera: CameraModel, T_cam_obj: Pose3, points_obj: FloatArray, pixels: FloatArray
) -> float:
    """Return the RMS pixel distance between projected object points and observed pixels."""
    proj = project_points(camera, T_cam_obj, points_obj)
    diff = proj - np.asarray(pixels, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(diff)):
        return float("inf")
    return float(np.sqrt(np.mean(np.sum(diff**2, axis=1))))


def solve_tag_ippe(
    corners_px: Corners, size_m: float, camera: CameraModel
) -> tuple[TagPoseSolution, ...]:
    """Return both IPPE solutions for one square tag, sorted by reprojection error.

    Args:
        corners_px: 4x2 raw pixels, official order (TL, TR, BR, BL as seen facing the tag).
        size_m: black-square side, m.
        camera: the lens that took the image.

    Returns:
        One or two solutions (T_cam_tag, RMS px); empty if IPPE failed.
    """
    normalized = camera.undistort_points(corners_px).reshape(-1, 1, 2)
    obj = tag_corners_in_tag_frame(size_m)
    try:
        count, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            obj.reshape(-1, 1, 3), normalized, _EYE3, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
    except cv2.error:
        return ()
    solutions = []
    for i in range(int(count)):
        T = pose_from_rvec_tvec(rvecs[i], tvecs[i])
        if T.translation()[2] <= 0:
            continue
        solutions.append(TagPoseSolution(T, reprojection_rms_px(camera, T, obj, corners_px)))
    solutions.sort(key=lambda s: s.reprojection_rms_px)
    return tuple(solutions)


def observe_tag(
    stamp_ns: int, tag_id: int, corners_px: Corners, size_m: float, camera: CameraModel,
    decision_margin: float = float("nan"), hamming: int = 0,
) -> TagObservation | None:
    """Build a TagObservation (both IPPE solutions) from detected corners; None if IPPE fails."""
    solutions = solve_tag_ippe(corners_px, size_m, camera)
    if not solutions:
        return None
    return TagObservation(stamp_ns, tag_id, np.asarray(corners_px, dtype=float).reshape(4, 2),
                          size_m, solutions, decision_margin, hamming)


def observe_tags(
    stamp_ns: int, tag_ids: Sequence[int], corners_px: FloatArray, sizes_m: Sequence[float],
    camera: CameraModel, decision_margins: Sequence[float], hammings: Sequence[int],
    corners_ideal: FloatArray | None = None,
) -> list[TagObservation | None]:
    """Build the TagObservations of one frame's tags at once (as `observe_tag` each).

    One lens round trip for all corners and one projection for all solutions: per-call
    overhead, not arithmetic, is what a frame of small-array lens calls costs.

    Args:
        stamp_ns: frame time, ns.
        tag_ids: N ids.
        corners_px: Nx4x2 raw pixels, official order.
        sizes_m: N black-square sides, m.
        camera: the lens that took the image.
        decision_margins: N detector margins.
        hammings: N corrected bit counts.
        corners_ideal: Nx4x2 ideal (undistorted, same K) pixels of the corners if the
            caller has them (saves the lens inversion); None computes them.

    Returns:
        N observations, None where IPPE failed.
    """
    corners = np.asarray(corners_px, dtype=float).reshape(-1, 4, 2)
    count = corners.shape[0]
    if count == 0:
        return []
    if corners_ideal is None:
        normalized = camera.undistort_points(corners.reshape(-1, 2)).reshape(count, 4, 2)
    else:
        # Ideal pixels to normalized coordinates: invert K (upper triangular).
        K = camera.K
        ideal = np.asarray(corners_ideal, dtype=float).reshape(count, 4, 2)
        y = (ideal[..., 1] - K[1, 2]) / K[1, 1]
        x = (ideal[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        normalized = np.empty(ideal.shape)
        normalized[..., 0], normalized[..., 1] = x, y
    owner: list[int] = []
    rvecs: list[FloatArray] = []
    tvecs: list[FloatArray] = []
    unit_square = tag_corners_in_tag_frame(1.0)
    # Laid out once as OpenCV wants them (N x 4 x 1 x 3 and N x 4 x 1 x 2).
    objects = unit_square[None, :, None, :] * np.asarray(sizes_m, dtype=float)[:, None, None, None]
    images = np.ascontiguousarray(normalized, dtype=float).reshape(count, 4, 1, 2)
    for i in range(count):
        try:
            found, rvec_k, tvec_k, _ = cv2.solvePnPGeneric(
                objects[i], images[i], _EYE3, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        except cv2.error:
            continue
        owner += [i] * int(found)
        rvecs += rvec_k[:int(found)]
        tvecs += tvec_k[:int(found)]
    solutions: list[list[TagPoseSolution]] = [[] for _ in range(count)]
    if owner:
        # Every solution at once: p_cam = R p_tag + t for the four corners, one
        # projection, one RMS each; only solutions in front of the camera. Rodrigues is
        # gtsam's SO(3) exponential (the Rot3 the pose needs anyway).
        t_all = np.array(tvecs, dtype=np.float64).reshape(-1, 3)
        r_all = np.array(rvecs, dtype=np.float64).reshape(-1, 3)
        front = np.flatnonzero(t_all[:, 2] > 0)
        R_all = _rodrigues(r_all[front])
        t_all = t_all[front]
        index = np.array(owner)[front]
        size = np.asarray(sizes_m, dtype=float)[index]
        pts_cam = (np.matmul(unit_square, R_all.transpose(0, 2, 1))
                   * size[:, None, None] + t_all[:, None, :])
        diff = camera.project(pts_cam.reshape(-1, 3)).reshape(-1, 4, 2) - corners[index]
        with np.errstate(invalid="ignore"):
            rms = np.sqrt((diff * diff).sum(axis=2).sum(axis=1) / 4)  # mean over corners
        rms = np.where(np.isfinite(rms), rms, np.inf)
        # One 4x4 per solution: a single gtsam call builds each pose.
        T_all = np.zeros((front.size, 4, 4))
        T_all[:, :3, :3] = R_all
        T_all[:, :3, 3] = t_all
        T_all[:, 3, 3] = 1.0
        for i, T, error in zip(index.tolist(), T_all, rms.tolist()):
            solutions[i].append(TagPoseSolution(gtsam.Pose3(T), error))
    out: list[TagObservation | None] = []
    for i in range(count):
        if not solutions[i]:
            out.append(None)
            continue
        solutions[i].sort(key=lambda s: s.reprojection_rms_px)
        out.append(TagObservation(stamp_ns, int(tag_ids[i]), corners[i].copy(), sizes_m[i],
                                  tuple(solutions[i]), decision_margins[i], hammings[i]))
    return out


def _rodrigues(rvecs: FloatArray) -> FloatArray:
    """Rotation matrices (N x 3 x 3) of N rotation vectors, all at once (SO(3) exp).

    R = cos(theta) I + sin(theta) [k]x + (1 - cos(theta)) k k^T, k = r / theta; near
    theta = 0 the first-order R = I + [r]x.
    """
    r = np.asarray(rvecs, dtype=float).reshape(-1, 3)
    theta = np.linalg.norm(r, axis=1)
    small = theta < 1e-12
    k = r / np.where(small, 1.0, theta)[:, None]
    cross = np.zeros((r.shape[0], 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    cross[:, 1, 0], cross[:, 2, 0], cross[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    c = np.where(small, 1.0, np.cos(theta))[:, None, None]
    # theta ~ 0: k holds r itself, so s [k]x = [r]x and 1 - cos = 0 to first order.
    s = np.where(small, 1.0, np.sin(theta))[:, None, None]
    R = c * np.eye(3) + s * cross + (1.0 - c) * k[:, :, None] * k[:, None, :]
    return np.asarray(R)


def solve_multi_tag_pnp(
    observations: Sequence[TagObservation], layout: TagLayout, camera: CameraModel,
) -> tuple[Pose3, float] | None:
    """Solve T_map_cam from all corners of all known tags at once.

    Starts from the best single-tag IPPE solution (lowest error among tags of the
    layout) and refines with Levenberg-Marquardt on every corner, so one ambiguous tag
    cannot flip the result when others constrain it.

    Returns:
        (T_map_cam, RMS reprojection error px), or None if no observed tag is in the layout.
    """
    known = [o for o in observations if o.tag_id in layout]
    if not known:
        return None
    obj = np.concatenate([layout.tags[o.tag_id].corners_map() for o in known])
    pixels = np.concatenate([o.corners_px for o in known])
    normalized = camera.undistort_points(pixels)
    best_error = float("inf")
    best: Pose3 | None = None
    # Seed from every single-tag solution and keep the one that explains all corners best.
    for o in known:
        T_map_tag = layout.tags[o.tag_id].T_map_tag
        for sol in o.solutions:
            T_map_cam = T_map_tag.compose(sol.T_cam_tag.inverse())
            err = reprojection_rms_px(camera, T_map_cam.inverse(), obj, pixels)
            if err < best_error:
                best_error, best = err, T_map_cam
    if best is None:
        return None
    if len(known) > 1:
        T_cam_map = best.inverse()
        rvec, _ = cv2.Rodrigues(np.array(T_cam_map.rotation().matrix()))
        tvec = np.array(T_cam_map.translation(), dtype=float).reshape(3, 1)
        rvec, tvec = cv2.solvePnPRefineLM(obj.reshape(-1, 1, 3), normalized.reshape(-1, 1, 2),
                                          _EYE3, None, rvec, tvec)
        refined = pose_from_rvec_tvec(rvec, tvec).inverse()
        err = reprojection_rms_px(camera, refined.inverse(), obj, pixels)
        if err <= best_error:
            best, best_error = refined, err
    return best, best_error
