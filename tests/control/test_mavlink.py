"""The companion's MAVLink link: connection strings, signing keys, the clock map."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from control.errors import VehicleLinkError
from control.mavlink import (
    ClockMap,
    SigningTimestampStore,
    load_signing_key,
    mavlink_url,
    pwm_to_throttle,
    signing_timestamp_now,
    throttle_to_pwm,
)


def test_udp_connects_as_mavproxy_out_and_listens_when_asked() -> None:
    assert mavlink_url("udp:127.0.0.1:14550") == "udpout:127.0.0.1:14550"
    assert mavlink_url("udp:127.0.0.1:14550", listen=True) == "udpin:127.0.0.1:14550"
    assert mavlink_url("tcp:127.0.0.1:5760", listen=True) == "tcpin:127.0.0.1:5760"
    assert mavlink_url("serial:/dev/ttyTHS1:921600") == "/dev/ttyTHS1:921600"
    for bad in ("http://x", "udp:14550", "udp:host:port"):
        with pytest.raises(VehicleLinkError):
            mavlink_url(bad)


def test_pwm_round_trips_and_clips() -> None:
    for throttle in (-1.0, -0.3, 0.0, 0.42, 1.0):
        assert pwm_to_throttle(throttle_to_pwm(throttle)) == pytest.approx(throttle, abs=1.3e-3)
    assert throttle_to_pwm(3.0) == 1900 and throttle_to_pwm(-3.0) == 1100


def test_signing_key_readable_by_others_is_refused(tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_text("00" * 32)
    os.chmod(key, 0o644)
    with pytest.raises(VehicleLinkError, match="chmod 600"):
        load_signing_key(key)
    os.chmod(key, 0o600)
    assert load_signing_key(key) == bytes(32)
    key.write_text("a passphrase")
    os.chmod(key, 0o600)
    assert len(load_signing_key(key)) == 32


def test_signing_timestamps_move_forward_across_restarts(tmp_path: Path) -> None:
    store = SigningTimestampStore(tmp_path / "key")
    future = signing_timestamp_now() + 10**9  # a stream that ran ahead of this clock
    store.save(future)
    assert store.load() > future


def test_clock_map_finds_offset_and_drift_through_jittery_round_trips() -> None:
    rng = np.random.default_rng(3)
    offset_ns, drift = -2.5e12, 150e-6
    clock = ClockMap()
    for k in range(130):
        sent = int(1e12 + k * 1e9)
        # Replies are delayed by 2..300 ms on the way back (a loaded companion).
        up, down = 1e6, float(rng.uniform(2e6, 300e6))
        autopilot = int((sent + up) * (1 + drift) + offset_ns)
        clock.add((sent + int(sent + up + down)) // 2, autopilot, int(up + down))
    now = int(1e12 + 130e9)
    truth = now * (1 + drift) + offset_ns
    assert abs(clock.to_autopilot_ns(now) - truth) < 3e6  # within 3 ms
    assert clock.drift_ppm == pytest.approx(150.0, abs=30.0)
    assert abs(clock.to_companion_ns(clock.to_autopilot_ns(now)) - now) < 10
