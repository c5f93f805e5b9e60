"""How often the best IPPE solution of a single tag is the wrong (mirrored) branch.

A small or far tag seen nearly head-on constrains its tilt so weakly that pixel noise can
make the mirrored planar pose reproject better than the true one: the "flip" the
estimator has to survive. `measure_wrong_branch_rate` renders frames from seeded poses
across the pool with the realistic sensor model and JPEG, detects the tags, runs IPPE on
each, and counts, per camera-to-tag distance bin, how often the lower-error solution is
the one further (in rotation) from the truth.

Run `python -m tools.sim.ambiguity --frames 200` for the table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from planning.world import WorldConfig
from tags.camera import CameraModel
from tags.family import aruco_dictionary, to_official_corners
from tags.frames import pose2d_to_pose3
from tags.pose import observe_tag
from tags.refine import refine_corners_on_edges
from tags.types import Corners, Image, Pose3
from tools.errors import ToolError
from tools.sim.photometric import decode_jpeg, encode_jpeg
from tools.sim.render import Renderer

__all__ = ["DistanceBin", "default_detector", "main", "measure_wrong_branch_rate"]

Detector = Callable[[Image], dict[int, Corners]]
"""Image -> {tag id: 4x2 corners in the official order, raw pixels}."""


@dataclass(frozen=True)
class DistanceBin:
    """Wrong-branch statistics of the tags seen within one distance range.

    Attributes:
        lo_m, hi_m: camera-to-tag-centre distance range, m.
        observations: detected tags with two IPPE solutions in this range.
        wrong_branch: those whose best solution was the wrong branch.
        single_solution: detected tags for which IPPE gave one solution only.
        median_ratio: median ratio of best to second reprojection error (closer to 1:
            more ambiguous).
    """

    lo_m: float
    hi_m: float
    observations: int
    wrong_branch: int
    single_solution: int
    median_ratio: float

    @property
    def rate(self) -> float:
        """Fraction of observations whose best solution is the wrong branch (NaN if none)."""
        return self.wrong_branch / self.observations if self.observations else float("nan")


def default_detector(camera: CameraModel, edge_refinement: bool = True) -> Detector:
    """Return plain OpenCV aruco (sub-pixel corners), optionally with berth's edge fits.

    Args:
        camera: the lens (edge fits run in undistorted pixels).
        edge_refinement: refine corners with `tags.refine.refine_corners_on_edges`.
    """
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 3
    detector = cv2.aruco.ArucoDetector(aruco_dictionary("tag36h11"), params)

    def detect(image: Image) -> dict[int, Corners]:
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        corners, ids, _ = detector.detectMarkers(gray)
        out: dict[int, Corners] = {}
        if ids is None:
            return out
        for quad, tag_id in zip(corners, ids.ravel()):
            official = to_official_corners(quad.reshape(4, 2))
            refined = (refine_corners_on_edges(gray, official, camera) if edge_refinement
                       else None)
            out[int(tag_id)] = official if refined is None else refined
        return out

    return detect


def _rotation_error_rad(T_a: Pose3, T_b: Pose3) -> float:
    return float(np.linalg.norm(T_a.rotation().localCoordinates(T_b.rotation())))


def random_poses(world: WorldConfig, count: int, rng: np.random.Generator) -> list[Pose3]:
    """Draw boat poses across the pool: any heading, wave roll/pitch up to 3 deg.

    Args:
        world: the pool (poses keep 0.25 m from the walls and stay out of the dock).
        count: how many.
        rng: randomness.
    """
    pool = world.pool
    poses: list[Pose3] = []
    while len(poses) < count:
        x = rng.uniform(max(pool.x_min_m, 0.0) + 0.25, pool.x_max_m - 0.25)
        y = rng.uniform(pool.y_min_m + 0.25, pool.y_max_m - 0.25)
        roll, pitch = rng.uniform(-math.radians(3.0), math.radians(3.0), size=2)
        poses.append(pose2d_to_pose3(x, y, rng.uniform(-math.pi, math.pi),
                                     z_m=rng.uniform(-0.01, 0.01), roll_rad=roll,
                                     pitch_rad=pitch))
    return poses


def measure_wrong_branch_rate(
    renderer: Renderer,
    poses: Sequence[Pose3],
    bin_edges_m: Sequence[float] = (0.0, 1.0, 2.0, 3.0, 4.0),
    detector: Detector | None = None,
    frame_period_ns: int = 66_666_667,
    jpeg_quality: int = 85,
) -> tuple[DistanceBin, ...]:
    """Render a frame per pose, run IPPE on every detected tag, count wrong best branches.

    A detection counts as wrong-branch when the rotation error (vs the true T_cam_tag)
    of the lower-reprojection-error solution exceeds that of the other solution.

    Args:
        renderer: the camera (its photometric config sets the noise).
        poses: boat poses T_map_base, one frame each.
        bin_edges_m: distance bin edges, m (increasing).
        detector: corner detector (default: `default_detector`).
        frame_period_ns: time between frames (exposure schedule, noise seeds), ns.
        jpeg_quality: JPEG quality applied before detection, as the bags carry frames.

    Returns:
        One `DistanceBin` per consecutive pair of edges.

    Raises:
        ToolError: if the bin edges are not increasing.
    """
    edges = np.asarray(bin_edges_m, dtype=float)
    if edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ToolError(f"bin edges must increase, got {list(bin_edges_m)}")
    detect = detector or default_detector(renderer.camera)
    counts = np.zeros((edges.size - 1, 3), dtype=int)
    ratios: list[list[float]] = [[] for _ in range(edges.size - 1)]
    for index, T_map_base in enumerate(poses):
        stamp_ns = index * frame_period_ns
        truth = {t.tag_id: t for t in renderer.visible_tags(T_map_base)}
        if not truth:
            continue
        image = decode_jpeg(encode_jpeg(renderer.render(T_map_base, stamp_ns), jpeg_quality))
        for tag_id, corners in detect(image).items():
            true = truth.get(tag_id)
            if true is None:
                continue
            k = int(np.searchsorted(edges, true.distance_m, side="right")) - 1
            if not 0 <= k < edges.size - 1:
                continue
            spec = renderer.world.tags.tags[tag_id]
            observation = observe_tag(stamp_ns, tag_id, corners, spec.size_m, renderer.camera)
            if observation is None:
                continue
            if len(observation.solutions) < 2:
                counts[k, 2] += 1
                continue
            best, second = observation.solutions[:2]
            counts[k, 0] += 1
            if (_rotation_error_rad(true.T_cam_tag, best.T_cam_tag)
                    > _rotation_error_rad(true.T_cam_tag, second.T_cam_tag)):
                counts[k, 1] += 1
            ratios[k].append(best.reprojection_rms_px / max(second.reprojection_rms_px, 1e-12))
    return tuple(
        DistanceBin(float(edges[k]), float(edges[k + 1]), int(counts[k, 0]), int(counts[k, 1]),
                    int(counts[k, 2]),
                    float(np.median(ratios[k])) if ratios[k] else float("nan"))
        for k in range(edges.size - 1))


def main(argv: Sequence[str] | None = None) -> int:
    """Print the wrong-branch rate per distance bin as JSON.

    Example: `python -m tools.sim.ambiguity --frames 200 --seed 0`.
    """
    from planning.world import default_dataset_dir, load_world
    from tags.camera_yaml import load_camera_info
    from tags.rig import load_rig

    parser = argparse.ArgumentParser(prog="python -m tools.sim.ambiguity",
                                     description="Measure the IPPE wrong-branch rate.")
    parser.add_argument("--frames", type=int, default=200, help="frames to render")
    parser.add_argument("--seed", type=int, default=0, help="poses, noise and scene seed")
    parser.add_argument("--resolution", default="1280x720", help="WxH")
    parser.add_argument("--no-edge-refinement", action="store_true",
                        help="use OpenCV's sub-pixel corners as they are")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    folder = default_dataset_dir()
    world = load_world(folder / "world.yaml")
    camera = CameraModel(load_camera_info(folder / "camera.yaml")).scaled(width, height)
    renderer = Renderer(world, camera, load_rig(folder / "boat.yaml").T_base_cam, seed=args.seed)
    poses = random_poses(world, args.frames, np.random.default_rng([args.seed, 0xA4B]))
    detector = default_detector(camera, edge_refinement=not args.no_edge_refinement)
    bins = measure_wrong_branch_rate(renderer, poses, detector=detector)
    print(json.dumps([{"range_m": [b.lo_m, b.hi_m], "observations": b.observations,
                       "wrong_branch": b.wrong_branch, "rate": b.rate,
                       "single_solution": b.single_solution,
                       "median_error_ratio": b.median_ratio} for b in bins], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
