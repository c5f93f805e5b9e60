"""System identification of the 3-DOF model: drag D1..D5 and motor gains from poses + commands.

Output-error fit by multiple shooting (`control.shooting`): the log is cut into segments
of `segment_s`, each simulated from its own free initial cg state through the model and
the motor curve, and compared with the logged poses; consecutive segments are tied by a
soft continuity residual (hard continuity would make one long simulation, which a wave or
a poor starting drag drives far off the log, and then the fit falls into a local
minimum). `scipy.optimize.least_squares` minimises the sum of squares, first on shorter
segments (`warmup_segments_s`), then on `segment_s` from that solution.

Mass, yaw inertia, cg offset, thruster separation, dead zone, the right motor's knee, the
battery sag and max_thrust come from boat.yaml and stay fixed: the motor gains are the
thrust slopes relative to `max_thrust_n` (boat.yaml's), so with mass and inertia known
the force scale and the drag are separable (acceleration transients give F/m, steady
speed F/D1). A uniform water current (map x, y) is fitted as a nuisance.

Uncertainties: cov = s^2 (J^T J)^-1 at the solution, J the Jacobian of the whitened
residuals and s^2 = sum(r^2) / (m - n) the residual variance (so a wrong pose noise
guess rescales away), times (1 + rho) / (1 - rho) for residuals correlated from one pose
to the next (rho their lag-1 correlation: unmodelled waves); 1-sigma of the free
parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from control.boat import BoatConfig, MotorModel
from control.errors import ControlError
from control.shooting import (
    ALL_NAMES,
    CURRENT_NAMES,
    DRAG_NAMES,
    MOTOR_NAMES,
    InputKind,
    ShootingProblem,
    SysidLog,
)
from tags.frames import wrap_angle

__all__ = [
    "ALL_NAMES",
    "DRAG_NAMES",
    "MOTOR_NAMES",
    "InputKind",
    "SysidConfig",
    "SysidLog",
    "SysidResult",
    "boat_with_parameters",
    "fit",
    "parameters_of",
]


@dataclass(frozen=True)
class SysidConfig:
    """How to fit.

    Attributes:
        segment_s: multiple-shooting segment length, s.
        warmup_segments_s: shorter segment lengths fitted first, in order, s.
        dt_s: integration step, s (commands are sampled at step starts).
        pose_sigma_m, heading_sigma_rad: pose noise used to weight the residuals.
        fit_current: fit a uniform water current.
        fit_reverse: fit `reverse_fraction` (None: only if the log reverses enough).
        loss: scipy least_squares loss ("linear"; "soft_l1" for logs with outliers).
        max_nfev: iteration budget (Jacobian evaluations).
    """

    segment_s: float = 5.0
    warmup_segments_s: tuple[float, ...] = (2.0,)
    dt_s: float = 0.05
    pose_sigma_m: float = 0.01
    heading_sigma_rad: float = 0.01
    fit_current: bool = True
    fit_reverse: bool | None = None
    loss: str = "linear"
    max_nfev: int = 60


@dataclass(frozen=True)
class SysidResult:
    """The fit.

    Attributes:
        names: fitted parameter names (subset of D1..D5, motor gains, current).
        values, std: estimates and 1-sigma uncertainties, same order.
        initial: the starting values, same order.
        residual_rms_m, residual_rms_rad: pose residual RMS at the solution.
        residual_lag1_correlation: lag-1 correlation of the whitened pose residuals, which
            inflates `std` by sqrt((1 + rho) / (1 - rho)).
        poses, segments: how much data went in.
        nfev: residual evaluations used; success, message: scipy's verdict.
    """

    names: tuple[str, ...]
    values: tuple[float, ...]
    std: tuple[float, ...]
    initial: tuple[float, ...]
    residual_rms_m: float
    residual_rms_rad: float
    residual_lag1_correlation: float
    poses: int
    segments: int
    nfev: int
    success: bool
    message: str

    def as_dict(self) -> dict[str, float]:
        """Return {name: value}."""
        return dict(zip(self.names, self.values, strict=True))


def parameters_of(boat: BoatConfig) -> dict[str, float]:
    """Return the identifiable parameters of a boat (current zero) by name."""
    motor = boat.motor
    return {**dict(zip(DRAG_NAMES, boat.drag, strict=True)), "left_gain": motor.left_gain,
            "right_gain": motor.right_gain, "right_gain_low": motor.right_gain_low,
            "reverse_fraction": motor.reverse_fraction, "current_x_mps": 0.0,
            "current_y_mps": 0.0}


def boat_with_parameters(boat: BoatConfig, params: dict[str, float]) -> BoatConfig:
    """Return `boat` with drag and motor gains replaced by those named in `params`."""
    drag = tuple(params.get(name, value) for name, value in zip(DRAG_NAMES, boat.drag,
                                                                 strict=True))
    motor: MotorModel = replace(boat.motor, **{name: params[name] for name in MOTOR_NAMES
                                               if name in params})
    return replace(boat, drag=(drag[0], drag[1], drag[2], drag[3], drag[4]), motor=motor)


def _free_names(log: SysidLog, boat: BoatConfig, config: SysidConfig) -> tuple[str, ...]:
    names: list[str] = list(DRAG_NAMES)
    if log.kind is InputKind.THROTTLE:
        names += ["left_gain", "right_gain", "right_gain_low"]
        reverse = config.fit_reverse
        if reverse is None:
            dz = boat.motor.dead_zone
            backing = np.mean((log.left < -dz) | (log.right < -dz)) if len(log.left) else 0.0
            reverse = bool(backing >= 0.05)
        if reverse:
            names.append("reverse_fraction")
    if config.fit_current:
        names += list(CURRENT_NAMES)
    return tuple(names)


def fit(log: SysidLog, boat: BoatConfig, config: SysidConfig | None = None,
        initial: dict[str, float] | None = None) -> SysidResult:
    """Fit drag, motor gains (and the current) of `boat` to a log by output error.

    Args:
        log: poses and commands.
        boat: the fixed parameters (mass, inertia, cg, thrusters, motor curve shape) and,
            unless `initial` says otherwise, the starting drag and gains.
        config: fit settings.
        initial: starting values by name (see `parameters_of`); missing names from `boat`.

    Returns:
        The estimates with 1-sigma uncertainties.

    Raises:
        ControlError: the log is too short, or the fit has more unknowns than data.
    """
    config = config or SysidConfig()
    if len(log.pose_t_s) < 8:
        raise ControlError(f"need at least 8 poses to fit, the log has {len(log.pose_t_s)}")
    start = parameters_of(boat)
    start.update(initial or {})
    free = _free_names(log, boat, config)
    theta0 = np.array([start[name] for name in free])
    theta = theta0
    nfev = 0
    # Short segments first: each simulates only a little way from logged states, so a
    # poor starting drag cannot carry the prediction far from the log (the long-segment
    # cost has local minima there); then the configured length from that solution.
    for segment_s in (*(s for s in config.warmup_segments_s if s < config.segment_s),
                      config.segment_s):
        problem = ShootingProblem(
            log, boat, free, {**start, **dict(zip(free, (float(v) for v in theta),
                                                  strict=True))},
            segment_s, config.dt_s, config.pose_sigma_m, config.heading_sigma_rad)
        z0 = np.concatenate([theta, problem.initial_states().ravel()])
        m = len(problem.residuals(z0))
        if m <= len(z0):
            raise ControlError(f"{m} residuals cannot fix {len(z0)} unknowns; log too short")
        # MINPACK's Levenberg-Marquardt for the plain loss: its QR is its own Fortran,
        # while trf's SVD goes through threaded BLAS, which on a loaded 2-core machine
        # spins (2 s per iteration instead of 10 ms). Robust losses need trf.
        method = "lm" if config.loss == "linear" else "trf"
        solution = least_squares(problem.residuals, z0, jac=problem.jacobian, method=method,
                                 x_scale="jac", loss=config.loss, f_scale=3.0,
                                 max_nfev=config.max_nfev * (len(z0) + 1)
                                 if method == "lm" else config.max_nfev)
        theta = solution.x[:len(free)]
        nfev += int(solution.nfev)
    jac = problem.jacobian(solution.x)
    res = problem.residuals(solution.x)
    variance = float(res @ res) / (m - len(z0))
    theta, states = problem.split(solution.x)
    poses, _ = problem.simulate([problem.globals_of(theta)], states[None])
    pose_res = problem.pose_residuals(poses)[0]          # (S, P, 3), zero-padded
    # Waves and thrust noise make consecutive residuals alike, and then (J^T J)^-1 is
    # too optimistic; scale by the AR(1) variance factor (1 + rho) / (1 - rho) of the
    # residuals' lag-1 correlation (pooled over segments and axes, pairs of real samples).
    pairs = problem.valid[:, 1:] & problem.valid[:, :-1]
    lagged = np.sum(pose_res[:, 1:][pairs] * pose_res[:, :-1][pairs])
    rho = float(np.clip(lagged / max(float(np.sum(pose_res[problem.valid] ** 2)), 1e-300),
                        0.0, 0.95))
    # cov = s^2 (J^T J)^-1; pinv guards an unexcited (rank-deficient) direction.
    cov = variance * (1.0 + rho) / (1.0 - rho) * np.linalg.pinv(jac.T @ jac)
    n_g = len(free)
    std = np.sqrt(np.clip(np.diag(cov)[:n_g], 0.0, None))
    diff = (poses[0] - problem.meas)[problem.valid]
    return SysidResult(
        names=free, values=tuple(float(v) for v in theta), std=tuple(float(v) for v in std),
        initial=tuple(float(v) for v in theta0),
        residual_rms_m=float(np.sqrt(np.mean(diff[:, :2] ** 2))),
        residual_rms_rad=float(np.sqrt(np.mean(np.asarray(wrap_angle(diff[:, 2])) ** 2))),
        residual_lag1_correlation=rho,
        poses=int(problem.valid.sum()), segments=problem.n_seg, nfev=nfev,
        success=bool(solution.success), message=str(solution.message))
