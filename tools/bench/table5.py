"""Thesis Table 5: yaw oscillation frequency vs K1, from closed-loop runs of the thesis law.

    berth bench table5 --json
    python -m tools.bench.table5

The thesis ("Natural Frequency Study") simulated its path-following law on straight-line
paths for six K1 values, took the peak of the Fourier transform of the response, and
fitted log(omega) against log(K1). It does not give K2, K3 or the start for Table 5; we
use those of its straight-line boat tests (Figures 20 and 24: K2 = 2, K3 = 0.1), a
straight 40 m path along map +x, the boat starting on it 0.3 rad off its heading, 30 s,
the MATLAB force law 0.75 / (1 + dist), and, like its MATLAB model, ideal actuators (tau
applied directly). The frequency is the peak of the Hann-windowed spectrum of the yaw rate
over the run (mean removed; parabolic interpolation between bins); zero crossings of the yaw
rate give a cross-check. The same runs with berth's motor model (saturation at +-0.25 N m
of torque, dead zone) and with that at the boat's 5 Hz show what the real actuators do.

The scale factor. Linearised on a straight path both heading terms of the law contain
-theta, so I_zz r' = -(K1 + K2) theta - K3 r + ...: omega_n = sqrt((K1 + K2) / I_zz), and
our column follows that. The thesis's column is a near-constant factor below ours; the
same simulator with I_zz multiplied by `INERTIA_SCALE` reproduces it. 1 / INERTIA_SCALE is
d_sep^2 / 2 (d_sep = 0.165 m), which is what a torque allocation that multiplies by the
thruster lever arm where it should divide (F_diff = T d_sep, T_hull = F_diff d_sep / 2)
would do: a conjecture (the thesis shows no code), tested as its own column. The thesis's
printed fit line is log10 of the frequency in Hz (it reproduces the table that way).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from control.boat import BoatConfig, load_boat
from control.controllers import Controller, make_controller
from control.simulate import simulate_closed_loop
from control.state import PlanarState
from planning.path import Path, straight_path
from planning.world import default_dataset_dir

TABLE5_THESIS: dict[float, float] = {5: 0.934, 10: 1.25, 20: 1.67, 40: 2.29, 80: 3.33,
                                     100: 3.74}
"""Thesis Table 5 (simulated): K1 -> omega_n, rad/s."""
TABLE6_THESIS: dict[float, float] = {2.5: 0.452, 10: 1.09, 20: 1.36}
"""Thesis Table 6 (the real boat): K1 -> omega_n, rad/s."""
THESIS_FIT = (0.464, -1.165)
"""The thesis's printed line log(omega_n) = 0.464 log(K1) - 1.165."""
K2, K3 = 2.0, 0.1
START_HEADING_RAD = 0.3
DURATION_S, DT_S = 30.0, 0.01


@dataclass(frozen=True)
class _TorqueScaled:
    """The thesis law with its torque multiplied by a factor (the allocation conjecture)."""

    inner: Controller
    factor: float

    @property
    def name(self) -> str:
        return self.inner.name

    def compute(self, state: PlanarState, path: Path) -> tuple[float, float]:
        force, torque = self.inner.compute(state, path)
        return force, self.factor * torque


def peak_frequency_radps(signal: np.ndarray, dt_s: float) -> float:
    """Return the spectral peak of a signal, rad/s (Hann window, parabolic interpolation)."""
    x = signal - np.mean(signal)
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    k = int(np.argmax(spectrum[1:])) + 1
    shift = 0.0
    if 1 <= k < len(spectrum) - 1:
        # Parabola through the log magnitudes of the peak bin and its neighbours.
        a, b, c = np.log(spectrum[k - 1:k + 2] + 1e-300)
        shift = 0.5 * (a - c) / (a - 2 * b + c) if a - 2 * b + c != 0 else 0.0
    return float(2.0 * math.pi * (k + shift) / (len(x) * dt_s))


def zero_crossing_frequency_radps(signal: np.ndarray, dt_s: float) -> float:
    """Return pi * (crossings - 1) / (time between first and last crossing), rad/s."""
    x = signal - np.mean(signal)
    crossings = np.flatnonzero(np.diff(np.signbit(x).astype(np.int8)) != 0)
    if len(crossings) < 3:
        return math.nan
    return float(math.pi * (len(crossings) - 1) / ((crossings[-1] - crossings[0]) * dt_s))


