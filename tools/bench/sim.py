"""The simulator against its own truth: rendered-tag pose accuracy, IMU drift, render speed.

    berth bench sim --json

- render-pose accuracy: 40 random boat poses in the pool (benchmark seed) from which at
  least two tags closer than 2 m are seen; each frame is rendered with the realistic
  sensor model, JPEG-encoded (q85) and decoded, tags are found with plain OpenCV (sub-pixel
  corners, no berth code), and multi-tag PnP gives the camera; error = distance to the
  true camera.
- IMU drift: the simulated IMU (boat.yaml noise) integrated from the true initial state
  over 5 s of a docking run, 20 benchmark noise seeds, without and with turn-on bias.
- render speed: frames/s at 1280x720, the renderer alone (two threads, realistic sensor,
  a short arc of poses toward the dock), with wall and CPU ms per frame: CPU time is the
  honest figure when other jobs share the machine. The pose-accuracy rate above mixes
  render, JPEG and detection.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import cv2
import gtsam
import numpy as np

from control.boat import load_boat
from planning.world import default_dataset_dir, load_world
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.family import aruco_dictionary, to_official_corners
from tags.frames import pose2d_to_pose3
from tags.pose import observe_tag, solve_multi_tag_pnp
from tags.rig import ImuNoise, load_rig
from tags.types import FloatArray, Pose3, TagObservation
from tools.bench.seeds import FIRST_BENCHMARK_SEED, benchmark_seeds

__all__ = ["render", "run"]

POSES = 40
IMU_SEEDS = 20
RENDER_FRAMES = 30
RENDER_THREADS = 2
# An IMU mounted rotated and off base_link, so the lever-arm terms are exercised too.
T_BASE_IMU = gtsam.Pose3(gtsam.Rot3.Ypr(0.3, 0.1, -0.2), np.array([0.05, -0.03, 0.04]))


def _opencv_corners(gray: np.ndarray) -> dict[int, FloatArray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 3
    params.cornerRefinementMinAccuracy = 0.01
    detector = cv2.aruco.ArucoDetector(aruco_dictionary("tag36h11"), params)
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return {}
    return {int(i): to_official_corners(c.reshape(4, 2)) for c, i in zip(corners, ids.ravel())}


def render_pose_accuracy(count: int, seed: int) -> dict[str, Any]:
    """Render `count` random frames with >= 2 tags < 2 m; PnP error vs the true camera."""
    from tools.sim.photometric import decode_jpeg, encode_jpeg
    from tools.sim.render import Renderer

    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    camera = CameraModel(load_camera_info(dataset / "camera.yaml"))
    rig = load_rig(dataset / "boat.yaml")
    renderer = Renderer(world, camera, rig.T_base_cam, seed=seed)
    rng = np.random.default_rng(seed)
    errors_m: list[float] = []
    rotations_deg: list[float] = []
    tried = failed = 0
    clock = time.perf_counter()
    while len(errors_m) + failed < count and tried < 50 * count:
        tried += 1
        x, y = float(rng.uniform(0.4, 1.8)), float(rng.uniform(-1.8, 1.8))
        # Facing the dock wall, within +-50 deg.
        heading = math.pi + float(rng.uniform(-0.87, 0.87))
        T_map_base = pose2d_to_pose3(x, y, heading)
        near = [t for t in renderer.visible_tags(T_map_base) if t.distance_m < 2.0]
        if len(near) < 2:
            continue
        image = decode_jpeg(encode_jpeg(renderer.render(T_map_base, tried * 66_666_667, 0.2),
                                        85))
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        near_ids = {t.tag_id for t in near}
        observations: list[TagObservation] = []
        for tag_id, corners in _opencv_corners(gray).items():
            if tag_id in near_ids:
                obs = observe_tag(0, tag_id, corners, world.tags.tags[tag_id].size_m, camera)
                if obs is not None:
                    observations.append(obs)
        solved = solve_multi_tag_pnp(observations, world.tags, camera) if observations else None
        if solved is None or len(observations) < 2:
            failed += 1
            continue
        T_map_cam: Pose3 = T_map_base.compose(rig.T_base_cam)
        errors_m.append(float(np.linalg.norm(solved[0].translation()
                                             - T_map_cam.translation())))
        rotations_deg.append(math.degrees(float(np.linalg.norm(
            T_map_cam.rotation().localCoordinates(solved[0].rotation())))))
    wall_s = time.perf_counter() - clock
    return {"frames": len(errors_m), "failed": failed, "seed": seed,
            "median_m": float(np.median(errors_m)) if errors_m else float("nan"),
            "p90_m": float(np.percentile(errors_m, 90)) if errors_m else float("nan"),
            "max_m": float(np.max(errors_m)) if errors_m else float("nan"),
            "rotation_median_deg": float(np.median(rotations_deg)) if rotations_deg
            else float("nan"),
            "render_fps": (len(errors_m) + failed) / wall_s if wall_s > 0 else float("nan")}


def render_speed(frames: int, seed: int) -> dict[str, Any]:
    """Time the renderer alone at 1280x720 on two threads: frames/s, wall and CPU ms."""
    from tools.sim.render import Renderer

    dataset = default_dataset_dir()
    camera = CameraModel(load_camera_info(dataset / "camera.yaml"))
    renderer = Renderer(load_world(dataset / "world.yaml"), camera,
                        load_rig(dataset / "boat.yaml").T_base_cam, seed=seed,
                        threads=RENDER_THREADS)
    # An arc toward the dock (tags, walls, water and sky all in view), turning at 0.3 rad/s.
    poses = [pose2d_to_pose3(1.2 - 0.04 * i, 0.3 * math.sin(0.2 * i), math.pi + 0.05 * i)
             for i in range(frames + 1)]
    renderer.render(poses[0], 0, yaw_rate_radps=0.3)
    loadavg = list(os.getloadavg())
    wall, cpu = time.perf_counter(), time.process_time()
    for i, pose in enumerate(poses[1:], start=1):
        renderer.render(pose, i * 66_666_667, yaw_rate_radps=0.3)
    wall_s, cpu_s = time.perf_counter() - wall, time.process_time() - cpu
    width, height = camera.size
    return {"frames": frames, "seed": seed, "threads": renderer.threads,
            "resolution": f"{width}x{height}", "fps": frames / wall_s,
            "wall_ms_per_frame": 1000.0 * wall_s / frames,
            "cpu_ms_per_frame": 1000.0 * cpu_s / frames,
            "loadavg_before": loadavg, "loadavg_after": list(os.getloadavg())}


def imu_drift(seeds: tuple[int, ...]) -> dict[str, Any]:
    """5 s dead-reckoning drift of the simulated IMU on a docking run, per noise seed."""
    from tools.sim.config import SimConfig, Subsystem, subsystem_rngs
    from tools.sim.motion import MotionModel, make_bobbing
    from tools.sim.run import sample_stamps_ns
    from tools.sim.sensors import ImuTurnOn, dead_reckon, imu_samples, simulate_imu_errors
    from tools.sim.world import simulate_world

    dataset = default_dataset_dir()
    config = SimConfig(seed=seeds[0], duration_s=8.0, images=False, progress=False)
    rngs = subsystem_rngs(config.seed)
    planar = simulate_world(config, load_boat(dataset / "boat.yaml"),
                            load_world(dataset / "world.yaml"), rngs)
    r = planar.result
    model = MotionModel(r.t_s, r.x_m, r.y_m, r.psi_rad,
                        make_bobbing(config.waves, rngs[Subsystem.WAVES]))
    stamps = sample_stamps_ns(200.0, 5.0)
    motion = model.evaluate(1.0 + stamps * 1e-9)
    R_base_imu = T_BASE_IMU.rotation().matrix()
    position, velocity, _ = motion.point_kinematics(T_BASE_IMU.translation())
    noise = ImuNoise()

    def drift(seed: int | None, turn_on: ImuTurnOn) -> float:
        errors = None if seed is None else simulate_imu_errors(
            len(stamps), 200.0, noise, turn_on, np.random.default_rng(seed))
        samples = imu_samples(stamps, motion, T_BASE_IMU, errors)
        estimate = dead_reckon(samples, motion.R_map_base[0] @ R_base_imu, position[0],
                               velocity[0])
        return float(np.linalg.norm(estimate[-1] - position[-1]))

    no_bias = [drift(s, ImuTurnOn(0.0, 0.0)) for s in seeds]
    with_bias = [drift(s, ImuTurnOn()) for s in seeds]
    return {"seeds": list(seeds), "motion_seed": seeds[0],
            "noise_free_m": drift(None, ImuTurnOn()),
            "no_bias": {"median_m": float(np.median(no_bias)),
                        "p90_m": float(np.percentile(no_bias, 90))},
            "with_turn_on_bias": {"median_m": float(np.median(with_bias)),
                                  "p90_m": float(np.percentile(with_bias, 90))}}


def run(quick: bool = False) -> dict[str, Any]:
    """Run the simulator benchmark (quick: 4 poses, 4 IMU seeds)."""
    loadavg_before = list(os.getloadavg())
    cv2.setNumThreads(1)
    return {"render_pose": render_pose_accuracy(4 if quick else POSES, FIRST_BENCHMARK_SEED),
            "imu_drift": imu_drift(benchmark_seeds(4 if quick else IMU_SEEDS)),
            "render_speed": render_speed(6 if quick else RENDER_FRAMES, FIRST_BENCHMARK_SEED),
            "loadavg_before": loadavg_before, "loadavg_after": list(os.getloadavg())}


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    p, d = result["render_pose"], result["imu_drift"]
    nb, wb = d["no_bias"], d["with_turn_on_bias"]
    speed = result.get("render_speed")
    speed_line = [] if speed is None else [
        f"- Renderer alone at {speed['resolution']} ({speed['threads']} threads, "
        f"{speed['frames']} frames, seed {speed['seed']}): {speed['fps']:.1f} frames/s, "
        f"{speed['wall_ms_per_frame']:.0f} ms wall and {speed['cpu_ms_per_frame']:.0f} ms "
        f"CPU per frame (load average {speed['loadavg_before'][0]:.2f} -> "
        f"{speed['loadavg_after'][0]:.2f}; under load the CPU time is the figure to "
        "compare)."]
    return "\n".join([
        "## simulator against its truth", "",
        f"`berth bench sim` — load average {result['loadavg_before'][0]:.2f} -> "
        f"{result['loadavg_after'][0]:.2f}.", "",
        f"- Rendered-tag pose accuracy: {p['frames']} random frames (seed {p['seed']}; "
        f"{p['failed']} more had < 2 tags found) with >= 2 tags < 2 m, realistic sensor "
        "model + JPEG q85, plain OpenCV corners, multi-tag PnP: camera position error "
        f"median {1000 * p['median_m']:.1f} mm, p90 {1000 * p['p90_m']:.1f} mm, max "
        f"{1000 * p['max_m']:.1f} mm; rotation median {p['rotation_median_deg']:.2f} deg. "
        f"Render + detect rate {p['render_fps']:.2f} frames/s at 1280x720 under the load "
        "above.",
        f"- IMU integrated from the true initial state over 5 s (docking run seed "
        f"{d['motion_seed']}, {len(d['seeds'])} noise seeds {d['seeds'][0]}-{d['seeds'][-1]}): "
        f"noise-free {1000 * d['noise_free_m']:.2f} mm; with boat.yaml noise and random walk "
        f"median {nb['median_m']:.2f} m (p90 {nb['p90_m']:.2f} m); with turn-on bias too "
        f"median {wb['median_m']:.2f} m (p90 {wb['p90_m']:.2f} m).", *speed_line, ""])
