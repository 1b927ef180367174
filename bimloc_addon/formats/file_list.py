"""Timestamped file lists: a TUM-style index (``timestamp filename`` per line, ``#`` comments) or a
folder of files named by their timestamp in seconds (``1690000000.123.png``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .values import read_text


def read_file_list(index, what: str = "file", must_exist: bool = True) -> list[tuple[float, Path]]:
    """(timestamp s, path) pairs of an index file; names are relative to its folder. Timestamps must be
    finite and strictly increasing and, with ``must_exist``, every listed file must exist; errors name
    the file and line."""
    index = Path(index)
    out: list[tuple[float, Path]] = []
    for lineno, line in enumerate(read_text(index, f"{what} list").splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) < 2:
            raise InputError(f"{index}:{lineno}: expected 'timestamp filename', got {s!r}")
        try:
            t = float(parts[0])
        except ValueError:
            raise InputError(f"{index}:{lineno}: non-numeric timestamp {parts[0]!r}") from None
        if not np.isfinite(t):
            raise InputError(f"{index}:{lineno}: NaN or infinite timestamp")
        if out and t <= out[-1][0]:
            raise InputError(f"{index}:{lineno}: timestamp {t!r} is not after the previous one; "
                             "timestamps must be sorted and unique")
        path = index.parent / parts[1]
        if must_exist and not path.is_file():
            raise InputError(f"{index}:{lineno}: {what} {parts[1]!r} does not exist")
        out.append((t, path))
    if not out:
        raise InputError(f"{index}: no {what}s listed")
    return out


def timestamp_named(folder, suffixes: tuple[str, ...], what: str = "file",
                    strict: bool = True) -> list[tuple[float, Path]]:
    """(timestamp s, path) of the files in ``folder`` with one of ``suffixes``, named by their timestamp,
    sorted. An error names two equal timestamps and, when ``strict``, the first file whose name is not a
    timestamp (else such files are skipped)."""
    folder = Path(folder)
    out = []
    for p in folder.iterdir():
        if p.is_file() and p.suffix.lower() in suffixes:
            try:
                out.append((float(p.stem), p))
            except ValueError:
                if strict:
                    raise InputError(f"{p}: {what} name is not a timestamp in seconds") from None
    out.sort()
    for (a, pa), (b, _) in zip(out, out[1:], strict=False):
        if b == a:
            raise InputError(f"{pa}: two {what}s have the timestamp {a!r}")
    return out
