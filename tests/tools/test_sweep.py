"""`berth sweep`: same results as dock-mc, resumable results.jsonl, retry then failed, Ray."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from control.boat import BoatConfig
from planning.world import WorldConfig, default_dataset_dir
from tools.sweep.executors import SweepError, read_results, run_sweep
from tools.sweep.job import JobError, parse_job

# Two truth-in-the-loop runs, short: the cheapest real docking items (development seed).
DOCK_JOB = {"kind": "docking", "seed": 3, "starts": 2, "drifts_mps": [0.05],
            "estimators": ["truth"], "duration_s": 20.0}


def _items(job: dict[str, Any] = DOCK_JOB) -> list[dict[str, Any]]:
    return list(parse_job(job, base_dir=Path(".")).items)


def _without_cpu(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if k != "cpu_s"}


CALLS: list[str] = []


def _count_calls(item: dict[str, Any]) -> dict[str, Any]:
    CALLS.append(item["key"])
    return {"index": item["index"]}


def _flaky(item: dict[str, Any]) -> dict[str, Any]:
    """Raise on start 1 every time; start 0 raises on its first attempt only.

    Attempts are counted in files (item["attempts_dir"]), so that worker processes agree.
    """
    folder = Path(item["attempts_dir"])
    before = len(list(folder.glob(f"attempt-{item['index']}-*")))
    (folder / f"attempt-{item['index']}-{before}").touch()
    if item["index"] == 1 or before == 0:
        raise RuntimeError(f"planted failure of {item['key']}")
    return {"index": item["index"]}


@pytest.fixture()
def dock_mc_runs(world: WorldConfig, boat: BoatConfig) -> list[dict[str, Any]]:
    from tools.docking.montecarlo import McConfig, run_monte_carlo

    config = McConfig(starts=2, seed=3, estimator="truth", max_drift_mps=0.05,
                      duration_s=20.0)
    return run_monte_carlo(config, world, boat)


def test_local_sweep_equals_dock_mc(tmp_path: Path, dock_mc_runs: list[dict[str, Any]]) -> None:
    outcome = run_sweep(_items(), tmp_path, jobs=1)
    assert (outcome.items, outcome.done, outcome.failed) == (2, 2, 0)
    records = read_results(tmp_path / "results.jsonl")
    got = sorted((r["result"] for r in records.values()), key=lambda m: int(m["index"]))
    assert [_without_cpu(m) for m in got] == [_without_cpu(m) for m in dock_mc_runs]
    # Not a vacuous comparison: the two runs differ from each other.
    assert got[0]["final_position_error_m"] != got[1]["final_position_error_m"]


def test_rerun_skips_done_items(tmp_path: Path) -> None:
    items = _items()
    CALLS.clear()
    first = run_sweep(items[:1], tmp_path, run=_count_calls)
    assert (first.done, first.ran) == (1, 1)
    again = run_sweep(items, tmp_path, run=_count_calls)
    assert [items[0]["key"], items[1]["key"]] == CALLS
    assert (again.items, again.done, again.skipped, again.ran) == (2, 2, 1, 1)
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert len(lines) == 2


def test_cut_off_last_line_is_ignored(tmp_path: Path) -> None:
    items = _items()
    run_sweep(items[:1], tmp_path, run=_count_calls)
    with (tmp_path / "results.jsonl").open("a") as stream:
        stream.write('{"key": "' + items[1]["key"] + '", "status": "do')  # killed mid-line
    again = run_sweep(items, tmp_path, run=_count_calls)
    assert (again.done, again.skipped, again.ran) == (2, 1, 1)


@pytest.mark.parametrize("jobs", [1, 2])
def test_raising_item_is_retried_then_failed(tmp_path: Path, jobs: int) -> None:
    items = [dict(item, attempts_dir=str(tmp_path)) for item in _items()]
    outcome = run_sweep(items, tmp_path / "out", run=_flaky, jobs=jobs)
    assert (outcome.items, outcome.done, outcome.failed) == (2, 1, 1)
    records = read_results(tmp_path / "out" / "results.jsonl")
    by_index = {r["item"]["index"]: r for r in records.values()}
    assert by_index[0]["status"] == "done" and by_index[0]["attempts"] == 2
    assert by_index[1]["status"] == "failed" and by_index[1]["attempts"] == 2
    assert "RuntimeError: planted failure" in by_index[1]["error"]


def test_cli_json_and_page(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                           capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli.main import main

    job = tmp_path / "job.yaml"
    job.write_text(json.dumps(DOCK_JOB))
    assert main(["sweep", str(job), "--out", str(tmp_path / "out"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["items"] == 2 and summary["done"] == 2 and summary["failed"] == 0
    assert summary["executor"] == "local" and summary["wall_s"] >= 0
    assert "truth, drift" in (tmp_path / "out" / "index.html").read_text()


def test_bad_job_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli.main import main

    job = tmp_path / "job.yaml"
    job.write_text("kind: docking\nestimators: [gps]\n")
    assert main(["sweep", str(job), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("berth: error:") and "estimators" in err and len(err.splitlines()) == 1
    with pytest.raises(JobError, match="no bag matches"):
        parse_job({"kind": "replay", "bags": ["nothing-*.bag"]}, base_dir=tmp_path)


def test_example_jobs_parse() -> None:
    folder = default_dataset_dir().parent / "sweeps"
    from tools.sweep.job import load_job

    assert len(load_job(folder / "docking_small.yaml").items) == 8
    rescore = load_job(folder / "rescore_pool.yaml")
    assert len(rescore.items) == 3 and all(Path(i["bag"]).exists() for i in rescore.items)


def test_missing_ray_is_a_one_line_install_hint(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(SweepError, match=r"pip install 'berth\[cluster\]'"):
        run_sweep(_items(), tmp_path, executor="ray", run=_count_calls)


@pytest.fixture(scope="session")
def ray_local() -> Iterator[Any]:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_equals_local(tmp_path: Path, ray_local: Any) -> None:
    items = _items()
    run_sweep(items, tmp_path / "local", jobs=1)
    outcome = run_sweep(items, tmp_path / "ray", executor="ray")
    assert (outcome.done, outcome.failed, outcome.executor) == (2, 0, "ray")
    local = read_results(tmp_path / "local" / "results.jsonl")
    remote = read_results(tmp_path / "ray" / "results.jsonl")
    assert local.keys() == remote.keys()
    for key in local:
        assert _without_cpu(remote[key]["result"]) == _without_cpu(local[key]["result"])


@pytest.mark.slow
def test_ray_retries_then_records_failed(tmp_path: Path, ray_local: Any) -> None:
    items = [dict(item, attempts_dir=str(tmp_path)) for item in _items()]
    outcome = run_sweep(items, tmp_path / "out", executor="ray", run=_flaky)
    assert (outcome.done, outcome.failed) == (1, 1)
    records = read_results(tmp_path / "out" / "results.jsonl")
    failed = next(r for r in records.values() if r["status"] == "failed")
    assert failed["attempts"] == 2 and "RuntimeError: planted failure" in failed["error"]


TIMING_KEYS = {"wall_s", "realtime_factor", "update_ms", "update_cpu_ms", "peak_rss_mb",
               "process"}


def test_replay_item_equals_berth_replay(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli.replay import main as replay_main

    bag = default_dataset_dir().parent / "pool_docking" / "run.bag"
    job = {"kind": "replay", "bags": [str(bag)],
           "settings": [{"estimator": "ekf", "detections": "precomputed", "max_duration_s": 8}]}
    outcome = run_sweep(_items(job), tmp_path / "out")
    assert (outcome.done, outcome.failed) == (1, 0)
    swept = next(iter(read_results(tmp_path / "out" / "results.jsonl").values()))["result"]
    assert replay_main([str(bag), "--estimator", "ekf", "--detections", "precomputed",
                        "--max-duration", "8", "--no-mcap", "--json"]) == 0
    direct = json.loads(capsys.readouterr().out)
    assert swept["ape_translation_m"]["rmse"] > 0
    assert {k: v for k, v in swept.items() if k not in TIMING_KEYS} == {
        k: v for k, v in direct.items() if k not in TIMING_KEYS}
