"""A bundled ar_track_alvar start is held until the gyro confirms it (slam.start_hold)."""

from __future__ import annotations

import functools
from pathlib import Path

import gtsam
import numpy as np
import pytest

import slam.start_hold as start_hold
import tools.replay.run as replay_run
from slam import EstimatorConfig
from slam.health import RejectReason
from slam.start_hold import StartHold, rotation_offsets_rad, start_rotation
from slam.trajectory import read_tum
from tags.camera import CameraModel
from tags.layout import TagLayout
from tags.rig import RigConfig
from tags.types import ImuSample, TagObservation
from tools.replay.run import DetectionSource, ReplayConfig, replay

from .alvar_runs import simulate_alvar


def _held(monkeypatch: pytest.MonkeyPatch, layout: TagLayout, camera: CameraModel,
          rig: RigConfig, yaw_deg: list[float]) -> tuple[list[int], list[int | None]]:
    """Feed a hold 5 Hz frames whose PnP yaw is given, the gyro still; return what it did.

    Returns:
        Per frame: how many frames were given up, and the events released (None: held).
    """
    frames = iter(yaw_deg)
    monkeypatch.setattr(start_hold, "pnp_base_pose", lambda obs, config: (gtsam.Pose3(
        gtsam.Rot3.Yaw(np.radians(next(frames))), np.zeros(3)), 0.0))
    hold = StartHold(EstimatorConfig(layout=layout, camera=camera, rig=rig))
    known = sorted(spec.tag_id for spec in layout)[:2]
    obs = [TagObservation(0, tag_id, np.zeros((4, 2)), 0.1, (), corners_measured=False)
           for tag_id in known]
    dropped, released = [], []
    for i in range(len(yaw_deg)):
        stamp_ns = i * 200_000_000
        for j in range(1, 21):  # 100 Hz, no rotation
            hold.add_imu(ImuSample(stamp_ns + j * 10_000_000, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0)))
        gave_up, events = hold.add_frame(stamp_ns, obs)
        dropped.append(len(gave_up))
        released.append(None if events is None else sum(e[2] is not None for e in events))
        if events is not None:
            break
    return dropped, released


def test_frames_that_agree_with_the_gyro_are_released_after_the_hold(
        monkeypatch: pytest.MonkeyPatch, layout: TagLayout, camera: CameraModel,
        rig: RigConfig) -> None:
    dropped, released = _held(monkeypatch, layout, camera, rig, [10.0 + 0.5 * (i % 2)
                                                                 for i in range(20)])
    # 1.5 s at 5 Hz: the ninth frame (1.6 s after the first) releases all nine.
    assert released[-1] == 9 and len(released) == 9 and not any(dropped)


def test_a_branch_turning_against_the_gyro_is_not_released(
        monkeypatch: pytest.MonkeyPatch, layout: TagLayout, camera: CameraModel,
        rig: RigConfig) -> None:
    # 4 deg/s against a still gyro (a jump's branch on the approach), then a 20 deg
    # switch to frames that agree: the hold gives the turning ones up.
    yaw = [4.0 * 0.2 * i for i in range(10)] + [30.0] * 10
    dropped, released = _held(monkeypatch, layout, camera, rig, yaw)
    assert sum(dropped) >= 10
    assert len(released) == 19 and released[-1] == 9


def test_a_frame_turning_with_the_gyro_implies_the_same_start_rotation() -> None:
    R_first = gtsam.Rot3.Ypr(0.3, 0.01, -0.02).matrix()
    R_turn = gtsam.Rot3.Ypr(0.2, 0.0, 0.0).matrix()  # the gyro's turn, in base_link
    R_now = R_first @ R_turn
    offsets = rotation_offsets_rad(R_first, [start_rotation(R_now, R_turn),
                                             start_rotation(R_now, np.eye(3))])
    assert np.linalg.norm(offsets[0]) < 1e-9
    assert np.linalg.norm(offsets[1]) == pytest.approx(0.2, abs=1e-6)


@pytest.fixture(scope="module")
def jumped_start(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Development seed 3's bundle run starts inside a jump: for its first 2.2 s every tag
    # is reported from a camera 87 cm (shrinking to 29 cm) and 29 deg off the truth.
    return simulate_alvar(tmp_path_factory.mktemp("jumped-start"), seed=3, duration_s=6.0)


def _fg(out: Path, monkeypatch: pytest.MonkeyPatch, **config: object) -> replay_run.EstimatorRun:
    monkeypatch.setattr(replay_run, "EstimatorConfig",
                        functools.partial(EstimatorConfig, **config))
    result = replay(ReplayConfig(bags=(out / "run.bag",), estimators=("fg",),
                                 detections=DetectionSource.PRECOMPUTED, write_mcap=False,
                                 progress=False))
    return result.runs[0]


def _errors_m(out: Path, run: replay_run.EstimatorRun) -> np.ndarray:
    truth = read_tum(out / "truth.tum")
    estimate = run.trajectory
    index = np.clip(np.searchsorted(truth.stamps_ns, estimate.stamps_ns), 0,
                    len(truth.stamps_ns) - 1)
    return np.asarray(np.linalg.norm(estimate.positions_xyz - truth.positions_xyz[index],
                                     axis=1))


def test_a_run_starting_inside_a_bundle_jump_is_not_initialised_on_it(
        jumped_start: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = _fg(jumped_start, monkeypatch)
    jumped = {int(line.split(",")[0]) for line in (jumped_start / "flips.csv").read_text()
              .splitlines() if line[:1].isdigit()}
    errors = _errors_m(jumped_start, run)
    assert len(errors) >= 15  # the held frames after the jump were replayed, not lost
    assert errors.max() < 0.08
    # The jumped frames were given up, each tag counted as rejected.
    given_up = [r for r in run.history if r.stamp_ns in jumped]
    assert given_up and all(dict(r.rejected).get(RejectReason.NOT_INITIALISED)
                            and r.rejected_tag_ids for r in given_up)


def test_without_the_hold_the_start_follows_the_jump(
        jumped_start: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # What start_hold_s is for: initialised on the jump, fg starts tens of cm off.
    errors = _errors_m(jumped_start, _fg(jumped_start, monkeypatch, start_hold_s=None))
    assert errors.max() > 0.3
