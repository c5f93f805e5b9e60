"""berth vehicle-sim behaves as ArduRover does where the live runner relies on it."""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from control.boat import load_boat
from control.mavlink import mavutil
from planning.world import default_dataset_dir
from tools.vehicle.autopilot import Fault, VehicleSim, VehicleSimConfig


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Client:
    """A pymavlink client of the simulator (a GCS, the companion, or a person)."""

    def __init__(self, port: int, sysid: int, key: bytes | None = None) -> None:
        self.conn = mavutil().mavlink_connection(f"udpout:127.0.0.1:{port}",
                                                 source_system=sysid, source_component=190)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.mav = self.conn.mav
        self.seen: list[Any] = []

    def pump(self, seconds: float, heartbeat: bool = True) -> None:
        end = time.monotonic() + seconds
        next_hb = 0.0
        while time.monotonic() < end:
            if heartbeat and time.monotonic() >= next_hb:
                self.mav.heartbeat_send(6, 8, 0, 0, 4)
                next_hb = time.monotonic() + 0.3
            message = self.conn.recv_match(blocking=True, timeout=0.05)
            if message is not None:
                self.seen.append(message)

    def last(self, kind: str) -> Any:
        found = [m for m in self.seen if m.get_type() == kind]
        return found[-1] if found else None

    def texts(self) -> list[str]:
        return [str(m.text) for m in self.seen if m.get_type() == "STATUSTEXT"]

    def arm(self) -> None:
        self.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


@pytest.fixture
def vehicle(request: pytest.FixtureRequest) -> Iterator[tuple[int, VehicleSim]]:
    port = _free_port()
    options = getattr(request, "param", {})
    config = VehicleSimConfig(
        listen=f"udp:127.0.0.1:{port}", camera_port=_free_port(),
        boat=load_boat(default_dataset_dir() / "boat.yaml"), walls=None, fast_camera=None,
        params={"RC_OVERRIDE_TIME": 0.5, **options.get("params", {})},
        signing_key=options.get("key"), max_duration_s=options.get("duration", 8.0),
        faults=options.get("faults", ()), rc_receiver=options.get("rc_receiver", True))
    sim = VehicleSim(config)
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    yield port, sim
    sim.stop()
    thread.join(timeout=15)


def test_heartbeat_is_a_surface_boat_from_ardupilot(vehicle: tuple[int, VehicleSim]) -> None:
    port, _ = vehicle
    client = Client(port, 255)
    client.pump(1.5)
    heartbeat = client.last("HEARTBEAT")
    assert heartbeat is not None and (heartbeat.type, heartbeat.autopilot) == (11, 3)
    assert not heartbeat.base_mode & 128  # never arms by itself


def test_rc_override_only_from_the_gcs_sysid_and_lapses_to_trim(
        vehicle: tuple[int, VehicleSim]) -> None:
    port, sim = vehicle
    person, stranger, gcs = Client(port, 250), Client(port, 254), Client(port, 255)
    person.pump(0.3)
    person.arm()
    person.pump(0.5)
    for _ in range(5):
        stranger.mav.rc_channels_override_send(1, 1, 1800, 65535, 1800, *[65535] * 5)
        stranger.pump(0.05)
    assert sim.servo == (1500, 1500)
    for _ in range(5):
        gcs.mav.rc_channels_override_send(1, 1, 1800, 65535, 1700, *[65535] * 5)
        gcs.pump(0.05)
    # PILOT_STEER_TYPE 0: RC1 steering 0.75 + RC3 throttle 0.5 mixed (left saturates).
    assert sim.servo == (1900, 1400)
    gcs.pump(0.9)  # RC_OVERRIDE_TIME 0.5 s without a refresh
    assert sim.servo == (1500, 1500)


@pytest.mark.parametrize("vehicle", [{"params": {"PILOT_STEER_TYPE": 1}}], indirect=True)
def test_two_paddles_drive_each_motor_from_its_channel(vehicle: tuple[int, VehicleSim]) -> None:
    port, sim = vehicle
    gcs = Client(port, 255)
    gcs.pump(0.3)
    gcs.arm()
    for _ in range(6):
        gcs.mav.rc_channels_override_send(1, 1, 1300, 65535, 1800, *[65535] * 5)
        gcs.pump(0.05)
    assert sim.servo == (1300, 1800)


def test_odometry_only_in_frd_frames_and_a_jump_needs_a_reset(
        vehicle: tuple[int, VehicleSim]) -> None:
    port, sim = vehicle
    gcs = Client(port, 255)
    gcs.pump(0.3)
    nan21 = [math.nan] * 21

    def send(frame: int, child: int, x: float, reset: int) -> None:
        gcs.mav.odometry_send(0, frame, child, x, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                              nan21, nan21, reset, 0, 100)
        gcs.pump(0.1)

    send(1, 8, 1.0, 0)  # LOCAL_NED / BODY_NED: silently dropped by ArduPilot
    send(20, 12, 1.0, 0)
    send(20, 12, 2.5, 0)  # a 1.5 m jump with the same reset_counter
    send(20, 12, 2.5, 1)
    assert sim.odometry == {"accepted": 2, "wrong_frame": 1, "rejected_jump": 1,
                            "low_quality": 0}


