"""Benchmark berth's detector against AprilTag 3 and OpenCV on the real photos, photo by photo.

    python -m tools.bench.tags_vs_apriltag3 --json

For every real AprilTag photo in `../shared/realdata/swatbotics_apriltag` (the mapping set,
used for development, and the held-out hallway set, never tuned on) it runs berth with no
world layout (every detection, repeats of an id included), AprilTag 3 (pupil-apriltags,
decimate 1, one thread) and plain OpenCV aruco, matches the detections by id and position,
and reports per set: tags found by each, the tags AprilTag 3 finds that berth misses, the
photos where berth finds fewer, and berth's corner distance from AprilTag 3's after the
pixel-centre convention and corner order are aligned (`tags.family.apriltag3_to_official`),
with berth's edges located in linear light (its default, image_gamma 2.2) and on the
encoded grey levels as AprilTag 3 does (image_gamma 1.0).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tags.camera import CameraModel
from tags.detect import DetectorConfig, TagDetector, load_image_gray
from tags.family import apriltag3_to_official, aruco_dictionary, to_official_corners
from tags.types import CameraInfo, Corners

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT / ".." / "shared" / "realdata" / "swatbotics_apriltag"
SETS = {"mapping_feb_2014 (development)": REAL / "mapping_feb_2014",
        "hallway (held out)": REAL / "hallway"}
# The author's intrinsics of the mapping camera (calib.txt); the hallway photos come from
# the same author's phone, portrait or landscape, so the same K is used, transposed for
# portrait shots. Intrinsics only matter for the pose, not for which tags are found.
_FX, _FY, _CX, _CY = 765.00, 764.18, 393.72, 304.66
MATCH_PX = 10.0
# berth's default locates edges in linear light (2.2); AprilTag 3 on the encoded values (1).
IMAGE_GAMMAS = (2.2, 1.0)


def _camera(width: int, height: int) -> CameraModel:
    if width >= height:
        K = np.array([[_FX, 0.0, _CX], [0.0, _FY, _CY], [0.0, 0.0, 1.0]])
    else:
        K = np.array([[_FY, 0.0, _CY], [0.0, _FX, _CX], [0.0, 0.0, 1.0]])
    return CameraModel(CameraInfo(width, height, K, np.zeros(5), "plumb_bob"))


def _match(reference: list[tuple[int, Corners]], found: list[tuple[int, Corners]]
           ) -> list[tuple[int, Corners, Corners | None]]:
    """Pair each reference tag with the found tag of its id nearest to it (or None)."""
    used: set[int] = set()
    out = []
    for tag_id, corners in reference:
        best, best_d = None, MATCH_PX
        for index, (other_id, other) in enumerate(found):
            if other_id != tag_id or index in used:
                continue
            d = float(np.linalg.norm(other.mean(axis=0) - corners.mean(axis=0)))
            if d < best_d:
                best, best_d = index, d
        if best is not None:
            used.add(best)
        out.append((tag_id, corners, None if best is None else found[best][1]))
    return out


def compare_photo(image: Any, berth: TagDetector, apriltag3: Any,
                  opencv: cv2.aruco.ArucoDetector) -> dict[str, Any]:
    """Detect one photo with the three detectors; return counts, misses, corner distances."""
    found_berth = [(d.tag_id, d.corners_px) for d in berth.detect_corners(image)]
    found_at3 = [(int(d.tag_id), apriltag3_to_official(np.asarray(d.corners)))
                 for d in apriltag3.detect(image)]
    corners, ids, _ = opencv.detectMarkers(image)
    found_cv = [] if ids is None else [
        (int(i), to_official_corners(np.asarray(c, dtype=float).reshape(4, 2)))
        for c, i in zip(corners, np.asarray(ids).ravel())]
    pairs = _match(found_at3, found_berth)
    distances = [float(np.max(np.linalg.norm(b - a, axis=1)))
                 for _, a, b in pairs if b is not None]
    offsets = [np.mean(b - a, axis=0) for _, a, b in pairs if b is not None]
    return {
        "apriltag3": len(found_at3), "berth": len(found_berth), "opencv": len(found_cv),
        "berth_missing_apriltag3": sorted(i for i, _, b in pairs if b is None),
        "opencv_missing_apriltag3": sorted(
            i for i, _, b in _match(found_at3, found_cv) if b is None),
        "corner_max_px": distances,
        "mean_offset_px": np.mean(offsets, axis=0).tolist() if offsets else None,
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Compare the detectors on both photo sets; JSON-ready."""
    import pupil_apriltags

    cv2.setNumThreads(1)
    load_before = os.getloadavg()
    started = time.perf_counter()
    apriltag3 = pupil_apriltags.Detector(families="tag36h11", nthreads=1, quad_decimate=1.0)
    opencv = cv2.aruco.ArucoDetector(aruco_dictionary("tag36h11"))
    out: dict[str, Any] = {}
    try:
        for label, folder in SETS.items():
            if not folder.is_dir():
                out[label] = {"error": f"{folder} not found"}
                continue
            paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".png"))
            if quick:
                paths = paths[:8]
            for gamma in IMAGE_GAMMAS:
                detectors: dict[tuple[int, int], TagDetector] = {}
                photos = {}
                for path in paths:
                    image = load_image_gray(path)
                    size = (image.shape[1], image.shape[0])
                    if size not in detectors:
                        detectors[size] = TagDetector(_camera(*size), None,
                                                      DetectorConfig(image_gamma=gamma),
                                                      default_size_m=0.1)
                    photos[path.name] = compare_photo(image, detectors[size], apriltag3,
                                                      opencv)
                out[f"{label}, berth image_gamma {gamma}"] = _summary(photos)
    finally:
        apriltag3.tag_detector_ptr = None  # pupil-labs/apriltags#65: skip the crashing __del__
    return {"sets": out, "quick": quick, "wall_s": time.perf_counter() - started,
            "load_average_1min": {"start": load_before[0], "end": os.getloadavg()[0]},
            "match_px": MATCH_PX, "apriltag3": {"quad_decimate": 1.0, "nthreads": 1}}


