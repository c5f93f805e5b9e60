"""Detection on real photos: berth beside AprilTag 3 and OpenCV, photo by photo.

    berth bench photos --json

For every real AprilTag photo in `../shared/realdata/swatbotics_apriltag` — the 72
`mapping_feb_2014` photos (development data: the detector was tuned on them) and the 5
`hallway` photos (held out: never tuned on) — berth with no world layout (every detection,
repeats of an id included), AprilTag 3 (pupil-apriltags, decimate 1, one thread) and plain
OpenCV aruco run on the same image. Detections are matched by id and position; per set the
figures are the tags each finds, the tags AprilTag 3 finds that berth misses (issue 13:
none, photo by photo), and berth's corner distance from AprilTag 3's after the pixel-centre
convention and corner order are aligned (`tags.family.apriltag3_to_official`; target
<= 0.3 px), with berth's edges located in linear light (its default, image_gamma 2.2) and
on the encoded grey levels as AprilTag 3 does (image_gamma 1.0). The mapping photos also
carry hand-labelled id sets: the exact-id-set count says the detector fits the data it was
tuned on, not that it generalises.
"""

from __future__ import annotations

import os
from typing import Any

import cv2
import numpy as np

from tags.camera import CameraModel
from tags.detect import DetectorConfig, TagDetector
from tags.family import apriltag3_to_official, aruco_dictionary, to_official_corners
from tags.images import load_image_gray
from tags.types import CameraInfo, Corners
from tools.bench.registry import ROOT

__all__ = ["HALLWAY", "MAPPING", "compare_photo", "render", "run"]

REALDATA = ROOT / ".." / "shared" / "realdata" / "swatbotics_apriltag"
MAPPING = REALDATA / "mapping_feb_2014"
HALLWAY = REALDATA / "hallway"
SETS = {"mapping_feb_2014 (development)": MAPPING, "hallway (held out)": HALLWAY}
# The author's intrinsics for this phone at 816x612 (landscape); portrait swaps them.
# Intrinsics only matter for the pose, not for which tags are found.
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
        "ids": {"apriltag3": sorted(i for i, _ in found_at3),
                "berth": sorted(i for i, _ in found_berth),
                "opencv": sorted(i for i, _ in found_cv)},
        "berth_missing_apriltag3": sorted(i for i, _, b in pairs if b is None),
        "opencv_missing_apriltag3": sorted(
            i for i, _, b in _match(found_at3, found_cv) if b is None),
        "corner_max_px": distances,
        "mean_offset_px": np.mean(offsets, axis=0).tolist() if offsets else None,
    }


def _labels() -> dict[str, set[int]]:
    labels = {}
    for line in (MAPPING / "groundtruth.txt").read_text().splitlines():
        if line.strip():
            name, *label_ids = line.split()
            labels[name] = {int(v) for v in label_ids}
    return labels


def _exact_id_sets(photos: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Hand-labelled id sets of the mapping photos against each detector's ids."""
    labels = _labels()
    exact = {k: 0 for k in ("berth", "apriltag3", "opencv")}
    extra = dict(exact)
    for name, wanted in labels.items():
        if name not in photos:
            continue
        for key in exact:
            ids = set(photos[name]["ids"][key])
            exact[key] += ids == wanted
            extra[key] += len(ids - wanted)
    return {"labelled": sum(1 for n in labels if n in photos), "exact": exact,
            "extra_ids": extra}


def run(quick: bool = False) -> dict[str, Any]:
    """Compare the detectors on both photo sets (quick: 8 photos of each); JSON-ready."""
    import pupil_apriltags

    cv2.setNumThreads(1)
    load_before = list(os.getloadavg())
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
                summary = _summary(photos)
                if folder == MAPPING and (MAPPING / "groundtruth.txt").exists():
                    summary["labels"] = _exact_id_sets(photos)
                out[f"{label}, berth image_gamma {gamma}"] = summary
    finally:
        apriltag3.tag_detector_ptr = None  # pupil-labs/apriltags#65: skip the crashing __del__
    return {"sets": out, "quick": quick, "loadavg_before": load_before,
            "loadavg_after": list(os.getloadavg()), "match_px": MATCH_PX,
            "apriltag3": {"quad_decimate": 1.0, "nthreads": 1}}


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
    lines = ["## tags: real photos, berth beside AprilTag 3 and OpenCV, photo by photo", "",
             "`berth bench photos` — berth with no world layout; AprilTag 3 = "
             "pupil-apriltags, decimate 1, one thread; corners compared after aligning "
             "AprilTag 3's pixel-centre convention and corner order; 1-min load "
             f"{result['loadavg_before'][0]:.2f} -> {result['loadavg_after'][0]:.2f}.", "",
             "| set | photos | AprilTag 3 tags | berth tags | OpenCV tags | AT3 tags berth "
             "misses (photos) | AT3 tags OpenCV misses | corner dist. median / p95 / max px "
             "| > 0.3 px |",
             "|---|---|---|---|---|---|---|---|---|"]
    labelled = []
    for label, s in result["sets"].items():
        if "error" in s:
            lines.append(f"| {label} | {s['error']} |")
            continue
        c = s["corner_max_px_vs_apriltag3"]
        where = ", ".join(s["photos_berth_misses_some"]) or "none"
        lines.append(
            f"| {label} | {s['photos']} | {s['tags']['apriltag3']} | {s['tags']['berth']} | "
            f"{s['tags']['opencv']} | {s['apriltag3_tags_berth_misses']} ({where}) | "
            f"{s['apriltag3_tags_opencv_misses']} | {_fmt(c['median'])} / {_fmt(c['p95'])} / "
            f"{_fmt(c['max'])} | {c['over_0_3']} of {c['matched']} |")
        if "labels" in s:
            e = s["labels"]
            labelled.append(f"{label}: exact id sets of {e['labelled']} labelled photos — "
                            + ", ".join(f"{k} {v}" for k, v in e["exact"].items())
                            + "; extra (unlabelled) ids — "
                            + ", ".join(f"{k} {v}" for k, v in e["extra_ids"].items()))
    lines += ["", "Targets (issue 13): berth finds every tag AprilTag 3 finds, photo by "
              "photo, with corners within 0.3 px. The mapping set is development data "
              "(the detector was tuned on it); the hallway set is held out.", ""]
    lines += [f"- {text}." for text in labelled]
    return "\n".join(lines) + "\n"


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


if __name__ == "__main__":
    import sys

    from tools.bench.registry import standalone_main

    sys.exit(standalone_main("tools.bench.photos", __doc__ or "", run, render))
