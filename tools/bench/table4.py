"""Reproduce the thesis's Table 4 (path error vs gains); Table 5 is tools/bench/table5.py.

    python -m tools.bench.table4 --json
    berth bench table4 --json

Table 4: the path-following controller on the APF path from (1.5, 1.0), started on the
path with the path's heading, using the thesis's simulation force law 0.75 / (1 + dist).
Path error is the cross-track distance to the path while following it (until the boat
first reaches the path's end; afterwards it is station keeping). Each gain set runs with
ideal actuators (what the thesis's MATLAB model did: tau applied directly) and with
berth's motor model (dead zone, right motor weaker, battery sag, +-1.5 N saturation), and
with the motor model and the controller held at the boat's 5 Hz localization rate.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from control.boat import BoatConfig, load_boat
from control.controllers import make_controller
from control.simulate import compute_metrics, simulate_closed_loop
from planning.planners import plan_path
from planning.world import WorldConfig, default_dataset_dir, load_world

TABLE4_GAINS: tuple[tuple[str, tuple[float, float, float], float, float], ...] = (
    ("Well-Tuned", (0.5, 20.0, 5.0), 0.04, 0.083),
    ("Too High K3", (0.5, 5.0, 5.0), 0.214, 0.38),
    ("Stable Boat", (5.0, 2.0, 0.1), 0.122, 0.205),
    ("Unstable Boat", (20.0, 2.0, 0.1), 0.122, 0.241),
)
"""(scenario, (K1, K2, K3), thesis RMS m, thesis max m)."""

TABLE4_START = (1.5, 1.0)


@dataclass(frozen=True)
class Table4Row:
    """One gain set's path errors, ours beside the thesis's (m)."""

    scenario: str
    k1: float
    k2: float
    k3: float
    thesis_rms_m: float
    thesis_max_m: float
    ideal_rms_m: float
    ideal_max_m: float
    ideal_docked: bool
    motors_rms_m: float
    motors_max_m: float
    motors_docked: bool
    motors_5hz_rms_m: float
    motors_5hz_max_m: float
    motors_5hz_docked: bool


def table4(world: WorldConfig, boat: BoatConfig, duration_s: float = 40.0) -> list[Table4Row]:
    """Run every Table 4 gain set with ideal actuators and with the motor model."""
    path = plan_path(world, (*TABLE4_START, 0.0))
    start = (*TABLE4_START, float(path.heading_rad[0]))
    rows = []
    for scenario, gains, thesis_rms, thesis_max in TABLE4_GAINS:
        cells: list[float | bool] = []
        # (ideal actuators, controller rate): MATLAB-like, motors, motors at the boat's 5 Hz.
        for ideal, rate_hz in ((True, None), (False, None), (False, 5.0)):
            controller = make_controller("path-following", gains, simulation_force=True)
            result = simulate_closed_loop(boat, path, controller, start, duration_s,
                                          ideal_actuators=ideal, controller_rate_hz=rate_hz)
            m = compute_metrics(result, on_path_only=True)
            cells += [m.cross_track_rmse_m, m.cross_track_max_m, m.docked]
        rows.append(Table4Row(scenario, *gains, thesis_rms, thesis_max, *cells))  # type: ignore[arg-type]
    return rows


def run(quick: bool = False) -> dict[str, Any]:
    """Return Table 4 as one JSON-able dict (deterministic)."""
    import os

    loadavg_before = list(os.getloadavg())
    dataset = default_dataset_dir()
    world, boat = load_world(dataset / "world.yaml"), load_boat(dataset / "boat.yaml")
    rows = table4(world, boat, duration_s=15.0 if quick else 40.0)
    report: dict[str, Any] = {"path": f"apf from {TABLE4_START}, start on the path heading",
                              "force_law": "0.75/(1+dist)", "quick": quick,
                              "table4": [asdict(row) for row in rows]}
    report["loadavg_before"] = loadavg_before
    report["loadavg_after"] = list(os.getloadavg())
    return report


def _ranking(rows: Sequence[dict[str, Any]], key: str) -> list[str]:
    return [r["scenario"] for r in sorted(rows, key=lambda r: float(r[key]))]


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result; rankings are computed, not claimed."""
    rows = result["table4"]
    lines = ["## control: thesis Table 4", "",
             "`berth bench table4` (`python -m tools.bench.table4`; deterministic, no seeds). "
             f"Path: the APF path from {TABLE4_START}, starting on the path heading; force law "
             "0.75/(1 + dist); error = cross-track distance while following.", "",
             "| scenario | K1, K2, K3 | thesis RMS / max (m) | ideal actuators | motor model "
             "| motor model, 5 Hz control |", "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['k1']:g}, {r['k2']:g}, {r['k3']:g} | "
                     f"{r['thesis_rms_m']:.3f} / {r['thesis_max_m']:.3f} | "
                     f"{r['ideal_rms_m']:.3f} / {r['ideal_max_m']:.3f} | "
                     f"{r['motors_rms_m']:.3f} / {r['motors_max_m']:.3f} | "
                     f"{r['motors_5hz_rms_m']:.3f} / {r['motors_5hz_max_m']:.3f} |")
    thesis = _ranking(rows, "thesis_rms_m")
    ours = _ranking(rows, "ideal_rms_m")
    verdict = ("the same as" if thesis == ours else "**not** the same as")
    lines += ["", f"Ranking by RMS, best to worst: thesis {' < '.join(thesis)}; ours (ideal "
              f"actuators) {' < '.join(ours)}: {verdict} the thesis's. Best: thesis "
              f"{thesis[0]}, ours {ours[0]}; worst: thesis {thesis[-1]}, ours {ours[-1]}. "
              "Our runs start on the path, which flatters Too High K3; the thesis gives "
              "neither its path nor its start."]
    lines += ["", "Table 5 (K1 vs yaw-oscillation frequency): `berth bench table5`."]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print Table 4 as a table or as one JSON object."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.table4",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    dataset = default_dataset_dir()
    world, boat = load_world(dataset / "world.yaml"), load_boat(dataset / "boat.yaml")
    rows = table4(world, boat)
    report: dict[str, Any] = {"path": f"apf from {TABLE4_START}, start on the path heading",
                              "force_law": "0.75/(1+dist)",
                              "table4": [asdict(row) for row in rows]}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{'scenario':<14} {'K1,K2,K3':<13} {'thesis rms/max':>15} {'ideal rms/max':>15} "
          f"{'motors rms/max':>15} {'motors 5Hz':>15}")
    for r in rows:
        print(f"{r.scenario:<14} {f'{r.k1:g},{r.k2:g},{r.k3:g}':<13} "
              f"{r.thesis_rms_m:>7.3f}/{r.thesis_max_m:<7.3f} {r.ideal_rms_m:>7.3f}/"
              f"{r.ideal_max_m:<7.3f} {r.motors_rms_m:>7.3f}/{r.motors_max_m:<7.3f} "
              f"{r.motors_5hz_rms_m:>7.3f}/{r.motors_5hz_max_m:<7.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
