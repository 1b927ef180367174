"""bpy and open3d in one process, whichever is imported first (Linux module form).

Both wheels ship their own ``libtbb.so.12``. The dynamic loader keeps the first one loaded for the whole
process, and bpy 5.1+ (oneTBB 2022) needs symbols that open3d 0.20's copy (oneTBB 2021.5) lacks:
``import open3d`` before ``import bpy`` makes bpy fail with ``libopenvdb.so…: undefined symbol:
_ZN3tbb6detail2r127get_thread_reference_vertex…``. oneTBB keeps its ABI backwards compatible, so loading
bpy's (newer) copy first serves both. :func:`preload_bpy_tbb` does that without importing bpy; the engine
package calls it on import. Inside Blender bpy is loaded before any add-on, so there is nothing to do.
"""

from __future__ import annotations

import ctypes
import importlib.util
import sys
from pathlib import Path

TBB = "libtbb.so.12"
FIX = ("import bpy (or bimloc_addon) before open3d: open3d's older libtbb.so.12, loaded first, lacks "
       "symbols that bpy needs")


def bpy_tbb_path() -> Path | None:
    """bpy's own libtbb.so.12 when the bpy module is installed here (found without importing bpy)."""
    try:
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or spec.origin in ("built-in", "frozen"):
        return None
    path = Path(spec.origin).parent / "lib" / TBB
    return path if path.is_file() else None


def preload_bpy_tbb() -> str:
    """Load bpy's libtbb.so.12 globally before open3d can load its own; returns what was done
    ("loaded", "bpy already imported", "open3d already imported", "no bpy module", "not Linux")."""
    if not sys.platform.startswith("linux"):
        return "not Linux"
    if "bpy" in sys.modules:
        return "bpy already imported"
    if "open3d" in sys.modules:
        return "open3d already imported"
    path = bpy_tbb_path()
    if path is None:
        return "no bpy module"
    try:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except OSError:
        return "no bpy module"
    return "loaded"


def explain_bpy_import_error(exc: ImportError) -> str:
    """The fix for a bpy import that failed on TBB symbols; empty for any other import error."""
    text = str(exc)
    if "undefined symbol" in text and "tbb" in text:
        return f"the bpy module failed to load ({text.strip()[:160]}…): {FIX}"
    return ""
