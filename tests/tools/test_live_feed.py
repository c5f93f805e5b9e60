"""The live runner's frame/IMU ordering: a frame need not wait for an IMU sample that
cannot precede it, and a sample that comes after its frame was fed is dropped (never fed
nor recorded), so the recording replays to the same estimates."""

from __future__ import annotations

from collections import deque
from types import SimpleNamespace

import numpy as np

from tags.types import ImuSample
from tools.live.runner import LiveRunner

_MS = 1_000_000


class _Pipeline:
    def __init__(self) -> None:
        self.fed: list[int] = []

    def on_imu(self, sample: ImuSample) -> None:
        self.fed.append(sample.stamp_ns)


def _runner(intervals: int = 10) -> LiveRunner:
    runner = LiveRunner.__new__(LiveRunner)  # only the feeding state, no link or source
    runner.pipeline = _Pipeline()  # type: ignore[assignment]
    runner.recorder = None
    runner.counts = {"imu_after_frame": 0}
    runner.imu_buffer = deque()
    runner.fed_imu_ns = runner.fed_frame_ns = 0
    runner.last_imu_ns = 100 * _MS
    runner.watchdog = SimpleNamespace(  # type: ignore[assignment]
        imu=SimpleNamespace(intervals_ns=deque([20 * _MS] * intervals)))
    return runner


def _sample(stamp_ns: int) -> ImuSample:
    return ImuSample(stamp_ns, np.zeros(3), np.zeros(3))


def test_a_frame_before_the_next_imu_sample_is_due_need_not_wait() -> None:
    runner = _runner()
    assert runner._imu_passed(110 * _MS)  # next sample due at 120 ms
    assert not runner._imu_passed(119_500_000)  # within 1 ms of it: wait
    assert not runner._imu_passed(130 * _MS)  # a sample at 120 ms may still come
    assert not _runner(intervals=3)._imu_passed(110 * _MS)  # period not known yet


def test_an_imu_sample_arriving_after_its_frame_was_fed_is_dropped() -> None:
    runner = _runner()
    runner.fed_frame_ns = 110 * _MS
    runner.imu_buffer.extend([_sample(105 * _MS), _sample(125 * _MS)])
    runner._feed_imu(130 * _MS)
    assert runner.pipeline.fed == [125 * _MS]  # type: ignore[attr-defined]
    assert runner.counts["imu_after_frame"] == 1


def test_the_per_frame_figures_keep_the_newest_n_in_order() -> None:
    from tools.live.summary import Ring, stats

    ring = Ring(100)
    for i in range(1000):
        ring.append(float(i))
    assert len(ring) == 100 and list(ring) == [float(i) for i in range(900, 1000)]
    assert stats(ring)["median"] == 949.5
