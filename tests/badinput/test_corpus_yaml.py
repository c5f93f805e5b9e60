"""Bad world, camera and boat YAML files: each is one line naming the file, field and value.

Every case is built at test time from the embedded run's own YAML files (a field removed,
retyped, made NaN or negative, a quaternion broken, the text mangled, the file binary
or latin-1) and fed to the verbs that read it. Each must exit 1 with exactly one
`berth: error:` line naming the file, the field and the bad value, before any output
is created.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.badinput.conftest import RUN_DIR, assert_one_error, run_berth, short_bag

Mutation = Callable[[dict[str, Any]], None]


def _set(path: str, value: Any) -> Mutation:
    """Return a mutation setting the dotted `path` (list items by index) to `value`."""
    def apply(data: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        node: Any = data
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        if value is _DELETE:
            del node[int(last) if isinstance(node, list) else last]
        elif isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return apply


_DELETE = object()
NAN = float("nan")

# (case id, mutation, needles the one error line must hold besides the file name)
WORLD: list[tuple[str, Mutation, tuple[str, ...]]] = [
    ("no-tags", _set("tags", _DELETE), ("tags", "missing")),
    ("tags-not-a-list", _set("tags", "all of them"), ('tags', "got 'all of them'")),
    ("tag-no-size", _set("tags.0.size", _DELETE), ("tags[0].size", "missing")),
    ("tag-no-position", _set("tags.1.position", _DELETE), ('tags[1].position', 'missing')),
    ("tag-no-orientation", _set("tags.2.orientation", _DELETE), ('tags[2].orientation', 'missing')),
    ("tag-no-id", _set("tags.3.id", _DELETE), ('tags[3].id', 'missing')),
    ("tag-size-negative", _set("tags.0.size", -0.08), ('tags[0].size', 'got -0.08')),
    ("tag-size-zero", _set("tags.0.size", 0.0), ('tags[0].size', 'got 0')),
    ("tag-size-nan", _set("tags.0.size", NAN), ('tags[0].size', 'got nan')),
    ("tag-size-text", _set("tags.0.size", "big"), ('tags[0].size', "got 'big'")),
    ("tag-size-huge", _set("tags.0.size", 1e300), ('tags[0].size', 'got 1e+300')),
    ("tag-position-short", _set("tags.0.position", [0.0, 0.0]),
     ('tags[0].position', 'got 2: [0, 0]')),
    ("tag-position-text", _set("tags.0.position", ["a", "b", "c"]),
     ('tags[0].position', "got ['a', 'b', 'c']")),
    ("tag-position-nan", _set("tags.0.position", [NAN, 0.0, 0.1]),
     ('tags[0].position', 'got [nan, 0, 0.1]')),
    ("tag-quaternion-zero", _set("tags.0.orientation", [0.0, 0.0, 0.0, 0.0]),
     ('tags[0].orientation', 'got [0, 0, 0, 0]')),
    ("tag-quaternion-short", _set("tags.0.orientation", [0.5, 0.5, 0.5]),
     ('tags[0].orientation', 'got 3: [0.5, 0.5, 0.5]')),
    ("tag-quaternion-nan", _set("tags.0.orientation", [NAN, 0.5, 0.5, 0.5]),
     ('tags[0].orientation', 'got [nan, 0.5, 0.5, 0.5]')),
    ("tag-quaternion-not-unit", _set("tags.0.orientation", [1.0, 1.0, 1.0, 1.0]),
     ('tags[0].orientation', 'got [1, 1, 1, 1]', 'norm 2')),
    ("tag-id-negative", _set("tags.0.id", -3), ('tags[0].id', 'got -3')),
    ("tag-id-text", _set("tags.0.id", "zero"), ('tags[0].id', "got 'zero'")),
    ("tag-id-duplicate", _set("tags.1.id", 0), ('tags[1].id', 'duplicate tag id 0')),
    ("tag-family-unknown", _set("tag_family", "tag99h99"), ('tag_family', "'tag99h99'")),
]

CAMERA: list[tuple[str, Mutation, tuple[str, ...]]] = [
    ("no-camera-matrix", _set("camera_matrix", _DELETE), ("camera_matrix",)),
    ("no-width", _set("image_width", _DELETE), ("image_width", "missing")),
    ("width-negative", _set("image_width", -1280), ('image_width', 'got -1280')),
    ("width-zero", _set("image_width", 0), ('image_width', 'got 0')),
    ("width-text", _set("image_width", "wide"), ('image_width', "got 'wide'")),
    ("height-float", _set("image_height", 720.5), ('image_height', 'got 720.5')),
    ("fx-negative", _set("camera_matrix.data.0", -458.0), ('camera_matrix', 'fx=-458')),
    ("fy-zero", _set("camera_matrix.data.4", 0.0), ('camera_matrix', 'fy=0')),
    ("fx-nan", _set("camera_matrix.data.0", NAN), ('camera_matrix.data', 'got [nan, 0, 639.5')),
    ("cx-outside", _set("camera_matrix.data.2", 5000.0), ('camera_matrix', 'cx=5000')),
    ("matrix-short", _set("camera_matrix.data", [458.0, 0.0, 639.5]),
     ('camera_matrix.data', 'got 3: [458, 0, 639.5]')),
    ("matrix-text", _set("camera_matrix.data", "identity"),
     ('camera_matrix.data', "got 'identity'")),
    ("distortion-model-unknown", _set("distortion_model", "fisheye9"),
     ('distortion_model', "'fisheye9'")),
    ("distortion-short", _set("distortion_coefficients.data", [0.02]),
     ('distortion_coefficients', 'got 1: [0.02]')),
    ("distortion-nan", _set("distortion_coefficients.data", [NAN, 0.0, 0.0, 0.0]),
     ('distortion_coefficients.data', 'got [nan, 0, 0, 0]')),
]

# The boat's physics are read by the simulators (dock-sim), its rig by replay as well.
BOAT_PHYSICS: list[tuple[str, Mutation, tuple[str, ...]]] = [
    ("no-mass", _set("mass", _DELETE), ("mass", "missing")),
    ("mass-negative", _set("mass", -2.2), ('mass', 'got -2.2')),
    ("mass-zero", _set("mass", 0.0), ('mass', 'got 0')),
    ("mass-nan", _set("mass", NAN), ('mass', 'got nan')),
    ("mass-text", _set("mass", "heavy"), ('mass', "got 'heavy'")),
    ("beam-negative", _set("beam", -0.26), ('beam', 'got -0.26')),
    ("drag-short", _set("drag", [4.17, 15.0]), ('drag', 'got 2: [4.17, 15]')),
    ("drag-nan", _set("drag", [NAN, 15.0, 1.0, -0.5, 0.12]),
     ('drag', 'got [nan, 15, 1, -0.5, 0.12]')),
    ("no-motor", _set("motor", _DELETE), ("motor", "missing")),
    ("motor-max-thrust-negative", _set("motor.max_thrust", -1.5), ('motor.max_thrust', 'got -1.5')),
    ("motor-dead-zone-above-one", _set("motor.dead_zone", 1.5), ('motor.dead_zone', 'got 1.5')),
    ("motor-low-throttle-below-dead-zone", _set("motor.low_throttle", 0.1),
     ('motor.low_throttle', 'got 0.1')),
    ("cg-offset-text", _set("cg_offset", "aft"), ('cg_offset', "got 'aft'")),
]

BOAT: list[tuple[str, Mutation, tuple[str, ...]]] = [
    ("no-T_base_cam", _set("T_base_cam", _DELETE), ("T_base_cam", "missing")),
    ("camera-quaternion-zero", _set("T_base_cam.rotation_xyzw", [0.0, 0.0, 0.0, 0.0]),
     ('T_base_cam.rotation_xyzw', 'got [0, 0, 0, 0]')),
    ("camera-quaternion-nan", _set("T_base_cam.rotation_xyzw", [NAN, 0.5, -0.5, 0.5]),
     ('T_base_cam.rotation_xyzw', 'got [nan, 0.5, -0.5, 0.5]')),
    ("camera-translation-text", _set("T_base_cam.translation", "forward"),
     ('T_base_cam.translation', "got 'forward'")),
    ("imu-noise-negative", _set("imu.gyro_noise_density", -0.005),
     ('imu.gyro_noise_density', 'got -0.005')),
    ("imu-noise-zero", _set("imu.accel_noise_density", 0.0), ('imu.accel_noise_density', 'got 0')),
]

# Text-level damage shared by all three kinds: (case id, bytes from the good text, needles).
TEXT: list[tuple[str, Callable[[bytes], bytes], tuple[str, ...]]] = [
    ("empty", lambda good: b"", ("empty",)),
    ("syntax-error", lambda good: good + b"\nbroken: [1, 2\n",
     ('line {appended}', "got '<stream end>'")),
    ("tab-indent", lambda good: b"key:\n\t- 1\n" + good, ('line 2', "'\\t'")),
    ("binary", lambda good: bytes(range(256)) * 4, ('line 2', 'byte 0x80 at offset 128')),
    ("latin-1", lambda good: "# r\u00e9glage du bassin\n".encode("latin-1") + good,
     ('line 1', 'byte 0xe9 at offset 3')),
    ("top-level-list", lambda good: b"- 1\n- 2\n", ('mapping', "got a list: '[1, 2]'")),
    ("utf-16", lambda good: good.decode().encode("utf-16"), ('line 1', 'byte 0xff at offset 0')),
    # Found by the fuzzer (tests/badinput/fuzz.py): PyYAML raised ValueError or
    # RecursionError, a traceback, for these.
    ("escape-past-unicode", lambda good: good + b'\nnote: "\\U02081255"\n',
     ('line {appended}', 'U02081255')),
    ("impossible-date", lambda good: good + b"\nsurveyed: 2001-02-30\n",
     ('line {appended}', "'2001-02-30'")),
    ("float-tag-on-text", lambda good: good + b"\nscale: !!float abc\n",
     ('line {appended}', "'abc'")),
    ("nested-too-deep", lambda good: good + b"\nx: " + b"[" * 1500 + b"]" * 1500 + b"\n",
     ('line {appended}', 'nested too deeply', "'x: [[[")),
]


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return the first 0.5 s of the embedded run (the YAML is refused before it is read)."""
    return short_bag(tmp_path_factory.mktemp("yaml") / "run.bag", duration_s=0.5)


