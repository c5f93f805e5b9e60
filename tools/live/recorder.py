"""The live recording: rolling MCAP segments plus MAVLink tlogs that survive a crash.

Each segment is a complete ROS2 .mcap file written by tools/bags' BagWriter (atomic: it
appears under its name only when closed) and is closed after `segment_s` of data or
`segment_bytes`, whichever comes first, so kill -9 or a power cut loses at most the open
segment (<= segment_s, 1 s by default). When the segments pass `total_bytes` the oldest
are deleted. MAVLink traffic both ways goes to a tlog beside each segment (the format
MAVProxy and pymavlink read: 8-byte big-endian microseconds, then the raw packet),
flushed and fsynced when its segment closes. `berth replay DIR/recording/*.mcap` reads
the segments back (world.yaml, camera.yaml and boat.yaml are copied beside them).

Writing happens in a separate process fed by a bounded queue, so serialising (rosbags is
pure Python) and rotating files never delay a command and get their own CPU share; a
full queue drops (and counts) records rather than growing. If the runner dies (kill -9)
the writer notices its parent is gone, closes the open segment and exits: only a power
cut loses the open segment.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import shutil
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tags.frames import pose3_from_matrix
from tags.types import ImuSample, StateEstimate, TagDetections

__all__ = ["Recorder", "RecorderLimits", "TeeWriter"]


@dataclass(frozen=True)
class RecorderLimits:
    """Bounds of the recording.

    Attributes:
        segment_s: longest time a segment stays open, s (the most a crash loses).
        segment_bytes: largest segment, bytes (checked on the tlog + a running estimate).
        total_bytes: largest recording; the oldest segments are deleted past it.
        frame_every: keep every Nth camera image as JPEG (images are the bulk).
        jpeg_quality: JPEG quality, 0-100.
    """

    segment_s: float = 1.0
    segment_bytes: int = 50_000_000
    total_bytes: int = 2_000_000_000
    frame_every: int = 5
    jpeg_quality: int = 80


class Recorder:
    """Record the live run into DIR (see the module docstring)."""

    def __init__(self, out_dir: Path, limits: RecorderLimits, inputs: dict[str, Path]) -> None:
        self.dir = out_dir
        self.dir.mkdir(parents=True, exist_ok=True)
        for name, path in inputs.items():
            shutil.copyfile(path, self.dir / name)
        self.limits = limits
        context = multiprocessing.get_context("spawn")
        self.queue: Any = context.Queue(maxsize=20000)
        self.results: Any = context.Queue()
        self.dropped = 0
        self.segments: list[Path] = []
        self.deleted = 0
        self.error: str | None = None
        self.frame_count = 0
        self.process = context.Process(target=_writer_main, name="berth-recorder",
                                       args=(self.queue, self.results, self.dir, limits),
                                       daemon=False)
        self.process.start()
        # Wait for the writer's imports (rosbags) so the runner does not queue a backlog
        # it could lose in a crash.
        try:
            ready = self.results.get(timeout=120.0)
        except queue.Empty:
            ready = "recorder did not start"
        if ready != "ready":
            self.error = str(ready)

    # -- producer side (the runner's thread) ---------------------------------------------
    def _put(self, item: tuple[Any, ...]) -> None:
        try:
            self.queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def imu(self, sample: ImuSample) -> None:
        """Record an IMU sample as fed to the estimator."""
        self._put(("imu", sample))

    def detections(self, detections: TagDetections) -> None:
        """Record one frame's corner detections (berth's convention; the writer converts)."""
        self._put(("tags", detections))

    def image(self, stamp_ns: int, image: np.ndarray) -> None:
        """Record a camera image (every `frame_every`th one is kept as JPEG)."""
        self.frame_count += 1
        if self.frame_count % max(1, self.limits.frame_every) == 0:
            self._put(("image", stamp_ns, image))

    def estimate(self, estimate: StateEstimate) -> None:
        """Record an estimate (PoseWithCovarianceStamped and Odometry)."""
        # gtsam objects do not pickle everywhere: send the pose as a matrix.
        self._put(("estimate", estimate.stamp_ns, np.asarray(estimate.T_map_base.matrix()),
                   np.asarray(estimate.velocity_map_mps), np.asarray(
                       estimate.angular_velocity_base_radps), np.asarray(estimate.covariance),
                   estimate.lost))

    def mavlink(self, companion_ns: int, packet: bytes) -> None:
        """Record a MAVLink packet, either direction."""
        self._put(("mavlink", companion_ns, bytes(packet)))

    def close(self) -> None:
        """Flush and close the open segment; wait for the writer process."""
        self._put(("stop",))
        self.process.join(timeout=60.0)
        try:
            summary = self.results.get(timeout=1.0)
        except queue.Empty:
            summary = {"segments": [], "deleted": 0, "error": "recorder did not report"}
        self.segments = [Path(p) for p in summary["segments"]]
        self.deleted = int(summary["deleted"])
        self.error = summary["error"]


def _writer_main(items: Any, results: Any, out_dir: Path, limits: RecorderLimits) -> None:
    """The recorder process: write until told to stop or the runner is gone."""
    import signal

    # Ctrl-C reaches the whole process group: the runner stops us in order instead.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    import functools

    import tools.bags.staged

    # A BagWriter builds a fresh typestore (in its base class, tools.bags.staged), and
    # rosbags compiles its serializers per typestore: per 1 s segment that costs more
    # than the data. This process only writes segments, so it shares one.
    namespace = vars(tools.bags.staged)
    namespace["writer_typestore"] = functools.lru_cache(maxsize=None)(
        namespace["writer_typestore"])

    writer = _SegmentWriter(out_dir, limits)
    results.put("ready")
    writer.run(items)
    results.put({"segments": [str(p) for p in writer.segments], "deleted": writer.deleted,
                 "error": writer.error})


class _SegmentWriter:
    """Rolling segments (runs in the recorder process)."""

    def __init__(self, out_dir: Path, limits: RecorderLimits) -> None:
        self.dir, self.limits = out_dir, limits
        self.segments: list[Path] = []
        self.deleted = 0
        self.error: str | None = None
        self.parent = os.getppid()

    # -- the writer thread ---------------------------------------------------------------
    def _open(self, index: int) -> tuple[Any, Any, Path]:
        from tools.bags import BagWriter

        path = self.dir / f"live_{index:05d}.mcap"
        writer = BagWriter(path, overwrite=True)
        writer.open()
        tlog = open(self.dir / f"live_{index:05d}.tlog", "wb")  # noqa: SIM115 - rotated
        return writer, tlog, path

    def _close(self, writer: Any, tlog: Any, path: Path) -> None:
        writer.close()
        tlog.flush()
        os.fsync(tlog.fileno())
        tlog.close()
        self.segments.append(path)
        self._enforce_total()

    def _enforce_total(self) -> None:
        def size(p: Path) -> int:
            tl = p.with_suffix(".tlog")
            return (p.stat().st_size if p.exists() else 0) + (
                tl.stat().st_size if tl.exists() else 0)

        total = sum(size(p) for p in self.segments)
        while len(self.segments) > 1 and total > self.limits.total_bytes:
            oldest = self.segments.pop(0)
            total -= size(oldest)
            oldest.unlink(missing_ok=True)
            oldest.with_suffix(".tlog").unlink(missing_ok=True)
            self.deleted += 1

    def run(self, items: Any) -> None:
        index = 0
        writer = tlog = path = None
        opened = 0.0
        approx_bytes = 0
        try:
            while True:
                try:
                    item = items.get(timeout=0.1)
                except queue.Empty:
                    item = None
                    if os.getppid() != self.parent:
                        # The runner died (kill -9): what reached the pipe is written
                        # (get() drained it above); close the segment and keep it.
                        item = ("stop",)
                stop = item is not None and item[0] == "stop"
                now = time.monotonic()
                if writer is not None and (stop or now - opened >= self.limits.segment_s
                                           or approx_bytes >= self.limits.segment_bytes):
                    self._close(writer, tlog, path)  # type: ignore[arg-type]
                    writer = None
                if stop:
                    return
                if item is None:
                    continue
                if writer is None:
                    writer, tlog, path = self._open(index)
                    index += 1
                    opened, approx_bytes = now, 0
                kind = item[0]
                if kind == "imu":
                    writer.write_imu("/imu/data", item[1], "base_link")
                    approx_bytes += 400
                elif kind == "tags":
                    writer.write_apriltag_detections("/tag_detections", item[1])
                    approx_bytes += 200 + 150 * len(item[1].corners)
                elif kind == "image":
                    import cv2

                    ok, jpeg = cv2.imencode(".jpg", item[2],
                                            [cv2.IMWRITE_JPEG_QUALITY, self.limits.jpeg_quality])
                    if ok:
                        writer.write_image_compressed("/csi_cam_0/image_raw/compressed",
                                                      item[1], jpeg.tobytes(), "csi_cam_0_optical")
                        approx_bytes += len(jpeg)
                elif kind == "estimate":
                    estimate = StateEstimate(item[1], pose3_from_matrix(item[2]), item[3],
                                             item[4], item[5], item[6])
                    writer.write_pose_with_covariance("/berth/pose", estimate)
                    writer.write_odometry("/berth/odom", estimate)
                    approx_bytes += 1200
                elif kind == "mavlink" and tlog is not None:
                    tlog.write(struct.pack(">Q", item[1] // 1000) + item[2])
                    approx_bytes += 8 + len(item[2])
        except Exception as exc:  # a full disk must not take the boat's control loop down
            self.error = f"{type(exc).__name__}: {exc}"
            if writer is not None:
                writer.abort()


class TeeWriter:
    """The link's writer: send, and record every outgoing packet."""

    def __init__(self, inner: Any, recorder: Recorder | None) -> None:
        self.inner, self.recorder = inner, recorder

    def write(self, buf: bytes) -> None:
        self.inner.write(buf)
        if self.recorder is not None:
            self.recorder.mavlink(time.monotonic_ns(), buf)
