"""Which sensors a replay fuses (`--fuse`), and the GNSS origin and odometry topic it uses.

Default: everything the recording has. Tags define map when they are fused; without
them the start pose does (IMU attitude, first fix or the origin), the IMU driver's own
orientation is fused as an absolute attitude, and keyframes come from the sensor stream.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from slam.config import GpsOrigin
from tags.types import GpsFix
from tags.yamlio import Fields, load_yaml
from tools.bags import BagSource, TopicKind, inventory
from tools.bags.topics import odometry_candidates
from tools.errors import ToolError

__all__ = [
    "Fusion",
    "Sensor",
    "check_tag_source",
    "choose_fusion",
    "choose_fusion_for",
    "gps_origin_for",
    "odometry_topic",
    "own_world",
    "parse_fuse",
]

_LOG = logging.getLogger(__name__)

# Keyframe period when no camera makes keyframes, s.
KEYFRAME_EVERY_S = 0.1


class Sensor(str, enum.Enum):
    """What `--fuse` can name."""

    TAGS = "tags"
    IMU = "imu"
    ODOM = "odom"
    GPS = "gps"


def parse_fuse(text: str | None) -> frozenset[Sensor] | None:
    """Parse `--fuse odom,gps,imu,tags` (None or empty: everything present).

    Raises:
        ToolError: naming an unknown sensor.
    """
    if not text:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    try:
        return frozenset(Sensor(n) for n in names)
    except ValueError as exc:
        raise ToolError(f"--fuse: unknown sensor in {text!r}; choose from "
                        f"{', '.join(s.value for s in Sensor)}") from exc


def odometry_topic(bags: Sequence[Path], overrides: Mapping[str, str], wanted: bool) -> bool:
    """Return whether to read an odometry topic (one candidate, or an override).

    Several candidates without an override are an error only when odometry was asked
    for by name; otherwise odometry is left out (a bag may carry other estimates).

    Raises:
        ToolError: odometry was asked for and the bag has none, or several.
    """
    if TopicKind.ODOMETRY.value in overrides:
        return True
    candidates = odometry_candidates(inventory(list(bags)).topic_types())
    if len(candidates) == 1:
        return True
    if wanted:
        if not candidates:
            raise ToolError("--fuse odom: the bag has no nav_msgs/Odometry topic")
        raise ToolError(f"--fuse odom: {len(candidates)} odometry topics "
                        f"({', '.join(candidates)}); choose one with --topic odom=/topic")
    if candidates:
        _LOG.warning("odometry not fused: %d candidate topics (%s); choose one with "
                     "--topic odom=/topic", len(candidates), ", ".join(candidates))
    return False


@dataclass(frozen=True)
class Fusion:
    """What a replay fuses, resolved against what the recording has."""

    sensors: frozenset[Sensor]

    @property
    def tags(self) -> bool:
        """Whether tags define map."""
        return Sensor.TAGS in self.sensors

    def has(self, sensor: Sensor) -> bool:
        """Return whether a sensor is fused."""
        return sensor in self.sensors


def choose_fusion(requested: frozenset[Sensor] | None, present: Collection[Sensor],
                  where: str) -> Fusion:
    """Resolve `--fuse` against the sensors the recording has.

    Raises:
        ToolError: a requested sensor is absent, or nothing is left to fuse.
    """
    if requested is None:
        chosen = frozenset(present)
    else:
        missing = sorted(s.value for s in requested if s not in present)
        if missing:
            raise ToolError(f"{where}: --fuse {', '.join(missing)}: not in the recording "
                            f"(it has {', '.join(sorted(s.value for s in present)) or 'none'})")
        chosen = requested
    if not chosen:
        raise ToolError(f"{where}: nothing to fuse (no tags, IMU, odometry or GPS)")
    return Fusion(chosen)


def _world_origin(world: Path | None) -> GpsOrigin | None:
    if world is None or not world.exists():
        return None
    fields = Fields(load_yaml(world), world)
    if not fields.has("origin"):
        return None
    origin = fields.sub("origin")
    return GpsOrigin(
        latitude_deg=origin.number("latitude", lo=-90, hi=90),
        longitude_deg=origin.number("longitude", lo=-180, hi=180),
        altitude_m=origin.number("altitude", 0.0),
        map_x_bearing_deg=origin.number("map_x_bearing", 90.0))


def gps_origin_for(source: BagSource, world: Path | None, tags: bool) -> tuple[GpsOrigin | None,
                                                                              str]:
    """Return map's origin on the earth for GNSS fusion, and where it came from.

    world.yaml's `origin` when the world file has one; else, without tags, the first
    fix (map is then ENU about it: +x east, bearing 90 deg); else None (the tags' map
    cannot be tied to the earth, so fixes are not fused).

    Args:
        source: the bag (read for its first fix only).
        world: the world.yaml in use (None or missing: no world origin).
        tags: whether tags define map.
    """
    origin = _world_origin(world)
    if origin is not None:
        return origin, f"{world}:origin"
    if tags:
        return None, ""
    for item in source.records(only=(TopicKind.GPS,)):
        fix = item.record
        if isinstance(fix, GpsFix):
            return (GpsOrigin(fix.latitude_deg, fix.longitude_deg, fix.altitude_m, 90.0),
                    f"first fix at {item.stamp_ns * 1e-9:.3f} s")
    return None, ""


def choose_fusion_for(source: BagSource, requested: frozenset[Sensor] | None, use_imu: bool,
                      where: str) -> Fusion:
    """Resolve `--fuse` against the topics a bag source found (`--no-imu` drops the IMU).

    Raises:
        ToolError: a requested sensor is absent, or nothing is left to fuse.
    """
    present = {sensor for sensor, kind in ((Sensor.IMU, TopicKind.IMU),
                                           (Sensor.ODOM, TopicKind.ODOMETRY),
                                           (Sensor.GPS, TopicKind.GPS))
               if source.topic(kind) is not None}
    if source.topic(TopicKind.TAGS) is not None or source.topic(TopicKind.IMAGE) is not None:
        present.add(Sensor.TAGS)
    if not use_imu:
        present.discard(Sensor.IMU)
        requested = None if requested is None else requested - {Sensor.IMU}
    return choose_fusion(requested, present, where)


def check_tag_source(source: BagSource, bag: Path, use_precomputed: bool) -> None:
    """Check that the bag has the tag source replay will use.

    Raises:
        ToolError: no images and no detections, or not the kind asked for.
    """
    has_tags = source.topic(TopicKind.TAGS) is not None
    has_images = source.topic(TopicKind.IMAGE) is not None
    if not has_tags and not has_images:
        raise ToolError(f"{bag}: no image topic and no tag detections to replay "
                        f"(topics: {', '.join(source.inventory.topic_types()) or 'none'})")
    if use_precomputed and not has_tags:
        raise ToolError(f"{bag}: no precomputed tag detections (apriltag_msgs or "
                        "ar_track_alvar_msgs) in the bag")
    if not use_precomputed and not has_images:
        raise ToolError(f"{bag}: no image topic to detect tags in")


def own_world(explicit: Path | None, world_path: Path, bag: Path) -> Path | None:
    """Return the world file that may tie map to the earth: chosen, or beside the bag.

    The datasets/pool fallback belongs to another place, so it never sets a GPS origin.
    """
    if explicit is not None:
        return explicit
    return world_path if world_path.parent == (bag if bag.is_dir() else bag.parent) else None
