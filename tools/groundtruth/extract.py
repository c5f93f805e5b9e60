"""Turn an overhead video into truth: per frame the references, then the boat.

`extract_groundtruth(...)` reads the video frame by frame (memory: one frame plus a
few floats per frame), writes quality.csv as it goes (one frame late under a rolling
shutter, whose markers are brought to one time with the neighbouring frames), and
truth.tum (base_link in map) and preview.mp4 atomically at the end. Frames whose
references or markers cannot be measured are dropped with their reason, never filled in.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from slam.trajectory import Trajectory, write_tum
from tags.types import CameraInfo, FloatArray, Image
from tools.errors import ToolError
from tools.groundtruth.config import (
    COLOUR_BGR,
    BoatMarkers,
    DropReason,
    GroundtruthSettings,
    References,
)
from tools.groundtruth.markers import Blob, BoatFix, measure_boat, refine_centroid
from tools.groundtruth.plane import PlaneMap, project
from tools.groundtruth.references import Lens, ReferenceFit, coarse_fit, fine_fit
from tools.groundtruth.shutter import FrameRecord, ShutterAligner

__all__ = ["FramePoses", "GroundtruthResult", "extract_groundtruth", "measure_frame",
           "write_truth"]

_CSV_HEADER = ("frame,video_time_s,measured,dropped,reference_rms_px,reference_samples,"
               "marker_confidence,x_m,y_m,heading_rad")


@dataclass
class FramePoses:
    """The measured frames: index, video time (s), x, y (m), heading (rad); NaN if dropped."""

    video_time_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    heading_rad: FloatArray

    @property
    def measured(self) -> np.ndarray:
        """Return the mask of measured frames."""
        out: np.ndarray = np.isfinite(self.x_m)
        return out


@dataclass
class GroundtruthResult:
    """What one extraction produced.

    Attributes:
        frames: frames read.
        measured: frames with a pose.
        dropped: dropped frames by reason.
        fps: the video's frame rate, Hz.
        size_px: (width, height).
        poses: per-frame poses (video time, no sync offset).
        files: written files by name.
        wall_s: extraction time, s.
    """

    frames: int
    measured: int
    dropped: dict[str, int]
    fps: float
    size_px: tuple[int, int]
    poses: FramePoses
    files: dict[str, Path] = field(default_factory=dict)
    wall_s: float = math.nan


class _Undistorter:
    """Pixel <-> ideal (undistorted, same K) pixel for a calibrated lens."""

    def __init__(self, info: CameraInfo, size_px: tuple[int, int]) -> None:
        self.K = scaled_intrinsics(info, size_px)
        self.D = np.asarray(info.D, dtype=float)
        self.fisheye = info.distortion_model == "equidistant"

    def to_ideal(self, points_px: FloatArray) -> FloatArray:
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
        if self.fisheye:
            out = cv2.fisheye.undistortPoints(pts, self.K, self.D, P=self.K)
        else:
            out = cv2.undistortPoints(pts, self.K, self.D, P=self.K)
        result: FloatArray = out.reshape(-1, 2)
        return result

    def to_image(self, points_px: FloatArray) -> FloatArray:
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
        normalised = np.column_stack([(pts - self.K[:2, 2]) / np.diag(self.K)[:2],
                                      np.ones(len(pts))]).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.fisheye:
            out, _ = cv2.fisheye.projectPoints(normalised, zero, zero, self.K, self.D)
        else:
            out, _ = cv2.projectPoints(normalised, zero, zero, self.K, self.D)
        result: FloatArray = out.reshape(-1, 2)
        return result


def scaled_intrinsics(info: CameraInfo, size_px: tuple[int, int]) -> FloatArray:
    """Return the camera's K rescaled from its calibrated size to the video's, px."""
    sx, sy = size_px[0] / info.width, size_px[1] / info.height
    out: FloatArray = np.diag([sx, sy, 1.0]) @ np.asarray(info.K, dtype=float)
    return out


def measure_frame(frame_bgr: Image, refs: References, markers: BoatMarkers,
                  settings: GroundtruthSettings, predicted: FloatArray | None,
                  lens: Lens | None = None, K: FloatArray | None = None
                  ) -> tuple[ReferenceFit | DropReason, BoatFix | DropReason | None]:
    """Measure one frame: the reference fit, then (if it succeeded) the boat.

    Args:
        frame_bgr: the frame.
        refs: the fixed references.
        markers: the boat's markers.
        settings: thresholds.
        predicted: the previous frame's map -> pixel homography (None: search afresh).
        lens: the camera's distortion (None: none).
        K: the camera's intrinsics at the frame's size (None: unknown; markers above the
            water then map as if on it).

    Returns:
        (the reference fit or why not, the boat or why not; None if the references failed).
    """
    h, w = frame_bgr.shape[:2]
    scale = min(1.0, settings.coarse_width_px / w)
    small = (frame_bgr if scale >= 1.0 else
             cv2.resize(frame_bgr, (round(w * scale), round(h * scale)),
                        interpolation=cv2.INTER_LINEAR))
    hsv_small = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    tries: list[FloatArray | None] = [predicted, None] if predicted is not None else [None]
    fit: ReferenceFit | DropReason = DropReason.NO_POOL
    for guess in tries:
        H = guess
        if H is None:
            coarse = coarse_fit(small, scale, refs, settings)
            if isinstance(coarse, DropReason):
                fit = coarse
                continue
            H = coarse
        circle_px = _measure_circle(frame_bgr, H, refs, settings)
        if circle_px is not None and lens is not None:
            circle_px = lens.to_ideal(circle_px)[0]
        fit = fine_fit(frame_bgr, H, refs, settings, circle_px, lens, tracked=guess is not None)
        if isinstance(fit, ReferenceFit):
            break
    if isinstance(fit, DropReason):
        return fit, None
    plane = PlaneMap.from_fit(fit.H_px_map, K, np.vstack([refs.corners_m, refs.circle_m[None]]))
    raised = markers.stern.height_m != 0.0 or markers.bow.height_m != 0.0
    if K is not None and raised and plane.R_cam_map is None:
        return DropReason.REFERENCE_ERROR, None  # no pose: the deck's parallax cannot be undone
    boat = measure_boat(frame_bgr, hsv_small, scale, plane, markers, settings,
                        None if lens is None else lens.to_ideal, refs.occluders)
    return fit, boat


def _measure_circle(frame_bgr: Image, H: FloatArray, refs: References,
                    settings: GroundtruthSettings) -> FloatArray | None:
    """Return the yellow circle's sub-pixel centre near its predicted place, or None."""
    centre = project(H, refs.circle_m)[0]
    px_per_m = PlaneMap(H).px_per_m(refs.circle_m)
    reach = int(max(6.0, settings.circle_search_m * px_per_m))
    u, v = round(float(centre[0])), round(float(centre[1]))
    h, w = frame_bgr.shape[:2]
    box = (max(0, u - reach), max(0, v - reach), min(w, u + reach + 1), min(h, v + reach + 1))
    if box[2] - box[0] < 4 or box[3] - box[1] < 4:
        return None
    lo, hi = settings.yellow_hsv_lo, settings.yellow_hsv_hi
    window = cv2.inRange(cv2.cvtColor(frame_bgr[box[1]:box[3], box[0]:box[2]],
                                      cv2.COLOR_BGR2HSV), lo, hi)
    points = cv2.findNonZero(window)
    if points is None:
        return None
    x, y, bw, bh = cv2.boundingRect(points)
    blob = Blob(centre, float(len(points)), (box[0] + x, box[1] + y, box[0] + x + bw,
                                             box[1] + y + bh))
    result = refine_centroid(frame_bgr, blob, lo, hi, settings.marker_window_px,
                             COLOUR_BGR["yellow"])
    return None if result is None else result.centre_px


