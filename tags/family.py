"""Tag families: the official AprilTag bitmaps and the corner convention of OpenCV's decoder.

The official AprilRobotics images are berth's reference for what a tag looks like and
which corner is which (DESIGN.md, "Frames and conventions"). OpenCV's aruco
`DICT_APRILTAG_36h11` (<= 5.1) holds the same ids with every pattern rotated 180 degrees
in-plane, so the corners it reports start two positions round. Rather than trust that
statement, `opencv_quarter_turns` measures the rotation once per family by comparing
OpenCV's own marker images with the official code table, and `to_official_corners` is
the one place where detector corners are put into the official order.
"""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import numpy.typing as npt

from tags._tag36h11_codes import TAG36H11_BIT_X, TAG36H11_BIT_Y, TAG36H11_CODES
from tags.errors import DetectionError
from tags.types import FloatArray

__all__ = [
    "APRILTAG3_CENTRE_OFFSET_PX",
    "APRILTAG_FAMILIES",
    "apriltag3_to_official",
    "aruco_dictionary",
    "family_size_cells",
    "from_official_corners",
    "official_families",
    "official_tag_bits",
    "official_tag_image",
    "official_to_apriltag3",
    "opencv_quarter_turns",
    "to_official_corners",
]

BoolGrid = npt.NDArray[np.bool_]

# berth family name -> OpenCV predefined dictionary name. Any `DICT_*` name is accepted
# as is (plain ArUco dictionaries have no external "official" image set).
APRILTAG_FAMILIES: dict[str, str] = {
    "tag16h5": "DICT_APRILTAG_16h5",
    "tag25h9": "DICT_APRILTAG_25h9",
    "tag36h10": "DICT_APRILTAG_36h10",
    "tag36h11": "DICT_APRILTAG_36h11",
}

# Families whose official code table is embedded: (codes, bit_x, bit_y, data cells).
_TABLES: dict[str, tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...], int]] = {
    "tag36h11": (TAG36H11_CODES, TAG36H11_BIT_X, TAG36H11_BIT_Y, 6),
}


def official_families() -> tuple[str, ...]:
    """Return the families whose official code table berth carries."""
    return tuple(sorted(_TABLES))


def _opencv_name(family: str) -> str:
    if family in APRILTAG_FAMILIES:
        return APRILTAG_FAMILIES[family]
    if family.startswith("DICT_") and hasattr(cv2.aruco, family):
        return family
    known = ", ".join([*APRILTAG_FAMILIES, "DICT_*"])
    raise DetectionError(f"unknown tag family {family!r} (known: {known})")


@cache
def aruco_dictionary(family: str) -> cv2.aruco.Dictionary:
    """Return OpenCV's predefined aruco dictionary for a berth family name.

    Args:
        family: `tag36h11`, `tag25h9`, `tag16h5`, `tag36h10` or an OpenCV `DICT_*` name.

    Raises:
        DetectionError: if the family is unknown to berth or to this OpenCV.
    """
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, _opencv_name(family)))


def family_size_cells(family: str) -> int:
    """Return the side of the black square in cells (8 for tag36h11: border + 6x6 data)."""
    return int(aruco_dictionary(family).markerSize) + 2


def _table(family: str) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...], int]:
    try:
        return _TABLES[family]
    except KeyError:
        raise DetectionError(
            f"no official code table for family {family!r} (have: {', '.join(_TABLES)})"
        ) from None


def official_tag_bits(tag_id: int, family: str = "tag36h11") -> BoolGrid:
    """Return the official cell grid of a tag: black border plus data, True = white.

    The grid is seen facing the printed tag, top row first, as the official AprilRobotics
    images show it (8x8 for tag36h11; the outer ring is the black border).

    Args:
        tag_id: id in the family.
        family: a family with an embedded official table (see `official_families`).

    Raises:
        DetectionError: if the family has no table or the id is out of range.
    """
    codes, bit_x, bit_y, data_cells = _table(family)
    if not 0 <= tag_id < len(codes):
        raise DetectionError(f"{family} has ids 0..{len(codes) - 1}, not {tag_id}")
    nbits = len(bit_x)
    grid = np.zeros((data_cells + 2, data_cells + 2), dtype=bool)
    code = codes[tag_id]
    # AprilTag 3 (apriltag_to_image): bit i, MSB first, is white at (bit_y[i], bit_x[i]).
    for i in range(nbits):
        if (code >> (nbits - 1 - i)) & 1:
            grid[bit_y[i], bit_x[i]] = True
    return grid


def official_tag_image(
    tag_id: int, family: str = "tag36h11", quiet_zone_cells: int = 1
) -> npt.NDArray[np.uint8]:
    """Return the official tag image, one pixel per cell (0 black, 255 white).

    For tag36h11 with the default quiet zone this is the 10x10 image AprilRobotics
    publishes: a white ring, the black border, then the 6x6 data cells.

    Args:
        tag_id: id in the family.
        family: a family with an embedded official table.
        quiet_zone_cells: width of the white margin around the black square, cells.

    Raises:
        DetectionError: as `official_tag_bits`, or for a negative quiet zone.
    """
    if quiet_zone_cells < 0:
        raise DetectionError(f"quiet_zone_cells must be >= 0, got {quiet_zone_cells}")
    bits = official_tag_bits(tag_id, family)
    image = np.where(bits, 255, 0).astype(np.uint8)
    return np.pad(image, quiet_zone_cells, constant_values=255)


