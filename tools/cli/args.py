"""Argument types and checks shared by the verbs: bounded numbers and output paths.

A bad value here is a user error like a bad file: one line `berth: error: ...`, exit 1
(the types raise a `BerthError`, which argparse lets through to `tools.cli.main`).
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NoReturn

from tools.errors import ToolError

__all__ = ["BerthParser", "check_out_path", "count", "number"]


class BerthParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one `berth: error:` line and exit 1.

    argparse prints the whole usage and exits 2; a missing argument or an invalid
    choice is a user error like any other, so it is raised as a `ToolError` that
    `tools.cli.main` prints as one line (`--help` still prints the usage).
    """

    def error(self, message: str) -> NoReturn:
        """Raise the usage error as a ToolError naming the verb."""
        verb = self.prog.removeprefix("berth ")
        raise ToolError(f"{verb}: {message} (see `{self.prog} --help`)")


def number(flag: str, *, minimum: float = 0.0, strict: bool = True,
           maximum: float = math.inf) -> Callable[[str], float]:
    """Return an argparse type for a finite float in [minimum, maximum] (> minimum if strict).

    Args:
        flag: the option, named in the error (e.g. "--max-gap").
        minimum, maximum: the bounds, inclusive unless `strict` (for the minimum).
        strict: refuse `minimum` itself (sizes, rates and durations must be > 0).

    Returns:
        The parser of one value.
    """
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ToolError(f"{flag}: expected a number, got {text!r}") from None
        low_ok = value > minimum if strict else value >= minimum
        if not (math.isfinite(value) and low_ok and value <= maximum):
            bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
            if math.isfinite(maximum):
                bound += f" and <= {maximum:g}"
            raise ToolError(f"{flag}: must be a finite number {bound}, got {text}")
        return value

    parse.__name__ = "number"  # argparse names the type in its own messages
    return parse


def count(flag: str, *, minimum: int = 1, maximum: int = 1_000_000) -> Callable[[str], int]:
    """Return an argparse type for a whole number in [minimum, maximum].

    Args:
        flag: the option, named in the error (e.g. "--starts").
        minimum, maximum: the bounds, inclusive.

    Returns:
        The parser of one value.
    """
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ToolError(f"{flag}: expected a whole number, got {text!r}") from None
        if not minimum <= value <= maximum:
            raise ToolError(f"{flag}: must be a whole number in [{minimum}, {maximum}], "
                            f"got {text}")
        return value

    parse.__name__ = "count"
    return parse


def check_out_path(out: Path, *, is_dir: bool, inputs: Iterable[Path] = (),
                   flag: str = "--out") -> None:
    """Refuse an output path before any work starts (one line naming the path).

    Args:
        out: the output (a folder when `is_dir`, else a file); it may not exist yet.
        is_dir: whether the verb writes a folder (True) or one file (False).
        inputs: the verb's input files or folders; writing into a folder that holds
            one of them would overwrite the recording's own truth.tum, world.yaml, ...
        flag: the option, named in the error.

    Raises:
        ToolError: the path is a file where a folder is expected (or the reverse), its
            nearest existing folder is not writable, or it is an input's own folder.
    """
    if is_dir and out.exists() and not out.is_dir():
        raise ToolError(f"{flag} {out}: is an existing file, expected a folder")
    if not is_dir and out.is_dir():
        raise ToolError(f"{flag} {out}: is a folder, expected a file name")
    resolved = out.resolve()
    folder = resolved if is_dir else resolved.parent
    for path in inputs:
        p = Path(path).resolve()
        if p == resolved:
            raise ToolError(f"{flag} {out}: is the input {path} itself")
        own = p if p.is_dir() else p.parent
        if is_dir and own == folder:
            raise ToolError(f"{flag} {out}: is the folder of the input {path}; its files "
                            "(truth.tum, ...) would be overwritten; choose another folder")
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ToolError(f"{flag} {out}: {existing} is a file, not a folder")
    # Probe with a real file: permission bits alone say nothing to root or about a
    # read-only mount.
    try:
        handle, probe = tempfile.mkstemp(dir=existing, prefix=".berth-probe-")
    except OSError as err:
        raise ToolError(f"{flag} {out}: folder {existing} is not writable "
                        f"({err.strerror})") from None
    os.close(handle)
    os.unlink(probe)