def _annotate(frame: Image, fit: ReferenceFit | DropReason, boat: BoatFix | DropReason | None,
              refs: References, index: int, max_width_px: int) -> Image:
    """Draw the fitted references and the boat on a copy of the frame, then shrink it."""
    out: Image = frame.copy()
    if isinstance(fit, ReferenceFit):
        for start, end in refs.edges_m:
            p0, p1 = project(fit.H_px_map, np.vstack([start, end]))
            cv2.line(out, (round(p0[0]), round(p0[1])), (round(p1[0]), round(p1[1])),
                     (0, 255, 0), 1, cv2.LINE_AA)
    if isinstance(boat, BoatFix):
        s, b = boat.stern_px, boat.bow_px
        cv2.arrowedLine(out, (round(s[0]), round(s[1])), (round(b[0]), round(b[1])),
                        (0, 0, 255), 2, cv2.LINE_AA, tipLength=0.25)
        text = (f"{index}: x {boat.x_m:+.3f} y {boat.y_m:+.3f} "
                f"hdg {math.degrees(boat.heading_rad):+.1f}")
    else:
        reason = fit.value if isinstance(fit, DropReason) else (
            boat.value if isinstance(boat, DropReason) else "")
        text = f"{index}: dropped ({reason})"
    cv2.putText(out, text, (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2,
                cv2.LINE_AA)
    h, w = out.shape[:2]
    if w > max_width_px:
        shrunk: Image = cv2.resize(out, (max_width_px, round(h * max_width_px / w)),
                                   interpolation=cv2.INTER_AREA)
        return shrunk
    return out


def _frames(capture: Any, ahead: int = 4) -> Iterator[Image]:
    """Yield decoded frames, decoding up to `ahead` frames in a thread meanwhile.

    OpenCV releases the GIL while decoding, so decoding overlaps the measuring on a
    second core; the bounded queue keeps memory to a few frames.
    """
    frames: queue.Queue[Image | None] = queue.Queue(maxsize=ahead)
    stop = threading.Event()

    def decode() -> None:
        try:
            while not stop.is_set():
                ok, frame = capture.read()
                frames.put(frame if ok else None)
                if not ok:
                    return
        except BaseException:  # the consumer sees the end; the error is OpenCV's
            frames.put(None)
            raise

    worker = threading.Thread(target=decode, name="groundtruth-decode", daemon=True)
    worker.start()
    try:
        while True:
            frame = frames.get()
            if frame is None:
                return
            yield frame
    finally:
        stop.set()
        while worker.is_alive():  # unblock a put() on a full queue
            with contextlib.suppress(queue.Empty):
                frames.get_nowait()
            worker.join(timeout=0.05)


def extract_groundtruth(video: Path, out_dir: Path, refs: References, markers: BoatMarkers,
                        settings: GroundtruthSettings | None = None, *,
                        camera: CameraInfo | None = None, fps: float | None = None,
                        readout_s: float = 0.0, preview: bool = True,
                        progress: bool = False) -> GroundtruthResult:
    """Measure every frame of an overhead video; write quality.csv and preview.mp4.

    truth.tum is written by `write_truth` once the time offset is known.

    Args:
        video: the overhead video.
        out_dir: the output folder (created).
        refs: the fixed references.
        markers: the boat's markers.
        settings: thresholds (default: `GroundtruthSettings()`).
        camera: the drone camera's intrinsics (None: an undistorted frame, and markers
            above the water mapped as if on it).
        fps: frame rate override, Hz (None: the container's).
        readout_s: the rolling shutter's readout time, s (0: a global shutter); each
            pose is then at its frame's middle row's time.
        preview: write the annotated preview video.
        progress: show a tqdm bar on stderr.

    Returns:
        Counts and the per-frame poses.

    Raises:
        ToolError: the video cannot be opened or has no frames.
    """
    import time

    from tqdm import tqdm

    settings = settings or GroundtruthSettings()
    if not video.is_file():
        raise ToolError(f"{video}: no such video")
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise ToolError(f"{video}: OpenCV cannot open it as a video")
    rate = fps or float(capture.get(cv2.CAP_PROP_FPS))
    if not (math.isfinite(rate) and rate > 0):
        raise ToolError(f"{video}: no frame rate in the container; pass --fps")
    total = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "quality.csv"
    csv_partial = out_dir / ".quality.csv.partial"
    preview_path = out_dir / "preview.mp4"
    preview_partial = out_dir / ".preview.partial.mp4"
    writer: Any = None
    rows: dict[str, list[float]] = {"t": [], "x": [], "y": [], "h": []}
    dropped: Counter[str] = Counter()
    lens: _Undistorter | None = None
    size = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    if camera is not None and np.any(np.asarray(camera.D) != 0):
        lens = _Undistorter(camera, size)
    K = None if camera is None else scaled_intrinsics(camera, size)
    aligner = ShutterAligner(readout_s, size[1], markers)
    predicted: FloatArray | None = None
    clock = time.perf_counter()
    index = 0
    try:
        with open(csv_partial, "w", encoding="utf-8") as csv, tqdm(
                total=total, desc="groundtruth", unit="frame", disable=not progress,
                leave=False) as bar:
            csv.write(_CSV_HEADER + "\n")
            for frame in _frames(capture):
                fit, boat = measure_frame(frame, refs, markers, settings, predicted, lens, K)
                predicted = fit.H_px_map if isinstance(fit, ReferenceFit) else None
                t = index / rate
                for record in aligner.push(FrameRecord(index, t, t, fit, boat)):
                    _write_record(csv, record, rows, dropped)
                if preview:
                    shown = _annotate(frame, fit, boat, refs, index, settings.preview_width_px)
                    if writer is None:
                        writer = cv2.VideoWriter(str(preview_partial),
                                                 cv2.VideoWriter.fourcc(*"mp4v"), rate,
                                                 (shown.shape[1], shown.shape[0]))
                        if not writer.isOpened():
                            raise ToolError(f"{preview_path}: OpenCV cannot write mp4v video")
                    writer.write(shown)
                index += 1
                bar.update(1)
            for record in aligner.flush():
                _write_record(csv, record, rows, dropped)
    finally:
        capture.release()
        if writer is not None:
            writer.release()
    if index == 0:
        csv_partial.unlink(missing_ok=True)
        preview_partial.unlink(missing_ok=True)
        raise ToolError(f"{video}: no frames could be decoded")
    csv_partial.replace(csv_path)
    files = {"quality": csv_path}
    if preview and writer is not None:
        preview_partial.replace(preview_path)
        files["preview"] = preview_path
    poses = FramePoses(*(np.asarray(rows[k], dtype=float) for k in "txyh"))
    measured = int(np.count_nonzero(poses.measured))
    return GroundtruthResult(frames=index, measured=measured, dropped=dict(dropped), fps=rate,
                             size_px=size, poses=poses, files=files,
                             wall_s=time.perf_counter() - clock)


def _write_record(csv: Any, record: FrameRecord, rows: dict[str, list[float]],
                  dropped: Counter[str]) -> None:
    """Write one frame's quality row and keep its pose (NaN if dropped)."""
    fit, boat, t, index = record.fit, record.boat, record.time_s, record.index
    reason = (fit if isinstance(fit, DropReason) else
              boat if isinstance(boat, DropReason) else None)
    rms = f"{fit.rms_px:.4f}" if isinstance(fit, ReferenceFit) else ""
    samples = str(fit.samples) if isinstance(fit, ReferenceFit) else ""
    if isinstance(boat, BoatFix) and reason is None:
        pose = (boat.x_m, boat.y_m, boat.heading_rad)
        csv.write(f"{index},{t:.6f},1,,{rms},{samples},{boat.confidence:.3f},"
                  f"{pose[0]:.6f},{pose[1]:.6f},{pose[2]:.6f}\n")
    else:
        pose = (math.nan, math.nan, math.nan)
        dropped[reason.value if reason is not None else "unknown"] += 1
        csv.write(f"{index},{t:.6f},0,{reason.value if reason else ''},{rms},{samples},,,,\n")
    for key, value in zip("txyh", (t, *pose)):
        rows[key].append(value)


def write_truth(path: Path, poses: FramePoses, offset_s: float, header: str) -> Trajectory:
    """Write the measured frames as TUM (base_link in map, z = 0 on the water plane).

    Args:
        path: the .tum to write (atomically).
        poses: the per-frame poses.
        offset_s: added to the video time to give the stamp, s.
        header: a comment line for the file.

    Returns:
        The trajectory written.

    Raises:
        ToolError: if no frame was measured.
    """
    keep = poses.measured
    if not np.any(keep):
        raise ToolError("no frame was measured: nothing to write as truth")
    stamps_ns = np.round((poses.video_time_s[keep] + offset_s) * 1e9).astype(np.int64)
    xyz = np.column_stack([poses.x_m[keep], poses.y_m[keep], np.zeros(int(keep.sum()))])
    heading = poses.heading_rad[keep]
    quat = Rotation.from_rotvec(np.column_stack([np.zeros((len(heading), 2)), heading])).as_quat()
    trajectory = Trajectory(stamps_ns, xyz, quat)
    write_tum(path, trajectory, header=header)
    return trajectory
