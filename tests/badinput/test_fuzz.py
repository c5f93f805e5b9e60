"""Fuzz the readers of user files with Hypothesis: only berth's one-line errors may escape.

Targets: the TUM reader, the YAML loaders (world, camera, boat), the image decoders and
the bag reader. Inputs are random bytes and, more usefully, the embedded run's own files
damaged at random (bytes flipped, cut, fields replaced by random YAML values), so most
examples get past the first check. Any exception that is not a `BerthError` is a crash
(a traceback for the user). The default profile is short and deterministic (derandomised,
no example database); `BERTH_FUZZ_EXAMPLES=N pytest -m slow tests/badinput/test_fuzz.py`
runs the long one.
"""

from __future__ import annotations

import contextlib
import functools
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tags.errors import BerthError
from tests.badinput.conftest import RUN_DIR, short_bag

QUICK = settings(max_examples=60, derandomize=True, database=None, deadline=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture,
                                        HealthCheck.too_slow])
LONG = settings(QUICK, max_examples=int(os.environ.get("BERTH_FUZZ_EXAMPLES", "1000")),
                derandomize=False)

@functools.cache
def _scratch() -> Path:
    """Return one folder for the fuzz inputs, removed when the tests end."""
    folder = tempfile.TemporaryDirectory(prefix="berth-fuzz-")
    _KEEP.append(folder)
    return Path(folder.name)


_KEEP: list[tempfile.TemporaryDirectory[str]] = []


def _write(data: bytes, suffix: str) -> Path:
    path = _scratch() / f"input{suffix}"
    path.write_bytes(data)
    return path


def _only_berth_errors(read: Callable[[Path], Any], path: Path) -> None:
    """Call `read(path)`: a result or a BerthError with a one-line message pass."""
    try:
        read(path)
    except BerthError as err:
        assert "\n" not in str(err), str(err)


@st.composite
def damaged(draw: st.DrawFn, good: bytes) -> bytes:
    """Return `good` cut somewhere, with a few bytes overwritten."""
    data = bytearray(good[: draw(st.integers(0, len(good)))])
    for _ in range(draw(st.integers(0, 8))):
        if data:
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return bytes(data)


_YAML_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=4),
    max_leaves=12)


