"""Read and write camera intrinsics: ROS camera_info YAML and Kalibr camchains."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tags.errors import ConfigError
from tags.types import CameraInfo
from tags.yamlio import Fields, dump_yaml, listed, load_yaml

__all__ = ["DISTORTION_MODELS", "camera_info_to_yaml", "load_camera_info", "save_camera_info",
           "validate_camera_info"]

DISTORTION_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8, 14), "equidistant": (4,)}
"""Allowed coefficient counts per ROS distortion model."""

_KALIBR_MODELS = {"radtan": "plumb_bob", "equidistant": "equidistant"}


def _matrix(fields: Fields, key: str, rows: int, cols: int) -> np.ndarray:
    sub = fields.sub(key)
    data = sub.vector("data", rows * cols)
    return data.reshape(rows, cols)


def validate_camera_info(info: CameraInfo, path: str) -> CameraInfo:
    """Check intrinsics from any source (YAML file or a bag's CameraInfo) before use.

    Args:
        info: the intrinsics as read.
        path: where they came from (a file, or `bag:topic`), named in the error.

    Returns:
        The intrinsics, a 4-coefficient plumb_bob padded to 5.

    Raises:
        ConfigError: unknown model, wrong coefficient count, a focal length <= 0 or a
            non-finite value (a negative fx mirrors every projection: the tags would all be
            rejected and the run scored as if the camera were fine), or an empty image.
    """
    counts = DISTORTION_MODELS.get(info.distortion_model)
    if counts is None:
        raise ConfigError(path, "distortion_model",
                          f"unknown model {info.distortion_model!r} "
                          f"(expected {', '.join(DISTORTION_MODELS)})")
    if info.D.size not in counts:
        if info.distortion_model == "plumb_bob" and info.D.size == 4:
            info = CameraInfo(info.width, info.height, info.K, np.append(info.D, 0.0),
                              info.distortion_model, info.frame_id)
        else:
            raise ConfigError(path, "distortion_coefficients",
                              f"{info.distortion_model} takes {counts} coefficients, "
                              f"got {info.D.size}: {listed(info.D)}")
    if not (np.all(np.isfinite(info.K)) and np.all(np.isfinite(info.D))):
        field = "camera_matrix" if not np.all(np.isfinite(info.K)) else "distortion_coefficients"
        values = info.K if field == "camera_matrix" else info.D
        raise ConfigError(path, field, "values must be finite, got "
                          f"[{', '.join(f'{v:g}' for v in values.ravel())}]")
    if info.K[0, 0] <= 0 or info.K[1, 1] <= 0:
        raise ConfigError(path, "camera_matrix", "focal lengths must be > 0, got "
                          f"fx={info.K[0, 0]:g} fy={info.K[1, 1]:g}")
    if info.width <= 0 or info.height <= 0:
        raise ConfigError(path, "image_width", "image size must be > 0")
    # A principal point off the image projects every tag elsewhere than it is seen: the
    # run would reject every observation and report only "no pose".
    cx, cy = float(info.K[0, 2]), float(info.K[1, 2])
    if not (0.0 <= cx <= info.width and 0.0 <= cy <= info.height):
        raise ConfigError(path, "camera_matrix", f"principal point cx={cx:g} cy={cy:g} lies "
                          f"outside the {info.width}x{info.height} image")
    return info


def _from_ros(fields: Fields) -> CameraInfo:
    return CameraInfo(
        width=fields.integer("image_width", lo=1),
        height=fields.integer("image_height", lo=1),
        K=_matrix(fields, "camera_matrix", 3, 3),
        D=fields.sub("distortion_coefficients").vector("data"),
        distortion_model=fields.string("distortion_model"),
        frame_id=fields.string("camera_name", "camera"),
    )


def _from_kalibr(fields: Fields, camera: str) -> CameraInfo:
    cam = fields.sub(camera)
    model = cam.string("camera_model", "pinhole", choices=("pinhole",))
    del model
    kalibr = cam.string("distortion_model", choices=tuple(_KALIBR_MODELS))
    fx, fy, cx, cy = cam.vector("intrinsics", 4)
    width, height = (int(v) for v in cam.vector("resolution", 2))
    return CameraInfo(
        width=width, height=height,
        K=np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]),
        D=cam.vector("distortion_coeffs"),
        distortion_model=_KALIBR_MODELS[kalibr],
        frame_id=camera,
    )


def load_camera_info(path: str | Path, camera: str = "cam0") -> CameraInfo:
    """Load intrinsics from a ROS camera_info YAML or a Kalibr camchain (`camera` entry).

    Raises:
        ConfigError: naming the file and field.
    """
    data = load_yaml(path)
    fields = Fields(data, path)
    if camera in data and "intrinsics" in (data[camera] or {}):
        info = _from_kalibr(fields, camera)
    elif "camera_matrix" in data:
        info = _from_ros(fields)
    else:
        raise ConfigError(str(path), "", "neither a ROS camera_info YAML (camera_matrix) "
                          f"nor a Kalibr camchain ({camera}.intrinsics)")
    return validate_camera_info(info, str(path))


def camera_info_to_yaml(info: CameraInfo) -> dict[str, Any]:
    """Return the ROS camera_info YAML mapping that camera_calibration writes."""
    K = np.asarray(info.K, dtype=float)
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "image_width": int(info.width),
        "image_height": int(info.height),
        "camera_name": info.frame_id,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in K.reshape(-1)]},
        "distortion_model": info.distortion_model,
        "distortion_coefficients": {"rows": 1, "cols": int(info.D.size),
                                    "data": [float(v) for v in info.D]},
        "rectification_matrix": {"rows": 3, "cols": 3,
                                 "data": [float(v) for v in np.eye(3).reshape(-1)]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in P.reshape(-1)]},
    }


def save_camera_info(path: str | Path, info: CameraInfo) -> None:
    """Write a ROS camera_info YAML atomically."""
    dump_yaml(path, camera_info_to_yaml(info))
