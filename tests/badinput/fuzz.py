"""Fuzz berth's readers of user files: the targets, their inputs and the saved corpus.

Targets: `tum` (slam.trajectory.read_tum), `yaml` (world, camera and boat loaders),
`image` (tags.images.load_image_gray and tools.bags.decode_image) and `bag`
(tools.bags.BagSource). Only a result or a `BerthError` with a one-line message may come
out of a target; anything else is a crash (a traceback for the user).

An input is a `FuzzInput`: a seed (the embedded run's own files, regenerated at run time,
so no binary is committed) cut somewhere, with a few bytes overwritten and a tail added.
A whole bag or JPEG never goes to disk: the corpus holds these small edits as JSON.

The timed, coverage-guided driver is `tests.badinput.fuzz_run` (`python -m
tests.badinput.fuzz_run --target bag --seconds 600`); it keeps the inputs that reach new
code, and crashers, in `tests/badinput/fuzz_corpus/<target>/`, which `test_fuzz.py`
replays in the default test run.
"""

from __future__ import annotations

import functools
import hashlib
import json
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from hypothesis import strategies as st

from tags.errors import BerthError

ROOT = Path(__file__).resolve().parents[2]
RUN_DIR = ROOT / "datasets" / "pool_docking"
CORPUS_DIR = Path(__file__).resolve().parent / "fuzz_corpus"
YAML_NAMES = ("world.yaml", "camera.yaml", "boat.yaml")
# The corpus is committed: keep it small (the issue asks for well under 300 kB in all).
MAX_CORPUS_BYTES_PER_TARGET = 60_000
MAX_CORPUS_FILES_PER_TARGET = {"bag": 40}


@dataclass(frozen=True)
class FuzzInput:
    """One input: `seed` bytes cut at `cut`, bytes overwritten, then `tail` appended."""

    seed: str
    """Name of the seed (see `seed_bytes`), or "" for no seed."""
    cut: int = 0
    sets: tuple[tuple[int, int], ...] = ()
    """(offset, byte value) pairs applied after the cut (offsets past the end ignored)."""
    tail: bytes = b""
    kind: str = ""
    """Which reader of the target takes it (the YAML loader's file name), or ""."""

    def to_json(self) -> str:
        """Return the input as JSON (bytes as hex)."""
        return json.dumps({"seed": self.seed, "cut": self.cut, "sets": list(self.sets),
                           "tail": self.tail.hex(), "kind": self.kind}, sort_keys=True)

    @staticmethod
    def from_json(text: str) -> FuzzInput:
        """Parse `to_json` output."""
        data = json.loads(text)
        return FuzzInput(data["seed"], int(data["cut"]),
                         tuple((int(o), int(v)) for o, v in data["sets"]),
                         bytes.fromhex(data["tail"]), data.get("kind", ""))

    def materialize(self) -> bytes:
        """Return the bytes the reader gets."""
        data = bytearray(seed_bytes(self.seed)[: self.cut] if self.seed else b"")
        for offset, value in self.sets:
            if 0 <= offset < len(data):
                data[offset] = value
        return bytes(data) + self.tail


@functools.cache
def _scratch() -> Path:
    """Return one folder for inputs and seed bags, removed when the process ends."""
    folder = tempfile.TemporaryDirectory(prefix="berth-fuzz-")
    _KEEP.append(folder)
    return Path(folder.name)


_KEEP: list[tempfile.TemporaryDirectory[str]] = []


@functools.cache
def seed_bytes(name: str) -> bytes:
    """Return a seed: a dataset file, the run's first JPEG frame, or a short bag of the run.

    Raises:
        KeyError: unknown seed name.
    """
    if name in YAML_NAMES:
        return (RUN_DIR / name).read_bytes()
    if name == "truth":
        return (RUN_DIR / "truth.tum").read_bytes()[:6000]
    if name == "frame":
        from rosbags.highlevel import AnyReader

        with AnyReader([RUN_DIR / "run.bag"]) as reader:
            conns = [c for c in reader.connections if c.topic.endswith("/compressed")]
            for conn, _, data in reader.messages(connections=conns):
                return bytes(reader.deserialize(data, conn.msgtype).data)
        raise KeyError("the embedded run has no compressed image")
    if name in ("bag", "bag-chunked"):
        from tests.badinput.conftest import short_bag

        # Deterministic: the same first 0.3 s of the run, written by rosbags' Writer; the
        # chunked one (0.2 s in ~16 kB chunks) has an index worth damaging.
        if name == "bag":
            return short_bag(_scratch() / "seed.bag", duration_s=0.3).read_bytes()
        return short_bag(_scratch() / "seed-chunked.bag", duration_s=0.2,
                         chunk_bytes=16_000).read_bytes()
    raise KeyError(name)


