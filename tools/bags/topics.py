"""Find the topic for each stream kind from the message types a bag holds.

Rules (the functional core of discovery; `BagSource` calls `resolve_topics`):

1. An explicit override `{kind: topic}` wins. The topic must exist and carry a type the
   kind accepts (`ACCEPTED_TYPES`), else `BagError` naming the topics the bag has.
2. Without an override, the candidates are the topics whose type is in `DISCOVERED_TYPES`
   for the kind. None: the kind is absent. One: it is used. Several: `BagError` listing
   them and the override that picks one. Two exceptions:
   - tf reads every tf topic (`/tf` and `/tf_static` together); static means the topic
     name ends in `tf_static`.
   - camera_info with several candidates takes the one whose namespace contains the
     chosen image topic (`/cam/camera_info` for `/cam/image_raw/compressed`), if unique.
3. Truth discovers only geometry_msgs/PoseStamped, and not under `/mavros/`: those are
   the autopilot's own estimate, setpoints or vision input, never external truth. An
   override may name any PoseStamped, nav_msgs/Odometry or PoseWithCovarianceStamped
   topic (TagSLAM's reference.bag odometry, say).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

from tools.bags.msgdefs import ALVAR_MARKERS, APRILTAG_ARRAY
from tools.bags.records import TopicKind
from tools.errors import BagError

__all__ = [
    "ACCEPTED_TYPES",
    "DEFAULT_KINDS",
    "DISCOVERED_TYPES",
    "describe_topics",
    "kind_of_type",
    "odometry_candidates",
    "resolve_topics",
]

IMAGE_RAW = "sensor_msgs/msg/Image"
IMAGE_COMPRESSED = "sensor_msgs/msg/CompressedImage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
_AUTOPILOT_NAMESPACE = "/mavros/"

DISCOVERED_TYPES: Mapping[TopicKind, tuple[str, ...]] = {
    TopicKind.IMAGE: (IMAGE_RAW, IMAGE_COMPRESSED),
    TopicKind.CAMERA_INFO: ("sensor_msgs/msg/CameraInfo",),
    TopicKind.IMU: ("sensor_msgs/msg/Imu",),
    TopicKind.GPS: ("sensor_msgs/msg/NavSatFix",),
    TopicKind.TRUTH: (POSE_STAMPED,),
    TopicKind.TF: TF_TYPES,
    # Old Indigo-era bags carry the markers under the package name ar_track_alvar.
    TopicKind.TAGS: (ALVAR_MARKERS, "ar_track_alvar/msg/AlvarMarkers", APRILTAG_ARRAY),
    TopicKind.ESTIMATE: (ODOMETRY, POSE_COV_STAMPED),
    TopicKind.PATH: ("nav_msgs/msg/Path",),
    # Listed after ESTIMATE so that inventories keep calling Odometry topics `estimate`;
    # read as an input only when asked for (see `odometry_candidates`).
    TopicKind.ODOMETRY: (ODOMETRY,),
}
"""Message types that make a topic a candidate for a kind when no override is given."""

ACCEPTED_TYPES: Mapping[TopicKind, tuple[str, ...]] = {
    **DISCOVERED_TYPES,
    TopicKind.TRUTH: (POSE_STAMPED, POSE_COV_STAMPED, ODOMETRY),
}
"""Message types an explicit override may name for a kind."""

DEFAULT_KINDS: tuple[TopicKind, ...] = (
    TopicKind.IMAGE,
    TopicKind.CAMERA_INFO,
    TopicKind.IMU,
    TopicKind.GPS,
    TopicKind.TRUTH,
    TopicKind.TF,
    TopicKind.TAGS,
)
"""The sensor kinds read when the caller does not name any (not replay outputs)."""


def describe_topics(topic_types: Mapping[str, str]) -> str:
    """Return `topic (type), ...` for an error message, or `no topics`.

    Args:
        topic_types: topic name -> message type.
    """
    if not topic_types:
        return "no topics"
    return ", ".join(f"{topic} ({msgtype})" for topic, msgtype in sorted(topic_types.items()))


def kind_of_type(msgtype: str) -> TopicKind | None:
    """Return the kind a message type is discovered as, or None if berth reads it not.

    Args:
        msgtype: a type in rosbags' `pkg/msg/Type` form.
    """
    return next((kind for kind, types in DISCOVERED_TYPES.items() if msgtype in types), None)


def odometry_candidates(topic_types: Mapping[str, str]) -> list[str]:
    """Return the nav_msgs/Odometry topics that may be an odometry input, sorted.

    berth's own outputs (`/berth/...`) and the autopilot's fused estimate (`/mavros/`)
    are estimates, not inputs to fuse again.

    Args:
        topic_types: topic name -> message type.
    """
    return sorted(t for t, m in topic_types.items() if m == ODOMETRY
                  and not t.startswith((_AUTOPILOT_NAMESPACE, "/berth/")))


def _namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0]


def resolve_topics(
    topic_types: Mapping[str, str],
    kinds: Collection[TopicKind] = DEFAULT_KINDS,
    overrides: Mapping[TopicKind | str, str] | None = None,
    required: Collection[TopicKind] = (),
    *,
    where: str = "bag",
) -> dict[TopicKind, tuple[str, ...]]:
    """Choose the topic(s) to read for each kind.

    Args:
        topic_types: every topic the bag(s) hold -> its message type.
        kinds: the kinds to resolve; others are ignored even if ambiguous.
        overrides: explicit topic per kind (key a `TopicKind` or its value, e.g. "imu");
            an override also adds its kind to `kinds`.
        required: kinds that must resolve to a topic.
        where: how to name the bag(s) in error messages (a path or paths).

    Returns:
        kind -> chosen topics (one, except tf), only for kinds that resolved.

    Raises:
        BagError: an override names a missing topic or a topic of the wrong type, an
            override key is no kind, a kind is ambiguous, or a required kind is absent.
    """
    chosen_overrides: dict[TopicKind, str] = {}
    for key, topic in (overrides or {}).items():
        try:
            kind = TopicKind(key)
        except ValueError as err:
            known = ", ".join(k.value for k in TopicKind)
            raise BagError(f"{where}: unknown topic kind {key!r} (kinds: {known})") from err
        chosen_overrides[kind] = topic

    # Enum order resolves image before camera_info, which the namespace rule needs.
    asked = {*kinds, *chosen_overrides, *required}
    wanted = [kind for kind in TopicKind if kind in asked]
    resolved: dict[TopicKind, tuple[str, ...]] = {}
    for kind in wanted:
        if kind in chosen_overrides:
            topic = chosen_overrides[kind]
            if topic not in topic_types:
                raise BagError(
                    f"{where}: no topic {topic!r} for {kind.value}; "
                    f"the bag has {describe_topics(topic_types)}"
                )
            if topic_types[topic] not in ACCEPTED_TYPES[kind]:
                raise BagError(
                    f"{where}: topic {topic!r} is {topic_types[topic]}, not a {kind.value} "
                    f"type ({', '.join(ACCEPTED_TYPES[kind])})"
                )
            resolved[kind] = (topic,)
            continue
        candidates = sorted(t for t, m in topic_types.items() if m in DISCOVERED_TYPES[kind])
        if kind is TopicKind.TRUTH:
            candidates = [t for t in candidates if not t.startswith(_AUTOPILOT_NAMESPACE)]
        if kind is TopicKind.ODOMETRY:
            candidates = odometry_candidates(topic_types)
        if kind is TopicKind.TF or len(candidates) == 1:
            if candidates:
                resolved[kind] = tuple(candidates)
            continue
        if not candidates:
            continue
        if kind is TopicKind.CAMERA_INFO and TopicKind.IMAGE in resolved:
            image_topic = resolved[TopicKind.IMAGE][0]
            near = [c for c in candidates if image_topic.startswith(_namespace(c) + "/")]
            if len(near) == 1:
                resolved[kind] = (near[0],)
                continue
        raise BagError(
            f"{where}: {len(candidates)} {kind.value} topics "
            f"({', '.join(candidates)}); choose one with the {kind.value!r} topic override"
        )

    if missing := [k for k in required if k not in resolved]:
        names = ", ".join(k.value for k in missing)
        raise BagError(f"{where}: no {names} topic; the bag has {describe_topics(topic_types)}")
    return resolved
