"""`berth sysid`: logs in, one JSON object out, one-line errors on bad logs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from control.boat import load_boat
from planning.world import default_dataset_dir
from tools.cli.main import main
from tools.docking.loop import COLUMNS
from tools.sysid.excitation import ExcitationConfig, simulate_excitation
from tools.sysid.log import read_log, write_log


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["sysid", *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(("content", "message"), [
    ("", "empty file"),
    ("t_s,x_m,y_m,throttle_left,throttle_right\n0,0,0,0,0\n", "missing column 'psi_rad'"),
    ("t_s,x_m,y_m,psi_rad,throttle_left,throttle_right\n", "no data rows"),
    ("t_s,x_m,y_m,psi_rad,throttle_left,throttle_right\n0,0,0,0,0,0\n0.1,0,zero,0,0,0\n",
     "line 3: 'zero' in column 'y_m' is not a number"),
    ("t_s,x_m,y_m,psi_rad,throttle_left,throttle_right\n"
     + "".join(f"{0.2 * i},0,0,0,0.5,0.5\n" for i in range(5)), "only 5 poses"),
    ("t_s,x_m,y_m,psi_rad,throttle_left,throttle_right\n0,0,0,0,0,0\n0,0,0,0,0,0\n",
     "data row 2: t_s must be a number and increase"),
    ("t_s,x_m,y_m,psi_rad,throttle_left,throttle_right\n\xff\xfe\x00,0\n", "not a text CSV"),
])
def test_a_bad_log_is_one_error_line_and_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                content: str, message: str) -> None:
    log = tmp_path / "log.csv"
    log.write_bytes(content.encode("latin-1"))
    code, out, err = _run(capsys, str(log))
    assert code == 1 and out == ""
    assert err.startswith("berth: error: ") and err.count("\n") == 1
    assert message in err


def test_a_missing_log_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    code, _, err = _run(capsys, str(tmp_path / "nothing.csv"))
    assert code == 1 and "no such file" in err and err.count("\n") == 1


def test_the_plain_csv_round_trips(tmp_path: Path) -> None:
    boat = load_boat(default_dataset_dir() / "boat.yaml")
    log, _ = simulate_excitation(boat, ExcitationConfig(duration_s=6.0, seed=2))
    write_log(tmp_path / "log.csv", log)
    back = read_log(tmp_path / "log.csv")
    np.testing.assert_allclose(back.pose_t_s, log.pose_t_s, atol=1e-4)
    np.testing.assert_allclose(np.c_[back.x_m, back.y_m, back.psi_rad],
                               np.c_[log.x_m, log.y_m, log.psi_rad], atol=1e-6)
    np.testing.assert_allclose(np.c_[back.left, back.right], np.c_[log.left, log.right],
                               atol=1e-6)


def test_a_dock_sim_run_directory_reads_estimate_poses_and_skips_contacts(
        tmp_path: Path) -> None:
    rows = np.zeros((40, len(COLUMNS)))
    rows[:, COLUMNS.index("t_s")] = 0.05 * np.arange(40)
    rows[:, COLUMNS.index("est_x_m")] = 0.01 * np.arange(40)
    rows[:, COLUMNS.index("throttle_left")] = 0.6
    rows[20:23, COLUMNS.index("contact")] = 1.0
    (tmp_path / "commands.csv").write_text(",".join(COLUMNS) + "\n" + "\n".join(
        ",".join(f"{v:.6g}" for v in row) for row in rows) + "\n")
    log = read_log(tmp_path, pose="estimate", pose_rate_hz=5.0)
    np.testing.assert_allclose(log.x_m, 0.2 * log.pose_t_s)
    assert np.all(np.diff(log.pose_t_s) >= 0.2 - 1e-6)
    assert not np.any((log.pose_t_s >= 1.0) & (log.pose_t_s <= 1.1))
    np.testing.assert_allclose(log.breaks_t_s, [1.0, 1.05, 1.1])


def test_excite_then_fit_prints_one_json_object(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, str(tmp_path / "ex.csv"), "--excite", "--seed", "12",
                        "--duration", "30", "--json")
    assert code == 0
    report = json.loads(out)
    assert report["input"] == "throttle" and report["poses"] >= 150
    params = report["parameters"]
    for name in ("D1", "D2", "D4", "D5", "left_gain", "right_gain"):
        assert abs(params[name]["error_pct"]) < 10.0, name
        assert params[name]["initial"] != pytest.approx(params[name]["true"])
