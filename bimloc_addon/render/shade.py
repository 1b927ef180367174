"""Grey-shaded images of raycast views (for the BIM keyframe PNG and for detecting lines in BIM views).

Lambert shading with a headlight-free fixed world light plus a small per-plane tint, so that two faces
meeting at a crease, and coplanar faces of different elements, differ in brightness.
"""

from __future__ import annotations

import numpy as np

from .raycast import View

LIGHT_DIR = np.array([0.35, 0.55, 0.76])  # world frame, towards the light


def shaded_image(view: View, light_dir=LIGHT_DIR, ambient: float = 0.35, tint: float = 0.12) -> np.ndarray:
    """(H, W) uint8: ambient + diffuse from the view's world normals, background black.

    Needs ``view.normal`` (render with "normal" in outputs). ``tint`` varies the albedo per element
    by a fixed hash so element boundaries show as edges.
    """
    if view.normal is None:
        raise ValueError("shaded_image needs a view rendered with 'normal' in outputs")
    light = np.asarray(light_dir, dtype=np.float32)
    light = light / np.linalg.norm(light)
    diffuse = np.abs(view.normal @ light)  # two-sided: both wall faces lit alike
    albedo = 1.0 - tint * ((view.element.astype(np.int64) * 2654435761 % 997) / 996.0)
    value = (ambient + (1.0 - ambient) * diffuse) * albedo
    img = np.clip(value * 235.0, 0, 255).astype(np.uint8)
    img[~view.hit] = 0
    return img
