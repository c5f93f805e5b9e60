"""The tags bench's calibration part: the real checkerboard set against the authors'
intrinsics, and rendered fisheye boards against the lens they were rendered with."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from tags.calibrate import CalibrationModel, Checkerboard, calibrate_camera
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.images import load_image_gray
from tags.synthetic import random_board_pose, render_checkerboard, textured_background
from tags.types import Image
from tools.bench.seeds import FIRST_BENCHMARK_SEED

__all__ = ["AUTHOR_INTRINSICS", "calibration"]

ROOT = Path(__file__).resolve().parents[2]
POOL = ROOT / "datasets" / "pool"
PHOTOS = ROOT / ".." / "shared" / "realdata" / "swatbotics_apriltag" / "mapping_feb_2014"
AUTHOR_INTRINSICS = {"fx": 765.00, "fy": 764.18, "cx": 393.72, "cy": 304.66}


def calibration(quick: bool, seed: int = FIRST_BENCHMARK_SEED) -> dict[str, Any]:
    """Calibrate the real checkerboard set and rendered fisheye boards; compare."""
    out: dict[str, Any] = {}
    folder = PHOTOS / "calibration"
    if folder.is_dir():
        views = [(p.name, load_image_gray(p)) for p in sorted(folder.glob("IMG_*.JPG"))]
        result = calibrate_camera(views, Checkerboard(7, 5, 0.03), CalibrationModel.PINHOLE)
        K = result.camera_info.K
        ours = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
        out["real_checkerboard"] = {
            "views_used": len(result.per_image_rms_px), "dropped": result.dropped,
            "rms_px": result.rms_px,
            **{k: float(v) for k, v in ours.items()},
            "rel_error_pct": {k: 100.0 * (float(ours[k]) - ref) / ref
                              for k, ref in AUTHOR_INTRINSICS.items()},
        }
    camera = CameraModel(load_camera_info(POOL / "camera.yaml")).scaled(960, 540)
    board = Checkerboard(9, 6, 0.05)
    rng = np.random.default_rng(seed)
    views = []
    for index in range(6 if quick else 12):
        views.append((f"view{index}", _fisheye_board_view(camera, board, rng)))
    result = calibrate_camera(views, board, CalibrationModel.FISHEYE)
    fitted = CameraModel(result.camera_info)
    rays = np.array([[math.sin(a), 0.0, math.cos(a)] for a in np.radians(np.arange(0, 80, 5))])
    out["rendered_fisheye"] = {
        "views_used": len(result.per_image_rms_px), "dropped": result.dropped,
        "rms_px": result.rms_px,
        "true": {"K": camera.K.tolist(), "D": camera.D.tolist()},
        "recovered": {"K": result.camera_info.K.tolist(), "D": result.camera_info.D.tolist()},
        "focal_rel_error_pct": float(100.0 * (result.camera_info.K[0, 0] - camera.K[0, 0])
                                     / camera.K[0, 0]),
        "max_projection_diff_px_0_60deg": float(
            np.abs(fitted.project(rays) - camera.project(rays)).max()),
    }
    return out


def _fisheye_board_view(camera: CameraModel, board: Checkerboard,
                        rng: np.random.Generator) -> Image:
    T = random_board_pose(rng, board.cols, board.rows, board.square_m, 55.0, (0.45, 0.8))
    w, h = camera.size
    image, _ = render_checkerboard(camera, T, board.cols, board.rows, board.square_m,
                                   textured_background(w, h, rng, 160.0), supersample=2,
                                   noise_std=1.5, rng=rng)
    return image
