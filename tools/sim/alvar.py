"""ar_track_alvar emulation: per-tag camera-frame poses with the thesis's "singularity" jumps.

The thesis (State Estimation, Figures 18-19) saw ar_track_alvar report, for seconds at a
time and at the *same places* in the pool, a pose that was "a rotation around the rear AR
tag": the other branch of the planar-pose ambiguity. We reproduce that mechanism exactly:
in flip regions (`tools.sim.flip_regions`: annular sectors around the dock mouth, drawn
once per seed and world, one always at a fixed distance band for the rear tag), the
reported T_cam_tag of the region's tag is the *mirrored* IPPE solution
(`tags.pose.solve_tag_ippe` on the true, noise-free projected corners: the branch that is
not the truth). Once started, a flip
holds for a drawn number of seconds while the tag stays in view, so jumps last seconds
as in the thesis. Outside flips, poses carry 0.5-3 cm of noise growing with range.

Two modes (`AlvarMode`):

- `independent` (the default, and what datasets/pool_docking was made with): each region's
  tag flips on its own while the others stay right, so any multi-tag solve outvotes it.
- `bundle`: the rig ran ar_track_alvar with tag *bundles*, which solve one camera pose
  from all visible markers; when a singularity hit, the whole reported pose jumped ("a
  rotation around the rear AR tag", Figure 19). During an episode the camera pose is the
  one the reference (rear) tag's mirrored IPPE branch implies,
  T_map_cam' = T_map_tag_ref * T_cam_tag_ref_mirrored^-1, and *every* visible tag is
  reported from it, T_cam'_tag = T_map_cam'^-1 * T_map_tag: consistent with one wrong
  camera, tens of centimetres off, so no per-frame solve can outvote it. The noise is
  the bundle's too: one camera-pose error per frame (0.5-3 cm), not one per marker.

This is the `mirror` flip source; `tools.sim.alvar_pnp` is the `pnp` one (iterative PnP
on noisy corners, flips that no formula makes), selected by `FlipSource`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import gtsam
import numpy as np

from planning.world import WorldConfig
from tags.camera import CameraModel
from tags.frames import tag_corners_in_tag_frame
from tags.layout import TagSpec
from tags.pose import solve_tag_ippe
from tags.types import FloatArray, Pose3, TagPoseDetection
from tags.yamlio import atomic_write_text
from tools.sim.flip_regions import FlipRegion

__all__ = [
    "BUNDLE_MAX_JUMP_M",
    "BUNDLE_MIN_JUMP_M",
    "AlvarMode",
    "AlvarNoise",
    "AlvarReport",
    "FlipEvent",
    "FlipSource",
    "mirrored_pose",
    "simulate_alvar",
    "visible_tag_views", "visible_tags",
    "write_flips_csv",
]


BUNDLE_MIN_JUMP_M = 0.1
"""Bundle mode reports an episode's wrong camera only when it is at least this far from
the truth, m: where the two IPPE branches of the reference tag nearly agree (close,
frontal views) the "jump" is within the ordinary 0.5-3 cm noise and the thesis's
singularities ("tens of centimetres") are not what happens there."""


BUNDLE_MAX_JUMP_M = 1.0
"""...and at most this far, m. A bundle solve fits every visible marker, so it only
settles in the reference tag's mirrored branch when that branch is still a local minimum
of the whole bundle's cost, i.e. near the truth; far branches (metres off for the small
rear tag seen from across the pool) reproject the other markers grossly wrong and are not
where the optimiser stops. This keeps jumps at the thesis's "tens of centimetres"."""


class AlvarMode(Enum):
    """How flips reach the reported poses."""

    INDEPENDENT = "independent"
    """Each region's tag flips alone; the other tags stay right (single-marker mode)."""
    BUNDLE = "bundle"
    """The whole camera pose jumps to the reference tag's mirrored branch; every visible
    tag is reported consistently with that wrong camera (ar_track_alvar bundles)."""


class FlipSource(Enum):
    """What makes the wrong reports."""

    MIRROR = "mirror"
    """Inside drawn regions, the mirrored IPPE branch of the true corners (this module)."""
    PNP = "pnp"
    """Everywhere, OpenCV's iterative PnP on noisy corners (`tools.sim.alvar_pnp`): flips
    only where noise and the solver make them."""


