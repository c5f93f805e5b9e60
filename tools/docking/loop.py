"""The closed loop: plant, sensors, the replay pipeline's estimator, planner and controller.

Per 5 ms step (the IMU's 200 Hz): the true cg state (control.dynamics, RK4) gives an IMU
sample (boat.yaml noise, turn-on bias and bias random walk: tools.sim.sensors); every
1/15 s the fast camera (tools.docking.camera) observes the tags from the true camera pose.
Sensor records reach the estimator through `tools.replay.pipeline.LocalizationPipeline`
(the replay path, unchanged) `camera_delay_s` after their stamp, in stamp order, so the
estimate at any instant describes `camera_delay_s` ago; the controller (its own rate)
propagates it to the command time with the estimate's own body velocity and yaw rate.
The controller's (F, T) goes through `control.allocation.allocate` (motor inverse) to
throttles; the plant turns them into thrust with the sagging battery and 3 % noise, and
the hull stops at walls (control.contact). The water moves with a steady drift plus a
wave orbital velocity.

`estimator="truth"` skips the sensors and hands the controller the true state.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control.allocation import allocate
from control.boat import BoatConfig
from control.contact import resolve_wall_contact, walls_from_world
from control.controllers import make_docking_controller
from control.dynamics import base_to_cg, cg_to_base, derivatives, step, thrusts_to_wrench
from control.health import Health, estimate_health
from control.motor import MotorSide, battery_voltage_v, throttle_to_thrust_n
from control.state import PlanarState
from planning.errors import PlanningError
from planning.path import Path
from planning.planners import make_planner
from planning.world import WorldConfig
from tags.camera import CameraModel
from tags.frames import GRAVITY_MPS2, pose2d_to_pose3, wrap_angle
from tags.types import ImuSample
from tools.docking.camera import FastCamera, FastCameraNoise
from tools.sim.sensors import ImuTurnOn, simulate_imu_errors

__all__ = ["LoopConfig", "LoopResult", "run_loop"]

POSITION_TOL_M = 0.05
HEADING_TOL_DEG = 5.0
ARRIVAL_SPEED_TOL_MPS = 0.1
COLUMNS = ("t_s", "x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps", "est_x_m",
           "est_y_m", "est_psi_rad", "force_cmd_n", "torque_cmd_nm", "throttle_left",
           "throttle_right", "thrust_left_n", "thrust_right_n", "cross_track_m", "health",
           "contact")
_HEALTH_CODE = {Health.OK: 0.0, Health.DEGRADED: 1.0, Health.LOST: 2.0}


@dataclass(frozen=True)
class LoopConfig:
    """One closed-loop run.

    Attributes:
        start: base_link start (x m, y m, heading rad), at rest.
        estimator: "truth", or a slam estimator name ("fg", "ekf", "pnp").
        planner: planner registry name.
        controller: docking controller (control.controllers.DOCKING_CONTROLLERS).
        current_mps: steady drift of the water in map, m/s.
        wave_amplitude_mps, wave_period_s: orbital velocity of the waves, m/s, s.
        duration_s: give up after this, s.
        hold_s: after docking keep running this long and require it still docked, s.
        dt_s: integration step = IMU period, s.
        control_rate_hz, camera_rate_hz: rates, Hz.
        camera_delay_s: exposure-to-estimator delay, s.
        replan_cross_track_m: replan when pushed this far off the path, m.
        seed: seed of every random draw of the run.
        camera_noise: the fast camera's error model.
        camera_kind: "fast" (projected corners with camera_noise) or "render" (rendered
            frames through berth's detector: tools/docking/render_camera.py, slow).
        record_every: keep one row per this many steps.
    """

    start: tuple[float, float, float]
    estimator: str = "fg"
    planner: str = "wavefront"
    controller: str = "dock"
    current_mps: tuple[float, float] = (0.0, 0.0)
    wave_amplitude_mps: float = 0.02
    wave_period_s: float = 2.5
    duration_s: float = 90.0
    hold_s: float = 10.0
    dt_s: float = 0.005
    control_rate_hz: float = 20.0
    camera_rate_hz: float = 15.0
    camera_delay_s: float = 0.07
    replan_cross_track_m: float = 0.35
    seed: int = 0
    camera_noise: FastCameraNoise = field(default_factory=FastCameraNoise)
    record_every: int = 10
    camera_kind: str = "fast"


@dataclass(frozen=True)
class LoopResult:
    """A run: its recorded rows and the docking figures."""

    rows: dict[str, np.ndarray]
    path: Path
    metrics: dict[str, Any]
    estimator: Any | None
    camera_counts: dict[str, int]


def _specific_force_imu(state_cg: np.ndarray, d_cg: np.ndarray, boat: BoatConfig,
                        R_base_imu: np.ndarray, lever_m: np.ndarray) -> np.ndarray:
    """Return the IMU's specific force (IMU frame) of a planar motion, gravity included."""
    ox, oy = float(boat.cg_offset_m[0]), float(boat.cg_offset_m[1])
    u, v, r = float(state_cg[3]), float(state_cg[4]), float(state_cg[5])
    du, dv, dr = float(d_cg[3]), float(d_cg[4]), float(d_cg[5])
    # Inertial acceleration of the cg in body axes, then move it to the IMU point.
    # Planar rigid body (omega = r z, alpha = dr z): alpha x rel + omega x (omega x rel)
    # written out; np.cross on 3-vectors was a tenth of a 60 s run's CPU.
    rx, ry = float(lever_m[0]) - ox, float(lever_m[1]) - oy
    specific_base = np.array([du - r * v - dr * ry - r * r * rx,
                              dv + r * u + dr * rx - r * r * ry, GRAVITY_MPS2])
    out: np.ndarray = R_base_imu.T @ specific_base
    return out


def _propagate(state: PlanarState, dt_s: float) -> PlanarState:
    """Carry a planar state forward `dt_s` at constant body velocity and yaw rate."""
    heading = state.heading_rad + 0.5 * state.r_radps * dt_s
    c, s = math.cos(heading), math.sin(heading)
    return PlanarState(state.x_m + dt_s * (c * state.u_mps - s * state.v_mps),
                       state.y_m + dt_s * (s * state.u_mps + c * state.v_mps),
                       state.heading_rad + state.r_radps * dt_s, state.u_mps, state.v_mps,
                       state.r_radps)


def run_loop(config: LoopConfig, world: WorldConfig, boat: BoatConfig,
             camera: CameraModel | None = None, controller: Any | None = None
             ) -> LoopResult:
    """Run one closed-loop docking and return its rows and metrics.

    Raises:
        PlanningError, PlanningFailedError: no plan from the start.
        EstimatorError: unknown estimator name.
    """
    seeds = np.random.SeedSequence(config.seed).spawn(4)
    rng_plant, rng_imu, rng_cam, rng_wave = (np.random.default_rng(s) for s in seeds)
    planner = make_planner(config.planner, world)
    path = planner.plan(*config.start)
    ctrl = controller or make_docking_controller(
        config.controller, boat, 1.0 / config.control_rate_hz,
        exact_state=config.estimator == "truth")
    ctrl.reset()
    walls = walls_from_world(world)
    dt = config.dt_s
    steps = math.ceil(config.duration_s / dt) + 1
    control_every = max(1, round(1.0 / (config.control_rate_hz * dt)))
    camera_every = max(1, round(1.0 / (config.camera_rate_hz * dt)))
    delay_steps = max(0, round(config.camera_delay_s / dt))
    wave_phase = float(rng_wave.uniform(0, 2 * math.pi))
    wave_dir = float(rng_wave.uniform(-math.pi, math.pi))
    wave_cos, wave_sin = math.cos(wave_dir), math.sin(wave_dir)

    pipeline = estimator = cam = None
    if config.estimator != "truth":
        pipeline, estimator, cam = _sensors(config, world, boat, camera, rng_cam)
        imu_errors = simulate_imu_errors(steps, 1.0 / dt, boat.rig.imu, ImuTurnOn(), rng_imu)
        R_base_imu = np.asarray(boat.rig.T_base_imu.rotation().matrix())
        lever = np.asarray(boat.rig.T_base_imu.translation(), dtype=float)
        T_base_cam = boat.rig.T_base_cam
    pending: deque[tuple[int, str, Any]] = deque()

    x0, y0, psi0 = config.start
    state_cg = base_to_cg(np.array([x0, y0, psi0, 0.0, 0.0, 0.0]), boat)
    force = torque = 0.0
    throttles = (0.0, 0.0)
    health = Health.OK
    est_state = PlanarState(x0, y0, psi0)
    rows: list[list[float]] = []
    contacts_before = contacts_after = 0
    docked_at = math.nan
    arrival_speed = math.nan
    end_step = steps
    replans = replan_failures = 0
    lost_frames = 0
    touched = False
    for k in range(steps):
        t = k * dt
        stamp_ns = round(t * 1e9)
        base = cg_to_base(state_cg, boat)
        # Steady drift plus the wave's orbital velocity along wave_dir (Python floats: the
        # loop's cost is per step, and small arrays cost more than the arithmetic).
        wave = config.wave_amplitude_mps * math.sin(
            2 * math.pi * t / config.wave_period_s + wave_phase)
        current = (float(config.current_mps[0]) + wave * wave_cos,
                   float(config.current_mps[1]) + wave * wave_sin)
        if pipeline is not None:
            wrench_now = thrusts_to_wrench(*_plant_thrust(boat, throttles, t, None), boat)
            d_cg = derivatives(state_cg, wrench_now, boat, current)
            accel = _specific_force_imu(state_cg, d_cg, boat, R_base_imu, lever)
            gyro = R_base_imu.T @ np.array([0.0, 0.0, float(state_cg[5])])
            pending.append((stamp_ns, "imu", ImuSample(
                stamp_ns, accel + imu_errors.accel_bias_mps2[k] + imu_errors.accel_white_mps2[k],
                gyro + imu_errors.gyro_bias_radps[k] + imu_errors.gyro_white_radps[k])))
            if k % camera_every == 0:
                T_map_cam = pose2d_to_pose3(float(base[0]), float(base[1]),
                                            float(base[2])).compose(T_base_cam)
                speed = math.hypot(float(base[3]), float(base[4]))
                pending.append((stamp_ns, "tags", cam.observe(  # type: ignore[union-attr]
                    stamp_ns, T_map_cam, float(base[5]), speed)))
            release_ns = round((k - delay_steps) * dt * 1e9)
            while pending and pending[0][0] <= release_ns:
                stamp, kind, payload = pending.popleft()
                if kind == "imu":
                    pipeline.on_imu(payload)
                else:
                    result = pipeline.on_observations(stamp, payload)
                    report = result.reports[config.estimator]
                    lost_frames += int(bool(getattr(report, "lost", False)))
        if k % control_every == 0:
            if pipeline is None:
                est_state = PlanarState.from_array(base)
                health = Health.OK
            else:
                latest = estimator.latest()  # type: ignore[union-attr]
                if latest is None:
                    health = Health.LOST
                else:
                    health = estimate_health(latest)
                    lag_s = t - latest.stamp_ns * 1e-9
                    est_state = _propagate(PlanarState.from_state_estimate(latest), lag_s)
            closest = path.closest_point(est_state.x_m, est_state.y_m) \
                if health is not Health.LOST else None
            if (closest is not None and closest.distance_m > config.replan_cross_track_m
                    and path.length_m - closest.s_m > 0.5):
                try:
                    path = planner.plan(est_state.x_m, est_state.y_m, est_state.heading_rad)
                except PlanningError:
                    # An estimate outside the pool (or cut off) cannot be planned from:
                    # keep the old path and count it; the controller's health gate and
                    # the estimator's own recovery decide what the boat does meanwhile.
                    replan_failures += 1
                else:
                    getattr(ctrl, "on_replan", ctrl.reset)()
                    replans += 1
            force, torque = ctrl.compute(est_state, path, t, health)
            voltage = battery_voltage_v(boat.motor, t)
            alloc = allocate(force, torque, boat, voltage_v=voltage)
            throttles = (alloc.throttle_left, alloc.throttle_right)
        left, right = _plant_thrust(boat, throttles, t, rng_plant)
        speed_true = math.hypot(float(base[3]), float(base[4]))
        pos_err = math.hypot(float(base[0]), float(base[1]))
        head_err = math.degrees(abs(float(wrap_angle(float(base[2]) - math.pi))))
        if math.isnan(docked_at) and pos_err <= POSITION_TOL_M and head_err <= HEADING_TOL_DEG:
            docked_at, arrival_speed = t, speed_true
            end_step = min(steps, k + round(config.hold_s / dt) + 1)
        if k % config.record_every == 0 or k == end_step - 1:
            cross = path.closest_point(float(base[0]), float(base[1])).distance_m
            rows.append([t, base[0], base[1], float(wrap_angle(float(base[2]))), base[3],
                         base[4], base[5], est_state.x_m, est_state.y_m,
                         float(wrap_angle(est_state.heading_rad)), force, torque,
                         throttles[0], throttles[1], left, right, cross, _HEALTH_CODE[health],
                         float(touched)])
        if k == end_step - 1:
            break
        wrench = thrusts_to_wrench(left, right, boat)
        state_cg = step(state_cg, wrench, boat, dt, current)
        state_cg, touched = resolve_wall_contact(state_cg, boat, walls)
        if touched:
            if math.isnan(docked_at):
                contacts_before += 1
            else:
                contacts_after += 1
    data = np.array(rows)
    table = {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(COLUMNS)}
    metrics = _metrics(table, path, docked_at, arrival_speed, contacts_before, contacts_after,
                       config)
    metrics.update({"replans": replans, "replan_failures": replan_failures,
                    "lost_frames": lost_frames})
    return LoopResult(table, path, metrics, estimator, dict(cam.counts) if cam else {})


def _plant_thrust(boat: BoatConfig, throttles: tuple[float, float], t_s: float,
                  rng: np.random.Generator | None) -> tuple[float, float]:
    voltage = battery_voltage_v(boat.motor, t_s)
    left = throttle_to_thrust_n(boat.motor, MotorSide.LEFT, throttles[0], voltage)
    right = throttle_to_thrust_n(boat.motor, MotorSide.RIGHT, throttles[1], voltage)
    if rng is not None:
        left *= 1.0 + 0.03 * float(rng.standard_normal())
        right *= 1.0 + 0.03 * float(rng.standard_normal())
    return left, right


def _sensors(config: LoopConfig, world: WorldConfig, boat: BoatConfig,
             camera: CameraModel | None, rng: np.random.Generator) -> tuple[Any, Any, Any]:
    """Build the replay pipeline around one slam estimator, and the camera model.

    Raises:
        ValueError: unknown camera_kind.
    """
    from slam import EstimatorConfig, make_estimator
    from tags.camera_yaml import load_camera_info
    from tools.replay.pipeline import LocalizationPipeline

    if camera is None:
        from planning.world import default_dataset_dir

        camera = CameraModel(load_camera_info(default_dataset_dir() / "camera.yaml"))
    estimator = make_estimator(config.estimator, EstimatorConfig(
        layout=world.tags, camera=camera, rig=boat.rig))
    pipeline = LocalizationPipeline({config.estimator: estimator}, camera, world.tags,
                                    boat.rig.T_base_cam, detector=None)
    if config.camera_kind == "render":
        from tools.docking.render_camera import RenderCamera

        seed = int(rng.integers(0, 2**31))
        return pipeline, estimator, RenderCamera.for_world(world, camera, boat.rig.T_base_cam,
                                                           seed)
    if config.camera_kind != "fast":
        raise ValueError(f"unknown camera_kind {config.camera_kind!r}; fast or render")
    return pipeline, estimator, FastCamera(world, camera, config.camera_noise, rng)


def _metrics(rows: dict[str, np.ndarray], path: Path, docked_at: float, arrival_speed: float,
             contacts_before: int, contacts_after: int, config: LoopConfig) -> dict[str, Any]:
    """Return the run's docking figures and its outcome against the issue's criteria."""
    t = rows["t_s"]
    x, y, psi = rows["x_m"][-1], rows["y_m"][-1], rows["psi_rad"][-1]
    final_pos = float(math.hypot(x, y))
    final_head = math.degrees(abs(float(wrap_angle(psi - math.pi))))
    docked = not math.isnan(docked_at)
    held = docked and final_pos <= POSITION_TOL_M and final_head <= HEADING_TOL_DEG \
        and t[-1] >= docked_at + config.hold_s - 1e-6
    approach = t <= (docked_at if docked else t[-1])
    cross = rows["cross_track_m"][approach]
    est_err = np.hypot(rows["est_x_m"] - rows["x_m"], rows["est_y_m"] - rows["y_m"])
    cause = None
    if not docked:
        cause = "did not reach the berth within the time limit"
    elif docked_at > 90.0:
        cause = "docked after 90 s"
    elif arrival_speed > ARRIVAL_SPEED_TOL_MPS:
        cause = f"arrived too fast at {arrival_speed:.2f} m/s"
    elif contacts_before:
        cause = "touched a wall on the way in"
    elif not held:
        cause = "did not stay docked for the hold time"
    elif contacts_after:
        cause = "pressed against the berth while holding"
    return {
        "success": cause is None, "failure_cause": cause, "docked": docked,
        "docked_at_s": None if not docked else float(docked_at),
        "arrival_speed_mps": None if not docked else float(arrival_speed),
        "final_position_error_m": final_pos, "final_heading_error_deg": final_head,
        "cross_track_rmse_m": float(np.sqrt(np.mean(cross ** 2))) if len(cross) else 0.0,
        "wall_contact_steps": contacts_before, "hold_contact_steps": contacts_after,
        "estimate_error_median_m": float(np.median(est_err)),
        "estimate_error_max_m": float(np.max(est_err)),
        "saturated_fraction": float(np.mean(
            (np.abs(rows["throttle_left"]) >= 0.999) | (np.abs(rows["throttle_right"]) >= 0.999))),
        "duration_s": float(t[-1]), "path_length_m": path.length_m,
        "start": list(config.start), "seed": config.seed, "estimator": config.estimator,
        "current_mps": list(config.current_mps),
    }
