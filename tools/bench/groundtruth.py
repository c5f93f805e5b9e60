"""Ground truth from the overhead video against the simulator's own truth.

    berth bench groundtruth --json

Docking runs on benchmark seeds, rendered by `berth sim --overhead` (nadir, drone drift and
yaw, glare, light wander, mp4v), extracted by `berth groundtruth`'s library call:

- 4K at 10 m: 3840x2160, ground sampling 2 * 10 m * tan(82.1 deg / 2) / 3840 px (the DJI
  Mini's field of view): position / heading error vs truth.tum (interpolated at each
  frame's stamp), % of frames measured, frames/s.
- 1080p at the thesis's 2.8 mm/px, 60 s: the same, and the sync offset found from the IMU gyro
  of the run's bag against the truth (the sim stamps frame k at start + k / fps).
- 1080p with the camera tilted 15 deg off nadir (12 pitch, 9 roll) and the markers on a
  deck 0.1 m above the water: the homography with the markers carried through the camera
  pose (overhead_camera.yaml given), beside the same clip without the camera (the parallax
  left in) and with the nadir similarity forced.
- 1080p with a 30 ms rolling-shutter readout: both markers brought to the frame's middle
  row's time (readout from overhead_camera.yaml), beside the same clip read as a global
  shutter.
- 1080p hard footage, every hard option of the renderer on (`tools.sim.overhead.hard_footage`):
  a roof over the berth (hides the boat as it docks), an 8 px gust motion blur on 10 % of
  the frames, cloud shadows taking half the light, JPEG q40 blocking, the camera tilted 10 deg
  with the markers 0.1 m up, a 30 ms rolling shutter; frames that cannot be measured must be
  dropped. Beside the share of all frames measured, the share of the frames in which the
  renderer's truth (overhead.csv `markers_visible`) has both markers in view and clear of
  the roof, and how many frames were measured where it says they are not.

Frames/s is extraction only (decode + measure, no preview), one process, under the
machine's load at the time (recorded).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from tools.bench.seeds import benchmark_seeds

__all__ = ["render", "run"]

HFOV_DEG = 82.1
ALTITUDE_M = 10.0


def _case(name: str, seed: int, width: int, height: int, metres_per_px: float,
          duration_s: float, sync: bool, options: dict[str, Any] | None = None,
          variants: tuple[tuple[str, dict[str, Any]], ...] = (("", {}),),
          hard: bool = False) -> list[dict[str, Any]]:
    """Simulate one run with its overhead video, extract the truth per variant, score it.

    Args:
        name: the video's row name.
        seed: the benchmark seed.
        width, height, metres_per_px, duration_s: the video.
        sync: also score the sync offset from the run's IMU gyro.
        options: OverheadSettings fields to set (tilt, readout, ...).
        variants: (suffix, how to extract) per row: `camera` (default True: pass
            overhead_camera.yaml), `readout` (default True: its readout), `mapping`.
        hard: every hard-footage option on.
    """
    import dataclasses

    from planning.world import load_world
    from slam.trajectory import read_tum
    from tags.camera_yaml import load_camera_info
    from tags.rig import load_rig
    from tools.groundtruth import (
        GroundtruthSettings,
        extract_groundtruth,
        load_circle_centre,
        load_markers,
        load_occluders,
        reference_geometry,
    )
    from tools.groundtruth.config import load_readout_s
    from tools.groundtruth.plane import MappingModel
    from tools.groundtruth.sync import gyro_from_bag, synchronise
    from tools.sim.config import SimConfig
    from tools.sim.overhead import OverheadSettings, circle_position_map, hard_footage
    from tools.sim.run import run_simulation

    settings = OverheadSettings(width_px=width, height_px=height, metres_per_px=metres_per_px,
                                altitude_m=ALTITUDE_M)
    if hard:
        settings = hard_footage(settings)
    settings = dataclasses.replace(settings, **(options or {}))
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="berth_gt_") as tmp:
        sim_dir = Path(tmp) / "sim"
        run_simulation(SimConfig(seed=seed, duration_s=duration_s, images=False,
                                 overhead=True, progress=False,
                                 overhead_settings=settings), sim_dir)
        world = load_world(sim_dir / "world.yaml")
        refs = reference_geometry(world, load_circle_centre(sim_dir / "world.yaml",
                                                            circle_position_map(world)),
                                  load_occluders(sim_dir / "world.yaml"))
        truth = read_tum(sim_dir / "truth.tum")
        visible = _visible(sim_dir / "overhead.csv")
        camera_path = sim_dir / "overhead_camera.yaml"
        for suffix, how in variants:
            result = extract_groundtruth(
                sim_dir / "overhead.mp4", Path(tmp) / "gt", refs,
                load_markers(sim_dir / "boat.yaml"),
                GroundtruthSettings(mapping=MappingModel(how.get("mapping", "auto"))),
                camera=load_camera_info(camera_path) if how.get("camera", True) else None,
                readout_s=load_readout_s(camera_path) if how.get("readout", True) else 0.0,
                preview=False)
            out = _score(result, truth)
            out.update({"name": name + suffix, "seed": seed, "size_px": [width, height],
                        "metres_per_px": metres_per_px, "duration_s": duration_s,
                        "options": {k: v for k, v in dataclasses.asdict(settings).items()
                                    if k in _REPORTED_OPTIONS}, "extraction": dict(how)})
            if visible is not None and len(visible) == result.frames:
                measured = result.poses.measured
                out["visible_frames"] = int(np.count_nonzero(visible))
                out["measured_of_visible_pct"] = (
                    100.0 * int(np.count_nonzero(measured & visible))
                    / max(1, int(np.count_nonzero(visible))))
                out["measured_not_visible"] = int(np.count_nonzero(measured & ~visible))
            if sync and not rows:
                rig = load_rig(sim_dir / "boat.yaml")
                gyro = gyro_from_bag(sim_dir / "run.bag",
                                     np.asarray(rig.T_base_imu.rotation().matrix()))
                found = synchronise(result.poses.video_time_s, result.poses.heading_rad, gyro)
                out["sync_error_ms"] = 1000.0 * (found.offset_s - truth.stamps_ns[0] * 1e-9)
                out["sync_sigma_ms"] = 1000.0 * found.sigma_s
            rows.append(out)
    return rows


_REPORTED_OPTIONS = ("dock_roof", "motion_blur_px", "cloud_shadow_depth", "jpeg_quality",
                     "tilt_pitch_deg", "tilt_roll_deg", "marker_height_m", "readout_s")


def _visible(csv_path: Path) -> np.ndarray | None:
    """Return overhead.csv's per-frame markers_visible (the renderer's truth), if recorded."""
    lines = csv_path.read_text().splitlines()
    header = lines[0].split(",")
    if "markers_visible" not in header:
        return None
    column = header.index("markers_visible")
    values = [line.split(",")[column] for line in lines[1:]]
    if any(v == "" for v in values):
        return None
    return np.array([v == "1" for v in values])


def _score(result: Any, truth: Any) -> dict[str, Any]:
    """Return one extraction's errors against the simulator's truth (at each pose's time)."""
    poses = result.poses
    keep = poses.measured
    # The sim stamps frame k at start + k / fps; a pose's video time is its own.
    stamps_ns = truth.stamps_ns[0] + np.round(poses.video_time_s[keep] * 1e9).astype(np.int64)
    yaw = np.unwrap(Rotation.from_quat(truth.orientations_quat_xyzw).as_euler("xyz")[:, 2])
    x = np.interp(stamps_ns, truth.stamps_ns, truth.positions_xyz[:, 0])
    y = np.interp(stamps_ns, truth.stamps_ns, truth.positions_xyz[:, 1])
    psi = np.interp(stamps_ns, truth.stamps_ns, yaw)
    error_mm = 1000.0 * np.hypot(poses.x_m[keep] - x, poses.y_m[keep] - y)
    heading_deg = np.degrees(np.abs(np.angle(np.exp(1j * (poses.heading_rad[keep] - psi)))))
    return {"frames": result.frames, "measured": result.measured,
            "dropped": dict(sorted(result.dropped.items())),
            "measured_pct": 100.0 * result.measured / max(1, result.frames),
            "position_mm": _stats(error_mm), "heading_deg": _stats(heading_deg),
            "frames_per_s": result.frames / result.wall_s}


def _stats(values: np.ndarray) -> dict[str, float]:
    if len(values) == 0:
        return {"median": math.nan, "p95": math.nan, "max": math.nan}
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)),
            "max": float(np.max(values))}