def _summary(photos: dict[str, dict[str, Any]]) -> dict[str, Any]:
    distances = np.array([d for p in photos.values() for d in p["corner_max_px"]])
    return {
        "photos": len(photos),
        "tags": {k: int(sum(p[k] for p in photos.values()))
                 for k in ("apriltag3", "berth", "opencv")},
        "apriltag3_tags_berth_misses": int(sum(len(p["berth_missing_apriltag3"])
                                               for p in photos.values())),
        "apriltag3_tags_opencv_misses": int(sum(len(p["opencv_missing_apriltag3"])
                                                for p in photos.values())),
        "photos_berth_misses_some": sorted(n for n, p in photos.items()
                                           if p["berth_missing_apriltag3"]),
        "corner_max_px_vs_apriltag3": {
            "median": float(np.median(distances)) if distances.size else None,
            "p95": float(np.percentile(distances, 95)) if distances.size else None,
            "max": float(distances.max()) if distances.size else None,
            "over_0_3": int(np.count_nonzero(distances > 0.3)),
            "matched": int(distances.size)},
        "per_photo": photos,
    }


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for BENCHMARKS.md."""
    lines = ["## Real photos: berth vs AprilTag 3 vs OpenCV, photo by photo", "",
             "`python -m tools.bench.tags_vs_apriltag3 --json` (berth with no world layout; "
             f"load {result['load_average_1min']['start']:.1f})", "",
             "| set | photos | AprilTag 3 tags | berth tags | OpenCV tags | AT3 tags berth "
             "misses | AT3 tags OpenCV misses | corner dist. median / p95 / max px | > 0.3 px |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, s in result["sets"].items():
        if "error" in s:
            lines.append(f"| {label} | {s['error']} |")
            continue
        c = s["corner_max_px_vs_apriltag3"]
        lines.append(
            f"| {label} | {s['photos']} | {s['tags']['apriltag3']} | {s['tags']['berth']} | "
            f"{s['tags']['opencv']} | {s['apriltag3_tags_berth_misses']} | "
            f"{s['apriltag3_tags_opencv_misses']} | {_fmt(c['median'])} / {_fmt(c['p95'])} / "
            f"{_fmt(c['max'])} | {c['over_0_3']} of {c['matched']} |")
    return "\n".join(lines) + "\n"


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison; print JSON (`--json`) or the markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="first 8 photos of each set")
    args = parser.parse_args(argv)
    result = run(quick=args.quick)
    sys.stdout.write(json.dumps(result, default=float) + "\n" if args.json else render(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
