"""Table 5's frequency extraction: right units on a known signal and on the heading loop."""

from __future__ import annotations

import math

import numpy as np

from control.boat import load_boat
from planning.world import default_dataset_dir
from tools.bench.table5 import (
    K2,
    peak_frequency_radps,
    yaw_oscillation,
    zero_crossing_frequency_radps,
)


def test_both_frequency_estimates_return_a_decaying_sinusoids_rad_per_s() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    signal = np.exp(-0.05 * t) * np.sin(2.3 * t + 0.4) + 0.1
    assert abs(peak_frequency_radps(signal, 0.01) - 2.3) < 0.02
    assert abs(zero_crossing_frequency_radps(signal, 0.01) - 2.3) < 0.05


def test_the_thesis_law_rings_at_the_linear_heading_loop_frequency() -> None:
    boat = load_boat(default_dataset_dir() / "boat.yaml")
    k1 = 20.0
    found = yaw_oscillation(boat, k1)
    # I_zz r' = -(K1 + K2) theta - ...: omega_n = sqrt((K1 + K2) / I_zz).
    expected = math.sqrt((k1 + K2) / boat.izz_kgm2)
    assert abs(found["fft_radps"] / expected - 1.0) < 0.03
    assert abs(found["zero_crossing_radps"] / expected - 1.0) < 0.03
