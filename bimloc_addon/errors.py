"""One exception family for everything a user can get wrong; a traceback means a bug."""


class BimlocError(Exception):
    """Base class. The message names the file, line or element and what was expected."""


class InputError(BimlocError):
    """A file or argument is missing, malformed or out of range."""


class GeometryError(BimlocError):
    """Geometry is degenerate or cannot be processed (no triangles, collinear picks, ...)."""


class ConvergenceError(BimlocError):
    """An estimator did not converge to a usable answer."""


class Cancelled(BimlocError):
    """The user cancelled a long operation; partial results were discarded."""


def at(path, line=None) -> str:
    """Format a location for messages: ``file`` or ``file:line``."""
    return f"{path}:{line}" if line is not None else f"{path}"


class OutputError(BimlocError):
    """An output cannot be written (read-only folder, a directory in the way, the same path as an input)."""


def describe(exc: BaseException) -> str:
    """One line for an exception that escaped a command: OS errors name the path and the reason."""
    if isinstance(exc, BimlocError):
        return str(exc)
    if isinstance(exc, OSError) and exc.filename is not None:
        target = f" -> {exc.filename2}" if exc.filename2 else ""
        return f"{exc.filename}{target}: {exc.strerror or type(exc).__name__}"
    if isinstance(exc, MemoryError):
        return "out of memory (an input is larger than this machine can hold)"
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"internal error, {type(exc).__name__}: {text} (run with --debug for the traceback)"