def test_guided_targets_need_acc_ignore_and_lapse_into_loiter(
        vehicle: tuple[int, VehicleSim]) -> None:
    port, sim = vehicle
    gcs = Client(port, 255)
    gcs.pump(0.3)
    gcs.arm()
    gcs.mav.set_gps_global_origin_send(1, 484634000, -1233117000, 20000)
    gcs.mav.command_long_send(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)
    gcs.pump(0.3)
    assert sim.mode == "GUIDED"
    no_acc_ignore = 3559 & ~0b111000000
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, 8, no_acc_ignore, 0, 0, 0, 0.3, 0,
                                               0, 0, 0, 0, 0, 0)
    gcs.pump(0.2)
    assert sim.guided is None
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, 8, 1511, 0, 0, 0, 0.3, 0, 0, 0, 0,
                                               0, 0, 0.1)
    gcs.pump(0.5)
    assert sim.guided is not None and sim.servo != (1500, 1500)
    gcs.pump(3.2)
    assert "target not received last 3secs, stopping" in gcs.texts()
    assert sim.guided is None and sim.loiter_xy is not None and sim.mode == "GUIDED"


@pytest.mark.parametrize("vehicle", [{"params": {"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 1.0,
                                                "FS_TIMEOUT": 1.5}}], indirect=True)
def test_gcs_failsafe_counts_only_the_gcs_sysid_and_waits_fs_timeout(
        vehicle: tuple[int, VehicleSim]) -> None:
    port, sim = vehicle
    gcs, other = Client(port, 255), Client(port, 250)
    gcs.pump(0.3)
    other.arm()
    other.pump(0.3)
    assert sim.armed and sim.mode == "MANUAL"
    # Heartbeats from 250 do not keep the GCS link alive; the condition (1 s) must then
    # persist FS_TIMEOUT (1.5 s) before HOLD (Rover/failsafe.cpp failsafe_trigger).
    other.pump(1.4)
    assert sim.mode == "MANUAL" and sim.failsafe_bits == {"GCS"}
    other.pump(1.3)
    assert sim.mode == "HOLD"


@pytest.mark.parametrize("vehicle", [{"params": {"RC_OVERRIDE_TIME": 0.15, "FS_TIMEOUT": 1.0},
                                      "rc_receiver": False}], indirect=True)
def test_without_a_receiver_a_lapsed_override_keeps_thrust_until_the_radio_failsafe(
        vehicle: tuple[int, VehicleSim]) -> None:
    port, sim = vehicle
    gcs = Client(port, 255)
    gcs.pump(0.3)
    gcs.arm()
    for _ in range(5):
        gcs.mav.rc_channels_override_send(1, 1, 1700, 65535, 1700, *[65535] * 5)
        gcs.pump(0.04)
    gcs.pump(0.5, heartbeat=True)
    # RC_Channels::read_input finds no new input: radio_in keeps the last override.
    assert sim.override_lapses >= 2 and sim.servo != (1500, 1500)
    gcs.pump(1.3)  # 0.5 s without valid RC, then FS_TIMEOUT 1 s: overrides cleared, HOLD
    assert sim.mode == "HOLD" and sim.servo == (1500, 1500)


def _key_file(tmp_path: Path) -> Path:
    key = tmp_path / "signing.key"
    key.write_text("11" * 32)
    os.chmod(key, 0o600)
    return key


def test_signed_vehicle_refuses_unsigned_commands(tmp_path: Path) -> None:
    port = _free_port()
    config = VehicleSimConfig(
        listen=f"udp:127.0.0.1:{port}", camera_port=_free_port(),
        boat=load_boat(default_dataset_dir() / "boat.yaml"), walls=None, fast_camera=None,
        signing_key=str(_key_file(tmp_path)), max_duration_s=3.0)
    sim = VehicleSim(config)
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    unsigned = Client(port, 255)
    unsigned.pump(0.3)
    unsigned.arm()
    unsigned.pump(0.4)
    assert not sim.armed and sim.unsigned_refused > 0
    signed = Client(port, 255, key=bytes.fromhex("11" * 32))
    signed.pump(0.3)
    signed.arm()
    signed.pump(0.4)
    assert sim.armed
    sim.stop()
    thread.join(timeout=10)


@pytest.mark.parametrize("vehicle", [{"faults": (Fault("imu-stop", 0.3, 1.2),)}],
                         indirect=True)
