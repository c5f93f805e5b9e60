"""What berth live sends: ODOMETRY in ArduPilot's FRD frames, thrust on the paddle channels."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from control.boat import load_boat
from planning.world import default_dataset_dir
from tags.frames import pose2d_to_pose3
from tags.types import StateEstimate
from tools.live.outputs import ChannelMap, odometry_fields, quality_pct, thrust_channels
from tools.live.params import BERTH_PARAMETERS, check_parameters


def _estimate(x: float, y: float, heading: float, v_map: tuple[float, float],
              r: float, cov: np.ndarray | None = None) -> StateEstimate:
    return StateEstimate(1, pose2d_to_pose3(x, y, heading), np.array([*v_map, 0.0]),
                         np.array([0.0, 0.0, r]),
                         np.eye(6) * 1e-4 if cov is None else cov)


def test_odometry_is_frd_a_left_turn_is_negative_yaw() -> None:
    # Boat at (1, 2) heading +90 deg (CCW, map +y), moving forward at 0.3 m/s, turning left.
    fields = odometry_fields(_estimate(1.0, 2.0, math.pi / 2, (0.0, 0.3), 0.2))
    assert fields.position_m == pytest.approx((1.0, -2.0, 0.0), abs=1e-9)
    qw, qx, qy, qz = fields.quat_wxyz
    yaw_frd = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    assert yaw_frd == pytest.approx(-math.pi / 2, abs=1e-9)
    assert fields.velocity_body_mps == pytest.approx((0.3, 0.0, 0.0), abs=1e-9)
    assert fields.rates_radps == pytest.approx((0.0, 0.0, -0.2), abs=1e-9)


def test_odometry_covariance_lands_where_ekf3_reads_it() -> None:
    # gtsam order (rot, trans) in the body: body-x variance 4e-4, body-y 1e-4, yaw 9e-4.
    cov = np.diag([1e-6, 1e-6, 9e-4, 4e-4, 1e-4, 1e-6])
    fields = odometry_fields(_estimate(0.0, 0.0, math.pi / 2, (0.0, 0.0), 0.0, cov))
    upper = fields.pose_covariance
    # EKF3 takes position from [0] (x) and [6] (y), yaw from [20]; heading 90 deg swaps axes.
    assert upper[0] == pytest.approx(1e-4) and upper[6] == pytest.approx(4e-4)
    assert upper[20] == pytest.approx(9e-4)


def test_quality_is_zero_when_lost_and_falls_with_sigma() -> None:
    assert quality_pct(True, 0.01) == 0
    assert quality_pct(False, 0.01) == 100
    assert 10 <= quality_pct(False, 0.2) < quality_pct(False, 0.05) < 100


def test_thrust_maps_left_and_right_to_their_channels() -> None:
    boat = load_boat(default_dataset_dir() / "boat.yaml")
    channels = ChannelMap(left_channel=1, right_channel=3)
    overrides, (left, right) = thrust_channels(0.4, 0.02, boat, channels)
    # A CCW (left) turn needs more thrust on the right motor.
    assert right > left > 0
    assert overrides[1] < overrides[3] and overrides[1] > 1500
    assert thrust_channels(0.0, 0.0, boat, channels)[0] == {1: 1500, 3: 1500}


def test_parameter_check_flags_missing_and_wrong_values() -> None:
    wanted = {p.name: p.value for p in BERTH_PARAMETERS}
    received = {k: v for k, v in wanted.items() if k != "EK3_SRC1_YAW"}
    report = {r["name"]: r for r in check_parameters({**received, "VISO_TYPE": 0.0})}
    assert not report["VISO_TYPE"]["ok"] and report["EK3_SRC1_POSXY"]["ok"]
    assert not report["EK3_SRC1_YAW"]["ok"] and report["EK3_SRC1_YAW"]["actual"] is None
    assert all(r["ok"] for r in check_parameters(wanted))
    assert not check_parameters({})[0]["ok"]


def test_print_params_lists_what_berth_checks(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli.live import main

    assert main(["--print-params"]) == 0
    out = capsys.readouterr().out
    for name in ("VISO_TYPE", "EK3_SRC1_POSXY", "EK3_SRC1_VELXY", "EK3_SRC1_YAW",
                 "VISO_DELAY_MS", "SYSID_MYGCS", "RC_OVERRIDE_TIME"):
        assert name in out
    assert "EK3_SRC1_POSXY   6" in out or "EK3_SRC1_POSXY 6" in out.replace("  ", " ")


def test_unknown_source_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli.main import main

    assert main(["live", "--source", "ftp:camera", "--max-duration", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("berth: error: unknown source")


def test_the_live_import_path_stays_light() -> None:
    import subprocess
    import sys

    code = ("import sys, tools.cli.live, tools.live.runner, tools.live.recorder, "
            "tools.live.sources, control.mavlink; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'open3d', 'matplotlib', 'rosbags'}))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_video_source_delivers_grey_frames_on_the_companion_clock(tmp_path: Path) -> None:
    import time

    import cv2

    from tools.live.sources import open_source

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for k in range(20):
        writer.write(np.full((48, 64, 3), 10 * k, dtype=np.uint8))
    writer.release()
    source = open_source(f"video:{path}")
    frames = []
    end = time.monotonic() + 5.0
    while time.monotonic() < end and len(frames) < 5:
        frames.extend(source.poll())
        time.sleep(0.02)
    source.close()
    assert frames and frames[0].image is not None and frames[0].image.ndim == 2
    stamps = [f.stamp_ns for f in frames]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.monotonic_ns()) < 10e9
