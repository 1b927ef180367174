"""The one place where OpenCV 4/5 and numpy 1/2 differences are bridged (feature tests, no version checks).

Stack 3.11 (Blender 4.2-5.0) runs OpenCV 4.11 on numpy 1.26, stack 3.13 (Blender 5.1-5.3) the newest
OpenCV 4 on numpy 2; another add-on may bring OpenCV 5 into Blender's Python. What differs:

- OpenCV 5 removed ``cv2.undistortPointsIter``; its ``cv2.undistortPoints`` takes the termination
  criteria instead. :func:`undistort_points`.
- OpenCV 5 moved the HOG people detector out of the main package (to opencv_contrib).
  :func:`hog_people_detector` raises an :class:`InputError` naming the fix there.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError


def undistort_points(px: np.ndarray, K: np.ndarray, dist: np.ndarray, criteria) -> np.ndarray:
    """Distorted pixels (N x 1 x 2) to normalized pinhole coordinates (N x 1 x 2), iterating until
    ``criteria`` (cv2.TermCriteria tuple) as ``cv2.undistortPointsIter`` does (OpenCV 4 and 5)."""
    import cv2

    iterate = getattr(cv2, "undistortPointsIter", None)
    if iterate is not None:  # OpenCV 4
        return iterate(px, K, dist, None, None, criteria)
    return cv2.undistortPoints(px, K, dist, None, None, None, criteria)  # OpenCV 5: criteria argument


def hog_people_detector():
    """OpenCV's HOG descriptor loaded with its default people SVM."""
    import cv2

    hog_class = getattr(cv2, "HOGDescriptor", None)
    if hog_class is None:
        raise InputError(
            f"the HOG people detector is not in this OpenCV ({cv2.__version__}, at {cv2.__file__}): "
            "OpenCV 5 moved it out of opencv-python-headless. Install opencv-python-headless < 5 (what "
            "BIMLoc bundles) or give a YOLO .onnx model instead of 'hog'")
    hog = hog_class()
    hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
    return hog
