"""Detection on real photos: the tuned-on set (development data) and the held-out set.

    berth bench photos --json

- development data: the 72 swatbotics `mapping_feb_2014` photos with hand-labelled id sets.
  berth's detector was tuned on them, so the exact-id-set count says it fits them, not
  that it generalises.
- held-out data: the 5 swatbotics `hallway` photos, never tuned on and without labels.
  berth and AprilTag 3 (pupil-apriltags, decimate 1, one thread) run on the same photos;
  the figure is the tags each finds and their agreement (ids both find, ids only one
  finds, and the corner distance on common ids, order-free: the smallest mean distance
  over the 8 corner orderings, so corner conventions do not enter).
"""

from __future__ import annotations

import os
from typing import Any

import cv2
import numpy as np

from tags.camera import CameraModel
from tags.detect import TagDetector, load_image_gray
from tags.family import aruco_dictionary
from tags.types import CameraInfo, Corners
from tools.bench.registry import ROOT

__all__ = ["HALLWAY", "MAPPING", "render", "run"]

REALDATA = ROOT / ".." / "shared" / "realdata" / "swatbotics_apriltag"
MAPPING = REALDATA / "mapping_feb_2014"
HALLWAY = REALDATA / "hallway"
# The author's intrinsics for this phone at 816x612 (landscape); portrait swaps them.
_FX, _FY, _CX, _CY = 765.00, 764.18, 393.72, 304.66


def _camera(width: int, height: int) -> CameraModel:
    if width >= height:
        K = np.array([[_FX, 0.0, _CX], [0.0, _FY, _CY], [0.0, 0.0, 1.0]])
    else:
        K = np.array([[_FY, 0.0, _CY], [0.0, _FX, _CX], [0.0, 0.0, 1.0]])
    return CameraModel(CameraInfo(width, height, K, np.zeros(5), "plumb_bob"))


class _Detectors:
    """berth (one per image size), plain OpenCV and AprilTag 3 (if installed)."""

    def __init__(self) -> None:
        self._berth: dict[tuple[int, int], TagDetector] = {}
        self.plain = cv2.aruco.ArucoDetector(aruco_dictionary("tag36h11"))
        try:
            from tools.bench.tags import _apriltag3

            self.apriltag3: Any = _apriltag3(1.0)
        except ImportError:
            self.apriltag3 = None

    def berth(self, image: np.ndarray) -> dict[int, Corners]:
        height, width = image.shape[:2]
        if (width, height) not in self._berth:
            self._berth[(width, height)] = TagDetector(_camera(width, height), None,
                                                       default_size_m=0.1)
        return {d.tag_id: d.corners_px for d in self._berth[(width, height)]
                .detect_corners(image)}

    def opencv(self, image: np.ndarray) -> set[int]:
        ids = self.plain.detectMarkers(image)[1]
        return set() if ids is None else {int(v) for v in np.asarray(ids).ravel()}

    def at3(self, image: np.ndarray) -> dict[int, Corners] | None:
        if self.apriltag3 is None:
            return None
        return {int(d.tag_id): np.asarray(d.corners, dtype=float)
                for d in self.apriltag3.detect(image)}


def _order_free(a: Corners, b: Corners) -> tuple[float, np.ndarray]:
    """Return (smallest mean corner distance px, mean a - b offset px) over b's 8 orders."""
    a = np.asarray(a, dtype=float).reshape(4, 2)
    b = np.asarray(b, dtype=float).reshape(4, 2)
    orders = [np.roll(b, k, axis=0) for k in range(4)]
    orders += [np.roll(b[::-1], k, axis=0) for k in range(4)]
    best = min(orders, key=lambda o: float(np.linalg.norm(a - o, axis=1).mean()))
    return float(np.linalg.norm(a - best, axis=1).mean()), (a - best).mean(axis=0)


def development(detectors: _Detectors) -> dict[str, Any]:
    """Exact id sets on the labelled mapping photos (the detector was tuned on them)."""
    if not MAPPING.is_dir():
        return {"error": f"{MAPPING} not found"}
    labels = {}
    for line in (MAPPING / "groundtruth.txt").read_text().splitlines():
        if line.strip():
            name, *label_ids = line.split()
            labels[name] = {int(v) for v in label_ids}
    exact = {"berth": 0, "opencv_plain": 0, "apriltag3": 0}
    extra_ids = {"berth": 0, "opencv_plain": 0, "apriltag3": 0}
    for name, wanted in sorted(labels.items()):
        image = load_image_gray(MAPPING / name)
        at3 = detectors.at3(image)
        found = {"berth": set(detectors.berth(image)), "opencv_plain": detectors.opencv(image),
                 "apriltag3": set(at3) if at3 is not None else set()}
        for key, ids in found.items():
            exact[key] += ids == wanted
            extra_ids[key] += len(ids - wanted)
    if detectors.apriltag3 is None:
        del exact["apriltag3"], extra_ids["apriltag3"]
    return {"photos": len(labels), "exact_id_sets": exact, "extra_ids": extra_ids}


