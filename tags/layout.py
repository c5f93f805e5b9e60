"""Tag layouts: which tags exist, their size and their pose in map (world.yaml `tags:`)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tags.frames import pose3_from_tq, pose3_to_tq, tag_corners_in_tag_frame
from tags.types import FloatArray, Pose3
from tags.yamlio import Fields, listed, load_yaml

__all__ = ["TagLayout", "TagSpec", "layout_from_fields", "layout_to_yaml", "load_tag_layout"]

SUPPORTED_FAMILIES = ("tag36h11", "tag25h9", "tag16h5", "DICT_5X5_1000", "DICT_4X4_50")


@dataclass(frozen=True)
class TagSpec:
    """One tag of a layout.

    Attributes:
        tag_id: the family id.
        size_m: side of the black square, m.
        T_map_tag: pose of the tag frame in map.
        covariance: optional 6x6 pose covariance (surveyed layouts), gtsam tangent order.
    """

    tag_id: int
    size_m: float
    T_map_tag: Pose3
    covariance: FloatArray | None = None

    def corners_map(self) -> FloatArray:
        """Return the 4 corners (4x3) in map, official order (TL, TR, BR, BL)."""
        local = tag_corners_in_tag_frame(self.size_m)
        return np.array([self.T_map_tag.transformFrom(p) for p in local])


@dataclass(frozen=True)
class TagLayout:
    """A set of tags of one family, keyed by id."""

    family: str
    tags: Mapping[int, TagSpec]

    def __contains__(self, tag_id: object) -> bool:
        return tag_id in self.tags

    def __iter__(self) -> Iterator[TagSpec]:
        return iter(self.tags.values())

    def __len__(self) -> int:
        return len(self.tags)

    def get(self, tag_id: int) -> TagSpec | None:
        """Return the tag with this id, or None if the layout has none."""
        return self.tags.get(tag_id)


def layout_from_fields(fields: Fields) -> TagLayout:
    """Read `tag_family` and `tags:` from an already loaded world.yaml."""
    family = fields.string("tag_family", "tag36h11")
    from tags.family import APRILTAG_FAMILIES

    if family not in APRILTAG_FAMILIES and not family.startswith("DICT_"):
        raise fields.error("tag_family", f"unknown family {family!r} (known: "
                           f"{', '.join(APRILTAG_FAMILIES)} or an OpenCV DICT_* name)")
    raw = fields.raw("tags")
    if not isinstance(raw, list) or not raw:
        raise fields.error("tags", "expected a non-empty list of {id, size, position, "
                           f"orientation}}, got {str(raw)[:60]!r}")
    specs: dict[int, TagSpec] = {}
    for index, item in enumerate(raw):
        tag = Fields(item, fields.path, f"tags[{index}]")
        tag_id = tag.integer("id", lo=0)
        if tag_id in specs:
            raise tag.error("id", f"duplicate tag id {tag_id}")
        quat = tag.vector("orientation", 4)
        if abs(float(np.linalg.norm(quat)) - 1.0) > 1e-3:
            raise tag.error("orientation", "must be a unit quaternion [qx, qy, qz, qw], got "
                            f"{listed(quat)} (norm {float(np.linalg.norm(quat)):g})")
        cov = None
        if tag.has("covariance"):
            cov = tag.vector("covariance", 36).reshape(6, 6)
        specs[tag_id] = TagSpec(
            tag_id=tag_id,
            size_m=tag.number("size", positive=True, hi=10.0),
            T_map_tag=pose3_from_tq(tag.vector("position", 3), quat),
            covariance=cov,
        )
    return TagLayout(family=family, tags=specs)


def load_tag_layout(path: str | Path) -> TagLayout:
    """Load the tag layout from a world.yaml.

    Raises:
        ConfigError: naming the file and field.
    """
    return layout_from_fields(Fields(load_yaml(path), path))


def layout_to_yaml(layout: TagLayout) -> dict[str, Any]:
    """Return `{tag_family, tags}` as world.yaml writes them."""
    tags = []
    for spec in sorted(layout, key=lambda s: s.tag_id):
        t, q = pose3_to_tq(spec.T_map_tag)
        item: dict[str, Any] = {
            "id": spec.tag_id,
            "size": float(spec.size_m),
            "position": [round(float(v), 6) for v in t],
            "orientation": [round(float(v), 9) for v in q],
        }
        if spec.covariance is not None:
            item["covariance"] = [float(v) for v in np.asarray(spec.covariance).reshape(-1)]
        tags.append(item)
    return {"tag_family": layout.family, "tags": tags}