def _bad_yaml(tmp_path: Path, name: str, mutation: Mutation) -> Path:
    data = yaml.safe_load((RUN_DIR / name).read_text())
    mutation(data)
    path = tmp_path / f"bad_{name}"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _replay(bag: Path, flag: str, bad: Path, out: Path) -> list[str]:
    return ["replay", str(bag), flag, str(bad), "--no-mcap", "--out", str(out)]


def _refused(argv: list[str], bad: Path, out: Path, needles: tuple[str, ...],
             capsys: pytest.CaptureFixture[str]) -> None:
    code, lines = run_berth(argv, capsys)
    assert_one_error(code, lines, str(bad), *needles)
    assert not out.exists(), f"{out} was created"


KINDS = {"world.yaml": ("--world", WORLD), "camera.yaml": ("--camera", CAMERA),
         "boat.yaml": ("--boat", BOAT)}
FIELD_CASES = [pytest.param(name, mutation, needles, id=f"{name}-{case}")
               for name, (_, table) in KINDS.items() for case, mutation, needles in table]


@pytest.mark.parametrize(("name", "mutation", "needles"), FIELD_CASES)
def test_replay_refuses_a_bad_field(name: str, mutation: Mutation, needles: tuple[str, ...],
                                    bag: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    bad = _bad_yaml(tmp_path, name, mutation)
    out = tmp_path / "out"
    _refused(_replay(bag, KINDS[name][0], bad, out), bad, out, needles, capsys)


TEXT_CASES = [pytest.param(name, damage, needles, id=f"{name}-{case}")
              for name in KINDS for case, damage, needles in TEXT]


@pytest.mark.parametrize(("name", "damage", "needles"), TEXT_CASES)
def test_replay_refuses_a_damaged_file(name: str, damage: Callable[[bytes], bytes],
                                       needles: tuple[str, ...], bag: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    good = (RUN_DIR / name).read_bytes()
    bad = tmp_path / f"bad_{name}"
    bad.write_bytes(damage(good))
    out = tmp_path / "out"
    # {appended}: the line of text the case adds after the good file.
    appended = str(good.count(b"\n") + 2)
    needles = tuple(n.replace("{appended}", appended) for n in needles)
    _refused(_replay(bag, KINDS[name][0], bad, out), bad, out, needles, capsys)


@pytest.mark.parametrize(("mutation", "needles"),
                         [pytest.param(m, n, id=f"boat.yaml-{c}") for c, m, n in BOAT_PHYSICS])
def test_dock_sim_refuses_a_bad_boat(mutation: Mutation, needles: tuple[str, ...],
                                     tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = _bad_yaml(tmp_path, "boat.yaml", mutation)
    out = tmp_path / "out"
    _refused(["dock-sim", "--start", "1.5,0,3.14", "--duration", "1", "--boat", str(bad),
              "--out", str(out)], bad, out, needles, capsys)


@pytest.mark.parametrize(("mutation", "needles"),
                         [pytest.param(m, n, id=f"world.yaml-{c}") for c, m, n in WORLD[:8]])
def test_detect_refuses_a_bad_world(mutation: Mutation, needles: tuple[str, ...],
                                    frame_png: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    bad = _bad_yaml(tmp_path, "world.yaml", mutation)
    out = tmp_path / "drawn"
    _refused(["detect", str(frame_png), "--camera", str(RUN_DIR / "camera.yaml"),
              "--world", str(bad), "--draw", str(out)], bad, out, needles, capsys)


@pytest.mark.parametrize(("mutation", "needles"),
                         [pytest.param(m, n, id=f"camera.yaml-{c}") for c, m, n in CAMERA])
def test_detect_refuses_a_bad_camera(mutation: Mutation, needles: tuple[str, ...],
                                     frame_png: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    bad = _bad_yaml(tmp_path, "camera.yaml", mutation)
    out = tmp_path / "drawn"
    _refused(["detect", str(frame_png), "--camera", str(bad), "--draw", str(out)],
             bad, out, needles, capsys)


# The planner's part of world.yaml (pool, dock, obstacles), read by `berth plan`.
WORLD_PLANNING: list[tuple[str, Mutation, tuple[str, ...]]] = [
    ("no-pool", _set("pool", _DELETE), ("pool", "missing")),
    ("pool-range-reversed", _set("pool.x_range", [2.0, -0.5]),
     ('pool.x_range', 'got x_range [2, -0.5]')),
    ("pool-range-text", _set("pool.x_range", "wide"), ('pool.x_range', "got 'wide'")),
    ("pool-range-nan", _set("pool.y_range", [NAN, 2.5]), ('pool.y_range', 'got [nan, 2.5]')),
    ("inflation-negative", _set("pool.inflation", -0.3), ('pool.inflation', 'got -0.3')),
    ("obstacles-null", _set("virtual_obstacles", None), ('virtual_obstacles', "got 'None'")),
    ("obstacles-text", _set("virtual_obstacles", "none"), ('virtual_obstacles', "got 'none'")),
    ("obstacle-radius-negative", _set("virtual_obstacles.0.radius", -0.35),
     ('virtual_obstacles[0].radius', 'got -0.35')),
    ("obstacle-centre-short", _set("virtual_obstacles.0.centre", [0.0]),
     ('virtual_obstacles[0].centre', 'got 1: [0]')),
    ("no-dock", _set("dock", _DELETE), ("dock", "missing")),
    ("dock-half-width-zero", _set("dock.half_width", 0.0), ('dock.half_width', 'got 0')),
]


@pytest.mark.parametrize(("mutation", "needles"),
                         [pytest.param(m, n, id=f"world.yaml-{c}") for c, m, n in WORLD_PLANNING])
def test_plan_refuses_a_bad_world(mutation: Mutation, needles: tuple[str, ...], tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    bad = _bad_yaml(tmp_path, "world.yaml", mutation)
    out = tmp_path / "path.csv"
    _refused(["plan", "--start", "1.5,0,3.14", "--world", str(bad), "--out", str(out)],
             bad, out, needles, capsys)
