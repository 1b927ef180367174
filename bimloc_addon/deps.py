"""Are the runtime dependencies importable and compatible? Clear messages instead of tracebacks.

Blender provides numpy; the extension zip bundles opencv-python-headless, open3d and ifcopenshell (and
their closure). Another extension may provide some of them first (Bonsai ships its own ifcopenshell): a
compatible copy is used, an incompatible one or a missing system library gets a message that says what
to install or remove. ``check_dependencies()`` tries each import once (cached); the panels show
``problems()`` and operators can call ``require(name)`` before heavy work.
"""

from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass
from functools import cache

from .errors import InputError


@dataclass(frozen=True)
class Dependency:
    """One runtime package: import name, distribution, minimum version we use, and what it is for."""

    module: str
    dist: str
    minimum: tuple[int, ...]
    maximum_exclusive: tuple[int, ...] | None
    purpose: str


DEPENDENCIES = (
    Dependency("numpy", "numpy", (1, 23), (3,),
               "arrays (provided by Blender: numpy 1.26 in 4.2–5.0, numpy 2 in 5.1–5.3)"),
    Dependency("cv2", "opencv-python-headless", (4, 8), None, "images, lines, undistortion, video"),
    Dependency("open3d", "open3d", (0, 18), None, "raycasting BIM views, ICP, point clouds"),
    Dependency("ifcopenshell", "ifcopenshell", (0, 8), None, "reading IFC models"),
)


@dataclass(frozen=True)
class DependencyStatus:
    name: str
    ok: bool
    version: str
    location: str
    message: str  # empty when ok


def _version_tuple(text: str) -> tuple[int, ...]:
    parts = []
    for piece in text.replace("-", ".").split("."):
        digits = "".join(ch for ch in piece if ch.isdigit())
        if not digits:
            break
        parts.append(int(digits))
        if not piece.isdigit():
            break
    return tuple(parts)


def _format(v: tuple[int, ...]) -> str:
    return ".".join(map(str, v))


def _missing_library_hint(exc: BaseException) -> str:
    text = str(exc)
    if "libusb" in text:
        return ("open3d needs the system library libusb-1.0: install it with "
                "'sudo apt-get install libusb-1.0-0' (Debian/Ubuntu) or 'sudo dnf install libusb1' "
                "(Fedora), then restart Blender")
    if "libGL" in text or "libEGL" in text or "libX" in text:
        return f"a system graphics library is missing ({text}): install your distribution's Mesa/X11 packages"
    return ""


def _check(dep: Dependency) -> DependencyStatus:
    try:
        mod = importlib.import_module(dep.module)
    except ImportError as exc:
        hint = _missing_library_hint(exc) or (
            f"{dep.dist} is not installed in Blender's Python ({exc}); install the BIMLoc zip built for "
            f"this platform (it bundles {dep.dist}) or, for a source install, run "
            f"'{sys.executable} -m pip install {dep.dist}'")
        return DependencyStatus(dep.module, False, "", "", f"{dep.module}: {hint}")
    except Exception as exc:  # a broken binary raises anything; turn it into a message
        return DependencyStatus(dep.module, False, "", "",
                                f"{dep.module}: import failed ({type(exc).__name__}: {exc}); "
                                f"reinstall {dep.dist}")
    version = str(getattr(mod, "__version__", "") or getattr(mod, "version", ""))
    location = str(getattr(mod, "__file__", "") or "")
    v = _version_tuple(version)
    if v and v < dep.minimum:
        return DependencyStatus(dep.module, False, version, location,
                                f"{dep.module} {version} at {location} is too old: BIMLoc needs "
                                f"{dep.dist} >= {_format(dep.minimum)} for {dep.purpose}. If another "
                                "extension provides it (Bonsai provides ifcopenshell), update that extension "
                                "or disable it and restart Blender")
    if v and dep.maximum_exclusive and v >= dep.maximum_exclusive:
        return DependencyStatus(dep.module, False, version, location,
                                f"{dep.module} {version} at {location} is not supported: BIMLoc's bundled "
                                f"wheels are built for {dep.dist} < {_format(dep.maximum_exclusive)}")
    if dep.module == "cv2" and not hasattr(mod, "createLineSegmentDetector"):
        return DependencyStatus(dep.module, False, version, location,
                                f"cv2 at {location} lacks createLineSegmentDetector: another package's "
                                "OpenCV shadows BIMLoc's; install opencv-python-headless >= 4.8")
    return DependencyStatus(dep.module, True, version, location, "")


@cache
def check_dependencies() -> tuple[DependencyStatus, ...]:
    """Try every runtime import once per process; the result is cached."""
    return tuple(_check(dep) for dep in DEPENDENCIES)


def problems() -> list[str]:
    """One message per unusable dependency (empty when everything imports and is compatible)."""
    return [s.message for s in check_dependencies() if not s.ok]


def require(*modules: str) -> None:
    """Raise InputError with the fix when one of ``modules`` cannot be used."""
    bad = [s.message for s in check_dependencies() if s.name in modules and not s.ok]
    if bad:
        raise InputError("; ".join(bad))


# Optional: projects on Dask workers (``run --workers``, the sidebar's scheduler address).
DASK_HINT = ("install dask[distributed] into Blender's Python: "
             "<blender>/<version>/python/bin/python3 -m pip install 'dask[distributed]'")


@cache
def optional_available(module: str) -> bool:
    """Is an optional package (not bundled with the extension) importable?"""
    import importlib.util

    return importlib.util.find_spec(module) is not None


def summary() -> str:
    """One line per dependency: name, version, and ok or the problem."""
    return "\n".join(f"{s.name} {s.version or '-'}: {'ok' if s.ok else s.message}"
                     for s in check_dependencies())
