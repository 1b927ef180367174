"""Vanishing points: line segments (LSD), Manhattan VPs and VLs, the BIM's dominant directions.

Frames: the OpenCV camera frame (x right, y down, z forward); pixel (0, 0)'s centre at (0, 0). Segment
endpoints are given both as measured (distorted) pixels and as pixels of the pinhole camera
``intr.pinhole()``; directions and great-circle normals are unit vectors in the camera frame.
``R_cam_from_manhattan`` has the dominant directions seen from the camera as columns; with a
camera-to-world rotation R_wc and world directions M (columns), R_cam_from_manhattan = R_wc.T @ M.

Modules: ``segments`` (LSD, undistortion, great-circle normals), ``manhattan`` (VPs/VLs with or without
a prior, quality flags), ``bim_directions`` (the model's dominant directions, analytic VPs),
``detect`` (one image's VPS.json, for ``detect-vps`` and the demo); ``refine*``/``seed``/``translation``/
``frame_result``/``overlay`` correct poses on top of them.
"""

from .bim_directions import dominant_directions, predicted_vps
from .manhattan import (
    ManhattanResult,
    Thresholds,
    VanishingLine,
    VanishingPoint,
    estimate_from_pose,
    estimate_prior_free,
    estimate_with_prior,
    refine_rotation,
    rotation_wc_from_manhattan,
    vanishing_line,
    vp_pixel,
)
from .segments import Segments, detect_segments, segments_from_endpoints

__all__ = ["ManhattanResult", "Segments", "Thresholds", "VanishingLine", "VanishingPoint", "detect_segments",
           "dominant_directions", "estimate_from_pose", "estimate_prior_free", "estimate_with_prior",
           "predicted_vps", "refine_rotation", "rotation_wc_from_manhattan", "segments_from_endpoints",
           "vanishing_line", "vp_pixel"]
