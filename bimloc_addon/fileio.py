"""Atomic output: write to a temporary name beside the target, then rename.

Inside :func:`output_transaction` (every CLI command runs in one) the renames wait until the whole block
succeeds: a command's outputs are all replaced, or none is.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import math
import os
import tempfile
from pathlib import Path

from .errors import OutputError

# (temporary, target) pairs waiting for the enclosing transaction; None outside one.
_PENDING: contextvars.ContextVar[list | None] = contextvars.ContextVar("bimloc_pending_outputs", default=None)


def _writable_beside(path: Path) -> None:
    if path.is_dir():
        raise OutputError(f"{path}: cannot write the output: it is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot create its folder {exc.filename or path.parent}: "
                          f"{exc.strerror or exc}") from None


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None):
    """Yield a temporary path beside ``path``; rename it over ``path`` only if the block succeeds (and,
    inside :func:`output_transaction`, only when the whole transaction does).

    ``suffix`` keeps the extension for writers that pick the format from it (open3d, cv2).
    """
    path = Path(path)
    _writable_beside(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write the output: {exc.strerror or exc}") from None
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, _default_file_mode())  # mkstemp creates 0600; give the usual umask-based mode
        pending = _PENDING.get()
        if pending is None:
            _replace(tmp, path)
        else:
            for k, (old_tmp, target) in enumerate(pending):
                if target == path.absolute():  # written twice: the last version wins
                    _unlink(old_tmp)
                    del pending[k]
                    break
            pending.append((Path(tmp), path.absolute()))
    except BaseException:
        _unlink(tmp)
        raise


def _unlink(p) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(p)


def _replace(tmp, path: Path) -> None:
    try:
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write the output: {exc.strerror or exc}") from None


@contextlib.contextmanager
def output_transaction():
    """Outputs written with :func:`atomic_path` inside the block are renamed into place together at its
    end; when the block raises, every temporary is removed and no existing file is replaced. Nested
    transactions join the outermost one. Yields the pending list of (temporary, target) pairs."""
    if _PENDING.get() is not None:
        yield _PENDING.get()
        return
    pending: list = []
    token = _PENDING.set(pending)
    try:
        yield pending
    except BaseException:
        for tmp, _ in pending:
            _unlink(tmp)
        raise
    finally:
        _PENDING.reset(token)
    for k, (tmp, target) in enumerate(pending):
        try:
            _replace(tmp, target)
        except BaseException:
            for t, _ in pending[k:]:
                _unlink(t)
            raise


def pending_target(path) -> Path | None:
    """The temporary holding ``path``'s new content in the current transaction (a command reading back
    what it wrote), else None."""
    for tmp, target in _PENDING.get() or []:
        if target == Path(path).absolute():
            return tmp
    return None


def _default_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def read_json(path, what: str = "JSON file"):
    """JSON from a UTF-8 file; a missing file or bad JSON is an InputError naming the file (and line) and
    ``what`` it is. NaN, Infinity and 1e400 are read as non-finite floats so that the reader's field checks
    (``formats.values.number``) reject them by name."""
    from .errors import InputError
    from .formats.values import read_text

    path = Path(path)
    text = read_text(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}: not valid JSON ({exc.msg})") from None
    except ValueError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise InputError(f"{path}: not valid JSON (nested too deeply)") from None


def write_json(path, data, indent: int = 1) -> None:
    """Strict JSON: NaN and infinities (no JSON value) are written as null."""
    text = json.dumps(finite_or_null(data), indent=indent, default=_json_default, allow_nan=False)
    write_text(path, text + "\n")


def finite_or_null(obj):
    """``obj`` with every NaN/inf float (numpy ones included) replaced by None, arrays as lists."""
    import numpy as np

    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_null(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_or_null(obj.tolist())
    return obj


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")
