"""Checkerboard camera calibration (pinhole radtan or fisheye) that does not crash.

OpenCV's fisheye calibration is fragile: a view near the lens edge or seen very obliquely
makes `cv2.fisheye.calibrate` raise "CALIB_CHECK_COND - Ill-conditioned matrix for input
array N", and bad starts stop converging. `calibrate_camera` drops the view it names (or,
when none is named, the view with the largest error of a plain pinhole fit), says so in
`CalibrationResult.dropped`, and recomputes; it raises only when too few views remain.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import cv2
import numpy as np

from tags.errors import CalibrationError
from tags.types import CameraInfo, FloatArray, Image

__all__ = [
    "CalibrationModel",
    "CalibrationResult",
    "Checkerboard",
    "calibrate_camera",
    "calibrate_from_corners",
    "coverage_image",
    "find_checkerboard",
]

_MIN_VIEWS = 3
_ILL_CONDITIONED = re.compile(r"input array (\d+)")


class CalibrationModel(Enum):
    """Lens model to fit (ROS distortion model names)."""

    PINHOLE = "plumb_bob"
    FISHEYE = "equidistant"


@dataclass(frozen=True)
class Checkerboard:
    """A planar checkerboard target.

    Attributes:
        cols, rows: inner corners along the board's width and height.
        square_m: side of one square, m.
    """

    cols: int
    rows: int
    square_m: float

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2 or self.square_m <= 0:
            raise CalibrationError(
                f"board must have >= 2x2 inner corners and a positive square, got "
                f"{self.cols}x{self.rows}, {self.square_m} m")

    def object_points(self) -> FloatArray:
        """Return the inner corners in the board frame (N x 3, z = 0), m, row-major."""
        grid = np.mgrid[0:self.cols, 0:self.rows].T.reshape(-1, 2)
        return np.column_stack([grid * self.square_m, np.zeros(len(grid))])


@dataclass(frozen=True)
class CalibrationResult:
    """What a calibration produced.

    Attributes:
        camera_info: the fitted intrinsics.
        rms_px: overall RMS reprojection error over the used views, px.
        per_image_rms_px: RMS per used view, px, keyed by view name.
        dropped: views left out, with the reason.
        corners_px: the detected corners of every used view (N x 2, px).
    """

    camera_info: CameraInfo
    rms_px: float
    per_image_rms_px: dict[str, float]
    dropped: dict[str, str] = field(default_factory=dict)
    corners_px: dict[str, FloatArray] = field(default_factory=dict)


def find_checkerboard(image: Image, board: Checkerboard) -> FloatArray | None:
    """Find a checkerboard's inner corners to sub-pixel precision.

    Args:
        image: grey or BGR image.
        board: the target.

    Returns:
        (cols * rows) x 2 corners, px, OpenCV order; None if the board is not found.
    """
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    size = (board.cols, board.rows)
    # The classic detector is ~50x faster than the sector-based one; SB is the fallback
    # for the views (blur, uneven light) the classic one misses.
    found, corners = cv2.findChessboardCorners(
        gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        | cv2.CALIB_CB_FAST_CHECK)
    if found:
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
    else:
        found, corners = cv2.findChessboardCornersSB(
            gray, size, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        if not found:
            return None
    return np.asarray(corners, dtype=float).reshape(-1, 2)


def _view_errors(
    obj: FloatArray, views: list[FloatArray], K: FloatArray, D: FloatArray,
    rvecs: Sequence[FloatArray], tvecs: Sequence[FloatArray], fisheye: bool,
) -> list[float]:
    errors = []
    for pts, rvec, tvec in zip(views, rvecs, tvecs):
        if fisheye:
            proj, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, D)
        else:
            proj, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, D)
        diff = proj.reshape(-1, 2) - pts
        errors.append(float(np.sqrt(np.mean(np.sum(diff**2, axis=1)))))
    return errors


def _pinhole_fit(obj: FloatArray, views: list[FloatArray], size: tuple[int, int],
                 fit_k3: bool = False, fit_tangential: bool = False,
                 ) -> tuple[float, FloatArray, FloatArray, list[float]]:
    objs = [obj.astype(np.float32)] * len(views)
    imgs = [v.astype(np.float32).reshape(-1, 1, 2) for v in views]
    flags = (0 if fit_k3 else cv2.CALIB_FIX_K3) | (
        0 if fit_tangential else cv2.CALIB_ZERO_TANGENT_DIST)
    rms, K, D, rvecs, tvecs = cv2.calibrateCamera(objs, imgs, size, None, None, flags=flags)
    D = np.asarray(D, dtype=float).reshape(-1)[:5]
    errors = _view_errors(obj, views, K, D, rvecs, tvecs, fisheye=False)
    return float(rms), np.asarray(K, dtype=float), D, errors


def _fisheye_fit(obj: FloatArray, views: list[FloatArray], size: tuple[int, int],
                 fit_k3: bool = False, fit_tangential: bool = False,
                 ) -> tuple[float, FloatArray, FloatArray, list[float]]:
    objs = [obj.reshape(-1, 1, 3).astype(np.float64)] * len(views)
    imgs = [v.reshape(-1, 1, 2).astype(np.float64) for v in views]
    flags = (cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_CHECK_COND
             | cv2.fisheye.CALIB_FIX_SKEW)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-9)
    rms, K, D, rvecs, tvecs = cv2.fisheye.calibrate(objs, imgs, size, None, None,
                                                    flags=flags, criteria=criteria)
    D = np.asarray(D, dtype=float).reshape(-1)
    errors = _view_errors(obj, views, K, D, rvecs, tvecs, fisheye=True)
    return float(rms), np.asarray(K, dtype=float), D, errors


def calibrate_camera(
    views: Sequence[tuple[str, Image]], board: Checkerboard, model: CalibrationModel,
    max_view_rms_px: float = 3.0, fit_k3: bool = False, fit_tangential: bool = False,
) -> CalibrationResult:
    """Calibrate from checkerboard views, dropping views that break or spoil the fit.

    Pinhole fits default to k1, k2 only: with one small board, k3 and the tangential
    terms are barely observable and trade off against the principal point (on the
    swatbotics reference set they move cy by 3.5 %); k1, k2 is also exactly what gtsam's
    Cal3DS2 models. The fisheye fit always estimates k1..k4.

    Args:
        views: (name, image) pairs, all the same size.
        board: the target.
        model: pinhole radtan (`plumb_bob`) or fisheye (`equidistant`).
        max_view_rms_px: views reprojecting worse than this (after a fit) are dropped
            and the fit repeated, px.
        fit_k3: also fit the pinhole k3 term.
        fit_tangential: also fit the pinhole p1, p2 terms.

    Returns:
        The intrinsics, errors and the list of dropped views.

    Raises:
        CalibrationError: if image sizes differ or fewer than 3 usable views remain.
    """
    dropped: dict[str, str] = {}
    corners: dict[str, FloatArray] = {}
    size: tuple[int, int] | None = None
    for name, image in views:
        h, w = image.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise CalibrationError(f"{name}: image is {w}x{h}, the others {size[0]}x{size[1]}")
        found = find_checkerboard(image, board)
        if found is None:
            dropped[name] = "checkerboard not found"
        else:
            corners[name] = found
    if size is None:
        raise CalibrationError("no images given")
    return calibrate_from_corners(corners, size, board, model, max_view_rms_px, fit_k3,
                                  fit_tangential, dropped)


def calibrate_from_corners(
    corners_px: dict[str, FloatArray], image_size: tuple[int, int], board: Checkerboard,
    model: CalibrationModel, max_view_rms_px: float = 3.0, fit_k3: bool = False,
    fit_tangential: bool = False, dropped: dict[str, str] | None = None,
) -> CalibrationResult:
    """Calibrate from already detected board corners (see `calibrate_camera`).

    Args:
        corners_px: per view name, the (cols * rows) x 2 inner corners, px.
        image_size: (width, height), px.
        board, model, max_view_rms_px, fit_k3, fit_tangential: as `calibrate_camera`.
        dropped: views already left out (name -> reason), carried into the result.

    Raises:
        CalibrationError: if fewer than 3 usable views remain.
    """
    corners = dict(corners_px)
    dropped = dict(dropped or {})
    size = image_size
    obj = board.object_points()
    fit = _fisheye_fit if model is CalibrationModel.FISHEYE else _pinhole_fit
    while True:
        names = list(corners)
        if len(names) < _MIN_VIEWS:
            raise CalibrationError(
                f"only {len(names)} usable views (need {_MIN_VIEWS}); dropped: {dropped}")
        try:
            rms, K, D, errors = fit(obj, [corners[n] for n in names], size, fit_k3,
                                    fit_tangential)
        except cv2.error as exc:
            culprit = _culprit(exc, names, obj, corners, size)
            dropped[culprit] = f"{model.value} calibration failed on it: {_first_line(exc)}"
            del corners[culprit]
            continue
        worst = int(np.argmax(errors))
        if errors[worst] > max_view_rms_px and len(names) > _MIN_VIEWS:
            dropped[names[worst]] = f"reprojection RMS {errors[worst]:.2f} px > {max_view_rms_px}"
            del corners[names[worst]]
            continue
        break
    info = CameraInfo(size[0], size[1], K, D, model.value)
    return CalibrationResult(info, rms, dict(zip(names, errors)), dropped, dict(corners))


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[-1].strip() if text else type(exc).__name__


def _culprit(exc: cv2.error, names: list[str], obj: FloatArray,
             corners: dict[str, FloatArray], size: tuple[int, int]) -> str:
    """Name the view to drop after a failed fit."""
    match = _ILL_CONDITIONED.search(str(exc))
    if match and int(match.group(1)) < len(names):
        return names[int(match.group(1))]
    # No view named: the one a pinhole fit explains worst is the likeliest offender.
    try:
        _, _, _, errors = _pinhole_fit(obj, [corners[n] for n in names], size)
    except cv2.error:
        return names[-1]
    return names[int(np.argmax(errors))]


def coverage_image(result: CalibrationResult, scale: float = 1.0) -> Image:
    """Draw where the used views' corners fell (one colour per view) on a blank frame.

    Args:
        result: a calibration result.
        scale: output size relative to the calibrated image.

    Returns:
        BGR uint8 image; the detected corners and each view's board outline.
    """
    w = max(1, round(result.camera_info.width * scale))
    h = max(1, round(result.camera_info.height * scale))
    canvas = np.full((h, w, 3), 255, dtype=np.uint8)
    count = max(len(result.corners_px), 1)
    for index, (_, pts) in enumerate(sorted(result.corners_px.items())):
        hue = int(180 * index / count)
        bgr = cv2.cvtColor(np.array([[[hue, 220, 200]]], dtype=np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
        color = tuple(int(c) for c in bgr)
        scaled = pts * scale
        hull = cv2.convexHull(scaled.astype(np.float32)).astype(np.int32)
        cv2.polylines(canvas, [hull], True, color, 1, cv2.LINE_AA)
        for x, y in scaled:
            cv2.circle(canvas, (round(x), round(y)), 2, color, -1, cv2.LINE_AA)
    return canvas