def yaw_oscillation(boat: BoatConfig, k1: float, ideal: bool = True,
                    rate_hz: float | None = None, torque_factor: float = 1.0
                    ) -> dict[str, float]:
    """Run the thesis law on the straight path and return the yaw-rate oscillation."""
    path = straight_path((0.0, 0.0), (40.0, 0.0), spacing_m=0.05)
    law = make_controller("path-following", (k1, K2, K3), simulation_force=True)
    controller = law if torque_factor == 1.0 else _TorqueScaled(law, torque_factor)
    result = simulate_closed_loop(boat, path, controller, (0.0, 0.0, START_HEADING_RAD),
                                  DURATION_S, DT_S, ideal_actuators=ideal,
                                  controller_rate_hz=rate_hz, stop_when_docked=False)
    # The whole run: at low K1 the heading loop's ringing has died out within 5 s, and it
    # is that ringing, not the slow settling onto the path, whose frequency Table 5 gives.
    rate = result.r_radps
    return {"fft_radps": peak_frequency_radps(rate, DT_S),
            "zero_crossing_radps": zero_crossing_frequency_radps(rate, DT_S),
            "amplitude_radps": float(0.5 * np.ptp(rate))}


def _fit(k1s: Sequence[float], omegas: Sequence[float]) -> dict[str, float]:
    slope, intercept = np.polyfit(np.log(k1s), np.log(omegas), 1)
    return {"slope": float(slope), "intercept": float(intercept)}


