"""`berth bench`: the registry, results.json, the renderer, and the seed split."""

from __future__ import annotations

import json
import re
import sys
import types
from pathlib import Path
from typing import Any

import pytest

from tools.bench import registry
from tools.bench.seeds import BENCHMARK_SEEDS, FIRST_BENCHMARK_SEED

TESTS = Path(__file__).resolve().parents[1]


def _fake_module(name: str, result: dict[str, Any] | Exception) -> types.ModuleType:
    module = types.ModuleType(name)

    def run(quick: bool = False) -> dict[str, Any]:
        if isinstance(result, Exception):
            raise result
        return {**result, "quick": quick}

    def render(res: dict[str, Any]) -> str:
        return f"## {name}\n\n`berth bench {name}`: value {res['value']}\n"

    module.run = run  # type: ignore[attr-defined]
    module.render = render  # type: ignore[attr-defined]
    return module


@pytest.fixture
def fake_benches(monkeypatch: pytest.MonkeyPatch) -> None:
    """Register two fake benchmarks: one that works (with a NaN) and one that raises."""
    monkeypatch.setitem(sys.modules, "fake_ok_bench",
                        _fake_module("fake_ok", {"value": 3.5, "nan": float("nan")}))
    monkeypatch.setitem(sys.modules, "fake_bad_bench",
                        _fake_module("fake_bad", RuntimeError("planted failure")))
    monkeypatch.setattr(registry, "BENCHES", {"fake_ok": ("fake_ok_bench", 5.0),
                                              "fake_bad": ("fake_bad_bench", 5.0)})