@dataclass(frozen=True)
class AlvarNoise:
    """Pose noise of correct detections (thesis: "0.5-3cm, depending on the distance").

    Attributes:
        near_std_m, far_std_m: position std per axis at `near_m` and at `far_m` and beyond.
        near_rot_std_rad, far_rot_std_rad: rotation std per axis, rad.
        near_m, far_m: the ranges the std is interpolated between, m.
        max_range_m: no detection beyond this, m (thesis: ~4 m at 1920x1080).
        min_side_px: no detection when the tag's shortest side is smaller, px.
        max_view_angle_rad: no detection beyond this angle off the tag normal, rad.
    """

    near_std_m: float = 0.005
    far_std_m: float = 0.03
    near_rot_std_rad: float = math.radians(0.5)
    far_rot_std_rad: float = math.radians(2.5)
    near_m: float = 0.3
    far_m: float = 3.0
    max_range_m: float = 4.0
    min_side_px: float = 10.0
    max_view_angle_rad: float = math.radians(75.0)

    def stds(self, range_m: float) -> tuple[float, float]:
        """Return (position std m, rotation std rad) at a range."""
        f = min(1.0, max(0.0, (range_m - self.near_m) / (self.far_m - self.near_m)))
        return (self.near_std_m + f * (self.far_std_m - self.near_std_m),
                self.near_rot_std_rad + f * (self.far_rot_std_rad - self.near_rot_std_rad))


@dataclass(frozen=True)
class FlipEvent:
    """One reported mirrored pose (a row of flips.csv).

    Attributes:
        stamp_ns: message stamp, ns.
        tag_id: the tag.
        region_index: which FlipRegion caused it.
        range_m: true camera-to-tag distance, m.
        branch_angle_deg: rotation between the true and the mirrored branch, deg.
        camera_error_m: error of the camera position implied by this tag alone, m.
        kind: "mirror" (the other IPPE branch) or, from the PnP source, "rotation" or
            "noise" (wrong, but not a flip to the mirrored branch; `tools.sim.alvar_pnp`).
        corner_std_px: PnP source: the corner noise std (x) the marker had, px.
    """

    stamp_ns: int
    tag_id: int
    region_index: int
    range_m: float
    branch_angle_deg: float
    camera_error_m: float
    kind: str = "mirror"
    corner_std_px: float = math.nan


@dataclass(frozen=True)
class AlvarReport:
    """One /ar_pose_marker message: the tags reported at a stamp."""

    stamp_ns: int
    detections: tuple[TagPoseDetection, ...]


def _rotation_angle_rad(R_a: FloatArray, R_b: FloatArray) -> float:
    cos = (float(np.trace(np.asarray(R_a).T @ np.asarray(R_b))) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cos)))


def mirrored_pose(T_cam_tag: Pose3, spec: TagSpec, camera: CameraModel) -> Pose3 | None:
    """Return the other IPPE branch for a tag seen at T_cam_tag, or None if there is none.

    Projects the tag's corners through the lens without noise, solves IPPE, and returns
    the solution whose rotation is farthest from the truth (the one that is not it).
    """
    corners = np.array([T_cam_tag.transformFrom(p)
                        for p in tag_corners_in_tag_frame(spec.size_m)])
    pixels = camera.project(corners)
    if not np.all(np.isfinite(pixels)):
        return None
    solutions = solve_tag_ippe(pixels, spec.size_m, camera)
    if len(solutions) < 2:
        return None
    R_true = T_cam_tag.rotation().matrix()
    other = max(solutions, key=lambda s: _rotation_angle_rad(R_true, s.T_cam_tag.rotation()
                                                             .matrix()))
    return other.T_cam_tag


def visible_tags(T_map_cam: Pose3, world: WorldConfig, camera: CameraModel,
                 noise: AlvarNoise) -> list[tuple[TagSpec, Pose3]]:
    """Return the tags a detector would find from a camera pose, with their true T_cam_tag.

    A tag counts when all four corners fall inside the image (2 px margin), it faces the
    camera within `max_view_angle_rad`, it is within `max_range_m`, and its shortest
    projected side is at least `min_side_px`. Occlusion is not modelled here (the dock's
    fingers hide little from the pool side).
    """
    return [(spec, T_cam_tag) for spec, T_cam_tag, _ in
            visible_tag_views(T_map_cam, world, camera, noise)]


