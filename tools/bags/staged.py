"""The atomic shell of a bag being written: staging, the rosbags writer, serialization.

A bag is written into a hidden sibling directory, renamed into place when it closes
without error and removed on failure, so no reader ever sees a partial bag under the
final name. `tools.bags.writer.BagWriter` adds the typed messages.
"""

from __future__ import annotations

import os
import shutil
import struct
import uuid
from collections.abc import Callable
from contextlib import suppress
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import Writer as Rosbag1Writer
from rosbags.rosbag1 import WriterError as Rosbag1WriterError
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.rosbag2 import WriterError as Rosbag2WriterError
from rosbags.serde import SerdeError

from tools.bags.msgdefs import BagFormat, writer_typestore
from tools.errors import BagError

__all__ = ["StagedBag", "bag_format_for"]

_Bag = TypeVar("_Bag", bound="StagedBag")

# What tf2's static broadcaster offers, so `ros2 bag play` republishes /tf_static latched.
_LATCHED_QOS = Qos(
    QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False,
)

# struct.error: a field value out of its wire type's range (a uint32 id of -1, say).
_WRITE_ERRORS = (
    Rosbag1WriterError, Rosbag2WriterError, SerdeError, OSError, ValueError, struct.error,
)


def bag_format_for(path: str | Path) -> BagFormat:
    """Return the format a path's suffix asks for: .bag ROS1, .mcap mcap, else a ROS2 dir."""
    suffix = Path(path).suffix
    if suffix == ".bag":
        return BagFormat.ROS1
    if suffix == ".mcap":
        return BagFormat.MCAP
    return BagFormat.ROS2_DIR


class StagedBag:
    """A bag written atomically: open, `_write` serialized messages, close or abort."""

    def __init__(self, path: str | Path, *, bag_format: BagFormat | None = None,
                 overwrite: bool = False) -> None:
        """Prepare to write `path` (nothing touches the disk until `open`/`with`).

        Raises:
            BagError: the output exists and `overwrite` is False.
        """
        self.path = Path(path)
        self.bag_format = bag_format or bag_format_for(self.path)
        self.overwrite = overwrite
        if self.path.exists() and not overwrite:
            raise BagError(f"{self.path}: exists already (pass overwrite=True to replace it)")
        self._typestore = writer_typestore(self.bag_format)
        self._is_ros1 = self.bag_format is BagFormat.ROS1
        self._staging: Path | None = None
        self._writer: Rosbag1Writer | Rosbag2Writer | None = None
        self._connections: dict[tuple[str, str], Connection] = {}

    # -- lifecycle ---------------------------------------------------------------------

    def _inner_path(self, staging: Path) -> Path:
        # The inner name is the final stem, so a ROS2 directory's storage file is
        # `stem.mcap` / `stem.db3` and metadata.yaml names it correctly after the rename.
        return staging / (self.path.name if self._is_ros1 else self.path.stem)

    def open(self) -> None:
        """Create the staging directory and open the underlying rosbags writer.

        Raises:
            BagError: the parent directory is missing or not writable.
        """
        staging = self.path.parent / f".{self.path.name}.partial-{uuid.uuid4().hex[:8]}"
        try:
            staging.mkdir()
        except OSError as err:
            raise BagError(f"{self.path}: cannot create a file here ({err})") from err
        self._staging = staging
        inner = self._inner_path(staging)
        writer: Rosbag1Writer | Rosbag2Writer
        if self._is_ros1:
            writer = Rosbag1Writer(inner)
        else:
            plugin = (
                StoragePlugin.SQLITE3
                if self.bag_format is BagFormat.SQLITE3
                else StoragePlugin.MCAP
            )
            writer = Rosbag2Writer(inner, version=9, storage_plugin=plugin)
        try:
            writer.open()
        except _WRITE_ERRORS as err:
            self._discard()
            raise BagError(f"{self.path}: cannot open for writing ({err})") from err
        self._writer = writer

    def close(self) -> None:
        """Finish the bag and move it to its final name.

        Raises:
            BagError: the bag cannot be finished or moved (the partial output is removed).
        """
        writer, staging = self._writer, self._staging
        if writer is None or staging is None:
            raise BagError(f"{self.path}: writer is not open")
        self._writer = None
        try:
            writer.close()
            inner = self._inner_path(staging)
            # A lone .mcap carries its schemas; rosbags reads it without metadata.yaml.
            produced = inner / f"{self.path.stem}.mcap" if (
                self.bag_format is BagFormat.MCAP
            ) else inner
            if self.path.exists() and self.overwrite:
                if self.path.is_dir():
                    shutil.rmtree(self.path)
                else:
                    self.path.unlink()
            os.replace(produced, self.path)
        except _WRITE_ERRORS as err:
            self._discard()
            raise BagError(f"{self.path}: cannot finish the bag ({err})") from err
        self._discard()

    def abort(self) -> None:
        """Drop everything written so far; the final path is left untouched."""
        writer, self._writer = self._writer, None
        if writer is not None:
            # The staging directory goes regardless, so a failing abort changes nothing.
            with suppress(Exception):
                writer.abort()
        self._discard()

    def _discard(self) -> None:
        staging, self._staging = self._staging, None
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)

    def __enter__(self: _Bag) -> _Bag:
        """Open the bag."""
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        """Close on success; on an exception discard the partial bag and re-raise."""
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _write(
        self,
        topic: str,
        msgtype: str,
        stamp_ns: int,
        build: Callable[[], Any],
        bag_time_ns: int | None = None,
    ) -> None:
        """Build, serialize and write one message, registering its connection once."""
        writer = self._writer
        if writer is None:
            raise BagError(f"{self.path}: writer is not open (use it as a context manager)")
        try:
            msg = build()
            connection = self._connections.get((topic, msgtype))
            if connection is None:
                latched = topic.endswith("tf_static")
                if isinstance(writer, Rosbag1Writer):
                    connection = writer.add_connection(
                        topic, msgtype, typestore=self._typestore, latching=1 if latched else None
                    )
                else:
                    connection = writer.add_connection(
                        topic, msgtype, typestore=self._typestore,
                        offered_qos_profiles=[_LATCHED_QOS] if latched else [],
                    )
                self._connections[(topic, msgtype)] = connection
            if self._is_ros1:
                data = self._typestore.serialize_ros1(msg, msgtype)
            else:
                data = self._typestore.serialize_cdr(msg, msgtype)
            writer.write(connection, int(stamp_ns if bag_time_ns is None else bag_time_ns), data)
        except _WRITE_ERRORS as err:
            raise BagError(
                f"{self.path}: cannot write {msgtype} on {topic} at {stamp_ns * 1e-9:.9f} s "
                f"({err})"
            ) from err
