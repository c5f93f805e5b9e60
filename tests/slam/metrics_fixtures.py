"""Synthetic trajectories shared by the metrics tests."""

from __future__ import annotations

import numpy as np

from slam.trajectory import Trajectory
from tags.frames import quat_xyzw_from_rot


def rot_z(yaw_rad: float) -> np.ndarray:
    """Return the rotation about z by `yaw_rad`."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Return a uniformly random rotation matrix."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def boat_truth(duration_s: float = 20.0, rate_hz: float = 30.0, t0_s: float = 1000.0,
               wobble: bool = True) -> Trajectory:
    """Return a boat-like 3-D trajectory: a lazy figure on the pool with roll/pitch wobble."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    x = 1.0 + 0.6 * np.sin(0.3 * t)
    y = 1.2 * np.sin(0.15 * t)
    z = 0.02 * np.sin(1.3 * t) if wobble else np.zeros_like(t)
    heading = 0.3 * t + 0.4 * np.sin(0.2 * t)
    roll = 0.03 * np.sin(2.1 * t) if wobble else np.zeros_like(t)
    quats = []
    for k in range(len(t)):
        R = rot_z(heading[k]) @ np.array([[1, 0, 0], [0, np.cos(roll[k]), -np.sin(roll[k])],
                                          [0, np.sin(roll[k]), np.cos(roll[k])]])
        quats.append(quat_xyzw_from_rot(R))
    stamps_ns = np.round((t0_s + t) * 1e9).astype(np.int64)
    return Trajectory(stamps_ns, np.stack([x, y, z], axis=1), np.array(quats))


def noisy_copy(truth: Trajectory, rng: np.random.Generator, sigma_m: float = 0.01,
               sigma_rad: float = 0.01) -> Trajectory:
    """Return `truth` with Gaussian position noise and small random rotation errors."""
    positions = truth.positions_xyz + rng.normal(scale=sigma_m, size=truth.positions_xyz.shape)
    quats = truth.orientations_quat_xyzw + rng.normal(scale=sigma_rad / 2,
                                                      size=truth.orientations_quat_xyzw.shape)
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    return Trajectory(truth.stamps_ns.copy(), positions, quats)