def visible_tag_views(T_map_cam: Pose3, world: WorldConfig, camera: CameraModel,
                      noise: AlvarNoise) -> list[tuple[TagSpec, Pose3, FloatArray]]:
    """Return `visible_tags` with each tag's projected corners (4x2 px) beside it.

    Every candidate's corners are projected in one call (the per-tag calls were most of
    a fast-camera docking run's projection cost).
    """
    T_cam_map = T_map_cam.inverse()
    width, height = camera.size
    candidates = []
    for spec in sorted(world.tags, key=lambda s: s.tag_id):
        T_cam_tag = T_cam_map.compose(spec.T_map_tag)
        t = np.asarray(T_cam_tag.translation())
        distance = float(np.linalg.norm(t))
        if t[2] <= 0.05 or distance > noise.max_range_m:
            continue
        normal = np.asarray(T_cam_tag.rotation().matrix())[:, 2]
        if float(normal @ (-t / distance)) < math.cos(noise.max_view_angle_rad):
            continue
        candidates.append((spec, T_cam_tag))
    if not candidates:
        return []
    corners = np.array([T_cam_tag.transformFrom(p) for spec, T_cam_tag in candidates
                        for p in tag_corners_in_tag_frame(spec.size_m)])
    projected = np.asarray(camera.project(corners), dtype=float).reshape(-1, 4, 2)
    out = []
    for (spec, T_cam_tag), pixels in zip(candidates, projected, strict=True):
        if not np.all(np.isfinite(pixels)):
            continue
        if (np.any(pixels < 2.0) or np.any(pixels[:, 0] > width - 3.0)
                or np.any(pixels[:, 1] > height - 3.0)):
            continue
        sides = np.linalg.norm(pixels - np.roll(pixels, 1, axis=0), axis=1)
        if float(sides.min()) < noise.min_side_px:
            continue
        out.append((spec, T_cam_tag, pixels))
    return out


def _perturb(T: Pose3, position_std_m: float, rotation_std_rad: float,
             rng: np.random.Generator) -> Pose3:
    dtheta = rng.normal(0.0, rotation_std_rad, 3)
    dt = rng.normal(0.0, position_std_m, 3)
    R = T.rotation().compose(gtsam.Rot3.Expmap(dtheta))
    return gtsam.Pose3(R, np.asarray(T.translation()) + dt)