def _opencv_marker_bits(family: str, tag_id: int) -> BoolGrid:
    dictionary = aruco_dictionary(family)
    side = int(dictionary.markerSize) + 2
    image = cv2.aruco.generateImageMarker(dictionary, tag_id, side, borderBits=1)
    return np.asarray(image) > 127


@cache
def opencv_quarter_turns(family: str) -> int:
    """Return k such that OpenCV's marker equals the official tag turned k x 90 deg CCW.

    Measured once per family (cached) over every id, with `cv2.aruco.generateImageMarker`
    against the official code table, so a future OpenCV that fixes its orientation is
    handled without a code change. Families without an official table return 0 (OpenCV's
    own pattern is then the reference).

    Raises:
        DetectionError: if OpenCV's patterns match the table under no single rotation.
    """
    if family not in _TABLES:
        return 0
    count = len(_TABLES[family][0])
    opencv_count = int(aruco_dictionary(family).bytesList.shape[0])
    if opencv_count != count:
        raise DetectionError(f"OpenCV's {family} has {opencv_count} ids, the table {count}")
    opencv = [_opencv_marker_bits(family, i) for i in range(count)]
    for k in range(4):
        if all(np.array_equal(np.rot90(official_tag_bits(i, family), k), opencv[i])
               for i in range(count)):
            return k
    raise DetectionError(
        f"OpenCV's {family} patterns match the official table under no rotation; "
        "refusing to guess the corner order"
    )


def to_official_corners(corners_px: FloatArray, family: str = "tag36h11") -> FloatArray:
    """Reorder corners reported by OpenCV aruco into the official order (TL, TR, BR, BL).

    OpenCV returns the corners of *its* pattern; if that pattern is the official one
    turned k quarter-turns counter-clockwise, official corner j is OpenCV's corner j - k.

    Args:
        corners_px: (4, 2) or (N, 4, 2) pixel corners in OpenCV aruco order.
        family: the family the detector decoded.

    Returns:
        The same corners, as float64, in the official AprilTag order.
    """
    corners = np.asarray(corners_px, dtype=float)
    k = opencv_quarter_turns(family)
    return np.roll(corners, k, axis=-2) if k else corners.copy()


def from_official_corners(corners_px: FloatArray, family: str = "tag36h11") -> FloatArray:
    """Invert `to_official_corners`: official order to the order OpenCV aruco uses."""
    corners = np.asarray(corners_px, dtype=float)
    k = opencv_quarter_turns(family)
    return np.roll(corners, -k, axis=-2) if k else corners.copy()


APRILTAG3_CENTRE_OFFSET_PX = 0.5
"""AprilRobotics (AprilTag 3, apriltag_ros) pixel coordinates minus OpenCV's: the
library puts the top-left pixel's centre at (0.5, 0.5) (DESIGN.md, "Pixels")."""

# AprilTag 3 lists corners counter-clockwise from the tag's bottom-left (BL, BR, TR, TL);
# official order is TL, TR, BR, BL.
_APRILTAG3_TO_OFFICIAL = (3, 2, 1, 0)
_OFFICIAL_TO_APRILTAG3 = tuple(int(i) for i in np.argsort(_APRILTAG3_TO_OFFICIAL))


def apriltag3_to_official(
    corners_px: FloatArray, centre_offset_px: float = APRILTAG3_CENTRE_OFFSET_PX
) -> FloatArray:
    """Put AprilTag 3 (pupil-apriltags, AprilRobotics) corners in berth's convention.

    Args:
        corners_px: (4, 2) or (N, 4, 2) corners as the library returns them.
        centre_offset_px: its pixel-centre offset from OpenCV's (0.5 for AprilRobotics).

    Returns:
        Official order (TL, TR, BR, BL), OpenCV pixel convention, float64.
    """
    corners = np.asarray(corners_px, dtype=float)
    return corners[..., list(_APRILTAG3_TO_OFFICIAL), :] - centre_offset_px


def official_to_apriltag3(
    corners_px: FloatArray, centre_offset_px: float = APRILTAG3_CENTRE_OFFSET_PX
) -> FloatArray:
    """Put berth corners in AprilTag 3's order and pixel convention: the inverse above.

    Args:
        corners_px: (4, 2) or (N, 4, 2) corners TL, TR, BR, BL, OpenCV pixels.
        centre_offset_px: the pixel-centre offset to add (0.5 for AprilRobotics).
    """
    corners = np.asarray(corners_px, dtype=float)
    return corners[..., list(_OFFICIAL_TO_APRILTAG3), :] + centre_offset_px
