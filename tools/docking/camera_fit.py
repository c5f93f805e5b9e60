"""Fit the fast camera's detection model to berth's detector on rendered frames.

    python -m tools.docking.camera_fit --seed 11 --runs 6 --every 20      # fit
    python -m tools.docking.camera_fit --seed 12 --runs 3 --check         # check a fit

Along truth-in-the-loop docking runs (`berth dock-mc` starts of `--seed`, a development
seed), every `--every`-th recorded row is rendered from the true pose, JPEG-compressed and
detected by berth's detector (`tools.docking.render_camera`). Each tag that
`tools.sim.alvar.visible_tags` admits under the fast camera's loose bounds becomes one
sample: its shortest projected side, its view angle, and whether the detector found it.
The fit maximises the likelihood of (1 - dropout) * sigmoid((side - side50) / side_scale)
* sigmoid((angle50 - angle) / angle_scale) over those samples (scipy, Nelder-Mead);
`--check` prints how many tags the current `FastCameraNoise` expects against how many were
found. The defaults in `tools.docking.camera` are the fit of `--seed 11 --runs 6 --every 20`
made with looser bounds (4 px, 89 deg, 8 m); with the fast camera's own bounds the same
samples fit within 0.1 px, 0.1 deg and 0.1 % of them (12.67 px / 3.39, 65.9 deg / 5.64,
4.2 % dropout), and the defaults expect 1.003x the tags found there. On seed 12
(3 runs): 1.08x.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["collect", "fit", "main"]


def collect(seed: int, runs: int, every: int) -> list[dict[str, Any]]:
    """Return one sample per admitted tag and rendered frame along `runs` docking runs."""
    from control.boat import load_boat
    from planning.world import default_dataset_dir, load_world
    from tags.camera import CameraModel
    from tags.camera_yaml import load_camera_info
    from tags.frames import pose2d_to_pose3
    from tools.docking.camera import FastCameraNoise, tag_view
    from tools.docking.loop import LoopConfig, run_loop
    from tools.docking.montecarlo import McConfig, sample_runs
    from tools.docking.render_camera import RenderCamera
    from tools.sim.alvar import visible_tags

    dataset = default_dataset_dir()
    world, boat = load_world(dataset / "world.yaml"), load_boat(dataset / "boat.yaml")
    camera = CameraModel(load_camera_info(dataset / "camera.yaml"))
    bounds = FastCameraNoise().visibility
    render = RenderCamera.for_world(world, camera, boat.rig.T_base_cam, seed)
    samples: list[dict[str, Any]] = []
    for spec in sample_runs(McConfig(starts=runs, seed=seed, estimator="truth",
                                     max_drift_mps=0.05), world, boat):
        rows = run_loop(LoopConfig(spec.start, estimator="truth", current_mps=spec.current_mps,
                                   seed=spec.seed, duration_s=60.0), world, boat).rows
        for i in range(0, len(rows["t_s"]), every):
            T_map_cam = pose2d_to_pose3(float(rows["x_m"][i]), float(rows["y_m"][i]),
                                        float(rows["psi_rad"][i])).compose(boat.rig.T_base_cam)
            found = {o.tag_id for o in render.observe(int(rows["t_s"][i] * 1e9), T_map_cam,
                                                       float(rows["r_radps"][i]), 0.0)}
            for tag, T_cam_tag in visible_tags(T_map_cam, world, camera, bounds):
                _, side_px, angle_deg = tag_view(camera, T_cam_tag, tag.size_m)
                samples.append({"run": spec.index, "t_s": float(rows["t_s"][i]),
                                "id": tag.tag_id, "side_px": side_px, "angle_deg": angle_deg,
                                "found": tag.tag_id in found})
        print(f"run {spec.index}: {len(samples)} samples", file=sys.stderr, flush=True)
    return samples


def _probability(w: Sequence[float] | np.ndarray, side: np.ndarray, angle: np.ndarray
                 ) -> np.ndarray:
    side50, side_scale, angle50, angle_scale, top = w
    size = 1.0 / (1.0 + np.exp(-(side - side50) / max(side_scale, 0.1)))
    view = 1.0 / (1.0 + np.exp(-(angle50 - angle) / max(angle_scale, 0.1)))
    out: np.ndarray = np.clip(top * size * view, 1e-6, 1.0 - 1e-6)
    return out


def fit(samples: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Return the maximum-likelihood detection model of the samples."""
    from scipy.optimize import minimize

    side = np.array([s["side_px"] for s in samples])
    angle = np.array([s["angle_deg"] for s in samples])
    found = np.array([float(s["found"]) for s in samples])

    def nll(w: np.ndarray) -> float:
        p = _probability(w, side, angle)
        return -float(np.sum(found * np.log(p) + (1.0 - found) * np.log(1.0 - p)))

    w = minimize(nll, np.array([16.0, 3.0, 65.0, 5.0, 0.97]), method="Nelder-Mead",
                 options={"maxiter": 4000, "xatol": 1e-3, "fatol": 1e-3}).x
    return {"side50_px": float(w[0]), "side_scale_px": float(w[1]),
            "angle50_deg": float(w[2]), "angle_scale_deg": float(w[3]),
            "dropout_probability": float(1.0 - w[4]), "samples": len(samples),
            "found": int(found.sum())}


def check(samples: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Return the tags the current FastCameraNoise expects beside those found."""
    from tools.docking.camera import FastCameraNoise

    noise = FastCameraNoise()
    expected = sum(noise.detection_probability(s["side_px"], s["angle_deg"]) for s in samples)
    found = sum(bool(s["found"]) for s in samples)
    return {"samples": len(samples), "expected": expected, "found": found,
            "ratio": expected / found if found else math.nan}


def main(argv: Sequence[str] | None = None) -> int:
    """Collect samples on a development seed; print the fit (or the check) as JSON."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seed", type=int, default=11, help="development seed (< 1000)")
    parser.add_argument("--runs", type=int, default=6)
    parser.add_argument("--every", type=int, default=20, help="rendered rows: every Nth")
    parser.add_argument("--check", action="store_true", help="check the current model")
    args = parser.parse_args(argv)
    if args.seed >= 1000:
        parser.error("fit on a development seed (< 1000); benchmark seeds stay held out")
    samples = collect(args.seed, args.runs, args.every)
    print(json.dumps(check(samples) if args.check else fit(samples)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
