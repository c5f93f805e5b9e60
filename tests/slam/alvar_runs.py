"""ar_track_alvar runs from tools.sim for the estimator tests, and fg's errors on them."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

from slam.trajectory import read_tum
from tools.replay.run import DetectionSource, EstimatorRun, ReplayConfig, replay
from tools.sim.alvar import AlvarMode, FlipSource
from tools.sim.config import SimConfig
from tools.sim.run import run_simulation


def simulate_alvar(out: Path, seed: int, duration_s: float,
                   mode: AlvarMode = AlvarMode.BUNDLE,
                   flips: FlipSource = FlipSource.MIRROR) -> Path:
    """Simulate a docking run with ar_track_alvar poses (no images) into out; return out."""
    with contextlib.redirect_stdout(io.StringIO()):
        run_simulation(SimConfig(seed=seed, duration_s=duration_s, alvar=True,
                                 alvar_mode=mode, alvar_flips=flips, images=False,
                                 progress=False), out)
    return out


def replay_fg(out: Path) -> EstimatorRun:
    """Replay a simulated run's detections through fg; return its run."""
    return replay(ReplayConfig(bags=(out / "run.bag",), estimators=("fg",),
                               detections=DetectionSource.PRECOMPUTED, write_mcap=False,
                               progress=False)).runs[0]


def errors_between_m(run: EstimatorRun, out: Path, from_s: float, to_s: float) -> np.ndarray:
    """Return the run's position errors against the truth, from_s..to_s after its start, m."""
    estimate = run.trajectory
    truth = read_tum(out / "truth.tum")
    t0_ns = truth.stamps_ns[0]
    window = (estimate.stamps_ns >= t0_ns + round(from_s * 1e9)) & \
        (estimate.stamps_ns <= t0_ns + round(to_s * 1e9))
    index = np.clip(np.searchsorted(truth.stamps_ns, estimate.stamps_ns[window]), 0,
                    len(truth.stamps_ns) - 1)
    return np.asarray(np.linalg.norm(estimate.positions_xyz[window]
                                     - truth.positions_xyz[index], axis=1))


def reinitialised_s(run: EstimatorRun, out: Path) -> list[float]:
    """Return when the run re-initialised, s after the truth's start."""
    t0_ns = read_tum(out / "truth.tum").stamps_ns[0]
    assert run.history is not None
    return [(s - t0_ns) * 1e-9 for s in run.history.reinitialisation_stamps_ns()]