def simulate_alvar(stamps_ns: Sequence[int], T_map_cams: Sequence[Pose3], world: WorldConfig,
                   camera: CameraModel, regions: Sequence[FlipRegion], noise: AlvarNoise,
                   rng: np.random.Generator, mode: AlvarMode = AlvarMode.INDEPENDENT,
                   min_bundle_jump_m: float = BUNDLE_MIN_JUMP_M,
                   max_bundle_jump_m: float = BUNDLE_MAX_JUMP_M,
                   ) -> tuple[list[AlvarReport], list[FlipEvent]]:
    """Emulate ar_track_alvar's /ar_pose_marker on a sequence of true camera poses.

    Args:
        stamps_ns: message stamps, ns (5 Hz on the rig).
        T_map_cams: true camera optical frame in map at each stamp.
        world: tags and layout.
        camera: the lens (and resolution) the detector ran on.
        regions: flip regions (`make_flip_regions`, or `make_bundle_flip_regions` for
            bundle mode; a region's tag is the one that flips, or the bundle's reference).
        noise: noise and detectability.
        rng: the alvar generator.
        mode: single tags flip on their own, or the whole bundle's camera jumps.
        min_bundle_jump_m, max_bundle_jump_m: bundle mode only: the camera jumps reported
            (`BUNDLE_MIN_JUMP_M`, `BUNDLE_MAX_JUMP_M`), m.

    Returns:
        (one report per stamp, the flips that were reported: in bundle mode one event per
        tag of each jumped report, the reference tag's first, with the bundle camera's
        error).
    """
    if mode is AlvarMode.BUNDLE:
        return _simulate_bundle(stamps_ns, T_map_cams, world, camera, regions, noise, rng,
                                (min_bundle_jump_m, max_bundle_jump_m))
    reports: list[AlvarReport] = []
    events: list[FlipEvent] = []
    # tag_id -> (region index, stamp_ns the flip started).
    active: dict[int, tuple[int, int]] = {}
    for stamp, T_map_cam in zip(stamps_ns, T_map_cams):
        cam_xy = np.asarray(T_map_cam.translation())[:2]
        seen = visible_tags(T_map_cam, world, camera, noise)
        seen_ids = {spec.tag_id for spec, _ in seen}
        for tag_id in list(active):
            if tag_id not in seen_ids:
                del active[tag_id]
        detections = []
        for spec, T_cam_tag in seen:
            region_index = next((i for i, region in enumerate(regions)
                                 if region.tag_id == spec.tag_id
                                 and region.contains(float(cam_xy[0]), float(cam_xy[1]))), None)
            if region_index is not None and spec.tag_id not in active:
                active[spec.tag_id] = (region_index, int(stamp))
            elif region_index is None and spec.tag_id in active:
                held_index, started_ns = active[spec.tag_id]
                if (int(stamp) - started_ns) * 1e-9 > regions[held_index].hold_s:
                    del active[spec.tag_id]
            reported = T_cam_tag
            distance = float(np.linalg.norm(T_cam_tag.translation()))
            if spec.tag_id in active:
                mirrored = mirrored_pose(T_cam_tag, spec, camera)
                if mirrored is not None:
                    reported = mirrored
                    # The camera the mirrored branch implies: T_map_tag T_tag_cam.
                    implied = spec.T_map_tag.compose(mirrored.inverse())
                    error = float(np.linalg.norm(np.asarray(implied.translation())
                                                 - np.asarray(T_map_cam.translation())))
                    angle = math.degrees(_rotation_angle_rad(
                        T_cam_tag.rotation().matrix(), mirrored.rotation().matrix()))
                    events.append(FlipEvent(int(stamp), spec.tag_id, active[spec.tag_id][0],
                                            distance, angle, error))
            position_std, rotation_std = noise.stds(distance)
            reported = _perturb(reported, position_std, rotation_std, rng)
            detections.append(TagPoseDetection(spec.tag_id, reported, 0.0))
        reports.append(AlvarReport(int(stamp), tuple(detections)))
    return reports, events


def _simulate_bundle(stamps_ns: Sequence[int], T_map_cams: Sequence[Pose3],
                     world: WorldConfig, camera: CameraModel, regions: Sequence[FlipRegion],
                     noise: AlvarNoise, rng: np.random.Generator,
                     jump_range_m: tuple[float, float],
                     ) -> tuple[list[AlvarReport], list[FlipEvent]]:
    """Bundle mode of `simulate_alvar`: one camera pose, right or jumped, for all tags."""
    reports: list[AlvarReport] = []
    events: list[FlipEvent] = []
    # One episode at a time, as a bundle has one pose: (region index, stamp_ns started).
    episode: tuple[int, int] | None = None
    for stamp, T_map_cam in zip(stamps_ns, T_map_cams):
        cam_xy = np.asarray(T_map_cam.translation())[:2]
        seen = visible_tags(T_map_cam, world, camera, noise)
        by_id = {spec.tag_id: (spec, T_cam_tag) for spec, T_cam_tag in seen}
        if episode is not None and regions[episode[0]].tag_id not in by_id:
            episode = None  # the reference left the view: the bundle re-solves
        region_index = next((i for i, region in enumerate(regions)
                             if region.tag_id in by_id
                             and region.contains(float(cam_xy[0]), float(cam_xy[1]))), None)
        if episode is None and region_index is not None:
            episode = (region_index, int(stamp))
        elif (episode is not None and region_index is None
              and (int(stamp) - episode[1]) * 1e-9 > regions[episode[0]].hold_s):
            episode = None
        reported_from = T_map_cam
        jumped: tuple[int, float, int] | None = None  # (region, camera error m, reference)
        if episode is not None:
            spec, T_cam_ref = by_id[regions[episode[0]].tag_id]
            mirrored = mirrored_pose(T_cam_ref, spec, camera)
            if mirrored is not None:
                # The camera the reference tag's mirrored branch implies.
                T_map_cam_jumped = spec.T_map_tag.compose(mirrored.inverse())
                jump_m = float(np.linalg.norm(np.asarray(T_map_cam_jumped.translation())
                                              - np.asarray(T_map_cam.translation())))
                if jump_range_m[0] <= jump_m <= jump_range_m[1]:
                    reported_from = T_map_cam_jumped
                    jumped = (episode[0], jump_m, spec.tag_id)
        if seen:
            # A bundle reports one camera pose; its markers' poses are tied to it, so the
            # noise is one camera error per frame, 0.5-3 cm by the range of the nearest
            # marker (which dominates the solve), with a rotation that moves the markers
            # by about as much as the position error does.
            nearest_m = min(float(np.linalg.norm(T.translation())) for _, T in seen)
            position_std, _ = noise.stds(nearest_m)
            reported_from = _perturb(reported_from, position_std,
                                     position_std / max(nearest_m, noise.near_m), rng)
        T_cam_map = reported_from.inverse()
        detections = []
        wrong = []
        for spec, T_cam_tag in seen:
            reported = T_cam_map.compose(spec.T_map_tag)
            # A tag the jumped camera would have behind it cannot be reported in front.
            if float(reported.translation()[2]) <= 0.05:
                continue
            detections.append(TagPoseDetection(spec.tag_id, reported, 0.0))
            if jumped is not None:
                # Every tag of a jumped report is wrong (reported from the wrong camera),
                # so each sighting is a row; the reference's (the mirrored one) first.
                wrong.append(FlipEvent(int(stamp), spec.tag_id, jumped[0],
                                       float(np.linalg.norm(T_cam_tag.translation())),
                                       math.degrees(_rotation_angle_rad(
                                           T_cam_tag.rotation().matrix(),
                                           reported.rotation().matrix())), jumped[1]))
        events += sorted(wrong, key=lambda e: e.tag_id != jumped[2]) if jumped else []
        reports.append(AlvarReport(int(stamp), tuple(detections)))
    return reports, events