def _write(data: bytes, suffix: str) -> Path:
    path = _scratch() / f"input{suffix}"
    path.write_bytes(data)
    return path


def _read_tum(item: FuzzInput) -> None:
    from slam.trajectory import read_tum

    read_tum(_write(item.materialize(), ".tum"))


def _read_yaml(item: FuzzInput) -> None:
    from control.boat import load_boat
    from planning.world import load_world
    from tags.camera_yaml import load_camera_info
    from tags.layout import load_tag_layout
    from tags.rig import load_rig

    path = _write(item.materialize(), ".yaml")
    if item.kind == "world.yaml":
        load_world(path)
        load_tag_layout(path)
    elif item.kind == "camera.yaml":
        load_camera_info(path)
    else:
        load_boat(path)
        load_rig(path)


def _read_image(item: FuzzInput) -> None:
    from tags.images import load_image_gray
    from tags.types import ImageFrame
    from tools.bags import decode_image

    data = item.materialize()
    errors: list[BerthError] = []
    for read in (lambda: load_image_gray(_write(data, ".jpg")),
                 lambda: decode_image(ImageFrame(0, None, data), topic="/cam"),
                 lambda: decode_image(ImageFrame(0, None, data), topic="/cam",
                                      grayscale=True)):
        try:
            read()
        except BerthError as err:
            errors.append(err)
    for err in errors:  # each reader gets its turn before a bad message is reported
        check_one_line(err)


def _read_bag(item: FuzzInput) -> None:
    from tools.bags import BagSource

    for _ in BagSource(_write(item.materialize(), ".bag")):
        pass


TARGETS: dict[str, Callable[[FuzzInput], None]] = {
    "tum": _read_tum, "yaml": _read_yaml, "image": _read_image, "bag": _read_bag}


def check_one_line(err: BerthError) -> None:
    """Raise AssertionError unless the message is one non-empty line."""
    text = str(err)
    if not text.strip() or "\n" in text:
        raise AssertionError(f"BerthError message is not one line: {text!r}")


def run_target(target: str, item: FuzzInput) -> None:
    """Run one input through a target; only a one-line BerthError may escape as accepted.

    Raises:
        Exception: whatever the reader raised that is not a one-line BerthError (a crash).
    """
    try:
        TARGETS[target](item)
    except BerthError as err:
        check_one_line(err)


# ---- inputs ---------------------------------------------------------------------------

def _raw(data: bytes, kind: str = "") -> FuzzInput:
    return FuzzInput("", 0, (), data, kind)


@st.composite
def damaged(draw: st.DrawFn, seed: str, kind: str = "", hot: tuple[float, ...] = ()
            ) -> FuzzInput:
    """Return the seed cut somewhere with up to eight bytes overwritten.

    `hot` lists fractions of the seed (e.g. 0.9: its last tenth) where edits are drawn
    more often: a bag's index and header live at its ends.
    """
    size = len(seed_bytes(seed))
    cut = draw(st.one_of(st.just(size), st.integers(0, size)))
    offsets = st.integers(0, max(0, cut - 1))
    if hot and cut:
        offsets = st.one_of(offsets, st.integers(0, min(cut - 1, 4096)),
                            *[st.integers(int(f * (cut - 1)), cut - 1) for f in hot])
    sets = draw(st.lists(st.tuples(offsets, st.integers(0, 255)), max_size=8)) if cut else []
    return FuzzInput(seed, cut, tuple(sets), b"", kind)


