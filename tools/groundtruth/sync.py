"""Tie the video's clock to a bag's: the boat's yaw rate seen by the drone against the IMU's.

The video gives a heading per measured frame; differences over two frames give a yaw
rate. The IMU's gyro, rotated into base_link and integrated to a yaw angle Psi(t), gives
the same rate over the same interval: (Psi(t_k+1 + dt) - Psi(t_k-1 + dt)) / (2 h). A
cross-correlation over the whole IMU span finds the basin of dt, then a bounded Brent
search refines it on the mean square rate difference (bias removed) — the grid-then-Brent
scheme of `slam.association.estimate_time_offset`, on a scalar signal instead of poses.
A fine grid (5 ms over +-0.15 s) guards the Brent step from the correlation's blunt peak.
The uncertainty is the least-squares one: var(dt) = s^2 / (N mean(d rate / dt ^2)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import correlate

from tags.frames import wrap_angle
from tags.types import FloatArray
from tools.errors import ToolError

__all__ = ["GyroTrace", "SyncResult", "gyro_from_bag", "synchronise", "video_yaw_rate"]


@dataclass(frozen=True)
class GyroTrace:
    """The IMU's yaw rate about base_link z: stamps (s, the bag's clock) and rate (rad/s)."""

    stamps_s: FloatArray
    yaw_rate_radps: FloatArray


@dataclass(frozen=True)
class SyncResult:
    """The video-to-bag offset: t_bag = t_video + offset_s.

    Attributes:
        offset_s: the offset, s.
        sigma_s: its 1-sigma uncertainty, s.
        rate_rms_radps: RMS yaw-rate residual at the offset, rad/s.
        pairs: yaw-rate samples compared.
        correlation: normalised peak of the coarse cross-correlation (0..1).
    """

    offset_s: float
    sigma_s: float
    rate_rms_radps: float
    pairs: int
    correlation: float


def gyro_from_bag(path: Path, R_base_imu: FloatArray, topic: str | None = None) -> GyroTrace:
    """Read the IMU's gyro from a bag as base_link yaw rate.

    Args:
        path: the bag.
        R_base_imu: the IMU's orientation in base_link (3x3).
        topic: the IMU topic (None: found by type).

    Raises:
        BagError: the bag cannot be read or has no IMU.
        ToolError: too few IMU samples.
    """
    from tools.bags import BagSource, TopicKind

    source = BagSource(path, kinds=[TopicKind.IMU], required=[TopicKind.IMU],
                       topics={TopicKind.IMU: topic} if topic else None)
    stamps, rates = [], []
    row = np.asarray(R_base_imu, dtype=float)[2]
    for item in source.records():
        sample = item.record
        gyro = np.asarray(sample.gyro_radps, dtype=float)  # type: ignore[union-attr]
        stamps.append(item.stamp_ns)
        rates.append(float(row @ gyro))
    if len(stamps) < 10:
        raise ToolError(f"{path}: {len(stamps)} IMU samples, too few to synchronise")
    stamps_ns = np.asarray(stamps, dtype=np.int64)
    order = np.argsort(stamps_ns, kind="stable")
    # float64 seconds of a 2021 epoch stamp resolve 0.24 us: ample for a ms offset.
    return GyroTrace(np.asarray(stamps_ns[order] * 1e-9, dtype=float),
                     np.asarray(rates, dtype=float)[order])


def video_yaw_rate(video_time_s: FloatArray, heading_rad: FloatArray, span: int = 1
                   ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return (t_before, t_after, rate) from headings 2 `span` frames apart (NaN = dropped).

    rate_k = wrap(psi_k+n - psi_k-n) / (t_k+n - t_k-n), n = span, where both exist: the
    mean yaw rate over the window, which the IMU's integrated gyro gives exactly.
    """
    t = np.asarray(video_time_s, dtype=float)
    psi = np.asarray(heading_rad, dtype=float)
    n = 2 * max(1, int(span))
    before, after = psi[:-n], psi[n:]
    ok = np.isfinite(before) & np.isfinite(after)
    delta = np.asarray(wrap_angle(after[ok] - before[ok]), dtype=float)
    t0, t1 = t[:-n][ok], t[n:][ok]
    rate: FloatArray = delta / (t1 - t0)
    return t0, t1, rate


def _cumulative_yaw(gyro: GyroTrace) -> FloatArray:
    # Psi(t_i) = trapezoidal integral of the rate from the first sample.
    steps = 0.5 * (gyro.yaw_rate_radps[1:] + gyro.yaw_rate_radps[:-1]) * np.diff(gyro.stamps_s)
    out: FloatArray = np.concatenate([[0.0], np.cumsum(steps)])
    return out