def write_flips_csv(path: str, events: Sequence[FlipEvent],
                    regions: Sequence[FlipRegion],
                    mode: AlvarMode = AlvarMode.INDEPENDENT,
                    source: FlipSource = FlipSource.MIRROR) -> None:
    """Write flips.csv: one row per wrong report, regions and meaning in header comments.

    Args:
        path: the file to write.
        events: the flips `simulate_alvar` (or `simulate_alvar_pnp`) reported.
        regions: the flip regions they came from (none for the PnP source).
        mode: bundle mode adds a comment line saying what a row means there.
        source: the flip source; a comment line names it.
    """
    pnp = source is FlipSource.PNP
    # The mirror source's file is unchanged from before the PnP source existed (the
    # embedded dataset's flips.csv is regenerated byte for byte).
    lines = ["# flip source: pnp; iterative-PnP ar_track_alvar poses: one row per (stamp,"
             " tag) report whose implied camera is > 0.1 m or whose rotation is > 10 deg off"
             " the truth; region -1; branch_angle_deg = rotation error from the truth;"
             " kind mirror = nearer the mirrored IPPE branch than the truth" if pnp else
             "# mirrored (flipped) ar_track_alvar poses; regions: annular sectors around the"
             " map origin"]
    if mode is AlvarMode.BUNDLE:
        lines.append("# bundle mode: one PnP over all visible tags; every tag of a wrong"
                     " bundle report has a row (same camera_error_m)" if pnp else
                     "# bundle mode: every tag of a jumped report has a row (one per sighting),"
                     " each reported from the camera the reference tag's mirrored branch"
                     " implies (camera_error_m); the reference (mirrored) tag's row first")
    for i, r in enumerate(regions):
        lines.append(f"# region {i}: tag {r.tag_id} range [{r.range_min_m:.3f}, "
                     f"{r.range_max_m:.3f}] m bearing [{math.degrees(r.bearing_min_rad):.1f}, "
                     f"{math.degrees(r.bearing_max_rad):.1f}] deg hold {r.hold_s:.2f} s")
    lines.append("stamp_ns,tag_id,region,range_m,branch_angle_deg,camera_error_m"
                 + (",kind,corner_std_px" if pnp else ""))
    for e in events:
        lines.append(f"{e.stamp_ns},{e.tag_id},{e.region_index},{e.range_m:.4f},"
                     f"{e.branch_angle_deg:.3f},{e.camera_error_m:.4f}"
                     + (f",{e.kind},{e.corner_std_px:.3f}" if pnp else ""))
    atomic_write_text(path, "\n".join(lines) + "\n")
