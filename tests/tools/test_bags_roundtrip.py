"""Write berth records with BagWriter, read them back with BagSource: values must match."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tags.frames import pose2d_to_pose3, pose3_from_tq
from tags.types import (
    CameraInfo,
    GpsFix,
    ImageFrame,
    ImuSample,
    StateEstimate,
    TagCornerDetection,
    TagDetections,
    TagPoseDetection,
    TruthPose,
)
from tools.bags import (
    BagFormat,
    BagRecord,
    BagSource,
    BagWriter,
    StampedPath,
    StampSource,
    TopicKind,
    TransformRecord,
    decode_image,
    inventory,
)
from tools.bags.convert import (
    alvar_stamp_and_frame,
    covariance_gtsam_from_ros,
    covariance_ros_from_gtsam,
)
from tools.bags.msgdefs import writer_typestore
from tools.errors import BagError

T0 = 1_700_000_000_000_000_000
T_BASE_CAM = pose3_from_tq(np.array([0.2, 0.0, 0.1]), np.array([-0.5, 0.5, -0.5, 0.5]))
T_MAP_BASE = pose3_from_tq(
    np.array([1.5, -2.0, 0.05]), np.array([0.0, 0.0, math.sin(0.4), math.cos(0.4)])
)
T_CAM_TAG = pose3_from_tq(np.array([0.1, -0.05, 2.0]), np.array([0.9, 0.1, 0.0, 0.1]))

OUTPUTS = {
    BagFormat.ROS1: "run.bag",
    BagFormat.MCAP: "run.mcap",
    BagFormat.ROS2_DIR: "run_ros2",
    BagFormat.SQLITE3: "run_sqlite3",
}


def _poses_equal(a: object, b: object) -> bool:
    return bool(a.equals(b, 1e-9))  # type: ignore[attr-defined]


def _jpeg() -> bytes:
    pixels = np.zeros((48, 64, 3), dtype=np.uint8)
    pixels[10:30, 20:40] = (0, 128, 255)
    ok, encoded = cv2.imencode(".jpg", pixels)
    assert ok
    return encoded.tobytes()


def _estimate(stamp_ns: int) -> StateEstimate:
    A = np.arange(36, dtype=float).reshape(6, 6) * 1e-3
    return StateEstimate(
        stamp_ns,
        T_MAP_BASE,
        velocity_map_mps=np.array([0.3, -0.1, 0.0]),
        angular_velocity_base_radps=np.array([0.0, 0.01, 0.2]),
        covariance=A @ A.T + np.eye(6) * 1e-4,
    )


def _write_everything(path: Path, bag_format: BagFormat) -> dict[str, object]:
    """Write one message of every type; return what was written, by topic."""
    jpeg = _jpeg()
    info = CameraInfo(
        640, 480, np.array([[500.0, 0, 320], [0, 501.0, 240], [0, 0, 1]]),
        np.array([0.1, -0.2, 0.001, 0.002, 0.0]), "plumb_bob", "csi_cam_0_optical",
    )
    imu = ImuSample(T0 + 1_000, np.array([0.1, -0.2, 9.81]), np.array([0.01, 0.02, -0.03]))
    fix = GpsFix(T0 + 2_000, -33.8688, 151.2093, 12.5, np.diag([4.0, 4.0, 9.0]))
    tags = TagDetections(
        T0 + 5_000,
        corners=(
            TagCornerDetection(
                7, np.array([[10.5, 20.5], [30.5, 20.5], [30.5, 40.5], [10.5, 40.5]]),
                "tag36h11", 1,
            ),
            TagCornerDetection(3, np.array([[1.0, 2.0], [3.0, 2.0], [3.0, 4.0], [1.0, 4.0]])),
        ),
        frame_id="csi_cam_0_optical",
    )
    markers = [TagPoseDetection(4, T_CAM_TAG, 3.0), TagPoseDetection(9, T_MAP_BASE, 0.0)]
    estimate = _estimate(T0 + 7_000)
    path_poses = [(T0 + 8_000, T_MAP_BASE), (T0 + 8_500, T_CAM_TAG)]
    with BagWriter(path, bag_format=bag_format) as bag:
        bag.write_tf_static([("base_link", "csi_cam_0_optical", T_BASE_CAM)])
        bag.write_image_compressed("/cam/image_raw/compressed", T0, jpeg, "csi_cam_0_optical")
        bag.write_camera_info("/cam/camera_info", T0, info)
        bag.write_imu("/imu/data", imu, "imu_link")
        bag.write_navsatfix("/gps/fix", fix, "gps")
        bag.write_pose_stamped("/drone/pose", T0 + 3_000, T_MAP_BASE, "map")
        bag.write_tf(T0 + 4_000, [("map", "base_link", T_MAP_BASE)])
        bag.write_apriltag_detections("/detector/tags", tags)
        bag.write_alvar_markers("/ar_pose_marker", T0 + 6_000, markers, "csi_cam_0_optical")
        bag.write_pose_with_covariance("/berth/pose", estimate)
        bag.write_odometry("/berth/odom", estimate)
        bag.write_path("/berth/path", T0 + 9_000, path_poses)
    return {
        "jpeg": jpeg, "info": info, "imu": imu, "fix": fix, "tags": tags,
        "markers": markers, "estimate": estimate, "path": path_poses,
    }


def _read(path: Path, **overrides: str) -> dict[str, list[BagRecord]]:
    by_topic: dict[str, list[BagRecord]] = {}
    for item in BagSource(path, kinds=list(TopicKind), topics=overrides):
        by_topic.setdefault(item.topic, []).append(item)
    return by_topic


@pytest.mark.parametrize("bag_format", list(OUTPUTS))
def test_every_written_type_reads_back_equal(tmp_path: Path, bag_format: BagFormat) -> None:
    path = tmp_path / OUTPUTS[bag_format]
    written = _write_everything(path, bag_format)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no staging left
    topics = {"tags": "/detector/tags", "estimate": "/berth/odom"}
    got = _read(path, **topics)

    (static,) = got["/tf_static"]
    assert isinstance(static.record, TransformRecord) and static.record.is_static
    assert (static.record.parent_frame, static.record.child_frame) == (
        "base_link", "csi_cam_0_optical",
    )
    assert _poses_equal(static.record.T_parent_child, T_BASE_CAM)

    (image,) = got["/cam/image_raw/compressed"]
    assert isinstance(image.record, ImageFrame)
    assert image.record.encoded == written["jpeg"]
    assert (image.stamp_ns, image.frame_id) == (T0, "csi_cam_0_optical")
    assert decode_image(image.record).shape == (48, 64, 3)

    (info_item,) = got["/cam/camera_info"]
    info, expected_info = info_item.record, written["info"]
    assert isinstance(info, CameraInfo) and isinstance(expected_info, CameraInfo)
    np.testing.assert_array_equal(info.K, expected_info.K)
    np.testing.assert_array_equal(info.D, expected_info.D)
    assert (info.width, info.height, info.distortion_model, info.frame_id) == (
        640, 480, "plumb_bob", "csi_cam_0_optical",
    )

    (imu_item,) = got["/imu/data"]
    imu, expected_imu = imu_item.record, written["imu"]
    assert isinstance(imu, ImuSample) and isinstance(expected_imu, ImuSample)
    assert imu.stamp_ns == expected_imu.stamp_ns and imu_item.frame_id == "imu_link"
    np.testing.assert_array_equal(imu.accel_mps2, expected_imu.accel_mps2)
    np.testing.assert_array_equal(imu.gyro_radps, expected_imu.gyro_radps)

    (fix_item,) = got["/gps/fix"]
    fix, expected_fix = fix_item.record, written["fix"]
    assert isinstance(fix, GpsFix) and isinstance(expected_fix, GpsFix)
    assert (fix.stamp_ns, fix.latitude_deg, fix.longitude_deg, fix.altitude_m) == (
        expected_fix.stamp_ns, expected_fix.latitude_deg, expected_fix.longitude_deg,
        expected_fix.altitude_m,
    )
    np.testing.assert_array_equal(fix.position_covariance_m2, expected_fix.position_covariance_m2)

    (truth,) = got["/drone/pose"]
    assert isinstance(truth.record, TruthPose) and truth.record.stamp_ns == T0 + 3_000
    assert _poses_equal(truth.record.T_map_base, T_MAP_BASE)

    (tf,) = got["/tf"]
    assert isinstance(tf.record, TransformRecord) and not tf.record.is_static
    assert tf.stamp_ns == T0 + 4_000 and _poses_equal(tf.record.T_parent_child, T_MAP_BASE)

    (tags_item,) = got["/detector/tags"]
    tags, expected_tags = tags_item.record, written["tags"]
    assert isinstance(tags, TagDetections) and isinstance(expected_tags, TagDetections)
    assert (tags.stamp_ns, tags.frame_id) == (expected_tags.stamp_ns, expected_tags.frame_id)
    for tag, expected_tag in zip(tags.corners, expected_tags.corners, strict=True):
        assert (tag.tag_id, tag.family, tag.hamming) == (
            expected_tag.tag_id, expected_tag.family, expected_tag.hamming,
        )
        np.testing.assert_array_equal(tag.corners_px, expected_tag.corners_px)

    alvar = BagSource(path, topics={"tags": "/ar_pose_marker"}, kinds=[TopicKind.TAGS])
    (markers_item,) = list(alvar)
    markers = markers_item.record
    assert isinstance(markers, TagDetections) and markers.stamp_ns == T0 + 6_000
    assert markers.frame_id == "csi_cam_0_optical"
    for marker, expected_marker in zip(markers.poses, written["markers"], strict=True):  # type: ignore[call-overload]
        assert marker.tag_id == expected_marker.tag_id
        assert marker.confidence == expected_marker.confidence
        assert _poses_equal(marker.T_cam_tag, expected_marker.T_cam_tag)

    expected_estimate = written["estimate"]
    assert isinstance(expected_estimate, StateEstimate)
    for topic in ("/berth/odom", "/berth/pose"):
        source = BagSource(path, topics={"estimate": topic}, kinds=[TopicKind.ESTIMATE])
        (estimate_item,) = list(source)
        estimate = estimate_item.record
        assert isinstance(estimate, StateEstimate)
        assert estimate.stamp_ns == expected_estimate.stamp_ns
        assert _poses_equal(estimate.T_map_base, expected_estimate.T_map_base)
        np.testing.assert_allclose(estimate.covariance, expected_estimate.covariance, atol=1e-12)
        if topic == "/berth/odom":
            np.testing.assert_allclose(
                estimate.velocity_map_mps, expected_estimate.velocity_map_mps, atol=1e-12
            )
            np.testing.assert_array_equal(
                estimate.angular_velocity_base_radps,
                expected_estimate.angular_velocity_base_radps,
            )
        else:
            assert np.all(np.isnan(estimate.velocity_map_mps))

    (path_item,) = got["/berth/path"]
    path_record = path_item.record
    assert isinstance(path_record, StampedPath) and path_record.frame_id == "map"
    assert path_record.stamp_ns == T0 + 9_000
    for (stamp, pose), (expected_stamp, expected_pose) in zip(
        path_record.poses, written["path"], strict=True  # type: ignore[call-overload]
    ):
        assert stamp == expected_stamp and _poses_equal(pose, expected_pose)


@pytest.mark.parametrize("bag_format", [BagFormat.ROS1, BagFormat.MCAP])
def test_raw_images_round_trip_as_mono8_mono16_and_bgr8(
    tmp_path: Path, bag_format: BagFormat
) -> None:
    rng = np.random.default_rng(7)
    images: dict[str, npt.NDArray[Any]] = {
        "/mono8": rng.integers(0, 256, (5, 7), dtype=np.uint8),
        "/mono16": rng.integers(0, 65536, (5, 7), dtype=np.uint16),
        "/bgr8": rng.integers(0, 256, (5, 7, 3), dtype=np.uint8),
    }
    path = tmp_path / OUTPUTS[bag_format]
    with BagWriter(path) as bag:
        for index, (topic, pixels) in enumerate(images.items()):
            bag.write_image(topic, T0 + index, pixels, "cam")
    for topic, pixels in images.items():
        (item,) = list(BagSource(path, topics={"image": topic}, kinds=[TopicKind.IMAGE]))
        assert isinstance(item.record, ImageFrame)
        decoded = decode_image(item.record)
        assert decoded.dtype == pixels.dtype
        np.testing.assert_array_equal(decoded, pixels)


def test_records_come_out_in_stamp_order_despite_transport_latency(tmp_path: Path) -> None:
    path = tmp_path / "latency.bag"
    jpeg = _jpeg()
    with BagWriter(path) as bag:
        for i in range(100):  # 100 Hz IMU, 1 ms transport
            stamp = T0 + i * 10_000_000
            sample = ImuSample(stamp, np.zeros(3), np.zeros(3))
            bag.write_imu("/imu", sample, "imu", bag_time_ns=stamp + 1_000_000)
        for i in range(10):  # 10 Hz camera, 300 ms transport
            stamp = T0 + i * 100_000_000 + 5_000_000
            bag.write_image_compressed(
                "/cam/compressed", stamp, jpeg, "cam", bag_time_ns=stamp + 300_000_000
            )
    items = list(BagSource(path))
    assert len(items) == 110
    stamps = [item.stamp_ns for item in items]
    assert stamps == sorted(stamps)
    assert items[1].kind is TopicKind.IMAGE  # 5 ms after the first IMU sample
    by_bag_time = list(BagSource(path, stamp_source=StampSource.BAG))
    assert by_bag_time[1].kind is TopicKind.IMU


def test_nan_and_repeated_samples_are_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "dirty.mcap"
    with BagWriter(path) as bag:
        good = [ImuSample(T0 + i * 1000, np.ones(3), np.ones(3)) for i in range(5)]
        for sample in good[:3]:
            bag.write_imu("/imu", sample, "imu")
        bag.write_imu("/imu", ImuSample(T0 + 2500, np.array([np.nan, 0, 9.8]), np.zeros(3)), "imu")
        bag.write_imu("/imu", good[2], "imu", bag_time_ns=T0 + 2600)  # a repeat
        for sample in good[3:]:
            bag.write_imu("/imu", sample, "imu")
        bag.write_navsatfix("/fix", GpsFix(T0, math.nan, 0.0, 0.0, np.eye(3)), "gps")
    source = BagSource(path)
    items = list(source)
    assert [item.stamp_ns for item in items] == [s.stamp_ns for s in good]
    assert source.stats["read:/imu"] == 7
    assert source.stats["nan:/imu"] == 1
    assert source.stats["out_of_order:/imu"] == 1
    assert source.stats["nan:/fix"] == 1
    assert source.stats["yielded:/imu"] == 5


def test_zero_or_far_header_stamps_fall_back_to_bag_time(tmp_path: Path) -> None:
    path = tmp_path / "clocks.bag"
    with BagWriter(path) as bag:
        bag.write_imu("/imu", ImuSample(0, np.ones(3), np.ones(3)), "imu", bag_time_ns=T0)
        boot_clock = ImuSample(12_000_000_000, np.ones(3), np.ones(3))
        bag.write_imu("/imu", boot_clock, "imu", bag_time_ns=T0 + 10_000_000)
    source = BagSource(path)
    assert [item.stamp_ns for item in source] == [T0, T0 + 10_000_000]
    assert source.stats["bag_time:/imu"] == 2
    # Trusting headers blindly puts the boot-clock sample before the first: it is dropped.
    header = BagSource(path, stamp_source=StampSource.HEADER)
    assert [item.stamp_ns for item in header] == [T0]
    assert header.stats["out_of_order:/imu"] == 1


def test_several_bags_merge_into_one_time_ordered_stream(tmp_path: Path) -> None:
    first, second = tmp_path / "a.bag", tmp_path / "b.mcap"
    with BagWriter(first) as bag:
        for i in range(0, 10, 2):
            bag.write_imu("/imu", ImuSample(T0 + i, np.ones(3), np.ones(3)), "imu")
    with BagWriter(second) as bag:
        for i in range(1, 10, 2):
            bag.write_pose_stamped("/drone/pose", T0 + i, T_MAP_BASE, "map")
    items = list(BagSource([first, second]))
    assert [item.stamp_ns - T0 for item in items] == list(range(10))
    assert inventory([first, second]).message_count == 10


def test_writer_leaves_nothing_behind_when_the_block_raises(tmp_path: Path) -> None:
    for bag_format, name in OUTPUTS.items():
        with pytest.raises(RuntimeError), BagWriter(tmp_path / name, bag_format=bag_format) as bag:
            bag.write_imu("/imu", ImuSample(T0, np.ones(3), np.ones(3)), "imu")
            raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_to_overwrite_unless_asked(tmp_path: Path) -> None:
    path = tmp_path / "once.bag"
    with BagWriter(path) as bag:
        bag.write_imu("/imu", ImuSample(T0, np.ones(3), np.ones(3)), "imu")
    with pytest.raises(BagError, match="exists already"):
        BagWriter(path)
    with BagWriter(path, overwrite=True) as bag:
        bag.write_imu("/imu2", ImuSample(T0, np.ones(3), np.ones(3)), "imu")
    assert [t.topic for t in inventory(path).topics] == ["/imu2"]


def test_writing_outside_the_context_raises_a_bag_error(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / "closed.bag")
    with pytest.raises(BagError, match="not open"):
        bag.write_imu("/imu", ImuSample(T0, np.ones(3), np.ones(3)), "imu")


def test_covariance_maps_body_rotation_first_to_parent_translation_first() -> None:
    # Yaw 90 deg: body x is map y, so a body-x position variance is a map-y variance.
    T = pose2d_to_pose3(0.0, 0.0, math.pi / 2)
    body = np.zeros((6, 6))
    body[3, 3] = 4.0  # gtsam order: [rx ry rz x y z]
    body[2, 2] = 0.5  # yaw variance
    ros = covariance_ros_from_gtsam(body, T)
    assert ros[1, 1] == pytest.approx(4.0) and ros[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert ros[5, 5] == pytest.approx(0.5)
    np.testing.assert_allclose(covariance_gtsam_from_ros(ros, T), body, atol=1e-12)
    assert np.all(covariance_ros_from_gtsam(np.full((6, 6), np.nan), T) == 0.0)


def test_alvar_markers_with_an_empty_array_header_take_the_first_marker_stamp() -> None:
    # Pre-0.7 ar_track_alvar published the array header empty; build such a message.
    typestore = writer_typestore(BagFormat.ROS1)
    types = typestore.types
    time_type, header_type = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    stamped = header_type(seq=0, stamp=time_type(sec=5, nanosec=7), frame_id="usb_cam")
    empty = header_type(seq=0, stamp=time_type(sec=0, nanosec=0), frame_id="")
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=1.0),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    marker = types["ar_track_alvar_msgs/msg/AlvarMarker"](
        header=stamped, id=1, confidence=0,
        pose=types["geometry_msgs/msg/PoseStamped"](header=stamped, pose=pose),
    )
    msg = types["ar_track_alvar_msgs/msg/AlvarMarkers"](header=empty, markers=[marker])
    assert alvar_stamp_and_frame(msg) == (5_000_000_007, "usb_cam")


def test_alvar_definition_matches_the_released_md5sum() -> None:
    typestore = writer_typestore(BagFormat.ROS1)
    _, md5 = typestore.generate_msgdef("ar_track_alvar_msgs/msg/AlvarMarkers")
    assert md5 == "943fe17bfb0b4ea7890368d0b25ad0ad"
    _, md5 = typestore.generate_msgdef("apriltag_msgs/msg/ApriltagArrayStamped")
    assert md5 == "179c9ccf1becf89d2541dd94fbd5accd"  # as embedded in the tagslam_test bags


def test_unwritable_values_raise_a_bag_error_naming_the_output(tmp_path: Path) -> None:
    path = tmp_path / "bad_values.mcap"
    with BagWriter(path) as bag:
        with pytest.raises(BagError, match=r"bad_values\.mcap: cannot write .* on /cam"):
            bag.write_image("/cam", T0, np.zeros((4, 4, 2), dtype=np.uint8), "cam")
        with pytest.raises(BagError, match="negative stamp"):
            bag.write_imu("/imu", ImuSample(-1, np.ones(3), np.ones(3)), "imu")
        with pytest.raises(BagError, match="past the last ROS time"):
            bag.write_imu("/imu", ImuSample(3 * 10**18, np.ones(3), np.ones(3)), "imu")
        with pytest.raises(BagError, match="cannot write"):
            bag.write_alvar_markers("/ar", T0, [TagPoseDetection(-1, T_CAM_TAG)], "cam")
        bag.write_imu("/imu", ImuSample(T0, np.ones(3), np.ones(3)), "imu")
    assert inventory(path).message_count == 1


_unit = st.floats(-1.0, 1.0, allow_nan=False)
_quaternions = st.tuples(_unit, _unit, _unit, _unit).filter(
    lambda q: float(np.linalg.norm(q)) > 0.1
)
_translations = st.tuples(*(st.floats(-1e3, 1e3, allow_nan=False),) * 3)


@settings(max_examples=60, deadline=None)
@given(q=_quaternions, t=_translations, seed=st.integers(0, 2**32 - 1))
def test_covariance_conversion_inverts_for_any_pose(
    q: tuple[float, ...], t: tuple[float, ...], seed: int
) -> None:
    T = pose3_from_tq(np.array(t), np.array(q))
    A = np.random.default_rng(seed).normal(size=(6, 6))
    covariance = A @ A.T
    ros = covariance_ros_from_gtsam(covariance, T)
    np.testing.assert_allclose(ros, ros.T, atol=1e-9)
    np.testing.assert_allclose(covariance_gtsam_from_ros(ros, T), covariance, atol=1e-9)


@settings(max_examples=12, deadline=None)
@given(q=_quaternions, t=_translations, stamp_ns=st.integers(0, (2**31 - 1) * 10**9))
def test_any_pose_and_stamp_survive_a_ros1_and_an_mcap_round_trip(
    tmp_path_factory: pytest.TempPathFactory,
    q: tuple[float, ...], t: tuple[float, ...], stamp_ns: int,
) -> None:
    T = pose3_from_tq(np.array(t), np.array(q))
    folder = tmp_path_factory.mktemp("pose")
    for name in ("pose.bag", "pose.mcap"):
        with BagWriter(folder / name) as bag:
            bag.write_pose_stamped("/drone/pose", stamp_ns, T, "map")
        (item,) = list(BagSource(folder / name, stamp_source=StampSource.HEADER))
        assert item.stamp_ns == stamp_ns
        assert isinstance(item.record, TruthPose)
        assert _poses_equal(item.record.T_map_base, T)
