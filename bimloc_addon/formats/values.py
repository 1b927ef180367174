"""Checked values for readers: UTF-8 text with the line of a bad byte, finite
numbers and bounded whole numbers named by field (a file's 1e400, NaN or 10**400 become an InputError)."""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import InputError

MAX_INDEX = 1 << 53  # frame numbers, ids: beyond this a float cannot hold them exactly


def read_text(path, what: str = "file") -> str:
    """A text file as UTF-8, with an error naming the line of the first byte that is not."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise InputError(f"{path}: the {what} is a directory") from None
    except FileNotFoundError:
        raise InputError(f"{path}: the {what} does not exist") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputError(
            f"{path}:{line}: the {what} is not UTF-8 text (byte 0x{raw[exc.start]:02x})"
        ) from None


def number(v, where: str, name: str) -> float:
    """A finite number (int or float, not bool, not a string)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(f"{where}: '{name}' must be a number, got {_short(v)}")
    try:
        f = float(v)
    except OverflowError:
        raise InputError(f"{where}: '{name}' = {_short(v)} is out of range") from None
    if not math.isfinite(f):
        raise InputError(f"{where}: '{name}' must be a finite number, got {v!r}")
    return f


def whole(v, where: str, name: str, lo: int = -MAX_INDEX, hi: int = MAX_INDEX) -> int:
    """A whole number in [lo, hi] (a float with no fraction is accepted)."""
    if isinstance(v, float) and math.isfinite(v) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{where}: '{name}' must be a whole number, got {_short(v)}")
    if not lo <= v <= hi:
        raise InputError(f"{where}: '{name}' = {_short(v)} is out of range ({lo}..{hi})")
    return v


def parse_number(text: str, where: str, name: str) -> float:
    """A finite number from text (a CSV/TXT field)."""
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{where}: '{name}' must be a number, got {text[:40]!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{where}: '{name}' must be a finite number, got {text[:40]!r}")
    return v


def parse_whole(text: str, where: str, name: str, lo: int = -MAX_INDEX, hi: int = MAX_INDEX) -> int:
    v = parse_number(text, where, name)
    if not v.is_integer():
        raise InputError(f"{where}: '{name}' must be a whole number, got {text[:40]!r}")
    return whole(int(v), where, name, lo, hi)


def _short(v) -> str:
    s = repr(v)
    return s if len(s) <= 40 else s[:37] + "..."
