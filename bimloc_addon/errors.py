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
