"""`berth tune`: gains reach the controller, baselines on the same starts, resumable, front."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from control.boat import load_boat
from control.controllers import HealthGated, make_controller, make_docking_controller
from control.errors import ControlError
from control.health import Health
from control.state import PlanarState
from planning.path import straight_path
from planning.world import default_dataset_dir
from tools.cli.main import main as berth
from tools.sweep.job import JobError
from tools.sweep.tune import TrialRow, pareto, parse_tune_job

# One development start, short runs with the true state: the cheapest real tune.
JOB = {"kind": "tune", "seed": 3, "starts": 1, "drifts_mps": [0.0], "estimator": "truth",
       "duration_s": 25.0, "trials": 2, "batch": 2, "sampler_seed": 1,
       "space": {"cruise_speed_mps": [0.08, 0.25], "heading_wn_radps": [1.0, 4.0]}}


def _row(name: str, rate: float, error: float) -> TrialRow:
    return TrialRow(name, "dock", {}, 4, round(rate * 4), 0, rate, error, None)


def test_the_front_keeps_what_nothing_beats_on_both_objectives() -> None:
    rows = [_row("a", 0.75, 0.05), _row("b", 0.5, 0.03), _row("c", 0.5, 0.06),
            _row("d", 0.75, 0.05), _row("e", 0.25, math.inf)]
    # c is beaten by a (more docked, smaller error) and by b (same rate, smaller error);
    # a and d tie, so neither beats the other; e docks least and has no error.
    assert pareto(rows) == ["a", "b", "d"]


def test_dock_gains_by_name_reach_the_controller() -> None:
    boat = load_boat(default_dataset_dir() / "boat.yaml")
    ctrl = make_docking_controller("dock", boat, 0.05, {"cruise_speed_mps": 0.11})
    assert ctrl.gains.cruise_speed_mps == 0.11
    with pytest.raises(ControlError, match="cruise_sped"):
        make_docking_controller("dock", boat, 0.05, {"cruise_sped": 0.11})
    thesis = make_docking_controller("path-following", boat, 0.05, (0.5, 20.0, 5.0))
    assert isinstance(thesis, HealthGated) and thesis.law.gains == (0.5, 20.0, 5.0)


def test_a_thesis_law_in_the_loop_is_neutral_only_when_lost() -> None:
    law = make_controller("path-following")
    gated = HealthGated(law)
    path = straight_path((2.0, 0.0), (0.0, 0.0))
    state = PlanarState(1.5, 0.2, math.pi)
    assert gated.compute(state, path, 0.0, Health.OK) == law.compute(state, path)
    assert gated.compute(state, path, 0.0, Health.DEGRADED) == law.compute(state, path)
    assert gated.compute(state, path, 0.0, Health.LOST) == (0.0, 0.0)


def test_bad_search_spaces_are_one_line_errors(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(JobError, match="not a DockGains field"):
        parse_tune_job({**JOB, "space": {"speed": [0.1, 0.2]}}, Path("."))
    with pytest.raises(JobError, match="0 < low < high"):
        parse_tune_job({**JOB, "space": {"zeta": [2.0, 1.0]}}, Path("."))
    job = tmp_path / "job.yaml"
    job.write_text("kind: tune\nspace: {zeta: [1, .nan]}\n")
    assert berth(["tune", str(job), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("berth: error:") and "zeta" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_tune_flies_baselines_and_trials_on_the_same_starts_and_resumes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    job = tmp_path / "job.yaml"
    job.write_text(json.dumps(JOB))  # JSON is YAML
    out = tmp_path / "out"
    assert berth(["tune", str(job), "--out", str(out), "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    names = [r["name"] for r in first["rows"]]
    assert names == ["thesis", "dock-defaults", "trial000", "trial001"]
    rows = {r["name"]: r for r in first["rows"]}
    assert rows["thesis"]["gains"] == [0.5, 20.0, 5.0]
    # Trial 0 is the defaults (enqueued): its runs are the baseline's, not flown again.
    assert rows["trial000"]["gains"] == rows["dock-defaults"]["gains"]
    assert first["ran"] == 3
    # Other gains fly differently on the same start: the gains reach the controller.
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len({r["item"]["start"][0] for r in records}) == 1
    assert len({json.dumps(r["result"]["docked_at_s"]) + str(r["result"]["path_length_m"])
                + str(r["result"]["final_position_error_m"]) for r in records}) == 3
    assert set(first["pareto"]) <= set(names) and first["pareto"]
    for name in ("tune.json", "tune.csv", "index.html"):
        assert (out / name).stat().st_size > 0
    # A rerun asks the seeded sampler the same questions and flies nothing.
    assert berth(["tune", str(job), "--out", str(out), "--json"]) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["ran"] == 0 and second["rows"] == first["rows"]
