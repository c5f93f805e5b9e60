"""Load YAML files and read typed, validated fields with messages naming file and field."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tags.errors import ConfigError
from tags.types import FloatArray

__all__ = [
    "Fields",
    "atomic_write_text",
    "dump_yaml",
    "listed",
    "load_yaml",
]


def load_yaml(path: str | Path) -> Mapping[str, Any]:
    """Read a YAML file whose top level is a mapping.

    Raises:
        ConfigError: if the file is missing, unreadable, not YAML, or not a mapping.
    """
    p = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError as exc:
        raise ConfigError(p, "", "file not found") from exc
    except OSError as exc:
        raise ConfigError(p, "", f"cannot read ({exc.strerror})") from exc
    if not raw.strip():
        raise ConfigError(p, "", "the file is empty")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        # A latin-1 comment or a binary file: say where, so the user can find it.
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ConfigError(p, f"line {line}", f"not UTF-8 text (byte 0x{raw[exc.start]:02x} "
                          f"at offset {exc.start}); save the file as UTF-8") from None
    loader: yaml.SafeLoader | None = None
    try:
        loader = yaml.SafeLoader(text)  # checks the characters: may raise YAMLError
        data = loader.get_single_data()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "parse"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        context, context_mark = getattr(exc, "context", None), getattr(exc, "context_mark", None)
        if context and context_mark is not None and mark is not None and (
                context_mark.line != mark.line):
            # An unclosed bracket is found at the end of the file: name where it opened.
            problem = f"{problem} ({context} opened at line {context_mark.line + 1})"
        raise ConfigError(p, where, f"malformed YAML: {problem}") from exc
    except (ValueError, OverflowError, RecursionError) as exc:
        # PyYAML lets these through for a \U escape past U+10FFFF, a date such as
        # 2001-02-30, `!!float abc`, or thousands of nested brackets (found by fuzzing).
        where, value = _locate(text, loader.get_mark().line + 1 if loader else 1,
                               construct=not isinstance(exc, RecursionError))
        problem = ("nested too deeply" if isinstance(exc, RecursionError)
                   else " ".join(str(exc).split()))
        if value in problem:
            value = ""
        detail = f"{problem}: {value}" if value else problem
        raise ConfigError(p, where, f"malformed YAML: {detail}"[:300]) from None
    finally:
        if loader is not None:
            loader.dispose()
    if not isinstance(data, Mapping):
        raise ConfigError(p, "", f"expected a mapping at the top level, got a "
                          f"{type(data).__name__}: {str(data)[:60]!r}")
    return data


def _locate(text: str, stopped_line: int, construct: bool = True) -> tuple[str, str]:
    """Return ("line N", repr of the value) of the scalar PyYAML could not construct.

    Args:
        text: the document.
        stopped_line: the line where the loader stopped (1-based): right for a bad
            escape, which the scanner meets; a bad value is found by constructing each
            scalar of the composed document alone.
        construct: look for the bad scalar (False when composing fails anyway, as for
            too deep nesting: composing again would only cost seconds).
    """
    lines = text.splitlines()
    shown = lines[stopped_line - 1].strip() if 0 < stopped_line <= len(lines) else ""
    stopped = f"line {stopped_line}", repr(shown[:60])
    if not construct:
        return stopped
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except (yaml.YAMLError, ValueError, OverflowError, RecursionError):
        return stopped
    stack = [root] if root is not None else []
    while stack:
        node = stack.pop()
        if isinstance(node, yaml.ScalarNode):
            try:
                yaml.SafeLoader("").construct_object(node)
            except (ValueError, OverflowError, yaml.YAMLError):
                return f"line {node.start_mark.line + 1}", repr(node.value[:60])
        elif isinstance(node, yaml.MappingNode):
            stack.extend(item for pair in reversed(node.value) for item in reversed(pair))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend(reversed(node.value))
    return f"line {stopped_line}", "''"


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write text to `path` atomically (temp file in the same folder, then rename)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        # mkstemp creates 0600; give the file the mode a plain open() would (umask applied).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def dump_yaml(path: str | Path, data: Mapping[str, Any]) -> None:
    """Write a mapping as YAML, atomically, keeping key order."""
    atomic_write_text(path, yaml.safe_dump(dict(data), sort_keys=False, default_flow_style=None))


def listed(values: FloatArray, most: int = 12) -> str:
    """Return values as `[a, b, ...]` for a message (at most `most` of them)."""
    shown = ", ".join(f"{v:g}" for v in values.ravel()[:most])
    return f"[{shown}{', ...' if values.size > most else ''}]"


class Fields:
    """Typed access to one mapping of a config file; errors name the file and the field.

    Args:
        data: the mapping.
        path: the file it came from (for messages).
        prefix: dotted path of this mapping inside the file (for messages).
    """

    def __init__(self, data: Any, path: str | Path, prefix: str = "") -> None:
        self.path = str(path)
        self.prefix = prefix
        if not isinstance(data, Mapping):
            raise ConfigError(self.path, prefix or "<top>", "expected a mapping")
        self.data: Mapping[str, Any] = data

    def name(self, key: str) -> str:
        """Return the dotted name of `key` for messages."""
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, message: str) -> ConfigError:
        """Return a ConfigError for `key`."""
        return ConfigError(self.path, self.name(key), message)

    def has(self, key: str) -> bool:
        """Return True if `key` is present."""
        return key in self.data

    def raw(self, key: str, default: Any = ...) -> Any:
        """Return the raw value of `key`, or `default` when given and absent."""
        if key not in self.data:
            if default is ...:
                raise self.error(key, "missing")
            return default
        return self.data[key]

    def sub(self, key: str, default: Any = ...) -> Fields:
        """Return the nested mapping `key` as Fields."""
        value = self.raw(key, default)
        return Fields(value, self.path, self.name(key))

    def number(
        self, key: str, default: float | None = None, *, lo: float = -math.inf,
        hi: float = math.inf, positive: bool = False,
    ) -> float:
        """Return a finite float field, checked against [lo, hi] (and > 0 if `positive`)."""
        value = self.raw(key, ... if default is None else default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"expected a number, got {value!r}")
        out = float(value)
        if not math.isfinite(out):
            raise self.error(key, f"must be finite, got {value!r}")
        if positive and out <= 0:
            raise self.error(key, f"must be > 0, got {out:g}")
        if not lo <= out <= hi:
            raise self.error(key, f"must be in [{lo:g}, {hi:g}], got {out:g}")
        return out

    def integer(self, key: str, default: int | None = None, *, lo: int | None = None) -> int:
        """Return an integer field (optionally >= lo)."""
        value = self.raw(key, ... if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {value!r}")
        if lo is not None and value < lo:
            raise self.error(key, f"must be >= {lo}, got {value}")
        return int(value)

    def string(self, key: str, default: str | None = None, choices: Sequence[str] = ()) -> str:
        """Return a string field, optionally one of `choices`."""
        value = self.raw(key, ... if default is None else default)
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        if choices and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def vector(self, key: str, length: int | None = None, default: Any = ...) -> FloatArray:
        """Return a list of finite numbers as a float array (of `length` when given)."""
        value = self.raw(key, default)
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise self.error(key, f"expected a list of numbers, got {value!r}")
        try:
            arr = np.asarray([float(v) for v in value], dtype=float)
        except (TypeError, ValueError) as exc:
            raise self.error(key, f"expected a list of numbers, got {value!r}") from exc
        if length is not None and arr.size != length:
            raise self.error(key, f"expected {length} numbers, got {arr.size}: {listed(arr)}")
        if not np.all(np.isfinite(arr)):
            raise self.error(key, f"values must be finite, got {listed(arr)}")
        return arr
