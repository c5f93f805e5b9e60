"""Read a tag's cells from a quad and decode them against the official code table.

berth's own bit reader, used twice: to re-check every tag OpenCV decodes (the hamming
distance and an AprilTag-style decision margin, which OpenCV does not report) and to
decode the quads OpenCV found but rejected (blurred tags whose bits OpenCV's sampler
misreads). Each cell is sampled on a 3x3 pattern in its central part and compared with a
threshold halfway between the black border and the white quiet zone around it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np
import numpy.typing as npt

from tags.errors import DetectionError
from tags.family import official_tag_bits
from tags.types import Corners, FloatArray, Image

__all__ = [
    "DecodedTag",
    "decode_quad",
    "decode_quads",
    "read_tag_bits",
    "read_tags_bits",
    "sample_cells",
    "sample_cells_batch",
]

# Sub-sample positions inside a cell (fractions): the central part, so blur across cell
# edges does not pull the mean toward grey.
_SUB = np.array([0.3, 0.5, 0.7])


@dataclass(frozen=True)
class DecodedTag:
    """A quad decoded as a tag.

    Attributes:
        tag_id: the id.
        corners_px: 4x2 corners, official order (TL, TR, BR, BL).
        hamming: data cells that disagree with the code.
        decision_margin: the smaller of the mean white and mean black cell distances from
            the threshold, grey levels.
    """

    tag_id: int
    corners_px: Corners
    hamming: int
    decision_margin: float


def sample_cells(image: Image, corners_px: Corners, cells: int) -> FloatArray:
    """Return the mean grey level of every cell of a tag, quiet-zone ring included.

    Args:
        image: grey image.
        corners_px: 4x2 outer corners of the black square; corner 0 is the top-left of
            the returned grid, then clockwise in the image.
        cells: black-square side in cells (8 for tag36h11).

    Returns:
        (cells + 2) x (cells + 2) grey levels; row/column 0 and -1 are the quiet zone.
    """
    return sample_cells_batch(image, np.asarray(corners_px, dtype=float)[None], cells)[0]


@cache
def _cell_samples(cells: int) -> FloatArray:
    """Homogeneous sub-sample points of every cell, tag square units, P x 3."""
    grid = np.arange(-1, cells + 1, dtype=float)
    cx = grid[None, :, None, None] + _SUB[None, None, None, :]
    cy = grid[:, None, None, None] + _SUB[None, None, :, None]
    cx, cy = np.broadcast_arrays(cx, cy)
    return np.column_stack([cx.ravel(), cy.ravel(), np.ones(cx.size)])


def sample_cells_batch(image: Image, corners_px: FloatArray, cells: int) -> FloatArray:
    """Return the mean grey level of every cell of N tags (see `sample_cells`).

    One homography per tag, then one `cv2.remap` for all tags' samples.

    Args:
        image: grey image.
        corners_px: Nx4x2 outer corners of the black squares.
        cells: black-square side in cells.

    Returns:
        N x (cells + 2) x (cells + 2) grey levels.
    """
    quads = np.asarray(corners_px, dtype=np.float32).reshape(-1, 4, 2)
    n = cells + 2
    if quads.shape[0] == 0:
        return np.zeros((0, n, n))
    H = _square_to_quads(quads.astype(float), cells)
    # x' = H x in homogeneous coordinates, for every tag's H at once.
    mapped = np.matmul(H, _cell_samples(cells).T).transpose(0, 2, 1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        px = (mapped[..., :2] / mapped[..., 2:3]).astype(np.float32)
    # Points at infinity (a degenerate quad) sample the border instead.
    px[~np.isfinite(px)] = -1.0
    samples = cv2.remap(image, px[..., 0].reshape(1, -1), px[..., 1].reshape(1, -1),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    values = np.asarray(samples, dtype=float).reshape(quads.shape[0], n, n, -1)
    return np.asarray(values.sum(axis=3) / values.shape[3])  # each cell's mean

def _square_to_quads(quads: FloatArray, side: float) -> FloatArray:
    """Homographies (N x 3 x 3) taking the square (0, 0), (side, 0), (side, side),
    (0, side) to each quad's corners 0..3, in closed form (Heckbert's square-to-quad
    mapping: no per-quad `cv2.getPerspectiveTransform` call)."""
    x0, x1, x2, x3 = (quads[:, i, 0] for i in range(4))
    y0, y1, y2, y3 = (quads[:, i, 1] for i in range(4))
    dx1, dx2, dx3 = x1 - x2, x3 - x2, x0 - x1 + x2 - x3
    dy1, dy2, dy3 = y1 - y2, y3 - y2, y0 - y1 + y2 - y3
    with np.errstate(divide="ignore", invalid="ignore"):
        den = dx1 * dy2 - dx2 * dy1
        g = (dx3 * dy2 - dx2 * dy3) / den
        h = (dx1 * dy3 - dx3 * dy1) / den
    H = np.empty((quads.shape[0], 3, 3))
    # Unit square: x = (a u + b v + c) / (g u + h v + 1), y likewise; then u = x' / side.
    H[:, 0, 0], H[:, 0, 1], H[:, 0, 2] = (x1 - x0 + g * x1) / side, (x3 - x0 + h * x3) / side, x0
    H[:, 1, 0], H[:, 1, 1], H[:, 1, 2] = (y1 - y0 + g * y1) / side, (y3 - y0 + h * y3) / side, y0
    H[:, 2, 0], H[:, 2, 1], H[:, 2, 2] = g / side, h / side, 1.0
    return H


def _median_rows(values: FloatArray) -> FloatArray:
    """Row medians of an N x M array, as `np.median(values, axis=1)` gives them (no NaN).

    A sort and the middle one or two entries: `np.median`'s checks and partition cost
    more than the sort of a few dozen cells.
    """
    ordered = np.sort(values, axis=1)
    half = ordered.shape[1] // 2
    if ordered.shape[1] % 2:
        return np.asarray(ordered[:, half])
    # The mean of the two middle entries, as np.median takes it: (a + b) / 2.
    return np.asarray((ordered[:, half - 1] + ordered[:, half]) / 2.0)


def _levels(values: FloatArray) -> tuple[float, float]:
    ring, border = _ring_masks(values.shape[0])
    return float(np.median(values[border])), float(np.median(values[ring]))


def _margin(values: FloatArray, white_expected: npt.NDArray[np.bool_], threshold: float
            ) -> float:
    white = values[white_expected]
    black = values[~white_expected]
    if white.size == 0 or black.size == 0:
        return 0.0
    return min(float(np.mean(white - threshold)), float(np.mean(threshold - black)))


def read_tag_bits(
    image: Image, corners_px: Corners, family: str, tag_id: int
) -> tuple[int, float]:
    """Re-read a tag's cells and compare them with its official pattern.

    Args:
        image: grey image the corners are in.
        corners_px: 4x2, official order (TL, TR, BR, BL), OpenCV pixel convention.
        family: a family with an official table.
        tag_id: the id the detector decoded.

    Returns:
        (hamming, decision margin in grey levels; see `DecodedTag`).
    """
    return read_tags_bits(image, np.asarray(corners_px, dtype=float)[None], family,
                          [tag_id])[0]


def read_tags_bits(
    image: Image, corners_px: FloatArray, family: str, tag_ids: list[int]
) -> list[tuple[int, float]]:
    """Re-read N tags' cells in one sampling pass (see `read_tag_bits`).

    Args:
        image: grey image the corners are in.
        corners_px: Nx4x2, official order.
        family: a family with an official table.
        tag_ids: the N ids the detector decoded.

    Returns:
        (hamming, decision margin) per tag.
    """
    if not tag_ids:
        return []
    expected = np.stack([_official_bits(tag_id, family) for tag_id in tag_ids])
    cells = expected.shape[1]
    values = sample_cells_batch(image, corners_px, cells)
    ring, border = _ring_masks(cells + 2)
    threshold = 0.5 * (_median_rows(values[:, border]) + _median_rows(values[:, ring]))
    inner = values[:, 1:-1, 1:-1] - threshold[:, None, None]
    data = (slice(None), slice(1, cells - 1), slice(1, cells - 1))
    hamming = np.count_nonzero((inner[data] > 0) != expected[data], axis=(1, 2))
    # Margin: the smaller of the mean white and mean black distance from the threshold.
    white_n = np.maximum(np.count_nonzero(expected, axis=(1, 2)), 1)
    black_n = np.maximum(np.count_nonzero(~expected, axis=(1, 2)), 1)
    white = np.sum(np.where(expected, inner, 0.0), axis=(1, 2)) / white_n
    black = np.sum(np.where(expected, 0.0, -inner), axis=(1, 2)) / black_n
    margin = np.minimum(white, black)
    return [(int(h), float(m)) for h, m in zip(hamming, margin)]


@cache
def _official_bits(tag_id: int, family: str) -> npt.NDArray[np.bool_]:
    """`official_tag_bits`, cached (read-only use: the grids are shared)."""
    return official_tag_bits(tag_id, family)


@cache
def _ring_masks(n: int) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """(quiet-zone ring, black border ring) masks of an n x n cell grid."""
    ring = np.ones((n, n), dtype=bool)
    ring[1:-1, 1:-1] = False
    border = np.zeros((n, n), dtype=bool)
    border[1:-1, 1:-1] = True
    border[2:-2, 2:-2] = False
    return ring, border


@cache
def _code_words(family: str) -> npt.NDArray[np.uint64]:
    """Data bits of every id under 0..3 CCW quarter-turns, row-major, as uint64 [4, N]."""
    words = []
    tag_id = 0
    while True:
        try:
            bits = official_tag_bits(tag_id, family)
        except DetectionError:
            break
        words.append([_pack(np.rot90(bits[1:-1, 1:-1], k)) for k in range(4)])
        tag_id += 1
    return np.array(words, dtype=np.uint64).T.copy()


def _pack(bits: npt.NDArray[np.bool_]) -> int:
    value = 0
    for bit in bits.ravel():
        value = (value << 1) | int(bit)
    return value


def decode_quad(
    image: Image, corners_px: Corners, family: str, max_hamming: int
) -> DecodedTag | None:
    """Decode a quad of unknown orientation against the family's official table.

    Args:
        image: grey image.
        corners_px: 4x2 outer corners of a candidate black square, any start, either
            winding.
        family: a family with an official table.
        max_hamming: most bit errors to accept.

    Returns:
        The decoded tag with corners in the official order, or None.
    """
    corners = np.asarray(corners_px, dtype=float).reshape(4, 2)
    x, y = corners[:, 0], corners[:, 1]
    # Shoelace area with y down: positive when the corners run clockwise on screen.
    if float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) < 0:
        corners = corners[[0, 3, 2, 1]]
    words = _code_words(family)
    cells = official_tag_bits(0, family).shape[0]
    values = sample_cells(image, corners, cells)
    black, white = _levels(values)
    if white - black < 10.0:
        return None
    threshold = 0.5 * (black + white)
    inner = values[1:-1, 1:-1]
    observed = _pack(inner[1:-1, 1:-1] > threshold)
    distances = np.bitwise_count(words ^ np.uint64(observed))
    k, tag_id = np.unravel_index(int(np.argmin(distances)), distances.shape)
    hamming = int(distances[k, tag_id])
    if hamming > max_hamming:
        return None
    # The quad shows the official pattern turned k quarter-turns CCW: official corner j
    # is quad corner j - k (as in tags.family.to_official_corners).
    official = np.roll(corners, int(k), axis=0)
    expected = official_tag_bits(int(tag_id), family)
    margin = _margin(sample_cells(image, official, cells)[1:-1, 1:-1], expected, threshold)
    return DecodedTag(int(tag_id), official, hamming, margin)


@cache
def _bit_weights(bits: int) -> npt.NDArray[np.uint64]:
    """Place values of `bits` row-major bits packed most significant first (as `_pack`)."""
    return np.left_shift(np.uint64(1), np.arange(bits - 1, -1, -1, dtype=np.uint64))


def decode_quads(
    image: Image, corners_px: FloatArray, family: str, max_hamming: int
) -> list[DecodedTag | None]:
    """Decode N quads at once (as `decode_quad` each): one sampling pass for all.

    Args:
        image: grey image.
        corners_px: Nx4x2 outer corners of candidate black squares, any start, either
            winding.
        family: a family with an official table.
        max_hamming: most bit errors to accept.

    Returns:
        Per quad, the decoded tag (official corner order) or None.
    """
    quads = np.array(corners_px, dtype=float).reshape(-1, 4, 2)
    count = quads.shape[0]
    if count == 0:
        return []
    x, y = quads[..., 0], quads[..., 1]
    # Shoelace area with y down: positive when the corners run clockwise on screen.
    area = (x * y[:, [1, 2, 3, 0]]).sum(axis=1) - (x[:, [1, 2, 3, 0]] * y).sum(axis=1)
    quads[area < 0] = quads[area < 0][:, [0, 3, 2, 1]]
    words = _code_words(family)
    cells = _official_bits(0, family).shape[0]
    values = sample_cells_batch(image, quads, cells)
    ring, border = _ring_masks(cells + 2)
    black = _median_rows(values[:, border])
    white = _median_rows(values[:, ring])
    contrast = white - black >= 10.0
    out: list[DecodedTag | None] = [None] * count
    if not np.any(contrast):
        return out  # no quad has a tag's contrast: nothing to match against the table
    threshold = 0.5 * (black + white)
    data = values[:, 2:-2, 2:-2] > threshold[:, None, None]
    observed = (data.reshape(count, -1).astype(np.uint64) * _bit_weights(data[0].size)).sum(
        axis=1, dtype=np.uint64)
    distances = np.bitwise_count(words[None, :, :] ^ observed[:, None, None])  # N x 4 x ids
    best = distances.reshape(count, -1).argmin(axis=1)
    k_all, id_all = np.unravel_index(best, words.shape)
    hamming_all = distances.reshape(count, -1)[np.arange(count), best]
    keep = contrast & (hamming_all <= max_hamming)
    index = np.flatnonzero(keep)
    if index.size == 0:
        return out
    # The quad shows the official pattern turned k quarter-turns CCW: official corner j
    # is quad corner j - k (as in tags.family.to_official_corners).
    official = np.stack([np.roll(quads[i], int(k_all[i]), axis=0) for i in index])
    inner = sample_cells_batch(image, official, cells)[:, 1:-1, 1:-1]
    for row, i in enumerate(index.tolist()):
        tag_id = int(id_all[i])
        margin = _margin(inner[row], _official_bits(tag_id, family), float(threshold[i]))
        out[i] = DecodedTag(tag_id, official[row], int(hamming_all[i]), margin)
    return out
