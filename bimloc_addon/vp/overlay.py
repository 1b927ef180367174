"""Overlay images: a keyframe's segments coloured by the vanishing point they support, on transparency.

Drawn at the measured (distorted) pixel positions so the overlay lies on the photo. Colours (BGRA):
axis 0 red, axis 1 green, axis 2 (vertical) blue, unassigned grey.
"""

from __future__ import annotations

import numpy as np

from .segments import Segments

AXIS_BGRA = ((40, 40, 230, 255), (40, 200, 40, 255), (230, 120, 30, 255))
UNASSIGNED_BGRA = (160, 160, 160, 200)


def segments_overlay(segs: Segments, assignment: np.ndarray, width: int, height: int,
                     thickness: int = 2) -> np.ndarray:
    """(H, W, 4) uint8 BGRA image of the segments, transparent elsewhere."""
    import cv2

    img = np.zeros((height, width, 4), dtype=np.uint8)
    for (x1, y1, x2, y2), k in zip(np.round(segs.px).astype(np.int64), assignment, strict=True):
        colour = AXIS_BGRA[k] if 0 <= k < 3 else UNASSIGNED_BGRA
        cv2.line(img, (int(x1), int(y1)), (int(x2), int(y2)), colour, thickness, cv2.LINE_AA)
    return img


def write_overlay(path, segs: Segments, assignment: np.ndarray, width: int, height: int) -> None:
    import cv2

    from ..fileio import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        cv2.imwrite(str(tmp), segments_overlay(segs, assignment, width, height))
