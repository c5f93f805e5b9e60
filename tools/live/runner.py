"""`berth live`: camera + MAVLink IMU -> the replay pipeline -> docking thrust and EKF3 odometry.

Two threads. The I/O loop (a tick every ~2 ms, never blocked by the estimator) reads
MAVLink (IMU mapped onto the companion clock through TIMESYNC / SYSTEM_TIME) and frames,
runs the watchdog (tools/live/watchdog.py: faults detected from events) and its neutral
sequence, refreshes the RC overrides, and sends ODOMETRY to EKF3 on a fixed schedule
(`odometry_rate_hz`) from the estimator's newest estimate carried to the send time
through the IMU samples that came after it. The estimator thread feeds the *same*
LocalizationPipeline as `berth replay` in stamp order (a frame waits until no IMU sample
before it can still come, at most `frame_wait_s`; one that comes anyway is dropped
unrecorded, so a recording replays to the same estimates), then per estimate in --dock
runs the registry's planner (once) and controller -> thrust, sent at once (latency;
tools/live/commanding.py). A command is sent only under the lock the watchdog's trip
takes, so none can follow a neutral. The link serialises sends from both threads. berth
never arms: it waits for a person to arm. Recording: tools/live/recorder.py.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from control.mavlink import VehicleLink
from tags.errors import BerthError
from tags.frames import pose3_to_tq
from tags.types import ImageFrame, ImuSample, StateEstimate, TagCornerDetection, TagDetections
from tools.live.commanding import command_tick, control, fence
from tools.live.config import LiveConfig, LiveMode, ThrustMode
from tools.live.housekeeping import housekeep
from tools.live.inputs import IMU_MESSAGES, imu_sample, imu_stamp_ns, vehicle_time_ns
from tools.live.outputs import (
    load_channel_map,
    neutral_channels,
    odometry_fields,
    propagate,
    quality_pct,
)
from tools.live.recorder import Recorder, TeeWriter
from tools.live.sources import FrameSource, open_source
from tools.live.summary import Ring, open_estimate_stream
from tools.live.watchdog import Input, Watchdog
from tools.replay.pipeline import FrameResult

__all__ = ["LATENCY_STAGES", "LiveConfig", "LiveMode", "ThrustMode", "run_live"]

# The stages of frame-to-command latency, in order (see LiveRunner.stages_ms).
LATENCY_STAGES = ("to_arrival", "to_estimator", "imu_feed", "estimate", "command")
# Per-frame estimator records kept (about a minute at 15 Hz): nothing reads older ones
# live, and the recording holds the whole run.
LIVE_HISTORY_FRAMES = 900


class LiveRunner:
    """The loop of `berth live` (build with a LiveConfig, call `run()`)."""

    def __init__(self, config: LiveConfig) -> None:
        from control.boat import load_boat
        from planning.world import default_dataset_dir, load_world
        from slam import EstimatorConfig, Mode, make_estimator
        from slam.platform import load_platform
        from tags.camera import CameraModel
        from tags.camera_yaml import load_camera_info
        from tools.replay.pipeline import LocalizationPipeline

        self.config = config
        data = default_dataset_dir()
        self.paths = {"world.yaml": config.world or data / "world.yaml",
                      "camera.yaml": config.camera or data / "camera.yaml",
                      "boat.yaml": config.boat or data / "boat.yaml"}
        self.world = load_world(self.paths["world.yaml"])
        self.boat = load_boat(self.paths["boat.yaml"])
        self.channels = load_channel_map(self.paths["boat.yaml"])
        camera = CameraModel(load_camera_info(self.paths["camera.yaml"]))
        self.source: FrameSource = open_source(config.source)
        detector = None
        if not config.source.startswith("sim:"):
            from tags.detect import TagDetector

            detector = TagDetector(camera, self.world.tags)
        # boat.yaml's platform (base_link height above the waterline, surface-prior sigmas)
        # as replay applies it.
        estimator_config = load_platform(self.paths["boat.yaml"]).apply(EstimatorConfig(
            layout=self.world.tags, camera=camera, rig=self.boat.rig, mode=Mode.ONLINE,
            use_imu=True, history_frames=LIVE_HISTORY_FRAMES))

        def new_pipeline() -> LocalizationPipeline:
            return LocalizationPipeline(
                {"fg": make_estimator("fg", estimator_config)}, camera, self.world.tags,
                self.boat.rig.T_base_cam, detector)

        self._make_pipeline = new_pipeline
        self.pipeline = new_pipeline()
        self.recorder = (Recorder(config.out_dir / "recording", config.recorder, self.paths)
                         if config.out_dir is not None else None)
        self.link = VehicleLink(config.connect, signing_key=config.signing_key,
                                allow_unsigned=config.allow_unsigned)
        self.link.mav.file = TeeWriter(self.link.conn, self.recorder)
        self.watchdog = Watchdog(config.watchdog)
        # (arrival ns, frame): a frame waits for the IMU from when it came, not from its
        # stamp (a source whose stamps lag would find every frame waited out).
        self.pending: deque[tuple[int, ImageFrame | TagDetections]] = deque(maxlen=32)
        self.recent_imu: deque[ImuSample] = deque(maxlen=200)  # for ODOMETRY propagation
        self.newest: StateEstimate | None = None  # published by the estimator thread
        self.allowed = False  # the watchdog's verdict, under command_lock
        self.command_lock = threading.Lock()
        self.worker_error: BaseException | None = None
        self.last_imu_ns = 0
        self.fed_imu_ns = 0
        self.fed_frame_ns = 0
        # Set by the I/O loop when an input arrives: the estimator thread wakes at once.
        self.wake = threading.Event()
        self.imu_buffer: deque[ImuSample] = deque(maxlen=5000)
        self.latest: StateEstimate | None = None
        self.was_lost = True
        self.reset_counter = 0
        self.path: Any = None
        self.controller: Any = None
        self.command: dict[int, int] | None = None
        self.docked_since_ns: int | None = None
        # The newest ~55 min at 15 Hz, allocated up front; `timeline` keeps per-minute figures.
        self.latency_ms = Ring(50_000)
        self.cpu_ms = Ring(50_000)
        self.window: dict[str, list[float]] = {"latency_ms": [], "cpu_ms": []}
        # Where a commanded frame's latency went (stamp -> arrival -> picked by the
        # estimator thread -> IMU fed -> estimate -> command sent), ms per stage.
        self.stages_ms: dict[str, Ring] = {
            name: Ring(50_000) for name in (*LATENCY_STAGES, "estimate_fg_update")}
        self._frame_marks_ns: tuple[int, int, int] = (0, 0, 0)
        self.timeline: deque[dict[str, Any]] = deque(maxlen=1440)
        # The online estimates stream to DIR/estimate.tum as TUM rows, line by line:
        # kept in memory they grew with the run, and a crash would lose them all.
        self.estimate_tum = open_estimate_stream(config.out_dir)
        self.faults: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {"imu_before_clock": 0, "odometry_sent": 0,
                                       "commands_sent": 0, "neutral_sent": 0,
                                       "frames_before_imu": 0, "frames_without_imu": 0,
                                       "estimator_restarts": 0, "frames_skipped": 0,
                                       "frames": 0,
                                       "imu_received": 0, "imu_out_of_order": 0,
                                       "frames_late": 0, "imu_after_frame": 0}
        self.log_lines: list[str] = []
        self.param_report: list[dict[str, object]] = []
        self.mode_requests = 0
        self.mode_reached = False  # the vehicle has been in the wanted mode once
        self.berth_hold = False  # the vehicle is in a HOLD berth asked for (GUIDED faults)
        self.stopped = False
        self.next_odometry_ns = 0
        self.run_start_ns = 0
        self.last_imu_arrival_ns = 0
        self.last_frame_arrival_ns = 0
        self.R_base_imu = np.asarray(self.boat.rig.T_base_imu.rotation().matrix(), dtype=float)

    def stop(self) -> None:
        """Ask the loop to end at its next tick (neutral thrust, outputs written)."""
        self.stopped = True

    # -- helpers -------------------------------------------------------------------------
    def _new_estimator(self) -> None:
        counts = self.pipeline.counts
        self.pipeline = self._make_pipeline()
        self.pipeline.counts.update(counts)

    def log(self, text: str) -> None:
        """Log a line to stderr (and the run's log)."""
        line = f"berth live: {text}"
        self.log_lines.append(line)
        sys.stderr.write(line + "\n")

    # -- the loop ------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run until --max-duration (or docked); return the --json object."""
        start = time.monotonic_ns()
        self.run_start_ns = start
        end = start + int(self.config.max_duration_s * 1e9)
        timers: dict[str, int] = {"timeline": start}  # its first window closes at +timeline_s

        def every(name: str, period_s: float, now: int) -> bool:
            if now - timers.get(name, -(10**18)) >= period_s * 1e9:
                timers[name] = now
                return True
            return False

        # The I/O loop gets the interpreter within 1 ms of the estimator's Python code.
        previous_switch = sys.getswitchinterval()
        sys.setswitchinterval(0.001)
        worker = threading.Thread(target=self._estimator_loop, name="berth-estimator",
                                  daemon=True)
        worker.start()
        try:
            while self.worker_error is None:
                now = time.monotonic_ns()
                if now >= end or self._finished(now) or self.stopped:
                    break
                housekeep(self, now, every)
                self._read_inputs()
                now = time.monotonic_ns()
                command_tick(self, now, every)
                self._odometry(now)
                time.sleep(0.002)
        finally:
            self.stopped = True
            worker.join(timeout=10.0)
            sys.setswitchinterval(previous_switch)
            self._shutdown()
        if self.worker_error is not None:
            raise self.worker_error
        from tools.live.summary import summarize

        return summarize(self, start)

    def _estimator_loop(self) -> None:
        """The estimator thread: frames and IMU into the pipeline, then the controller."""
        timers: dict[str, int] = {}

        def every(name: str, period_s: float, now: int) -> bool:
            if now - timers.get(name, -(10**18)) >= period_s * 1e9:
                timers[name] = now
                return True
            return False

        try:
            while not self.stopped:
                self.wake.clear()
                fed = self._process_frames()
                newest = self.pipeline.primary.latest() if self.latest is not None else None
                if newest is None or (self.latest is not None
                                      and newest.stamp_ns < self.latest.stamp_ns):
                    newest = self.latest
                self.newest = newest
                self._control_between_frames(time.monotonic_ns(), every)
                if not fed:
                    self.wake.wait(0.002)
        except BaseException as exc:  # handed to the I/O loop, which stops and re-raises
            self.worker_error = exc

    def _read_inputs(self) -> None:
        for stamp, message in self.link.poll():
            self._on_message(stamp, message)
        for frame in self.source.poll():
            self.last_frame_arrival_ns = time.monotonic_ns()
            self.watchdog.on_frame(frame.stamp_ns)
            self.pending.append((self.last_frame_arrival_ns, frame))
            self.wake.set()

    def _on_message(self, stamp: int, message: Any) -> None:
        if self.recorder is not None:
            self.recorder.mavlink(stamp, message.get_msgbuf())
        from_vehicle = message.get_srcSystem() == self.link.target_system
        if from_vehicle:
            self.watchdog.on_link(stamp)
        kind = message.get_type()
        if kind in IMU_MESSAGES:
            sample = imu_sample(message, self.link.clock_map)
            if sample is None:
                self.counts["imu_before_clock"] += 1
                return
            self.counts["imu_received"] += 1
            if sample.stamp_ns <= self.last_imu_ns:
                self.counts["imu_out_of_order"] += 1
                return  # a repeated or reordered sample would break preintegration
            self.last_imu_ns = sample.stamp_ns
            self.last_imu_arrival_ns = stamp
            self.watchdog.on_imu(int(imu_stamp_ns(message) or 0), sample.stamp_ns)
            self.recent_imu.append(sample)
            # Held until the frames before it are fed: the estimator sees records in
            # stamp order, as `berth replay` feeds the recording.
            self.imu_buffer.append(sample)
            self.wake.set()
        elif from_vehicle and (vehicle_ns := vehicle_time_ns(message, self.link.clock_map,
                                                             stamp)) is not None:
            self.watchdog.on_vehicle_time(vehicle_ns)
        if kind == "STATUSTEXT":
            text = str(message.text)
            self.log(f"vehicle: {text}")
            if text.startswith("SIM fault "):
                parts = text.split()
                value = parts[-1].partition("=")[2]
                record: dict[str, Any] = {
                    "kind": parts[2], "measured_at": "vehicle servo outputs",
                    "time_to_neutral_ms": float(value) if value not in ("none", "idle")
                    else None}
                if value == "idle":
                    record["note"] = "thrust was already neutral when the fault began"
                self.faults.append(record)

    def _feed_imu(self, until_ns: int) -> None:
        """Feed (and record) the buffered IMU samples stamped at or before `until_ns`."""
        while self.imu_buffer and self.imu_buffer[0].stamp_ns <= until_ns:
            sample = self.imu_buffer.popleft()
            if sample.stamp_ns <= self.fed_frame_ns:
                # Came after the frame it precedes was fed (see _imu_passed): dropped,
                # never recorded, so the replay of the recording sees what we saw.
                self.counts["imu_after_frame"] += 1
                continue
            self.fed_imu_ns = sample.stamp_ns
            self.pipeline.on_imu(sample)
            if self.recorder is not None:
                self.recorder.imu(sample)

    def _process_frames(self) -> bool:
        """Feed the newest frame the IMU has caught up with; True if one was fed."""
        now = time.monotonic_ns()
        while self.pending:
            arrival_ns, frame = self.pending[0]
            if self.last_imu_ns == 0:
                self.pending.popleft()
                self.counts["frames_before_imu"] += 1
                continue
            waited = (now - arrival_ns) * 1e-9
            if frame.stamp_ns > self.last_imu_ns and not self._imu_passed(frame.stamp_ns):
                if waited < self.config.frame_wait_s:
                    return False  # wait for the IMU to reach the frame (replay's order)
                # The IMU did not catch up (stopped or late): a keyframe without IMU
                # between it and the last one would leave the graph underconstrained.
                self.pending.popleft()
                self.counts["frames_without_imu"] += 1
                continue
            self.pending.popleft()
            if frame.stamp_ns < self.fed_imu_ns:
                self.counts["frames_late"] += 1  # IMU after it was fed already
                continue
            if self.pending and self.pending[0][1].stamp_ns <= self.last_imu_ns:
                # A newer frame is ready too: a live runner wants the present (the
                # recording holds only the frames used, so replay matches).
                self.counts["frames_skipped"] += 1
                continue
            picked_ns = time.monotonic_ns()
            self._feed_imu(frame.stamp_ns)
            self.fed_frame_ns = frame.stamp_ns
            self._frame_marks_ns = (arrival_ns, picked_ns, time.monotonic_ns())
            self._on_frame(frame)
            return True
        # No frame is waiting: IMU older than any frame still to come goes in. Frames come
        # in stamp order, so that is safe up to just past the newest one; the wall clock
        # (less frame_wait_s) only rules once the camera has been silent for 0.5 s: a
        # source whose stamps lag (a loaded simulator) must not find its frames "late".
        limit = now - int(self.config.frame_wait_s * 1e9)
        newest = self.watchdog.camera.last_stamp_ns
        if newest is not None and now - self.last_frame_arrival_ns < 500_000_000:
            limit = min(limit, newest + self.watchdog.camera.period_ns // 2)
        self._feed_imu(limit)
        return False

    def _imu_passed(self, stamp_ns: int) -> bool:
        """True when no IMU sample stamped at or before `stamp_ns` is still to come.

        The next sample is due a period after the newest: when even the shortest recent
        interval (less 1 ms for the clock mapping) puts it past the frame, the frame
        need not wait for it (half the frame-to-command latency was this wait, ~P/2).
        """
        intervals = list(self.watchdog.imu.intervals_ns)  # one atomic copy
        return (len(intervals) >= 8 and self.last_imu_ns > 0
                and stamp_ns < self.last_imu_ns + min(intervals) - 1_000_000)

    def _on_frame(self, frame: ImageFrame | TagDetections) -> None:
        cpu0 = time.thread_time()
        self.counts["frames"] += 1
        result: FrameResult | None
        try:
            if isinstance(frame, TagDetections):
                result = self.pipeline.on_detections(frame)
                if self.recorder is not None:
                    self.recorder.detections(frame)
            else:
                result = self.pipeline.on_image(frame)
        except BerthError as exc:
            # The smoother can fail (an indeterminate system after a long IMU gap): start
            # a fresh estimator; the next estimate is a re-initialisation for EKF3.
            self.log(f"estimator failed ({str(exc).splitlines()[0]}); re-initialising")
            self.counts["estimator_restarts"] += 1
            self._new_estimator()
            self.was_lost = True
            self.watchdog.on_estimate(0, lost=True)
            return
        if not isinstance(frame, TagDetections):
            if self.recorder is not None and frame.image is not None:
                self.recorder.image(frame.stamp_ns, frame.image)
            if result is not None and self.recorder is not None:
                corners = tuple(TagCornerDetection(o.tag_id, o.corners_px)
                                for o in result.observations if o.corners_measured)
                self.recorder.detections(TagDetections(frame.stamp_ns, corners=corners))
        estimated_ns = time.monotonic_ns()
        report: Any = None if result is None else result.reports.get("fg")
        estimate = getattr(report, "estimate", None)
        self.watchdog.on_estimate(0 if report is None else int(report.accepted),
                                  lost=True if estimate is None else bool(estimate.lost))
        if estimate is None:
            return
        self.latest = estimate
        t_m, q_xyzw = pose3_to_tq(estimate.T_map_base)
        if self.estimate_tum is not None:
            self.estimate_tum.write(f"{estimate.stamp_ns * 1e-9:.9f} " + " ".join(
                f"{float(v):.9f}" for v in (*t_m, *q_xyzw)) + "\n")
        if self.recorder is not None:
            self.recorder.estimate(estimate)
        if self.was_lost and not estimate.lost:
            self.reset_counter += 1  # EKF3 accepts the jump of a re-initialisation only so
        self.was_lost = estimate.lost
        fence(self, estimate)
        if self.allowed and self.config.mode is LiveMode.DOCK \
                and control(self, estimate, time.monotonic_ns()):
            sent_ns = time.monotonic_ns()
            latency_ms = (sent_ns - frame.stamp_ns) * 1e-6
            self.latency_ms.append(latency_ms)
            self.window["latency_ms"].append(latency_ms)
            marks = (frame.stamp_ns, *self._frame_marks_ns, estimated_ns, sent_ns)
            for name, begin_ns, end_ns in zip(LATENCY_STAGES, marks, marks[1:], strict=False):
                self.stages_ms[name].append((end_ns - begin_ns) * 1e-6)
            self.stages_ms["estimate_fg_update"].append(float(report.update_ms))
        cpu_ms = (time.thread_time() - cpu0) * 1e3
        self.cpu_ms.append(cpu_ms)
        self.window["cpu_ms"].append(cpu_ms)

    def _propagated(self, now: int) -> StateEstimate | None:
        """Return the newest estimate carried to `now` through the IMU after it, or None."""
        # list(): one atomic copy of a deque the I/O thread appends to.
        return propagate(self.newest, list(self.recent_imu), now, self.R_base_imu)

    def _odometry(self, now: int) -> None:
        """Send ODOMETRY on its fixed schedule (I/O thread)."""
        if now < self.next_odometry_ns:
            return
        period_ns = int(1e9 / self.config.odometry_rate_hz)
        # Deadline schedule (a late tick does not shift the next one), never closer than
        # 25 ms: EKF3 drops external navigation closer than 20 ms apart.
        self.next_odometry_ns = max(self.next_odometry_ns + period_ns, now + 25_000_000)
        failing = set(self.watchdog.failing(now))
        propagated = self._propagated(now)
        if propagated is not None and not failing & {Input.CAMERA, Input.IMU, Input.ESTIMATE}:
            self._send_odometry(propagated)

    def _control_between_frames(self, now: int, every: Any) -> None:
        """Run the controller at its own rate on the propagated estimate (estimator thread)."""
        if (self.config.mode is LiveMode.DOCK and self.link.status.armed and self.allowed
                and every("control", 1.0 / self.config.command_rate_hz, now)):
            propagated = self._propagated(now)
            if propagated is not None:
                control(self, propagated, now)

    def _send_odometry(self, estimate: StateEstimate) -> None:
        if not self.link.clock_map.ready:
            return
        fields = odometry_fields(estimate)
        sigma = math.sqrt(max(0.0, float(np.nanmax(np.diag(estimate.covariance)[3:5]))))
        self.link.odometry(estimate.stamp_ns, fields.position_m, fields.quat_wxyz,
                           fields.velocity_body_mps, fields.rates_radps, fields.pose_covariance,
                           fields.velocity_covariance, self.reset_counter,
                           quality_pct(estimate.lost, sigma))
        self.counts["odometry_sent"] += 1

    def _finished(self, now: int) -> bool:
        hold = self.config.stop_when_docked_s
        return (hold is not None and self.docked_since_ns is not None
                and now - self.docked_since_ns >= hold * 1e9)

    def _shutdown(self) -> None:
        try:
            if self.config.mode is not LiveMode.ESTIMATE_ONLY:
                for _ in range(3):
                    self.link.rc_override(neutral_channels(self.channels))
                    time.sleep(0.02)
                self.link.rc_override(neutral_channels(self.channels, release=True))
        finally:
            self.link.close()
            self.source.close()
            if self.estimate_tum is not None:
                self.estimate_tum.close()
            if self.recorder is not None:
                self.recorder.close()

def run_live(config: LiveConfig) -> dict[str, Any]:
    """Run the live runner and return its summary (the --json object).

    SIGTERM and SIGINT end the run cleanly: neutral thrust, overrides released, the open
    recording segment closed and the outputs written.
    """
    import signal

    runner = LiveRunner(config)
    previous = {sig: signal.signal(sig, lambda *_: runner.stop())
                for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return runner.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
