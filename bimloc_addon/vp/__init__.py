"""Vanishing points: line segments (LSD), Manhattan VPs and VLs, the BIM's dominant directions.

Frames: the OpenCV camera frame (x right, y down, z forward); pixel (0, 0)'s centre at (0, 0). Segment
endpoints are given both as measured (distorted) pixels and as pixels of the pinhole camera
``intr.pinhole()``; directions and great-circle normals are unit vectors in the camera frame.
"""

from .segments import Segments, detect_segments

__all__ = ["Segments", "detect_segments"]