def run(quick: bool = False) -> dict[str, Any]:
    """Return Table 5 (ours beside the thesis's) and the scale-factor analysis."""
    loadavg_before = list(os.getloadavg())
    boat = load_boat(default_dataset_dir() / "boat.yaml")
    k1s = sorted(TABLE5_THESIS)
    if quick:
        k1s = [k1s[0], k1s[-1]]
    lever_factor = boat.thruster_separation_m ** 2 / 2.0
    rows: list[dict[str, Any]] = []
    for k1 in k1s:
        thesis = TABLE5_THESIS[k1]
        ideal = yaw_oscillation(boat, k1)
        rows.append({
            "k1": k1, "thesis_radps": thesis, "ideal": ideal,
            "linear_radps": math.sqrt((k1 + K2) / boat.izz_kgm2),
            "ratio_to_thesis": ideal["fft_radps"] / thesis,
            "thesis_inertia_kgm2": (k1 + K2) / thesis ** 2,
            "inertia_scaled": yaw_oscillation(replace(boat, izz_kgm2=boat.izz_kgm2
                                                      / lever_factor), k1),
            "torque_scaled": yaw_oscillation(boat, k1, torque_factor=lever_factor),
            "motors": yaw_oscillation(boat, k1, ideal=False),
            "motors_5hz": yaw_oscillation(boat, k1, ideal=False, rate_hz=5.0)})
    ratios = [r["ratio_to_thesis"] for r in rows]

    def deviation(key: str) -> float:
        return float(max(abs(r[key]["fft_radps"] / r["thesis_radps"] - 1.0) for r in rows))

    thesis_line = [math.log10(r["thesis_radps"] / (2 * math.pi)) for r in rows]
    printed = [THESIS_FIT[0] * math.log10(r["k1"]) + THESIS_FIT[1] for r in rows]
    return {
        "k2": K2, "k3": K3, "start_heading_rad": START_HEADING_RAD, "duration_s": DURATION_S,
        "dt_s": DT_S, "izz_kgm2": boat.izz_kgm2, "quick": quick, "rows": rows,
        "fit_ours": _fit(k1s, [r["ideal"]["fft_radps"] for r in rows]),
        "fit_ours_vs_k1_plus_k2": _fit([k + K2 for k in k1s],
                                       [r["ideal"]["fft_radps"] for r in rows]),
        "fit_thesis_table": _fit(k1s, [TABLE5_THESIS[k] for k in k1s]),
        "thesis_printed_fit": {"slope": THESIS_FIT[0], "intercept": THESIS_FIT[1]},
        "thesis_printed_fit_is_log10_hz_max_dev": float(np.max(np.abs(
            np.array(thesis_line) - np.array(printed)))),
        "ratio_mean": float(np.mean(ratios)), "ratio_min": float(np.min(ratios)),
        "ratio_max": float(np.max(ratios)),
        "inertia_scale": 1.0 / lever_factor,
        "inertia_scaled_max_dev": deviation("inertia_scaled"),
        "torque_scaled_max_dev": deviation("torque_scaled"),
        "motors_5hz_range_radps": [min(r["motors_5hz"]["fft_radps"] for r in rows),
                                   max(r["motors_5hz"]["fft_radps"] for r in rows)],
        # omega = sqrt(K1 / Izz) put into the printed log10-Hz line: 0.5 log10(1 / Izz)
        # - log10(2 pi) = intercept.
        "thesis_line_implied_izz_kgm2": 10.0 ** (2.0 * (-math.log10(2.0 * math.pi)
                                                        - THESIS_FIT[1])),
        "thesis_inertia_kgm2_mean": float(np.mean([r["thesis_inertia_kgm2"] for r in rows])),
        "table6_inertia_kgm2": {str(k): (k + K2) / w ** 2 for k, w in TABLE6_THESIS.items()},
        "loadavg_before": loadavg_before, "loadavg_after": list(os.getloadavg())}


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    rows = result["rows"]
    scale = result["inertia_scale"]
    lines = ["## control: thesis Table 5 (yaw oscillation frequency vs K1)", "",
             "`berth bench table5` (`python -m tools.bench.table5`; deterministic). The "
             f"thesis path-following law, K2 = {result['k2']:g}, K3 = {result['k3']:g}, on a "
             f"straight path from {result['start_heading_rad']:g} rad off its heading, "
             f"{result['duration_s']:g} s; omega = peak of the yaw-rate spectrum "
             "(zero crossings of the yaw rate in brackets).", "",
             "| K1 | thesis (rad/s) | berth, ideal actuators | sqrt((K1+K2)/Izz) | berth / "
             f"thesis | Izz x {scale:.1f} | torque x d_sep^2/2 | motor model | motor model, "
             "5 Hz |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(
            f"| {r['k1']:g} | {r['thesis_radps']:.3f} | {r['ideal']['fft_radps']:.2f} "
            f"({r['ideal']['zero_crossing_radps']:.2f}) | {r['linear_radps']:.2f} | "
            f"{r['ratio_to_thesis']:.2f} | {r['inertia_scaled']['fft_radps']:.3f} | "
            f"{r['torque_scaled']['fft_radps']:.3f} | {r['motors']['fft_radps']:.2f} | "
            f"{r['motors_5hz']['fft_radps']:.2f} |")
    ours, thesis = result["fit_ours"], result["fit_thesis_table"]
    t6 = ", ".join(f"{v:.1f}" for v in result["table6_inertia_kgm2"].values())
    lines += [
        "", f"Fits of ln(omega) on ln(K1): berth slope {ours['slope']:.3f}, intercept "
        f"{ours['intercept']:.3f}; the thesis's table slope {thesis['slope']:.3f}, intercept "
        f"{thesis['intercept']:.3f} (against K1 + K2 berth's slope is "
        f"{result['fit_ours_vs_k1_plus_k2']['slope']:.3f}: the linear heading loop "
        "omega = sqrt((K1 + K2)/Izz)). The thesis's printed line (0.464, -1.165) is "
        "log10 of the frequency in Hz: it reproduces its table to "
        f"{result['thesis_printed_fit_is_log10_hz_max_dev']:.3f} decades.", "",
        f"Scale factor: berth's frequencies are {result['ratio_min']:.2f}-"
        f"{result['ratio_max']:.2f}x the thesis's (mean {result['ratio_mean']:.2f}), the same "
        "for every K1. Read as an inertia, the thesis's numbers give (K1 + K2)/omega^2 = "
        f"{result['thesis_inertia_kgm2_mean']:.1f} kg m^2, "
        f"{result['thesis_inertia_kgm2_mean'] / result['izz_kgm2']:.0f}x boat.yaml's "
        f"{result['izz_kgm2']:g} (the thesis measured 0.09); its real boat (Table 6, "
        f"same K2 assumed) gives {t6} kg m^2, the same order. The simulator with Izz x "
        f"{scale:.1f} (= 2 / d_sep^2) reproduces the thesis's column within "
        f"{100 * result['inertia_scaled_max_dev']:.0f} %, and with the torque x d_sep^2 / 2 "
        f"within {100 * result['torque_scaled_max_dev']:.0f} %: what an allocation "
        "multiplying by the thruster lever arm instead of dividing would do — a conjecture, "
        "the thesis shows no code. (Its own inference of Izz = 0.064 kg m^2 does not follow "
        "from its line either: omega = sqrt(K1/Izz) in the log10-Hz line gives "
        f"{result['thesis_line_implied_izz_kgm2']:.1f} kg m^2.) With berth's motor model the "
        "torque saturates and the oscillation becomes a limit cycle; at 5 Hz control it sits "
        f"at {result['motors_5hz_range_radps'][0]:.2f}-"
        f"{result['motors_5hz_range_radps'][1]:.2f} rad/s for every K1: neither follows the "
        "thesis's sqrt(K1) trend, so the thesis's column is not the actuator limit either."]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print the section as markdown (or one JSON object)."""
    from tools.bench.registry import standalone_main

    return standalone_main("tools.bench.table5", __doc__ or "", run, render, argv)


if __name__ == "__main__":
    raise SystemExit(main())