def _paths(data: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Return the path of every node of a parsed YAML document."""
    out = [prefix] if prefix else []
    if isinstance(data, dict):
        for key, value in data.items():
            out += _paths(value, (*prefix, key))
    elif isinstance(data, list):
        for index, value in enumerate(data):
            out += _paths(value, (*prefix, index))
    return out


@st.composite
def mutated_yaml(draw: st.DrawFn, name: str) -> bytes:
    """Return a dataset YAML file with one to three fields replaced by random values."""
    data = yaml.safe_load((RUN_DIR / name).read_text())
    for _ in range(draw(st.integers(1, 3))):
        *parents, last = draw(st.sampled_from(_paths(data)))
        node = data
        try:
            for key in parents:
                node = node[key]
            node[last] = draw(_YAML_VALUES)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier replacement removed this path
    return yaml.safe_dump(data).encode()


def _loaders() -> dict[str, Callable[[Path], Any]]:
    from control.boat import load_boat
    from planning.world import load_world
    from tags.camera_yaml import load_camera_info
    from tags.layout import load_tag_layout
    from tags.rig import load_rig

    return {"world.yaml": lambda p: (load_world(p), load_tag_layout(p)),
            "camera.yaml": load_camera_info, "boat.yaml": lambda p: (load_boat(p), load_rig(p))}


def _fuzz_tum(data: bytes) -> None:
    from slam.trajectory import read_tum

    _only_berth_errors(read_tum, _write(data, ".tum"))


_TUM = (RUN_DIR / "truth.tum").read_bytes()[:6000]
_TUM_INPUTS = st.one_of(st.binary(max_size=400), damaged(_TUM),
                        st.lists(st.sampled_from(["1.5", "nan", "-0", "1e300", "x", "#", ",",
                                                  " ", "\t", "1639008000.000000001", "\n"]),
                                 max_size=40).map(lambda parts: " ".join(parts).encode()))


@QUICK
@given(_TUM_INPUTS)
def test_tum_reader_raises_only_berth_errors(data: bytes) -> None:
    _fuzz_tum(data)


@pytest.mark.slow
@LONG
@given(_TUM_INPUTS)
def test_tum_reader_long_fuzz(data: bytes) -> None:
    _fuzz_tum(data)


_YAML_INPUTS = st.sampled_from(["world.yaml", "camera.yaml", "boat.yaml"]).flatmap(
    lambda name: st.tuples(st.just(name), st.one_of(
        mutated_yaml(name), damaged((RUN_DIR / name).read_bytes()), st.binary(max_size=200))))


def _fuzz_yaml(case: tuple[str, bytes]) -> None:
    name, data = case
    _only_berth_errors(_loaders()[name], _write(data, ".yaml"))


@QUICK
@given(_YAML_INPUTS)
def test_yaml_loaders_raise_only_berth_errors(case: tuple[str, bytes]) -> None:
    _fuzz_yaml(case)


@pytest.mark.slow
@LONG
@given(_YAML_INPUTS)
def test_yaml_loaders_long_fuzz(case: tuple[str, bytes]) -> None:
    _fuzz_yaml(case)


@functools.cache
def _frame_bytes() -> bytes:
    from rosbags.highlevel import AnyReader

    with AnyReader([RUN_DIR / "run.bag"]) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/compressed")]
        for conn, _, data in reader.messages(connections=conns):
            return bytes(reader.deserialize(data, conn.msgtype).data)
    raise AssertionError("the embedded run has no compressed image")


# Deferred: the embedded run is read when a test first draws, not at collection.
_IMAGE_INPUTS = st.deferred(lambda: st.one_of(
    st.binary(max_size=300), damaged(_frame_bytes()),
    st.binary(max_size=64).map(lambda tail: _frame_bytes()[:600] + tail)))


def _fuzz_image(data: bytes) -> None:
    from tags.detect import load_image_gray
    from tags.types import ImageFrame
    from tools.bags import decode_image

    _only_berth_errors(load_image_gray, _write(data, ".jpg"))
    for grayscale in (False, True):
        with contextlib.suppress(BerthError):
            decode_image(ImageFrame(0, None, data), topic="/cam", grayscale=grayscale)


@QUICK
@given(_IMAGE_INPUTS)
def test_image_decoders_raise_only_berth_errors(data: bytes) -> None:
    _fuzz_image(data)


@pytest.mark.slow
@LONG
@given(_IMAGE_INPUTS)
def test_image_decoders_long_fuzz(data: bytes) -> None:
    _fuzz_image(data)


@functools.cache
def _bag_bytes() -> bytes:
    return short_bag(_scratch() / "good.bag", duration_s=0.3).read_bytes()


_BAG_INPUTS = st.deferred(lambda: st.one_of(
    damaged(_bag_bytes()), st.binary(max_size=200),
    st.binary(max_size=200).map(lambda tail: b"#ROSBAG V2.0\n" + tail)))


def _read_bag(path: Path) -> None:
    from tools.bags import BagSource

    for _ in BagSource(path):
        pass


def _fuzz_bag(data: bytes) -> None:
    _only_berth_errors(_read_bag, _write(data, ".bag"))


@settings(QUICK, max_examples=25)
@given(_BAG_INPUTS)
def test_bag_reader_raises_only_berth_errors(data: bytes) -> None:
    _fuzz_bag(data)


@pytest.mark.slow
@settings(LONG, max_examples=max(1, LONG.max_examples // 10))
@given(_BAG_INPUTS)
def test_bag_reader_long_fuzz(data: bytes) -> None:
    _fuzz_bag(data)