def synchronise(video_time_s: FloatArray, heading_rad: FloatArray, gyro: GyroTrace,
                grid_hz: float = 100.0, window_s: float = 0.4) -> SyncResult:
    """Estimate t_bag = t_video + offset from the video's headings and the IMU's gyro.

    Args:
        video_time_s: each frame's video time (index / fps), s.
        heading_rad: each frame's measured heading (NaN: dropped), rad.
        gyro: the IMU's yaw rate on the bag's clock.
        grid_hz: rate of the coarse cross-correlation grid, Hz.
        window_s: the yaw rate is the mean over this window (longer: less of the
            video's heading noise, same exactness), s.

    Raises:
        ToolError: too few measured frames, or the boat never turns enough to tell.
    """
    frame_s = float(np.median(np.diff(video_time_s))) if len(video_time_s) > 1 else 1.0
    t0, t1, rate = video_yaw_rate(video_time_s, heading_rad,
                                  max(1, round(0.5 * window_s / frame_s)))
    if len(rate) < 20:
        raise ToolError(f"{len(rate)} yaw-rate samples from the video, need 20 to "
                        "synchronise")
    if float(np.std(rate)) < 0.02:
        raise ToolError("the boat hardly turns in the video (yaw rate std "
                        f"{np.std(rate):.3f} rad/s): its clock cannot be tied to the IMU's")
    psi = _cumulative_yaw(gyro)
    # Coarse: both rates on one grid, the video's (zero where unmeasured) slid over the IMU's.
    step = 1.0 / grid_hz
    mid = 0.5 * (t0 + t1)
    video_grid = np.arange(0.0, float(mid[-1] - mid[0]) + step, step)
    video_signal = np.zeros(len(video_grid))
    index = np.clip(np.round((mid - mid[0]) / step).astype(int), 0, len(video_grid) - 1)
    video_signal[index] = rate - rate.mean()
    weight = np.zeros(len(video_grid))
    weight[index] = 1.0
    imu_grid = np.arange(gyro.stamps_s[0], gyro.stamps_s[-1], step)
    if len(imu_grid) < len(video_grid):
        raise ToolError("the IMU recording is shorter than the video: cannot synchronise")
    imu_psi = np.interp(imu_grid + 0.5 * step, gyro.stamps_s, psi) - np.interp(
        imu_grid - 0.5 * step, gyro.stamps_s, psi)
    imu_rate = imu_psi / step
    imu_rate -= imu_rate.mean()
    # The IMU's energy under the video's sampling pattern normalises each lag.
    numerator = correlate(imu_rate, video_signal, mode="valid", method="fft")
    energy = correlate(imu_rate**2, weight, mode="valid", method="fft")
    norm = np.sqrt(np.maximum(energy, 1e-12) * float(np.sum(video_signal**2)))
    score = numerator / norm
    lag = int(np.argmax(score))
    # grid index j: video mid time mid[0] + s sits at imu_grid[j] + s.
    coarse = float(imu_grid[lag] - mid[0])

    def mean_square(offset_s: float) -> float:
        imu = (np.interp(t1 + offset_s, gyro.stamps_s, psi)
               - np.interp(t0 + offset_s, gyro.stamps_s, psi)) / (t1 - t0)
        residual = rate - imu
        return float(np.mean((residual - residual.mean()) ** 2))

    # The correlation's peak is blunt (its rates are 1-step means, the video's are window
    # means): scan the exact cost around it, then Brent within a step of the best.
    fine_step = 0.005
    grid = coarse + np.arange(-0.15, 0.15 + 0.5 * fine_step, fine_step)
    costs = np.array([mean_square(float(o)) for o in grid])
    best = float(grid[int(np.argmin(costs))])
    # Brent on the step from the best grid point: its tolerance is relative to x, and an
    # epoch offset (1.6e9 s) would make it stop at once.
    result = minimize_scalar(lambda u: mean_square(best + u), bounds=(-fine_step, fine_step),
                             method="bounded", options={"xatol": 1e-5})
    offset = best + float(result.x) if float(result.fun) <= float(costs.min()) else best
    s2 = mean_square(offset)
    # Gauss-Newton: cost(dt) ~ s^2 + (dt - dt*)^2 C, C from a parabola fitted to the cost
    # over +-10 ms (a single finite difference is at the mercy of the noise).
    probe = offset + np.linspace(-0.01, 0.01, 9)
    curvature = float(np.polyfit(probe - offset, [mean_square(float(p)) for p in probe],
                                 2)[0])
    # Samples overlap by the window: about one independent one per window.
    independent = max(1.0, float(t1[-1] - t0[0]) / float(np.median(t1 - t0)))
    sigma = math.sqrt(s2 / (independent * curvature)) if curvature > 0 else math.inf
    return SyncResult(offset_s=offset, sigma_s=sigma, rate_rms_radps=math.sqrt(s2),
                      pairs=len(rate), correlation=float(score[lag]))
