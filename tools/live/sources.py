"""Image sources of the live runner, chosen by URI from a registry.

    sim:HOST:PORT       the vehicle simulator's camera channel (tag corners, UDP)
    video:PATH          a video file, paced at its own frame rate
    v4l2:/dev/videoN    a V4L2 camera (cv2.CAP_V4L2)
    gst:PIPELINE        a GStreamer pipeline ending in appsink (cv2.CAP_GSTREAMER); on the
                        Jetson's CSI camera:
                        nvarguscamerasrc sensor-id=0 ! video/x-raw(memory:NVMM),width=1280,
                        height=720,framerate=30/1 ! nvvidconv ! video/x-raw,format=GRAY8 !
                        appsink drop=true max-buffers=1
    bag:PATH            a recorded bag's images or detections, at the bag's own pace

Every source stamps frames on the companion's monotonic clock (time.monotonic_ns), the
clock the IMU is mapped onto; cv2 sources read in a thread so a blocking read never holds
up the MAVLink loop, and keep only the newest frames (a live runner wants the present).
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol

from tags.types import ImageFrame, TagDetections
from tools.errors import SourceError

__all__ = ["SOURCES", "FrameSource", "check_source_uri", "open_source"]

Frame = ImageFrame | TagDetections


class FrameSource(Protocol):
    """What the runner needs of an image source."""

    def poll(self) -> list[Frame]:
        """Return the frames that arrived since the last call (never blocks)."""
        ...

    def close(self) -> None:
        """Release the device."""
        ...


class SimCameraSource:
    """The vehicle simulator's camera channel: subscribe, then read JSON datagrams."""

    def __init__(self, address: str) -> None:
        host, _, port = address.rpartition(":")
        if not host or not port.isdigit():
            raise SourceError(f"sim:{address}: expected sim:HOST:PORT")
        self.address = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setblocking(False)
        self.last_subscribe = 0.0
        self.malformed = 0

    def poll(self) -> list[Frame]:
        from tools.vehicle.camera import decode_frame

        now = time.monotonic()
        if now - self.last_subscribe > 0.5:
            # Re-subscribe twice a second: the simulator may start after us.
            self.last_subscribe = now
            with contextlib.suppress(OSError):
                self.sock.sendto(b"subscribe", self.address)
        frames: list[Frame] = []
        while True:
            try:
                payload = self.sock.recv(65536)
            except (BlockingIOError, ConnectionRefusedError):
                break
            except OSError:
                break
            try:
                frames.append(decode_frame(payload))
            except (ValueError, KeyError, TypeError):
                self.malformed += 1
        return frames

    def close(self) -> None:
        self.sock.close()


class CaptureSource:
    """A cv2.VideoCapture read in a thread (V4L2, GStreamer or a video file)."""

    def __init__(self, target: str, api: str, paced: bool) -> None:
        import cv2

        apis = {"v4l2": cv2.CAP_V4L2, "gst": cv2.CAP_GSTREAMER, "video": cv2.CAP_ANY}
        self.capture = cv2.VideoCapture(target, apis[api])
        if not self.capture.isOpened():
            hint = (" (this OpenCV has no GStreamer: use JetPack's OpenCV on the Jetson)"
                    if api == "gst" else "")
            raise SourceError(f"{api}:{target}: cannot open{hint}")
        fps = float(self.capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.period_s = 1.0 / fps if paced and fps > 0 else 0.0
        self.frames: deque[Frame] = deque(maxlen=2)
        self.lock = threading.Lock()
        self.running = True
        self.thread = threading.Thread(target=self._read, name="berth-camera", daemon=True)
        self.thread.start()

    def _read(self) -> None:
        import cv2

        next_t = time.monotonic()
        while self.running:
            ok, image = self.capture.read()
            if not ok:
                break
            stamp_ns = time.monotonic_ns()
            if image.ndim == 3:
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            with self.lock:
                self.frames.append(ImageFrame(stamp_ns, image))
            if self.period_s:
                next_t += self.period_s
                time.sleep(max(0.0, next_t - time.monotonic()))

    def poll(self) -> list[Frame]:
        with self.lock:
            out = list(self.frames)
            self.frames.clear()
        return out

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=1.0)
        self.capture.release()


class BagFrameSource:
    """A bag's images or detections, re-stamped onto the companion clock at the bag's pace."""

    def __init__(self, path: str) -> None:
        from tools.bags import BagSource, TopicKind

        bag = Path(path)
        if not bag.exists():
            raise SourceError(f"bag:{path}: no such file")
        source = BagSource((bag,), kinds={TopicKind.IMAGE, TopicKind.TAGS})
        self.use_images = source.topic(TopicKind.IMAGE) is not None
        only = (TopicKind.IMAGE,) if self.use_images else (TopicKind.TAGS,)
        self.records: Iterator[Any] = iter(source.records(only=only))
        self.pending: Any = next(self.records, None)
        self.bag_t0: int | None = None
        self.wall_t0 = time.monotonic_ns()

    def poll(self) -> list[Frame]:
        from dataclasses import replace

        from tools.bags import decode_image

        out: list[Frame] = []
        now = time.monotonic_ns()
        while self.pending is not None:
            stamp = int(self.pending.stamp_ns)
            if self.bag_t0 is None:
                self.bag_t0 = stamp
            live_stamp = self.wall_t0 + (stamp - self.bag_t0)
            if live_stamp > now:
                break
            record = self.pending.record
            if isinstance(record, ImageFrame) and record.image is None:
                record = replace(record, image=decode_image(record, grayscale=True))
            out.append(replace(record, stamp_ns=live_stamp))
            self.pending = next(self.records, None)
        return out

    def close(self) -> None:
        self.pending = None


def _video(rest: str) -> FrameSource:
    if not Path(rest).exists():
        raise SourceError(f"video:{rest}: no such file")
    return CaptureSource(rest, "video", paced=True)


SOURCES: dict[str, Callable[[str], FrameSource]] = {
    "sim": SimCameraSource,
    "video": _video,
    "v4l2": lambda rest: CaptureSource(rest, "v4l2", paced=False),
    "gst": lambda rest: CaptureSource(rest, "gst", paced=False),
    "bag": BagFrameSource,
}
"""Source factories by URI scheme."""


def check_source_uri(uri: str) -> tuple[str, str]:
    """Return (scheme, rest) of a source URI.

    Raises:
        SourceError: unknown scheme or nothing after it.
    """
    scheme, sep, rest = uri.partition(":")
    if not sep or scheme not in SOURCES or not rest:
        raise SourceError(f"unknown source {uri!r}; use one of "
                          f"{', '.join(s + ':...' for s in SOURCES)}")
    return scheme, rest


def open_source(uri: str) -> FrameSource:
    """Open the image source a URI names.

    Raises:
        SourceError: unknown scheme, or a device or file that cannot be opened.
    """
    scheme, rest = check_source_uri(uri)
    return SOURCES[scheme](rest)
