"""A rolling shutter's shear undone: both markers brought to one time per frame.

A rolling-shutter camera exposes row r at the frame's time + readout * r / rows, so the
stern and bow markers of a moving, turning boat are seen at different times: the heading
from the pair is sheared and the position belongs to no single time. Each marker is
stamped with its row's time and carried to the frame's middle row by its own velocity,
from the same marker in the neighbouring frames (each at its own row's time): a constant
velocity over one frame interval, so the boat's turn is carried too. A frame without a
measured neighbour cannot be carried and is dropped (`DropReason.SHUTTER_MOTION`).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass

import numpy as np

from tags.types import FloatArray
from tools.groundtruth.config import BoatMarkers, DropReason
from tools.groundtruth.markers import BoatFix, pose_from_markers
from tools.groundtruth.references import ReferenceFit

__all__ = ["FrameRecord", "ShutterAligner", "row_time_s"]


@dataclass(frozen=True)
class FrameRecord:
    """One measured frame on its way to the output.

    Attributes:
        index: frame number.
        time_s: the time the pose belongs to (video clock), s.
        frame_time_s: the frame's (first row's) time, s.
        fit: the reference fit, or why not.
        boat: the boat, or why not (None if the references failed).
    """

    index: int
    time_s: float
    frame_time_s: float
    fit: ReferenceFit | DropReason
    boat: BoatFix | DropReason | None


def row_time_s(frame_time_s: float, row_px: float, rows: int, readout_s: float) -> float:
    """Return when image row `row_px` was exposed: t_frame + readout * row / rows, s."""
    return frame_time_s + readout_s * row_px / rows


class ShutterAligner:
    """Bring each frame's markers to its middle row's time, one frame late.

    Memory: the three frames of the window.
    """

    def __init__(self, readout_s: float, rows: int, markers: BoatMarkers) -> None:
        """Set the readout time (s; 0: a global shutter) and the image's row count."""
        self.readout_s = readout_s
        self.rows = rows
        self.markers = markers
        self._window: deque[FrameRecord] = deque(maxlen=3)

    def push(self, record: FrameRecord) -> list[FrameRecord]:
        """Take a raw frame; return the frames now final (none, or one)."""
        if self.readout_s <= 0.0:
            return [record]
        self._window.append(record)
        if len(self._window) == 1:
            return []
        if len(self._window) == 2:
            return [self._align(None, self._window[0], self._window[1])]
        return [self._align(self._window[0], self._window[1], self._window[2])]

    def flush(self) -> list[FrameRecord]:
        """Return the last frame (its only neighbour the one before)."""
        if self.readout_s <= 0.0 or not self._window:
            return []
        previous = self._window[-2] if len(self._window) >= 2 else None
        last = self._window[-1]
        self._window.clear()
        return [self._align(previous, last, None)]

    def _marker_track(self, record: FrameRecord | None) -> tuple[FloatArray, FloatArray] | None:
        """Return the frame's markers' (2, 2) map positions and (2,) row times, if measured."""
        if record is None or not isinstance(record.boat, BoatFix):
            return None
        boat = record.boat
        times = np.array([row_time_s(record.frame_time_s, float(px[1]), self.rows,
                                     self.readout_s) for px in (boat.stern_px, boat.bow_px)])
        return np.vstack([boat.stern_m, boat.bow_m]), times

    def _align(self, previous: FrameRecord | None, current: FrameRecord,
               following: FrameRecord | None) -> FrameRecord:
        middle_s = row_time_s(current.frame_time_s, 0.5 * (self.rows - 1), self.rows,
                              self.readout_s)
        here = self._marker_track(current)
        if here is None:
            return dataclasses.replace(current, time_s=middle_s)
        before, after = self._marker_track(previous), self._marker_track(following)
        if before is None and after is None:
            return dataclasses.replace(current, time_s=middle_s, boat=DropReason.SHUTTER_MOTION)
        # Each marker's velocity: a central difference where both neighbours are measured.
        first = before if before is not None else here
        last = after if after is not None else here
        velocity = (last[0] - first[0]) / (last[1] - first[1])[:, None]
        # p(t_mid) = p(t_row) + v (t_mid - t_row), per marker.
        aligned = here[0] + velocity * (middle_s - here[1])[:, None]
        boat = current.boat
        assert isinstance(boat, BoatFix)  # here is not None
        fix = pose_from_markers(aligned[0], aligned[1], self.markers, boat.stern_px,
                                boat.bow_px, boat.confidence)
        return dataclasses.replace(current, time_s=middle_s, boat=fix)
