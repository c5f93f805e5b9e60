"""TUM trajectories: round trips, ordering, and clear errors for bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slam.errors import TrajectoryError
from slam.trajectory import Trajectory, read_tum, write_tum
from tags.frames import pose2d_to_pose3


def _trajectory(n: int = 50) -> Trajectory:
    stamps = 1_600_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 33_333_333
    poses = [pose2d_to_pose3(0.01 * i, -0.02 * i, 0.05 * i, z_m=0.001 * i) for i in range(n)]
    return Trajectory.from_poses(stamps, poses)


def test_tum_round_trip_keeps_nanosecond_stamps_and_poses(tmp_path: Path) -> None:
    traj = _trajectory()
    write_tum(tmp_path / "t.tum", traj, header="test")
    again = read_tum(tmp_path / "t.tum")
    np.testing.assert_array_equal(again.stamps_ns, traj.stamps_ns)
    np.testing.assert_allclose(again.positions_xyz, traj.positions_xyz, atol=1e-9)
    np.testing.assert_allclose(again.orientations_quat_xyzw, traj.orientations_quat_xyzw,
                               atol=1e-8)
    assert again.pose(10).equals(traj.pose(10), 1e-7)


def test_duplicate_stamps_keep_the_first_row(tmp_path: Path) -> None:
    path = tmp_path / "t.tum"
    path.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n2.0 5 0 0 0 0 0 1\n")
    traj = read_tum(path)
    np.testing.assert_array_equal(traj.stamps_ns, [1_000_000_000, 2_000_000_000])
    assert traj.positions_xyz[1, 0] == 1.0


def test_rows_out_of_order_are_refused_not_sorted(tmp_path: Path) -> None:
    # Sorting would silently interleave two concatenated runs.
    path = tmp_path / "t.tum"
    path.write_text("2.0 1 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match=r"line 2: stamp 1\.0 s is earlier than line 1"):
        read_tum(path)


@pytest.mark.parametrize(("text", "needle"), [
    ("1.0 0 0 0 0 0 1\n", "line 1: expected 8 columns"),
    ("# c\n1.0 0 0 nan 0 0 0 1\n", "line 2: NaN"),
    ("1.0 0 0 x 0 0 0 1\n", "line 1: not a number"),
    ("", "no poses"),
])
def test_malformed_tum_files_name_the_line(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.tum"
    path.write_text(text)
    with pytest.raises(TrajectoryError, match=needle):
        read_tum(path)
