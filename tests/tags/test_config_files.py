"""Config loaders: the shipped defaults load, and bad files fail naming file and field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from control.boat import load_boat
from planning.world import load_world, save_world
from tags.camera_yaml import load_camera_info, save_camera_info
from tags.errors import ConfigError
from tags.layout import load_tag_layout
from tags.rig import load_rig

ROOT = Path(__file__).resolve().parents[2]
POOL = ROOT / "datasets" / "pool"
REALDATA = ROOT / ".." / "shared" / "realdata"


def test_default_world_has_fifteen_tag36h11_tags_facing_into_the_pool() -> None:
    world = load_world(POOL / "world.yaml")
    assert world.tags.family == "tag36h11"
    assert sorted(world.tags.tags) == list(range(15))
    for spec in world.tags:
        normal_map = spec.T_map_tag.rotation().matrix()[:, 2]
        to_pool_centre = np.array([0.75, 0.0, 0.2]) - np.asarray(spec.T_map_tag.translation())
        assert normal_map @ to_pool_centre > 0 or abs(spec.T_map_tag.translation()[1]) < 0.21
        assert world.pool.contains(*spec.T_map_tag.translation()[:2], margin_m=-0.01)


def test_default_boat_is_the_thesis_boat() -> None:
    boat = load_boat(POOL / "boat.yaml")
    assert (boat.mass_kg, boat.izz_kgm2, boat.thruster_separation_m) == (2.2, 0.0978, 0.165)
    assert boat.drag == (4.17, 15.0, 1.0, -0.5, 0.12)
    assert boat.motor.dead_zone == 0.25
    # The bow camera looks forward: optical z along base x.
    R = boat.rig.T_base_cam.rotation().matrix()
    np.testing.assert_allclose(R[:, 2], [1.0, 0.0, 0.0], atol=1e-9)
    assert load_rig(POOL / "boat.yaml").imu.gyro_noise_density == 0.005


def test_world_round_trips_through_yaml(tmp_path: Path) -> None:
    world = load_world(POOL / "world.yaml")
    save_world(tmp_path / "w.yaml", world)
    again = load_world(tmp_path / "w.yaml")
    assert again.pool == world.pool and again.dock == world.dock
    for spec in world.tags:
        other = again.tags.tags[spec.tag_id]
        assert spec.T_map_tag.equals(other.T_map_tag, 1e-6) and spec.size_m == other.size_m


def test_camera_info_round_trips_and_kalibr_camchains_read(tmp_path: Path) -> None:
    info = load_camera_info(POOL / "camera.yaml")
    assert info.distortion_model == "equidistant" and (info.width, info.height) == (1280, 720)
    save_camera_info(tmp_path / "c.yaml", info)
    again = load_camera_info(tmp_path / "c.yaml")
    np.testing.assert_array_equal(again.K, info.K)
    np.testing.assert_array_equal(again.D, info.D)
    kalibr = REALDATA / "tagslam_test" / "test_16" / "cameras.yaml"
    if not kalibr.exists():
        pytest.skip("shared realdata not present")
    cam = load_camera_info(kalibr)
    assert cam.distortion_model == "plumb_bob" and cam.D.size == 5 and cam.K[0, 0] == 1506.9


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("tags: [\n  {id: 1, size: 0.1, position: [0, 0], orientation: [0, 0, 0, 1]}]\n",
         "tags[0].position"),
        ("tags: [{id: 1, size: -1, position: [0, 0, 0], orientation: [0, 0, 0, 1]}]\n",
         "tags[0].size"),
        ("tags: [{id: 1, size: 0.1, position: [0, 0, 0], orientation: [0, 0, 0, 2]}]\n",
         "tags[0].orientation"),
        ("tags: [{id: x, size: 0.1, position: [0, 0, 0], orientation: [0, 0, 0, 1]}]\n",
         "tags[0].id"),
        ("tags: {oops: [1, 2\n", "line"),
        ("tags: []\n", "tags"),
    ],
)
def test_malformed_layouts_name_file_and_field(tmp_path: Path, text: str, field: str) -> None:
    path = tmp_path / "world.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_tag_layout(path)
    message = str(info.value)
    assert str(path) in message and field in message and "\n" not in message


def test_missing_file_and_missing_field_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_boat(tmp_path / "nope.yaml")
    text = (POOL / "boat.yaml").read_text().replace("izz: 0.0978\n", "")
    (tmp_path / "boat.yaml").write_text(text)
    with pytest.raises(ConfigError, match=r"boat.yaml: izz: missing"):
        load_boat(tmp_path / "boat.yaml")
