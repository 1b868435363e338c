"""Checks of user input: numbers, integers and pairs given in a scenario or a
config, and the files they come in.

Every check raises a ``ParameterError`` or an ``InputFileError`` whose message
names the field or the file, so that the command line can print it as one line.
A bool is never taken for a number: in Python ``True == 1``, but in a scenario
``inertia = true`` is a typo, not an inertia of one.
"""
from __future__ import annotations

import math
import numbers
import os
import stat
from pathlib import Path
from typing import Any

from .errors import InputFileError, ParameterError

# A scenario is a few kB; a megabyte is far more than any hand-written or
# generated one, and small enough to read at once.
MAX_SCENARIO_BYTES = 1 << 20
# Tables and arrays of a scenario nest three or four deep; deeper is a mistake.
MAX_NESTING = 16


def is_number(value: Any) -> bool:
    """A real number (int, float, numpy scalar), but not a bool."""
    return isinstance(value, numbers.Real) and not _is_bool(value)


def _is_bool(value: Any) -> bool:
    return isinstance(value, bool) or type(value).__name__ == "bool_"   # numpy's bool


def require_finite(value: Any, where: str) -> float:
    """``value`` as a float, refused unless it is a finite number (not a bool)."""
    if not is_number(value):
        raise ParameterError(f"{where} must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:               # an int beyond the float range
        raise ParameterError(f"{where} is too large, got {value!r}") from None
    if not math.isfinite(number):
        raise ParameterError(f"{where} must be a finite number, got {value!r}")
    return number


def require_int(value: Any, where: str, minimum: int | None = None) -> int:
    """``value``, refused unless it is an int (not a bool, not 1.5) >= ``minimum``."""
    if not isinstance(value, numbers.Integral) or _is_bool(value):
        raise ParameterError(f"{where} must be a whole number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ParameterError(f"{where} must be a whole number >= {minimum}, got {value!r}")
    return value


def require_pair(value: Any, where: str) -> tuple[float, float]:
    """Two finite numbers given as a list or a tuple."""
    if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(
            is_number(v) for v in value):
        raise ParameterError(f"{where} must be two numbers, got {value!r}")
    return require_finite(value[0], where), require_finite(value[1], where)


def nesting_depth(value: Any) -> int:
    """How deeply lists and dicts nest in ``value`` (0 for a scalar); iterative,
    so that no input can exhaust the interpreter's stack."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children = item.values()
        elif isinstance(item, list):
            children = item
        else:
            deepest = max(deepest, depth)
            continue
        deepest = max(deepest, depth + 1)
        if depth + 1 > MAX_NESTING:
            break
        stack.extend((child, depth + 1) for child in children)
    return deepest


def read_regular_file(path: str | Path, what: str, max_bytes: int | None = None) -> bytes:
    """The bytes of a regular file, refused at once when it is missing, a
    directory, a FIFO, a device (/dev/zero), or larger than ``max_bytes``."""
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise InputFileError(f"{what} not found: {path}") from None
    except OSError as exc:
        raise InputFileError(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise InputFileError(f"{what} {path} is not a regular file")
        if max_bytes is not None and info.st_size > max_bytes:
            raise InputFileError(f"{what} {path} is {info.st_size:,} bytes; the limit is "
                                 f"{max_bytes:,}")
        with os.fdopen(os.dup(fd), "rb") as f:
            data = f.read() if max_bytes is None else f.read(max_bytes + 1)
    except OSError as exc:
        raise InputFileError(f"cannot read {what} {path}: {exc.strerror}") from None
    finally:
        os.close(fd)
    if max_bytes is not None and len(data) > max_bytes:   # it grew while we looked
        raise InputFileError(f"{what} {path} is larger than the limit of {max_bytes:,} bytes")
    return data


def read_text_file(path: str | Path, what: str, max_bytes: int) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes`` (``read_regular_file``)."""
    return decode_utf8(read_regular_file(path, what, max_bytes), path, what)


def decode_utf8(data: bytes, path: str | Path, what: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{what} {path} is not valid UTF-8 (byte {exc.start})") from None