def test_imu_streams_at_the_requested_rate_and_stop_in_the_fault(
        vehicle: tuple[int, VehicleSim]) -> None:
    port, _ = vehicle
    gcs = Client(port, 255)
    gcs.pump(0.2)
    gcs.mav.command_long_send(1, 1, 511, 0, 105, 25000, 0, 0, 0, 0, 0)  # 40 Hz
    gcs.arm()
    gcs.pump(0.2)
    gcs.mav.rc_channels_override_send(1, 1, 1500, 65535, 1500, *[65535] * 5)  # fault clock
    gcs.pump(0.5)
    gcs.seen.clear()
    gcs.pump(0.5)  # inside the imu-stop fault
    stopped = sum(1 for m in gcs.seen if m.get_type() == "HIGHRES_IMU")
    gcs.pump(0.8)
    gcs.seen.clear()
    gcs.pump(1.0)
    stamps = [m.time_usec for m in gcs.seen if m.get_type() == "HIGHRES_IMU"]
    assert stopped <= 2
    assert 30 <= len(stamps) <= 45
    assert abs((stamps[-1] - stamps[0]) / (len(stamps) - 1) - 25000) < 500


def test_signed_companion_refuses_an_unsigned_vehicle_and_persists_its_timestamp(
        vehicle: tuple[int, VehicleSim], tmp_path: Path) -> None:
    from control.mavlink import VehicleLink

    port, _ = vehicle
    key = _key_file(tmp_path)
    link = VehicleLink(f"udp:127.0.0.1:{port}", signing_key=key)
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        link.send_heartbeat()
        link.poll()
        time.sleep(0.05)
    assert link.status.last_heartbeat_ns == 0 and link.unsigned_refused > 0
    link.close()
    stored = (tmp_path / "signing.key.timestamp").read_text().strip()
    assert int(stored) > 0 and "11" * 32 not in stored


def test_imu_reports_frd_specific_force_including_a_stop_at_the_wall() -> None:
    from dataclasses import replace

    import numpy as np

    from control.dynamics import base_to_cg
    from tags.rig import ImuNoise
    from tools.vehicle.plant import imu_reading_frd

    boat = load_boat(default_dataset_dir() / "boat.yaml")
    boat = replace(boat, rig=replace(boat.rig, imu=ImuNoise(1e-12, 1e-12, 1e-12, 1e-12)))
    quiet = np.random.default_rng(0)
    # Heading +90 deg (map +y), yaw rate 0.2 rad/s CCW, braking hard along map +y (a wall).
    state = base_to_cg(np.array([0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.2]), boat)
    (fx, fy, fz), (gx, gy, gz) = imu_reading_frd(state, np.array([0.0, -5.0]), boat, 50.0,
                                                 quiet)
    assert fx == pytest.approx(-5.0, abs=1e-6) and fy == pytest.approx(0.0, abs=1e-6)
    assert fz == pytest.approx(-9.80665, abs=1e-6)  # FRD: gravity's reaction points up = -z
    assert gz == pytest.approx(-0.2, abs=1e-6) and abs(gx) + abs(gy) < 1e-6


def test_vehicle_listens_on_tcp_too() -> None:
    port = _free_port()
    config = VehicleSimConfig(
        listen=f"tcp:127.0.0.1:{port}", camera_port=_free_port(),
        boat=load_boat(default_dataset_dir() / "boat.yaml"), walls=None, fast_camera=None,
        max_duration_s=5.0)
    sim = VehicleSim(config)
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    conn = mavutil().mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
    heartbeat = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=4)
    sim.stop()
    thread.join(timeout=10)
    assert heartbeat is not None and heartbeat.type == 11


def test_companion_provisions_signing_over_setup_signing_only_while_disarmed(
        tmp_path: Path) -> None:
    from control.errors import VehicleLinkError
    from control.mavlink import VehicleLink

    port = _free_port()
    config = VehicleSimConfig(
        listen=f"udp:127.0.0.1:{port}", camera_port=_free_port(),
        boat=load_boat(default_dataset_dir() / "boat.yaml"), walls=None, fast_camera=None,
        max_duration_s=12.0)
    sim = VehicleSim(config)
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    key_path = _key_file(tmp_path)
    link = VehicleLink(f"udp:127.0.0.1:{port}")
    try:
        done = link.provision_signing(key_path)
        assert done["provisioned"] and done["vehicle_system"] == 1
        assert bytes(sim.conn.mav.signing.secret_key) == bytes.fromhex("11" * 32)
        assert (tmp_path / "signing.key.timestamp").exists()  # persisted for the next run
        # From now on the vehicle refuses unsigned commands and obeys the signed link.
        stranger = Client(port, 255)
        stranger.pump(0.3)
        stranger.arm()
        stranger.pump(0.4)
        assert not sim.armed and sim.unsigned_refused > 0
        link.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        end = time.monotonic() + 1.0
        while time.monotonic() < end and not sim.armed:
            link.poll()
            time.sleep(0.05)
        assert sim.armed
        # Armed: berth does not try (ArduPilot would refuse SETUP_SIGNING anyway).
        with pytest.raises(VehicleLinkError, match="armed"):
            link.provision_signing(key_path, timeout_s=2.0)
    finally:
        link.close()
        sim.stop()
        thread.join(timeout=10)