def run(quick: bool = False) -> dict[str, Any]:
    """Score the video truth on benchmark seeds: nadir 4K and 1080p, tilt, shutter, hard."""
    loadavg_before = list(os.getloadavg())
    seed_4k, seed_hd, seed_hard, seed_tilt, seed_shutter = benchmark_seeds(5)
    gsd_4k = 2.0 * ALTITUDE_M * math.tan(math.radians(HFOV_DEG / 2.0)) / 3840
    tilt = {"tilt_pitch_deg": 12.0, "tilt_roll_deg": 9.0, "marker_height_m": 0.1}
    cases = [
        *_case("4K at 10 m", seed_4k, 3840, 2160, gsd_4k, 2.0 if quick else 6.0, False),
        # 60 s: issue 15 states the sync target for 60 s of docking.
        *_case("1080p, 2.8 mm/px", seed_hd, 1920, 1080, 0.0028, 6.0 if quick else 60.0, True),
        *_case("1080p, tilted 15 deg, markers 0.1 m up", seed_tilt, 1920, 1080, 0.0028,
               3.0 if quick else 10.0, False, tilt,
               (("", {}), (", no camera (parallax left in)", {"camera": False}),
                (", similarity forced", {"mapping": "similarity"}))),
        *_case("1080p, rolling shutter 30 ms", seed_shutter, 1920, 1080, 0.0028,
               3.0 if quick else 10.0, False, {"readout_s": 0.03},
               (("", {}), (", read as a global shutter", {"readout": False}))),
        *_case("1080p, hard: every option (roof, blur, clouds, JPEG q40, tilt 10 deg, "
               "rolling shutter 30 ms)", seed_hard, 1920, 1080, 0.0028,
               4.0 if quick else 20.0, False, hard=True),
    ]
    return {"cases": cases, "quick": quick,
            "seeds": [seed_4k, seed_hd, seed_tilt, seed_shutter, seed_hard],
            "loadavg_before": loadavg_before, "loadavg_after": list(os.getloadavg())}


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    lines = [
        "## ground truth from the overhead video", "",
        f"`berth bench groundtruth` — seeds {result['seeds']}, load average "
        f"{result['loadavg_before'][0]:.2f} -> {result['loadavg_after'][0]:.2f}"
        + (" (quick)" if result.get("quick") else "") + ".", "",
        "| video | frames | measured | measured of visible | dropped | position median / p95 "
        "(mm) | heading median / p95 (deg) | frames/s | sync error (ms) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for case in result["cases"]:
        p, h = case["position_mm"], case["heading_deg"]
        sync = (f"{case['sync_error_ms']:+.1f} (sigma {case['sync_sigma_ms']:.1f})"
                if "sync_error_ms" in case else "-")
        dropped = ", ".join(f"{k} {v}" for k, v in case["dropped"].items()) or "-"
        of_visible = (f"{case['measured_of_visible_pct']:.1f} % of {case['visible_frames']} "
                      f"({case['measured_not_visible']} measured while hidden)"
                      if "measured_of_visible_pct" in case else "-")
        # A case that measured no frame (the similarity forced on a tilted view) has no
        # error statistics.
        position = (f"{p['median']:.2f} / {p['p95']:.2f}" if p and p.get("median") is not None
                    else "-")
        heading = (f"{h['median']:.3f} / {h['p95']:.3f}" if h and h.get("median") is not None
                   else "-")
        lines.append(f"| {case['name']} ({case['duration_s']:g} s) | {case['frames']} | "
                     f"{case['measured_pct']:.1f} % | {of_visible} | {dropped} | "
                     f"{position} | {heading} | {case['frames_per_s']:.1f} | {sync} |")
    lines += ["", "Measured of visible: the share of the frames in which the renderer's truth "
              "has both markers wholly in view and clear of the dock roof (a hidden boat is "
              "dropped, never guessed; sun glare washing a marker out is not counted as "
              "hiding it). Measured while hidden: frames measured although a marker was at "
              "least partly under the roof.",
              "", "Targets (issue 15): 4K at 10 m median <= 2.5 mm, heading <= 0.4 deg, "
              "p95 <= 6 mm / 1 deg; every hard option on: median <= 5 mm, >= 95 % measured; sync "
              "within 5 ms (from 60 s of docking); >= 30 frames/s at 1080p, >= 10 at 4K."]
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    from tools.bench.registry import standalone_main

    sys.exit(standalone_main("tools.bench.groundtruth", __doc__ or "", run, render))
