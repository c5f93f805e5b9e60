"""Ground truth from a hovering drone's overhead video (`berth groundtruth`).

Per frame the map -> image mapping (a plane homography; the similarity while the view is
nadir) is re-fitted on the pool's fixed references (its water edges, the dock's faces,
the yellow circle on the dock), then the boat's colour markers, carried through the
camera's pose from their deck height and, under a rolling shutter, to one time, give
base_link in map; the video's clock is tied to a bag's by its yaw rate
against the IMU's gyro (`tools.groundtruth.sync`).
"""

from tools.groundtruth.config import (
    BoatMarkers,
    DropReason,
    GroundtruthSettings,
    MarkerSpec,
    Occluder,
    References,
    load_circle_centre,
    load_markers,
    load_occluders,
)
from tools.groundtruth.extract import (
    FramePoses,
    GroundtruthResult,
    extract_groundtruth,
    measure_frame,
    write_truth,
)
from tools.groundtruth.plane import MappingModel
from tools.groundtruth.references import reference_geometry

__all__ = ["BoatMarkers", "DropReason", "FramePoses", "GroundtruthResult",
           "GroundtruthSettings", "MappingModel", "MarkerSpec", "Occluder", "References",
           "extract_groundtruth", "load_circle_centre", "load_markers", "load_occluders",
           "measure_frame", "reference_geometry", "write_truth"]