def test_bench_all_writes_strict_json_with_commit_machine_and_load(
        fake_benches: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli.bench import main

    out = tmp_path / "results.json"
    assert main(["all", "--only", "fake_ok", "--quick", "--json", "--in-process",
                 "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    doc = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert printed == doc
    assert re.fullmatch(r"[0-9a-f]{40}", doc["commit"]["sha"])
    assert doc["date"][:2] == "20" and doc["quick"] is True
    assert doc["machine"]["cores"] >= 1 and doc["machine"]["cpu_model"]
    for key in ("loadavg_before", "loadavg_after"):
        assert len(doc[key]) == 3
    entry = doc["benches"]["fake_ok"]
    assert entry["result"] == {"value": 3.5, "nan": None, "quick": True}
    assert entry["error"] is None and entry["wall_s"] >= 0
    assert list(doc["benches"]) == ["fake_ok"]


def test_a_failing_bench_is_recorded_and_the_command_fails(fake_benches: None,
                                                           tmp_path: Path) -> None:
    from tools.cli.main import main

    out = tmp_path / "results.json"
    assert main(["bench", "all", "--json", "--in-process", "--out", str(out)]) == 1
    doc = json.loads(out.read_text())
    assert doc["benches"]["fake_ok"]["result"]["value"] == 3.5
    assert doc["benches"]["fake_bad"]["error"] == "RuntimeError: planted failure"
    assert main(["bench", "all", "--only", "nope", "--out", str(out)]) == 1


def test_render_writes_every_section_and_the_run_header(fake_benches: None,
                                                        tmp_path: Path) -> None:
    from tools.bench.render import main as render_main

    doc = registry.run_benches(["fake_ok", "fake_bad"], quick=False, isolate=False)
    results = tmp_path / "results.json"
    registry.write_results(results, doc)
    markdown = tmp_path / "BENCHMARKS.md"
    assert render_main(["--results", str(results), "--out", str(markdown)]) == 0
    text = markdown.read_text()
    assert doc["commit"]["sha"][:10] in text
    assert "`berth bench fake_ok`: value 3.5" in text
    assert "planted failure" in text and "No figures are shown" in text
    assert f"{doc['machine']['cores']} cores" in text


def test_a_benchmark_runs_in_its_own_process_by_default(tmp_path: Path) -> None:
    # The real registry: the child process cannot see a monkeypatched one, so an unknown
    # name must come back as that part's error, not crash the run.
    doc = registry.run_benches([], quick=True)
    assert doc["isolated"] is True and doc["benches"] == {}
    with pytest.raises(Exception, match=r"exited 1: .*invalid choice: 'no-such-bench'"):
        registry._run_isolated("no-such-bench", quick=True)


def test_every_registered_benchmark_has_run_and_render() -> None:
    for name in registry.BENCHES:
        module = registry.load(name)
        assert callable(module.run) and callable(module.render)


def test_benchmark_seeds_are_outside_the_development_range() -> None:
    assert len(BENCHMARK_SEEDS) >= 10 and min(BENCHMARK_SEEDS) >= FIRST_BENCHMARK_SEED == 1000


def test_no_test_uses_a_benchmark_seed() -> None:
    # seed=1234, seed 1234, --seed 1234, seeds=[1001, ...]: a test on a benchmark seed
    # would make its figures tuned-on.
    pattern = re.compile(r"seed[s]?\W{0,4}\[?\s*(\d{4,})")
    offenders = []
    for path in TESTS.rglob("*.py"):
        if path.name == Path(__file__).name:
            continue  # this file handles benchmark seeds as data, running nothing on them
        for number, line in enumerate(path.read_text().splitlines(), 1):
            for match in pattern.finditer(line):
                if int(match.group(1)) >= FIRST_BENCHMARK_SEED:
                    offenders.append(f"{path.name}:{number}: {line.strip()}")
    assert not offenders, offenders


def test_the_flip_summary_compares_each_estimator_with_fg_per_seed() -> None:
    from tools.bench.flips import _summary, render

    def row(seed: int, fg: float, ekf: float) -> dict[str, Any]:
        stats = {"accepted": 1, "rejected": 0}
        return {"seed": seed, "source": "pnp", "mode": "bundle", "docked": True,
                "wrong_reports": 2, "mirror_kind": 1,
                "fg": {"rmse_m": fg, "max_m": 2 * fg, "worst_1s_m": 1.5 * fg, **stats},
                "ekf": {"rmse_m": ekf, "max_m": 2 * ekf, "worst_1s_m": ekf, **stats},
                "pnp": {"rmse_m": ekf, "max_m": 2 * ekf, "worst_1s_m": ekf, **stats}}

    rows = [row(1000, 0.01, 0.10), row(1001, 0.02, 0.06), row(1002, 0.05, 0.10)]
    summary = _summary(rows)["pnp-bundle"]
    assert summary["ekf_over_fg_rmse"] == {"median": 3.0, "min": 2.0}
    assert summary["fg"]["rmse_m"] == {"median": 0.02, "worst": 0.05}
    assert summary["fg_meets_targets"] == 2  # 1002: RMSE 5 cm > 2 cm
    assert summary["wrong_reports"] == 6 and summary["mirror_kind"] == 3
    text = render({"seeds": [1000, 1001, 1002], "duration_s": 40.0, "workers": 2,
                   "loadavg_before": [1.0, 1.0, 1.0], "loadavg_after": [1.0, 1.0, 1.0],
                   "command": "berth sim ...", "rows": rows,
                   "summary": _summary(rows)})
    assert "1000-1002" in text and "| pnp-bundle | 6 (3) | fg | 2.0 (5.0)" in text


@pytest.mark.slow
def test_the_flip_benchmark_runs_end_to_end_on_a_development_seed() -> None:
    from tools.bench.flips import render, run

    result = run(quick=True, seeds=[5], workers=1)  # a development seed: tests never use >= 1000
    assert result["seeds"] == [5] and len(result["rows"]) == 2
    for row in result["rows"]:
        for name in ("fg", "ekf", "pnp"):
            assert 0.0 < row[name]["rmse_m"] <= row[name]["max_m"]
    assert "mirror-bundle" in render(result)


def test_the_groundtruth_table_renders_a_case_that_measured_no_frame() -> None:
    # The similarity forced on a tilted view drops every frame: no error statistics.
    from tools.bench.groundtruth import render

    empty = {"name": "tilted, similarity forced", "duration_s": 10.0, "frames": 301,
             "measured": 0, "measured_pct": 0.0, "dropped": {"reference_edges": 301},
             "position_mm": {"median": None, "p95": None, "max": None},
             "heading_deg": {"median": None, "p95": None, "max": None}, "frames_per_s": 128.8}
    text = render({"seeds": [7], "loadavg_before": [1.0], "loadavg_after": [1.0],
                   "cases": [empty]})
    assert "| 0.0 % | - | reference_edges 301 | - | - | 128.8 | - |" in text


def test_docking_render_keeps_what_an_interrupted_run_flew(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Two real 1 s flights (rendered and fast camera) from a development start. The file is
    # then cut after the first run, mid-line, as a kill leaves it: the same call flies only
    # the missing run, and keeps the first one's result as it was written.
    from tools.bench import docking_render

    jobs = [((1.2, 0.3, 3.0), 1, kind, 1.0) for kind in ("render", "fast")]
    flown = tmp_path / "flown.jsonl"
    first, reused = docking_render._fly_all(jobs, [0, 0], 1, flown)
    assert reused == 0
    lines = flown.read_text().splitlines()
    assert sorted(json.loads(line)["camera"] for line in lines) == ["fast", "render"]
    kept = json.loads(lines[0])
    flown.write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    capsys.readouterr()
    again, reused = docking_render._fly_all(jobs, [0, 0], 1, flown)
    assert reused == 1
    assert "1 of 2 runs already flown" in capsys.readouterr().err
    assert again[["render", "fast"].index(kept["camera"])] == kept["result"]
    assert [r["camera"] for r in again] == [r["camera"] for r in first] == ["render", "fast"]
    assert len(flown.read_text().splitlines()) == 3
    assert len(docking_render._load_flown(flown)) == 2
