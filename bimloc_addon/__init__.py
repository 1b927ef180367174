"""BIMLoc engine: localize cameras, scans and detected objects against BIM models.

Pure Python on numpy, cv2, open3d and ifcopenshell; never imports bpy. Frames and units: the BIM frame
(metres, Z up); cameras use OpenCV axes (x right, y down, z forward) and poses are camera-to-world 4x4.
Heavy dependencies are imported by the submodules that need them, so importing this package is cheap.
"""

__version__ = "0.1.0"

from .tbb import preload_bpy_tbb as _preload_bpy_tbb

_preload_bpy_tbb()  # bpy's libtbb before open3d's, so both load in either order (see tbb.py)