@st.composite
def mutated(draw: st.DrawFn, item: FuzzInput) -> FuzzInput:
    """Return a kept input with a few more bytes overwritten (and maybe cut again)."""
    size = len(item.materialize())
    if not size:
        return _raw(draw(st.binary(max_size=64)), item.kind)
    cut = item.cut
    if item.seed and draw(st.booleans()):
        cut = draw(st.integers(0, item.cut))
    extra = draw(st.lists(st.tuples(st.integers(0, size - 1), st.integers(0, 255)),
                          min_size=1, max_size=4))
    if not item.seed:
        data = bytearray(item.tail)
        for offset, value in extra:
            data[offset] = value
        return _raw(bytes(data), item.kind)
    return FuzzInput(item.seed, cut, (*item.sets, *extra), item.tail, item.kind)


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
def mutated_yaml(draw: st.DrawFn, name: str) -> FuzzInput:
    """Return a dataset YAML file with one to three fields replaced by random values."""
    data = yaml.safe_load(seed_bytes(name))
    for _ in range(draw(st.integers(1, 3))):
        *parents, last = draw(st.sampled_from(_paths(data)))
        node = data
        try:
            for key in parents:
                node = node[key]
            node[last] = draw(_YAML_VALUES)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier replacement removed this path
    return _raw(yaml.safe_dump(data).encode(), name)


_TUM_TOKENS = ["1.5", "nan", "-0", "1e300", "x", "#", ",", " ", "\t",
               "1639008000.000000001", "\n"]


def strategy(target: str) -> st.SearchStrategy[FuzzInput]:
    """Return the fresh inputs for a target (random bytes and damaged seeds)."""
    if target == "tum":
        return st.one_of(st.binary(max_size=400).map(_raw), damaged("truth"),
                         st.lists(st.sampled_from(_TUM_TOKENS), max_size=40).map(
                             lambda parts: _raw(" ".join(parts).encode())))
    if target == "yaml":
        return st.sampled_from(YAML_NAMES).flatmap(lambda name: st.one_of(
            mutated_yaml(name), damaged(name, name),
            st.binary(max_size=200).map(lambda data: _raw(data, name))))
    if target == "image":
        return st.one_of(
            st.binary(max_size=300).map(_raw), damaged("frame", hot=(0.0, 0.95)),
            st.binary(max_size=64).map(lambda tail: FuzzInput("frame", 600, (), tail)))
    if target == "bag":
        return st.one_of(
            damaged("bag", hot=(0.9, 0.97)), damaged("bag-chunked", hot=(0.5, 0.9, 0.97)),
            st.binary(max_size=200).map(_raw),
            st.binary(max_size=200).map(lambda tail: _raw(b"#ROSBAG V2.0\n" + tail)))
    raise KeyError(target)


# ---- corpus ---------------------------------------------------------------------------

def corpus_files(target: str, folder: Path = CORPUS_DIR) -> list[Path]:
    """Return the kept inputs of a target, in name order."""
    return sorted((folder / target).glob("*.json"))


def load_corpus(target: str, folder: Path = CORPUS_DIR) -> list[FuzzInput]:
    """Return the kept inputs of a target."""
    return [FuzzInput.from_json(path.read_text()) for path in corpus_files(target, folder)]


def save_input(target: str, item: FuzzInput, prefix: str, folder: Path = CORPUS_DIR
               ) -> Path | None:
    """Keep an input unless the target's corpus is full; return its path."""
    text = item.to_json() + "\n"
    where = folder / target
    where.mkdir(parents=True, exist_ok=True)
    existing = list(where.glob("*.json"))
    used = sum(p.stat().st_size for p in existing)
    cap = MAX_CORPUS_FILES_PER_TARGET.get(target, 1000)
    if prefix != "crash" and (used + len(text) > MAX_CORPUS_BYTES_PER_TARGET
                              or len(existing) >= cap):
        return None
    path = where / f"{prefix}-{hashlib.sha256(text.encode()).hexdigest()[:12]}.json"
    path.write_text(text)
    return path


def replay(target: str, folder: Path = CORPUS_DIR) -> Iterator[tuple[Path, FuzzInput]]:
    """Yield the kept inputs of a target with their files."""
    for path in corpus_files(target, folder):
        yield path, FuzzInput.from_json(path.read_text())