def held_out(detectors: _Detectors) -> dict[str, Any]:
    """Tags berth and AprilTag 3 find on the unlabelled hallway photos, and agreement."""
    if not HALLWAY.is_dir():
        return {"error": f"{HALLWAY} not found"}
    rows = []
    distances: list[float] = []
    offsets: list[np.ndarray] = []
    for path in sorted(HALLWAY.glob("*.jpg")):
        image = load_image_gray(path)
        berth = detectors.berth(image)
        at3 = detectors.at3(image)
        row: dict[str, Any] = {"photo": path.name, "berth": sorted(berth),
                               "opencv_plain": sorted(detectors.opencv(image))}
        if at3 is not None:
            common = sorted(set(berth) & set(at3))
            pairs = [_order_free(berth[i], at3[i]) for i in common]
            px = [p for p, _ in pairs]
            distances += px
            offsets += [o for _, o in pairs]
            row.update({"apriltag3": sorted(at3), "both": common,
                        "only_berth": sorted(set(berth) - set(at3)),
                        "only_apriltag3": sorted(set(at3) - set(berth)),
                        "corner_px_mean": float(np.mean(px)) if px else float("nan")})
        rows.append(row)
    totals = {key: sum(len(r.get(key, [])) for r in rows)
              for key in ("berth", "opencv_plain", "apriltag3", "both", "only_berth",
                          "only_apriltag3")}
    return {"photos": len(rows), "rows": rows, "totals": totals,
            "corner_px_median": float(np.median(distances)) if distances else float("nan"),
            "corner_px_max": float(np.max(distances)) if distances else float("nan"),
            "mean_offset_berth_minus_apriltag3_px": (np.mean(offsets, axis=0).tolist()
                                                     if offsets else None)}


def run(quick: bool = False) -> dict[str, Any]:
    """Run both photo sets (quick: the held-out set only)."""
    cv2.setNumThreads(1)
    loadavg_before = list(os.getloadavg())
    from tools.bench.tags import _release_apriltag3

    detectors = _Detectors()
    try:
        return {"development": {} if quick else development(detectors),
                "held_out": held_out(detectors),
                "apriltag3_available": detectors.apriltag3 is not None,
                "loadavg_before": loadavg_before, "loadavg_after": list(os.getloadavg())}
    finally:
        _release_apriltag3()  # else the process aborts at exit (tools.bench.tags)


def _xy(held: dict[str, Any]) -> str:
    offset = held.get("mean_offset_berth_minus_apriltag3_px")
    return "n/a" if offset is None else f"({offset[0]:+.2f}, {offset[1]:+.2f})"


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    lines = ["## tags: real photos", "",
             "`berth bench photos`. AprilTag 3 = pupil-apriltags, decimate 1, one thread."]
    h = result["held_out"]
    if "error" in h:
        lines += ["", f"Held-out photos missing: {h['error']}."]
    else:
        t = h["totals"]
        lines += ["", f"**Held-out** (evaluation): {h['photos']} swatbotics `hallway` photos, "
                  "never tuned on, no labels. Tags found (sum over photos): berth "
                  f"{t['berth']}, AprilTag 3 {t['apriltag3']}, plain OpenCV "
                  f"{t['opencv_plain']}; found by both {t['both']}, only berth "
                  f"{t['only_berth']}, only AprilTag 3 {t['only_apriltag3']}. Corner "
                  f"agreement on common tags (order-free mean corner distance): median "
                  f"{h['corner_px_median']:.2f} px, max {h['corner_px_max']:.2f} px; mean "
                  f"offset berth - AprilTag 3 {_xy(h)} px (a convention offset shows "
                  "here, not as disagreement).", "",
                  "| photo | berth ids | AprilTag 3 ids | only berth | only AprilTag 3 |",
                  "| --- | --- | --- | --- | --- |"]
        for r in h["rows"]:
            lines.append(f"| {r['photo']} | {len(r['berth'])} | {len(r.get('apriltag3', []))} "
                         f"| {r.get('only_berth', [])} | {r.get('only_apriltag3', [])} |")
    d = result["development"]
    if d and "error" not in d:
        e = d["exact_id_sets"]
        lines += ["", f"**Development data** (the detector was tuned on these): of the "
                  f"{d['photos']} labelled `mapping_feb_2014` photos, exact id sets: berth "
                  f"{e['berth']}, AprilTag 3 {e.get('apriltag3', 'n/a')}, plain OpenCV "
                  f"{e['opencv_plain']}; extra (unlabelled) ids: "
                  + ", ".join(f"{k} {v}" for k, v in d["extra_ids"].items()) + "."]
    return "\n".join(lines) + "\n"
