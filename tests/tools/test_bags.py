"""Reading real bags, topic discovery and the errors for broken input (tools.bags)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tags.types import CameraInfo, ImageFrame, ImuSample, TagDetections, TruthPose
from tools.bags import (
    BagSource,
    BagWriter,
    ImageDecodeError,
    TopicKind,
    decode_image,
    inventory,
)
from tools.bags.images import decode_raw_image
from tools.bags.topics import resolve_topics
from tools.errors import BagError

ROBOT_LOCALIZATION = "robot_localization/test2.bag"
ARUCO = "fiducials/aruco_images.bag"
TAGSLAM_16 = "tagslam_test/test_16"


def _single_line_naming(err: BagError, path: Path) -> None:
    text = str(err)
    assert "\n" not in text
    assert path.name in text
    assert err.__cause__ is not None


def test_robot_localization_imu_reads_3061_samples_at_50_hz_in_base_link(realdata: Path) -> None:
    source = BagSource(realdata / ROBOT_LOCALIZATION)
    assert source.topics == {TopicKind.IMU: ("/imu/data",)}
    items = list(source)
    assert len(items) == 3061
    assert {item.frame_id for item in items} == {"base_link"}
    assert all(isinstance(item.record, ImuSample) for item in items)
    stamps = np.array([item.stamp_ns for item in items])
    assert np.all(np.diff(stamps) > 0)
    assert np.median(np.diff(stamps)) * 1e-9 == pytest.approx(0.02, abs=1e-3)
    # At rest-ish on a ground robot, specific force is about +g up.
    accel = np.array([item.record.accel_mps2 for item in items])  # type: ignore[union-attr]
    assert np.median(accel[:, 2]) == pytest.approx(9.8, abs=0.3)
    assert source.stats["read:/imu/data"] == 3061
    assert source.stats["yielded:/imu/data"] == 3061


def test_inventory_lists_topics_types_counts_and_duration(realdata: Path) -> None:
    info = inventory(realdata / ROBOT_LOCALIZATION)
    assert info.topic_types() == {
        "/imu/data": "sensor_msgs/msg/Imu",
        "/jackal_velocity_controller/odom": "nav_msgs/msg/Odometry",
    }
    assert [t.count for t in info.topics] == [3061, 3060]
    assert info.message_count == 6121
    assert info.duration_s == pytest.approx(61.2, abs=0.05)
    assert "/imu/data" in info.describe()
    assert info.as_dict()["topics"][0] == {
        "topic": "/imu/data", "type": "sensor_msgs/msg/Imu", "count": 3061, "kind": "imu",
    }
    # Wheel odometry is read only when asked for as an estimate.
    assert [t.kind for t in info.topics] == [TopicKind.IMU, TopicKind.ESTIMATE]


def test_aruco_bag_compressed_image_decodes_to_1280x960_bgr(realdata: Path) -> None:
    source = BagSource(realdata / ARUCO, kinds=[TopicKind.IMAGE])
    (item,) = list(source)
    frame = item.record
    assert isinstance(frame, ImageFrame)
    assert frame.image is None and frame.encoded is not None
    assert frame.frame_id == "raspicam"
    pixels = decode_image(frame, topic=item.topic)
    assert pixels.shape == (960, 1280, 3)
    assert pixels.dtype == np.uint8
    # Straight-to-mono decoding (what detection uses) matches converting the colour image.
    mono = decode_image(frame, topic=item.topic, grayscale=True)
    assert mono.shape == (960, 1280)
    converted = cv2.cvtColor(pixels, cv2.COLOR_BGR2GRAY).astype(int)
    assert np.mean(np.abs(mono.astype(int) - converted)) < 1.0


def test_aruco_bag_late_image_keeps_its_header_stamp_and_sorts_first(realdata: Path) -> None:
    # The raspicam JPEG was recorded 1.24 s after its exposure, after 7 camera_infos.
    items = list(BagSource(realdata / ARUCO))
    assert [item.kind for item in items[:2]] == [TopicKind.IMAGE, TopicKind.CAMERA_INFO]
    assert items[0].stamp_ns == 1491682360_314066469
    assert [item.stamp_ns for item in items] == sorted(item.stamp_ns for item in items)


def test_aruco_bag_camera_info_is_plumb_bob_with_the_recorded_intrinsics(realdata: Path) -> None:
    source = BagSource(realdata / ARUCO)
    info = source.first_camera_info()
    assert isinstance(info, CameraInfo)
    assert (info.width, info.height, info.distortion_model) == (1280, 960, "plumb_bob")
    # The bag's own calibration; the MANIFEST's K (fx 1006.13) belongs to the PNG photo.
    np.testing.assert_allclose(
        info.K,
        [[1014.3431, 0.0, 637.24637], [0.0, 1011.6937, 469.56638], [0.0, 0.0, 1.0]],
        atol=1e-3,
    )
    assert info.D.shape == (5,)
    assert sum(item.kind is TopicKind.CAMERA_INFO for item in source) == 15


def test_tagslam_detections_read_297_frames_of_four_corners_with_ids(realdata: Path) -> None:
    source = BagSource(realdata / TAGSLAM_16 / "tag_detections.bag", required=[TopicKind.TAGS])
    frames = [item.record for item in source]
    assert len(frames) == 297
    assert all(isinstance(frame, TagDetections) for frame in frames)
    detections = [tag for frame in frames for tag in frame.corners]  # type: ignore[union-attr]
    assert detections
    assert all(tag.corners_px.shape == (4, 2) for tag in detections)
    assert {tag.tag_id for tag in detections} <= {0, 1, 2, 3, 4}
    assert len({tag.tag_id for tag in detections}) == 5
    first = frames[0].corners[0]  # type: ignore[union-attr]
    # The message's first corner (BL) is berth's last, 0.5 px back in OpenCV's convention.
    np.testing.assert_allclose(first.corners_px[3], [525.564208984375, 391.67669677734375])
    assert first.family == "mit"


def test_tagslam_reference_odometry_reads_as_truth_through_an_override(realdata: Path) -> None:
    source = BagSource(
        realdata / TAGSLAM_16 / "reference.bag",
        topics={"truth": "/tagslam/odom/body_cam_rig"},
        kinds=[TopicKind.TRUTH],
    )
    poses = [item.record for item in source]
    assert len(poses) == 297
    assert all(isinstance(pose, TruthPose) for pose in poses)


def test_old_tf_tfmessage_reads_as_transforms(realdata: Path) -> None:
    source = BagSource(realdata / TAGSLAM_16 / "reference.bag", kinds=[TopicKind.TF])
    items = list(source)
    assert items and all(item.kind is TopicKind.TF for item in items)
    assert {item.record.parent_frame for item in items} >= {"map"}  # type: ignore[union-attr]


@pytest.mark.parametrize("keep_fraction", [0.0, 0.00001, 0.01])
def test_bag_cut_before_its_first_message_raises_a_one_line_bag_error_naming_the_file(
    realdata: Path, tmp_path: Path, keep_fraction: float
) -> None:
    data = (realdata / ROBOT_LOCALIZATION).read_bytes()
    cut = tmp_path / "cut_test2.bag"
    cut.write_bytes(data[: int(len(data) * keep_fraction)])
    with pytest.raises(BagError) as caught:
        BagSource(cut)
    _single_line_naming(caught.value, cut)


@pytest.mark.parametrize("keep_fraction", [0.5, 0.999])
def test_truncated_real_bag_reads_up_to_its_last_complete_message(
    realdata: Path, tmp_path: Path, keep_fraction: float
) -> None:
    whole = sum(1 for _ in BagSource(realdata / ROBOT_LOCALIZATION))
    data = (realdata / ROBOT_LOCALIZATION).read_bytes()
    cut = tmp_path / "cut_test2.bag"
    cut.write_bytes(data[: int(len(data) * keep_fraction)])
    count = sum(1 for _ in BagSource(cut))
    # test2's chunks are compressed: a cut chunk is lost whole; at 99.9 % only the index is.
    assert 0.9 * keep_fraction * whole <= count <= whole


def test_corrupt_chunk_raises_a_bag_error_naming_the_file_while_reading(
    realdata: Path, tmp_path: Path
) -> None:
    data = bytearray((realdata / ROBOT_LOCALIZATION).read_bytes())
    data[200_000:200_400] = b"\xff" * 400
    broken = tmp_path / "broken_test2.bag"
    broken.write_bytes(bytes(data))
    source = BagSource(broken)  # the index at the end is intact
    with pytest.raises(BagError) as caught:
        list(source)
    _single_line_naming(caught.value, broken)
    assert "bag time" in str(caught.value)


@pytest.mark.parametrize("name", ["garbage.bag", "garbage.mcap", "garbage.db3", "notes.txt"])
def test_garbage_file_raises_a_one_line_bag_error_naming_the_file(
    tmp_path: Path, name: str
) -> None:
    garbage = tmp_path / name
    garbage.write_bytes(b"this is not a bag\n" * 64)
    with pytest.raises(BagError) as caught:
        inventory(garbage)
    _single_line_naming(caught.value, garbage)


def test_missing_file_raises_a_bag_error_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.bag"
    with pytest.raises(BagError) as caught:
        BagSource(missing)
    _single_line_naming(caught.value, missing)


def test_missing_required_topic_lists_the_topics_the_bag_has(realdata: Path) -> None:
    with pytest.raises(BagError) as caught:
        BagSource(realdata / ROBOT_LOCALIZATION, required=[TopicKind.IMAGE])
    text = str(caught.value)
    assert "no image topic" in text
    assert "/imu/data (sensor_msgs/msg/Imu)" in text
    assert "/jackal_velocity_controller/odom (nav_msgs/msg/Odometry)" in text


def test_override_naming_a_missing_topic_lists_the_topics_the_bag_has(realdata: Path) -> None:
    with pytest.raises(BagError, match=r"no topic '/mavros/imu/data'.*/imu/data"):
        BagSource(realdata / ROBOT_LOCALIZATION, topics={"imu": "/mavros/imu/data"})


def test_override_naming_a_topic_of_the_wrong_type_is_rejected(realdata: Path) -> None:
    with pytest.raises(BagError, match="nav_msgs/msg/Odometry, not a imu type"):
        BagSource(
            realdata / ROBOT_LOCALIZATION, topics={"imu": "/jackal_velocity_controller/odom"}
        )


def test_unknown_override_kind_is_rejected(realdata: Path) -> None:
    with pytest.raises(BagError, match="unknown topic kind 'lidar'"):
        BagSource(realdata / ROBOT_LOCALIZATION, topics={"lidar": "/imu/data"})


def test_two_imu_topics_are_ambiguous_until_an_override_picks_one(tmp_path: Path) -> None:
    bag = tmp_path / "two_imus.bag"
    with BagWriter(bag) as writer:
        for topic in ("/mavros/imu/data", "/vectornav/imu"):
            writer.write_imu(topic, ImuSample(10**9, np.zeros(3), np.zeros(3)), "imu")
    with pytest.raises(BagError) as caught:
        BagSource(bag)
    text = str(caught.value)
    assert "\n" not in text
    assert "2 imu topics (/mavros/imu/data, /vectornav/imu)" in text
    assert "'imu' topic override" in text
    source = BagSource(bag, topics={TopicKind.IMU: "/vectornav/imu"})
    assert [item.topic for item in source] == ["/vectornav/imu"]
    # Ambiguity in a kind nobody asked for is no error.
    assert BagSource(bag, kinds=[TopicKind.IMAGE]).topics == {}


def test_camera_info_beside_the_chosen_image_topic_is_picked() -> None:
    topic_types = {
        "/cam_left/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
        "/cam_left/camera_info": "sensor_msgs/msg/CameraInfo",
        "/cam_right/camera_info": "sensor_msgs/msg/CameraInfo",
    }
    resolved = resolve_topics(topic_types, [TopicKind.CAMERA_INFO, TopicKind.IMAGE])
    assert resolved[TopicKind.CAMERA_INFO] == ("/cam_left/camera_info",)


def test_undecodable_jpeg_raises_an_image_error_naming_topic_and_time(
    realdata: Path,
) -> None:
    (item,) = list(BagSource(realdata / ARUCO, kinds=[TopicKind.IMAGE]))
    frame = item.record
    assert isinstance(frame, ImageFrame) and frame.encoded is not None
    broken = ImageFrame(frame.stamp_ns, None, frame.encoded[:200], frame.frame_id)
    with pytest.raises(ImageDecodeError) as caught:
        decode_image(broken, topic=item.topic)
    text = str(caught.value)
    assert "/raspicam_node/image/compressed" in text
    assert "1491682360.314066" in text
    assert isinstance(caught.value, BagError)


def test_raw_image_rows_with_padding_and_big_endian_mono16_decode() -> None:
    pixels = np.arange(12, dtype=">u2").reshape(3, 4)
    rows = [row.tobytes() + b"\x00\x00" for row in pixels]  # step 10 for 8 bytes of data
    decoded = decode_raw_image(b"".join(rows), 4, 3, "mono16", 10, is_bigendian=True)
    np.testing.assert_array_equal(decoded, np.arange(12).reshape(3, 4))
    assert decoded.dtype == np.uint16
    rgb = np.array([[[255, 0, 0]]], dtype=np.uint8)
    np.testing.assert_array_equal(decode_raw_image(rgb.tobytes(), 1, 1, "rgb8", 3), [[[0, 0, 255]]])


def test_raw_image_with_unknown_encoding_or_short_data_is_an_image_error() -> None:
    with pytest.raises(ImageDecodeError, match="unsupported encoding 'yuv422'"):
        decode_raw_image(b"\x00" * 8, 2, 2, "yuv422", 4, where="/cam at 1.0 s")
    with pytest.raises(ImageDecodeError, match="cannot hold 4x4 mono8"):
        decode_raw_image(b"\x00" * 8, 4, 4, "mono8", 4, where="/cam at 1.0 s")


def test_ros1_bag_without_the_bag_suffix_reads_like_the_bag(
        realdata: Path, tmp_path: Path) -> None:
    # `rosbag record` leaves an interrupted recording as NAME.bag.active (unindexed).
    active = tmp_path / "test2.bag.active"
    active.write_bytes((realdata / ROBOT_LOCALIZATION).read_bytes())
    expected = inventory(realdata / ROBOT_LOCALIZATION)
    got = inventory(active)
    assert got.message_count == expected.message_count
    assert got.topic_types() == expected.topic_types()


def test_mavros_poses_are_never_taken_for_truth_unless_named() -> None:
    topic_types = {
        "/mavros/local_position/pose": "geometry_msgs/msg/PoseStamped",
        "/mavros/vision_pose/pose": "geometry_msgs/msg/PoseStamped",
        "/drone/boat_pose": "geometry_msgs/msg/PoseStamped",
    }
    assert resolve_topics(topic_types, [TopicKind.TRUTH]) == {
        TopicKind.TRUTH: ("/drone/boat_pose",)
    }
    named = resolve_topics(topic_types, (), {"truth": "/mavros/local_position/pose"})
    assert named == {TopicKind.TRUTH: ("/mavros/local_position/pose",)}
